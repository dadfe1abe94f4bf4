//! What PX4's EKF2 makes of the truth: the estimate the autopilot streams (LOCAL_POSITION_NED,
//! ATTITUDE_QUATERNION, ATTITUDE, GLOBAL_POSITION_INT) and flies its own modes with. The camera
//! renders from the TRUE pose; only this estimate is perturbed, so the app's vision-vs-telemetry
//! consistency sees what it would on a real vehicle.
//!
//! Error model (all seeded, ChaCha stream 4 of the world seed; `dt` the shell's step):
//! - velocity error e_v: first-order Gauss-Markov per axis (sigma `vel_noise_mps`, correlation
//!   time `vel_noise_tau_s`): smooth, no independent jumps between messages;
//! - position error from it: e_p' = e_v - e_p / `pos_from_vel_tau_s` (a leaky integral: the
//!   reported position drifts the way the reported velocity says, the GNSS fusion pulls it back),
//!   plus white noise `pos_noise_m` per sample and axis;
//! - horizontal bias: Gauss-Markov per axis (sigma `pos_bias_xy_sigma_m`, `pos_bias_xy_tau_s`),
//!   started from its stationary distribution;
//! - vertical (baro) offset: at boot, its magnitude uniform in [`baro_offset_min_m`,
//!   `baro_offset_max_m`] and its sign random, plus a random walk of
//!   `baro_drift_m_per_sqrt_s` (metres per square root of a second), plus a smooth error e_z,
//!   the leaky integral of a Gauss-Markov rate r (sigma `vert_rate_sigma_mps`, correlation time
//!   `vert_rate_tau_s`): e_z' = r − e_z / `vert_pull_tau_s`, started from its stationary
//!   sigma σ_r √(τ_r τ_p² / (τ_r + τ_p)). PX4 SIH's EKF2, whose height refers to the GNSS by
//!   default (EKF2_HGT_REF), was 0.38 m (1 sigma) off its truth in a 100 s follow, and its
//!   error changed smoothly: by 0.011 m in 0.1 s, 0.052 in 0.5 s, 0.095 in 1 s, 0.17 in 2 s,
//!   0.35 in 5 s (ULog, `vehicle_local_position` against `vehicle_local_position_groundtruth`);
//!   a first-order Gauss-Markov error of the same sigma would change by 0.20 m in 1 s and jump
//!   by 3 cm between two 50 Hz samples;
//! - attitude: a constant bias (roll and pitch uniform in +-`att_bias_max_deg`, yaw in
//!   +-`yaw_bias_max_deg`) plus Gauss-Markov noise (sigma `att_noise_deg`, `att_noise_tau_s`) per
//!   body axis, applied as a body-side rotation of the true attitude.
//!
//! Body rates and the contact flag stay the truth.

use nalgebra::{UnitQuaternion, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::VehicleTruth;
use crate::scenario::TelemetryConfig;

/// The estimator's error state (module docs).
#[derive(Debug, Clone)]
pub struct EkfErrors {
    cfg: TelemetryConfig,
    rng: ChaCha8Rng,
    e_v: Vector3<f64>,
    e_p: Vector3<f64>,
    bias_xy: Vector2<f64>,
    baro_m: f64,
    vert_m: f64,
    vert_rate_mps: f64,
    att_noise: Vector3<f64>,
    att_bias: Vector3<f64>,
}

fn gm_step(x: f64, sigma: f64, tau_s: f64, dt_s: f64, n: f64) -> f64 {
    let a = (-dt_s / tau_s).exp();
    x * a + sigma * (1.0 - a * a).max(0.0).sqrt() * n
}

impl EkfErrors {
    /// The errors at boot for `seed`.
    pub fn new(cfg: &TelemetryConfig, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(4);
        let mut n = || -> f64 { StandardNormal.sample(&mut rng) };
        let bias_xy = Vector2::new(n(), n()) * cfg.pos_bias_xy_sigma_m;
        let e_v = Vector3::new(n(), n(), n()) * cfg.vel_noise_mps;
        let vert_m = n() * cfg.vert_error_sigma_m();
        let vert_rate_mps = n() * cfg.vert_rate_sigma_mps;
        let att_noise = Vector3::new(n(), n(), n()) * cfg.att_noise_deg.to_radians();
        let mut u = |max: f64| -> f64 { rng.random_range(-1.0..=1.0) * max };
        // One draw r in [-1, 1]: offset = sign(r) (min + |r| (max - min)) (= r max for min 0).
        let r = u(1.0);
        let (lo, hi) = (cfg.baro_offset_min_m, cfg.baro_offset_max_m);
        let baro_m = r.signum() * (lo + r.abs() * (hi - lo));
        let att_bias = Vector3::new(
            u(cfg.att_bias_max_deg.to_radians()),
            u(cfg.att_bias_max_deg.to_radians()),
            u(cfg.yaw_bias_max_deg.to_radians()),
        );
        Self {
            cfg: cfg.clone(),
            rng,
            e_v,
            e_p: Vector3::zeros(),
            bias_xy,
            baro_m,
            vert_m,
            vert_rate_mps,
            att_noise,
            att_bias,
        }
    }

    fn normal(&mut self) -> f64 {
        StandardNormal.sample(&mut self.rng)
    }

    /// Advances the slowly varying errors by `dt_s`.
    pub fn advance(&mut self, dt_s: f64) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        let c = self.cfg.clone();
        for i in 0..3 {
            let n = self.normal();
            self.e_v[i] = gm_step(self.e_v[i], c.vel_noise_mps, c.vel_noise_tau_s, dt_s, n);
            self.e_p[i] += (self.e_v[i] - self.e_p[i] / c.pos_from_vel_tau_s) * dt_s;
            let n = self.normal();
            let s = c.att_noise_deg.to_radians();
            self.att_noise[i] = gm_step(self.att_noise[i], s, c.att_noise_tau_s, dt_s, n);
        }
        for i in 0..2 {
            let n = self.normal();
            self.bias_xy[i] = gm_step(
                self.bias_xy[i],
                c.pos_bias_xy_sigma_m,
                c.pos_bias_xy_tau_s,
                dt_s,
                n,
            );
        }
        let n = self.normal();
        self.baro_m += c.baro_drift_m_per_sqrt_s * dt_s.sqrt() * n;
        let n = self.normal();
        self.vert_rate_mps = gm_step(
            self.vert_rate_mps,
            c.vert_rate_sigma_mps,
            c.vert_rate_tau_s,
            dt_s,
            n,
        );
        self.vert_m += (self.vert_rate_mps - self.vert_m / c.vert_pull_tau_s) * dt_s;
    }

    /// The slowly varying position error now (bias, baro and the velocity-driven part; no white
    /// noise), NED m.
    pub fn position_error_m(&self) -> Vector3<f64> {
        self.e_p + Vector3::new(self.bias_xy.x, self.bias_xy.y, self.baro_m + self.vert_m)
    }

    /// The velocity error now, NED m/s.
    pub fn velocity_error_mps(&self) -> Vector3<f64> {
        self.e_v
    }

    /// The attitude error now (body-side rotation vector), rad.
    pub fn attitude_error_rad(&self) -> Vector3<f64> {
        self.att_bias + self.att_noise
    }

    /// The estimate of `truth`: position, velocity and attitude perturbed (module docs); the
    /// position's white noise is drawn here. The geodetic position is left to the caller.
    pub fn estimate(&mut self, truth: &VehicleTruth) -> VehicleTruth {
        let s = self.cfg.pos_noise_m;
        let white = Vector3::new(self.normal(), self.normal(), self.normal()) * s;
        VehicleTruth {
            p_ned_m: truth.p_ned_m + self.position_error_m() + white,
            v_ned_mps: truth.v_ned_mps + self.e_v,
            q_ned_frd: truth.q_ned_frd
                * UnitQuaternion::from_scaled_axis(self.attitude_error_rad()),
            ..*truth
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(rate_sigma_mps: f64, rate_tau_s: f64, pull_tau_s: f64) -> TelemetryConfig {
        let text = format!(
            "pos_noise_m = 0.0\nvel_noise_mps = 0.0\nvel_noise_tau_s = 1.0\n\
             pos_from_vel_tau_s = 1.0\npos_bias_xy_sigma_m = 0.0\npos_bias_xy_tau_s = 1.0\n\
             baro_offset_max_m = 0.0\nbaro_drift_m_per_sqrt_s = 0.0\n\
             vert_rate_sigma_mps = {rate_sigma_mps}\nvert_rate_tau_s = {rate_tau_s}\n\
             vert_pull_tau_s = {pull_tau_s}\n\
             att_noise_deg = 0.0\natt_noise_tau_s = 1.0\natt_bias_max_deg = 0.0\n\
             yaw_bias_max_deg = 0.0\n"
        );
        toml::from_str(&text).expect("telemetry config")
    }

    #[test]
    fn given_a_vertical_error_when_advanced_then_its_sigma_and_smoothness_are_px4_sihs() {
        // Given the shipped scenarios' vertical error (rate 0.1 m/s for 5 s, pull-back 5.5 s:
        // a stationary sigma of 0.38 m), 50 Hz steps
        let cfg = config(0.1, 5.0, 5.5);
        assert!((cfg.vert_error_sigma_m() - 0.38).abs() < 0.005);
        let dt = 0.02;
        let mut e = EkfErrors::new(&cfg, 7);
        // When 8000 s are advanced
        let zs: Vec<f64> = (0..400_000)
            .map(|_| {
                e.advance(dt);
                e.position_error_m().z
            })
            .collect();
        // Then its standard deviation is 0.38 m (tolerance 15 %: 800 correlation times of a
        // second-order process give about 5 % sampling error, 1 sigma)
        let n = zs.len() as f64;
        let mean = zs.iter().sum::<f64>() / n;
        let sd = (zs.iter().map(|z| (z - mean).powi(2)).sum::<f64>() / n).sqrt();
        assert!((sd / 0.38 - 1.0).abs() < 0.15, "sigma {sd}");
        // and it changes as PX4 SIH's EKF2 height error did, 0.095 m in 1 s and 0.35 m in 5 s
        // (tolerance 30 %: one 100 s flight measured them), and smoothly: no more than its
        // 0.011 m in 0.1 s (which holds the ULog's sampling jitter too)
        let change = |lag_s: f64| {
            let k = (lag_s / dt).round() as usize;
            let d: Vec<f64> = zs.iter().zip(&zs[k..]).map(|(a, b)| b - a).collect();
            (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt()
        };
        for (lag_s, sih_m) in [(1.0, 0.095), (5.0, 0.35)] {
            let c = change(lag_s);
            assert!((c / sih_m - 1.0).abs() < 0.3, "change over {lag_s} s: {c}");
        }
        let c = change(0.1);
        assert!(c <= 0.011, "change over 0.1 s: {c}");
        // and the horizontal axes stay exact (no horizontal error configured)
        assert_eq!(e.position_error_m().x, 0.0);
    }
}
