//! `dynland demo`: the bundled SITL demo. Starts `dynland-sitl` on a scenario with free loopback
//! ports, flies the app against it in real time over UDP (the same code path as a real aircraft),
//! then prints the outcome (the simulator's truth next to the app's own view) and writes the log
//! and the plot.

use dynland::app::fly::{fly, FlyEnd, FlyOptions, FlyReport};
use dynland::params::{ControllerVariant, Params};
use serde::Serialize;
use std::io::{BufRead, BufReader, Read};
use std::net::{TcpListener, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// Options of the demo.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// Params file.
    pub params_file: PathBuf,
    /// Scenario name (`static`, `moving`, `truck`, `badgps`, `fast`) or a scenario file path.
    pub scenario: String,
    /// Simulator seed.
    pub seed: u64,
    /// Controller variant override.
    pub variant: Option<ControllerVariant>,
    /// Output directory for the log and the plot.
    pub out_dir: PathBuf,
    /// Wall-time limit, s.
    pub time_limit_s: f64,
    /// Fly real PX4 SITL firmware (inside dynland-sitl's world) instead of the emulated PX4.
    pub px4: Option<Px4Run>,
}

/// Real PX4 SITL in the demo: the build and its instance.
#[derive(Debug, Clone)]
pub struct Px4Run {
    /// The PX4 source tree holding `build/px4_sitl_default`.
    pub dir: PathBuf,
    /// The PX4 instance (ports 4560 + n, 14540 + n).
    pub instance: u16,
}

/// What the demo prints with `--json`.
#[derive(Debug, Clone, Serialize)]
pub struct DemoOutcome {
    /// Scenario file.
    pub scenario: String,
    /// Seed.
    pub seed: u64,
    /// Controller variant.
    pub controller: String,
    /// Landed on the platform (simulator truth).
    pub landed: bool,
    /// The simulator's outcome line (truth), as it printed it.
    pub sim: serde_json::Value,
    /// First accepted tag detection, s since the mission start (app's view).
    pub first_detection_s: Option<f64>,
    /// Landing time counted from the first detection (app's view), s.
    pub landing_time_s: Option<f64>,
    /// Touchdown position error (simulator truth: from the deck centre), m.
    pub touchdown_error_m: Option<f64>,
    /// Touchdown relative speed (simulator truth), m/s.
    pub touchdown_rel_speed_mps: Option<f64>,
    /// How the app's flight ended.
    pub app: FlyReport,
    /// Flight log.
    pub log: PathBuf,
    /// Plot.
    pub plot: Option<PathBuf>,
    /// With real PX4: its console log and ULog.
    pub px4: Option<Px4Files>,
}

/// Where a real PX4 run's files are.
#[derive(Debug, Clone, Serialize)]
pub struct Px4Files {
    /// PX4's console output.
    pub console: PathBuf,
    /// Its ULog, if it wrote one.
    pub ulog: Option<PathBuf>,
}

/// Errors of the demo.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// A params or scenario problem.
    #[error("{0}")]
    Config(String),
    /// The simulator could not be started or misbehaved.
    #[error("dynland-sitl: {0}")]
    Sim(String),
    /// The app failed to set up.
    #[error(transparent)]
    App(#[from] dynland::app::fly::AppError),
    /// Real PX4 could not be started.
    #[error("PX4: {0}")]
    Px4(#[from] crate::px4::Px4Error),
}

fn free_udp_port() -> Result<u16, DemoError> {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .map_err(|e| DemoError::Sim(format!("no free UDP port: {e}")))
}

fn free_tcp_port() -> Result<u16, DemoError> {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .map_err(|e| DemoError::Sim(format!("no free TCP port: {e}")))
}

/// The params file for a scenario when none is given: `params/<name>.toml` for a bundled
/// scenario name (or a scenario file `params/scenarios/<name>.toml`) when that file exists
/// (the truck has its own tuning and camera, the static platform its tuning for time), else `params/default.toml`.
pub fn default_params_for(scenario: &str) -> PathBuf {
    let stem = std::path::Path::new(scenario)
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or(scenario);
    let own = PathBuf::from(format!("params/{stem}.toml"));
    if stem != "default" && own.is_file() {
        own
    } else {
        PathBuf::from("params/default.toml")
    }
}

/// Resolves `static`/`moving`/`truck` to the bundled scenario files.
pub fn scenario_path(name: &str) -> PathBuf {
    match name {
        "static" | "moving" | "truck" | "badgps" | "fast" => {
            PathBuf::from(format!("params/scenarios/{name}.toml"))
        }
        other => PathBuf::from(other),
    }
}

/// The simulator binary next to ours (`target/<profile>/dynland-sitl`), built when missing.
fn sitl_binary() -> Result<PathBuf, DemoError> {
    let exe = std::env::current_exe().map_err(|e| DemoError::Sim(e.to_string()))?;
    let dir = exe
        .parent()
        .ok_or_else(|| DemoError::Sim("no directory for the current executable".into()))?;
    let bin = dir.join("dynland-sitl");
    if bin.exists() {
        return Ok(bin);
    }
    let release = dir.ends_with("release");
    eprintln!("dynland demo: {} missing; building it", bin.display());
    let mut c = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
    c.args(["build", "-p", "dynland-sitl"]);
    if release {
        c.arg("--release");
    }
    let st = c
        .status()
        .map_err(|e| DemoError::Sim(format!("cannot run cargo to build it: {e}")))?;
    if !st.success() || !bin.exists() {
        return Err(DemoError::Sim(format!(
            "{} missing; build it with `cargo build --release -p dynland-sitl`",
            bin.display()
        )));
    }
    Ok(bin)
}

/// Paper start height of a scenario (`quad.paper_start_height_m`), for Stand By.
pub fn paper_start_height(scenario: &Path) -> Option<f64> {
    let text = std::fs::read_to_string(scenario).ok()?;
    let v: toml::Value = toml::from_str(&text).ok()?;
    v.get("quad")?.get("paper_start_height_m")?.as_float()
}

struct Sim {
    child: Child,
}

impl Drop for Sim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Runs the demo.
pub async fn run(opts: DemoOptions) -> Result<DemoOutcome, DemoError> {
    let mut params =
        Params::load(&opts.params_file).map_err(|e| DemoError::Config(e.to_string()))?;
    let scenario = scenario_path(&opts.scenario);
    if !scenario.exists() {
        return Err(DemoError::Config(format!(
            "scenario `{}` not found (use static, moving, truck, badgps, fast or a file path)",
            scenario.display()
        )));
    }
    if let Some(h) = paper_start_height(&scenario) {
        // The paper's experiments start hovering at this height; Stand By takes the quad there.
        params.fsm.takeoff_height_m = h;
    }
    let sim_camera = dynland_sitl::Scenario::load(&scenario)
        .map_err(|e| DemoError::Config(e.to_string()))?
        .camera
        .unwrap_or_default();
    crate::campaign::camera_matches(&params.camera, &sim_camera).map_err(|e| {
        DemoError::Config(format!(
            "{}: {e} (the app's camera calibration must match the simulated camera of {})",
            opts.params_file.display(),
            scenario.display()
        ))
    })?;
    let variant = opts.variant.unwrap_or(params.control.variant);
    let px4_ports = opts
        .px4
        .as_ref()
        .map(|p| crate::px4::Px4Ports::of_instance(p.instance));
    let app_port = match px4_ports {
        // PX4 sends its offboard link to 14540 + n: the app must listen there.
        Some(ports) => {
            UdpSocket::bind(("127.0.0.1", ports.offboard_remote)).map_err(|e| {
                DemoError::Sim(format!(
                    "UDP port {} (PX4 instance {}'s offboard link) is busy: {e} (another app or \
                     PX4 SITL running? pick --px4-instance)",
                    ports.offboard_remote,
                    ports.offboard_remote - 14540
                ))
            })?;
            ports.offboard_remote
        }
        None => free_udp_port()?,
    };
    let cam_port = free_tcp_port()?;
    params.app.autopilot = format!("udpin:127.0.0.1:{app_port}");
    params.camera.source = format!("sitl:127.0.0.1:{cam_port}");
    params
        .validate()
        .map_err(|e| DemoError::Config(format!("{}: {e}", opts.params_file.display())))?;
    std::fs::create_dir_all(&opts.out_dir)
        .map_err(|e| DemoError::Config(format!("{}: {e}", opts.out_dir.display())))?;
    let stem = scenario
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_else(|| "flight".into());
    let log_path = opts
        .out_dir
        .join(format!("{stem}-{variant}-seed{}.mcap", opts.seed));
    let plot_path = log_path.with_extension("png");

    let bin = sitl_binary()?;
    let mut cmd = Command::new(&bin);
    cmd.arg("--scenario")
        .arg(&scenario)
        .args([
            "--seed",
            &opts.seed.to_string(),
            "--json",
            "--quiet",
            "--no-gcs",
        ])
        .args(["--offboard-port", &app_port.to_string()])
        .args(["--offboard-local-port", "0"])
        .args(["--camera-port", &cam_port.to_string()])
        .args(["--linger-s", "3"]);
    if let Some(ports) = px4_ports {
        let limit = dynland_sitl::Scenario::load(&scenario)
            .map_err(|e| DemoError::Config(e.to_string()))?
            .limits
            .time_limit_s;
        // PX4 boots inside the world's time (about 10 s before it is ready).
        cmd.args(["--px4-sim", "--px4-sim-port", &ports.simulator.to_string()])
            .args(["--time-limit-s", &(limit + 60.0).to_string()]);
    }
    let child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| DemoError::Sim(format!("cannot start {}: {e}", bin.display())))?;
    let mut sim = Sim { child };
    // Wait for its ready line so that the camera server is up before we connect.
    let stderr = sim
        .child
        .stderr
        .take()
        .ok_or_else(|| DemoError::Sim("no stderr".into()))?;
    let mut lines = BufReader::new(stderr).lines();
    match lines.next() {
        Some(Ok(l)) if l.contains("\"ready\"") => {}
        Some(Ok(l)) => return Err(DemoError::Sim(format!("unexpected first line: {l}"))),
        _ => {
            let _ = sim.child.wait();
            let rest: Vec<String> = lines.map_while(Result::ok).collect();
            return Err(DemoError::Sim(format!(
                "exited before ready: {}",
                rest.join("\n")
            )));
        }
    }
    std::thread::spawn(move || {
        for l in lines.map_while(Result::ok) {
            eprintln!("dynland-sitl: {l}");
        }
    });
    let mut px4 = match &opts.px4 {
        Some(p) => {
            let run_dir = opts.out_dir.join(format!("px4-{stem}-seed{}", opts.seed));
            Some(crate::px4::Px4Process::start(&p.dir, p.instance, &run_dir)?)
        }
        None => None,
    };
    let report = fly(FlyOptions {
        params: params.clone(),
        log_path: log_path.clone(),
        variant,
        time_limit_s: opts.time_limit_s,
        wait_limit_s: Some(opts.time_limit_s),
    })
    .await?;
    // The simulator ends by itself once the outcome is known (landed, crashed, timeout).
    let mut stdout = sim
        .child
        .stdout
        .take()
        .ok_or_else(|| DemoError::Sim("no stdout".into()))?;
    let mut wait = tokio::task::spawn_blocking(move || {
        let mut s = String::new();
        let _ = stdout.read_to_string(&mut s);
        s
    });
    // Still running (no outcome yet, e.g. the app handed back and PX4 holds in the air): SIGINT
    // makes it print the truth as it stands.
    let out = match tokio::time::timeout(Duration::from_secs(10), &mut wait).await {
        Ok(Ok(s)) => s,
        _ => {
            let pid = sim.child.id().to_string();
            let _ = Command::new("kill").args(["-INT", &pid]).status();
            match tokio::time::timeout(Duration::from_secs(10), &mut wait).await {
                Ok(Ok(s)) => s,
                _ => {
                    let _ = sim.child.kill();
                    String::new()
                }
            }
        }
    };
    let sim_json: serde_json::Value = out
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str(l).ok())
        .unwrap_or(serde_json::Value::Null);
    let px4_files = px4.as_mut().map(|p| {
        p.stop();
        Px4Files {
            console: p.log.clone(),
            ulog: p.ulog(),
        }
    });
    let landed = sim_json.get("outcome").and_then(|o| o.as_str()) == Some("landed");
    let num = |k: &str| sim_json.get(k).and_then(|v| v.as_f64());
    let plot = match dynland::plot::plot(&log_path, &plot_path) {
        Ok(_) => Some(plot_path),
        Err(e) => {
            eprintln!("dynland demo: no plot: {e}");
            None
        }
    };
    let mission = report.status.mission_start_s;
    Ok(DemoOutcome {
        scenario: scenario.display().to_string(),
        seed: opts.seed,
        controller: variant.to_string(),
        landed: landed && report.end == FlyEnd::Landed,
        first_detection_s: match (report.status.first_detection_s, mission) {
            (Some(d), Some(m)) => Some(d - m),
            _ => None,
        },
        landing_time_s: report.landing_time_s,
        touchdown_error_m: num("touchdown_error_m"),
        touchdown_rel_speed_mps: num("touchdown_rel_speed_mps"),
        sim: sim_json,
        log: log_path,
        plot,
        app: report,
        px4: px4_files,
    })
}

/// `dynland demo` arguments.
#[derive(clap::Args, Debug, Clone)]
pub struct DemoArgs {
    /// Scenario: static, moving, truck, badgps, fast, or a scenario file.
    #[arg(long, default_value = "moving")]
    pub scenario: String,
    /// Params file (default: `params/<scenario>.toml` if it exists, e.g. the truck's, else
    /// `params/default.toml`).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Simulator seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Controller variant override.
    #[arg(long, value_enum)]
    pub controller: Option<dynland::cli::Variant>,
    /// Output directory (log, plot).
    #[arg(long, default_value = "out")]
    pub out: PathBuf,
    /// Wall-time limit of the flight, s.
    #[arg(long, default_value_t = 90.0)]
    pub time_limit_s: f64,
    /// Print the outcome as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Fly real PX4 SITL firmware inside the simulated world: DIR is a PX4 source tree with
    /// `build/px4_sitl_default` (built by you, outside this repo). PX4 gets dynland's airframe
    /// (`sitl/px4/`) and a fresh working directory under `--out`; dynland-sitl is its simulator
    /// (`--px4-sim`). PX4's ports: 4560 + n, 14540 + n for instance n.
    #[arg(long, value_name = "DIR")]
    pub px4: Option<PathBuf>,
    /// PX4 instance with `--px4`.
    #[arg(long, default_value_t = 0)]
    pub px4_instance: u16,
    /// Run the demo once per seed of this range (`A..B`, B excluded), one after the other (with
    /// `--px4`: real PX4 firmware, in lockstep at wall speed); one JSON line per seed goes to
    /// `--out`/demo-seeds.jsonl and a summary is printed (landed, landing time from the first
    /// detection, wall time per run).
    #[arg(long, value_name = "A..B")]
    pub seeds: Option<String>,
}

impl Default for DemoArgs {
    /// The main job: the moving platform, seed 0, the shipped params.
    fn default() -> Self {
        Self {
            scenario: "moving".into(),
            params: None,
            seed: 0,
            controller: None,
            out: PathBuf::from("out"),
            time_limit_s: 90.0,
            json: false,
            px4: None,
            px4_instance: 0,
            seeds: None,
        }
    }
}

/// The single-threaded tokio runtime the demo's flights run on.
pub fn runtime() -> Result<tokio::runtime::Runtime, String> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("tokio runtime: {e}"))
}

/// Runs `dynland demo` and prints its outcome; `Ok(true)` when it landed.
pub fn run_cli(a: DemoArgs) -> Result<bool, String> {
    let rt = runtime()?;
    let params_file = a
        .params
        .clone()
        .unwrap_or_else(|| default_params_for(&a.scenario));
    let opts = |seed: u64| DemoOptions {
        params_file: params_file.clone(),
        scenario: a.scenario.clone(),
        seed,
        variant: a.controller.map(Into::into),
        out_dir: a.out.clone(),
        time_limit_s: a.time_limit_s,
        px4: a.px4.clone().map(|dir| Px4Run {
            dir,
            instance: a.px4_instance,
        }),
    };
    if let Some(range) = &a.seeds {
        let seeds = crate::campaign::parse_seed_range(range).map_err(|e| e.to_string())?;
        return run_seeds(&rt, seeds, &a.out, opts);
    }
    let o = rt.block_on(run(opts(a.seed))).map_err(|e| e.to_string())?;
    if a.json {
        println!("{}", serde_json::to_string(&o).map_err(|e| e.to_string())?);
        return Ok(o.landed);
    }
    let f = |v: Option<f64>, unit: &str| v.map_or("-".to_string(), |x| format!("{x:.2} {unit}"));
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
    for t in &o.app.status.transitions {
        println!("  {t}");
    }
    if let Some(l) = &o.app.vision_latency {
        println!(
            "frame to setpoint:     median {:.2} ms, p99 {:.2} ms, max {:.2} ms ({} frames)",
            l.p50_ms, l.p99_ms, l.max_ms, l.frames
        );
    }
    println!("log:                   {}", o.log.display());
    if let Some(p) = &o.plot {
        println!("plot:                  {}", p.display());
    }
    Ok(o.landed)
}

/// `dynland demo --seeds A..B`: the demo per seed, in turn; `Ok(true)` when all landed.
fn run_seeds(
    rt: &tokio::runtime::Runtime,
    seeds: std::ops::Range<u64>,
    out_dir: &Path,
    opts: impl Fn(u64) -> DemoOptions,
) -> Result<bool, String> {
    use std::io::Write;
    std::fs::create_dir_all(out_dir).map_err(|e| format!("{}: {e}", out_dir.display()))?;
    let jsonl = out_dir.join("demo-seeds.jsonl");
    let mut file =
        std::fs::File::create(&jsonl).map_err(|e| format!("{}: {e}", jsonl.display()))?;
    let mut landed = 0usize;
    let mut times = Vec::new();
    let mut walls = Vec::new();
    let mut sims = Vec::new();
    let mut failures: Vec<String> = Vec::new();
    let n = seeds.end.saturating_sub(seeds.start);
    for seed in seeds {
        let t0 = std::time::Instant::now();
        let r = rt.block_on(run(opts(seed)));
        let wall_s = t0.elapsed().as_secs_f64();
        let line = match r {
            Ok(o) => {
                let sim_s = o.sim.get("sim_time_s").and_then(|v| v.as_f64());
                if o.landed {
                    landed += 1;
                    times.extend(o.landing_time_s);
                } else {
                    failures.push(format!(
                        "seed {seed}: {} ({}; app: {:?})",
                        o.sim.get("outcome").and_then(|v| v.as_str()).unwrap_or("?"),
                        o.sim
                            .get("crash_reason")
                            .and_then(|v| v.as_str())
                            .unwrap_or("-"),
                        o.app.end
                    ));
                }
                walls.push(wall_s);
                sims.extend(sim_s);
                serde_json::json!({"seed": seed, "wall_s": wall_s, "demo": o})
            }
            Err(e) => {
                failures.push(format!("seed {seed}: error: {e}"));
                serde_json::json!({"seed": seed, "wall_s": wall_s, "error": e.to_string()})
            }
        };
        writeln!(file, "{line}").map_err(|e| format!("{}: {e}", jsonl.display()))?;
        eprintln!("dynland demo: seed {seed} done in {wall_s:.1} s wall ({landed} landed so far)");
    }
    let pct = |v: &mut Vec<f64>, q: f64| -> Option<f64> {
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let i = ((v.len() - 1) as f64 * q).round() as usize;
        v.get(i).copied()
    };
    let f = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.2} s"));
    let wall_sum: f64 = walls.iter().sum();
    let sim_sum: f64 = sims.iter().sum();
    println!("landed:               {landed} / {n}");
    println!(
        "landing time:         median {}, p95 {} after the first detection",
        f(pct(&mut times, 0.5)),
        f(pct(&mut times, 0.95))
    );
    println!(
        "wall time per run:    median {} (simulated / wall: {:.2})",
        f(pct(&mut walls, 0.5)),
        if wall_sum > 0.0 {
            sim_sum / wall_sum
        } else {
            0.0
        }
    );
    for l in &failures {
        println!("  {l}");
    }
    println!("per seed:             {}", jsonl.display());
    Ok(landed as u64 == n)
}
