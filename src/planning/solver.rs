//! The three-axis eq. 1 solver: per-axis QPs cached by N, constraint checks, minimum-time search.
//!
//! The axes are decoupled in eq. 1 (the cost Σ‖ū‖² is a sum over axes, the bounds are per axis
//! because of the inf-norm, the dynamics are per axis), so for a given N the three-axis QP is
//! solved exactly by three single-axis QPs, and N is feasible iff it is feasible on every axis.

use nalgebra::Vector3;
use serde::Serialize;

use super::min_time::axis_lower_bound_s;
use super::qp::{AxisBoundary, AxisOutcome, AxisQp, Limits};
use super::trajectory::{KinematicState, Trajectory};
use super::PlanError;

/// Relative tolerance on the bounds in the post-solve check: |a| <= a_max (1 + 1e-6) and
/// |ū| <= j_max (1 + 1e-6). Clarabel stops at a 1e-8 feasibility residual relative to
/// max(1, ‖b‖∞) of the equilibrated problem; 1e-6 leaves two orders of margin for ‖b‖ up to 100
/// and is far below anything the vehicle could feel.
pub const BOUND_REL_TOL: f64 = 1e-6;

/// Absolute tolerance on the terminal condition x\[N\] = xf in the post-solve check (m, m/s), for
/// the same reason as [`BOUND_REL_TOL`]; a\[N\] = af holds exactly (it is data in the QP).
pub const TERMINAL_ABS_TOL: f64 = 1e-6;

/// What the planner optimises (paper II-B).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    /// Minimum jerk Σ‖ū\[k\]‖² at a fixed horizon of `steps` steps.
    MinJerk {
        /// Horizon N, steps.
        steps: usize,
    },
    /// Minimum time: the smallest feasible N, then minimum jerk at that N as the tie-break.
    MinTime,
}

/// Why a solve produced no plan (data, not a panic).
#[derive(Debug, Clone, PartialEq, thiserror::Error, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum PlanFailure {
    /// A boundary state is not finite or its final acceleration breaks the bound.
    #[error("invalid boundary state: {what}")]
    InvalidBoundary {
        /// What is wrong.
        what: String,
    },
    /// The requested horizon is outside [2, max_steps].
    #[error("horizon of {steps} steps is outside [2, {max_steps}]")]
    HorizonOutOfRange {
        /// Requested N.
        steps: usize,
        /// Largest N allowed.
        max_steps: usize,
    },
    /// No N up to `max_steps` is feasible (minimum time).
    #[error(
        "no feasible horizon up to {max_steps} steps (analytic lower bound {lower_bound_steps})"
    )]
    NoFeasibleHorizon {
        /// Analytic lower bound on N.
        lower_bound_steps: usize,
        /// Largest N searched.
        max_steps: usize,
    },
    /// The QP at a fixed N is infeasible (proved by the solver, or its result failed the check).
    #[error("the {steps}-step QP is infeasible on axis {axis} ({detail})")]
    Infeasible {
        /// Horizon N.
        steps: usize,
        /// Axis 0 = north, 1 = east, 2 = down.
        axis: usize,
        /// Solver status or the violated check.
        detail: String,
    },
    /// A solver could not be built.
    #[error("building the {steps}-step QP failed: {message}")]
    Setup {
        /// Horizon N.
        steps: usize,
        /// Solver message.
        message: String,
    },
}

/// How the minimum-time search picks its first N when no hint is given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum MinTimeSeed {
    /// Ruckig's time-optimal continuous duration T_r (three axes synchronised, no velocity
    /// limit): a ZOH-jerk plan is a continuous jerk-limited trajectory, so N >= ceil(T_r / dt)
    /// is a proven lower bound and usually N* is that bound or one more (default).
    Ruckig,
    /// The simple bounds of [`super::min_time`] plus one jerk ramp (independent of Ruckig).
    Simple,
}

/// Statistics of the last successful solve.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SolveInfo {
    /// The objective that was solved.
    pub objective: Objective,
    /// Horizon N of the plan, steps.
    pub steps: usize,
    /// Analytic lower bound on the minimum-time N, steps.
    pub lower_bound_steps: usize,
    /// Single-axis QPs solved by Clarabel (the search included; closed-form answers are counted
    /// in `closed_form_axes`).
    pub qp_solves: u32,
    /// Interior-point iterations over all those QPs.
    pub iterations: u32,
    /// Σ_k ‖ū\[k\]‖² of the plan, m²/s⁶.
    pub cost_m2ps6: f64,
    /// True when some axis ended `AlmostSolved` (accepted after the constraint check).
    pub almost_solved: bool,
    /// Axis problems answered by the equality-only closed form (bounds inactive, no Clarabel).
    pub closed_form_axes: u32,
}

/// Outcome of evaluating one N on all axes.
enum Feasibility {
    Feasible,
    Infeasible { axis: usize, detail: String },
}

/// The three-axis eq. 1 solver with its per-N solver cache.
pub struct TrajectorySolver {
    limits: Limits,
    max_steps: usize,
    /// Index N: the single-axis QP for N steps, built on first use.
    cache: Vec<Option<AxisQp>>,
    /// Interior accelerations of the last feasible evaluation, per axis.
    best: [Vec<f64>; 3],
    /// Work buffers of the evaluation in progress (swapped into `best` when it is feasible).
    scratch: [Vec<f64>; 3],
    /// N of `best` (0 = none).
    best_steps: usize,
    best_almost: bool,
    qp_solves: u32,
    iterations: u32,
    last_info: Option<SolveInfo>,
    seed: MinTimeSeed,
    closed_form: bool,
    closed_form_axes: u32,
    ruckig: rsruckig::prelude::Ruckig<3, rsruckig::prelude::IgnoreErrorHandler>,
    ruckig_traj: rsruckig::prelude::Trajectory<3>,
}

fn axis_boundary(x0: &KinematicState, xf: &KinematicState, i: usize) -> AxisBoundary {
    AxisBoundary {
        p0: x0.p_ned_m[i],
        v0: x0.v_ned_mps[i],
        a0: x0.a_ned_mps2[i],
        pf: xf.p_ned_m[i],
        vf: xf.v_ned_mps[i],
        af: xf.a_ned_mps2[i],
    }
}

/// The cached QP for `steps` steps, built on first use.
fn qp_in(
    cache: &mut [Option<AxisQp>],
    limits: Limits,
    steps: usize,
) -> Result<&mut AxisQp, PlanFailure> {
    let max_steps = cache.len().saturating_sub(1);
    if !(2..=max_steps).contains(&steps) {
        return Err(PlanFailure::HorizonOutOfRange { steps, max_steps });
    }
    let slot = &mut cache[steps];
    if slot.is_none() {
        let qp =
            AxisQp::new(steps, limits).map_err(|message| PlanFailure::Setup { steps, message })?;
        *slot = Some(qp);
    }
    match slot {
        Some(qp) => Ok(qp),
        None => Err(PlanFailure::Setup {
            steps,
            message: "solver cache slot empty".into(),
        }),
    }
}

/// |x| <= tol, false for NaN.
fn within(x: f64, tol: f64) -> bool {
    x.abs() <= tol
}

/// Checks a single-axis knot-acceleration sequence a\[0..=N\] against eq. 1: bounds on the interior
/// accelerations and on every jerk, and the terminal position and velocity. Returns the first
/// violation.
fn check_axis(bd: &AxisBoundary, interior: &[f64], limits: &Limits) -> Result<(), String> {
    let dt = limits.dt_s;
    let a_tol = limits.a_max_mps2 * (1.0 + BOUND_REL_TOL);
    let j_tol = limits.j_max_mps3 * (1.0 + BOUND_REL_TOL);
    let (mut p, mut v, mut a) = (bd.p0, bd.v0, bd.a0);
    let n = interior.len() + 1;
    let next = interior.iter().copied().chain(std::iter::once(bd.af));
    for (k, a1) in next.enumerate() {
        if k + 1 < n && !within(a1, a_tol) {
            return Err(format!("|a[{}]| = {a1:.9} > a_max", k + 1));
        }
        let u = (a1 - a) / dt;
        if !within(u, j_tol) {
            return Err(format!("|u[{k}]| = {u:.9} > j_max"));
        }
        p += dt * v + dt * dt / 6.0 * (2.0 * a + a1);
        v += dt * (a + a1) / 2.0;
        a = a1;
    }
    if !within(p - bd.pf, TERMINAL_ABS_TOL) {
        return Err(format!("terminal position off by {:.3e} m", p - bd.pf));
    }
    if !within(v - bd.vf, TERMINAL_ABS_TOL) {
        return Err(format!("terminal velocity off by {:.3e} m/s", v - bd.vf));
    }
    Ok(())
}

impl TrajectorySolver {
    /// A solver for step `dt_s`, bounds `a_max_mps2`, `j_max_mps3` and horizons up to `max_steps`.
    ///
    /// The values are those of validated params (`planner.dt_s`, `planner.a_max_mps2`,
    /// `planner.j_max_mps3`, `planner.max_steps`): their ranges are checked in one place,
    /// [`Params::validate`](crate::params::Params::validate).
    pub fn new(
        dt_s: f64,
        a_max_mps2: f64,
        j_max_mps3: f64,
        max_steps: usize,
    ) -> Result<Self, PlanError> {
        debug_assert!(
            [dt_s, a_max_mps2, j_max_mps3]
                .iter()
                .all(|v| v.is_finite() && *v > 0.0)
                && max_steps >= 2,
            "unvalidated planner params"
        );
        let mut cache = Vec::with_capacity(max_steps + 1);
        cache.resize_with(max_steps + 1, || None);
        let n = max_steps;
        Ok(Self {
            limits: Limits {
                dt_s,
                a_max_mps2,
                j_max_mps3,
            },
            max_steps,
            cache,
            best: [
                Vec::with_capacity(n),
                Vec::with_capacity(n),
                Vec::with_capacity(n),
            ],
            scratch: [
                Vec::with_capacity(n),
                Vec::with_capacity(n),
                Vec::with_capacity(n),
            ],
            best_steps: 0,
            best_almost: false,
            qp_solves: 0,
            iterations: 0,
            last_info: None,
            seed: MinTimeSeed::Ruckig,
            closed_form: true,
            closed_form_axes: 0,
            ruckig: rsruckig::prelude::Ruckig::new(None, dt_s),
            ruckig_traj: rsruckig::prelude::Trajectory::new(None),
        })
    }

    /// Step dt, s.
    pub fn dt_s(&self) -> f64 {
        self.limits.dt_s
    }

    /// Largest horizon, steps.
    pub fn max_steps(&self) -> usize {
        self.max_steps
    }

    /// Builds (if not yet built) the QP for `steps` steps, so a later solve does no setup work.
    pub fn prepare(&mut self, steps: usize) -> Result<(), PlanFailure> {
        self.qp(steps).map(|_| ())
    }

    fn qp(&mut self, steps: usize) -> Result<&mut AxisQp, PlanFailure> {
        qp_in(&mut self.cache, self.limits, steps)
    }

    /// Enables (default) or disables the equality-only closed form tried before Clarabel on
    /// each axis: when its minimiser satisfies every bound it is the exact QP optimum.
    pub fn set_closed_form_shortcut(&mut self, enabled: bool) {
        self.closed_form = enabled;
    }

    /// Chooses how the minimum-time search is seeded (the result does not depend on it when
    /// feasibility is monotone around the optimum; tests check that both agree).
    pub fn set_min_time_seed(&mut self, seed: MinTimeSeed) {
        self.seed = seed;
    }

    /// Ruckig's time-optimal synchronised duration for the same boundary states and bounds
    /// (velocity limit 1e4 m/s, i.e. off), s; `None` if Ruckig reports an error.
    pub fn ruckig_duration_s(&mut self, x0: &KinematicState, xf: &KinematicState) -> Option<f64> {
        use rsruckig::prelude::InputParameter;
        let mut inp = InputParameter::<3>::new(None);
        for i in 0..3 {
            inp.current_position[i] = x0.p_ned_m[i];
            inp.current_velocity[i] = x0.v_ned_mps[i];
            inp.current_acceleration[i] = x0.a_ned_mps2[i];
            inp.target_position[i] = xf.p_ned_m[i];
            inp.target_velocity[i] = xf.v_ned_mps[i];
            inp.target_acceleration[i] = xf.a_ned_mps2[i];
            inp.max_velocity[i] = 1e4;
            inp.max_acceleration[i] = self.limits.a_max_mps2;
            inp.max_jerk[i] = self.limits.j_max_mps3;
        }
        self.ruckig.calculate(&inp, &mut self.ruckig_traj).ok()?;
        let t = self.ruckig_traj.get_duration();
        t.is_finite().then_some(t)
    }

    /// Statistics of the last successful solve.
    pub fn last_info(&self) -> Option<&SolveInfo> {
        self.last_info.as_ref()
    }

    /// Analytic lower bound on the minimum-time N (>= 2), steps; see [`super::min_time`].
    pub fn min_time_lower_bound_steps(&self, x0: &KinematicState, xf: &KinematicState) -> usize {
        let t = (0..3)
            .map(|i| axis_lower_bound_s(&axis_boundary(x0, xf, i), &self.limits))
            .fold(0.0, f64::max);
        self.steps_ceil(t).max(2)
    }

    fn steps_ceil(&self, t_s: f64) -> usize {
        let n = (t_s / self.limits.dt_s - 1e-9).ceil();
        if n.is_finite() && n > 0.0 {
            n.min(usize::MAX as f64 / 2.0) as usize
        } else {
            0
        }
    }

    fn validate(&self, x0: &KinematicState, xf: &KinematicState) -> Result<(), PlanFailure> {
        if !x0.is_finite() {
            return Err(PlanFailure::InvalidBoundary {
                what: "start state not finite".into(),
            });
        }
        if !xf.is_finite() {
            return Err(PlanFailure::InvalidBoundary {
                what: "final state not finite".into(),
            });
        }
        if xf.a_ned_mps2.amax() > self.limits.a_max_mps2 {
            return Err(PlanFailure::InvalidBoundary {
                what: format!(
                    "final acceleration {:.3} m/s² above a_max {}",
                    xf.a_ned_mps2.amax(),
                    self.limits.a_max_mps2
                ),
            });
        }
        Ok(())
    }

    /// Evaluates N on all axes in `order`, stopping at the first infeasible one; on success the
    /// interior accelerations are kept in `best` (an infeasible evaluation leaves `best` alone).
    fn evaluate(
        &mut self,
        x0: &KinematicState,
        xf: &KinematicState,
        steps: usize,
        order: &[usize; 3],
    ) -> Result<Feasibility, PlanFailure> {
        let limits = self.limits;
        let mut almost = false;
        for &axis in order {
            let bd = axis_boundary(x0, xf, axis);
            let qp = qp_in(&mut self.cache, limits, steps)?;
            if self.closed_form {
                let y = qp.solve_equality_only(&bd);
                if check_axis(&bd, y, &limits).is_ok() {
                    let dst = &mut self.scratch[axis];
                    dst.clear();
                    dst.extend_from_slice(y);
                    self.closed_form_axes += 1;
                    continue;
                }
            }
            let outcome = qp
                .solve(&bd)
                .map_err(|message| PlanFailure::Setup { steps, message })?;
            let status = qp.status();
            let verdict = match outcome {
                AxisOutcome::Solved { iterations } => {
                    self.iterations += iterations;
                    check_axis(&bd, qp.x(), &limits).map_err(|e| format!("{status:?}: {e}"))
                }
                AxisOutcome::Infeasible { iterations } | AxisOutcome::Other { iterations, .. } => {
                    self.iterations += iterations;
                    Err(format!("{status:?}"))
                }
            };
            self.qp_solves += 1;
            match verdict {
                Ok(()) => {
                    almost |= status == clarabel::solver::SolverStatus::AlmostSolved;
                    let x = qp.x();
                    let dst = &mut self.scratch[axis];
                    dst.clear();
                    dst.extend_from_slice(x);
                }
                Err(detail) => {
                    return Ok(Feasibility::Infeasible { axis, detail });
                }
            }
        }
        std::mem::swap(&mut self.best, &mut self.scratch);
        self.best_steps = steps;
        self.best_almost = almost;
        Ok(Feasibility::Feasible)
    }

    /// True when eq. 1 with N = `steps` has a solution that passes the constraint check.
    pub fn is_feasible(
        &mut self,
        x0: &KinematicState,
        xf: &KinematicState,
        steps: usize,
    ) -> Result<bool, PlanFailure> {
        self.validate(x0, xf)?;
        Ok(matches!(
            self.evaluate(x0, xf, steps, &[0, 1, 2])?,
            Feasibility::Feasible
        ))
    }

    /// Solves eq. 1 from `x0` to `xf` with `objective`; the trajectory starts at t0 = 0
    /// (use [`Trajectory::set_start_time`]). Allocates the returned trajectory.
    pub fn solve(
        &mut self,
        x0: &KinematicState,
        xf: &KinematicState,
        objective: Objective,
    ) -> Result<Trajectory, PlanFailure> {
        let mut out = Trajectory::with_capacity(self.limits.dt_s, self.max_steps);
        self.solve_into(x0, xf, objective, None, 0.0, &mut out)?;
        Ok(out)
    }

    /// Like [`Self::solve`], writing into `out` (its buffers are reused) with start time `t0_s`.
    /// `steps_hint` seeds the minimum-time search with [`MinTimeSeed::Simple`] (e.g. the previous
    /// plan's N minus the steps elapsed since; the Ruckig seed ignores it); it does not change
    /// the result, only how fast it is found. On failure `out`
    /// is left untouched.
    pub fn solve_into(
        &mut self,
        x0: &KinematicState,
        xf: &KinematicState,
        objective: Objective,
        steps_hint: Option<usize>,
        t0_s: f64,
        out: &mut Trajectory,
    ) -> Result<SolveInfo, PlanFailure> {
        self.validate(x0, xf)?;
        self.qp_solves = 0;
        self.iterations = 0;
        self.closed_form_axes = 0;
        self.best_steps = 0;
        let lb_axis: [f64; 3] =
            [0, 1, 2].map(|i| axis_lower_bound_s(&axis_boundary(x0, xf, i), &self.limits));
        let lb_t = lb_axis.iter().copied().fold(0.0, f64::max);
        let mut lower_bound_steps = self.steps_ceil(lb_t).max(2);
        let mut ruckig_steps = None;
        if objective == Objective::MinTime
            && steps_hint.is_none()
            && self.seed == MinTimeSeed::Ruckig
        {
            if let Some(t_r) = self.ruckig_duration_s(x0, xf) {
                // 1e-6 s below T_r for Ruckig's own precision.
                let n_r = self.steps_ceil(t_r - 1e-6).max(2);
                lower_bound_steps = lower_bound_steps.max(n_r);
                ruckig_steps = Some(n_r);
            }
        }
        // Hardest axis first: an infeasible N is then usually rejected by the first QP.
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| lb_axis[b].total_cmp(&lb_axis[a]));

        let steps = match objective {
            Objective::MinJerk { steps } => {
                if !(2..=self.max_steps).contains(&steps) {
                    return Err(PlanFailure::HorizonOutOfRange {
                        steps,
                        max_steps: self.max_steps,
                    });
                }
                match self.evaluate(x0, xf, steps, &order)? {
                    Feasibility::Feasible => steps,
                    Feasibility::Infeasible { axis, detail } => {
                        return Err(PlanFailure::Infeasible {
                            steps,
                            axis,
                            detail,
                        })
                    }
                }
            }
            Objective::MinTime => {
                // Ruckig's bound is N* or N* − 1 almost always and needs no N − 1 check when it
                // is feasible, so it beats a hint; the hint serves the simple seed.
                let guess = ruckig_steps.or(steps_hint).unwrap_or_else(|| {
                    self.steps_ceil(lb_t + self.limits.a_max_mps2 / self.limits.j_max_mps3)
                });
                self.min_time_search(x0, &|_| *xf, lower_bound_steps, guess, &mut order)?
            }
        };
        self.finish(
            x0,
            xf,
            steps,
            objective,
            lower_bound_steps,
            &order,
            t0_s,
            out,
        )
    }

    /// Minimum time to a moving target, as the flight replans: the smallest N >= `lb` whose
    /// problem to `xf_at(N)` (the target predicted for that horizon) is feasible, searched from
    /// `guess` ([`Self::min_time_search`]: galloping, then bisecting). The result is certified
    /// against its predecessor: N = `lb`, or N − 1 was solved and is infeasible. With `lb` a
    /// proven lower bound (Ruckig's time-optimal duration of the same bounds in the frame
    /// moving with a platform that drives straight at constant speed: a discrete plan, jerk
    /// held over each step and acceleration linear between the bounded knots, is a continuous
    /// trajectory within those bounds, so it cannot be shorter) N is the smallest feasible
    /// horizon whenever feasibility has no gap between `lb` and N.
    #[allow(clippy::too_many_arguments)]
    pub fn solve_min_time_into(
        &mut self,
        x0: &KinematicState,
        xf_at: &dyn Fn(usize) -> KinematicState,
        lb: usize,
        guess: usize,
        t0_s: f64,
        out: &mut Trajectory,
    ) -> Result<SolveInfo, PlanFailure> {
        let lb = lb.max(2);
        let guess_xf = xf_at(guess.clamp(lb, self.max_steps.max(lb)));
        self.validate(x0, &guess_xf)?;
        self.qp_solves = 0;
        self.iterations = 0;
        self.closed_form_axes = 0;
        self.best_steps = 0;
        let lb_axis: [f64; 3] =
            [0, 1, 2].map(|i| axis_lower_bound_s(&axis_boundary(x0, &guess_xf, i), &self.limits));
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| lb_axis[b].total_cmp(&lb_axis[a]));
        let steps = self.min_time_search(x0, xf_at, lb, guess, &mut order)?;
        let xf = xf_at(steps);
        self.finish(x0, &xf, steps, Objective::MinTime, lb, &order, t0_s, out)
    }

    /// The plan of the search's result `steps` into `out`, and its info.
    #[allow(clippy::too_many_arguments)]
    fn finish(
        &mut self,
        x0: &KinematicState,
        xf: &KinematicState,
        steps: usize,
        objective: Objective,
        lower_bound_steps: usize,
        order: &[usize; 3],
        t0_s: f64,
        out: &mut Trajectory,
    ) -> Result<SolveInfo, PlanFailure> {
        if self.best_steps != steps {
            // The search's last feasible evaluation is its result; re-solve defensively if not.
            if let Feasibility::Infeasible { axis, detail } = self.evaluate(x0, xf, steps, order)? {
                return Err(PlanFailure::Infeasible {
                    steps,
                    axis,
                    detail,
                });
            }
        }
        let dt = self.limits.dt_s;
        let [bn, be, bd] = &self.best;
        let knot = |v: &Vec<f64>, k: usize, a0: f64, af: f64| {
            if k == 0 {
                a0
            } else if k >= steps {
                af
            } else {
                v[k - 1]
            }
        };
        let a0 = x0.a_ned_mps2;
        let af = xf.a_ned_mps2;
        out.rebuild(
            t0_s,
            *x0,
            (0..steps).map(|k| {
                Vector3::new(
                    (knot(bn, k + 1, a0.x, af.x) - knot(bn, k, a0.x, af.x)) / dt,
                    (knot(be, k + 1, a0.y, af.y) - knot(be, k, a0.y, af.y)) / dt,
                    (knot(bd, k + 1, a0.z, af.z) - knot(bd, k, a0.z, af.z)) / dt,
                )
            }),
        );
        let info = SolveInfo {
            objective,
            steps,
            lower_bound_steps,
            qp_solves: self.qp_solves,
            iterations: self.iterations,
            cost_m2ps6: out.jerk_cost_m2ps6(),
            almost_solved: self.best_almost,
            closed_form_axes: self.closed_form_axes,
        };
        self.last_info = Some(info.clone());
        Ok(info)
    }

    /// Smallest N in [lb, max_steps] that is feasible with N − 1 infeasible (or N = lb), found
    /// from `guess` by galloping (steps 1, 2, 4, …) towards the boundary and bisecting. Each N is
    /// solved against its own final state `xf_at(N)` (a moving target predicted for that
    /// horizon; a fixed one returns the same state for every N).
    ///
    /// Feasibility in N is not monotone in general (with a moving final state the feasible
    /// durations can have gaps, like Ruckig's blocked intervals); the result is certified only
    /// against N − 1 and the analytic bound, and the bracket search assumes no gap inside it.
    fn min_time_search(
        &mut self,
        x0: &KinematicState,
        xf_at: &dyn Fn(usize) -> KinematicState,
        lb: usize,
        guess: usize,
        order: &mut [usize; 3],
    ) -> Result<usize, PlanFailure> {
        let max = self.max_steps;
        let no_horizon = PlanFailure::NoFeasibleHorizon {
            lower_bound_steps: lb,
            max_steps: max,
        };
        if lb > max {
            return Err(no_horizon);
        }
        let guess = guess.clamp(lb, max);
        let feasible =
            |s: &mut Self, n: usize, order: &mut [usize; 3]| -> Result<bool, PlanFailure> {
                let xf = xf_at(n);
                s.validate(x0, &xf)?;
                match s.evaluate(x0, &xf, n, order)? {
                    Feasibility::Feasible => Ok(true),
                    Feasibility::Infeasible { axis, .. } => {
                        // Check the axis that failed first next time.
                        if let Some(pos) = order.iter().position(|&a| a == axis) {
                            order[..=pos].rotate_right(1);
                        }
                        Ok(false)
                    }
                }
            };
        // Bracket (lo, hi]: lo infeasible (or below the bound), hi feasible.
        let (mut lo, mut hi);
        if feasible(self, guess, order)? {
            hi = guess;
            lo = lb - 1;
            let mut step = 1;
            while hi > lb {
                let n = hi.saturating_sub(step).max(lb);
                if feasible(self, n, order)? {
                    hi = n;
                    step *= 2;
                } else {
                    lo = n;
                    break;
                }
            }
        } else {
            lo = guess;
            let mut step = 1;
            loop {
                if lo >= max {
                    return Err(no_horizon);
                }
                let n = (lo + step).min(max);
                if feasible(self, n, order)? {
                    hi = n;
                    break;
                }
                lo = n;
                step *= 2;
            }
        }
        while hi - lo > 1 {
            let mid = lo + (hi - lo) / 2;
            if feasible(self, mid, order)? {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        Ok(hi)
    }
}
