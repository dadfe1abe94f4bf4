//! Ground-vehicle GPS statistics, geodetic conversion, determinism.
#![allow(clippy::unwrap_used, clippy::expect_used)] // helpers outside #[test] fns
mod common;

use dynland_sitl::{AttitudeSetpoint, World};
use nalgebra::{UnitQuaternion, Vector3};

/// GPS at 2 Hz: fixes exactly every 0.5 s from t = 0; over 2000 fixes of the static platform the
/// errors have mean within 4 sigma / sqrt(N) of zero and standard deviation within 10 % of the
/// scenario sigmas (0.30 m per axis, 5 deg, 0.10 m/s); consecutive errors are uncorrelated.
#[test]
fn gps_noise_statistics() {
    let s = common::scenario("static");
    let mut w = World::new(&s, 42).unwrap();
    let truth = w.platform_pose();
    let mut fixes = Vec::new();
    while fixes.len() < 2000 {
        w.step(0.05).unwrap();
        while let Some(f) = w.poll_gps() {
            fixes.push(f);
        }
    }
    for (k, f) in fixes.iter().enumerate() {
        assert!(
            (f.t_s - 0.5 * k as f64).abs() < 1e-6,
            "fix {k} at {}",
            f.t_s
        );
        assert!((f.d_m + s.platform.deck_height_m).abs() < 1e-12);
    }
    let n = fixes.len() as f64;
    let stats = |e: Vec<f64>| {
        let m = e.iter().sum::<f64>() / n;
        let sd = (e.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (n - 1.0)).sqrt();
        let lag1 =
            e.windows(2).map(|p| (p[0] - m) * (p[1] - m)).sum::<f64>() / (n - 1.0) / (sd * sd);
        (m, sd, lag1)
    };
    let checks = [
        (
            fixes
                .iter()
                .map(|f| f.p_ne_m.x - truth.p_ned_m.x)
                .collect::<Vec<_>>(),
            s.gps.sigma_pos_m,
        ),
        (
            fixes.iter().map(|f| f.p_ne_m.y - truth.p_ned_m.y).collect(),
            s.gps.sigma_pos_m,
        ),
        (
            fixes
                .iter()
                .map(|f| f.heading_rad - truth.heading_rad)
                .collect(),
            s.gps.sigma_heading_rad,
        ),
        (
            fixes.iter().map(|f| f.v_ne_mps.x).collect(),
            s.gps.sigma_vel_mps,
        ),
    ];
    for (e, sigma) in checks {
        let (m, sd, r1) = stats(e);
        assert!(m.abs() < 4.0 * sigma / n.sqrt(), "mean {m} sigma {sigma}");
        assert!((sd / sigma - 1.0).abs() < 0.1, "sd {sd} sigma {sigma}");
        assert!(r1.abs() < 0.1, "lag-1 correlation {r1}");
    }
}

/// Latency: a fix measured at t is delivered at t + latency, with its measurement timestamp; a
/// moving platform's fixes follow its track.
#[test]
fn gps_latency_and_tracking() {
    let mut s = common::scenario("moving");
    s.gps.latency_s = 0.2;
    s.gps.sigma_pos_m = 0.0;
    s.gps.sigma_heading_rad = 0.0;
    s.gps.sigma_vel_mps = 0.0;
    s.ground_vehicle.start_delay_s = 0.0;
    let mut w = World::new(&s, 1).unwrap();
    w.step(0.19).unwrap();
    assert!(w.poll_gps().is_none());
    w.step(0.01).unwrap();
    let f0 = w.poll_gps().unwrap();
    assert_eq!(f0.t_s, 0.0);
    // Start the vehicle and follow it.
    w.place_quad(dynland_sitl::QuadInit {
        p_ned_m: Vector3::new(0.0, 0.0, -20.0),
        v_ned_mps: Vector3::zeros(),
        q_ned_frd: UnitQuaternion::identity(),
        omega_frd_radps: Vector3::zeros(),
        thrust_norm: 0.0,
    })
    .unwrap();
    let mut last = None;
    for _ in 0..100 {
        w.step(0.1).unwrap();
        while let Some(f) = w.poll_gps() {
            last = Some(f);
        }
    }
    let f = last.unwrap();
    let now = w.time_s();
    assert!(
        now - f.t_s >= 0.2 - 1e-9 && now - f.t_s < 0.7,
        "{now} {}",
        f.t_s
    );
    // Noise-free fix vs the truth at the fix time: the vehicle moved (now - t) at about 1 m/s since.
    let p = w.platform_pose();
    let lag = now - f.t_s;
    let d = (p.p_ned_m.xy() - f.p_ne_m).norm();
    assert!((d - lag * 1.0).abs() < 0.01, "{d} vs {lag}");
    assert!((f.v_ne_mps.norm() - 1.0).abs() < 1e-9);
}

/// The world's geodetic origin converts both ways to 1e-9 m.
#[test]
fn geodetic_round_trip() {
    let s = common::scenario("moving");
    let w = World::new(&s, 1).unwrap();
    let o = w.geodetic_origin();
    let p = Vector3::new(-3.9, -0.1, -0.4);
    let g = o.ned_to_geodetic(&p);
    assert!((o.geodetic_to_ned(&g) - p).norm() < 1e-9);
    assert!((g.alt_m - (s.origin.alt_m + 0.4)).abs() < 1e-12);
    assert!((o.origin.lat_rad - 42.36139f64.to_radians()).abs() < 1e-12);
}

fn run_log(seed: u64) -> (Vec<u64>, Vec<u64>) {
    let mut s = common::scenario("moving");
    s.ground_vehicle.start_delay_s = 0.0;
    // The same vehicle for every seed: only the noise differs (the check below).
    s.quad.thrust_to_weight_spread = 0.0;
    s.battery = None;
    let mut w = World::new(&s, seed).unwrap();
    w.set_armed(true);
    let mut log = Vec::new();
    let mut gps = Vec::new();
    // Take off, then hover in the blower field behind the moving platform with a scripted,
    // time-varying attitude.
    for k in 0..4000 {
        let t = k as f64 * 0.005;
        let th = if t < 1.0 { 0.75 } else { 1.0 / 1.75 };
        let sp = AttitudeSetpoint {
            q_ned_frd: UnitQuaternion::from_euler_angles(0.05 * (2.0 * t).sin(), -0.05, 0.1 * t),
            thrust_norm: th,
            ..Default::default()
        };
        w.set_setpoint(sp).unwrap();
        if k == 400 {
            let plat = w.platform_pose();
            w.place_quad(dynland_sitl::QuadInit {
                p_ned_m: plat.plat_to_ned(&Vector3::new(-1.5, 0.0, -0.4)),
                v_ned_mps: plat.v_ned_mps,
                q_ned_frd: UnitQuaternion::from_euler_angles(0.0, 0.0, plat.heading_rad),
                omega_frd_radps: Vector3::zeros(),
                thrust_norm: 1.0 / 1.75,
            })
            .unwrap();
        }
        w.step(0.005).unwrap();
        let st = w.quad_state();
        for v in st
            .p_ned_m
            .iter()
            .chain(st.v_ned_mps.iter())
            .chain(st.omega_frd_radps.iter())
        {
            log.push(v.to_bits());
        }
        log.extend(st.q_ned_frd.coords.iter().map(|v| v.to_bits()));
        while let Some(f) = w.poll_gps() {
            gps.push(f.p_ne_m.x.to_bits());
            gps.push(f.heading_rad.to_bits());
        }
    }
    (log, gps)
}

/// Same scenario and seed: bit-identical state and GPS logs; another seed: both differ.
#[test]
fn determinism_same_seed_identical_other_seed_differs() {
    let (a, ga) = run_log(5);
    let (b, gb) = run_log(5);
    let (c, gc) = run_log(6);
    assert_eq!(a.len(), 4000 * 13);
    assert!(a == b, "same seed differs");
    assert!(ga == gb);
    assert!(a != c, "turbulence did not depend on the seed");
    assert!(ga != gc);
    // The logs diverge only after the quad entered the turbulent field (k = 400), not before.
    assert_eq!(a[..400 * 13], c[..400 * 13]);
}
