//! `dynland`: the companion-app command line.

mod bench;

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

/// Dynamic landing of a PX4 quadrotor on a moving ground vehicle.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Load and validate a params file; print the first problem found.
    CheckParams {
        /// Params file (TOML).
        #[arg(default_value = "params/default.toml")]
        file: PathBuf,
    },
    /// Draw the paper's Fig. 6-8 style panels from a flight log.
    Plot {
        /// Flight log (MCAP).
        log: PathBuf,
        /// Output PNG.
        #[arg(short, long, default_value = "flight.png")]
        out: PathBuf,
    },
    /// Fly a PX4 vehicle (or dynland-sitl) over MAVLink: take off, search, land, stop.
    Fly {
        /// Params file.
        #[arg(long, default_value = "params/default.toml")]
        params: PathBuf,
        /// Autopilot link override, e.g. udpin:0.0.0.0:14540.
        #[arg(long)]
        autopilot: Option<String>,
        /// Camera source override, e.g. sitl:127.0.0.1:5601, v4l2:/dev/video0, none.
        #[arg(long)]
        camera: Option<String>,
        /// Ground vehicle system id override.
        #[arg(long)]
        target_sysid: Option<u8>,
        /// Controller variant override.
        #[arg(long, value_enum)]
        controller: Option<Variant>,
        /// Flight log (MCAP).
        #[arg(long, default_value = "out/flight.mcap")]
        log: PathBuf,
        /// Hand back to the autopilot after this many seconds.
        #[arg(long, default_value_t = 300.0)]
        time_limit_s: f64,
        /// Print the report as one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// The bundled SITL demo: dynland-sitl + the app over loopback, outcome, log and plot.
    Demo {
        /// Scenario: static, moving, truck, or a scenario file.
        #[arg(long, default_value = "moving")]
        scenario: String,
        /// Params file (default: `params/<scenario>.toml` if it exists, e.g. the truck's, else
        /// `params/default.toml`).
        #[arg(long)]
        params: Option<PathBuf>,
        /// Simulator seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Controller variant override.
        #[arg(long, value_enum)]
        controller: Option<Variant>,
        /// Output directory (log, plot).
        #[arg(long, default_value = "out")]
        out: PathBuf,
        /// Wall-time limit of the flight, s.
        #[arg(long, default_value_t = 90.0)]
        time_limit_s: f64,
        /// Print the outcome as one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Benchmarks (run with --release).
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
    /// Vision tools: detect the bundle in image files, render the standard frame set.
    #[command(subcommand)]
    Vision(dynland::vision::bench::VisionCommand),
    /// Monte Carlo over seeds, in process (lockstep sim + app), on all cores; `merge` shards.
    Campaign(dynland::campaign::CampaignArgs),
}

/// Controller variant on the command line.
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum Variant {
    /// Turbulence-aware BLSC (paper).
    Turbulent,
    /// Standard BLSC (baseline).
    Standard,
}

impl From<Variant> for dynland::params::ControllerVariant {
    fn from(v: Variant) -> Self {
        match v {
            Variant::Turbulent => Self::Turbulent,
            Variant::Standard => Self::Standard,
        }
    }
}

fn runtime() -> Result<tokio::runtime::Runtime, String> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("tokio runtime: {e}"))
}

#[allow(clippy::too_many_arguments)]
fn run_fly(
    params: PathBuf,
    autopilot: Option<String>,
    camera: Option<String>,
    target_sysid: Option<u8>,
    controller: Option<Variant>,
    log: PathBuf,
    time_limit_s: f64,
    json: bool,
) -> Result<bool, String> {
    let mut p = dynland::Params::load(&params).map_err(|e| e.to_string())?;
    if let Some(a) = autopilot {
        p.app.autopilot = a;
    }
    if let Some(c) = camera {
        p.camera.source = c;
    }
    if let Some(id) = target_sysid {
        p.app.ground_vehicle_sysid = id;
    }
    p.validate()
        .map_err(|e| format!("{} (with command-line overrides): {e}", params.display()))?;
    if let Some(dir) = log.parent() {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    let variant = controller.map(Into::into).unwrap_or(p.control.variant);
    let rt = runtime()?;
    let report = rt
        .block_on(dynland::app::fly::fly(dynland::app::fly::FlyOptions {
            params: p,
            log_path: log,
            variant,
            time_limit_s,
        }))
        .map_err(|e| e.to_string())?;
    if json {
        println!(
            "{}",
            serde_json::to_string(&report).map_err(|e| e.to_string())?
        );
    } else {
        println!("end: {:?}", report.end);
        for t in &report.transitions {
            println!("  {t}");
        }
        println!("log: {}", report.log.display());
    }
    Ok(report.end == dynland::app::fly::FlyEnd::Landed)
}

fn run_demo(
    scenario: String,
    params: PathBuf,
    seed: u64,
    controller: Option<Variant>,
    out: PathBuf,
    time_limit_s: f64,
    json: bool,
) -> Result<bool, String> {
    let rt = runtime()?;
    let o = rt
        .block_on(dynland::demo::run(dynland::demo::DemoOptions {
            params_file: params,
            scenario,
            seed,
            variant: controller.map(Into::into),
            out_dir: out,
            time_limit_s,
        }))
        .map_err(|e| e.to_string())?;
    if json {
        println!("{}", serde_json::to_string(&o).map_err(|e| e.to_string())?);
    } else {
        let f =
            |v: Option<f64>, unit: &str| v.map_or("-".to_string(), |x| format!("{x:.2} {unit}"));
        println!(
            "scenario:              {} (seed {}, {} BLSC)",
            o.scenario, o.seed, o.controller
        );
        println!(
            "landed:                {}",
            if o.landed { "yes" } else { "no" }
        );
        println!(
            "simulator outcome:     {}",
            o.sim.get("outcome").and_then(|v| v.as_str()).unwrap_or("?")
        );
        println!(
            "first detection:       {} after take-off handshake",
            f(o.first_detection_s, "s")
        );
        println!(
            "landing time:          {} after first detection",
            f(o.landing_time_s, "s")
        );
        println!(
            "touchdown error:       {} (from the deck centre)",
            f(o.touchdown_error_m, "m")
        );
        println!(
            "touchdown rel. speed:  {}",
            f(o.touchdown_rel_speed_mps, "m/s")
        );
        for t in &o.app.transitions {
            println!("  {t}");
        }
        println!("log:                   {}", o.log.display());
        if let Some(p) = &o.plot {
            println!("plot:                  {}", p.display());
        }
    }
    Ok(o.landed)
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
    Vision(dynland::vision::bench::BenchVisionArgs),
}

fn exit_with(r: Result<(), String>) -> ExitCode {
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.command {
        Some(Command::CheckParams { file }) => match dynland::Params::load(&file) {
            Ok(_) => {
                println!("{}: ok", file.display());
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
        },
        Some(Command::Plot { log, out }) => match dynland::plot::plot(&log, &out) {
            Ok(_) => {
                println!("{}", out.display());
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
        },
        Some(Command::Bench {
            what:
                BenchCommand::Planner {
                    json,
                    problems,
                    seed,
                },
        }) => match bench::run(problems.max(1), seed) {
            Ok(b) => {
                if json {
                    match serde_json::to_string(&b) {
                        Ok(s) => println!("{s}"),
                        Err(e) => {
                            eprintln!("error: {e}");
                            return ExitCode::from(1);
                        }
                    }
                } else {
                    bench::print_table(&b);
                }
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(1)
            }
        },
        Some(Command::Campaign(a)) => exit_with(dynland::campaign::run_cli(a)),
        Some(Command::Vision(cmd)) => exit_with(dynland::vision::bench::run_vision(cmd)),
        Some(Command::Bench {
            what: BenchCommand::Vision(a),
        }) => exit_with(dynland::vision::bench::run_bench_vision(a)),
        Some(Command::Fly {
            params,
            autopilot,
            camera,
            target_sysid,
            controller,
            log,
            time_limit_s,
            json,
        }) => match run_fly(
            params,
            autopilot,
            camera,
            target_sysid,
            controller,
            log,
            time_limit_s,
            json,
        ) {
            Ok(true) => ExitCode::SUCCESS,
            Ok(false) => ExitCode::from(1),
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
        },
        Some(Command::Demo {
            scenario,
            params,
            seed,
            controller,
            out,
            time_limit_s,
            json,
        }) => match run_demo(
            scenario.clone(),
            params.unwrap_or_else(|| dynland::demo::default_params_for(&scenario)),
            seed,
            controller,
            out,
            time_limit_s,
            json,
        ) {
            Ok(true) => ExitCode::SUCCESS,
            Ok(false) => ExitCode::from(1),
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
        },
        // Plain `cargo run --release` is the main job: the moving-platform demo.
        None => match run_demo(
            "moving".into(),
            PathBuf::from("params/default.toml"),
            0,
            None,
            PathBuf::from("out"),
            90.0,
            false,
        ) {
            Ok(true) => ExitCode::SUCCESS,
            Ok(false) => ExitCode::from(1),
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
        },
    }
}
