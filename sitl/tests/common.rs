//! Shared helpers for the integration tests.
#![allow(clippy::unwrap_used, clippy::expect_used)] // helpers outside #[test] fns
#![allow(dead_code)]

use dynland_sitl::{QuadInit, Scenario, World};
use nalgebra::{UnitQuaternion, Vector3};

/// Loads `params/scenarios/<name>.toml`.
pub fn scenario(name: &str) -> Scenario {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../params/scenarios")
        .join(format!("{name}.toml"));
    Scenario::load(&p).unwrap()
}

/// The static scenario with the blowers off, no ambient wind and no gusts, and the idealised
/// paper vehicle (thrust-to-weight 1.75 for every seed, an ideal battery, no rotor drag, no
/// ground effect: the rigid body validated against rotorpy).
pub fn calm() -> Scenario {
    let mut s = scenario("static");
    s.quad.rotor_drag_per_s = 0.0;
    s.quad.ground_effect_max_gain = 1.0;
    s.quad.thrust_to_weight = 1.75;
    s.quad.thrust_to_weight_spread = 0.0;
    s.battery = None;
    s.wind.blower.enabled = false;
    s.wind.ambient_ned_mps = [0.0; 3];
    s.wind.ambient_sigma_mps = 0.0;
    s.wind.gust.clear();
    s.limits.time_limit_s = 3600.0;
    s.limits.max_height_m = 1.0e4;
    s.limits.max_distance_from_platform_m = 1.0e4;
    s
}

/// A world with the quad placed in the air, armed, at hover thrust, level, at rest.
pub fn hovering(s: &Scenario, p_ned_m: Vector3<f64>) -> World {
    let mut w = World::new(s, 1).unwrap();
    let th = w.hover_thrust_norm();
    w.place_quad(QuadInit {
        p_ned_m,
        v_ned_mps: Vector3::zeros(),
        q_ned_frd: UnitQuaternion::identity(),
        omega_frd_radps: Vector3::zeros(),
        thrust_norm: th,
    })
    .unwrap();
    w.set_armed(true);
    w.set_setpoint(dynland_sitl::AttitudeSetpoint::level(0.0, th))
        .unwrap();
    w
}

/// Roll angle (ZYX Euler) of an attitude, rad.
pub fn roll(q: &UnitQuaternion<f64>) -> f64 {
    q.euler_angles().0
}
