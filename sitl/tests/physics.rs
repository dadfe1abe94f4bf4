//! Vehicle physics: hover, free fall, drag, attitude loop, motors, ground and deck contact.
#![allow(clippy::unwrap_used, clippy::expect_used)] // helpers outside #[test] fns
mod common;

use dynland_sitl::{AttitudeSetpoint, ContactState, QuadInit, World, GRAVITY_MPS2};
use nalgebra::{UnitQuaternion, Vector3};

/// Hover thrust with a level attitude holds altitude: drift < 1 mm over 10 s.
#[test]
fn hover_holds_altitude() {
    let s = common::calm();
    let mut w = common::hovering(&s, Vector3::new(0.0, 0.0, -3.0));
    assert!((w.hover_thrust_norm() - 1.0 / 1.75).abs() < 1e-12);
    for _ in 0..1000 {
        w.step(0.01).unwrap();
    }
    let st = w.quad_state();
    assert!((st.p_ned_m.z + 3.0).abs() < 1e-3, "z = {}", st.p_ned_m.z);
    assert!(st.p_ned_m.xy().norm() < 1e-3, "xy = {:?}", st.p_ned_m.xy());
    assert_eq!(st.contact, ContactState::Airborne);
    // Accelerometer reads -g along body z in hover.
    assert!((st.specific_force_frd_mps2 - Vector3::new(0.0, 0.0, -GRAVITY_MPS2)).norm() < 1e-6);
}

/// Disarmed free fall with drag off: z(t) = z0 + g t^2 / 2 within 1e-3 relative (in fact ~1e-12).
#[test]
fn free_fall_matches_g() {
    let mut s = common::calm();
    s.quad.drag_coeff_per_m = 0.0;
    let mut w = common::hovering(&s, Vector3::new(0.0, 0.0, -200.0));
    w.set_armed(false);
    // Motors are placed at hover thrust; cut them to zero instantly for an exact comparison.
    w.place_quad(QuadInit {
        p_ned_m: Vector3::new(0.0, 0.0, -200.0),
        v_ned_mps: Vector3::zeros(),
        q_ned_frd: UnitQuaternion::identity(),
        omega_frd_radps: Vector3::zeros(),
        thrust_norm: 0.0,
    })
    .unwrap();
    for k in 1..=5 {
        w.step(1.0).unwrap();
        let t = k as f64;
        let fallen = w.quad_state().p_ned_m.z + 200.0;
        let expect = 0.5 * GRAVITY_MPS2 * t * t;
        assert!(
            ((fallen - expect) / expect).abs() < 1e-3,
            "t {t}: {fallen} vs {expect}"
        );
        assert!(((fallen - expect) / expect).abs() < 1e-9);
        assert!((w.quad_state().v_ned_mps.z - GRAVITY_MPS2 * t).abs() < 1e-9);
    }
}

/// Falling with drag: v(t) = v_t tanh(g t / v_t), v_t = sqrt(g / c); after 12 s within 0.5 %.
#[test]
fn drag_terminal_speed_falling() {
    let s = common::calm();
    let c = s.quad.drag_coeff_per_m;
    let mut w = World::new(&s, 1).unwrap();
    w.place_quad(QuadInit {
        p_ned_m: Vector3::new(0.0, 0.0, -1000.0),
        v_ned_mps: Vector3::zeros(),
        q_ned_frd: UnitQuaternion::identity(),
        omega_frd_radps: Vector3::zeros(),
        thrust_norm: 0.0,
    })
    .unwrap();
    let vt = (GRAVITY_MPS2 / c).sqrt();
    for k in 1..=12 {
        w.step(1.0).unwrap();
        let t = k as f64;
        let expect = vt * (GRAVITY_MPS2 * t / vt).tanh();
        let v = w.quad_state().v_ned_mps.z;
        assert!((v - expect).abs() < 1e-6 * vt, "t {t}: {v} vs {expect}");
    }
    let v = w.quad_state().v_ned_mps.z;
    assert!((v - vt).abs() / vt < 5e-3, "{v} vs {vt}");
}

/// Level flight at a constant 15 deg pitch with thrust = weight / cos(pitch): the horizontal
/// speed settles at sqrt(g tan(pitch) / c) (8.66 m/s) within 1 %; the vertical speed settles
/// to < 1 cm/s (the height moves < 0.3 m: a transient climb while the attitude tilts over).
#[test]
fn drag_terminal_speed_tilted() {
    let s = common::calm();
    let c = s.quad.drag_coeff_per_m;
    let mut w = common::hovering(&s, Vector3::new(0.0, 0.0, -5.0));
    let pitch = -15f64.to_radians(); // nose down: accelerates north
    let th = w.hover_thrust_norm() / pitch.cos();
    w.set_setpoint(AttitudeSetpoint {
        q_ned_frd: UnitQuaternion::from_euler_angles(0.0, pitch, 0.0),
        thrust_norm: th,
        ..Default::default()
    })
    .unwrap();
    for _ in 0..2500 {
        w.step(0.01).unwrap();
    }
    let st = w.quad_state();
    let expect = (GRAVITY_MPS2 * pitch.abs().tan() / c).sqrt();
    let v = st.v_ned_mps.x;
    assert!((v - expect).abs() / expect < 0.01, "{v} vs {expect}");
    assert!(st.v_ned_mps.y.abs() < 1e-3 && st.v_ned_mps.z.abs() < 1e-2);
    assert!((st.p_ned_m.z + 5.0).abs() < 0.3, "z {}", st.p_ned_m.z);
}

/// A 20 deg roll step from hover: 90 % within 0.3 s, overshoot < 15 %, settled within 1 deg at 1 s.
#[test]
fn attitude_tracks_roll_step() {
    let s = common::calm();
    let mut w = common::hovering(&s, Vector3::new(0.0, 0.0, -5.0));
    let target = 20f64.to_radians();
    let th = w.hover_thrust_norm();
    w.set_setpoint(AttitudeSetpoint {
        q_ned_frd: UnitQuaternion::from_euler_angles(target, 0.0, 0.0),
        thrust_norm: th,
        ..Default::default()
    })
    .unwrap();
    let mut t90 = None;
    let mut peak: f64 = 0.0;
    for k in 1..=1000 {
        w.step(0.001).unwrap();
        let r = common::roll(&w.quad_state().q_ned_frd);
        peak = peak.max(r);
        if t90.is_none() && r >= 0.9 * target {
            t90 = Some(k as f64 * 1e-3);
        }
    }
    let t90 = t90.expect("never reached 90 %");
    assert!(t90 < 0.3, "t90 = {t90}");
    assert!(peak < 1.15 * target, "overshoot {}", peak / target - 1.0);
    let r = common::roll(&w.quad_state().q_ned_frd);
    assert!(
        (r - target).abs() < 1f64.to_radians(),
        "final {}",
        r.to_degrees()
    );
}

/// Tilt first (reduced attitude), yaw weighted: with a 60 deg yaw error on top of a 20 deg roll
/// step, the thrust axis still reaches 90 % of its tilt (error < 2 deg) within 0.3 s, while the
/// yaw is still far (> 20 deg) from its target; both converge within 3 s to 1 deg.
#[test]
fn attitude_prioritises_tilt_over_yaw() {
    let s = common::calm();
    let mut w = common::hovering(&s, Vector3::new(0.0, 0.0, -5.0));
    let th = w.hover_thrust_norm();
    let (r_t, y_t) = (20f64.to_radians(), 60f64.to_radians());
    let q_t = UnitQuaternion::from_euler_angles(r_t, 0.0, y_t);
    w.set_setpoint(AttitudeSetpoint {
        q_ned_frd: q_t,
        thrust_norm: th,
        ..Default::default()
    })
    .unwrap();
    let z_t = q_t * Vector3::z();
    let mut t_tilt = None;
    let mut yaw_at_tilt = 0.0;
    for k in 1..=3000 {
        w.step(0.001).unwrap();
        let q = w.quad_state().q_ned_frd;
        let err = (q * Vector3::z()).angle(&z_t);
        if t_tilt.is_none() && err < 0.1 * r_t {
            t_tilt = Some(k as f64 * 1e-3);
            yaw_at_tilt = q.euler_angles().2;
        }
    }
    let t_tilt = t_tilt.expect("tilt never converged");
    assert!(t_tilt < 0.3, "t_tilt {t_tilt}");
    assert!(
        y_t - yaw_at_tilt > 20f64.to_radians(),
        "yaw {}",
        yaw_at_tilt.to_degrees()
    );
    let (r, p, y) = w.quad_state().q_ned_frd.euler_angles();
    assert!((r - r_t).abs() < 1f64.to_radians() && p.abs() < 1f64.to_radians());
    assert!(
        (y - y_t).abs() < 1f64.to_radians(),
        "yaw {}",
        y.to_degrees()
    );
}

/// Body-rate setpoints bypass the attitude loop: a 1 rad/s yaw-rate command is tracked within 2 %
/// after 2 s with roll/pitch rates < 0.02 rad/s.
#[test]
fn body_rate_setpoint_is_tracked() {
    let s = common::calm();
    let mut w = common::hovering(&s, Vector3::new(0.0, 0.0, -5.0));
    let th = w.hover_thrust_norm();
    w.set_setpoint(AttitudeSetpoint {
        q_ned_frd: UnitQuaternion::identity(),
        thrust_norm: th,
        body_rates_frd_radps: Some(Vector3::new(0.0, 0.0, 1.0)),
        yaw_rate_ff_radps: None,
    })
    .unwrap();
    w.step(2.0).unwrap();
    let om = w.quad_state().omega_frd_radps;
    assert!((om.z - 1.0).abs() < 0.02, "{om:?}");
    assert!(om.xy().norm() < 0.02);
}

/// First-order motor lag: after one time constant the thrust is at 1 - 1/e of a step.
#[test]
fn motor_lag_is_first_order() {
    let s = common::calm();
    let tau = s.quad.motor_time_constant_s;
    let mut w = World::new(&s, 1).unwrap();
    w.set_armed(true);
    w.set_setpoint(AttitudeSetpoint::level(0.0, 0.4)).unwrap(); // below hover: stays on the ground
    w.step(tau).unwrap();
    let m = w.motor_state();
    let target = 0.4 * w.quad_model().thrust_max_n / 4.0;
    for f in m.thrust_n {
        assert!(
            (f / target - (1.0 - (-1.0f64).exp())).abs() < 1e-9,
            "{f} {target}"
        );
    }
    assert_eq!(w.quad_state().contact, ContactState::OnGround);
}

/// Take-off: the quad rests on the ground (no sinking, no sliding) while disarmed or below hover
/// thrust, and climbs once the thrust exceeds the weight; the lift-off time is recorded.
#[test]
fn takeoff_from_ground() {
    let s = common::calm();
    let mut w = World::new(&s, 1).unwrap();
    let z0 = -s.quad.gear_height_m;
    w.step(1.0).unwrap();
    let st = w.quad_state();
    assert_eq!(st.contact, ContactState::OnGround);
    assert_eq!(st.p_ned_m.z, z0);
    assert_eq!(st.v_ned_mps, Vector3::zeros());
    w.set_armed(true);
    w.set_setpoint(AttitudeSetpoint::level(0.0, 0.5)).unwrap();
    w.step(1.0).unwrap();
    assert_eq!(w.quad_state().contact, ContactState::OnGround);
    assert_eq!(w.quad_state().p_ned_m.z, z0);
    assert!(w.first_liftoff_s().is_none());
    w.set_setpoint(AttitudeSetpoint::level(0.0, 0.7)).unwrap();
    w.step(1.0).unwrap();
    let st = w.quad_state();
    assert_eq!(st.contact, ContactState::Airborne);
    // Net 0.7 * 1.75 g - g = 0.225 g upward for most of the second: > 0.5 m, < 1.2 m.
    let h = -st.p_ned_m.z;
    assert!(h > 0.5 && h < 1.2, "height {h}");
    let t_lift = w.first_liftoff_s().unwrap();
    assert!(t_lift > 2.0 && t_lift < 2.05, "{t_lift}");
    assert!(w.outcome().is_none());
}

/// Resting on the deck of the moving platform: a disarmed quad dropped 2 cm above the deck of the
/// turning ground vehicle lands (soft), then rides along: its platform-frame position stays fixed
/// to 1e-9 m over 10 s and its velocity equals the deck's.
#[test]
fn rests_on_moving_deck() {
    let mut s = common::scenario("moving");
    s.wind.blower.enabled = false;
    s.ground_vehicle.start_delay_s = 0.0;
    s.ground_vehicle.max_accel_mps2 = 20.0;
    let mut w = World::new(&s, 3).unwrap();
    let hg = s.quad.gear_height_m;
    // Start the vehicle: placing the quad counts as lift-off, the schedule starts at once.
    let plat = w.platform_pose();
    let r_plat = Vector3::new(-0.3, 0.05, -hg - 0.02);
    w.place_quad(QuadInit {
        p_ned_m: plat.plat_to_ned(&r_plat),
        v_ned_mps: Vector3::new(0.0, 0.0, 0.0),
        q_ned_frd: UnitQuaternion::from_euler_angles(0.0, 0.0, plat.heading_rad),
        omega_frd_radps: Vector3::zeros(),
        thrust_norm: 0.0,
    })
    .unwrap();
    // Let the vehicle get up to speed while the quad falls 2 cm: it lands within ~64 ms, while the
    // vehicle has only just started; the touchdown relative speeds are small.
    for _ in 0..200 {
        w.step(0.001).unwrap();
    }
    // Touched down (disarmed on the deck: Landed once the confirmation time has passed).
    assert!(w.pending_touchdown().is_some(), "touched down");
    assert_eq!(w.quad_state().contact, ContactState::OnDeck);
    let r0 = w.platform_pose().ned_to_plat(&w.quad_state().p_ned_m);
    let yaw_of = |q: &UnitQuaternion<f64>| {
        let x = q * Vector3::x();
        x.y.atan2(x.x)
    };
    let yaw_rel0 = yaw_of(&w.quad_state().q_ned_frd) - w.platform_pose().heading_rad;
    for _ in 0..1000 {
        w.step(0.01).unwrap();
    }
    let plat = w.platform_pose();
    let st = w.quad_state();
    assert!(
        w.outcome().is_some_and(|o| o.is_landed()),
        "{:?}",
        w.outcome()
    );
    assert!(plat.speed_mps > 0.99, "vehicle moving: {}", plat.speed_mps);
    let r1 = plat.ned_to_plat(&st.p_ned_m);
    assert!((r1 - r0).norm() < 1e-9, "{r0:?} -> {r1:?}");
    assert!((r1.z + hg).abs() < 1e-9);
    assert!((st.v_ned_mps - plat.point_velocity_ned(&st.p_ned_m)).norm() < 1e-12);
    assert!((st.omega_frd_radps.z - 4f64.to_radians()).abs() < 1e-12);
    // The quad kept its yaw relative to the platform.
    let yaw_rel = yaw_of(&st.q_ned_frd) - plat.heading_rad;
    assert!(dynland_sitl::platform::wrap_pi(yaw_rel - yaw_rel0).abs() < 1e-9);
    assert!(
        plat.heading_rad > 35f64.to_radians(),
        "turned {}",
        plat.heading_rad
    );
    assert!(w.outcome().unwrap().is_landed());
}

/// Take-off from the moving deck: armed at 0.7 thrust, the quad leaves the deck with its velocity.
#[test]
fn takeoff_from_moving_deck() {
    let mut s = common::scenario("moving");
    s.wind.blower.enabled = false;
    s.ground_vehicle.start_delay_s = 0.0;
    let mut w = World::new(&s, 3).unwrap();
    let hg = s.quad.gear_height_m;
    let plat = w.platform_pose();
    w.place_quad(QuadInit {
        p_ned_m: plat.plat_to_ned(&Vector3::new(-0.3, 0.0, -hg - 0.001)),
        v_ned_mps: Vector3::zeros(),
        q_ned_frd: UnitQuaternion::identity(),
        omega_frd_radps: Vector3::zeros(),
        thrust_norm: 0.0,
    })
    .unwrap();
    w.step(3.0).unwrap();
    assert_eq!(w.quad_state().contact, ContactState::OnDeck);
    w.set_armed(true);
    w.set_setpoint(AttitudeSetpoint::level(0.0, 0.7)).unwrap();
    let v_deck = w.platform_pose().v_ned_mps;
    w.step(0.2).unwrap();
    let st = w.quad_state();
    assert_eq!(st.contact, ContactState::Airborne);
    assert!(st.v_ned_mps.z < -0.1);
    // Horizontal velocity inherited from the deck (about 1 m/s), not zero.
    assert!(
        (st.v_ned_mps.xy() - v_deck.xy()).norm() < 0.1,
        "{:?} vs {:?}",
        st.v_ned_mps,
        v_deck
    );
}

/// The moving scenario's vehicle waits for the quad's lift-off + start_delay_s, then drives at
/// 1 m/s turning right: in NED the heading grows (north -> east) and it curves east.
#[test]
fn moving_vehicle_starts_after_liftoff_and_turns_right() {
    let mut s = common::scenario("moving");
    s.wind.blower.enabled = false;
    let mut w = World::new(&s, 1).unwrap();
    w.step(3.0).unwrap();
    assert_eq!(w.platform_pose().speed_mps, 0.0);
    assert!(w.maneuver_start_s().is_none());
    w.set_armed(true);
    w.set_setpoint(AttitudeSetpoint::level(0.0, 0.62)).unwrap();
    w.step(1.0).unwrap();
    let t_lift = w.first_liftoff_s().unwrap();
    let t_start = w.maneuver_start_s().unwrap();
    assert!((t_start - t_lift - s.ground_vehicle.start_delay_s).abs() < 1e-12);
    w.set_setpoint(AttitudeSetpoint::level(0.0, 1.0 / 1.75))
        .unwrap();
    let p0 = w.platform_pose().p_ned_m;
    w.step(t_start + 10.0 - w.time_s()).unwrap();
    let plat = w.platform_pose();
    assert!((plat.speed_mps - 1.0).abs() < 1e-12);
    assert!(
        (plat.heading_rad - 40f64.to_radians()).abs() < 1e-3,
        "{}",
        plat.heading_rad
    );
    assert!(
        plat.p_ned_m.y - p0.y > 1.0,
        "moved east {:?}",
        plat.p_ned_m - p0
    );
    assert!(plat.p_ned_m.x - p0.x > 8.0);
}
