//! Outcome classification: landings, crashes, time-out.
#![allow(clippy::unwrap_used, clippy::expect_used)] // helpers outside #[test] fns
mod common;

use dynland_sitl::{CrashReason, Outcome, QuadInit, Scenario, World};
use nalgebra::{UnitQuaternion, Vector3};

/// Places the quad at a platform-frame position (CG) with a platform-relative velocity, attitude
/// (roll, pitch, yaw relative to the heading) and thrust, and runs until an outcome (max 5 s);
/// disarms as soon as the quad rests on the deck after a soft touchdown (as the app does at End).
fn drop_on(
    s: &Scenario,
    r_plat: Vector3<f64>,
    v_rel_plat: Vector3<f64>,
    rpy: (f64, f64, f64),
    thrust_norm: f64,
    armed: bool,
) -> (World, Outcome) {
    let mut w = World::new(s, 9).unwrap();
    let plat = w.platform_pose();
    let p = plat.plat_to_ned(&r_plat);
    w.place_quad(QuadInit {
        p_ned_m: p,
        v_ned_mps: plat.point_velocity_ned(&p) + plat.r_ned_plat() * v_rel_plat,
        q_ned_frd: UnitQuaternion::from_euler_angles(rpy.0, rpy.1, plat.heading_rad + rpy.2),
        omega_frd_radps: Vector3::zeros(),
        thrust_norm,
    })
    .unwrap();
    if armed {
        w.set_armed(true);
        w.set_setpoint(dynland_sitl::AttitudeSetpoint {
            q_ned_frd: UnitQuaternion::from_euler_angles(rpy.0, rpy.1, plat.heading_rad + rpy.2),
            thrust_norm,
            ..Default::default()
        })
        .unwrap();
    }
    for _ in 0..5000 {
        w.step(0.001).unwrap();
        if w.pending_touchdown().is_some()
            && w.quad_state().contact == dynland_sitl::ContactState::OnDeck
        {
            w.set_armed(false);
        }
        if let Some(o) = w.outcome() {
            return (w, o);
        }
    }
    panic!("no outcome: {:?}", w.quad_state());
}

fn calm_static() -> Scenario {
    common::calm()
}

/// Soft landing on the static deck: Landed, with the touchdown error relative to the deck centre
/// (to 5 mm) and the relative speeds and tilt reported.
#[test]
fn soft_landing_is_landed() {
    let s = calm_static();
    let hg = s.quad.gear_height_m;
    let (w, o) = drop_on(
        &s,
        Vector3::new(-0.28, 0.05, -hg - 0.10),
        Vector3::new(0.0, 0.0, 0.3),
        (0.0, 0.0, 0.0),
        0.9 / 1.75,
        true,
    );
    let Outcome::Landed(td) = o else {
        panic!("{o:?}")
    };
    assert!(
        (td.p_err_plat_m.x - 0.02).abs() < 5e-3,
        "{:?}",
        td.p_err_plat_m
    );
    assert!((td.p_err_plat_m.y - 0.05).abs() < 5e-3);
    assert!(
        td.v_rel_down_mps > 0.3 && td.v_rel_down_mps < 0.6,
        "{}",
        td.v_rel_down_mps
    );
    assert!(td.v_rel_horiz_mps < 0.05 && td.tilt_rad < 1f64.to_radians());
    assert!(td.since_first_tag_s.is_none());
    assert_eq!(w.quad_state().contact, dynland_sitl::ContactState::OnDeck);
}

/// Landing on the moving deck while matching its velocity (blowers on): Landed; the tag-visibility
/// hook and the maneuver start are reflected in the touchdown record.
#[test]
fn matched_landing_on_moving_deck_is_landed() {
    let mut s = common::scenario("moving");
    s.ground_vehicle.start_delay_s = 0.0;
    let hg = s.quad.gear_height_m;
    let mut w = World::new(&s, 4).unwrap();
    // Let the vehicle drive for 3 s first (placing the quad high above the ground starts it).
    w.place_quad(QuadInit {
        p_ned_m: Vector3::new(10.0, 0.0, -8.0),
        v_ned_mps: Vector3::zeros(),
        q_ned_frd: UnitQuaternion::identity(),
        omega_frd_radps: Vector3::zeros(),
        thrust_norm: 0.5714,
    })
    .unwrap();
    w.set_armed(true);
    w.set_setpoint(dynland_sitl::AttitudeSetpoint::level(0.0, 1.0 / 1.75))
        .unwrap();
    w.step(3.0).unwrap();
    w.note_first_tag_visible(2.0);
    w.note_first_tag_visible(2.5); // first call wins
    let plat = w.platform_pose();
    let p = plat.plat_to_ned(&Vector3::new(-0.3, 0.0, -hg - 0.04));
    w.place_quad(QuadInit {
        p_ned_m: p,
        v_ned_mps: plat.point_velocity_ned(&p) + Vector3::new(0.0, 0.0, 0.4),
        q_ned_frd: UnitQuaternion::from_euler_angles(0.0, 0.0, plat.heading_rad),
        omega_frd_radps: Vector3::zeros(),
        thrust_norm: 0.0,
    })
    .unwrap();
    w.set_armed(false);
    for _ in 0..1500 {
        w.step(0.001).unwrap();
    }
    let Some(Outcome::Landed(td)) = w.outcome() else {
        panic!("{:?}", w.outcome())
    };
    assert!((td.since_first_tag_s.unwrap() - (td.t_s - 2.0)).abs() < 1e-12);
    assert!((td.since_maneuver_start_s.unwrap() - td.t_s).abs() < 1e-12);
    assert!(td.v_rel_horiz_mps < 0.3, "{}", td.v_rel_horiz_mps);
}

/// Flying into the vertical plate at 1.5 m/s, 15 cm above the deck: Crashed { VerticalPlate },
/// disarmed; flying 0.5 m above the deck over the plate does not hit it.
#[test]
fn plate_hit_is_crash() {
    let s = calm_static();
    let (w, o) = drop_on(
        &s,
        Vector3::new(-0.5, 0.0, -0.15),
        Vector3::new(1.5, 0.0, 0.0),
        (0.0, 0.0, 0.0),
        1.0 / 1.75,
        true,
    );
    assert_eq!(o.crash_reason(), Some(CrashReason::VerticalPlate), "{o:?}");
    let Outcome::Crashed { t_s, .. } = o else {
        unreachable!()
    };
    // Front rotor tips at x = -0.5 + 0.1165 + 0.0635 = -0.32: contact after about 0.21 s.
    assert!((t_s - 0.32 / 1.5).abs() < 0.01, "{t_s}");
    assert!(!w.armed());

    let mut w = World::new(&s, 9).unwrap();
    let plat = w.platform_pose();
    w.place_quad(QuadInit {
        p_ned_m: plat.plat_to_ned(&Vector3::new(-0.5, 0.0, -0.5)),
        v_ned_mps: Vector3::new(1.5, 0.0, 0.0),
        q_ned_frd: UnitQuaternion::identity(),
        omega_frd_radps: Vector3::zeros(),
        thrust_norm: 1.0 / 1.75,
    })
    .unwrap();
    w.set_armed(true);
    w.set_setpoint(dynland_sitl::AttitudeSetpoint::level(0.0, 1.0 / 1.75))
        .unwrap();
    w.step(1.0).unwrap();
    assert!(w.outcome().is_none(), "{:?}", w.outcome());
    assert!(w.platform_pose().ned_to_plat(&w.quad_state().p_ned_m).x > 0.5);
}

/// Dropped from 1.5 m above the deck: v^2 = (g / c)(1 - exp(-2 c h)), about 5.2 m/s down at
/// touchdown (h = 1.45 m of fall, drag on): HardTouchdown.
#[test]
fn fast_descent_is_hard_touchdown() {
    let s = calm_static();
    let (_, o) = drop_on(
        &s,
        Vector3::new(-0.3, 0.0, -1.5),
        Vector3::zeros(),
        (0.0, 0.0, 0.0),
        0.0,
        false,
    );
    let Outcome::Crashed {
        reason,
        touchdown: Some(td),
        ..
    } = o
    else {
        panic!("{o:?}")
    };
    assert_eq!(reason, CrashReason::HardTouchdown);
    let (g, c, h) = (9.80665f64, s.quad.drag_coeff_per_m, 1.45);
    let expect = (g / c * (1.0 - (-2.0 * c * h).exp())).sqrt();
    assert!(
        (td.v_rel_down_mps - expect).abs() < 0.01,
        "{} vs {expect}",
        td.v_rel_down_mps
    );
}

/// Touching down at 1.5 m/s horizontally relative to the deck: HardTouchdown.
#[test]
fn fast_horizontal_touchdown_is_hard() {
    let s = calm_static();
    let hg = s.quad.gear_height_m;
    let (_, o) = drop_on(
        &s,
        Vector3::new(-0.45, 0.0, -hg - 0.01),
        Vector3::new(1.5, 0.0, 0.3),
        (0.0, 0.0, 0.0),
        0.0,
        false,
    );
    assert_eq!(o.crash_reason(), Some(CrashReason::HardTouchdown), "{o:?}");
}

/// Touching down with 30 deg of roll (limit 20): Tilt.
#[test]
fn tilted_touchdown_is_tilt() {
    let s = calm_static();
    let (_, o) = drop_on(
        &s,
        Vector3::new(-0.3, 0.0, -0.12),
        Vector3::new(0.0, 0.0, 0.2),
        (30f64.to_radians(), 0.0, 0.0),
        0.0,
        false,
    );
    assert_eq!(o.crash_reason(), Some(CrashReason::Tilt), "{o:?}");
}

/// Touching down with the gear half off the back edge of the deck: OffDeck.
#[test]
fn partly_off_deck_is_off_deck() {
    let s = calm_static();
    let hg = s.quad.gear_height_m;
    let (_, o) = drop_on(
        &s,
        Vector3::new(-0.57, 0.0, -hg - 0.02),
        Vector3::new(0.0, 0.0, 0.2),
        (0.0, 0.0, 0.0),
        0.0,
        false,
    );
    assert_eq!(o.crash_reason(), Some(CrashReason::OffDeck), "{o:?}");
}

/// Falling onto the ground after having flown: Ground; the quad then rests on the ground.
#[test]
fn ground_touch_after_flight_is_crash() {
    let s = calm_static();
    let (w, o) = drop_on(
        &s,
        Vector3::new(-3.0, 0.0, -0.5),
        Vector3::zeros(),
        (0.0, 0.0, 0.0),
        0.0,
        false,
    );
    assert_eq!(o.crash_reason(), Some(CrashReason::Ground), "{o:?}");
    assert_eq!(w.quad_state().contact, dynland_sitl::ContactState::OnGround);
}

/// Loss of control (85 deg of roll in flight): Tilt; too far from the platform: OutOfBounds.
#[test]
fn flight_tilt_and_out_of_bounds() {
    let s = calm_static();
    let (_, o) = drop_on(
        &s,
        Vector3::new(-3.0, 0.0, -3.0),
        Vector3::zeros(),
        (85f64.to_radians(), 0.0, 0.0),
        0.0,
        false,
    );
    assert_eq!(o.crash_reason(), Some(CrashReason::Tilt), "{o:?}");
    let s = common::scenario("static");
    let (_, o) = drop_on(
        &s,
        Vector3::new(-31.0, 0.0, -3.0),
        Vector3::zeros(),
        (0.0, 0.0, 0.0),
        1.0 / 1.75,
        true,
    );
    assert_eq!(o.crash_reason(), Some(CrashReason::OutOfBounds), "{o:?}");
}

/// Nothing happens before the time limit: TimedOut at the limit, and outcomes are latched.
#[test]
fn time_limit_is_timed_out_and_latched() {
    let mut s = common::scenario("static");
    s.limits.time_limit_s = 2.0;
    let mut w = World::new(&s, 1).unwrap();
    w.step(1.999).unwrap();
    assert!(w.outcome().is_none());
    w.step(0.002).unwrap();
    let Some(Outcome::TimedOut { t_s }) = w.outcome() else {
        panic!()
    };
    assert!((t_s - 2.0).abs() < 1.001e-3);
    w.step(1.0).unwrap();
    assert_eq!(w.outcome(), Some(Outcome::TimedOut { t_s }));
}

/// Running into the side of the deck below its surface: DeckSide.
#[test]
fn deck_side_hit_is_crash() {
    let s = calm_static();
    let (_, o) = drop_on(
        &s,
        Vector3::new(-0.85, 0.0, 0.1),
        Vector3::new(1.0, 0.0, 0.0),
        (0.0, 0.0, 0.0),
        1.0 / 1.75,
        true,
    );
    assert_eq!(o.crash_reason(), Some(CrashReason::DeckSide), "{o:?}");
}

/// A soft touchdown on the static deck, the quad then held there armed on low thrust.
fn touched_down(s: &Scenario) -> World {
    let hg = s.quad.gear_height_m;
    let mut w = World::new(s, 9).unwrap();
    let plat = w.platform_pose();
    let p = plat.plat_to_ned(&Vector3::new(-0.3, 0.0, -hg - 0.03));
    w.place_quad(QuadInit {
        p_ned_m: p,
        v_ned_mps: Vector3::new(0.0, 0.0, 0.3),
        q_ned_frd: UnitQuaternion::from_euler_angles(0.0, 0.0, plat.heading_rad),
        omega_frd_radps: Vector3::zeros(),
        thrust_norm: 0.2,
    })
    .unwrap();
    w.set_armed(true);
    w.set_setpoint(dynland_sitl::AttitudeSetpoint::level(plat.heading_rad, 0.2))
        .unwrap();
    for _ in 0..300 {
        w.step(0.001).unwrap();
    }
    assert_eq!(w.quad_state().contact, dynland_sitl::ContactState::OnDeck);
    w
}

/// Given a soft touchdown, when the quad stays on the deck armed for 2 s, then nothing is
/// decided yet (the touchdown is pending); when it is disarmed there, then it is still
/// undecided 0.9 s later and Landed 1 s after the disarm, with the first contact's time.
#[test]
fn landed_only_once_disarmed_on_the_deck_for_the_confirmation_time() {
    let s = calm_static();
    assert_eq!(s.limits.landed_confirm_s, 1.0);
    let mut w = touched_down(&s);
    let td = w.pending_touchdown().expect("a pending touchdown");
    w.step(2.0).unwrap();
    assert_eq!(w.outcome(), None);
    let t_disarm = w.time_s();
    w.set_armed(false);
    w.step(0.9).unwrap();
    assert_eq!(w.outcome(), None, "decided before the confirmation time");
    w.step(0.11).unwrap();
    let Some(Outcome::Landed(l)) = w.outcome() else {
        panic!("{:?}", w.outcome())
    };
    assert_eq!(l.t_s, td.t_s);
    assert!(l.t_s < t_disarm);
}

/// Given a soft touchdown, when the quad takes off again (a touch-and-go), then the run is
/// Crashed { BouncedOff } with the touchdown's kinematics, as soon as the feet are more than
/// `bounce_max_height_m` above the deck, even though it never hit anything.
#[test]
fn touch_and_go_is_bounced_off() {
    let s = calm_static();
    let mut w = touched_down(&s);
    let td = w.pending_touchdown().unwrap();
    w.set_setpoint(dynland_sitl::AttitudeSetpoint::level(0.0, 0.9))
        .unwrap();
    let mut outcome = None;
    for _ in 0..2000 {
        w.step(0.001).unwrap();
        if let Some(o) = w.outcome() {
            outcome = Some(o);
            break;
        }
    }
    let Some(Outcome::Crashed {
        reason,
        touchdown: Some(t),
        t_s,
    }) = outcome
    else {
        panic!("{outcome:?}")
    };
    assert_eq!(reason, CrashReason::BouncedOff);
    assert_eq!(t, td);
    let plat = w.platform_pose();
    let r = plat.ned_to_plat(&w.quad_state().p_ned_m);
    let feet = -r.z - s.quad.gear_height_m;
    assert!(
        feet > s.limits.bounce_max_height_m && feet < s.limits.bounce_max_height_m + 0.05,
        "decided at {t_s} s with the feet {feet} m above the deck"
    );
}

/// Given a soft touchdown and a quad that lifts off a little (feet under
/// `bounce_max_height_m`) and settles back, when it is then disarmed on the deck, then it is
/// Landed (a hop is not a bounce off).
#[test]
fn a_small_hop_and_a_disarm_on_the_deck_is_landed() {
    let s = calm_static();
    let mut w = touched_down(&s);
    w.set_setpoint(dynland_sitl::AttitudeSetpoint::level(0.0, 0.7))
        .unwrap();
    let mut max_feet: f64 = 0.0;
    for _ in 0..180 {
        w.step(0.001).unwrap();
        let plat = w.platform_pose();
        let r = plat.ned_to_plat(&w.quad_state().p_ned_m);
        max_feet = max_feet.max(-r.z - s.quad.gear_height_m);
    }
    w.set_setpoint(dynland_sitl::AttitudeSetpoint::level(0.0, 0.3))
        .unwrap();
    for _ in 0..1000 {
        w.step(0.001).unwrap();
        let plat = w.platform_pose();
        let r = plat.ned_to_plat(&w.quad_state().p_ned_m);
        max_feet = max_feet.max(-r.z - s.quad.gear_height_m);
        if w.quad_state().contact == dynland_sitl::ContactState::OnDeck {
            break;
        }
    }
    assert!(
        max_feet > 0.01 && max_feet < s.limits.bounce_max_height_m,
        "it hopped: {max_feet}"
    );
    assert_eq!(w.outcome(), None);
    assert_eq!(w.quad_state().contact, dynland_sitl::ContactState::OnDeck);
    w.set_armed(false);
    w.step(1.1).unwrap();
    assert!(
        matches!(w.outcome(), Some(Outcome::Landed(_))),
        "{:?}",
        w.outcome()
    );
}

/// Given the quad resting on the deck after a soft touchdown, when an external autopilot (real
/// PX4 not knowing it is down) drives two motors to full and two nearly off with more than the
/// weight in total, then it tips over (a crash within 0.3-0.4 s); when it instead holds idle
/// with the same split at a tenth of the thrust (the weight pins the feet), it stays pending.
#[test]
fn fighting_the_deck_tips_over_but_idle_thrust_does_not() {
    let s = calm_static();
    let mut w = touched_down(&s);
    let t0 = w.time_s();
    // Front pair (1 front-right, 3 front-left) at full, rear pair near idle: pitch up.
    w.set_motor_commands([1.0, 0.15, 1.0, 0.15]).unwrap();
    let mut crash_t = None;
    for _ in 0..1000 {
        w.step(0.001).unwrap();
        if let Some(o) = w.outcome() {
            crash_t = Some(w.time_s());
            assert_eq!(o.crash_reason(), Some(CrashReason::TippedOver), "{o:?}");
            break;
        }
    }
    let dt = crash_t.expect("tipped over") - t0;
    assert!((0.29..0.45).contains(&dt), "after {dt} s");

    let mut w = touched_down(&s);
    w.set_motor_commands([0.1, 0.015, 0.1, 0.015]).unwrap();
    for _ in 0..1000 {
        w.step(0.001).unwrap();
    }
    assert!(w.outcome().is_none(), "{:?}", w.outcome());
    assert!(w.pending_touchdown().is_some());
}
