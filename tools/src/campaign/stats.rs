//! Campaign statistics: success rate with a Wilson interval, quantiles, the summary.

use super::result::{RunOutcome, RunResult};
use serde::Serialize;

/// 95 % two-sided normal quantile.
const Z95: f64 = 1.959_963_984_540_054;

/// Wilson score interval of `successes` out of `n` at 95 %; `(0, 1)` for `n = 0`.
pub fn wilson_95(successes: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let n_f = n as f64;
    let p = successes as f64 / n_f;
    let z2 = Z95 * Z95;
    let denom = 1.0 + z2 / n_f;
    let centre = (p + z2 / (2.0 * n_f)) / denom;
    let half = Z95 * (p * (1.0 - p) / n_f + z2 / (4.0 * n_f * n_f)).sqrt() / denom;
    // The bounds are exactly 0 and 1 at the extremes; rounding would leave 1 - 1e-16.
    let lo = if successes == 0 {
        0.0
    } else {
        (centre - half).max(0.0)
    };
    let hi = if successes >= n {
        1.0
    } else {
        (centre + half).min(1.0)
    };
    (lo, hi)
}

/// Quantile `q` in [0, 1] of `values` (linear interpolation between order statistics);
/// `None` when empty. NaNs are ignored.
pub fn quantile(values: &[f64], q: f64) -> Option<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let pos = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    let frac = pos - lo as f64;
    Some(v[lo] + (v[hi] - v[lo]) * frac)
}

/// The summary of a set of runs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Runs.
    pub runs: usize,
    /// Landed runs.
    pub landed: usize,
    /// Landed / runs.
    pub success_rate: f64,
    /// 95 % Wilson interval of the success rate, lower bound.
    pub success_ci95_low: f64,
    /// 95 % Wilson interval of the success rate, upper bound.
    pub success_ci95_high: f64,
    /// Counts per outcome (landed, crashed, timeout, handed_back, ...), sorted by name.
    pub outcomes: Vec<(String, usize)>,
    /// Median landing time since the first detection (landed runs), s.
    pub landing_time_p50_s: Option<f64>,
    /// 95th percentile of the landing time, s.
    pub landing_time_p95_s: Option<f64>,
    /// Median touchdown position error (landed runs), m.
    pub touchdown_error_p50_m: Option<f64>,
    /// 95th percentile of the touchdown position error, m.
    pub touchdown_error_p95_m: Option<f64>,
    /// Median relative speed at touchdown (landed runs), m/s.
    pub touchdown_rel_speed_p50_mps: Option<f64>,
    /// Median of the first detection time, s.
    pub first_detection_p50_s: Option<f64>,
    /// Median distance vehicle - P at the first detection, m (runs that recorded it).
    pub first_detection_range_p50_m: Option<f64>,
    /// Total solver failures.
    pub solver_failures: u64,
    /// Simulated seconds per wall second of one run, summed over runs / summed wall time
    /// (per core: each run is single-threaded).
    pub realtime_factor: f64,
    /// Simulated seconds in total.
    pub sim_time_s: f64,
    /// Wall seconds spent in runs in total (all cores).
    pub wall_s: f64,
}

/// Summarises runs.
pub fn summarize(runs: &[RunResult]) -> Summary {
    let n = runs.len();
    let landed: Vec<&RunResult> = runs
        .iter()
        .filter(|r| r.outcome == RunOutcome::Landed)
        .collect();
    let (lo, hi) = wilson_95(landed.len(), n);
    let mut outcomes: Vec<(String, usize)> = vec![];
    for r in runs {
        match outcomes.iter_mut().find(|(k, _)| k == r.outcome.name()) {
            Some((_, c)) => *c += 1,
            None => outcomes.push((r.outcome.name().to_string(), 1)),
        }
    }
    outcomes.sort();
    let lt: Vec<f64> = landed.iter().filter_map(|r| r.landing_time_s).collect();
    let te: Vec<f64> = landed.iter().filter_map(|r| r.touchdown_error_m).collect();
    let tv: Vec<f64> = landed
        .iter()
        .filter_map(|r| r.touchdown_rel_speed_mps)
        .collect();
    let fd: Vec<f64> = runs.iter().filter_map(|r| r.first_detection_s).collect();
    let fr: Vec<f64> = runs
        .iter()
        .filter_map(|r| r.first_detection_range_m)
        .collect();
    let sim_time_s: f64 = runs.iter().map(|r| r.sim_time_s).sum();
    let wall_s: f64 = runs.iter().map(|r| r.wall_s).sum();
    Summary {
        runs: n,
        landed: landed.len(),
        success_rate: if n == 0 {
            0.0
        } else {
            landed.len() as f64 / n as f64
        },
        success_ci95_low: lo,
        success_ci95_high: hi,
        outcomes,
        landing_time_p50_s: quantile(&lt, 0.5),
        landing_time_p95_s: quantile(&lt, 0.95),
        touchdown_error_p50_m: quantile(&te, 0.5),
        touchdown_error_p95_m: quantile(&te, 0.95),
        touchdown_rel_speed_p50_mps: quantile(&tv, 0.5),
        first_detection_p50_s: quantile(&fd, 0.5),
        first_detection_range_p50_m: quantile(&fr, 0.5),
        solver_failures: runs.iter().map(|r| r.solver_failures).sum(),
        realtime_factor: if wall_s > 0.0 {
            sim_time_s / wall_s
        } else {
            0.0
        },
        sim_time_s,
        wall_s,
    }
}

/// The summary as human-readable lines.
pub fn summary_text(s: &Summary) -> String {
    let f = |v: Option<f64>, unit: &str| match v {
        Some(x) => format!("{x:.2} {unit}"),
        None => "-".into(),
    };
    let outcomes: Vec<String> = s.outcomes.iter().map(|(k, c)| format!("{k} {c}")).collect();
    format!(
        "runs: {}  ({})\nsuccess: {:.1} % (95 % CI {:.1} - {:.1} %)\nlanding time since first detection: median {}, p95 {}\ntouchdown error: median {}, p95 {}; relative speed median {}\nfirst detection: median {} at {} from the platform\nsolver failures: {}\nrealtime factor per core: {:.1}x ({:.0} s simulated in {:.0} s of run time)",
        s.runs,
        outcomes.join(", "),
        100.0 * s.success_rate,
        100.0 * s.success_ci95_low,
        100.0 * s.success_ci95_high,
        f(s.landing_time_p50_s, "s"),
        f(s.landing_time_p95_s, "s"),
        f(s.touchdown_error_p50_m, "m"),
        f(s.touchdown_error_p95_m, "m"),
        f(s.touchdown_rel_speed_p50_mps, "m/s"),
        f(s.first_detection_p50_s, "s"),
        f(s.first_detection_range_p50_m, "m"),
        s.solver_failures,
        s.realtime_factor,
        s.sim_time_s,
        s.wall_s,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_known_values() {
        // 8 of 10: Wilson 95 % = (0.490, 0.943).
        let (lo, hi) = wilson_95(8, 10);
        assert!((lo - 0.4902).abs() < 1e-3, "{lo}");
        assert!((hi - 0.9433).abs() < 1e-3, "{hi}");
        let (lo, hi) = wilson_95(10, 10);
        assert!(lo > 0.69 && lo < 0.73 && hi == 1.0, "{lo} {hi}");
        assert_eq!(wilson_95(0, 0), (0.0, 1.0));
    }

    #[test]
    fn quantiles_interpolate() {
        let v = [4.0, 1.0, 3.0, 2.0, f64::NAN];
        assert_eq!(quantile(&v, 0.0), Some(1.0));
        assert_eq!(quantile(&v, 0.5), Some(2.5));
        assert_eq!(quantile(&v, 1.0), Some(4.0));
        assert_eq!(quantile(&[], 0.5), None);
    }
}
