//! Tests of the planner: constraints on random problems, golden values, minimum time against
//! Ruckig, failure handling and target construction.

use super::*;
use crate::estimation::PlatformState;
use nalgebra::{DMatrix, DVector, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const DT: f64 = 0.05;
const A_MAX: f64 = 4.0;
const J_MAX: f64 = 12.0;
const MAX_STEPS: usize = 240;

fn params() -> PlannerParams {
    crate::Params::defaults().expect("defaults").planner
}

fn solver() -> TrajectorySolver {
    TrajectorySolver::new(DT, A_MAX, J_MAX, MAX_STEPS).expect("solver")
}

/// A random boundary problem: start anywhere within ±5 m, ±2 m/s, ±3 m/s²; end within ±5 m,
/// ±1.5 m/s, at zero acceleration (as the planner's targets are).
fn random_problem(rng: &mut ChaCha8Rng) -> (KinematicState, KinematicState) {
    let v3 = |rng: &mut ChaCha8Rng, r: f64| {
        Vector3::new(
            rng.random_range(-r..r),
            rng.random_range(-r..r),
            rng.random_range(-r..r),
        )
    };
    let x0 = KinematicState {
        p_ned_m: v3(rng, 5.0),
        v_ned_mps: v3(rng, 2.0),
        a_ned_mps2: v3(rng, 3.0),
    };
    let xf = KinematicState {
        p_ned_m: v3(rng, 5.0),
        v_ned_mps: v3(rng, 1.5),
        a_ned_mps2: Vector3::zeros(),
    };
    (x0, xf)
}

/// Asserts eq. 1's constraints on a plan: bounds on every knot acceleration after the start and
/// on every jerk, x\[0\] = x0, x\[N\] = xf, with the solver's check tolerances (see `solver`).
fn assert_plan_valid(t: &Trajectory, x0: &KinematicState, xf: &KinematicState) {
    let knots = t.knots();
    assert_eq!(knots.len(), t.steps() + 1);
    assert_eq!(knots[0], *x0);
    for (k, x) in knots.iter().enumerate().skip(1) {
        assert!(
            x.a_ned_mps2.amax() <= A_MAX * (1.0 + BOUND_REL_TOL),
            "|a[{k}]| = {}",
            x.a_ned_mps2.amax()
        );
    }
    for (k, u) in t.jerk_ned_mps3().iter().enumerate() {
        assert!(
            u.amax() <= J_MAX * (1.0 + BOUND_REL_TOL),
            "|u[{k}]| = {}",
            u.amax()
        );
    }
    let last = knots[t.steps()];
    assert!(
        (last.p_ned_m - xf.p_ned_m).amax() <= TERMINAL_ABS_TOL,
        "{:?}",
        last.p_ned_m - xf.p_ned_m
    );
    assert!((last.v_ned_mps - xf.v_ned_mps).amax() <= TERMINAL_ABS_TOL);
    // a[N] = af up to the rounding of a[N-1] + u dt.
    assert!((last.a_ned_mps2 - xf.a_ned_mps2).amax() <= 1e-9);
}

#[test]
fn given_random_problems_when_min_time_solved_then_every_constraint_and_boundary_holds() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut s = solver();
    for _ in 0..100 {
        let (x0, xf) = random_problem(&mut rng);
        let t = s
            .solve(&x0, &xf, Objective::MinTime)
            .expect("min time within 240 steps");
        assert_plan_valid(&t, &x0, &xf);
    }
}

#[test]
fn given_random_problems_when_min_jerk_solved_at_a_longer_horizon_then_constraints_hold() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut s = solver();
    let mut solved = 0;
    for _ in 0..60 {
        let (x0, xf) = random_problem(&mut rng);
        let n_mt = s
            .solve(&x0, &xf, Objective::MinTime)
            .expect("min time")
            .steps();
        let n = (n_mt + 15).clamp(40, MAX_STEPS);
        match s.solve(&x0, &xf, Objective::MinJerk { steps: n }) {
            Ok(t) => {
                assert_eq!(t.steps(), n);
                assert_plan_valid(&t, &x0, &xf);
                // Longer horizon, same endpoints: the min-time plan is not cheaper in jerk
                // unless infeasibility gaps intervene; the min-jerk cost is finite and positive.
                assert!(t.jerk_cost_m2ps6().is_finite());
                solved += 1;
            }
            Err(PlanFailure::Infeasible { .. }) => {}
            Err(e) => panic!("unexpected failure {e}"),
        }
    }
    assert!(
        solved >= 50,
        "only {solved} of 60 stretched horizons were feasible"
    );
}

#[test]
fn given_a_plan_when_sampled_then_continuous_and_equal_to_knots_at_step_boundaries() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut s = solver();
    for _ in 0..20 {
        let (x0, xf) = random_problem(&mut rng);
        let mut t = s.solve(&x0, &xf, Objective::MinTime).expect("plan");
        let t0 = 12.5;
        t.set_start_time(t0);
        for (k, x) in t.knots().iter().enumerate() {
            let tk = t0 + k as f64 * DT;
            let smp = t.sample(tk).expect("sample");
            // Knots are integrated by the same polynomial: equal up to rounding of tk.
            assert!((smp.p_ned_m - x.p_ned_m).amax() < 1e-9, "k = {k}");
            assert!((smp.v_ned_mps - x.v_ned_mps).amax() < 1e-9);
            if k < t.steps() {
                assert!((smp.a_ned_mps2 - x.a_ned_mps2).amax() < 1e-9);
            }
            // Continuity across the boundary: left and right limits within O(eps · j_max).
            // With eps = 1e-9 s: |Δp| <= 2 eps |v| and |Δv| <= 2 eps |a|, far below 1e-7.
            let eps = 1e-9;
            let l = t.sample(tk - eps).expect("left");
            let r = t.sample(tk + eps).expect("right");
            assert!((l.p_ned_m - r.p_ned_m).amax() < 1e-7);
            assert!((l.v_ned_mps - r.v_ned_mps).amax() < 1e-7);
            if k > 0 && k < t.steps() {
                assert!((l.a_ned_mps2 - r.a_ned_mps2).amax() < 1e-7);
            }
        }
        // Before t0: clamped to the start. After the end: constant final velocity, zero a.
        let before = t.sample(t0 - 3.0).expect("before");
        assert_eq!(before.p_ned_m, x0.p_ned_m);
        assert_eq!(before.a_ned_mps2, x0.a_ned_mps2);
        let end = *t.final_state().expect("end");
        let after = t.sample(t.t_end_s() + 2.0).expect("after");
        assert!((after.p_ned_m - (end.p_ned_m + end.v_ned_mps * 2.0)).amax() < 1e-9);
        assert_eq!(after.v_ned_mps, end.v_ned_mps);
        assert_eq!(after.a_ned_mps2, Vector3::zeros());
        assert_eq!(after.j_ned_mps3, Vector3::zeros());
        // Mid-step: derivative consistency (central difference of p gives v).
        let tm = t0 + 0.37 * t.duration_s();
        let h = 1e-5;
        let dp = (t.sample(tm + h).expect("+").p_ned_m - t.sample(tm - h).expect("-").p_ned_m)
            / (2.0 * h);
        assert!((dp - t.sample(tm).expect("m").v_ned_mps).amax() < 1e-6);
    }
}

/// Unconstrained minimum-jerk reference for one axis: min Σ u² s.t. G u = r (terminal state),
/// G = [A^(N-1-k) B]_k, solved from the KKT conditions with nalgebra: u* = Gᵀ (G Gᵀ)⁻¹ r.
fn unconstrained_min_jerk(p0: [f64; 3], pf: [f64; 3], n: usize) -> (DVector<f64>, f64) {
    let a = DMatrix::from_row_slice(3, 3, &[1.0, DT, DT * DT / 2.0, 0.0, 1.0, DT, 0.0, 0.0, 1.0]);
    let b = DVector::from_column_slice(&[DT.powi(3) / 6.0, DT * DT / 2.0, DT]);
    let mut g = DMatrix::zeros(3, n);
    let mut apow = DMatrix::identity(3, 3);
    for k in (0..n).rev() {
        g.set_column(k, &(&apow * &b));
        apow = &apow * &a;
    }
    let x0 = DVector::from_column_slice(&p0);
    let r = DVector::from_column_slice(&pf) - &apow * x0;
    let ggt = &g * g.transpose();
    let lam = ggt.lu().solve(&r).expect("G Gᵀ invertible");
    let u = g.transpose() * lam;
    let cost = u.norm_squared();
    (u, cost)
}

#[test]
fn given_a_problem_with_inactive_bounds_when_min_jerk_solved_then_matches_kkt_closed_form() {
    // 1 m north, 0.5 m east, 0.2 m up over 3 s from a gentle state: bounds are far from active.
    let x0 = KinematicState {
        p_ned_m: Vector3::new(0.0, 0.0, -1.0),
        v_ned_mps: Vector3::new(0.2, 0.0, 0.0),
        a_ned_mps2: Vector3::new(0.0, 0.1, 0.0),
    };
    let xf = KinematicState {
        p_ned_m: Vector3::new(1.0, 0.5, -1.2),
        v_ned_mps: Vector3::new(0.3, -0.1, 0.0),
        a_ned_mps2: Vector3::zeros(),
    };
    let n = 60;
    let mut s = solver();
    let t = s
        .solve(&x0, &xf, Objective::MinJerk { steps: n })
        .expect("solved");
    let mut cost_ref = 0.0;
    for i in 0..3 {
        let (u, c) = unconstrained_min_jerk(
            [x0.p_ned_m[i], x0.v_ned_mps[i], x0.a_ned_mps2[i]],
            [xf.p_ned_m[i], xf.v_ned_mps[i], xf.a_ned_mps2[i]],
            n,
        );
        cost_ref += c;
        assert!(
            u.amax() < 0.5 * J_MAX,
            "reference must not touch the jerk bound"
        );
        // Jerk u = Δa / dt amplifies the acceleration error by 1/dt; the interior-point solution
        // is accurate to about 1e-8 relative (Clarabel's tolerances), so 1e-5 m/s³ is ample.
        for k in 0..n {
            assert!(
                (t.jerk_ned_mps3()[k][i] - u[k]).abs() < 1e-5,
                "axis {i} step {k}"
            );
        }
    }
    // Cost: relative 1e-6 (Clarabel's duality-gap tolerance is 1e-8 relative).
    let cost = t.jerk_cost_m2ps6();
    assert!(
        ((cost - cost_ref) / cost_ref).abs() < 1e-6,
        "{cost} vs {cost_ref}"
    );
    // A few states of the reference, integrated from its jerk: equal to 1e-6.
    let mid = t.knots()[n / 2];
    let uref: Vec<Vector3<f64>> = (0..n)
        .map(|k| {
            Vector3::from_fn(|i, _| {
                unconstrained_min_jerk(
                    [x0.p_ned_m[i], x0.v_ned_mps[i], x0.a_ned_mps2[i]],
                    [xf.p_ned_m[i], xf.v_ned_mps[i], xf.a_ned_mps2[i]],
                    n,
                )
                .0[k]
            })
        })
        .collect();
    let tref = Trajectory::from_jerk(0.0, DT, x0, &uref);
    let mref = tref.knots()[n / 2];
    assert!((mid.p_ned_m - mref.p_ned_m).amax() < 1e-6);
    assert!((mid.v_ned_mps - mref.v_ned_mps).amax() < 1e-6);
    assert!((mid.a_ned_mps2 - mref.a_ned_mps2).amax() < 1e-6);
}

/// Time-optimal jerk-limited duration from Ruckig (rsruckig port), 3 DoF synchronised, velocity
/// limit effectively off.
pub(crate) fn ruckig_duration_s(x0: &KinematicState, xf: &KinematicState) -> f64 {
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
        inp.max_acceleration[i] = A_MAX;
        inp.max_jerk[i] = J_MAX;
    }
    let mut otg = Ruckig::<3, ThrowErrorHandler>::new(None, DT);
    let mut traj = rsruckig::prelude::Trajectory::<3>::new(None);
    otg.calculate(&inp, &mut traj).expect("ruckig");
    traj.get_duration()
}

/// Minimum time against Ruckig. A ZOH-jerk plan is a continuous jerk-limited trajectory, so it
/// cannot beat Ruckig's time-optimal duration (1e-6 s slack for Ruckig's own precision). The
/// discrete plan can only switch the jerk on the dt grid (with intermediate jerk values inside a
/// step), which costs up to about one dt per switch pattern: measured on these seeded problems,
/// most plans are within one dt and a few need one more step (N − 1 proven infeasible by
/// Clarabel), so the bound asserted is: every plan within 2 dt, at least 85 % within one dt.
#[test]
fn given_random_problems_when_min_time_solved_then_within_one_step_of_ruckig_and_n_minus_1_infeasible(
) {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut s = solver();
    // Seeded by the simple bounds, so that Ruckig plays no part in the search under test.
    s.set_min_time_seed(MinTimeSeed::Simple);
    let mut excess_steps = Vec::new();
    for _ in 0..100 {
        let (x0, xf) = random_problem(&mut rng);
        let t = s.solve(&x0, &xf, Objective::MinTime).expect("min time");
        let n = t.steps();
        let t_ruckig = ruckig_duration_s(&x0, &xf);
        let excess = n as f64 * DT - t_ruckig;
        assert!(
            excess >= -1e-6,
            "N dt = {} below Ruckig {t_ruckig}",
            n as f64 * DT
        );
        assert!(
            excess <= 2.0 * DT + 1e-9,
            "N dt = {} > Ruckig {t_ruckig} + 2 dt",
            n as f64 * DT
        );
        excess_steps.push(excess / DT);
        if n > 2 {
            assert!(
                !s.is_feasible(&x0, &xf, n - 1).expect("check"),
                "N - 1 = {} feasible",
                n - 1
            );
        }
    }
    let within_one = excess_steps.iter().filter(|e| **e <= 1.0 + 1e-9).count();
    excess_steps.sort_by(f64::total_cmp);
    println!("excess (N dt - T_ruckig) / dt: min {:.3} median {:.3} p90 {:.3} max {:.3}; within 1 dt: {within_one}/100",
        excess_steps[0], excess_steps[50], excess_steps[90], excess_steps[99]);
    assert!(within_one >= 85, "only {within_one}/100 within one dt");
}

#[test]
fn given_a_known_rest_to_rest_move_when_ruckig_is_asked_then_it_matches_the_closed_form() {
    // Sanity check of the Ruckig port: rest to rest over d with both limits reached takes
    // T = d / (a/j ... ) -> 4 t_j + 2 t_a + t_v form; here with no cruise: T = a/j + ... use the
    // symmetric profile: with t_j = a/j, the distance covered is a (t_a + t_j)(t_a + 2 t_j),
    // solved for t_a; T = 4 t_j + 2 t_a.
    let d = 6.0;
    let tj = A_MAX / J_MAX;
    // a (t_a + t_j)(t_a + 2 t_j) = d  ->  t_a² + 3 t_j t_a + 2 t_j² − d/a = 0.
    let ta = (-3.0 * tj + (9.0 * tj * tj - 4.0 * (2.0 * tj * tj - d / A_MAX)).sqrt()) / 2.0;
    assert!(ta > 0.0);
    let expected = 4.0 * tj + 2.0 * ta;
    let x0 = KinematicState::at_rest(Vector3::zeros());
    let xf = KinematicState::at_rest(Vector3::new(d, 0.0, 0.0));
    let got = ruckig_duration_s(&x0, &xf);
    assert!((got - expected).abs() < 1e-9, "{got} vs {expected}");
}

fn platform() -> PlatformState {
    PlatformState {
        p_ne_m: Vector2::new(-3.9, 0.1),
        speed_mps: 1.0,
        heading_rad: 0.3,
        yaw_rate_radps: -4f64.to_radians(),
    }
}

#[test]
fn given_a_turning_platform_when_search_planned_then_plan_ends_on_the_point_predicted_for_its_end()
{
    // Given the paper's moving start (platform 1 m/s turning at -4 deg/s)
    let p = params();
    let mut planner = Planner::new(&p).expect("planner");
    let uav = KinematicState::at_rest(Vector3::new(-1.5, 2.7, -0.9));
    // When Search is planned
    let out = planner.update(0.0, &input(PlanMode::Search, uav));
    assert!(out.replanned, "{:?}", out.status);
    let traj = out.trajectory.expect("plan");
    let lead = out.status.lead_time_s;
    // Then the lead is the latency plus the plan's own duration,
    assert!(
        (lead - p.latency_s - traj.duration_s()).abs() < 1e-9,
        "lead {lead}"
    );
    // the target is the rendezvous point predicted for that lead (behind P, Search height plus
    // the margin of the deck height's sigma, platform velocity),
    let xf = search_target(&p, &platform(), 0.4, DECK_SIGMA_M, lead);
    assert!((xf.p_ned_m - out.target.p_ned_m).norm() < 1e-12);
    let pf = platform().predict(lead);
    let rel = Vector2::new(xf.p_ned_m.x, xf.p_ned_m.y) - pf.p_ne_m;
    assert!((rel.dot(&pf.heading_unit()) + p.search_offset_behind_m).abs() < 1e-12);
    let margin_m = p.search_height_margin_sigma * DECK_SIGMA_M;
    assert!(margin_m > 0.0, "the shipped params fly a margin");
    assert!((xf.p_ned_m.z + 0.4 + p.search_height_above_deck_m + margin_m).abs() < 1e-12);
    // and the plan ends on it.
    let end = traj.final_state().expect("end");
    assert!((end.p_ned_m - xf.p_ned_m).amax() <= TERMINAL_ABS_TOL);
    assert!((end.v_ned_mps - xf.v_ned_mps).amax() <= TERMINAL_ABS_TOL);
    // The mean approach speed relative to the platform is capped by search_cruise_speed_mps.
    let d_rel = (search_target(&p, &platform(), 0.4, DECK_SIGMA_M, p.latency_s).p_ned_m
        - uav.p_ned_m)
        .norm();
    assert!(
        traj.duration_s() + 1e-9 >= d_rel / p.search_cruise_speed_mps,
        "{} s for {d_rel} m",
        traj.duration_s()
    );
}

#[test]
fn given_a_platform_when_landing_target_built_then_behind_p_at_deck_with_platform_velocity() {
    let p = params();
    let deck = 0.4;
    let lead = 0.8;
    let x = landing_target(&p, &platform(), deck, lead);
    let pf = platform().predict(lead);
    let h = pf.heading_unit();
    let rel = Vector2::new(x.p_ned_m.x, x.p_ned_m.y) - pf.p_ne_m;
    // Behind P by the offset, on the heading line.
    assert!((rel.dot(&h) + p.landing_offset_behind_m).abs() < 1e-12);
    assert!((rel.x * h.y - rel.y * h.x).abs() < 1e-12);
    assert!((x.p_ned_m.z + deck + p.landing_height_above_deck_m).abs() < 1e-12);
    let v = pf.v_ne_mps();
    assert!((x.v_ned_mps.x - v.x).abs() < 1e-12 && (x.v_ned_mps.y - v.y).abs() < 1e-12);
    assert!((x.v_ned_mps.z - p.landing_descent_speed_mps).abs() < 1e-12);
    assert_eq!(x.a_ned_mps2, Vector3::zeros());
}

fn input(mode: PlanMode, uav: KinematicState) -> PlanInput {
    PlanInput {
        mode,
        uav,
        platform: platform(),
        deck_height_m: 0.4,
        deck_height_sigma_m: DECK_SIGMA_M,
    }
}

/// The deck height's standard deviation of [`input`], m.
const DECK_SIGMA_M: f64 = 0.1;

#[test]
fn given_an_unreachable_target_when_replanned_then_failure_reported_and_previous_plan_kept() {
    let mut planner = Planner::new(&params()).expect("planner");
    let uav = KinematicState::at_rest(Vector3::new(-1.5, 2.7, -0.9));
    let out = planner.update(0.0, &input(PlanMode::Search, uav));
    assert!(out.replanned, "{:?}", out.status);
    let first = out.trajectory.expect("plan").clone();
    // Far beyond max_steps (240 steps = 12 s at 4 m/s² cannot cover 1 km).
    let mut far = input(PlanMode::Search, uav);
    far.platform.p_ne_m = Vector2::new(1000.0, 0.0);
    let out = planner.update(0.1, &far);
    assert!(!out.replanned);
    assert_eq!(out.trajectory, Some(&first), "previous plan kept");
    let st = out.status;
    assert_eq!(st.last_status, LastPlanStatus::Failed);
    assert!(st.fallback);
    assert_eq!(st.consecutive_failures, 1);
    assert!(
        matches!(st.last_failure, Some(PlanFailure::NoFeasibleHorizon { .. })),
        "{st:?}"
    );
    assert!((st.time_since_success_s.expect("had a success") - 0.1).abs() < 1e-12);
    let json = serde_json::to_string(st).expect("serialisable");
    assert!(
        json.contains("no_feasible_horizon") && json.contains("\"fallback\":true"),
        "{json}"
    );
    // Recovery clears the flags.
    let out = planner.update(0.2, &input(PlanMode::Search, uav));
    assert!(out.replanned && !out.status.fallback && out.status.consecutive_failures == 0);
}

#[test]
fn given_landing_far_and_near_when_replanned_then_min_jerk_then_min_time() {
    let p = params();
    let mut planner = Planner::new(&p).expect("planner");
    // Far: 4 m behind and above the platform.
    let far = KinematicState::at_rest(Vector3::new(-7.0, -1.0, -1.5));
    let out = planner.update(0.0, &input(PlanMode::Landing, far));
    assert!(out.replanned, "{:?}", out.status);
    assert!(
        matches!(out.status.objective, Some(Objective::MinJerk { .. })),
        "{:?}",
        out.status
    );
    let traj = out.trajectory.expect("plan");
    assert!(traj.steps() >= p.horizon_steps);
    // The plan ends on the target predicted at latency + its own duration (fixed point).
    let lead = out.status.lead_time_s;
    let end = traj.final_state().expect("end");
    assert!((end.p_ned_m - out.target.p_ned_m).amax() <= TERMINAL_ABS_TOL);
    let xf = landing_target(&p, &platform(), 0.4, lead);
    assert!((xf.p_ned_m - out.target.p_ned_m).norm() < 1e-12);
    // Min jerk has a fixed N, so the fixed point is exact: lead = latency + N dt.
    assert!((lead - p.latency_s - traj.duration_s()).abs() < 1e-9);
    // Near: within the switch distance of the touchdown point now (not predicted).
    // 0.6 of the switch distance behind and above it.
    let d = 0.6 * p.min_time_switch_distance_m;
    let near_p =
        landing_target(&p, &platform(), 0.4, 0.0).p_ned_m + Vector3::new(-0.8 * d, 0.0, -0.6 * d);
    let near = KinematicState {
        p_ned_m: near_p,
        v_ned_mps: out.target.v_ned_mps,
        a_ned_mps2: Vector3::zeros(),
    };
    planner.reset();
    let out = planner.update(0.0, &input(PlanMode::Landing, near));
    assert!(out.replanned, "{:?}", out.status);
    assert_eq!(out.status.objective, Some(Objective::MinTime));
}

#[test]
fn given_consecutive_replans_along_the_plan_when_warm_hint_used_then_same_min_time_result_as_cold()
{
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut s = solver();
    for _ in 0..20 {
        let (x0, xf) = random_problem(&mut rng);
        let cold = s.solve(&x0, &xf, Objective::MinTime).expect("cold");
        // Replan from the state 3 steps later with the hint N - 3.
        if cold.steps() < 8 {
            continue;
        }
        let x3 = cold.knots()[3];
        let mut out = Trajectory::with_capacity(DT, MAX_STEPS);
        let warm = s
            .solve_into(
                &x3,
                &xf,
                Objective::MinTime,
                Some(cold.steps() - 3),
                0.0,
                &mut out,
            )
            .expect("warm");
        let cold3 = s.solve(&x3, &xf, Objective::MinTime).expect("cold 3");
        assert_eq!(warm.steps, cold3.steps());
        assert!(warm.steps <= cold.steps() - 3);
    }
}

#[test]
fn given_random_problems_when_min_time_seeded_by_ruckig_or_simple_bound_then_same_n() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let mut by_ruckig = solver();
    let mut by_simple = solver();
    by_simple.set_min_time_seed(MinTimeSeed::Simple);
    for _ in 0..100 {
        let (x0, xf) = random_problem(&mut rng);
        let a = by_ruckig
            .solve(&x0, &xf, Objective::MinTime)
            .expect("ruckig seed");
        let b = by_simple
            .solve(&x0, &xf, Objective::MinTime)
            .expect("simple seed");
        assert_eq!(a.steps(), b.steps());
        // Same N, same strictly convex QP: same plan up to the solver tolerance.
        for (ua, ub) in a.jerk_ned_mps3().iter().zip(b.jerk_ned_mps3()) {
            assert!((ua - ub).amax() < 1e-4);
        }
    }
}

#[test]
fn given_a_problem_with_active_bounds_when_min_jerk_solved_then_matches_osqp() {
    use super::qp::axis_qp_data;
    use std::borrow::Cow;
    // A hard move: the minimum-time N plus 2 steps, so acceleration and jerk bounds are active.
    let x0 = KinematicState {
        p_ned_m: Vector3::new(0.0, 0.0, -1.0),
        v_ned_mps: Vector3::new(-1.0, 1.5, 0.0),
        a_ned_mps2: Vector3::new(2.0, 0.0, -1.0),
    };
    let xf = KinematicState {
        p_ned_m: Vector3::new(4.0, -2.0, -1.5),
        v_ned_mps: Vector3::new(1.0, 0.5, 0.0),
        a_ned_mps2: Vector3::zeros(),
    };
    let mut s = solver();
    let n = s
        .solve(&x0, &xf, Objective::MinTime)
        .expect("min time")
        .steps()
        + 2;
    let t = s
        .solve(&x0, &xf, Objective::MinJerk { steps: n })
        .expect("min jerk");
    let max_a = t
        .knots()
        .iter()
        .map(|x| x.a_ned_mps2.amax())
        .fold(0.0, f64::max);
    let max_j = t
        .jerk_ned_mps3()
        .iter()
        .map(|u| u.amax())
        .fold(0.0, f64::max);
    assert!(
        max_a > A_MAX - 1e-3 || max_j > J_MAX - 1e-3,
        "bounds should be active: {max_a} {max_j}"
    );
    let csc = |m: &clarabel::algebra::CscMatrix<f64>| osqp::CscMatrix {
        nrows: m.m,
        ncols: m.n,
        indptr: Cow::Owned(m.colptr.clone()),
        indices: Cow::Owned(m.rowval.clone()),
        data: Cow::Owned(m.nzval.clone()),
    };
    let settings = osqp::Settings::default()
        .verbose(false)
        .eps_abs(1e-9)
        .eps_rel(1e-9)
        .polish(true)
        .max_iter(1_000_000);
    let mut cost_osqp = 0.0;
    for i in 0..3 {
        let d = axis_qp_data(
            n,
            DT,
            A_MAX,
            J_MAX,
            [
                x0.p_ned_m[i],
                x0.v_ned_mps[i],
                x0.a_ned_mps2[i],
                xf.p_ned_m[i],
                xf.v_ned_mps[i],
                xf.a_ned_mps2[i],
            ],
        )
        .expect("data");
        let l = d.lower_bounds();
        let mut prob =
            osqp::Problem::new(csc(&d.p), &d.q, csc(&d.a), &l, &d.b, &settings).expect("osqp");
        let st = prob.solve();
        let x = st.solution().expect("osqp solved").x().to_vec();
        // Compare knot accelerations: OSQP (polished, eps 1e-9) and Clarabel (1e-8) agree to
        // about 1e-6 m/s² on this well-conditioned problem; 1e-5 leaves margin.
        for (k, xk) in x.iter().enumerate() {
            assert!(
                (t.knots()[k + 1].a_ned_mps2[i] - xk).abs() < 1e-5,
                "axis {i} knot {}",
                k + 1
            );
        }
        let mut obj = d.cost_offset;
        for (j, xj) in x.iter().enumerate() {
            obj += d.q[j] * xj + 2.0 * xj * xj;
            if j > 0 {
                obj -= 2.0 * xj * x[j - 1];
            }
        }
        cost_osqp += obj / (DT * DT);
    }
    let cost = t.jerk_cost_m2ps6();
    // Relative 1e-6: both solvers' optimality tolerances are <= 1e-8 relative.
    assert!(
        ((cost - cost_osqp) / cost_osqp).abs() < 1e-6,
        "{cost} vs OSQP {cost_osqp}"
    );
}

#[test]
fn given_the_paper_moving_scenario_when_replanned_every_step_then_no_failure_and_plans_meet_the_target(
) {
    // Quad at (-1.5, 2.7, -0.9) m NED, ground vehicle at (-3.9, 0.1) m, 1 m/s, -4 deg/s; the UAV
    // follows its plan exactly; Search for 2 s, then Landing.
    let p = params();
    let mut planner = Planner::new(&p).expect("planner");
    let platform0 = PlatformState {
        p_ne_m: Vector2::new(-3.9, 0.1),
        speed_mps: 1.0,
        heading_rad: 0.0,
        yaw_rate_radps: -4f64.to_radians(),
    };
    let mut uav = KinematicState::at_rest(Vector3::new(-1.5, 2.7, -0.9));
    let mut saw_min_time_landing = false;
    for k in 0..400 {
        let now = k as f64 * DT;
        let mode = if now < 2.0 {
            PlanMode::Search
        } else {
            PlanMode::Landing
        };
        let input = PlanInput {
            mode,
            uav,
            platform: platform0.predict(now),
            deck_height_m: 0.4,
            deck_height_sigma_m: 0.0,
        };
        let out = planner.update(now, &input);
        assert!(out.replanned, "step {k}: {:?}", out.status);
        let traj = out.trajectory.expect("plan");
        let end = traj.final_state().expect("end");
        assert!((end.p_ned_m - out.target.p_ned_m).amax() <= TERMINAL_ABS_TOL);
        if mode == PlanMode::Landing && out.status.objective == Some(Objective::MinTime) {
            saw_min_time_landing = true;
            // The touchdown point was predicted for (about) the plan's own end time.
            assert!(
                out.status.target_residual_s <= DT + 1e-9,
                "{:?}",
                out.status
            );
        }
        if mode == PlanMode::Landing && traj.t_end_s() - now < 3.0 * DT {
            break;
        }
        let s = traj.sample(now + DT).expect("sample");
        uav = KinematicState {
            p_ned_m: s.p_ned_m,
            v_ned_mps: s.v_ned_mps,
            a_ned_mps2: s.a_ned_mps2,
        };
    }
    assert!(
        saw_min_time_landing,
        "landing never reached the min-time phase"
    );
}

#[test]
fn given_random_problems_when_closed_form_shortcut_on_or_off_then_same_plans() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let mut with = solver();
    let mut without = solver();
    without.set_closed_form_shortcut(false);
    let mut used = 0;
    for _ in 0..60 {
        let (mut x0, mut xf) = random_problem(&mut rng);
        // Scaled down so that the bounds are often inactive at N = 40.
        x0.p_ned_m *= 0.3;
        x0.v_ned_mps *= 0.3;
        x0.a_ned_mps2 *= 0.3;
        xf.p_ned_m *= 0.3;
        xf.v_ned_mps *= 0.3;
        let obj = Objective::MinJerk { steps: 40 };
        let (a, b) = (with.solve(&x0, &xf, obj), without.solve(&x0, &xf, obj));
        match (a, b) {
            (Ok(a), Ok(b)) => {
                used += with.last_info().expect("info").closed_form_axes;
                assert_plan_valid(&a, &x0, &xf);
                // The closed form is exact; Clarabel is within its 1e-8 tolerances.
                for (ua, ub) in a.jerk_ned_mps3().iter().zip(b.jerk_ned_mps3()) {
                    assert!((ua - ub).amax() < 1e-5);
                }
                let (ca, cb) = (a.jerk_cost_m2ps6(), b.jerk_cost_m2ps6());
                assert!(((ca - cb) / cb).abs() < 1e-6, "{ca} vs {cb}");
            }
            (Err(_), Err(_)) => {}
            (a, b) => panic!(
                "disagree: {:?} vs {:?}",
                a.map(|t| t.steps()),
                b.map(|t| t.steps())
            ),
        }
    }
    assert!(used > 30, "closed form used on only {used} axes");
}

#[test]
fn given_a_fast_platform_when_landing_planned_then_the_plan_ends_on_the_touchdown_point_at_its_end_time(
) {
    // Given the default params (latency_s = 0) and a platform at 5 m/s heading north, the
    // vehicle 3 m behind and 1 m above the deck, matching its speed
    let p = params();
    assert_eq!(p.latency_s, 0.0);
    let pf = PlatformState {
        p_ne_m: Vector2::new(10.0, 0.0),
        speed_mps: 5.0,
        heading_rad: 0.0,
        yaw_rate_radps: 0.0,
    };
    let mut planner = Planner::new(&p).expect("planner");
    let uav = KinematicState {
        p_ned_m: Vector3::new(7.0, 0.0, -1.4),
        v_ned_mps: Vector3::new(5.0, 0.0, 0.0),
        a_ned_mps2: Vector3::zeros(),
    };
    let t0 = 2.0;
    let inp = PlanInput {
        mode: PlanMode::Landing,
        uav,
        platform: pf,
        deck_height_m: 0.4,
        deck_height_sigma_m: 0.0,
    };
    let out = planner.update(t0, &inp);
    assert!(out.replanned, "{:?}", out.status);
    let traj = out.trajectory.expect("plan");
    // When the plan ends, the platform has moved 5 m/s x its duration
    let end = traj.final_state().expect("end");
    let p_end = pf.predict(traj.duration_s());
    // Then the vehicle is landing_offset_behind_m behind the plate of *that* platform: no
    // lead of latency x speed (0.05 s put it 25 cm forward at 5 m/s, into the plate)
    let along = end.p_ned_m.x - p_end.p_ne_m.x;
    assert!(
        (along + p.landing_offset_behind_m).abs() < 1e-6,
        "touchdown {along:.4} m along the heading, expected -{}",
        p.landing_offset_behind_m
    );
    assert!((end.v_ned_mps.x - 5.0).abs() < 1e-6);
}

#[test]
fn given_a_platform_frame_point_when_mapped_to_ned_and_back_then_it_is_the_same_point() {
    // Given a platform heading 30 deg east of north at (10, -4)
    let pf = crate::estimation::PlatformState {
        p_ne_m: nalgebra::Vector2::new(10.0, -4.0),
        speed_mps: 2.0,
        heading_rad: 30f64.to_radians(),
        yaw_rate_radps: 0.1,
    };
    let xy = nalgebra::Vector2::new(-0.4, 0.1);
    // When (x, y) = (-0.4, 0.1) is mapped to NED and back
    let ne = pf.p_ne_m + crate::planning::DeckBox::platform_xy_to_ne_m(&pf, &xy);
    let back =
        crate::planning::DeckBox::platform_xy_m(&pf, &nalgebra::Vector3::new(ne.x, ne.y, 0.0));
    // Then it is the same point, and x runs along the heading: 0.4 m behind P
    assert!((back - xy).norm() < 1e-12, "{back}");
    let h = pf.heading_unit();
    assert!(((ne - pf.p_ne_m).dot(&h) + 0.4).abs() < 1e-12);
}

#[test]
fn given_a_descent_met_too_fast_above_the_touchdown_point_when_replanned_then_a_longer_horizon_is_found(
) {
    // Given the state of moving-scenario tuning seed 75 at 9.422 s: 8 cm above the touchdown
    // point (local frame, the deck at -0.115 m after EKF2's height offset), descending at
    // 0.35 m/s and still accelerating down, 0.5 m behind it horizontally at the platform's
    // speed. Its vertical axis must brake and come back, which the per-axis bound does not see:
    // no horizon within the bound's 6 extra steps is feasible (that flight failed to plan for
    // 0.5 s and handed back)
    let p = params();
    let mut planner = Planner::new(&p).expect("planner");
    let uav = KinematicState {
        p_ned_m: Vector3::new(-0.234_018_6, 0.491_733_5, -0.024_942_9),
        v_ned_mps: Vector3::new(0.812_135_9, 0.132_771_5, 0.351_268_5),
        a_ned_mps2: Vector3::new(-0.548_229_9, 0.239_225_2, 0.263_883_9),
    };
    let inp = PlanInput {
        mode: PlanMode::Landing,
        uav,
        platform: PlatformState {
            p_ne_m: Vector2::new(0.0651, 0.5759),
            speed_mps: 0.8936,
            heading_rad: 0.3112,
            yaw_rate_radps: 0.05,
        },
        deck_height_m: -0.1146,
        deck_height_sigma_m: 0.01,
    };
    // When replanned
    let out = planner.update(0.0, &inp);
    // Then a plan is found beyond the extra steps (14 steps; without the search past them: no
    // plan, the z axis infeasible at 12), and it meets the target
    assert!(out.replanned, "{:?}", out.status);
    let traj = out.trajectory.expect("plan");
    assert!(traj.steps() > 12, "{} steps", traj.steps());
    assert_eq!(out.status.objective, Some(Objective::MinTime));
    let end = traj.final_state().expect("end");
    assert!((end.p_ned_m - out.target.p_ned_m).amax() <= TERMINAL_ABS_TOL);
}

/// Given random near-deck Landing states (within `min_time_switch_distance_m` of the touchdown
/// point, random velocities and accelerations) behind random platforms (0-8 m/s, turning up to
/// 6 deg/s), when the flight's planner replans, then the plan is minimum time and certified:
/// its N is the search's lower bound, or the problem at N − 1 (to the target predicted for N − 1
/// steps) is infeasible; and for a platform driving straight N is never below Ruckig's duration
/// of the relative-frame problem (the discrete plan is a continuous trajectory within the same
/// bounds).
#[test]
fn given_near_deck_landings_when_replanned_then_the_min_time_horizon_is_certified() {
    let p = params();
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let mut planner = Planner::new(&p).expect("planner");
    let mut check = solver();
    let (mut at_bound, mut pred_infeasible) = (0, 0);
    for k in 0..120 {
        let straight = k % 2 == 0;
        let pf = PlatformState {
            p_ne_m: Vector2::new(rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0)),
            speed_mps: rng.random_range(0.0..8.0),
            heading_rad: rng.random_range(-3.0..3.0),
            yaw_rate_radps: if straight {
                0.0
            } else {
                rng.random_range(-6.0f64..6.0).to_radians()
            },
        };
        let deck = 0.4;
        let td = landing_target(&p, &pf, deck, 0.0);
        let r = p.min_time_switch_distance_m * rng.random_range(0.0..0.95);
        let dir = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..0.0),
        )
        .normalize();
        let v_p = Vector3::new(pf.v_ne_mps().x, pf.v_ne_mps().y, 0.0);
        let uav = KinematicState {
            p_ned_m: td.p_ned_m + dir * r,
            v_ned_mps: v_p
                + Vector3::new(
                    rng.random_range(-0.6..0.6),
                    rng.random_range(-0.6..0.6),
                    rng.random_range(-0.3..0.3),
                ),
            a_ned_mps2: Vector3::new(
                rng.random_range(-2.0..2.0),
                rng.random_range(-2.0..2.0),
                rng.random_range(-1.0..1.0),
            ),
        };
        let inp = PlanInput {
            mode: PlanMode::Landing,
            uav,
            platform: pf,
            deck_height_m: deck,
            deck_height_sigma_m: 0.01,
        };
        planner.reset();
        let out = planner.update(0.0, &inp);
        assert!(out.replanned, "problem {k}: {:?}", out.status);
        assert_eq!(
            out.status.objective,
            Some(Objective::MinTime),
            "problem {k}"
        );
        let n = out.status.steps;
        let target = |steps: usize| landing_target(&p, &pf, deck, p.latency_s + steps as f64 * DT);
        let end = out.trajectory.expect("plan").final_state().expect("end");
        assert!((end.p_ned_m - target(n).p_ned_m).amax() <= TERMINAL_ABS_TOL);
        // The relative-frame bound the search started from.
        let xf_rel = {
            let x = target(0);
            KinematicState {
                v_ned_mps: x.v_ned_mps - v_p,
                ..x
            }
        };
        let mut x0 = uav;
        x0.a_ned_mps2 = x0.a_ned_mps2.map(|a| a.clamp(-p.a_max_mps2, p.a_max_mps2));
        let x0_rel = KinematicState {
            v_ned_mps: x0.v_ned_mps - v_p,
            ..x0
        };
        let t_r = ruckig_duration_s(&x0_rel, &xf_rel);
        let lb = ((t_r / DT - 1e-6).ceil() as usize).max(2);
        if straight {
            assert!(n >= lb, "problem {k}: N = {n} below Ruckig's {lb}");
        }
        if n == lb {
            at_bound += 1;
        } else {
            let feasible = check
                .is_feasible(&x0, &target(n - 1), n - 1)
                .expect("check");
            assert!(!feasible, "problem {k}: N = {n} but N - 1 is feasible");
            pred_infeasible += 1;
        }
    }
    eprintln!("certified: {at_bound} at the bound, {pred_infeasible} with N - 1 infeasible");
    assert!(at_bound > 0 && pred_infeasible > 0);
}

/// Given the paper's moving start, when Search is planned with `planner.search_objective`
/// `min_time` and with the shipped `min_jerk`, then the first is a minimum-time plan no longer
/// than the second, which is minimum jerk over the horizon its cruise speed stretches.
#[test]
fn given_search_when_the_objective_is_min_time_then_the_plan_is_the_shortest() {
    let uav = KinematicState::at_rest(Vector3::new(-1.5, 2.7, -0.9));
    let mut p = params();
    assert_eq!(p.search_objective, crate::params::SearchObjective::MinJerk);
    let mut mj = Planner::new(&p).expect("planner");
    let out = mj.update(0.0, &input(PlanMode::Search, uav));
    assert_eq!(
        out.status.objective,
        Some(Objective::MinJerk {
            steps: out.status.steps
        })
    );
    let n_mj = out.status.steps;
    p.search_objective = crate::params::SearchObjective::MinTime;
    let mut mt = Planner::new(&p).expect("planner");
    let out = mt.update(0.0, &input(PlanMode::Search, uav));
    assert!(out.replanned, "{:?}", out.status);
    assert_eq!(out.status.objective, Some(Objective::MinTime));
    assert!(out.status.steps < n_mj, "{} vs {n_mj}", out.status.steps);
}
