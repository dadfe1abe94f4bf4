//! The `dynland fly` command line: its arguments and how they become a flight (shared by the
//! flight binary and tests).

use crate::app::fly::{fly, FlyEnd, FlyOptions};
use crate::params::ControllerVariant;
use std::path::PathBuf;

/// Controller variant on the command line.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Variant {
    /// Turbulence-aware BLSC (paper).
    Turbulent,
    /// Standard BLSC (baseline).
    Standard,
}

impl From<Variant> for ControllerVariant {
    fn from(v: Variant) -> Self {
        match v {
            Variant::Turbulent => Self::Turbulent,
            Variant::Standard => Self::Standard,
        }
    }
}

/// `dynland fly` arguments.
#[derive(clap::Args, Debug, Clone)]
pub struct FlyArgs {
    /// Params file.
    #[arg(long, default_value = "params/default.toml")]
    pub params: PathBuf,
    /// Autopilot link override: udpin:IP:PORT, udpout:IP:PORT or serial:DEVICE:BAUD.
    #[arg(long)]
    pub autopilot: Option<String>,
    /// Ground vehicle link override (same forms; empty: the autopilot's link).
    #[arg(long)]
    pub ground_vehicle_link: Option<String>,
    /// The autopilot's address override (`app.autopilot_peer`): IP:PORT or IP; its system id
    /// from any other address is ignored as spoofed.
    #[arg(long)]
    pub autopilot_peer: Option<String>,
    /// Camera source override, e.g. sitl:127.0.0.1:5601, v4l2:/dev/video0, none.
    #[arg(long)]
    pub camera: Option<String>,
    /// Ground vehicle system id override.
    #[arg(long)]
    pub target_sysid: Option<u8>,
    /// Controller variant override.
    #[arg(long, value_enum)]
    pub controller: Option<Variant>,
    /// Flight log (MCAP).
    #[arg(long, default_value = "out/flight.mcap")]
    pub log: PathBuf,
    /// Hand back to the autopilot after this many seconds of flight (from the handshake on).
    #[arg(long, default_value_t = 300.0)]
    pub time_limit_s: f64,
    /// Give up when the flight has not started after this many seconds (the autopilot never
    /// appeared or never got ready); 0: wait until Ctrl-C.
    #[arg(long, default_value_t = 0.0)]
    pub wait_limit_s: f64,
    /// Print the report as one JSON object.
    #[arg(long)]
    pub json: bool,
}

fn runtime() -> Result<tokio::runtime::Runtime, String> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("tokio runtime: {e}"))
}

/// Runs `dynland fly`; `Ok(true)` when it landed.
pub fn run_fly(a: FlyArgs) -> Result<bool, String> {
    if !(a.time_limit_s.is_finite() && a.time_limit_s > 0.0) {
        return Err(format!(
            "--time-limit-s {} must be a positive number of seconds",
            a.time_limit_s
        ));
    }
    if !(a.wait_limit_s.is_finite() && a.wait_limit_s >= 0.0) {
        return Err(format!(
            "--wait-limit-s {} must be 0 (wait until Ctrl-C) or a positive number of seconds",
            a.wait_limit_s
        ));
    }
    let mut p = crate::Params::load(&a.params).map_err(|e| e.to_string())?;
    if let Some(x) = a.autopilot {
        p.app.autopilot = x;
    }
    if let Some(x) = a.ground_vehicle_link {
        p.app.ground_vehicle_link = x;
    }
    if let Some(x) = a.autopilot_peer {
        p.app.autopilot_peer = x;
    }
    if let Some(c) = a.camera {
        p.camera.source = c;
    }
    if let Some(id) = a.target_sysid {
        p.app.ground_vehicle_sysid = id;
    }
    p.validate()
        .map_err(|e| format!("{} (with command-line overrides): {e}", a.params.display()))?;
    if let Some(dir) = a.log.parent() {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    let variant = a.controller.map(Into::into).unwrap_or(p.control.variant);
    let rt = runtime()?;
    let report = rt
        .block_on(fly(FlyOptions {
            params: p,
            log_path: a.log,
            variant,
            time_limit_s: a.time_limit_s,
            wait_limit_s: (a.wait_limit_s > 0.0).then_some(a.wait_limit_s),
        }))
        .map_err(|e| e.to_string())?;
    if a.json {
        println!(
            "{}",
            serde_json::to_string(&report).map_err(|e| e.to_string())?
        );
    } else {
        println!("end: {:?}", report.end);
        for t in &report.status.transitions {
            println!("  {t}");
        }
        println!("log: {}", report.log.display());
    }
    Ok(report.end == FlyEnd::Landed)
}

/// Logs to stderr with `RUST_LOG` filtering (default `info`), for the binaries.
pub fn init_tracing() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
}
