//! Wind field: mean profile, tapers, turbulence statistics, gusts.
#![allow(clippy::unwrap_used, clippy::expect_used)] // helpers outside #[test] fns
mod common;

use dynland_sitl::wind::WindField;
use dynland_sitl::World;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The mean blower wind equals the table at the sample distances (to 1e-12 m/s), blows along
/// -heading (south for the static platform, heading north), and vanishes outside the field.
#[test]
fn mean_profile_matches_table() {
    let s = common::scenario("static");
    let w = World::new(&s, 1).unwrap();
    let plat = w.platform_pose();
    let b = &s.wind.blower;
    for (i, l) in b.distance_m.iter().enumerate() {
        // 0.3 m above the deck, on the centre line, l behind the plate.
        let p = plat.plat_to_ned(&Vector3::new(-l, 0.0, -0.3));
        let v = w.wind_at(&p);
        assert!(
            (v - Vector3::new(-b.mean_mps[i], 0.0, 0.0)).norm() < 1e-12,
            "l {l}: {v:?}"
        );
        let sig = w.wind_sigma_at(&p);
        assert!((sig.x - b.sigma_mps[i]).abs() < 1e-12);
        assert!((sig.y - 0.5 * b.sigma_mps[i]).abs() < 1e-12);
    }
    // Linear between samples.
    let v = w.wind_at(&plat.plat_to_ned(&Vector3::new(-0.75, 0.0, -0.3)));
    assert!((v.x + 0.5 * (b.mean_mps[0] + b.mean_mps[1])).abs() < 1e-12);
    // Held between the plate and the first sample.
    let v = w.wind_at(&plat.plat_to_ned(&Vector3::new(-0.2, 0.0, -0.3)));
    assert!((v.x + b.mean_mps[0]).abs() < 1e-12);
    // Outside: ahead of the plate, beyond the far taper, beside the field, above the band.
    for p in [
        Vector3::new(0.5, 0.0, -0.3),
        Vector3::new(-4.6, 0.0, -0.3),
        Vector3::new(-2.0, 1.2, -0.3),
        Vector3::new(-2.0, 0.0, -1.4),
    ] {
        let v = w.wind_at(&plat.plat_to_ned(&p));
        assert!(v.norm() < 1e-12, "{p:?}: {v:?}");
    }
    // Smooth taper: half strength half-way through the lateral edge.
    let v = w.wind_at(&plat.plat_to_ned(&Vector3::new(-2.0, 0.95, -0.3)));
    assert!((v.x + 0.5 * b.mean_mps[3]).abs() < 1e-9, "{v:?}");
}

/// The blower wind rotates with the platform: heading east -> blows west.
#[test]
fn mean_wind_follows_heading() {
    let mut s = common::scenario("static");
    s.ground_vehicle.start_heading_rad = std::f64::consts::FRAC_PI_2;
    let w = World::new(&s, 1).unwrap();
    let plat = w.platform_pose();
    let v = w.wind_at(&plat.plat_to_ned(&Vector3::new(-1.0, 0.0, -0.3)));
    let mean_1m = s.wind.blower.mean_mps[1];
    assert!(
        (v - Vector3::new(0.0, -mean_1m, 0.0)).norm() < 1e-12,
        "{v:?}"
    );
}

/// Given blowers carried by a platform driving north at 5 m/s (the truck's table), when the mean
/// wind is sampled in the field, then the air relative to the platform is the table (to 1e-12
/// m/s) and the ground-frame air moves with the platform; outside the field only the ambient air
/// remains (still air: 5 m/s relative to the platform); half-way through the lateral taper the
/// carried part is half. With `frame = "ground"` the table is the ground-frame air.
#[test]
fn carried_blowers_blow_relative_to_the_platform() {
    use dynland_sitl::scenario::BlowerFrame;
    use dynland_sitl::PlatformPose;
    let s = common::scenario("truck");
    assert_eq!(s.wind.blower.frame, BlowerFrame::Platform);
    let plat = PlatformPose {
        p_ned_m: Vector3::new(10.0, -3.0, -0.4),
        heading_rad: 0.0,
        v_ned_mps: Vector3::new(5.0, 0.0, 0.0),
        speed_mps: 5.0,
        yaw_rate_radps: 0.0,
        accel_mps2: 0.0,
    };
    let b = &s.wind.blower;
    let carried = WindField::new(&s.wind, ChaCha8Rng::seed_from_u64(1));
    for (i, l) in b.distance_m.iter().enumerate() {
        let p = plat.plat_to_ned(&Vector3::new(-l, 0.0, -0.3));
        let rel = carried.mean_at(&p, &plat, 0.0) - plat.v_ned_mps;
        assert!(
            (rel - Vector3::new(-b.mean_mps[i], 0.0, 0.0)).norm() < 1e-12,
            "l {l}: {rel:?}"
        );
    }
    let outside = plat.plat_to_ned(&Vector3::new(-2.0, 3.0, -0.3));
    assert!(carried.mean_at(&outside, &plat, 0.0).norm() < 1e-12);
    let edge = plat.plat_to_ned(&Vector3::new(
        -2.0,
        b.half_width_m + 0.5 * b.edge_taper_m,
        -0.3,
    ));
    let v = carried.mean_at(&edge, &plat, 0.0);
    assert!((v.x - 0.5 * (5.0 - b.mean_mps[3])).abs() < 1e-9, "{v:?}");

    let mut g = s.wind.clone();
    g.blower.frame = BlowerFrame::Ground;
    let ground = WindField::new(&g, ChaCha8Rng::seed_from_u64(1));
    let p = plat.plat_to_ned(&Vector3::new(-1.0, 0.0, -0.3));
    let v = ground.mean_at(&p, &plat, 0.0);
    assert!(
        (v - Vector3::new(-b.mean_mps[1], 0.0, 0.0)).norm() < 1e-12,
        "{v:?}"
    );
}

/// Turbulence at a fixed point 2 m behind the plate (mean 3.4 m/s, sigma 0.8 m/s, L = 1 m):
/// over 1000 s at 2 ms the sample standard deviations are within 10 % of sigma (longitudinal)
/// and of 0.5 sigma (lateral, vertical), the sample mean is within 0.05 m/s of the table, and the
/// autocorrelation at a lag of L / U is exp(-1) +- 0.08, at 3 L / U below 0.15.
#[test]
fn turbulence_statistics() {
    let s = common::scenario("static");
    let world = World::new(&s, 1).unwrap();
    let plat = world.platform_pose();
    let mut wf = WindField::new(&s.wind, ChaCha8Rng::seed_from_u64(7));
    let p = plat.plat_to_ned(&Vector3::new(-2.0, 0.0, -0.3));
    let dt = 0.002;
    let n = 500_000;
    let mut u = Vec::with_capacity(n);
    let mut lat = Vec::with_capacity(n);
    let mut vert = Vec::with_capacity(n);
    for k in 0..n {
        let v = wf.advance(&p, &Vector3::zeros(), &plat, k as f64 * dt, dt);
        u.push(-v.x); // blowing south: longitudinal speed = -north
        lat.push(v.y);
        vert.push(v.z);
    }
    let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
    let std = |x: &[f64]| {
        let m = mean(x);
        (x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (x.len() - 1) as f64).sqrt()
    };
    let (mu, su) = (mean(&u), std(&u));
    let (m_tab, s_tab) = (s.wind.blower.mean_mps[3], s.wind.blower.sigma_mps[3]);
    assert!((mu - m_tab).abs() < 0.05, "mean {mu}");
    assert!((su / s_tab - 1.0).abs() < 0.1, "sigma_u {su}");
    assert!(
        (std(&lat) / (0.5 * s_tab) - 1.0).abs() < 0.1,
        "sigma_v {}",
        std(&lat)
    );
    assert!(
        (std(&vert) / (0.5 * s_tab) - 1.0).abs() < 0.1,
        "sigma_w {}",
        std(&vert)
    );
    let acf = |x: &[f64], lag: usize| {
        let m = mean(x);
        let var: f64 = x.iter().map(|v| (v - m) * (v - m)).sum();
        let c: f64 = (0..x.len() - lag)
            .map(|i| (x[i] - m) * (x[i + lag] - m))
            .sum();
        c / var
    };
    // L / U with L = 1 m and U the table mean at 2 m.
    let lag1 = (1.0 / m_tab / dt).round() as usize;
    let r1 = acf(&u, lag1);
    assert!((r1 - (-1.0f64).exp()).abs() < 0.08, "acf(L/U) = {r1}");
    let r3 = acf(&u, 3 * lag1);
    assert!(r3 < 0.15, "acf(3L/U) = {r3}");
    let r0 = acf(&u, 1);
    assert!(r0 > 0.98, "acf(1 step) = {r0}");
}

/// Frozen turbulence: a body moving with the mean air decorrelates only at the advection floor;
/// one moving at 5 m/s relative to the air decorrelates 10 times faster (in time).
#[test]
fn turbulence_advected_by_air_relative_speed() {
    let mut s = common::scenario("static");
    s.wind.blower.enabled = false;
    s.wind.ambient_sigma_mps = 1.0;
    let world = World::new(&s, 1).unwrap();
    let plat = world.platform_pose();
    let dt = 0.01;
    let corr_after = |speed: f64| {
        let mut wf = WindField::new(&s.wind, ChaCha8Rng::seed_from_u64(11));
        let (mut num, mut den) = (0.0, 0.0);
        let lag = 20; // 0.2 s
        let mut hist = Vec::new();
        for k in 0..200_000 {
            let v = wf.advance(
                &Vector3::zeros(),
                &Vector3::new(speed, 0.0, 0.0),
                &plat,
                k as f64 * dt,
                dt,
            );
            hist.push(v.x);
        }
        for i in 0..hist.len() - lag {
            num += hist[i] * hist[i + lag];
            den += hist[i] * hist[i];
        }
        num / den
    };
    // floor 0.5 m/s: exp(-0.1) = 0.905; 5 m/s: exp(-1) = 0.368.
    let slow = corr_after(0.0);
    let fast = corr_after(5.0);
    assert!((slow - (-0.1f64).exp()).abs() < 0.05, "{slow}");
    assert!((fast - (-1.0f64).exp()).abs() < 0.08, "{fast}");
}

/// A 1-cosine gust peaks at its amplitude half-way and is zero outside its window.
#[test]
fn gust_is_one_minus_cosine() {
    let mut s = common::calm();
    s.wind.gust.push(dynland_sitl::scenario::GustConfig {
        start_s: 1.0,
        duration_s: 2.0,
        amplitude_ned_mps: [0.0, 3.0, 0.0],
    });
    let world = World::new(&s, 1).unwrap();
    let wf = WindField::new(&s.wind, ChaCha8Rng::seed_from_u64(1));
    let _ = world;
    assert_eq!(wf.gust_at(0.99), Vector3::zeros());
    assert!((wf.gust_at(2.0) - Vector3::new(0.0, 3.0, 0.0)).norm() < 1e-12);
    assert!((wf.gust_at(1.5).y - 1.5).abs() < 1e-12);
    assert_eq!(wf.gust_at(3.01), Vector3::zeros());
}

/// In the world, a quad hovering 1.5 m behind the plate is pushed backwards by the blower drag
/// (about c U^2 + k U = 0.035 * 5.2^2 + 0.4 * 5.2 = 3.0 m/s^2 at rest: quadratic and rotor drag)
/// and the wind it sees fluctuates.
#[test]
fn quad_in_blower_field_is_pushed_back() {
    let s = common::scenario("static");
    let plat = World::new(&s, 1).unwrap().platform_pose();
    let p0 = plat.plat_to_ned(&Vector3::new(-1.5, 0.0, -0.3));
    let mut w = common::hovering(&s, p0);
    let mut seen = Vec::new();
    for _ in 0..500 {
        w.step(0.001).unwrap();
        seen.push(w.wind_at_quad().x);
    }
    let st = w.quad_state();
    // 0.5 s at about 3 m/s^2: about 38 cm south (backwards), with gusts between 15 and 80 cm.
    let dx = p0.x - st.p_ned_m.x;
    assert!(dx > 0.15 && dx < 0.8, "pushed {dx}");
    let spread = seen.iter().cloned().fold(f64::MIN, f64::max)
        - seen.iter().cloned().fold(f64::MAX, f64::min);
    assert!(spread > 0.1, "turbulence spread {spread}");
}
