//! The vehicle as built differs from the app's defaults and from seed to seed: thrust-to-weight
//! around each scenario's nominal, and the autopilot's MPC_THR_HOVER off the true hover thrust.
#![allow(clippy::unwrap_used, clippy::expect_used)]
mod common;

use dynland_sitl::px4::Px4Config;
use dynland_sitl::{StepperConfig, World, WorldStepper};

/// The app's default hover thrust (thrust_to_weight 1.75).
const APP_DEFAULT_HOVER: f64 = 1.0 / 1.75;

fn stepper(name: &str, seed: u64, hover_param: Option<f64>) -> WorldStepper {
    let cfg = StepperConfig {
        px4: Px4Config {
            hover_param_norm: hover_param,
            ..Px4Config::default()
        },
        camera: None,
        external_autopilot: false,
        ..StepperConfig::default()
    };
    WorldStepper::new(&common::scenario(name), seed, &cfg).unwrap()
}

/// Given the three shipped scenarios, when worlds are built for seeds 0..200, then each
/// thrust-to-weight stays within the nominal +-spread, the draws spread over most of that band,
/// their mean is the nominal (within 2 %), and the mean hover thrust is not the app's default.
#[test]
fn thrust_to_weight_is_drawn_around_each_scenarios_nominal() {
    for name in ["moving", "static", "truck"] {
        let s = common::scenario(name);
        let nominal = s.quad.thrust_to_weight;
        let spread = s.quad.thrust_to_weight_spread;
        assert!(spread > 0.0, "{name}: a spread is configured");
        let draws: Vec<f64> = (0..200)
            .map(|seed| World::new(&s, seed).unwrap().thrust_to_weight())
            .collect();
        let (lo, hi) = draws
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
        assert!(lo >= nominal * (1.0 - spread) - 1e-12, "{name}: {lo}");
        assert!(hi <= nominal * (1.0 + spread) + 1e-12, "{name}: {hi}");
        assert!(hi - lo > 1.5 * spread * nominal, "{name}: {lo}..{hi}");
        let mean = draws.iter().sum::<f64>() / draws.len() as f64;
        assert!((mean / nominal - 1.0).abs() < 0.02, "{name}: mean {mean}");
        let mean_hover = draws.iter().map(|t| 1.0 / t).sum::<f64>() / draws.len() as f64;
        assert!(
            (mean_hover - APP_DEFAULT_HOVER).abs() > 0.03,
            "{name}: mean hover {mean_hover} vs the app's {APP_DEFAULT_HOVER}"
        );
    }
}

/// Given one seed, when the world is built twice, then the vehicle is the same; given another
/// seed, it differs.
#[test]
fn the_vehicle_is_a_function_of_the_seed() {
    let s = common::scenario("moving");
    let a = World::new(&s, 7).unwrap().thrust_to_weight();
    let b = World::new(&s, 7).unwrap().thrust_to_weight();
    let c = World::new(&s, 8).unwrap().thrust_to_weight();
    assert_eq!(a.to_bits(), b.to_bits());
    assert_ne!(a.to_bits(), c.to_bits());
}

/// Given the moving scenario (hover_param_error_frac 0.08), when steppers are built for seeds
/// 0..100, then the emulated PX4 flies with the true hover thrust but reports an MPC_THR_HOVER
/// within +-8 % of it, different from it, both above and below it over the seeds; and when the
/// shell gives a value (campaign --px4-hover-param), that value is reported.
#[test]
fn mpc_thr_hover_is_the_true_hover_thrust_with_a_seeded_error_unless_overridden() {
    let err = common::scenario("moving")
        .autopilot
        .expect("[autopilot]")
        .hover_param_error_frac;
    let (mut above, mut below) = (0, 0);
    for seed in 0..100 {
        let st = stepper("moving", seed, None);
        let truth = st.world().hover_thrust_norm();
        let cfg = st.px4().config();
        assert_eq!(cfg.hover_thrust_norm, truth);
        let reported = cfg.hover_param_norm.expect("an MPC_THR_HOVER of its own");
        let rel = reported / truth - 1.0;
        assert!(rel.abs() <= err + 1e-12, "seed {seed}: {rel}");
        assert!(rel != 0.0, "seed {seed}");
        if rel > 0.0 {
            above += 1;
        } else {
            below += 1;
        }
    }
    assert!(above > 20 && below > 20, "{above} above, {below} below");
    let st = stepper("moving", 3, Some(0.5));
    assert_eq!(st.px4().config().hover_param_norm, Some(0.5));
}

/// Given a scenario whose spread is out of range, or so wide that a draw could not lift the
/// vehicle, or an MPC_THR_HOVER error out of range, when it is validated, then the error names
/// the key, the value and the allowed range.
#[test]
fn vehicle_spreads_are_range_checked() {
    let mut s = common::scenario("static");
    s.quad.thrust_to_weight_spread = 0.6;
    let e = s.validate().unwrap_err();
    assert_eq!(e.key, "quad.thrust_to_weight_spread");
    assert!(e.allowed.contains("0.5"), "{e}");
    let mut s = common::scenario("static");
    s.quad.thrust_to_weight = 1.1;
    s.quad.thrust_to_weight_spread = 0.1;
    let e = s.validate().unwrap_err();
    assert_eq!(e.key, "quad.thrust_to_weight_spread");
    let mut s = common::scenario("static");
    if let Some(a) = s.autopilot.as_mut() {
        a.hover_param_error_frac = -0.1;
    }
    let e = s.validate().unwrap_err();
    assert_eq!(e.key, "autopilot.hover_param_error_frac");
    assert!(e.value.contains("-0.1"), "{e}");
}

/// Given the moving scenario's battery and a quad hovering high up on a constant command, when
/// 30 s pass, then the motors deliver less thrust for the same command (the quad sinks), the
/// battery's voltage and charge fall, and the emulated PX4's SYS_STATUS reports the world's
/// voltage and charge.
#[test]
fn the_battery_sags_the_thrust_and_sys_status_reports_it() {
    use dynland_sitl::px4::{Px4Emulator, VehicleTruth};
    use mavlink::dialects::common::MavMessage;
    use nalgebra::Vector3;
    let mut s = common::scenario("moving");
    s.wind.blower.enabled = false;
    s.limits.max_height_m = 1.0e4;
    s.limits.time_limit_s = 1.0e3;
    let mut w = common::hovering(&s, Vector3::new(0.0, 0.0, -500.0));
    w.step(1.0).unwrap();
    let f0: f64 = w.motor_state().thrust_n.iter().sum();
    let b0 = w.battery().expect("a battery");
    let z0 = w.quad_state().p_ned_m.z;
    w.step(30.0).unwrap();
    let f1: f64 = w.motor_state().thrust_n.iter().sum();
    let b1 = w.battery().unwrap();
    assert!(f1 < f0 * 0.97, "{f1} vs {f0}");
    assert!(b1.voltage_v < b0.voltage_v - 0.15, "{b1:?} vs {b0:?}");
    assert!(
        b1.remaining_frac < b0.remaining_frac - 0.08,
        "{b1:?} vs {b0:?}"
    );
    assert!(w.quad_state().p_ned_m.z > z0 + 5.0, "sinks");
    let mut e = Px4Emulator::new(&Default::default()).unwrap();
    let truth = VehicleTruth {
        battery: Some(b1),
        ..VehicleTruth::at_rest(Vector3::zeros(), false)
    };
    let sys = e
        .tick(0.0, &truth)
        .into_iter()
        .find_map(|(_, m)| match m {
            MavMessage::SYS_STATUS(d) => Some(d),
            _ => None,
        })
        .expect("SYS_STATUS");
    assert_eq!(sys.voltage_battery, (b1.voltage_v * 1000.0).round() as u16);
    assert_eq!(
        sys.battery_remaining,
        (b1.remaining_frac * 100.0).round() as i8
    );
    assert!(sys.current_battery > 0);
}

/// Places a level quad at rest with its rotors `rotor_height_m` above the deck (platform frame
/// x = `x_plat_m`, beside the deck when off it) on a constant thrust of `frac` x weight, and
/// returns its vertical speed after 0.2 s (negative: rising).
fn vz_after(s: &dynland_sitl::Scenario, x_plat_m: f64, rotor_height_m: f64, frac: f64) -> f64 {
    use dynland_sitl::QuadInit;
    use nalgebra::{UnitQuaternion, Vector3};
    let mut w = World::new(s, 2).unwrap();
    let plat = w.platform_pose();
    let th = frac * w.hover_thrust_norm();
    w.place_quad(QuadInit {
        p_ned_m: plat.plat_to_ned(&Vector3::new(x_plat_m, 0.0, -rotor_height_m)),
        v_ned_mps: Vector3::zeros(),
        q_ned_frd: UnitQuaternion::from_euler_angles(0.0, 0.0, plat.heading_rad),
        omega_frd_radps: Vector3::zeros(),
        thrust_norm: th,
    })
    .unwrap();
    w.set_armed(true);
    w.set_setpoint(dynland_sitl::AttitudeSetpoint::level(plat.heading_rad, th))
        .unwrap();
    w.step(0.2).unwrap();
    w.quad_state().v_ned_mps.z
}

/// Given the static deck and 0.97 x the hover thrust, when the quad starts with its rotors
/// 6 cm above the deck, then the ground effect (gain about 1.075 there) lifts it; 6 cm above the
/// deck's height but beside the deck (the ground 0.47 m under the rotors), or with the ground
/// effect off, it sinks.
#[test]
fn ground_effect_acts_over_the_surface_under_the_rotors() {
    let mut s = common::calm();
    s.quad.ground_effect_max_gain = 1.3;
    let over = vz_after(&s, -0.3, 0.06, 0.97);
    let beside = vz_after(&s, -1.5, 0.06, 0.97);
    s.quad.ground_effect_max_gain = 1.0;
    let off = vz_after(&s, -0.3, 0.06, 0.97);
    assert!(over < -0.02, "over the deck: vz {over}");
    assert!(beside > 0.03, "beside the deck: vz {beside}");
    assert!(off > 0.03, "no ground effect: vz {off}");
}

/// Given the shipped scenarios, then each has a rotor drag (absent from the app's model) and a
/// ground effect.
#[test]
fn shipped_scenarios_have_rotor_drag_and_ground_effect() {
    for name in ["moving", "static", "truck"] {
        let s = common::scenario(name);
        assert!(s.quad.rotor_drag_per_s > 0.2, "{name}");
        assert!(s.quad.ground_effect_max_gain > 1.0, "{name}");
    }
}

/// Given the shipped scenarios' [autopilot] clock keys, when the local clocks of seeds 0..200
/// are drawn, then each rate lies in [clock_rate_min, clock_rate_max] (all below 1: the
/// autopilot's clock is slower than the companion's) and the offsets in [0, max], spread over
/// those ranges; the same seed gives the same clock.
#[test]
fn the_local_clock_runs_faster_than_the_autopilot_by_a_seeded_factor() {
    use dynland_sitl::clock::LocalClock;
    for name in ["moving", "static", "truck"] {
        let s = common::scenario(name);
        let ap = s.autopilot.clone().expect("[autopilot]");
        assert!(ap.clock_rate_max <= 1.0 && ap.clock_rate_min < ap.clock_rate_max);
        let clocks: Vec<LocalClock> = (0..200).map(|seed| LocalClock::of(&s, seed)).collect();
        for c in &clocks {
            assert!(
                c.rate >= ap.clock_rate_min && c.rate <= ap.clock_rate_max,
                "{c:?}"
            );
            assert!(c.offset_s >= 0.0 && c.offset_s <= ap.local_clock_offset_max_s);
        }
        let lo = clocks.iter().map(|c| c.rate).fold(f64::MAX, f64::min);
        let hi = clocks.iter().map(|c| c.rate).fold(f64::MIN, f64::max);
        assert!(
            hi - lo > 0.8 * (ap.clock_rate_max - ap.clock_rate_min),
            "{lo}..{hi}"
        );
        assert_eq!(LocalClock::of(&s, 5), clocks[5]);
        assert!(clocks.iter().filter(|c| c.offset_s > 1.0).count() > 150);
    }
}
