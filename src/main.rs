//! `dynland`: the companion-app command line (the flight binary).
//!
//! The flight commands live here (`fly`, `check-params`, `plot`). The workstation tools (`demo`,
//! `campaign`, `bench`, `vision`) are the separate `dynland-tools` binary, which depends on the
//! bundled simulator; `dynland CMD ...` runs `dynland-tools CMD ...` from the same directory
//! (or the `PATH`) for them, as `git` runs `git-CMD`. So on a workstation users type `dynland`
//! for everything, and a companion computer carries a flight binary without a simulator.

use clap::{Parser, Subcommand};
use std::ffi::OsString;
use std::path::PathBuf;
use std::process::ExitCode;

/// Tool commands served by `dynland-tools`.
const TOOL_COMMANDS: [&str; 4] = ["demo", "campaign", "bench", "vision"];

/// Dynamic landing of a PX4 quadrotor on a moving ground vehicle.
#[derive(Parser, Debug)]
#[command(
    version,
    about,
    allow_external_subcommands = true,
    after_help = "Workstation tools (run from the dynland-tools binary next to this one):\n  \
                  demo      the bundled SITL demo (also: no command)\n  \
                  campaign  Monte Carlo over seeds, in process\n  \
                  bench     planner and vision benchmarks\n  \
                  vision    detect the bundle in image files, render the standard frame set"
)]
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
    Fly(dynland::cli::FlyArgs),
    /// A workstation tool (see below).
    #[command(external_subcommand)]
    Tool(Vec<OsString>),
}

/// Runs `dynland-tools ARGS...` (next to this binary, else on the PATH) and returns its exit
/// status.
fn run_tool(args: &[OsString]) -> ExitCode {
    let name = format!("dynland-tools{}", std::env::consts::EXE_SUFFIX);
    let beside = std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(|d| d.join(&name)))
        .filter(|p| p.exists());
    let program = beside.unwrap_or_else(|| PathBuf::from(&name));
    let what = args
        .first()
        .map(|a| a.to_string_lossy().to_string())
        .unwrap_or_else(|| "demo".into());
    if !TOOL_COMMANDS.contains(&what.as_str()) {
        eprintln!(
            "error: unknown command `{what}`; flight commands: fly, check-params, plot; tools: {}",
            TOOL_COMMANDS.join(", ")
        );
        return ExitCode::from(2);
    }
    match std::process::Command::new(&program).args(args).status() {
        Ok(st) => match st.code() {
            Some(0) => ExitCode::SUCCESS,
            Some(c) => ExitCode::from(u8::try_from(c).unwrap_or(1)),
            None => ExitCode::from(1),
        },
        Err(e) => {
            eprintln!(
                "error: `dynland {what}` is a workstation tool served by `{name}`, which could not \
                 be started ({e}). Build it next to this binary: cargo build --release -p \
                 dynland-tools (this flight-only build carries no simulator)."
            );
            ExitCode::from(2)
        }
    }
}

fn main() -> ExitCode {
    dynland::cli::init_tracing();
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
        Some(Command::Fly(args)) => match dynland::cli::run_fly(args) {
            Ok(true) => ExitCode::SUCCESS,
            Ok(false) => ExitCode::from(1),
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
        },
        Some(Command::Tool(args)) => run_tool(&args),
        // Plain `dynland` (and `cargo run --release`) is the main job: the bundled demo.
        None => run_tool(&[]),
    }
}
