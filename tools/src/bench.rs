//! `dynland bench planner`: replan latency and minimum-time quality of the MPC planner.
//!
//! Shell-side code (reads the clock). Problems are drawn from a fixed seed with SplitMix64, so
//! the same `--seed` and `--problems` give the same problem set on every machine.

use std::time::Instant;

use dynland::estimation::PlatformState;
use dynland::planning::{
    landing_target, KinematicState, Objective, PlanInput, PlanMode, Planner, Trajectory,
    TrajectorySolver,
};
use dynland::Params;
use nalgebra::Vector2;
use nalgebra::Vector3;
use serde::Serialize;

/// SplitMix64: a tiny, well-known deterministic generator (no dependency needed here).
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [-r, r).
    fn sym(&mut self, r: f64) -> f64 {
        let u = (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        (2.0 * u - 1.0) * r
    }
    fn v3(&mut self, r: f64) -> Vector3<f64> {
        Vector3::new(self.sym(r), self.sym(r), self.sym(r))
    }
}

/// One random boundary problem: start within ±5 m, ±2 m/s, ±3 m/s²; end within ±5 m, ±1.5 m/s
/// at zero acceleration (like the planner's targets). `scale` shrinks positions and speeds
/// (used to get problems feasible at the fixed min-jerk horizon).
fn problem(rng: &mut SplitMix64, scale: f64) -> (KinematicState, KinematicState) {
    let x0 = KinematicState {
        p_ned_m: rng.v3(5.0 * scale),
        v_ned_mps: rng.v3(2.0 * scale),
        a_ned_mps2: rng.v3(3.0 * scale),
    };
    let xf = KinematicState {
        p_ned_m: rng.v3(5.0 * scale),
        v_ned_mps: rng.v3(1.5 * scale),
        a_ned_mps2: Vector3::zeros(),
    };
    (x0, xf)
}

/// Ruckig's time-optimal synchronised duration (velocity limit effectively off), s.
fn ruckig_duration_s(
    x0: &KinematicState,
    xf: &KinematicState,
    a_max: f64,
    j_max: f64,
    dt: f64,
) -> Option<f64> {
    use rsruckig::prelude::*;
    let mut inp = InputParameter::<3>::new(None);
    for i in 0..3 {
        inp.current_position[i] = x0.p_ned_m[i];
        inp.current_velocity[i] = x0.v_ned_mps[i];
        inp.current_acceleration[i] = x0.a_ned_mps2[i];
        inp.target_position[i] = xf.p_ned_m[i];
        inp.target_velocity[i] = xf.v_ned_mps[i];
        inp.target_acceleration[i] = xf.a_ned_mps2[i];
        inp.max_velocity[i] = 1e4;
        inp.max_acceleration[i] = a_max;
        inp.max_jerk[i] = j_max;
    }
    let mut otg = Ruckig::<3, IgnoreErrorHandler>::new(None, dt);
    let mut traj = rsruckig::prelude::Trajectory::<3>::new(None);
    otg.calculate(&inp, &mut traj).ok()?;
    Some(traj.get_duration())
}

/// The benchmark result (one JSON object with `--json`).
#[derive(Debug, Serialize)]
pub struct PlannerBench {
    /// Problems in the set.
    pub problems: usize,
    /// Seed of the set.
    pub seed: u64,
    /// Step, s.
    pub dt_s: f64,
    /// Fixed horizon of the min-jerk replans, steps.
    pub min_jerk_steps: usize,
    /// Min-jerk replan (3 axis QPs + trajectory), median, µs.
    pub replan_min_jerk_p50_us: f64,
    /// Min-jerk replan, 99th percentile, µs.
    pub replan_min_jerk_p99_us: f64,
    /// Min-time replan from scratch (analytic guess, search, tie-break), median, µs.
    pub replan_min_time_p50_us: f64,
    /// Min-time replan from scratch, 99th percentile, µs.
    pub replan_min_time_p99_us: f64,
    /// Min-jerk replan, best of the repeats per problem (filters preemption by other
    /// processes on a shared machine), median over problems, µs.
    pub replan_min_jerk_best_p50_us: f64,
    /// Same, 99th percentile over problems, µs.
    pub replan_min_jerk_best_p99_us: f64,
    /// Min-time replan from scratch, best of the repeats per problem, median, µs.
    pub replan_min_time_best_p50_us: f64,
    /// Same, 99th percentile over problems, µs.
    pub replan_min_time_best_p99_us: f64,
    /// 1-minute load average when the run ended (other processes on the machine).
    pub load_average_1min: f64,
    /// Min-time replan one step along the previous plan with its N − 1 as hint, median, µs.
    pub replan_min_time_warm_p50_us: f64,
    /// Same, 99th percentile, µs.
    pub replan_min_time_warm_p99_us: f64,
    /// Mean single-axis QPs per cold min-time replan.
    pub min_time_qp_solves_mean: f64,
    /// Mean single-axis QPs per warm min-time replan.
    pub min_time_warm_qp_solves_mean: f64,
    /// Median of N dt / T_ruckig over the set.
    pub min_time_vs_ruckig_ratio: f64,
    /// Largest (N dt − T_ruckig) / dt over the set.
    pub min_time_excess_steps_max: f64,
    /// Share of the set with N dt − T_ruckig <= dt.
    pub min_time_within_one_step_share: f64,
    /// Problems without a min-time plan up to max_steps (excluded above).
    pub min_time_failures: usize,
    /// First-use cost: building the QP for the min-jerk horizon, µs.
    pub qp_setup_us: f64,
    /// `Planner::update` in Search along the paper's moving-platform scenario, median, µs.
    pub planner_update_search_p50_us: f64,
    /// Same, 99th percentile, µs.
    pub planner_update_search_p99_us: f64,
    /// `Planner::update` in Landing (target fixed point and objective switch included), median, µs.
    pub planner_update_landing_p50_us: f64,
    /// Same, 99th percentile, µs.
    pub planner_update_landing_p99_us: f64,
    /// Failed `Planner::update` calls in that scenario.
    pub planner_update_failures: usize,
    /// The flight's minimum-time path: `Planner::update` in Landing within
    /// `min_time_switch_distance_m` of the touchdown point (seeded states behind platforms at
    /// 0-8 m/s turning up to 6 deg/s: target prediction per horizon, relative-frame Ruckig bound,
    /// the certified search), median, µs.
    pub flight_min_time_p50_us: f64,
    /// Same, 99th percentile (all samples), µs.
    pub flight_min_time_p99_us: f64,
    /// Same, best of the repeats per problem, 99th percentile over problems, µs.
    pub flight_min_time_best_p99_us: f64,
    /// Ruckig alone on the same problems (the relative-frame time-optimal duration the search
    /// starts from), median, µs.
    pub flight_ruckig_p50_us: f64,
    /// The flight path's median time over Ruckig's, same problems, same run.
    pub flight_time_over_ruckig: f64,
    /// Median N dt / T_ruckig (relative frame) of the flight's plans.
    pub flight_vs_ruckig_ratio: f64,
    /// Mean single-axis Clarabel QPs per flight min-time replan.
    pub flight_qp_solves_mean: f64,
    /// Flight replans that were not minimum time or failed (should be 0).
    pub flight_failures: usize,
    /// The three axis QPs of each flight plan's final horizon N (the one the search kept),
    /// solved by Clarabel as the flight does (built once per N, updated; closed form off),
    /// median, µs.
    pub flight_final_qps_clarabel_p50_us: f64,
    /// Same QPs by OSQP (built once per N, updated; eps 1e-7, polished), median, µs.
    pub flight_final_qps_osqp_p50_us: f64,
    /// Clarabel's median over OSQP's, same problems, same run.
    pub flight_clarabel_over_osqp: f64,
}

/// OSQP problems, one per horizon N, built on first use and updated per solve.
struct OsqpCache {
    by_steps: Vec<Option<osqp::Problem>>,
    settings: osqp::Settings,
}

impl OsqpCache {
    fn new(max_steps: usize) -> Self {
        Self {
            by_steps: (0..=max_steps).map(|_| None).collect(),
            settings: osqp::Settings::default()
                .verbose(false)
                .eps_abs(1e-7)
                .eps_rel(1e-7)
                .polish(true)
                .max_iter(100_000),
        }
    }

    /// Solves the three axis QPs of eq. 1 at `steps` from `x0` to `xf`; true when all solved.
    fn solve3(
        &mut self,
        pl: &dynland::params::PlannerParams,
        steps: usize,
        x0: &KinematicState,
        xf: &KinematicState,
    ) -> Result<bool, String> {
        use std::borrow::Cow;
        // Clarabel's CSC matrix (planning::qp's type) as OSQP's.
        macro_rules! csc {
            ($m:expr) => {
                osqp::CscMatrix {
                    nrows: $m.m,
                    ncols: $m.n,
                    indptr: Cow::Owned($m.colptr.clone()),
                    indices: Cow::Owned($m.rowval.clone()),
                    data: Cow::Owned($m.nzval.clone()),
                }
            };
        }
        let mut all = true;
        for i in 0..3 {
            let d = dynland::planning::qp::axis_qp_data(
                steps,
                pl.dt_s,
                pl.a_max_mps2,
                pl.j_max_mps3,
                [
                    x0.p_ned_m[i],
                    x0.v_ned_mps[i],
                    x0.a_ned_mps2[i],
                    xf.p_ned_m[i],
                    xf.v_ned_mps[i],
                    xf.a_ned_mps2[i],
                ],
            )?;
            let l = d.lower_bounds();
            let slot = self
                .by_steps
                .get_mut(steps)
                .ok_or_else(|| format!("horizon {steps} beyond the cache"))?;
            let prob = match slot {
                Some(p) => {
                    p.update_lin_cost(&d.q);
                    p.update_bounds(&l, &d.b);
                    p
                }
                None => slot.insert(
                    osqp::Problem::new(csc!(d.p), &d.q, csc!(d.a), &l, &d.b, &self.settings)
                        .map_err(|e| format!("OSQP setup: {e:?}"))?,
                ),
            };
            all &= prob.solve().solution().is_some();
        }
        Ok(all)
    }
}

/// Times the final-horizon QPs of the flight's plans with Clarabel (as the flight solves them)
/// and with OSQP: (Clarabel µs, OSQP µs) per problem and repeat.
fn final_qps_clarabel_vs_osqp(
    params: &Params,
    finals: &[(KinematicState, KinematicState, usize)],
    repeats: usize,
) -> Result<(Vec<f64>, Vec<f64>), String> {
    let p = &params.planner;
    let mut solver = TrajectorySolver::new(p.dt_s, p.a_max_mps2, p.j_max_mps3, p.max_steps)
        .map_err(|e| e.to_string())?;
    solver.set_closed_form_shortcut(false);
    let mut osqp = OsqpCache::new(p.max_steps);
    for (x0, xf, n) in finals {
        // First use (setup) out of the timings, for both.
        solver.prepare(*n).map_err(|e| e.to_string())?;
        osqp.solve3(p, *n, x0, xf)?;
    }
    let (mut c_us, mut o_us) = (vec![], vec![]);
    for _ in 0..repeats {
        for (x0, xf, n) in finals {
            let t = Instant::now();
            let ok = solver.is_feasible(x0, xf, *n).map_err(|e| e.to_string())?;
            c_us.push(t.elapsed().as_secs_f64() * 1e6);
            let t = Instant::now();
            let ok_o = osqp.solve3(p, *n, x0, xf)?;
            o_us.push(t.elapsed().as_secs_f64() * 1e6);
            if !ok || !ok_o {
                return Err(format!(
                    "a flight plan's final QPs at N = {n}: Clarabel {ok}, OSQP {ok_o}"
                ));
            }
        }
    }
    Ok((c_us, o_us))
}

/// The flight's minimum-time replans (see [`PlannerBench::flight_min_time_p50_us`]): per
/// problem `repeats` timed `Planner::update` calls (after a reset each) and Ruckig's duration
/// of the relative-frame problem, timed the same way. Returns (update µs, best-of-repeats µs,
/// Ruckig µs, N dt / T_r, QPs, failures).
#[allow(clippy::type_complexity)]
fn flight_min_time(
    params: &Params,
    problems: usize,
    seed: u64,
    repeats: usize,
    finals: &mut Vec<(KinematicState, KinematicState, usize)>,
) -> Result<(Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>, u64, usize), String> {
    let p = &params.planner;
    let mut planner = Planner::new(p).map_err(|e| e.to_string())?;
    for n in 2..=p.max_steps {
        planner.solver_mut().prepare(n).map_err(|e| e.to_string())?;
    }
    let mut rng = SplitMix64(seed ^ 0xF117);
    let (mut upd, mut best, mut ruck, mut ratios) = (vec![], vec![], vec![], vec![]);
    let (mut qps, mut failures) = (0u64, 0usize);
    let deck = 0.4;
    finals.clear();
    for k in 0..problems {
        let pf = PlatformState {
            p_ne_m: Vector2::new(rng.sym(5.0), rng.sym(5.0)),
            speed_mps: 4.0 + rng.sym(4.0),
            heading_rad: rng.sym(3.0),
            yaw_rate_radps: if k % 2 == 0 {
                0.0
            } else {
                rng.sym(6f64.to_radians())
            },
        };
        let td = landing_target(p, &pf, deck, 0.0);
        let dir = Vector3::new(rng.sym(1.0), rng.sym(1.0), -rng.sym(1.0).abs()).normalize();
        let r = p.min_time_switch_distance_m * 0.5 * (1.0 + rng.sym(0.9));
        let v_p = Vector3::new(pf.v_ne_mps().x, pf.v_ne_mps().y, 0.0);
        let uav = KinematicState {
            p_ned_m: td.p_ned_m + dir * r,
            v_ned_mps: v_p + Vector3::new(rng.sym(0.6), rng.sym(0.6), rng.sym(0.3)),
            a_ned_mps2: Vector3::new(rng.sym(2.0), rng.sym(2.0), rng.sym(1.0)),
        };
        let input = PlanInput {
            mode: PlanMode::Landing,
            uav,
            platform: pf,
            deck_height_m: deck,
            deck_height_sigma_m: 0.01,
        };
        let mut b = f64::INFINITY;
        let mut steps = None;
        for _ in 0..repeats {
            planner.reset();
            let t = Instant::now();
            let out = planner.update(0.0, &input);
            let us = t.elapsed().as_secs_f64() * 1e6;
            upd.push(us);
            b = b.min(us);
            if out.replanned && out.status.objective == Some(Objective::MinTime) {
                steps = Some(out.status.steps);
                qps += u64::from(out.status.qp_solves);
            }
        }
        best.push(b);
        let Some(n) = steps else {
            failures += 1;
            continue;
        };
        // Ruckig on the same problem, as the search's bound sees it.
        let mut x0 = uav;
        x0.a_ned_mps2 = x0.a_ned_mps2.map(|a| a.clamp(-p.a_max_mps2, p.a_max_mps2));
        let x0_rel = KinematicState {
            v_ned_mps: x0.v_ned_mps - v_p,
            ..x0
        };
        let xf = landing_target(p, &pf, deck, p.latency_s);
        let xf_rel = KinematicState {
            v_ned_mps: xf.v_ned_mps - v_p,
            ..xf
        };
        let mut tr = None;
        for _ in 0..repeats {
            let t = Instant::now();
            tr = ruckig_duration_s(&x0_rel, &xf_rel, p.a_max_mps2, p.j_max_mps3, p.dt_s);
            ruck.push(t.elapsed().as_secs_f64() * 1e6);
        }
        if let Some(tr) = tr {
            ratios.push(n as f64 * p.dt_s / tr);
        }
        finals.push((
            x0,
            landing_target(p, &pf, deck, p.latency_s + n as f64 * p.dt_s),
            n,
        ));
    }
    Ok((upd, best, ruck, ratios, qps, failures))
}

/// Closed-loop-free replay of the paper's moving experiment (quad at (−1.5, 2.7, −0.9) m NED,
/// ground vehicle at (−3.9, 0.1) m, 1 m/s, −4 deg/s): the UAV follows its plan exactly, a replan
/// every dt; Search for 2 s, then Landing until the plan is shorter than 3 steps. Returns the
/// update times (µs) per mode and the failure count.
fn planner_scenario(params: &Params) -> Result<(Vec<f64>, Vec<f64>, usize), String> {
    let p = &params.planner;
    let mut planner = Planner::new(p).map_err(|e| e.to_string())?;
    for n in 2..=p.max_steps {
        planner.solver_mut().prepare(n).map_err(|e| e.to_string())?;
    }
    let platform0 = PlatformState {
        p_ne_m: Vector2::new(-3.9, 0.1),
        speed_mps: 1.0,
        heading_rad: 0.0,
        yaw_rate_radps: -4f64.to_radians(),
    };
    let mut uav = KinematicState::at_rest(Vector3::new(-1.5, 2.7, -0.9));
    let (mut search, mut landing, mut failures) = (Vec::new(), Vec::new(), 0usize);
    let dt = p.dt_s;
    for k in 0..400 {
        let now = k as f64 * dt;
        let mode = if now < 2.0 {
            PlanMode::Search
        } else {
            PlanMode::Landing
        };
        let input = PlanInput {
            mode,
            uav,
            platform: platform0.predict(now),
            deck_height_m: params.platform.deck_height_m,
            // The deck measured by the tags (a few mm): no Search margin to speak of.
            deck_height_sigma_m: 0.0,
        };
        let t = Instant::now();
        let out = planner.update(now, &input);
        let us = t.elapsed().as_secs_f64() * 1e6;
        if !out.replanned {
            failures += 1;
        }
        match mode {
            PlanMode::Search | PlanMode::Hover => search.push(us),
            PlanMode::Landing | PlanMode::Descend => landing.push(us),
        }
        let Some(traj) = out.trajectory else { break };
        if mode == PlanMode::Landing && traj.t_end_s() - now < 3.0 * dt {
            break;
        }
        if let Some(s) = traj.sample(now + dt) {
            uav = KinematicState {
                p_ned_m: s.p_ned_m,
                v_ned_mps: s.v_ned_mps,
                a_ned_mps2: s.a_ned_mps2,
            };
        }
    }
    Ok((sorted(search), sorted(landing), failures))
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Per problem, the smallest of its `repeats` samples, for samples stored pass by pass
/// (`problems` samples per pass).
fn best_of(samples: &[f64], problems: usize, repeats: usize) -> Vec<f64> {
    (0..problems)
        .map(|i| {
            (0..repeats)
                .filter_map(|r| samples.get(r * problems + i))
                .copied()
                .fold(f64::INFINITY, f64::min)
        })
        .collect()
}

fn sorted(mut v: Vec<f64>) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    v
}

/// Runs the benchmark: `problems` seeded problems, each timed `repeats` times after a warm-up.
pub fn run(problems: usize, seed: u64) -> Result<PlannerBench, String> {
    let params = Params::defaults().map_err(|e| e.to_string())?;
    let p = &params.planner;
    let (dt, a_max, j_max) = (p.dt_s, p.a_max_mps2, p.j_max_mps3);
    let n_mj = 40;
    let repeats = 5;
    let mut solver =
        TrajectorySolver::new(dt, a_max, j_max, p.max_steps).map_err(|e| e.to_string())?;
    let t = Instant::now();
    solver.prepare(n_mj).map_err(|e| e.to_string())?;
    let qp_setup_us = t.elapsed().as_secs_f64() * 1e6;
    // Build every QP once so that first-use setup is not in the replan timings.
    for n in 2..=p.max_steps {
        solver.prepare(n).map_err(|e| e.to_string())?;
    }
    let mut out = Trajectory::with_capacity(dt, p.max_steps);

    // Min-jerk at N = 40: problems scaled down until feasible at 40 steps.
    let mut rng = SplitMix64(seed ^ 0x6D6A);
    let mut mj_set = Vec::with_capacity(problems);
    while mj_set.len() < problems {
        let (x0, xf) = problem(&mut rng, 0.3);
        if solver.is_feasible(&x0, &xf, n_mj).unwrap_or(false) {
            mj_set.push((x0, xf));
        }
    }
    let mut mj_us = Vec::with_capacity(problems * repeats);
    for _ in 0..repeats {
        for (x0, xf) in &mj_set {
            let t = Instant::now();
            let r = solver.solve_into(
                x0,
                xf,
                Objective::MinJerk { steps: n_mj },
                None,
                0.0,
                &mut out,
            );
            mj_us.push(t.elapsed().as_secs_f64() * 1e6);
            r.map_err(|e| e.to_string())?;
        }
    }

    // Min time on the full-size set, cold and warm, and against Ruckig.
    let mut rng = SplitMix64(seed);
    let set: Vec<_> = (0..problems).map(|_| problem(&mut rng, 1.0)).collect();
    let mut mt_us = Vec::new();
    let mut warm_us = Vec::new();
    let (mut solves, mut warm_solves, mut n_ok, mut n_warm) = (0u64, 0u64, 0usize, 0usize);
    let mut ratios = Vec::new();
    let mut excess_max: f64 = f64::NEG_INFINITY;
    let mut within = 0usize;
    let mut failures = 0usize;
    for (x0, xf) in &set {
        let mut steps = None;
        for _ in 0..repeats {
            let t = Instant::now();
            let r = solver.solve_into(x0, xf, Objective::MinTime, None, 0.0, &mut out);
            mt_us.push(t.elapsed().as_secs_f64() * 1e6);
            if let Ok(info) = r {
                solves += u64::from(info.qp_solves);
                n_ok += 1;
                steps = Some(info.steps);
            }
        }
        let Some(n) = steps else {
            failures += 1;
            continue;
        };
        if let Some(tr) = ruckig_duration_s(x0, xf, a_max, j_max, dt) {
            let nd = n as f64 * dt;
            ratios.push(nd / tr);
            let ex = (nd - tr) / dt;
            excess_max = excess_max.max(ex);
            if ex <= 1.0 + 1e-9 {
                within += 1;
            }
        }
        // Warm: replan from the state one step along the plan, hint N − 1.
        if n > 3 {
            if let Some(x1) = out.knots().get(1).copied() {
                let mut out2 = Trajectory::with_capacity(dt, p.max_steps);
                for _ in 0..repeats {
                    let t = Instant::now();
                    let r =
                        solver.solve_into(&x1, xf, Objective::MinTime, Some(n - 1), 0.0, &mut out2);
                    warm_us.push(t.elapsed().as_secs_f64() * 1e6);
                    if let Ok(info) = r {
                        warm_solves += u64::from(info.qp_solves);
                        n_warm += 1;
                    }
                }
            }
        }
    }
    let mj_best = sorted(best_of(&mj_us, problems, repeats));
    // Min-time samples are stored problem by problem: `repeats` consecutive samples each.
    let mt_best = sorted(
        mt_us
            .chunks(repeats)
            .map(|c| c.iter().copied().fold(f64::INFINITY, f64::min))
            .collect(),
    );
    let (search_us, landing_us, update_failures) = planner_scenario(&params)?;
    let mut finals = Vec::with_capacity(problems);
    let (fl_us, fl_best, fl_ruckig, fl_ratios, fl_qps, fl_failures) =
        flight_min_time(&params, problems, seed, repeats, &mut finals)?;
    let (cl_us, os_us) = final_qps_clarabel_vs_osqp(&params, &finals, repeats)?;
    let (cl_us, os_us) = (sorted(cl_us), sorted(os_us));
    let (fl_us, fl_best, fl_ruckig, fl_ratios) = (
        sorted(fl_us),
        sorted(fl_best),
        sorted(fl_ruckig),
        sorted(fl_ratios),
    );
    let fl_ok = (problems - fl_failures).max(1) * repeats;
    let mj = sorted(mj_us);
    let mt = sorted(mt_us);
    let wm = sorted(warm_us);
    let ratios = sorted(ratios);
    let n_rat = ratios.len().max(1) as f64;
    Ok(PlannerBench {
        problems,
        seed,
        dt_s: dt,
        min_jerk_steps: n_mj,
        replan_min_jerk_p50_us: quantile(&mj, 0.5),
        replan_min_jerk_p99_us: quantile(&mj, 0.99),
        replan_min_time_p50_us: quantile(&mt, 0.5),
        replan_min_time_p99_us: quantile(&mt, 0.99),
        replan_min_jerk_best_p50_us: quantile(&mj_best, 0.5),
        replan_min_jerk_best_p99_us: quantile(&mj_best, 0.99),
        replan_min_time_best_p50_us: quantile(&mt_best, 0.5),
        replan_min_time_best_p99_us: quantile(&mt_best, 0.99),
        load_average_1min: std::fs::read_to_string("/proc/loadavg")
            .ok()
            .and_then(|s| s.split_whitespace().next().and_then(|x| x.parse().ok()))
            .unwrap_or(f64::NAN),
        replan_min_time_warm_p50_us: quantile(&wm, 0.5),
        replan_min_time_warm_p99_us: quantile(&wm, 0.99),
        min_time_qp_solves_mean: solves as f64 / n_ok.max(1) as f64,
        min_time_warm_qp_solves_mean: warm_solves as f64 / n_warm.max(1) as f64,
        min_time_vs_ruckig_ratio: quantile(&ratios, 0.5),
        min_time_excess_steps_max: excess_max,
        min_time_within_one_step_share: within as f64 / n_rat,
        min_time_failures: failures,
        qp_setup_us,
        planner_update_search_p50_us: quantile(&search_us, 0.5),
        planner_update_search_p99_us: quantile(&search_us, 0.99),
        planner_update_landing_p50_us: quantile(&landing_us, 0.5),
        planner_update_landing_p99_us: quantile(&landing_us, 0.99),
        planner_update_failures: update_failures,
        flight_min_time_p50_us: quantile(&fl_us, 0.5),
        flight_min_time_p99_us: quantile(&fl_us, 0.99),
        flight_min_time_best_p99_us: quantile(&fl_best, 0.99),
        flight_ruckig_p50_us: quantile(&fl_ruckig, 0.5),
        flight_time_over_ruckig: quantile(&fl_us, 0.5) / quantile(&fl_ruckig, 0.5),
        flight_vs_ruckig_ratio: quantile(&fl_ratios, 0.5),
        flight_qp_solves_mean: fl_qps as f64 / fl_ok as f64,
        flight_failures: fl_failures,
        flight_final_qps_clarabel_p50_us: quantile(&cl_us, 0.5),
        flight_final_qps_osqp_p50_us: quantile(&os_us, 0.5),
        flight_clarabel_over_osqp: quantile(&cl_us, 0.5) / quantile(&os_us, 0.5),
    })
}

/// Prints the result as a readable table.
pub fn print_table(b: &PlannerBench) {
    println!(
        "planner benchmark: {} problems, seed {}, dt {} s",
        b.problems, b.seed, b.dt_s
    );
    println!("{:<44} {:>10} {:>10}", "replan", "p50 us", "p99 us");
    println!(
        "{:<44} {:>10.1} {:>10.1}",
        format!("min jerk, N = {}", b.min_jerk_steps),
        b.replan_min_jerk_p50_us,
        b.replan_min_jerk_p99_us
    );
    println!(
        "{:<44} {:>10.1} {:>10.1}",
        "min time, cold (search included)", b.replan_min_time_p50_us, b.replan_min_time_p99_us
    );
    println!(
        "{:<44} {:>10.1} {:>10.1}",
        format!("min jerk, N = {}, best of 5 per problem", b.min_jerk_steps),
        b.replan_min_jerk_best_p50_us,
        b.replan_min_jerk_best_p99_us
    );
    println!(
        "{:<44} {:>10.1} {:>10.1}",
        "min time, cold, best of 5 per problem",
        b.replan_min_time_best_p50_us,
        b.replan_min_time_best_p99_us
    );
    println!(
        "{:<44} {:>10.1} {:>10.1}",
        "min time, warm (hint = previous N - 1)",
        b.replan_min_time_warm_p50_us,
        b.replan_min_time_warm_p99_us
    );
    println!(
        "QPs per min-time replan: cold {:.2}, warm {:.2}; QP setup (first use, N = {}): {:.0} us",
        b.min_time_qp_solves_mean, b.min_time_warm_qp_solves_mean, b.min_jerk_steps, b.qp_setup_us
    );
    println!(
        "{:<44} {:>10.1} {:>10.1}",
        "Planner::update, Search (paper scenario)",
        b.planner_update_search_p50_us,
        b.planner_update_search_p99_us
    );
    println!(
        "{:<44} {:>10.1} {:>10.1}",
        "Planner::update, Landing (paper scenario)",
        b.planner_update_landing_p50_us,
        b.planner_update_landing_p99_us
    );
    println!(
        "Planner::update failures in the scenario: {}",
        b.planner_update_failures
    );
    println!(
        "{:<44} {:>10.1} {:>10.1}",
        "flight min time: Planner::update by the deck",
        b.flight_min_time_p50_us,
        b.flight_min_time_p99_us
    );
    println!(
        "  best of 5 per problem p99 {:.1} us; Ruckig alone p50 {:.1} us (flight / Ruckig {:.1}x); N dt / T_ruckig median {:.4}; QPs {:.2}; failures {}",
        b.flight_min_time_best_p99_us,
        b.flight_ruckig_p50_us,
        b.flight_time_over_ruckig,
        b.flight_vs_ruckig_ratio,
        b.flight_qp_solves_mean,
        b.flight_failures
    );
    println!(
        "  its final-N QPs (3 axes): Clarabel p50 {:.1} us, OSQP p50 {:.1} us (Clarabel / OSQP {:.2})",
        b.flight_final_qps_clarabel_p50_us,
        b.flight_final_qps_osqp_p50_us,
        b.flight_clarabel_over_osqp
    );
    println!("1-min load average at the end: {:.2}", b.load_average_1min);
    println!(
        "min time vs Ruckig: median N dt / T = {:.4}, max excess {:.3} dt, within 1 dt {:.1} %, failures {}",
        b.min_time_vs_ruckig_ratio,
        b.min_time_excess_steps_max,
        100.0 * b.min_time_within_one_step_share,
        b.min_time_failures
    );
}

/// Runs `dynland bench planner` and prints a table or one JSON object.
pub fn run_cli(problems: usize, seed: u64, json: bool) -> Result<(), String> {
    let b = run(problems, seed)?;
    if json {
        println!("{}", serde_json::to_string(&b).map_err(|e| e.to_string())?);
    } else {
        print_table(&b);
    }
    Ok(())
}
