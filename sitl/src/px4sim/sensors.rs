//! The vehicle's own sensors as a real PX4 reads them (HIL_SENSOR, HIL_GPS): pure, seeded
//! (stream 7 of the world's seed), time as an input.
//!
//! - IMU: specific force f = R^T (a - g) and body rates ω from the world's truth, plus a turn-on
//!   bias (1 sigma `*_bias_sigma_*`), a bias random walk (`*_bias_walk_*` per √Hz), white noise
//!   σ = density · √(rate) and rotor vibration (σ = `*_vibration_*` · collective thrust).
//! - Magnetometer: the earth field B_ned = |B| (cos I cos D, cos I sin D, sin I) (declination D,
//!   inclination I at the origin), rotated into the body, plus a residual hard-iron offset and
//!   white noise, gauss.
//! - Barometer: the ISA standard atmosphere (the one PX4 inverts, sea level 1013.25 hPa,
//!   15 degC, lapse 6.5 K/km) at the true altitude plus a boot offset, a random-walk drift and
//!   white noise, all as altitude.
//! - GPS: the true position plus a Gauss-Markov error (σ `gps_pos_bias_sigma_m`, τ
//!   `gps_pos_bias_tau_s`; vertical twice) and white noise; the velocity with white noise.

use nalgebra::{UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::quad::GRAVITY_MPS2;
use crate::scenario::SensorsConfig;

/// ISA sea-level pressure, Pa.
pub const ISA_SEA_LEVEL_PA: f64 = 101_325.0;
/// ISA sea-level temperature, K.
pub const ISA_SEA_LEVEL_K: f64 = 288.15;
/// ISA temperature lapse rate in the troposphere, K/m.
pub const ISA_LAPSE_K_PER_M: f64 = 0.0065;
/// Exponent g M / (R L) of the ISA troposphere.
const ISA_EXPONENT: f64 = 5.255_88;

/// ISA static pressure at `alt_m` above mean sea level, Pa:
/// p = p0 (1 - L h / T0)^(g M / (R L)).
pub fn isa_pressure_pa(alt_m: f64) -> f64 {
    ISA_SEA_LEVEL_PA * (1.0 - ISA_LAPSE_K_PER_M * alt_m / ISA_SEA_LEVEL_K).powf(ISA_EXPONENT)
}

/// The altitude whose ISA pressure is `p_pa` (the inverse of [`isa_pressure_pa`]), m.
pub fn isa_altitude_m(p_pa: f64) -> f64 {
    ISA_SEA_LEVEL_K / ISA_LAPSE_K_PER_M * (1.0 - (p_pa / ISA_SEA_LEVEL_PA).powf(1.0 / ISA_EXPONENT))
}

/// The earth's magnetic field at the origin, NED, gauss.
pub fn earth_field_ned_gauss(cfg: &SensorsConfig) -> Vector3<f64> {
    let (d, i) = (cfg.mag_declination_rad, cfg.mag_inclination_rad);
    Vector3::new(i.cos() * d.cos(), i.cos() * d.sin(), i.sin()) * cfg.mag_strength_gauss
}

/// One IMU sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuSample {
    /// Specific force, FRD, m/s^2 (at rest, level: (0, 0, -g)).
    pub accel_frd_mps2: Vector3<f64>,
    /// Body rates, FRD, rad/s.
    pub gyro_frd_radps: Vector3<f64>,
}

/// One barometer sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaroSample {
    /// Static pressure, hPa.
    pub pressure_hpa: f64,
    /// Air temperature, degC.
    pub temperature_degc: f64,
    /// The pressure's ISA altitude, m above mean sea level.
    pub pressure_alt_m: f64,
}

/// One GPS solution's errors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GpsErrors {
    /// Position error, NED, m.
    pub p_err_ned_m: Vector3<f64>,
    /// Velocity error, NED, m/s.
    pub v_err_ned_mps: Vector3<f64>,
}

/// The sensors' error states (module docs).
#[derive(Debug, Clone)]
pub struct SensorModels {
    cfg: SensorsConfig,
    rng: ChaCha8Rng,
    b_ned_gauss: Vector3<f64>,
    accel_bias_mps2: Vector3<f64>,
    gyro_bias_radps: Vector3<f64>,
    mag_bias_gauss: Vector3<f64>,
    baro_offset_m: f64,
    baro_drift_m: f64,
    gps_err_ned_m: Vector3<f64>,
}

impl SensorModels {
    /// The sensors at boot for `seed` (their turn-on biases drawn from stream 7).
    pub fn new(cfg: &SensorsConfig, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(7);
        let mut v3 = |s: f64| -> Vector3<f64> {
            Vector3::new(
                StandardNormal.sample(&mut rng),
                StandardNormal.sample(&mut rng),
                StandardNormal.sample(&mut rng),
            ) * s
        };
        let accel_bias_mps2 = v3(cfg.accel_bias_sigma_mps2);
        let gyro_bias_radps = v3(cfg.gyro_bias_sigma_radps);
        let mag_bias_gauss = v3(cfg.mag_bias_sigma_gauss);
        let g = v3(1.0);
        let gps_err_ned_m = Vector3::new(g.x, g.y, 2.0 * g.z) * cfg.gps_pos_bias_sigma_m;
        let baro_offset_m = {
            let n: f64 = StandardNormal.sample(&mut rng);
            n * cfg.baro_offset_sigma_m
        };
        Self {
            b_ned_gauss: earth_field_ned_gauss(cfg),
            cfg: cfg.clone(),
            rng,
            accel_bias_mps2,
            gyro_bias_radps,
            mag_bias_gauss,
            baro_offset_m,
            baro_drift_m: 0.0,
            gps_err_ned_m,
        }
    }

    fn normal(&mut self) -> f64 {
        StandardNormal.sample(&mut self.rng)
    }

    fn normal3(&mut self) -> Vector3<f64> {
        Vector3::new(self.normal(), self.normal(), self.normal())
    }

    /// The barometer's total offset now (boot offset plus drift), as altitude, m.
    pub fn baro_error_m(&self) -> f64 {
        self.baro_offset_m + self.baro_drift_m
    }

    /// One IMU sample `dt_s` after the previous one, from the true specific force and rates and
    /// the collective thrust (0..1, scales the vibration).
    pub fn imu(
        &mut self,
        specific_force_frd_mps2: &Vector3<f64>,
        omega_frd_radps: &Vector3<f64>,
        collective_norm: f64,
        dt_s: f64,
    ) -> ImuSample {
        let c = self.cfg.clone();
        let sqrt_dt = dt_s.max(0.0).sqrt();
        let walk_a = self.normal3() * (c.accel_bias_walk_mps3_per_sqrt_hz * sqrt_dt);
        let walk_g = self.normal3() * (c.gyro_bias_walk_radps2_per_sqrt_hz * sqrt_dt);
        self.accel_bias_mps2 += walk_a;
        self.gyro_bias_radps += walk_g;
        let rate_sqrt = if dt_s > 0.0 { (1.0 / dt_s).sqrt() } else { 0.0 };
        let load = collective_norm.clamp(0.0, 1.0);
        let sa = ((c.accel_noise_density_mps2_per_sqrt_hz * rate_sqrt).powi(2)
            + (c.accel_vibration_mps2 * load).powi(2))
        .sqrt();
        let sg = ((c.gyro_noise_density_radps_per_sqrt_hz * rate_sqrt).powi(2)
            + (c.gyro_vibration_radps * load).powi(2))
        .sqrt();
        let na = self.normal3() * sa;
        let ng = self.normal3() * sg;
        ImuSample {
            accel_frd_mps2: specific_force_frd_mps2 + self.accel_bias_mps2 + na,
            gyro_frd_radps: omega_frd_radps + self.gyro_bias_radps + ng,
        }
    }

    /// One magnetometer sample at attitude `q_ned_frd`, gauss, FRD.
    pub fn mag(&mut self, q_ned_frd: &UnitQuaternion<f64>) -> Vector3<f64> {
        let n = self.normal3() * self.cfg.mag_noise_gauss;
        q_ned_frd.inverse() * self.b_ned_gauss + self.mag_bias_gauss + n
    }

    /// One barometer sample at `alt_m` above mean sea level, `dt_s` after the previous one.
    pub fn baro(&mut self, alt_m: f64, dt_s: f64) -> BaroSample {
        let walk = self.normal() * self.cfg.baro_drift_m_per_sqrt_s * dt_s.max(0.0).sqrt();
        self.baro_drift_m += walk;
        let noise = self.normal() * self.cfg.baro_noise_m;
        let h = alt_m + self.baro_error_m() + noise;
        let p = isa_pressure_pa(h);
        BaroSample {
            pressure_hpa: p / 100.0,
            temperature_degc: ISA_SEA_LEVEL_K - ISA_LAPSE_K_PER_M * alt_m - 273.15,
            pressure_alt_m: h,
        }
    }

    /// One GPS solution's errors, `dt_s` after the previous one.
    pub fn gps(&mut self, dt_s: f64) -> GpsErrors {
        let c = self.cfg.clone();
        let a = (-dt_s.max(0.0) / c.gps_pos_bias_tau_s).exp();
        let k = (1.0 - a * a).max(0.0).sqrt();
        let n = self.normal3();
        let sigma = Vector3::new(1.0, 1.0, 2.0) * c.gps_pos_bias_sigma_m;
        self.gps_err_ned_m = self.gps_err_ned_m * a + sigma.component_mul(&n) * k;
        let w = self
            .normal3()
            .component_mul(&(Vector3::new(1.0, 1.0, 2.0) * c.gps_pos_noise_m));
        GpsErrors {
            p_err_ned_m: self.gps_err_ned_m + w,
            v_err_ned_mps: self.normal3() * c.gps_vel_noise_mps,
        }
    }
}

/// Gravity as a NED vector, m/s^2.
pub fn gravity_ned_mps2() -> Vector3<f64> {
    Vector3::new(0.0, 0.0, GRAVITY_MPS2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Scenario;

    fn cfg() -> SensorsConfig {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../params/scenarios/moving.toml"
        ))
        .unwrap();
        Scenario::from_toml_str(&text, "moving.toml")
            .unwrap()
            .sensors
            .unwrap()
    }

    #[test]
    fn isa_round_trip_and_sea_level() {
        // Given the ISA atmosphere, when inverted, then the altitude comes back (1 mm) and the
        // sea level is 1013.25 hPa; 100 m up is about 12 hPa less (the textbook 1 hPa / 8.3 m).
        assert!((isa_pressure_pa(0.0) - 101_325.0).abs() < 1e-9);
        for h in [-100.0, 0.0, 10.0, 489.4, 3000.0] {
            assert!((isa_altitude_m(isa_pressure_pa(h)) - h).abs() < 1e-3, "{h}");
        }
        let dp = isa_pressure_pa(0.0) - isa_pressure_pa(100.0);
        assert!((dp - 1196.0).abs() < 10.0, "{dp}");
    }

    #[test]
    fn level_at_rest_reads_gravity_and_the_field() {
        // Given the vehicle level at rest facing north, when sampled for 1 s, then the mean
        // accel is (0, 0, -g) within its bias (3 sigma), the gyro mean within its bias and the
        // mag equals the earth field within the offset and noise.
        let c = cfg();
        let mut s = SensorModels::new(&c, 3);
        let f = -gravity_ned_mps2();
        let mut acc = Vector3::zeros();
        let mut gyr = Vector3::zeros();
        for _ in 0..250 {
            let m = s.imu(&f, &Vector3::zeros(), 0.0, 0.004);
            acc += m.accel_frd_mps2 / 250.0;
            gyr += m.gyro_frd_radps / 250.0;
        }
        assert!(
            (acc - f).amax() < 3.0 * c.accel_bias_sigma_mps2 + 0.02,
            "{acc}"
        );
        assert!(gyr.amax() < 3.0 * c.gyro_bias_sigma_radps + 0.002, "{gyr}");
        let b = s.mag(&UnitQuaternion::identity());
        let e = earth_field_ned_gauss(&c);
        assert!(
            (b - e).amax() < 3.0 * (c.mag_bias_sigma_gauss + c.mag_noise_gauss),
            "{b}"
        );
        // Turned 90 deg right (east), the field's north part is on the body's -y.
        let b90 = s.mag(&UnitQuaternion::from_euler_angles(
            0.0,
            0.0,
            std::f64::consts::FRAC_PI_2,
        ));
        assert!((b90.y + e.x).abs() < 3.0 * (c.mag_bias_sigma_gauss + c.mag_noise_gauss));
    }

    #[test]
    fn baro_tracks_altitude_with_its_offset_and_the_same_seed_repeats() {
        // Given two models with one seed, when sampled alike, then they agree exactly
        // (determinism), and the pressure altitude is the truth plus the model's error.
        let c = cfg();
        let mut a = SensorModels::new(&c, 11);
        let mut b = SensorModels::new(&c, 11);
        for k in 0..100 {
            let sa = a.baro(10.0 + k as f64 * 0.1, 0.02);
            let sb = b.baro(10.0 + k as f64 * 0.1, 0.02);
            assert_eq!(sa, sb);
            let err = sa.pressure_alt_m - (10.0 + k as f64 * 0.1) - a.baro_error_m();
            assert!(err.abs() < 5.0 * c.baro_noise_m + 1e-9, "{err}");
            assert!((isa_altitude_m(sa.pressure_hpa * 100.0) - sa.pressure_alt_m).abs() < 1e-6);
        }
    }
}
