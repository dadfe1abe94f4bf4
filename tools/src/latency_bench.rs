//! `dynland bench latency`: the networked app's camera frame to setpoint latency, measured on
//! the bundled demo (dynland-sitl streaming its camera over TCP and emulating PX4 over UDP, the
//! app in this process as `dynland fly` runs it): per frame, from the frame's arrival to the
//! first SET_ATTITUDE_TARGET sent after the control loop took its measurement, read back from
//! each flight's log (topic `/vision/latency`).

use crate::campaign::stats::quantile;
use crate::demo::{self, DemoOptions};
use dynland::log::records::{topics, LatencyRecord};
use serde::Serialize;
use std::path::PathBuf;

/// `dynland bench latency` arguments.
#[derive(clap::Args, Debug, Clone)]
pub struct BenchLatencyArgs {
    /// Scenario: static, moving, truck, badgps, fast, or a scenario file.
    #[arg(long, default_value = "moving")]
    pub scenario: String,
    /// Params file (default: the one the demo picks for the scenario).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Seeds `A..B` (B excluded), flown one after the other at wall speed.
    #[arg(long, default_value = "0..2")]
    pub seeds: String,
    /// Output directory (the flights' logs).
    #[arg(long, default_value = "out/bench-latency")]
    pub out: PathBuf,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Quantiles of one latency component over every frame, ms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Quantiles {
    /// Median, ms.
    pub p50_ms: f64,
    /// 90th percentile, ms.
    pub p90_ms: f64,
    /// 99th percentile, ms.
    pub p99_ms: f64,
    /// Largest, ms.
    pub max_ms: f64,
}

impl Quantiles {
    fn of(v: &[f64]) -> Option<Self> {
        Some(Self {
            p50_ms: quantile(v, 0.5)?,
            p90_ms: quantile(v, 0.9)?,
            p99_ms: quantile(v, 0.99)?,
            max_ms: quantile(v, 1.0)?,
        })
    }
}

/// The bench's result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LatencyBench {
    /// Scenario.
    pub scenario: String,
    /// Flights.
    pub flights: usize,
    /// Flights that landed.
    pub landed: usize,
    /// Frames whose measurement reached a setpoint.
    pub frames: usize,
    /// Arrival -> setpoint sent.
    pub total: Quantiles,
    /// Arrival -> detection finished (mailbox wait and detection).
    pub detect: Quantiles,
    /// Detection finished -> the control loop took the measurement.
    pub handover: Quantiles,
    /// Taken -> the setpoint that used it was sent.
    pub control: Quantiles,
    /// Arrival -> setpoint sent, per search that gave the frame's tags (and whether the
    /// fallback decimation ran): where the tail comes from.
    pub by_search: Vec<SearchLatency>,
}

/// The total latency of the frames of one kind of search.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SearchLatency {
    /// `crop`, `grown_crop`, `gate_crop`, `full_frame` (`unknown`: a log without it), with
    /// `+fallback` when the fallback decimation ran.
    pub search: String,
    /// Frames.
    pub frames: usize,
    /// Arrival -> setpoint sent.
    pub total: Quantiles,
}

/// Groups `recs` by search kind, most frames first.
fn by_search(recs: &[LatencyRecord]) -> Vec<SearchLatency> {
    let mut groups: std::collections::BTreeMap<String, Vec<f64>> = Default::default();
    for r in recs {
        let kind = r.search.map_or_else(
            || "unknown".to_string(),
            |k| {
                serde_json::to_value(k)
                    .ok()
                    .and_then(|v| v.as_str().map(str::to_string))
                    .unwrap_or_default()
            },
        );
        let key = if r.fallback {
            format!("{kind}+fallback")
        } else {
            kind
        };
        groups.entry(key).or_default().push(r.total_ms);
    }
    let mut out: Vec<SearchLatency> = groups
        .into_iter()
        .filter_map(|(search, v)| {
            Some(SearchLatency {
                search,
                frames: v.len(),
                total: Quantiles::of(&v)?,
            })
        })
        .collect();
    out.sort_by_key(|g| std::cmp::Reverse(g.frames));
    out
}

/// Runs the bench.
pub fn run(a: &BenchLatencyArgs) -> Result<LatencyBench, String> {
    let seeds = crate::campaign::parse_seed_range(&a.seeds).map_err(|e| e.to_string())?;
    let rt = demo::runtime()?;
    let params_file = a
        .params
        .clone()
        .unwrap_or_else(|| demo::default_params_for(&a.scenario));
    let mut recs: Vec<LatencyRecord> = vec![];
    let (mut flights, mut landed) = (0, 0);
    for seed in seeds {
        let o = rt
            .block_on(demo::run(DemoOptions {
                params_file: params_file.clone(),
                scenario: a.scenario.clone(),
                seed,
                variant: None,
                out_dir: a.out.clone(),
                time_limit_s: 90.0,
                px4: None,
            }))
            .map_err(|e| format!("seed {seed}: {e}"))?;
        flights += 1;
        landed += usize::from(o.landed);
        let r: Vec<(f64, LatencyRecord)> =
            dynland::log::read_topic(&o.log, topics::LATENCY).map_err(|e| e.to_string())?;
        recs.extend(r.into_iter().map(|(_, r)| r));
    }
    let col = |f: fn(&LatencyRecord) -> f64| recs.iter().map(f).collect::<Vec<f64>>();
    let none = || format!("no frame reached a setpoint in {flights} flights");
    Ok(LatencyBench {
        scenario: a.scenario.clone(),
        flights,
        landed,
        frames: recs.len(),
        total: Quantiles::of(&col(|r| r.total_ms)).ok_or_else(none)?,
        detect: Quantiles::of(&col(|r| r.detect_ms)).ok_or_else(none)?,
        handover: Quantiles::of(&col(|r| r.handover_ms)).ok_or_else(none)?,
        control: Quantiles::of(&col(|r| r.control_ms)).ok_or_else(none)?,
        by_search: by_search(&recs),
    })
}

/// Runs `dynland bench latency` and prints the result.
pub fn run_cli(a: BenchLatencyArgs) -> Result<(), String> {
    let b = run(&a)?;
    if a.json {
        println!("{}", serde_json::to_string(&b).map_err(|e| e.to_string())?);
        return Ok(());
    }
    println!(
        "camera frame -> setpoint, networked app, {} ({} flights, {} landed, {} frames)",
        b.scenario, b.flights, b.landed, b.frames
    );
    println!(
        "{:<44} {:>8} {:>8} {:>8} {:>8}",
        "ms", "p50", "p90", "p99", "max"
    );
    for (name, q) in [
        ("arrival -> SET_ATTITUDE_TARGET sent", b.total),
        ("  arrival -> detection done", b.detect),
        ("  detection done -> taken by the loop", b.handover),
        ("  taken -> setpoint sent", b.control),
    ] {
        println!(
            "{name:<44} {:>8.2} {:>8.2} {:>8.2} {:>8.2}",
            q.p50_ms, q.p90_ms, q.p99_ms, q.max_ms
        );
    }
    println!("arrival -> sent, by the search that gave the tags:");
    for g in &b.by_search {
        let q = g.total;
        let name = format!("  {} ({} frames)", g.search, g.frames);
        println!(
            "{name:<44} {:>8.2} {:>8.2} {:>8.2} {:>8.2}",
            q.p50_ms, q.p90_ms, q.p99_ms, q.max_ms
        );
    }
    Ok(())
}
