//! Scenario files: the simulator's ground truth (vehicle model, platform, wind, noise, limits).
//!
//! Files are TOML with every table `deny_unknown_fields`. Angles are in degrees in the file only
//! (keys end in `_deg` / `_dps`) and are converted to radians at load; every other key carries its
//! SI unit in its name. Frames: world = local NED (north, east, down), metres; body = FRD;
//! platform = x along the ground vehicle's heading, y right, z down, origin on the deck surface at
//! the centre of the base line of the vertical plate.

use std::path::Path;

use serde::{Deserialize, Deserializer};

use crate::error::{InvalidValue, ScenarioError};

fn one() -> f64 {
    1.0
}

fn deg_to_rad<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    f64::deserialize(d).map(f64::to_radians)
}

fn deg3_to_rad<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 3], D::Error> {
    <[f64; 3]>::deserialize(d).map(|a| a.map(f64::to_radians))
}

/// A complete scenario.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name (e.g. `static`).
    pub name: String,
    /// Free-text description.
    pub description: String,
    /// Integration settings.
    pub sim: SimConfig,
    /// Time limit and outcome thresholds.
    pub limits: LimitsConfig,
    /// Geodetic origin of the local NED frame.
    pub origin: OriginConfig,
    /// Quadrotor model and start.
    pub quad: QuadConfig,
    /// PX4-like attitude and rate controller.
    pub attitude: AttitudeConfig,
    /// Ground vehicle (unicycle) start and schedule.
    pub ground_vehicle: GroundVehicleConfig,
    /// Platform geometry.
    pub platform: PlatformConfig,
    /// Tags on the back face of the vertical plate.
    pub tags: Vec<TagConfig>,
    /// Wind field.
    pub wind: WindConfig,
    /// Ground-vehicle GPS.
    pub gps: GpsConfig,
    /// The flight battery (`[battery]`); absent: an ideal one (thrust never sags).
    #[serde(default)]
    pub battery: Option<BatteryConfig>,
    /// The autopilot's estimation errors on its telemetry (`[telemetry]`, see
    /// [`crate::px4::ekf`]); absent: the telemetry is the truth.
    #[serde(default)]
    pub telemetry: Option<TelemetryConfig>,
    /// The emulated autopilot's deviations from the vehicle (`[autopilot]`); absent: none.
    #[serde(default)]
    pub autopilot: Option<AutopilotConfig>,
    /// The quad's camera (`[camera]`, the keys of a `--camera-config` file); absent: the
    /// default camera. A `--camera-config` file given to the simulator replaces it.
    #[serde(default)]
    pub camera: Option<crate::camera::CameraConfig>,
    /// The vehicle's own sensors as a real PX4 sees them through its simulator interface
    /// (`[sensors]`, used by `dynland-sitl --px4-sim`, see [`crate::px4sim`]); absent: that mode
    /// cannot run the scenario (the magnetic field depends on where the origin is).
    #[serde(default)]
    pub sensors: Option<SensorsConfig>,
}

/// Integration settings.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// Largest internal RK4 substep, s (<= 1/500 s).
    pub max_substep_s: f64,
}

/// Time limit and outcome thresholds.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitsConfig {
    /// Simulated time after which the run is `TimedOut`, s (world time since start).
    pub time_limit_s: f64,
    /// Largest downward speed relative to the deck at touchdown, m/s.
    pub touchdown_max_down_speed_mps: f64,
    /// Largest horizontal speed relative to the deck at touchdown, m/s.
    pub touchdown_max_horiz_speed_mps: f64,
    /// Largest tilt at touchdown, rad (`touchdown_max_tilt_deg` in the file).
    #[serde(rename = "touchdown_max_tilt_deg", deserialize_with = "deg_to_rad")]
    pub touchdown_max_tilt_rad: f64,
    /// Tilt in flight beyond which the quad counts as crashed (lost control), rad.
    #[serde(rename = "flight_max_tilt_deg", deserialize_with = "deg_to_rad")]
    pub flight_max_tilt_rad: f64,
    /// Horizontal distance from the platform reference point beyond which the run is out of bounds, m.
    pub max_distance_from_platform_m: f64,
    /// Height above the ground beyond which the run is out of bounds, m.
    pub max_height_m: f64,
    /// A soft first contact becomes `Landed` only when the quad is still on the deck this long
    /// after it was disarmed on it, s.
    pub landed_confirm_s: f64,
    /// Between the first contact and that, feet higher than this above the deck (or leaving its
    /// bounds) is `BouncedOff`, m.
    pub bounce_max_height_m: f64,
}

/// Geodetic origin of the local NED frame.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OriginConfig {
    /// Latitude, rad (`lat_deg` in the file).
    #[serde(rename = "lat_deg", deserialize_with = "deg_to_rad")]
    pub lat_rad: f64,
    /// Longitude, rad (`lon_deg` in the file).
    #[serde(rename = "lon_deg", deserialize_with = "deg_to_rad")]
    pub lon_rad: f64,
    /// Altitude of the local origin (ground level) above mean sea level, m.
    pub alt_m: f64,
}

/// Quadrotor model and start.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuadConfig {
    /// Start position on the ground (north, east), m. The quad sits on its landing gear at z = 0.
    pub start_ne_m: [f64; 2],
    /// Start yaw (heading of body x from north, clockwise), rad.
    #[serde(rename = "start_yaw_deg", deserialize_with = "deg_to_rad")]
    pub start_yaw_rad: f64,
    /// The paper's start height above the ground (reached by the app's Stand By), m. Informative.
    pub paper_start_height_m: f64,
    /// Mass, kg.
    pub mass_kg: f64,
    /// Nominal maximum total thrust / weight (full battery, no load).
    pub thrust_to_weight: f64,
    /// Seeded spread of the thrust-to-weight ratio: each world draws
    /// `thrust_to_weight * (1 + u)`, u uniform in [-spread, spread] (fraction; 0: the nominal).
    #[serde(default)]
    pub thrust_to_weight_spread: f64,
    /// Principal moments of inertia about body x, y, z, kg m^2.
    pub inertia_kgm2: [f64; 3],
    /// Rotor centre offsets |x| (forward) and |y| (right) from the centre of mass in FRD, m.
    pub rotor_offset_m: [f64; 2],
    /// Propeller radius, m (collision geometry).
    pub prop_radius_m: f64,
    /// Rotor yaw reaction moment per newton of thrust, m.
    pub yaw_moment_per_thrust_m: f64,
    /// Motor first-order lag time constant, s.
    pub motor_time_constant_s: f64,
    /// True quadratic drag coefficient c: a_drag = -c |v_air| v_air, 1/m.
    pub drag_coeff_per_m: f64,
    /// Rotor drag (the linear H-force): in the body frame a horizontal acceleration
    /// -k (v_air_body_x, v_air_body_y), added to the quadratic drag, 1/s (0: none).
    #[serde(default)]
    pub rotor_drag_per_s: f64,
    /// Scale the rotor drag with the thrust over the weight (the H-force grows with the rotor
    /// loading); `false`: constant k.
    #[serde(default)]
    pub rotor_drag_thrust_scaled: bool,
    /// Cap of the ground-effect thrust multiplier 1 / (1 - (R / 4z)^2) (Cheeseman-Bennett, z the
    /// rotor's height above the deck or the ground under it, R `prop_radius_m`); 1: no ground
    /// effect.
    #[serde(default = "one")]
    pub ground_effect_max_gain: f64,
    /// Rotational damping torque per body rate about x, y, z, N m s/rad.
    pub rot_damping_nms_per_rad: [f64; 3],
    /// Height of the centre of mass above the landing-gear feet, m.
    pub gear_height_m: f64,
    /// Half extents of the rectangle of the four landing-gear feet, |x| and |y| in FRD, m.
    pub gear_half_extent_m: [f64; 2],
}

/// PX4-like multicopter attitude (quaternion P) and rate (PID) controller.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttitudeConfig {
    /// Roll attitude gain (PX4 MC_ROLL_P), 1/s.
    pub roll_p_per_s: f64,
    /// Pitch attitude gain (PX4 MC_PITCH_P), 1/s.
    pub pitch_p_per_s: f64,
    /// Yaw attitude gain (PX4 MC_YAW_P), 1/s.
    pub yaw_p_per_s: f64,
    /// Yaw weight of the reduced-attitude mix (PX4 MC_YAW_WEIGHT), 0..1.
    pub yaw_weight: f64,
    /// Body-rate setpoint limits about x, y, z, rad/s (`rate_max_dps` in the file).
    #[serde(rename = "rate_max_dps", deserialize_with = "deg3_to_rad")]
    pub rate_max_radps: [f64; 3],
    /// Rate-loop proportional gain (angular acceleration per rate error), 1/s.
    pub rate_p_per_s: [f64; 3],
    /// Rate-loop integral gain, 1/s^2.
    pub rate_i_per_s2: [f64; 3],
    /// Rate-loop derivative gain on the measured angular acceleration, dimensionless.
    pub rate_d: [f64; 3],
    /// Limit of the integral term, rad/s^2.
    pub rate_i_limit_radps2: [f64; 3],
    /// Cut-off of the low-pass on the derivative term, Hz.
    pub rate_d_cutoff_hz: f64,
}

/// One segment of the ground vehicle's schedule.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegmentConfig {
    /// Segment duration, s.
    pub duration_s: f64,
    /// Commanded forward speed, m/s.
    pub speed_mps: f64,
    /// Commanded yaw rate (NED, positive = turning right / clockwise from above), rad/s.
    #[serde(rename = "yaw_rate_dps", deserialize_with = "deg_to_rad")]
    pub yaw_rate_radps: f64,
}

/// Ground vehicle (unicycle towing the platform rigidly).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroundVehicleConfig {
    /// Start of the platform reference point P (north, east), m.
    pub start_ne_m: [f64; 2],
    /// Start heading (from north, clockwise), rad.
    #[serde(rename = "start_heading_deg", deserialize_with = "deg_to_rad")]
    pub start_heading_rad: f64,
    /// Delay between the quad first leaving the ground and the schedule starting, s.
    pub start_delay_s: f64,
    /// Longitudinal acceleration limit when the commanded speed changes, m/s^2.
    pub max_accel_mps2: f64,
    /// Schedule; after its last segment the vehicle stops (speed and yaw rate 0).
    #[serde(default)]
    pub segment: Vec<SegmentConfig>,
}

/// Platform geometry.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlatformConfig {
    /// Deck surface height above the ground, m.
    pub deck_height_m: f64,
    /// Deck length behind the vertical plate (deck spans x in [-length, 0]), m.
    pub deck_length_m: f64,
    /// Deck width (y in [-w/2, w/2]), m.
    pub deck_width_m: f64,
    /// Vertical plate width (y in [-w/2, w/2]), m.
    pub plate_width_m: f64,
    /// Vertical plate height above the deck, m.
    pub plate_height_m: f64,
}

/// A tag on the back face (facing -x) of the vertical plate.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TagConfig {
    /// Tag id in its family.
    pub id: u32,
    /// Tag family; only `tag36h11`.
    pub family: String,
    /// Edge of the tag's black border square (AprilTag `tagsize`), m.
    pub size_m: f64,
    /// Tag centre in the platform frame (x = 0 on the plate face, z negative above the deck), m.
    pub centre_plat_m: [f64; 3],
}

/// Frame of the blower table's air velocity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BlowerFrame {
    /// Relative to the platform that carries the blowers: ground-frame air = platform velocity +
    /// the table's (a jet blows relative to its nozzle).
    #[default]
    Platform,
    /// Relative to the ground.
    Ground,
}

/// Blower field behind the vertical plate.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BlowerConfig {
    /// Whether the blowers run.
    pub enabled: bool,
    /// Frame of the table's air velocity: `platform` (default: the blowers ride on the platform,
    /// as on the paper's Jackal, so the table is the air relative to the platform and the field
    /// moves at the platform's velocity) or `ground` (the table is the air relative to the ground
    /// wherever the platform is).
    #[serde(default)]
    pub frame: BlowerFrame,
    /// Distances behind the vertical plate of the profile samples, m (increasing).
    pub distance_m: Vec<f64>,
    /// Mean wind speed at those distances (blowing along -heading), m/s.
    pub mean_mps: Vec<f64>,
    /// Standard deviation of the longitudinal speed at those distances, m/s.
    pub sigma_mps: Vec<f64>,
    /// Half width of the full-strength field across the heading, m.
    pub half_width_m: f64,
    /// Lower edge of the full-strength band, height above the deck, m.
    pub height_min_above_deck_m: f64,
    /// Upper edge of the full-strength band, height above the deck, m.
    pub height_max_above_deck_m: f64,
    /// Width of the smooth taper outside the lateral and height edges, m.
    pub edge_taper_m: f64,
    /// Length of the smooth taper beyond the last profile distance, m.
    pub far_taper_m: f64,
}

/// A 1-cosine gust, uniform in space.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GustConfig {
    /// Start time (world time), s.
    pub start_s: f64,
    /// Duration, s.
    pub duration_s: f64,
    /// Peak gust velocity (N, E, D), m/s.
    pub amplitude_ned_mps: [f64; 3],
}

/// Wind field: ambient + blowers + turbulence + gusts.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WindConfig {
    /// Steady ambient wind (N, E, D), m/s.
    pub ambient_ned_mps: [f64; 3],
    /// Ambient turbulence standard deviation (longitudinal), m/s.
    pub ambient_sigma_mps: f64,
    /// Turbulence length scale L (frozen turbulence decorrelates over L of air travelled), m.
    pub length_scale_m: f64,
    /// Lateral / longitudinal turbulence standard deviation.
    pub lateral_sigma_ratio: f64,
    /// Vertical / longitudinal turbulence standard deviation.
    pub vertical_sigma_ratio: f64,
    /// Floor of the air-relative speed that advects the turbulence, m/s.
    pub min_advection_speed_mps: f64,
    /// Blowers on the platform.
    pub blower: BlowerConfig,
    /// Gusts.
    #[serde(default)]
    pub gust: Vec<GustConfig>,
}

/// Ground-vehicle GPS (reference point P).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GpsConfig {
    /// Fix rate, Hz.
    pub rate_hz: f64,
    /// Position noise, 1 sigma per horizontal axis, m.
    pub sigma_pos_m: f64,
    /// Heading noise, 1 sigma, rad.
    #[serde(rename = "sigma_heading_deg", deserialize_with = "deg_to_rad")]
    pub sigma_heading_rad: f64,
    /// Velocity noise, 1 sigma per horizontal axis, m/s.
    pub sigma_vel_mps: f64,
    /// Delay between a fix's measurement time and its availability, s.
    pub latency_s: f64,
}

/// The flight battery ([`crate::battery`] has the model).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BatteryConfig {
    /// Cells in series.
    pub cells: u32,
    /// Open-circuit cell voltage when full, V.
    pub cell_full_v: f64,
    /// Open-circuit cell voltage when empty, V.
    pub cell_empty_v: f64,
    /// Lower bound of the seeded initial state of charge, fraction.
    pub initial_soc_min: f64,
    /// Upper bound of the seeded initial state of charge, fraction.
    pub initial_soc_max: f64,
    /// State of charge drained per second at the hover current, 1/s.
    pub hover_drain_per_s: f64,
    /// Current at hover thrust, A.
    pub hover_current_a: f64,
    /// Internal resistance of the pack, ohm.
    pub internal_resistance_ohm: f64,
}

/// EKF2-like errors of the autopilot's estimate ([`crate::px4::ekf`] has the model).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TelemetryConfig {
    /// White position noise per sample and axis, 1 sigma, m.
    pub pos_noise_m: f64,
    /// Velocity error (Gauss-Markov), 1 sigma per axis, m/s.
    pub vel_noise_mps: f64,
    /// Correlation time of the velocity error, s.
    pub vel_noise_tau_s: f64,
    /// Time constant of the position error's pull-back (leaky integral of the velocity error), s.
    pub pos_from_vel_tau_s: f64,
    /// Horizontal position bias (Gauss-Markov), 1 sigma per axis, m.
    pub pos_bias_xy_sigma_m: f64,
    /// Correlation time of the horizontal bias, s.
    pub pos_bias_xy_tau_s: f64,
    /// Vertical (baro) offset at boot: its magnitude uniform in [`baro_offset_min_m`, this],
    /// its sign random, m.
    ///
    /// [`baro_offset_min_m`]: Self::baro_offset_min_m
    pub baro_offset_max_m: f64,
    /// Smallest magnitude of the vertical offset at boot, m (default 0: uniform in +- max).
    #[serde(default)]
    pub baro_offset_min_m: f64,
    /// Vertical random-walk drift, m per square root of a second.
    pub baro_drift_m_per_sqrt_s: f64,
    /// Vertical position error on top of the offset and the drift: the leaky integral of a
    /// Gauss-Markov rate, e' = r − e / `vert_pull_tau_s`; the rate's 1 sigma, m/s (default 0:
    /// none).
    #[serde(default)]
    pub vert_rate_sigma_mps: f64,
    /// Correlation time of that rate, s (default 1 s; unused at sigma 0).
    #[serde(default = "TelemetryConfig::d_one")]
    pub vert_rate_tau_s: f64,
    /// Pull-back time constant of the vertical error (the GNSS height reference), s (default 1 s).
    #[serde(default = "TelemetryConfig::d_one")]
    pub vert_pull_tau_s: f64,
    /// Attitude noise (Gauss-Markov), 1 sigma per body axis, degrees in the file and here.
    pub att_noise_deg: f64,
    /// Correlation time of the attitude noise, s.
    pub att_noise_tau_s: f64,
    /// Roll and pitch bias, uniform in +- this, degrees.
    pub att_bias_max_deg: f64,
    /// Yaw (heading) bias, uniform in +- this, degrees.
    pub yaw_bias_max_deg: f64,
}

impl TelemetryConfig {
    fn d_one() -> f64 {
        1.0
    }

    /// The stationary 1 sigma of the vertical error, m: σ_r √(τ_r τ_p² / (τ_r + τ_p)).
    pub fn vert_error_sigma_m(&self) -> f64 {
        let (tr, tp) = (self.vert_rate_tau_s, self.vert_pull_tau_s);
        self.vert_rate_sigma_mps * (tr * tp * tp / (tr + tp)).sqrt()
    }
}

/// How the emulated autopilot differs from the simulated vehicle (seeded per world).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AutopilotConfig {
    /// Relative error of the MPC_THR_HOVER parameter the autopilot reports (PARAM_VALUE) against
    /// the vehicle's true hover thrust at start: `true * (1 + u)`, u uniform in [-e, e]
    /// (a PX4 whose hover-thrust estimate was saved at another battery state), fraction.
    pub hover_param_error_frac: f64,
    /// Slowest rate of the autopilot's clock against the companion's local (wall) clock,
    /// autopilot s per local s: PX4 SITL's lockstep time_boot_ms runs at 0.72-0.99x wall time.
    /// The in-process campaign draws the rate uniformly in [min, max] per seed
    /// ([`crate::clock::LocalClock`]); the real-time simulator binary ignores it.
    pub clock_rate_min: f64,
    /// Fastest rate of the autopilot's clock against the local clock.
    pub clock_rate_max: f64,
    /// The local clock reads a seeded offset uniform in [0, this] at the autopilot's boot, s.
    pub local_clock_offset_max_s: f64,
}

/// The vehicle's IMU, magnetometer, barometer and GPS receiver, as sent to a real PX4 in
/// HIL_SENSOR and HIL_GPS ([`crate::px4sim`] has the models). Every key but the magnetic field
/// has a default (the values below, chosen for a small quadrotor's flight controller: MEMS IMU
/// datasheet noise plus rotor vibration, a u-blox M8/M9-class receiver).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorsConfig {
    /// IMU rate, Hz: one HIL_SENSOR per lockstep step (PX4's IMU_INTEG_RATE in SITL: 250).
    #[serde(default = "SensorsConfig::d_imu_rate")]
    pub imu_rate_hz: f64,
    /// Magnetometer rate, Hz.
    #[serde(default = "SensorsConfig::d_mag_rate")]
    pub mag_rate_hz: f64,
    /// Barometer rate, Hz.
    #[serde(default = "SensorsConfig::d_baro_rate")]
    pub baro_rate_hz: f64,
    /// GPS rate, Hz.
    #[serde(default = "SensorsConfig::d_gps_rate")]
    pub gps_rate_hz: f64,
    /// Accelerometer white noise density, m/s^2 per square root of a hertz.
    #[serde(default = "SensorsConfig::d_accel_nd")]
    pub accel_noise_density_mps2_per_sqrt_hz: f64,
    /// Accelerometer vibration from the rotors (white, per sample, per axis, at full thrust
    /// scaled by the collective), 1 sigma, m/s^2.
    #[serde(default = "SensorsConfig::d_accel_vib")]
    pub accel_vibration_mps2: f64,
    /// Accelerometer turn-on bias per axis, 1 sigma, m/s^2.
    #[serde(default = "SensorsConfig::d_accel_bias")]
    pub accel_bias_sigma_mps2: f64,
    /// Accelerometer bias random walk, m/s^3 per square root of a hertz.
    #[serde(default = "SensorsConfig::d_accel_walk")]
    pub accel_bias_walk_mps3_per_sqrt_hz: f64,
    /// Gyroscope white noise density, rad/s per square root of a hertz.
    #[serde(default = "SensorsConfig::d_gyro_nd")]
    pub gyro_noise_density_radps_per_sqrt_hz: f64,
    /// Gyroscope vibration (white, per sample, per axis, at full thrust scaled by the
    /// collective), 1 sigma, rad/s.
    #[serde(default = "SensorsConfig::d_gyro_vib")]
    pub gyro_vibration_radps: f64,
    /// Gyroscope turn-on bias per axis, 1 sigma, rad/s.
    #[serde(default = "SensorsConfig::d_gyro_bias")]
    pub gyro_bias_sigma_radps: f64,
    /// Gyroscope bias random walk, rad/s^2 per square root of a hertz.
    #[serde(default = "SensorsConfig::d_gyro_walk")]
    pub gyro_bias_walk_radps2_per_sqrt_hz: f64,
    /// Magnetic declination at the origin (east of true north positive), degrees in the file.
    #[serde(rename = "mag_declination_deg", deserialize_with = "deg_to_rad")]
    pub mag_declination_rad: f64,
    /// Magnetic inclination at the origin (down positive), degrees in the file.
    #[serde(rename = "mag_inclination_deg", deserialize_with = "deg_to_rad")]
    pub mag_inclination_rad: f64,
    /// Total field strength at the origin, gauss.
    pub mag_strength_gauss: f64,
    /// Magnetometer white noise per sample and axis, 1 sigma, gauss.
    #[serde(default = "SensorsConfig::d_mag_noise")]
    pub mag_noise_gauss: f64,
    /// Residual hard-iron offset per axis after calibration, 1 sigma, gauss.
    #[serde(default = "SensorsConfig::d_mag_bias")]
    pub mag_bias_sigma_gauss: f64,
    /// Barometer white noise per sample, 1 sigma, as altitude, m.
    #[serde(default = "SensorsConfig::d_baro_noise")]
    pub baro_noise_m: f64,
    /// Barometer offset at boot, 1 sigma, as altitude, m (the weather and the sensor's offset).
    #[serde(default = "SensorsConfig::d_baro_offset")]
    pub baro_offset_sigma_m: f64,
    /// Barometer random-walk drift, m per square root of a second.
    #[serde(default = "SensorsConfig::d_baro_drift")]
    pub baro_drift_m_per_sqrt_s: f64,
    /// GPS position white noise per fix, per horizontal axis, 1 sigma, m (vertical: twice).
    #[serde(default = "SensorsConfig::d_gps_noise")]
    pub gps_pos_noise_m: f64,
    /// GPS position error (Gauss-Markov) per horizontal axis, 1 sigma, m (vertical: twice).
    #[serde(default = "SensorsConfig::d_gps_bias")]
    pub gps_pos_bias_sigma_m: f64,
    /// Correlation time of the GPS position error, s.
    #[serde(default = "SensorsConfig::d_gps_bias_tau")]
    pub gps_pos_bias_tau_s: f64,
    /// GPS velocity white noise per fix and axis, 1 sigma, m/s.
    #[serde(default = "SensorsConfig::d_gps_vel_noise")]
    pub gps_vel_noise_mps: f64,
    /// The receiver's reported horizontal accuracy (HIL_GPS eph), m.
    #[serde(default = "SensorsConfig::d_gps_eph")]
    pub gps_eph_m: f64,
    /// The receiver's reported vertical accuracy (HIL_GPS epv), m.
    #[serde(default = "SensorsConfig::d_gps_epv")]
    pub gps_epv_m: f64,
    /// Satellites reported.
    #[serde(default = "SensorsConfig::d_gps_sats")]
    pub gps_satellites: u8,
}

impl SensorsConfig {
    fn d_imu_rate() -> f64 {
        250.0
    }
    fn d_mag_rate() -> f64 {
        100.0
    }
    fn d_baro_rate() -> f64 {
        50.0
    }
    fn d_gps_rate() -> f64 {
        10.0
    }
    fn d_accel_nd() -> f64 {
        0.002
    }
    fn d_accel_vib() -> f64 {
        0.3
    }
    fn d_accel_bias() -> f64 {
        0.05
    }
    fn d_accel_walk() -> f64 {
        0.003
    }
    fn d_gyro_nd() -> f64 {
        2.0e-4
    }
    fn d_gyro_vib() -> f64 {
        0.02
    }
    fn d_gyro_bias() -> f64 {
        0.005
    }
    fn d_gyro_walk() -> f64 {
        4.0e-5
    }
    fn d_mag_noise() -> f64 {
        0.005
    }
    fn d_mag_bias() -> f64 {
        0.005
    }
    fn d_baro_noise() -> f64 {
        0.1
    }
    fn d_baro_offset() -> f64 {
        0.5
    }
    fn d_baro_drift() -> f64 {
        0.01
    }
    fn d_gps_noise() -> f64 {
        0.05
    }
    fn d_gps_bias() -> f64 {
        0.3
    }
    fn d_gps_bias_tau() -> f64 {
        60.0
    }
    fn d_gps_vel_noise() -> f64 {
        0.05
    }
    fn d_gps_eph() -> f64 {
        0.8
    }
    fn d_gps_epv() -> f64 {
        1.2
    }
    fn d_gps_sats() -> u8 {
        12
    }

    /// Checks every value against its range.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        let rate = |k: &str, v: f64, hi: f64| check(&format!("sensors.{k}"), v, O(0.0), C(hi));
        rate("imu_rate_hz", self.imu_rate_hz, 2000.0)?;
        if !(100.0..=2000.0).contains(&self.imu_rate_hz) {
            return Err(rule(
                "sensors.imu_rate_hz",
                self.imu_rate_hz,
                "in [100, 2000] (PX4's EKF2 runs at the IMU rate; SITL: 250)",
            ));
        }
        for (k, v) in [
            ("mag_rate_hz", self.mag_rate_hz),
            ("baro_rate_hz", self.baro_rate_hz),
            ("gps_rate_hz", self.gps_rate_hz),
        ] {
            rate(k, v, self.imu_rate_hz)?;
        }
        let nonneg = |k: &str, v: f64, hi: f64| check(&format!("sensors.{k}"), v, C(0.0), C(hi));
        nonneg(
            "accel_noise_density_mps2_per_sqrt_hz",
            self.accel_noise_density_mps2_per_sqrt_hz,
            0.1,
        )?;
        nonneg("accel_vibration_mps2", self.accel_vibration_mps2, 5.0)?;
        nonneg("accel_bias_sigma_mps2", self.accel_bias_sigma_mps2, 1.0)?;
        nonneg(
            "accel_bias_walk_mps3_per_sqrt_hz",
            self.accel_bias_walk_mps3_per_sqrt_hz,
            0.1,
        )?;
        nonneg(
            "gyro_noise_density_radps_per_sqrt_hz",
            self.gyro_noise_density_radps_per_sqrt_hz,
            0.01,
        )?;
        nonneg("gyro_vibration_radps", self.gyro_vibration_radps, 0.5)?;
        nonneg("gyro_bias_sigma_radps", self.gyro_bias_sigma_radps, 0.1)?;
        nonneg(
            "gyro_bias_walk_radps2_per_sqrt_hz",
            self.gyro_bias_walk_radps2_per_sqrt_hz,
            0.01,
        )?;
        check_deg(
            "sensors.mag_declination_deg",
            self.mag_declination_rad,
            C(-180.0),
            C(180.0),
        )?;
        check_deg(
            "sensors.mag_inclination_deg",
            self.mag_inclination_rad,
            C(-90.0),
            C(90.0),
        )?;
        check(
            "sensors.mag_strength_gauss",
            self.mag_strength_gauss,
            C(0.2),
            C(0.7),
        )?;
        nonneg("mag_noise_gauss", self.mag_noise_gauss, 0.1)?;
        nonneg("mag_bias_sigma_gauss", self.mag_bias_sigma_gauss, 0.1)?;
        nonneg("baro_noise_m", self.baro_noise_m, 5.0)?;
        nonneg("baro_offset_sigma_m", self.baro_offset_sigma_m, 20.0)?;
        nonneg("baro_drift_m_per_sqrt_s", self.baro_drift_m_per_sqrt_s, 1.0)?;
        nonneg("gps_pos_noise_m", self.gps_pos_noise_m, 10.0)?;
        nonneg("gps_pos_bias_sigma_m", self.gps_pos_bias_sigma_m, 10.0)?;
        check(
            "sensors.gps_pos_bias_tau_s",
            self.gps_pos_bias_tau_s,
            O(0.0),
            C(3600.0),
        )?;
        nonneg("gps_vel_noise_mps", self.gps_vel_noise_mps, 5.0)?;
        check("sensors.gps_eph_m", self.gps_eph_m, O(0.0), C(100.0))?;
        check("sensors.gps_epv_m", self.gps_epv_m, O(0.0), C(100.0))?;
        check(
            "sensors.gps_satellites",
            f64::from(self.gps_satellites),
            C(0.0),
            C(64.0),
        )?;
        Ok(())
    }
}

/// How an interval bound is checked.
#[derive(Clone, Copy)]
enum Bound {
    Closed(f64),
    Open(f64),
}

fn fmt_range(lo: Bound, hi: Bound) -> String {
    let (l, lv) = match lo {
        Bound::Closed(v) => ('[', v),
        Bound::Open(v) => ('(', v),
    };
    let (h, hv) = match hi {
        Bound::Closed(v) => (']', v),
        Bound::Open(v) => (')', v),
    };
    format!("in {l}{lv}, {hv}{h}")
}

fn check(key: &str, v: f64, lo: Bound, hi: Bound) -> Result<(), InvalidValue> {
    let ok_lo = match lo {
        Bound::Closed(b) => v >= b,
        Bound::Open(b) => v > b,
    };
    let ok_hi = match hi {
        Bound::Closed(b) => v <= b,
        Bound::Open(b) => v < b,
    };
    if v.is_finite() && ok_lo && ok_hi {
        Ok(())
    } else {
        Err(InvalidValue {
            key: key.to_string(),
            value: format!("{v}"),
            allowed: fmt_range(lo, hi),
        })
    }
}

/// Checks a radian value against a range given in degrees; reports in degrees.
fn check_deg(key: &str, v_rad: f64, lo: Bound, hi: Bound) -> Result<(), InvalidValue> {
    check(key, v_rad.to_degrees(), lo, hi).map_err(|mut e| {
        // Round-trip through radians can add noise in the last digit; print compactly.
        e.value = format!("{}", (v_rad.to_degrees() * 1e9).round() / 1e9);
        e
    })
}

fn rule(key: &str, value: impl std::fmt::Display, allowed: &str) -> InvalidValue {
    InvalidValue {
        key: key.to_string(),
        value: value.to_string(),
        allowed: allowed.to_string(),
    }
}

use Bound::{Closed as C, Open as O};

impl Scenario {
    /// Loads and validates a scenario file.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
            file: file.clone(),
            source,
        })?;
        Self::from_toml_str(&text, &file)
    }

    /// Parses and validates a scenario from TOML text; `file` names it in errors.
    pub fn from_toml_str(text: &str, file: &str) -> Result<Self, ScenarioError> {
        let scn: Scenario = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            file: file.to_string(),
            message: e.to_string(),
        })?;
        scn.validate().map_err(|source| ScenarioError::Invalid {
            file: file.to_string(),
            source,
        })?;
        Ok(scn)
    }

    /// Checks every value against its range and the cross-key rules.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        if let Some(cam) = &self.camera {
            cam.validate().map_err(|e| match e {
                crate::camera::CameraError::Invalid {
                    key,
                    value,
                    expected,
                } => InvalidValue {
                    key: format!("camera.{key}"),
                    value,
                    allowed: expected,
                },
                other => InvalidValue {
                    key: "camera".into(),
                    value: String::new(),
                    allowed: other.to_string(),
                },
            })?;
        }
        if let Some(sn) = &self.sensors {
            sn.validate()?;
        }
        let s = &self.sim;
        check("sim.max_substep_s", s.max_substep_s, O(0.0), C(1.0 / 500.0))?;

        let l = &self.limits;
        check("limits.time_limit_s", l.time_limit_s, O(0.0), C(3600.0))?;
        check(
            "limits.touchdown_max_down_speed_mps",
            l.touchdown_max_down_speed_mps,
            O(0.0),
            C(10.0),
        )?;
        check(
            "limits.touchdown_max_horiz_speed_mps",
            l.touchdown_max_horiz_speed_mps,
            O(0.0),
            C(10.0),
        )?;
        check_deg(
            "limits.touchdown_max_tilt_deg",
            l.touchdown_max_tilt_rad,
            O(0.0),
            C(90.0),
        )?;
        check_deg(
            "limits.flight_max_tilt_deg",
            l.flight_max_tilt_rad,
            O(0.0),
            C(180.0),
        )?;
        check(
            "limits.max_distance_from_platform_m",
            l.max_distance_from_platform_m,
            O(0.0),
            C(1.0e4),
        )?;
        check("limits.max_height_m", l.max_height_m, O(0.0), C(1.0e4))?;
        check(
            "limits.landed_confirm_s",
            l.landed_confirm_s,
            C(0.0),
            C(60.0),
        )?;
        check(
            "limits.bounce_max_height_m",
            l.bounce_max_height_m,
            O(0.0),
            C(5.0),
        )?;

        let o = &self.origin;
        check_deg("origin.lat_deg", o.lat_rad, C(-89.0), C(89.0))?;
        check_deg("origin.lon_deg", o.lon_rad, C(-180.0), C(180.0))?;
        check("origin.alt_m", o.alt_m, C(-500.0), C(9000.0))?;

        let q = &self.quad;
        for (i, v) in q.start_ne_m.iter().enumerate() {
            check(&format!("quad.start_ne_m[{i}]"), *v, C(-1.0e4), C(1.0e4))?;
        }
        check_deg("quad.start_yaw_deg", q.start_yaw_rad, C(-360.0), C(360.0))?;
        check(
            "quad.paper_start_height_m",
            q.paper_start_height_m,
            C(0.0),
            C(100.0),
        )?;
        check("quad.mass_kg", q.mass_kg, O(0.0), C(100.0))?;
        check("quad.thrust_to_weight", q.thrust_to_weight, O(1.0), C(10.0))?;
        check(
            "quad.thrust_to_weight_spread",
            q.thrust_to_weight_spread,
            C(0.0),
            C(0.5),
        )?;
        if q.thrust_to_weight * (1.0 - q.thrust_to_weight_spread) <= 1.05 {
            return Err(rule(
                "quad.thrust_to_weight_spread",
                q.thrust_to_weight_spread,
                "small enough that thrust_to_weight * (1 - spread) > 1.05",
            ));
        }
        if let Some(b) = &self.battery {
            check("battery.cells", f64::from(b.cells), C(1.0), C(14.0))?;
            check("battery.cell_full_v", b.cell_full_v, O(0.0), C(5.0))?;
            check(
                "battery.cell_empty_v",
                b.cell_empty_v,
                O(0.0),
                O(b.cell_full_v),
            )?;
            check("battery.initial_soc_min", b.initial_soc_min, O(0.0), C(1.0))?;
            check(
                "battery.initial_soc_max",
                b.initial_soc_max,
                C(b.initial_soc_min),
                C(1.0),
            )?;
            check(
                "battery.hover_drain_per_s",
                b.hover_drain_per_s,
                C(0.0),
                C(0.1),
            )?;
            check(
                "battery.hover_current_a",
                b.hover_current_a,
                O(0.0),
                C(500.0),
            )?;
            check(
                "battery.internal_resistance_ohm",
                b.internal_resistance_ohm,
                C(0.0),
                C(1.0),
            )?;
        }
        if let Some(t) = &self.telemetry {
            check("telemetry.pos_noise_m", t.pos_noise_m, C(0.0), C(1.0))?;
            check("telemetry.vel_noise_mps", t.vel_noise_mps, C(0.0), C(1.0))?;
            check(
                "telemetry.vel_noise_tau_s",
                t.vel_noise_tau_s,
                O(0.0),
                C(100.0),
            )?;
            check(
                "telemetry.pos_from_vel_tau_s",
                t.pos_from_vel_tau_s,
                O(0.0),
                C(1000.0),
            )?;
            check(
                "telemetry.pos_bias_xy_sigma_m",
                t.pos_bias_xy_sigma_m,
                C(0.0),
                C(5.0),
            )?;
            check(
                "telemetry.pos_bias_xy_tau_s",
                t.pos_bias_xy_tau_s,
                O(0.0),
                C(3600.0),
            )?;
            check(
                "telemetry.baro_offset_max_m",
                t.baro_offset_max_m,
                C(0.0),
                C(10.0),
            )?;
            check(
                "telemetry.baro_offset_min_m",
                t.baro_offset_min_m,
                C(0.0),
                C(t.baro_offset_max_m),
            )?;
            check(
                "telemetry.baro_drift_m_per_sqrt_s",
                t.baro_drift_m_per_sqrt_s,
                C(0.0),
                C(1.0),
            )?;
            check(
                "telemetry.vert_rate_sigma_mps",
                t.vert_rate_sigma_mps,
                C(0.0),
                C(2.0),
            )?;
            check(
                "telemetry.vert_rate_tau_s",
                t.vert_rate_tau_s,
                O(0.0),
                C(3600.0),
            )?;
            check(
                "telemetry.vert_pull_tau_s",
                t.vert_pull_tau_s,
                O(0.0),
                C(3600.0),
            )?;
            check("telemetry.att_noise_deg", t.att_noise_deg, C(0.0), C(10.0))?;
            check(
                "telemetry.att_noise_tau_s",
                t.att_noise_tau_s,
                O(0.0),
                C(100.0),
            )?;
            check(
                "telemetry.att_bias_max_deg",
                t.att_bias_max_deg,
                C(0.0),
                C(10.0),
            )?;
            check(
                "telemetry.yaw_bias_max_deg",
                t.yaw_bias_max_deg,
                C(0.0),
                C(30.0),
            )?;
        }
        if let Some(ap) = &self.autopilot {
            check(
                "autopilot.hover_param_error_frac",
                ap.hover_param_error_frac,
                C(0.0),
                C(0.5),
            )?;
            check(
                "autopilot.clock_rate_min",
                ap.clock_rate_min,
                C(0.3),
                C(1.5),
            )?;
            check(
                "autopilot.clock_rate_max",
                ap.clock_rate_max,
                C(ap.clock_rate_min),
                C(1.5),
            )?;
            check(
                "autopilot.local_clock_offset_max_s",
                ap.local_clock_offset_max_s,
                C(0.0),
                C(1.0e6),
            )?;
        }
        for (i, v) in q.inertia_kgm2.iter().enumerate() {
            check(&format!("quad.inertia_kgm2[{i}]"), *v, O(0.0), C(10.0))?;
        }
        for (i, v) in q.rotor_offset_m.iter().enumerate() {
            check(&format!("quad.rotor_offset_m[{i}]"), *v, O(0.0), C(2.0))?;
        }
        check("quad.prop_radius_m", q.prop_radius_m, O(0.0), C(1.0))?;
        check(
            "quad.yaw_moment_per_thrust_m",
            q.yaw_moment_per_thrust_m,
            O(0.0),
            C(0.2),
        )?;
        check(
            "quad.motor_time_constant_s",
            q.motor_time_constant_s,
            O(0.0),
            C(0.5),
        )?;
        check("quad.drag_coeff_per_m", q.drag_coeff_per_m, C(0.0), C(2.0))?;
        check("quad.rotor_drag_per_s", q.rotor_drag_per_s, C(0.0), C(5.0))?;
        check(
            "quad.ground_effect_max_gain",
            q.ground_effect_max_gain,
            C(1.0),
            C(2.0),
        )?;
        for (i, v) in q.rot_damping_nms_per_rad.iter().enumerate() {
            check(
                &format!("quad.rot_damping_nms_per_rad[{i}]"),
                *v,
                C(0.0),
                C(1.0),
            )?;
        }
        check("quad.gear_height_m", q.gear_height_m, O(0.0), C(1.0))?;
        for (i, v) in q.gear_half_extent_m.iter().enumerate() {
            check(&format!("quad.gear_half_extent_m[{i}]"), *v, O(0.0), C(1.0))?;
        }

        let a = &self.attitude;
        check("attitude.roll_p_per_s", a.roll_p_per_s, O(0.0), C(50.0))?;
        check("attitude.pitch_p_per_s", a.pitch_p_per_s, O(0.0), C(50.0))?;
        check("attitude.yaw_p_per_s", a.yaw_p_per_s, O(0.0), C(50.0))?;
        check("attitude.yaw_weight", a.yaw_weight, O(0.0), C(1.0))?;
        for i in 0..3 {
            check_deg(
                &format!("attitude.rate_max_dps[{i}]"),
                a.rate_max_radps[i],
                O(0.0),
                C(2000.0),
            )?;
            check(
                &format!("attitude.rate_p_per_s[{i}]"),
                a.rate_p_per_s[i],
                O(0.0),
                C(500.0),
            )?;
            check(
                &format!("attitude.rate_i_per_s2[{i}]"),
                a.rate_i_per_s2[i],
                C(0.0),
                C(5000.0),
            )?;
            check(
                &format!("attitude.rate_d[{i}]"),
                a.rate_d[i],
                C(0.0),
                C(10.0),
            )?;
            check(
                &format!("attitude.rate_i_limit_radps2[{i}]"),
                a.rate_i_limit_radps2[i],
                C(0.0),
                C(1000.0),
            )?;
        }
        check(
            "attitude.rate_d_cutoff_hz",
            a.rate_d_cutoff_hz,
            O(0.0),
            C(0.5 / s.max_substep_s),
        )?;

        let g = &self.ground_vehicle;
        for (i, v) in g.start_ne_m.iter().enumerate() {
            check(
                &format!("ground_vehicle.start_ne_m[{i}]"),
                *v,
                C(-1.0e4),
                C(1.0e4),
            )?;
        }
        check_deg(
            "ground_vehicle.start_heading_deg",
            g.start_heading_rad,
            C(-360.0),
            C(360.0),
        )?;
        check(
            "ground_vehicle.start_delay_s",
            g.start_delay_s,
            C(0.0),
            C(3600.0),
        )?;
        check(
            "ground_vehicle.max_accel_mps2",
            g.max_accel_mps2,
            O(0.0),
            C(20.0),
        )?;
        for (i, seg) in g.segment.iter().enumerate() {
            check(
                &format!("ground_vehicle.segment[{i}].duration_s"),
                seg.duration_s,
                O(0.0),
                C(3600.0),
            )?;
            check(
                &format!("ground_vehicle.segment[{i}].speed_mps"),
                seg.speed_mps,
                C(-10.0),
                C(40.0),
            )?;
            check_deg(
                &format!("ground_vehicle.segment[{i}].yaw_rate_dps"),
                seg.yaw_rate_radps,
                C(-90.0),
                C(90.0),
            )?;
        }

        let p = &self.platform;
        check("platform.deck_height_m", p.deck_height_m, C(0.05), C(5.0))?;
        check("platform.deck_length_m", p.deck_length_m, O(0.0), C(10.0))?;
        check("platform.deck_width_m", p.deck_width_m, O(0.0), C(10.0))?;
        check("platform.plate_width_m", p.plate_width_m, O(0.0), C(10.0))?;
        check("platform.plate_height_m", p.plate_height_m, O(0.0), C(5.0))?;

        if self.tags.is_empty() {
            return Err(rule("tags", "[]", "at least one [[tags]] entry"));
        }
        for (i, t) in self.tags.iter().enumerate() {
            if t.family != "tag36h11" {
                return Err(rule(
                    &format!("tags[{i}].family"),
                    format!("\"{}\"", t.family),
                    "\"tag36h11\"",
                ));
            }
            check(&format!("tags[{i}].id"), f64::from(t.id), C(0.0), C(586.0))?;
            check(&format!("tags[{i}].size_m"), t.size_m, O(0.0), C(1.0))?;
            let h = t.size_m / 2.0;
            check(
                &format!("tags[{i}].centre_plat_m[0]"),
                t.centre_plat_m[0],
                C(-0.05),
                C(0.0),
            )?;
            let wy = p.plate_width_m / 2.0 - h;
            check(
                &format!("tags[{i}].centre_plat_m[1]"),
                t.centre_plat_m[1],
                C(-wy),
                C(wy),
            )?;
            check(
                &format!("tags[{i}].centre_plat_m[2]"),
                t.centre_plat_m[2],
                C(-(p.plate_height_m - h)),
                C(-h),
            )?;
            if self.tags[..i].iter().any(|o| o.id == t.id) {
                return Err(rule(&format!("tags[{i}].id"), t.id, "unique among tags"));
            }
        }

        let w = &self.wind;
        for i in 0..3 {
            check(
                &format!("wind.ambient_ned_mps[{i}]"),
                w.ambient_ned_mps[i],
                C(-30.0),
                C(30.0),
            )?;
        }
        check(
            "wind.ambient_sigma_mps",
            w.ambient_sigma_mps,
            C(0.0),
            C(10.0),
        )?;
        check("wind.length_scale_m", w.length_scale_m, O(0.0), C(1000.0))?;
        check(
            "wind.lateral_sigma_ratio",
            w.lateral_sigma_ratio,
            C(0.0),
            C(2.0),
        )?;
        check(
            "wind.vertical_sigma_ratio",
            w.vertical_sigma_ratio,
            C(0.0),
            C(2.0),
        )?;
        check(
            "wind.min_advection_speed_mps",
            w.min_advection_speed_mps,
            O(0.0),
            C(30.0),
        )?;
        let b = &w.blower;
        let n = b.distance_m.len();
        if n < 2 {
            return Err(rule(
                "wind.blower.distance_m",
                format!("{:?}", b.distance_m),
                "at least 2 entries",
            ));
        }
        if b.mean_mps.len() != n {
            return Err(rule(
                "wind.blower.mean_mps",
                format!("{:?}", b.mean_mps),
                &format!("{n} entries (as many as wind.blower.distance_m)"),
            ));
        }
        if b.sigma_mps.len() != n {
            return Err(rule(
                "wind.blower.sigma_mps",
                format!("{:?}", b.sigma_mps),
                &format!("{n} entries (as many as wind.blower.distance_m)"),
            ));
        }
        for i in 0..n {
            let lo = if i == 0 {
                O(0.0)
            } else {
                O(b.distance_m[i - 1])
            };
            check(
                &format!("wind.blower.distance_m[{i}]"),
                b.distance_m[i],
                lo,
                C(100.0),
            )?;
            check(
                &format!("wind.blower.mean_mps[{i}]"),
                b.mean_mps[i],
                C(0.0),
                C(40.0),
            )?;
            check(
                &format!("wind.blower.sigma_mps[{i}]"),
                b.sigma_mps[i],
                C(0.0),
                C(20.0),
            )?;
        }
        check("wind.blower.half_width_m", b.half_width_m, O(0.0), C(20.0))?;
        check(
            "wind.blower.height_min_above_deck_m",
            b.height_min_above_deck_m,
            C(-p.deck_height_m),
            C(10.0),
        )?;
        check(
            "wind.blower.height_max_above_deck_m",
            b.height_max_above_deck_m,
            O(b.height_min_above_deck_m),
            C(20.0),
        )?;
        check("wind.blower.edge_taper_m", b.edge_taper_m, O(0.0), C(10.0))?;
        check("wind.blower.far_taper_m", b.far_taper_m, O(0.0), C(50.0))?;
        for (i, gu) in w.gust.iter().enumerate() {
            check(
                &format!("wind.gust[{i}].start_s"),
                gu.start_s,
                C(0.0),
                C(3600.0),
            )?;
            check(
                &format!("wind.gust[{i}].duration_s"),
                gu.duration_s,
                O(0.0),
                C(600.0),
            )?;
            for k in 0..3 {
                check(
                    &format!("wind.gust[{i}].amplitude_ned_mps[{k}]"),
                    gu.amplitude_ned_mps[k],
                    C(-30.0),
                    C(30.0),
                )?;
            }
        }

        let gp = &self.gps;
        check("gps.rate_hz", gp.rate_hz, O(0.0), C(100.0))?;
        check("gps.sigma_pos_m", gp.sigma_pos_m, C(0.0), C(100.0))?;
        check_deg(
            "gps.sigma_heading_deg",
            gp.sigma_heading_rad,
            C(0.0),
            C(180.0),
        )?;
        check("gps.sigma_vel_mps", gp.sigma_vel_mps, C(0.0), C(10.0))?;
        check("gps.latency_s", gp.latency_s, C(0.0), C(5.0))?;
        Ok(())
    }
}
