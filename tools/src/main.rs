//! `dynland-tools`: the workstation tools of dynland (the bundled simulator demo, the in-process
//! campaign and its report, the benchmarks, the vision tools). `dynland CMD ...` runs
//! `dynland-tools CMD ...` for these commands, so users type `dynland` for everything; the
//! flight binary itself (`dynland`, crate `dynland`) carries no simulator.

use clap::{Parser, Subcommand};
use dynland_tools::{bench, campaign, demo, latency_bench, vision_bench};

use std::process::ExitCode;

/// dynland's workstation tools (simulator demo, campaigns, benchmarks, vision tools).
#[derive(Parser, Debug)]
#[command(name = "dynland", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// The bundled SITL demo: dynland-sitl + the app over loopback, outcome, log and plot.
    Demo(demo::DemoArgs),
    /// Benchmarks (run with --release).
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
    /// Vision tools: detect the bundle in image files, render the standard frame set.
    #[command(subcommand)]
    Vision(vision_bench::VisionCommand),
    /// Monte Carlo over seeds, in process (lockstep sim + app), on all cores; `merge` shards.
    Campaign(campaign::CampaignArgs),
}

#[derive(Subcommand, Debug)]
enum BenchCommand {
    /// MPC planner: replan latency and minimum time against Ruckig.
    Planner {
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
        /// Number of seeded random boundary problems.
        #[arg(long, default_value_t = 200)]
        problems: usize,
        /// Seed of the problem set.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Detection + PnP time per frame on the standard rendered 640x480 set.
    Vision(vision_bench::BenchVisionArgs),
    /// The networked app's camera frame to setpoint latency, on the bundled demo's flights.
    Latency(latency_bench::BenchLatencyArgs),
}

fn exit_with(r: Result<bool, String>) -> ExitCode {
    match r {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

fn main() -> ExitCode {
    dynland::cli::init_tracing();
    let cli = Cli::parse();
    match cli.command {
        Some(Command::Demo(a)) => exit_with(demo::run_cli(a)),
        // Plain `dynland-tools` (or `dynland` with no command) is the main job: the demo.
        None => exit_with(demo::run_cli(demo::DemoArgs::default())),
        Some(Command::Bench {
            what:
                BenchCommand::Planner {
                    json,
                    problems,
                    seed,
                },
        }) => exit_with(bench::run_cli(problems.max(1), seed, json).map(|()| true)),
        Some(Command::Bench {
            what: BenchCommand::Vision(a),
        }) => exit_with(vision_bench::run_bench_vision(a).map(|()| true)),
        Some(Command::Bench {
            what: BenchCommand::Latency(a),
        }) => exit_with(latency_bench::run_cli(a).map(|()| true)),
        Some(Command::Vision(cmd)) => exit_with(vision_bench::run_vision(cmd).map(|()| true)),
        Some(Command::Campaign(a)) => exit_with(campaign::run_cli(a).map(|()| true)),
    }
}
