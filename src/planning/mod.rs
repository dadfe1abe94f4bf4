//! MPC trajectory planner (paper II-B, eq. 1).
//!
//! Eq. 1: min Σ_t ℓ(ū, d)\[t\] s.t. x\[t+1\] = A x\[t\] + B ū\[t\], |a\[t\]|∞ <= a_max, |ū\[t\]|∞ <= j_max,
//! x\[0\] = x0, x\[N\] = xf, with x = [p, v, a] per axis (triple integrator, jerk ū held over dt).
//! Objectives: minimum jerk ℓ = ‖ū‖² at a given N, and minimum time = the smallest feasible N
//! (minimum jerk at that N as the tie-break).
//!
//! # Formulation and why
//! - **Per axis.** The cost, bounds and dynamics are separable by axis, so the three-axis QP is
//!   exactly three single-axis QPs; N is feasible iff every axis is.
//! - **Interior accelerations as variables** ([`qp`]): ū\[k\] = (a\[k+1\] − a\[k\]) / dt, so the N − 1
//!   interior knot accelerations carry the whole plan; P is tridiagonal, the bounds are diagonal
//!   and bidiagonal rows, the terminal position/velocity are two dense rows. 39 variables and
//!   160 rows for N = 40, O(N) per interior-point iteration (Clarabel, QDLDL).
//! - **Built once.** One Clarabel solver per N, created on first use and cached; a replan only
//!   calls `update_q` (a0, af) and `update_b` (x0, xf) (presolve off).
//! - **Minimum time** ([`min_time`], [`solver`]): an analytic lower bound (double integrator with
//!   |a| <= a_max, and |Δa| / j_max) gives N_lb; the first guess is N_lb plus one jerk ramp
//!   a_max / j_max, or — when replanning — the previous plan's N minus the steps elapsed. From the
//!   guess the search gallops (1, 2, 4, … steps) to bracket the feasibility boundary and bisects;
//!   the hardest axis is tried first so an infeasible N usually costs one QP. The result N is
//!   feasible and N − 1 is not (or N = N_lb).
//! - **Status is data.** Only `Solved` and `AlmostSolved` are accepted, and each solution is
//!   re-checked against every bound and the terminal state (`BOUND_REL_TOL`, `TERMINAL_ABS_TOL`
//!   in [`solver`]); otherwise the previous plan is kept and [`PlannerStatus`] says why.
//!
//! - **Closed form first.** Per axis, the minimiser under the two terminal equalities only is
//!   O(N) from precomputed tridiagonal solves ([`qp`]); if it satisfies every bound it *is* the
//!   QP optimum (it minimises over a superset of the feasible set and lies in it), otherwise
//!   Clarabel solves the QP. Far from the bounds (long min-jerk horizons) this skips Clarabel.
//!
//! # Measured (release, this 2-core machine, shared: 1-min load average 7–9 during the runs)
//! `cargo run --release -- bench planner --json` (200 seeded problems, dt = 0.05 s, N = 40 for
//! min jerk, defaults' a_max = 4 m/s², j_max = 12 m/s³); ranges over three runs:
//!
//! | replan | p50 | p99 (all samples) | p99 (best of 5 per problem) |
//! |---|---|---|---|
//! | min jerk, N = 40, 3 axes | 125–200 µs | 1.7–8.4 ms | 0.33–0.53 ms |
//! | min time, search included, cold | 520–640 µs | 5.3–12.7 ms | 1.06–1.25 ms |
//! | `Planner::update`, Search (paper's moving scenario) | 290–430 µs | 4.7–8.6 ms | – |
//! | `Planner::update`, Landing (same scenario) | 11–14 µs | 0.35–0.36 ms | – |
//!
//! The all-sample p99 is scheduler preemption by the other builds on the 2 cores (best-of-5
//! removes it). A cold min-time replan uses 1.5 Clarabel QPs on average (Ruckig seed; 8.3 with
//! the simple seed, which took ~10 ms). Before: iterative refinement on (about half of each
//! solve in the profile) and a simple-bound seed gave a ~10 ms median min-time replan.
//! Minimum time vs Ruckig over the 200 problems: median N dt / T_ruckig = 1.0092, largest
//! excess 1.025 dt, 98.5 % within one dt. `cargo bench --bench planner` (criterion, means):
//! min jerk N = 40 Clarabel only 1.17 ms, planner path (closed form, then Clarabel) 0.29 ms,
//! OSQP 0.6 (eps 1e-7, polished) 1.30 ms; min time cold 1.14 ms; objective Clarabel vs OSQP
//! max relative difference 2.2e-9 over 50 problems.
//!
//! # Ruckig
//! The time-optimal reference is the pure-Rust port `rsruckig` 3.0.1 (maintained, v3 in 2025).
//! The upstream author's crate `ruckig` 0.17.3 wraps the C++ library and is faithful by
//! construction, but needs C++20 `<format>` (GCC >= 13): it does not build with Debian 12's
//! GCC 12. `rsruckig`'s durations matched upstream Ruckig (its official Python binding 0.19.4)
//! on 1000 seeded 3-DoF problems to 6.7e-16 s (an offline check, not part of the tests); a unit
//! test checks it against the closed-form rest-to-rest duration.
//!
//! # Landing prediction
//! The paper predicts the tag "ahead by the compute latency". Here the touchdown point is
//! predicted ahead by the planned duration N dt (plus `latency_s`, 0 by default: the plan
//! starts at the estimate's time and the lander samples it at the autopilot's time, so the
//! compute time shifts nothing), so that x\[N\] meets the platform where it will be when the
//! plan ends. This extends the paper. Every horizon tried is
//! solved against the target predicted for itself, and the first horizon comes from the
//! problem seen in a frame moving with the platform (see `Planner::plan_landing`).

pub mod min_time;
pub mod qp;
pub mod solver;
pub mod targets;
pub mod trajectory;

use serde::Serialize;

pub use solver::{
    MinTimeSeed, Objective, PlanFailure, SolveInfo, TrajectorySolver, BOUND_REL_TOL,
    TERMINAL_ABS_TOL,
};
pub use targets::{hover_target, landing_target, search_target, DeckBox};
pub use trajectory::{KinematicState, Trajectory, TrajectorySample};

use crate::estimation::PlatformState;
use crate::params::{PlannerParams, SearchObjective};

/// Errors from building a [`Planner`] (solver setup). The parameters' ranges are checked in one
/// place, [`Params::validate`](crate::params::Params::validate), before the planner sees them.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// The QP for the nominal horizon could not be built.
    #[error("building the {steps}-step QP failed: {message}")]
    Setup {
        /// Horizon N.
        steps: usize,
        /// Solver message.
        message: String,
    },
}

/// The planner's mode, set by the state machine (paper II-A).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PlanMode {
    /// Fly to the predicted rendezvous behind the platform (minimum jerk, capped speed).
    Search,
    /// Fly to the touchdown point: minimum jerk far away, minimum time near.
    Landing,
    /// Baseline hover-then-descend: hold the station behind and above the touchdown point.
    Hover,
    /// Baseline hover-then-descend: slow minimum-jerk approach to the touchdown point.
    Descend,
}

/// Input of one replan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanInput {
    /// Search or Landing.
    pub mode: PlanMode,
    /// Current UAV state x0 (NED). Its acceleration is clamped to ±a_max per axis.
    pub uav: KinematicState,
    /// Platform estimate at `now_s`.
    pub platform: PlatformState,
    /// Deck height above the local origin, m (NED z of the deck = −deck_height_m).
    pub deck_height_m: f64,
    /// Standard deviation of `deck_height_m` at `now_s`, m (Search flies
    /// `planner.search_height_margin_sigma` of them higher).
    pub deck_height_sigma_m: f64,
}

/// Outcome kind of the last replan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LastPlanStatus {
    /// No replan yet.
    None,
    /// Every axis solved to full accuracy.
    Solved,
    /// Some axis `AlmostSolved`, accepted after the constraint check.
    AlmostSolved,
    /// The replan failed; see `last_failure`.
    Failed,
}

/// The planner's state for the log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlannerStatus {
    /// Outcome of the last replan.
    pub last_status: LastPlanStatus,
    /// Why the last replan failed (None when it succeeded).
    pub last_failure: Option<PlanFailure>,
    /// Mode of the last replan.
    pub mode: Option<PlanMode>,
    /// Objective of the current plan.
    pub objective: Option<Objective>,
    /// Horizon N of the current plan, steps.
    pub steps: usize,
    /// Single-axis Clarabel QPs solved in the last replan (every horizon tried included).
    pub qp_solves: u32,
    /// Interior-point iterations in the last replan.
    pub iterations: u32,
    /// Σ‖ū‖² of the current plan, m²/s⁶.
    pub cost_m2ps6: f64,
    /// Consecutive failed replans.
    pub consecutive_failures: u32,
    /// Time since the last successful replan, s (None before the first).
    pub time_since_success_s: Option<f64>,
    /// True when the output is the previous plan (or none) because the last replan failed.
    pub fallback: bool,
    /// Lead time of the target prediction, s.
    pub lead_time_s: f64,
    /// Target fixed-point residual, s.
    pub target_residual_s: f64,
}

impl PlannerStatus {
    fn initial() -> Self {
        Self {
            last_status: LastPlanStatus::None,
            last_failure: None,
            mode: None,
            objective: None,
            steps: 0,
            qp_solves: 0,
            iterations: 0,
            cost_m2ps6: 0.0,
            consecutive_failures: 0,
            time_since_success_s: None,
            fallback: false,
            lead_time_s: 0.0,
            target_residual_s: 0.0,
        }
    }
}

/// Output of one replan; borrows the planner.
#[derive(Debug, Clone, Copy)]
pub struct PlanOutput<'a> {
    /// The plan to follow: the new one, or the previous one on failure (None if there is none).
    pub trajectory: Option<&'a Trajectory>,
    /// The final state requested this replan.
    pub target: KinematicState,
    /// True when `trajectory` was computed by this replan.
    pub replanned: bool,
    /// The status after this replan.
    pub status: &'a PlannerStatus,
}

/// The stateful MPC planner block: one [`Planner::update`] per new platform estimate.
pub struct Planner {
    params: PlannerParams,
    solver: TrajectorySolver,
    current: Option<Trajectory>,
    current_mode: Option<PlanMode>,
    candidate: Trajectory,
    fallback_candidate: Trajectory,
    status: PlannerStatus,
    last_success_s: Option<f64>,
}

impl Planner {
    /// Builds the planner and the QP of the nominal horizon (others are built on first use),
    /// from validated params ([`Params::validate`](crate::params::Params::validate)).
    pub fn new(params: &PlannerParams) -> Result<Self, PlanError> {
        let mut solver = TrajectorySolver::new(
            params.dt_s,
            params.a_max_mps2,
            params.j_max_mps3,
            params.max_steps,
        )?;
        solver
            .prepare(params.horizon_steps)
            .map_err(|e| PlanError::Setup {
                steps: params.horizon_steps,
                message: e.to_string(),
            })?;
        let cap = params.max_steps;
        Ok(Self {
            params: params.clone(),
            solver,
            current: None,
            current_mode: None,
            candidate: Trajectory::with_capacity(params.dt_s, cap),
            fallback_candidate: Trajectory::with_capacity(params.dt_s, cap),
            status: PlannerStatus::initial(),
            last_success_s: None,
        })
    }

    /// Forgets the current plan and the statistics (e.g. on a mode change by the FSM to Stand By).
    pub fn reset(&mut self) {
        self.current = None;
        self.current_mode = None;
        self.status = PlannerStatus::initial();
        self.last_success_s = None;
    }

    /// The current plan, if any.
    pub fn trajectory(&self) -> Option<&Trajectory> {
        self.current.as_ref()
    }

    /// The status for the log.
    pub fn status(&self) -> &PlannerStatus {
        &self.status
    }

    /// The underlying three-axis solver (for tests and benchmarks).
    pub fn solver_mut(&mut self) -> &mut TrajectorySolver {
        &mut self.solver
    }

    /// Replans at `now_s` for `input`. On failure the previous plan is kept and reported.
    pub fn update(&mut self, now_s: f64, input: &PlanInput) -> PlanOutput<'_> {
        let a_max = self.params.a_max_mps2;
        let mut x0 = input.uav;
        x0.a_ned_mps2 = x0.a_ned_mps2.map(|a| a.clamp(-a_max, a_max));
        let (result, target, lead, residual) = self.plan_to_platform(now_s, &x0, input, input.mode);
        self.status.mode = Some(input.mode);
        self.status.lead_time_s = lead;
        self.status.target_residual_s = residual;
        let replanned = match result {
            Ok((info, from_fallback)) => {
                if from_fallback {
                    std::mem::swap(&mut self.candidate, &mut self.fallback_candidate);
                }
                match &mut self.current {
                    Some(cur) => std::mem::swap(cur, &mut self.candidate),
                    None => self.current = Some(self.candidate.clone()),
                }
                self.current_mode = Some(input.mode);
                self.last_success_s = Some(now_s);
                self.status.last_status = if info.almost_solved {
                    LastPlanStatus::AlmostSolved
                } else {
                    LastPlanStatus::Solved
                };
                self.status.last_failure = None;
                self.status.objective = Some(info.objective);
                self.status.steps = info.steps;
                self.status.cost_m2ps6 = info.cost_m2ps6;
                self.status.qp_solves = info.qp_solves;
                self.status.iterations = info.iterations;
                self.status.consecutive_failures = 0;
                self.status.fallback = false;
                true
            }
            Err(failure) => {
                self.status.last_status = LastPlanStatus::Failed;
                self.status.last_failure = Some(failure);
                self.status.consecutive_failures =
                    self.status.consecutive_failures.saturating_add(1);
                self.status.fallback = true;
                false
            }
        };
        self.status.time_since_success_s = self.last_success_s.map(|t| now_s - t);
        PlanOutput {
            trajectory: self.current.as_ref(),
            target,
            replanned,
            status: &self.status,
        }
    }

    /// Estimated minimum-time N for a target: Ruckig's bound ceil(T_r / dt) (N* or N* − 1 almost
    /// always), else the simple analytic bound.
    fn estimate_min_time_steps(&mut self, x0: &KinematicState, xf: &KinematicState) -> usize {
        let dt = self.params.dt_s;
        match self.solver.ruckig_duration_s(x0, xf) {
            Some(t) => ((t / dt - 1e-6).ceil().max(2.0) as usize).min(self.params.max_steps + 1),
            None => self.solver.min_time_lower_bound_steps(x0, xf),
        }
    }

    /// Search and Landing: a final state on the moving platform, predicted for the plan's own
    /// end, objective by mode and distance.
    ///
    /// Every candidate horizon N is solved against the target predicted for *that* horizon,
    /// x_f(now + latency + N dt) (Search: the rendezvous point behind the platform; Landing:
    /// the touchdown point), so the plan always ends where that point will be when the plan
    /// ends. A target predicted for another duration misses by v_platform times the
    /// difference: measured 0.5-1 m in a tail chase, into the plate, with a fixed point on the
    /// duration that diverged.
    ///
    /// The first N comes from Ruckig's time-optimal duration of the problem seen from a frame
    /// moving with the platform's present velocity v_p (x0' = (p0, v0 − v_p, a0),
    /// x_f' = (x_f(latency), v_f − v_p, 0)): for a platform driving straight that relative
    /// problem *is* the meeting problem (a constant-velocity frame shift keeps accelerations and
    /// jerks), so no iteration on the duration is needed. Minimum jerk (Search, and Landing
    /// beyond `min_time_switch_distance_m`) stretches it to
    /// max(horizon_steps, ceil(min_jerk_time_factor N), d' / (c dt)) with d' the distance to go
    /// in the moving frame and c `search_cruise_speed_mps` or `landing_approach_speed_mps` (a
    /// cap on the mean approach speed relative to the platform); minimum time searches from N
    /// up (galloping, then bisecting, to at most `max_steps`: the platform's turn, or an axis
    /// that must overshoot and come back, needs more than the bound sees) for the smallest
    /// feasible horizon, certified against its predecessor
    /// ([`TrajectorySolver::solve_min_time_into`]). An infeasible minimum-jerk horizon falls
    /// back to minimum time.
    /// Returns the info and whether the result sits in `fallback_candidate` (never, here).
    #[allow(clippy::type_complexity)]
    fn plan_to_platform(
        &mut self,
        now_s: f64,
        x0: &KinematicState,
        input: &PlanInput,
        mode: PlanMode,
    ) -> (
        Result<(SolveInfo, bool), PlanFailure>,
        KinematicState,
        f64,
        f64,
    ) {
        let p = self.params.clone();
        let dt = p.dt_s;
        let lat = p.latency_s;
        let target_at = |t: f64| match mode {
            PlanMode::Search => search_target(
                &p,
                &input.platform,
                input.deck_height_m,
                input.deck_height_sigma_m,
                lat + t,
            ),
            PlanMode::Landing | PlanMode::Descend => {
                landing_target(&p, &input.platform, input.deck_height_m, lat + t)
            }
            PlanMode::Hover => hover_target(&p, &input.platform, input.deck_height_m, lat + t),
        };
        let xf_lat = target_at(0.0);
        let min_jerk = match mode {
            PlanMode::Search => p.search_objective == SearchObjective::MinJerk,
            PlanMode::Hover | PlanMode::Descend => true,
            // The switch uses the UAV-tag distance d of eq. 1 now (touchdown point not
            // predicted).
            PlanMode::Landing => {
                (landing_target(&p, &input.platform, input.deck_height_m, 0.0).p_ned_m - x0.p_ned_m)
                    .norm()
                    > p.min_time_switch_distance_m
            }
        };
        let v_p = targets::platform_velocity_ned_mps(&input.platform);
        let x0_rel = KinematicState {
            v_ned_mps: x0.v_ned_mps - v_p,
            ..*x0
        };
        let xf_rel = KinematicState {
            v_ned_mps: xf_lat.v_ned_mps - v_p,
            ..xf_lat
        };
        let n_mt = self.estimate_min_time_steps(&x0_rel, &xf_rel);
        let (mut solves, mut iters) = (0, 0);
        let mut tally = |r: &Result<SolveInfo, PlanFailure>, solver: &TrajectorySolver| {
            if r.is_ok() {
                if let Some(i) = solver.last_info() {
                    solves += i.qp_solves;
                    iters += i.iterations;
                }
            }
        };
        let attempt = |this: &mut Self,
                       steps: usize,
                       tally: &mut dyn FnMut(
            &Result<SolveInfo, PlanFailure>,
            &TrajectorySolver,
        )| {
            let xf = target_at(steps as f64 * dt);
            let r = this.solver.solve_into(
                x0,
                &xf,
                Objective::MinJerk { steps },
                None,
                now_s,
                &mut this.candidate,
            );
            tally(&r, &this.solver);
            (r, xf)
        };
        let first = if min_jerk {
            let speed = match mode {
                PlanMode::Search => p.search_cruise_speed_mps,
                PlanMode::Landing | PlanMode::Hover => p.landing_approach_speed_mps,
                PlanMode::Descend => p.descent_approach_speed_mps,
            };
            let cruise = ((xf_rel.p_ned_m - x0_rel.p_ned_m).norm() / (speed * dt)).ceil() as usize;
            let n = ((p.min_jerk_time_factor * n_mt as f64).ceil() as usize)
                .max(p.horizon_steps)
                .max(cruise);
            // A station or a descent replanned from its own plan keeps that plan's end time:
            // restarting the full horizon at every replan (30 Hz with the camera) never arrives,
            // each new plan's first ticks barely moving from the last one's.
            let keep_end = matches!(mode, PlanMode::Hover | PlanMode::Descend)
                && self.status.mode == Some(mode);
            let remaining = self
                .current
                .as_ref()
                .filter(|_| keep_end)
                .map(|t| ((t.t0_s() + t.duration_s() - now_s) / dt).floor().max(0.0) as usize);
            remaining.map_or(n, |r| n.min(r.max(n_mt)))
        } else {
            n_mt
        }
        .clamp(2, p.max_steps);
        let (mut r, mut target) = attempt(self, first, &mut tally);
        let mut steps = first;
        let mut as_min_time = !min_jerk;
        if r.is_err() {
            // Minimum time (or the stretched minimum-jerk horizon was infeasible: feasibility
            // is not monotone in N): the smallest feasible N from the relative-frame bound up,
            // each N against the target predicted for itself, certified against N − 1
            // (`TrajectorySolver::solve_min_time_into`). The bound is per axis and ignores the
            // overshoot an axis needs when it starts too fast towards its end (a descent met
            // 8 cm above the touchdown point at 0.35 m/s needs 13 steps where it says 6): the
            // search gallops up from it.
            as_min_time = true;
            let lb = n_mt.clamp(2, p.max_steps);
            let guess = if lb == first && lb < p.max_steps {
                lb + 1
            } else {
                lb
            };
            let r2 = self.solver.solve_min_time_into(
                x0,
                &|n| target_at(n as f64 * dt),
                lb,
                guess,
                now_s,
                &mut self.candidate,
            );
            tally(&r2, &self.solver);
            steps = r2.as_ref().map_or(p.max_steps, |i| i.steps);
            target = target_at(steps as f64 * dt);
            r = r2;
        }
        let mut result = r.map(|mut info| {
            if as_min_time {
                info.objective = Objective::MinTime;
            }
            (info, false)
        });
        if let Ok((info, _)) = &mut result {
            info.qp_solves = solves;
            info.iterations = iters;
        }
        let lead = lat + steps as f64 * dt;
        (result, target, lead, 0.0)
    }
}

#[cfg(test)]
mod tests;
