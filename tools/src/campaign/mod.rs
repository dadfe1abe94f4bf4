//! `dynland campaign`: Monte Carlo over seeds with the in-process lockstep runner
//! ([`runner`]), on all cores, one JSON line per run and a summary ([`stats`]).
//!
//! Sharding: `--seeds A..B` runs seeds A to B - 1; `dynland campaign merge FILES...` summarises
//! the JSON-line files of several shards as one campaign.

pub mod pixels;
pub mod report;
pub mod result;
pub mod runner;
pub mod stats;

use clap::{Args, Subcommand, ValueEnum};
use dynland::params::{ControllerVariant, LandingStrategy, Params};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use result::{RunResult, TraceRow, VisionTraceRow};
use runner::{run_one, RunOptions};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

/// Controller variant on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum CliVariant {
    /// Turbulence-aware BLSC (paper).
    Turbulent,
    /// Standard BLSC (the paper's baseline).
    Standard,
}

impl From<CliVariant> for ControllerVariant {
    fn from(v: CliVariant) -> Self {
        match v {
            CliVariant::Turbulent => Self::Turbulent,
            CliVariant::Standard => Self::Standard,
        }
    }
}

/// Landing strategy on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum CliStrategy {
    /// The paper's direct landing.
    Direct,
    /// Baseline: hold station behind the platform with the tag in view, then descend slowly.
    HoverThenDescend,
}

impl From<CliStrategy> for LandingStrategy {
    fn from(v: CliStrategy) -> Self {
        match v {
            CliStrategy::Direct => Self::Direct,
            CliStrategy::HoverThenDescend => Self::HoverThenDescend,
        }
    }
}

/// `dynland campaign` arguments.
#[derive(Debug, Clone, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct CampaignArgs {
    /// `merge`: summarise JSON-line files.
    #[command(subcommand)]
    pub command: Option<CampaignCommand>,
    /// Scenario file, or `static`, `moving`, `truck`, `badgps`, `fast`.
    #[arg(long, default_value = "params/scenarios/moving.toml")]
    pub scenario: String,
    /// Params file (default: `params/<scenario>.toml` if it exists, e.g. the truck's, else
    /// `params/default.toml`).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Number of runs (seeds `seed .. seed + runs`).
    #[arg(long, default_value_t = 10)]
    pub runs: u64,
    /// First seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Seed range `A..B` (B excluded); overrides --runs and --seed.
    #[arg(long)]
    pub seeds: Option<String>,
    /// Controller variant (default: the params file's).
    #[arg(long, value_enum)]
    pub controller: Option<CliVariant>,
    /// Landing strategy (default: the params file's `planner.strategy`).
    #[arg(long, value_enum)]
    pub planner: Option<CliStrategy>,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Per-run JSON lines (default `out/campaign-<scenario>-<controller>-<A>-<B>.jsonl`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Write a per-tick CSV trace of every run (`DIR/seed-N.csv`: the app's estimate and
    /// reference next to the simulator's truth), for diagnosing failures.
    #[arg(long)]
    pub trace_dir: Option<PathBuf>,
    /// What the emulated PX4 answers for MPC_THR_HOVER (default: the simulated vehicle's true
    /// hover thrust); e.g. 0.5, PX4's default, for an uncalibrated autopilot.
    #[arg(long)]
    pub px4_hover_param: Option<f64>,
}

/// Subcommands of `dynland campaign`.
#[derive(Debug, Clone, Subcommand)]
pub enum CampaignCommand {
    /// Combine JSON-line files (from `--out` of several shards) into one summary.
    Merge {
        /// JSON-line files.
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Print the summary as one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Figures of JSON-line files, one group per file: success.png, landing_times.png,
    /// touchdown.png and report.md in `--out`.
    Report {
        /// JSON-line files (one group each, labelled by the file stem).
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Output directory.
        #[arg(long, default_value = "out/report")]
        out: PathBuf,
    },
}

/// Errors of a campaign.
#[derive(Debug, thiserror::Error)]
pub enum CampaignError {
    /// Bad arguments or configuration.
    #[error("{0}")]
    Config(String),
    /// File I/O.
    #[error("{path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// What went wrong.
        message: String,
    },
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> CampaignError {
    CampaignError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Parses `A..B` (B excluded, B > A).
pub fn parse_seed_range(s: &str) -> Result<std::ops::Range<u64>, CampaignError> {
    let bad = || CampaignError::Config(format!("--seeds `{s}`: expected A..B with A < B"));
    let (a, b) = s.split_once("..").ok_or_else(bad)?;
    let a: u64 = a.trim().parse().map_err(|_| bad())?;
    let b: u64 = b.trim().parse().map_err(|_| bad())?;
    if a >= b {
        return Err(bad());
    }
    Ok(a..b)
}

/// Loads the params (with the scenario's paper start height for Stand By, as the demo) and the
/// scenario, into run options.
pub fn load_options(
    params_file: &Path,
    scenario: &str,
    variant: Option<ControllerVariant>,
) -> Result<RunOptions, CampaignError> {
    let mut params = Params::load(params_file).map_err(|e| CampaignError::Config(e.to_string()))?;
    let path = crate::demo::scenario_path(scenario);
    if let Some(h) = crate::demo::paper_start_height(&path) {
        params.fsm.takeoff_height_m = h;
    }
    params
        .validate()
        .map_err(|e| CampaignError::Config(format!("{}: {e}", params_file.display())))?;
    let scen = dynland_sitl::Scenario::load(&path)
        .map_err(|e| CampaignError::Config(format!("{}: {e}", path.display())))?;
    let variant = variant.unwrap_or(params.control.variant);
    let opts = RunOptions::new(params, scen, variant);
    camera_matches(&opts.params.camera, &opts.camera).map_err(|e| {
        CampaignError::Config(format!(
            "{}: {e} (the app's camera calibration must match the simulated camera of {})",
            params_file.display(),
            path.display()
        ))
    })?;
    Ok(opts)
}

/// Whether the app's camera calibration (`params.camera`) is the simulated camera: the first
/// key that differs, with both values, otherwise.
pub fn camera_matches(
    app: &dynland::params::CameraParams,
    sim: &dynland_sitl::camera::CameraConfig,
) -> Result<(), String> {
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * (1.0 + a.abs().max(b.abs()));
    let pairs: [(&str, f64, f64); 7] = [
        ("width_px", f64::from(app.width_px), f64::from(sim.width_px)),
        (
            "height_px",
            f64::from(app.height_px),
            f64::from(sim.height_px),
        ),
        ("fx_px", app.fx_px, sim.fx_px),
        ("fy_px", app.fy_px, sim.fy_px),
        ("cx_px", app.cx_px, sim.cx_px),
        ("cy_px", app.cy_px, sim.cy_px),
        (
            "mount_pitch_down_deg",
            app.mount_pitch_down_rad.to_degrees(),
            sim.mount_pitch_down_deg,
        ),
    ];
    for (key, a, b) in pairs {
        if !close(a, b) {
            return Err(format!(
                "camera.{key} = {a} but the simulated camera has {b}"
            ));
        }
    }
    for k in 0..3 {
        if !close(app.mount_t_frd_m[k], sim.mount_t_frd_m[k]) {
            return Err(format!(
                "camera.mount_t_frd_m[{k}] = {} but the simulated camera has {}",
                app.mount_t_frd_m[k], sim.mount_t_frd_m[k]
            ));
        }
    }
    for k in 0..5 {
        if !close(app.distortion[k], sim.distortion[k]) {
            return Err(format!(
                "camera.distortion[{k}] = {} but the simulated camera has {}",
                app.distortion[k], sim.distortion[k]
            ));
        }
    }
    Ok(())
}

fn error_result(seed: u64, opts: &RunOptions, message: String) -> RunResult {
    let mut r = RunResult::error(
        seed,
        opts.variant.to_string(),
        opts.params.planner.strategy.to_string(),
        message,
    );
    r.scenario = opts.scenario.name.clone();
    r.config_id = opts.config_id();
    r
}

/// Runs `seeds` in parallel (one vision pipeline per rayon job split, built on its worker
/// thread); calls `each` with every finished run (any order). Returns the runs sorted by seed.
pub fn run_seeds(
    opts: &RunOptions,
    seeds: std::ops::Range<u64>,
    progress: &ProgressBar,
    each: &(dyn Fn(&RunResult) + Sync),
) -> Vec<RunResult> {
    let seeds: Vec<u64> = seeds.collect();
    let mut results: Vec<RunResult> = seeds
        .par_iter()
        .with_max_len(1)
        .map_init(
            || dynland::vision::VisionPipeline::new(&opts.params),
            |pipe, &seed| {
                let r = match pipe {
                    Ok(p) => match run_one(opts, seed, p) {
                        Ok(r) => r,
                        Err(e) => error_result(seed, opts, e.to_string()),
                    },
                    Err(e) => error_result(seed, opts, format!("vision pipeline: {e}")),
                };
                each(&r);
                progress.inc(1);
                r
            },
        )
        .collect();
    results.sort_by_key(|r| r.seed);
    results
}

fn file_stem(scenario: &str) -> String {
    crate::demo::scenario_path(scenario)
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_else(|| "scenario".into())
}

/// Runs the `dynland campaign` command line.
pub fn run_cli(args: CampaignArgs) -> Result<(), String> {
    match &args.command {
        Some(CampaignCommand::Merge { files, json }) => {
            merge(files, *json).map_err(|e| e.to_string())
        }
        Some(CampaignCommand::Report { files, out }) => report::write_report(files, out)
            .map(|paths| {
                for p in paths {
                    println!("{}", p.display());
                }
            })
            .map_err(|e| e.to_string()),
        None => run_campaign(&args).map_err(|e| e.to_string()),
    }
}

fn print_summary(s: &stats::Summary, json: bool) -> Result<(), CampaignError> {
    if json {
        let text = serde_json::to_string(s).map_err(|e| CampaignError::Config(e.to_string()))?;
        println!("{text}");
    } else {
        println!("{}", stats::summary_text(s));
    }
    Ok(())
}

fn run_campaign(args: &CampaignArgs) -> Result<(), CampaignError> {
    let params = args
        .params
        .clone()
        .unwrap_or_else(|| crate::demo::default_params_for(&args.scenario));
    let opts = load_options(&params, &args.scenario, args.controller.map(Into::into))?;
    let mut opts = opts;
    opts.trace = args.trace_dir.is_some();
    if let Some(h) = args.px4_hover_param {
        if !(h > 0.0 && h < 1.0) {
            return Err(CampaignError::Config(format!(
                "--px4-hover-param {h}: must be in (0, 1)"
            )));
        }
        opts.px4_hover_param = Some(h);
    }
    if let Some(s) = args.planner {
        opts.params.planner.strategy = s.into();
    }
    let seeds = match &args.seeds {
        Some(s) => parse_seed_range(s)?,
        None => args.seed..args.seed.saturating_add(args.runs.max(1)),
    };
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from(format!(
            "out/campaign-{}-{}-{}-{}-{}.jsonl",
            file_stem(&args.scenario),
            opts.variant,
            opts.params.planner.strategy,
            seeds.start,
            seeds.end
        ))
    });
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
    }
    let file = std::fs::File::create(&out).map_err(|e| io_err(&out, e))?;
    let writer = Mutex::new(std::io::BufWriter::new(file));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads)
        .build()
        .map_err(|e| CampaignError::Config(format!("thread pool: {e}")))?;
    let n = seeds.end - seeds.start;
    let bar = ProgressBar::new(n);
    if let Ok(style) = ProgressStyle::with_template(
        "{elapsed_precise} [{bar:40}] {pos}/{len} runs, eta {eta} {msg}",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    let write_err = Mutex::new(None::<String>);
    if let Some(dir) = &args.trace_dir {
        std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
    }
    let each = |r: &RunResult| {
        if let Some(dir) = &args.trace_dir {
            let path = dir.join(format!("seed-{}.csv", r.seed));
            let mut text = String::from(TraceRow::CSV_HEADER);
            text.push('\n');
            for row in &r.trace {
                text.push_str(&row.csv());
                text.push('\n');
            }
            let vpath = dir.join(format!("seed-{}-vision.csv", r.seed));
            let mut vtext = String::from(VisionTraceRow::CSV_HEADER);
            vtext.push('\n');
            for v in &r.vision_trace {
                vtext.push_str(&v.csv());
                vtext.push('\n');
            }
            if let Err(e) = std::fs::write(&path, text).and_then(|_| std::fs::write(&vpath, vtext))
            {
                if let Ok(mut we) = write_err.lock() {
                    *we = Some(format!("{}: {e}", path.display()));
                }
            }
        }
        let line = serde_json::to_string(r).unwrap_or_default();
        if let Ok(mut w) = writer.lock() {
            if let Err(e) = writeln!(w, "{line}").and_then(|_| w.flush()) {
                if let Ok(mut we) = write_err.lock() {
                    *we = Some(e.to_string());
                }
            }
        }
    };
    let wall0 = Instant::now();
    let results = pool.install(|| run_seeds(&opts, seeds.clone(), &bar, &each));
    let elapsed = wall0.elapsed().as_secs_f64();
    bar.finish_and_clear();
    if let Some(e) = write_err.lock().ok().and_then(|g| g.clone()) {
        return Err(io_err(&out, e));
    }
    let summary = stats::summarize(&results);
    eprintln!(
        "dynland campaign: {} runs of {} ({}) in {:.1} s wall on {} threads; runs in {}",
        results.len(),
        file_stem(&args.scenario),
        opts.variant,
        elapsed,
        pool.current_num_threads(),
        out.display()
    );
    print_summary(&summary, args.json)
}

/// Reads the runs of JSON-line files.
pub fn read_runs(files: &[PathBuf]) -> Result<Vec<RunResult>, CampaignError> {
    let mut runs = vec![];
    for f in files {
        let file = std::fs::File::open(f).map_err(|e| io_err(f, e))?;
        for (i, line) in std::io::BufReader::new(file).lines().enumerate() {
            let line = line.map_err(|e| io_err(f, e))?;
            if line.trim().is_empty() {
                continue;
            }
            let r: RunResult = serde_json::from_str(&line)
                .map_err(|e| io_err(f, format!("line {}: {e}", i + 1)))?;
            runs.push(r);
        }
    }
    Ok(runs)
}

fn merge(files: &[PathBuf], json: bool) -> Result<(), CampaignError> {
    let merged = merge_shards(files)?;
    for r in &merged.missing {
        eprintln!(
            "dynland campaign merge: warning: seeds {}..{} are in no file (a shard missing or cut short?)",
            r.start, r.end
        );
    }
    print_summary(&stats::summarize(&merged.runs), json)
}

/// Shards merged by [`merge_shards`].
#[derive(Debug, Clone, PartialEq)]
pub struct Merged {
    /// Every run, sorted by seed.
    pub runs: Vec<RunResult>,
    /// Seed ranges between the smallest and the largest seed that no file holds.
    pub missing: Vec<std::ops::Range<u64>>,
}

/// Reads the JSON-line files of a campaign's shards (e.g. one per seed range, from several
/// machines) and checks that they are one campaign: every seed at most once, and one
/// [`RunResult::config_id`] (lines without one, from before it was recorded, are not checked).
/// Errors name the file and line of both sides.
pub fn merge_shards(files: &[PathBuf]) -> Result<Merged, CampaignError> {
    struct Seen {
        file: usize,
        run: usize,
    }
    let mut runs: Vec<(RunResult, Seen)> = vec![];
    for (fi, f) in files.iter().enumerate() {
        for (li, r) in read_runs(std::slice::from_ref(f))?.into_iter().enumerate() {
            runs.push((
                r,
                Seen {
                    file: fi,
                    run: li + 1,
                },
            ));
        }
    }
    let at = |s: &Seen| format!("{} (run {})", files[s.file].display(), s.run);
    let reference = runs.iter().find(|(r, _)| !r.config_id.is_empty());
    if let Some((r0, s0)) = reference {
        if let Some((r, s)) = runs
            .iter()
            .find(|(r, _)| !r.config_id.is_empty() && r.config_id != r0.config_id)
        {
            return Err(CampaignError::Config(format!(
                "{} (scenario {}, controller {}, config {}) is not the campaign of {} (scenario {}, controller {}, config {}): only shards of one campaign (the same params, scenario, controller and options) merge",
                at(s), r.scenario, r.controller, r.config_id,
                at(s0), r0.scenario, r0.controller, r0.config_id
            )));
        }
    }
    runs.sort_by_key(|(r, s)| (r.seed, s.file, s.run));
    for w in runs.windows(2) {
        if w[0].0.seed == w[1].0.seed {
            return Err(CampaignError::Config(format!(
                "seed {} is in {} and in {}: the shards overlap (give each shard its own seed range)",
                w[0].0.seed,
                at(&w[0].1),
                at(&w[1].1)
            )));
        }
    }
    let mut missing = vec![];
    for w in runs.windows(2) {
        let (a, b) = (w[0].0.seed, w[1].0.seed);
        if b > a + 1 {
            missing.push(a + 1..b);
        }
    }
    Ok(Merged {
        runs: runs.into_iter().map(|(r, _)| r).collect(),
        missing,
    })
}
