//! Typed parameters of the flight core, loaded from one TOML file (`params/default.toml`).
//!
//! A params file may instead name a base (`base = "default.toml"`, relative to its own
//! directory) and give only the keys that differ: see [`Params::from_toml_str`]. Errors name the
//! file that supplied the offending key.
//!
//! Every key carries its unit in its name. Angles are in degrees in the file only: fields whose
//! Rust name ends in `_rad` (or `_radps`, `_radps2`) are read from the `_deg` (`_dps`, `_dps2`)
//! key and converted once, here, at load. [`Params::validate`] checks every range and the
//! consistency between sections; the first violation is reported with the file, the key, the value
//! and the allowed range.

use serde::{Deserialize, Deserializer};
use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

/// Standard gravity, m/s².
pub const GRAVITY_MPS2: f64 = 9.80665;

/// One violated constraint on a parameter value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("key `{key}` = {value} is invalid; allowed: {allowed}")]
pub struct InvalidParam {
    /// Dotted key as written in the file, e.g. `planner.a_max_mps2`.
    pub key: String,
    /// The offending value, as written in the file's units.
    pub value: String,
    /// The allowed range or the consistency rule that is violated.
    pub allowed: String,
}

/// Errors from loading a parameters file.
#[derive(Debug, thiserror::Error)]
pub enum ParamsError {
    /// The file could not be read.
    #[error("{file}: cannot read params file: {source}")]
    Io {
        /// Path of the file.
        file: String,
        /// Underlying I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not valid TOML or does not match the schema (unknown or missing key, wrong type).
    #[error("{file}: {message}")]
    Parse {
        /// Path of the file.
        file: String,
        /// Parser message, naming the key and the line.
        message: String,
    },
    /// A `base` chain is unusable: not a string, unreadable, a cycle or too deep.
    #[error("{file}: {message}")]
    Base {
        /// Path of the file whose `base` is at fault.
        file: String,
        /// What is wrong, naming the base file (and the chain for a cycle).
        message: String,
    },
    /// A value is out of its range or inconsistent with another.
    #[error("{file}: {source}")]
    Invalid {
        /// Path of the file.
        file: String,
        /// What is wrong.
        #[source]
        source: InvalidParam,
    },
}

fn deg_to_rad<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    f64::deserialize(d).map(f64::to_radians)
}

/// How Landing approaches the platform.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LandingStrategy {
    /// The paper's direct landing: one trajectory to the touchdown point.
    Direct,
    /// Baseline in the style of the related work and PX4's precision landing: match the
    /// platform's speed and hold station behind it with the tag in view until the estimate
    /// settles, then approach and descend slowly.
    HoverThenDescend,
}

impl fmt::Display for LandingStrategy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Direct => write!(f, "direct"),
            Self::HoverThenDescend => write!(f, "hover-then-descend"),
        }
    }
}

/// The objective of the Search plans (the rendezvous behind the platform).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SearchObjective {
    /// Minimum jerk over a horizon stretched to `planner.search_cruise_speed_mps` (a smooth,
    /// capped approach).
    MinJerk,
    /// Minimum time (the paper's MPC objective): the smallest feasible horizon, no speed cap.
    MinTime,
}

/// Which sliding controller is used (paper II-C and its baseline).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControllerVariant {
    /// Turbulence-aware BLSC: drag from the air-relative velocity with the wind profile, and a
    /// switching gain that bounds the 2-sigma turbulence and the drag-coefficient error.
    Turbulent,
    /// The paper's baseline: drag from the vehicle's own velocity only, no turbulence model.
    Standard,
}

impl fmt::Display for ControllerVariant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Turbulent => write!(f, "turbulent"),
            Self::Standard => write!(f, "standard"),
        }
    }
}

/// The quadrotor (paper III-B).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleParams {
    /// Take-off mass, kg.
    pub mass_kg: f64,
    /// Maximum total thrust over weight.
    pub thrust_to_weight: f64,
    /// b-hat calibration: normalised collective thrust that holds hover (hover test).
    pub hover_thrust_norm: f64,
    /// Lowest normalised thrust commanded in flight.
    pub thrust_min_norm: f64,
    /// Highest normalised thrust commanded.
    pub thrust_max_norm: f64,
    /// Largest tilt of the thrust axis from vertical (file key `max_tilt_deg`).
    #[serde(rename = "max_tilt_deg", deserialize_with = "deg_to_rad")]
    pub max_tilt_rad: f64,
    /// c-hat: estimated quadratic drag coefficient, f = c |V| V, 1/m.
    pub drag_coeff_hat_per_m: f64,
    /// c-tilde: bound on |c - c-hat|, 1/m.
    pub drag_coeff_err_bound_per_m: f64,
    /// k-hat: rotor drag (the rotors' linear H-force, absent from the paper's model),
    /// f = k V_xy on the horizontal air velocity, 1/s.
    pub rotor_drag_hat_per_s: f64,
    /// k-tilde: bound on |k - k-hat|, 1/s.
    pub rotor_drag_err_bound_per_s: f64,
}

/// Frame in which the blower table gives the air velocity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WindFrame {
    /// Relative to the platform that carries the blowers (a jet blows relative to its nozzle):
    /// in the field the air moves with the platform's estimated velocity plus the table's.
    Platform,
    /// Relative to the ground, wherever the platform is (the paper's V = v + v_w as written).
    Ground,
}

/// Wind field that the blowers on the platform create (paper II-C, Fig. 5).
///
/// The wind blows backwards along the platform heading. At distance `l` behind the vertical
/// plate (along the heading) and within `half_width_m` sideways, its mean speed and standard
/// deviation are interpolated linearly in the table; outside it, only `ambient_ned_mps` remains.
/// `frame` says whether the table is the air relative to the platform or to the ground.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WindParams {
    /// Distances behind the vertical plate at which the profile was measured, m (increasing).
    pub distance_m: Vec<f64>,
    /// Mean wind speed at each distance, m/s.
    pub mean_mps: Vec<f64>,
    /// Standard deviation of the wind speed at each distance, m/s.
    pub sigma_mps: Vec<f64>,
    /// Half width of the wind field across the heading, m.
    pub half_width_m: f64,
    /// Frame of the table's air velocity (`platform`: blowers carried by the platform).
    pub frame: WindFrame,
    /// Known steady ambient wind (north, east, down), m/s.
    pub ambient_ned_mps: [f64; 3],
    /// Online adaptation of the table's scale ([`crate::control::WindAdapter`]).
    pub adapt: WindAdaptParams,
}

/// Online adaptation of the blower table (`[wind.adapt]`): one scale of the table's mean and
/// sigma, learnt in flight from the measured drag (the paper's future work).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WindAdaptParams {
    /// Whether the scale adapts (false: the table as written).
    pub enable: bool,
    /// Time constant of the scale's normalised gradient law, s.
    pub time_constant_s: f64,
    /// Time constant of the first-order filter on the measured and the modelled drag, s.
    pub filter_s: f64,
    /// Smallest scale (fraction of the table).
    pub scale_min: f64,
    /// Largest scale (fraction of the table).
    pub scale_max: f64,
    /// Samples count only at a table mean of at least this (inside the field), m/s.
    pub min_mean_mps: f64,
    /// Samples count only this high above the deck at most, m.
    pub max_height_above_deck_m: f64,
    /// Regulariser g₀ of the gradient law (drag change per unit of scale), m/s².
    pub gradient_floor_mps2: f64,
}

/// Boundary-layer sliding controller (paper II-C, eq. u).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlParams {
    /// Control loop rate, Hz.
    pub rate_hz: f64,
    /// `turbulent` (paper) or `standard` (baseline).
    pub variant: ControllerVariant,
    /// Sliding-surface slope lambda, horizontal axes, 1/s.
    pub lambda_xy_per_s: f64,
    /// Sliding-surface slope lambda, vertical axis, 1/s.
    pub lambda_z_per_s: f64,
    /// Boundary-layer thickness Phi, horizontal axes, m/s.
    pub phi_xy_mps: f64,
    /// Boundary-layer thickness Phi, vertical axis, m/s.
    pub phi_z_mps: f64,
    /// Most gain K / Phi inside the boundary layer, horizontal axes, 1/s: Phi widens to
    /// K / this when K is large (Slotine's balance condition; the loop's bandwidth stays below
    /// what the autopilot's attitude response and the telemetry delay allow).
    pub layer_gain_max_xy_per_s: f64,
    /// The same for the vertical axis, 1/s.
    pub layer_gain_max_z_per_s: f64,
    /// Time constant of the autopilot's tilt response, s (about 1 / MC_ROLL_P plus its rate
    /// loop): the horizontal sliding variable is taken on the state this far ahead, predicted
    /// with the measured attitude (0 = off, the paper's law on the measured state).
    pub attitude_lag_s: f64,
    /// The prediction in full in Landing and End within this horizontal distance of the
    /// touchdown point, m.
    pub attitude_lag_full_within_m: f64,
    /// ... falling linearly to none at this distance (and none in the other states), m.
    pub attitude_lag_off_beyond_m: f64,
    /// Sliding-condition margin eta, horizontal axes, m/s².
    pub eta_xy_mps2: f64,
    /// Sliding-condition margin eta, vertical axis, m/s².
    pub eta_z_mps2: f64,
    /// Cap on the switching gain K, m/s² (keeps the command inside the actuator limits).
    pub k_max_mps2: f64,
    /// Vertical adaptation gain γ: the estimate d̂ of an unmodelled constant vertical
    /// acceleration (a hover-thrust mismatch, battery sag) follows ḋ̂ = γ s_z, 1/s (0: off).
    pub hover_adapt_gain_per_s: f64,
    /// Bound on |d̂|, m/s² (3 covers a hover thrust 30 % off).
    pub hover_adapt_max_mps2: f64,
    /// Horizontal adaptation gain γ_xy: the estimate d̂_xy of an unmodelled horizontal
    /// acceleration (drag the model lacks, a wind-profile error) follows ḋ̂ = γ_xy s_xy in
    /// flight, 1/s (0: off, the paper's BLSC).
    pub disturbance_adapt_gain_xy_per_s: f64,
    /// Bound on |d̂_xy| per axis, m/s².
    pub disturbance_adapt_max_xy_mps2: f64,
    /// Landing, near the deck: tilt limit that replaces `vehicle.max_tilt_deg` (file key
    /// `touchdown_max_tilt_deg`): the feet must meet the deck nearly level.
    #[serde(rename = "touchdown_max_tilt_deg", deserialize_with = "deg_to_rad")]
    pub touchdown_max_tilt_rad: f64,
    /// Landing: the touchdown tilt limit applies below this height of the centre of mass above
    /// the deck (and within `touchdown_zone_radius_m` of the touchdown point), m.
    pub touchdown_zone_height_m: f64,
    /// Landing: horizontal radius around the touchdown point of the touchdown tilt limit, m.
    pub touchdown_zone_radius_m: f64,
    /// Landing: in the touchdown zone the limit holds in full below this height of the centre
    /// of mass above the deck and rises linearly to `vehicle.max_tilt_deg` at
    /// `touchdown_zone_height_m` (equal: a step, no ramp), m.
    pub touchdown_full_limit_height_m: f64,
    /// The zone's heights are tested on the height above the deck lowered by this many
    /// standard deviations of the deck height's estimate (it grows with the autopilot's
    /// vertical drift since the tags were last seen): the limit holds wherever the feet may
    /// be about to meet the deck, 1 (0: on the estimate itself).
    pub touchdown_zone_margin_sigma: f64,
}

/// MPC planner (paper II-B, eq. 1).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannerParams {
    /// Discretisation step of the triple integrator, s.
    pub dt_s: f64,
    /// Horizon N of the minimum-jerk problem, steps (raised to the minimum feasible N when shorter).
    pub horizon_steps: usize,
    /// Largest horizon searched by the minimum-time problem, steps.
    pub max_steps: usize,
    /// Acceleration bound per axis, |a|inf <= a_max, m/s².
    pub a_max_mps2: f64,
    /// Jerk bound per axis, |j|inf <= j_max, m/s³.
    pub j_max_mps3: f64,
    /// Minimum-jerk horizon over minimum-time horizon (>= 1): slack that keeps the plan smooth.
    pub min_jerk_time_factor: f64,
    /// Search: mean approach speed relative to the moving rendezvous point (the Search horizon
    /// is at least the distance to go in the platform's frame over this speed), m/s.
    pub search_cruise_speed_mps: f64,
    /// Search: `min_jerk` (capped by `search_cruise_speed_mps`) or `min_time` (the paper's).
    pub search_objective: SearchObjective,
    /// Landing, minimum jerk: mean approach speed relative to the platform (the horizon is at
    /// least the distance to go in the platform's frame over this speed), m/s.
    pub landing_approach_speed_mps: f64,
    /// Search: rendezvous offset behind the platform, so the front camera sees the tag, m.
    pub search_offset_behind_m: f64,
    /// Search: rendezvous height above the deck, m.
    pub search_height_above_deck_m: f64,
    /// Search flies this many standard deviations of the deck height's estimate higher (the
    /// params file's prior before a tag measured it; `planning::search_target`), 1.
    pub search_height_margin_sigma: f64,
    /// Landing: touchdown point behind the tag's vertical plate (>= half the frame length), m.
    pub landing_offset_behind_m: f64,
    /// Landing: the reference stays at least this far behind the vertical plate while the
    /// vehicle is behind it (<= `landing_offset_behind_m`), m.
    pub plate_clearance_m: f64,
    /// Landing: height of the touchdown point (centre of mass) above the deck, m.
    pub landing_height_above_deck_m: f64,
    /// Landing: while the vehicle is outside the deck's safe box, or faster than
    /// `deck_guard_rel_speed_mps` relative to the platform, the reference stays at least this high
    /// (centre of mass) above the deck, m.
    pub deck_guard_height_m: f64,
    /// Landing: the guard height grows by this per metre of the vehicle's horizontal distance
    /// from the safe box (a glide slope), m/m.
    pub deck_guard_slope: f64,
    /// Landing: the safe box is the deck shrunk by this at its rear edge and its sides (the
    /// gear's half footprint plus the relative-position error), m.
    pub deck_guard_margin_m: f64,
    /// Landing: horizontal speed relative to the platform above which the descent below
    /// `deck_guard_height_m` waits, m/s.
    pub deck_guard_rel_speed_mps: f64,
    /// Landing: final downward speed relative to the platform at the touchdown point, m/s.
    pub landing_descent_speed_mps: f64,
    /// Landing: the target is predicted this much beyond the plan's end, s. The plan starts at
    /// the estimate's time and is sampled at the autopilot's time, so the compute latency needs
    /// no offset: 0 meets the platform where it is when the plan ends (a positive value puts
    /// the touchdown `latency_s` x the platform speed ahead of the touchdown point).
    pub latency_s: f64,
    /// Landing: below this UAV-target distance the objective switches to minimum time, m.
    pub min_time_switch_distance_m: f64,
    /// A replan starts from the previous plan's state (a continuous reference) while the vehicle
    /// is this close to it; farther, from the vehicle's measured state, m.
    pub replan_continuity_pos_m: f64,
    /// ... and this close to it in velocity, m/s.
    pub replan_continuity_vel_mps: f64,
    /// Landing strategy: `direct` (paper) or `hover_then_descend` (baseline).
    pub strategy: LandingStrategy,
    /// Hover-then-descend: station height above the deck, m.
    pub hover_height_above_deck_m: f64,
    /// Hover-then-descend: the station is held when the vehicle stays within this distance of
    /// it, m.
    pub hover_settle_radius_m: f64,
    /// Hover-then-descend: time held at the station before descending, s.
    pub hover_settle_s: f64,
    /// Hover-then-descend: mean approach speed relative to the platform while descending, m/s.
    pub descent_approach_speed_mps: f64,
}

/// Platform EKF (paper II-D).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EkfParams {
    /// Process noise: white longitudinal acceleration, m/s² (spectral density sigma², per s).
    pub sigma_accel_mps2: f64,
    /// Manoeuvre hypothesis: a measurement gated out under `sigma_accel_mps2` is tried again
    /// under this white longitudinal acceleration (a platform pulling away or braking), m/s²
    /// (at most `sigma_accel_mps2`: none).
    pub maneuver_sigma_accel_mps2: f64,
    /// Process noise: white yaw acceleration (file key `sigma_yaw_accel_dps2`).
    #[serde(rename = "sigma_yaw_accel_dps2", deserialize_with = "deg_to_rad")]
    pub sigma_yaw_accel_radps2: f64,
    /// GPS position noise (1 sigma per axis), m.
    pub gps_sigma_pos_m: f64,
    /// GPS velocity noise (1 sigma per axis) of the ground vehicle's GLOBAL_POSITION_INT vx,
    /// vy, m/s (0: the velocity is not fused).
    pub gps_sigma_vel_mps: f64,
    /// GPS heading noise (file key `gps_sigma_heading_deg`).
    #[serde(rename = "gps_sigma_heading_deg", deserialize_with = "deg_to_rad")]
    pub gps_sigma_heading_rad: f64,
    /// Initial 1-sigma of the speed, m/s.
    pub init_sigma_speed_mps: f64,
    /// Initial 1-sigma of the yaw rate (file key `init_sigma_yaw_rate_dps`).
    #[serde(rename = "init_sigma_yaw_rate_dps", deserialize_with = "deg_to_rad")]
    pub init_sigma_yaw_rate_radps: f64,
    /// Mahalanobis gate: innovations beyond this chi² quantile (of the measurement's degrees of
    /// freedom, 2 or 3) are rejected as outliers; a probability in (0.5, 1).
    pub gate_probability: f64,
    /// Consecutive gated measurements of one source after which the filter re-initialises on it.
    pub gate_reinit_count: u32,
    /// Length of the measurement history kept to re-apply late (out-of-order) measurements, s.
    pub history_s: f64,
    /// Position 1-sigma above which the estimate counts as diverged, m.
    pub diverged_sigma_pos_m: f64,
    /// Stationary 1-sigma per axis of the GPS frame's offset from the autopilot's local frame
    /// (the offset state of the platform EKF; 0: no offset state, the paper's filter), m.
    pub gps_offset_sigma_m: f64,
    /// Correlation time of that offset (first-order Gauss-Markov), s.
    pub gps_offset_tau_s: f64,
    /// Stationary 1-sigma of the tag heading's bias (the autopilot's heading error as the
    /// camera sees it; a state of the platform EKF, 0: none) (file key
    /// `vision_heading_bias_sigma_deg`).
    #[serde(
        rename = "vision_heading_bias_sigma_deg",
        deserialize_with = "deg_to_rad"
    )]
    pub vision_heading_bias_sigma_rad: f64,
    /// Correlation time of that bias (first-order Gauss-Markov), s.
    pub vision_heading_bias_tau_s: f64,
    /// GPS fixes dated 0.2 s to this long after the newest vision measurement are not fused
    /// (the tags just lost: the vision-anchored prediction is better), s (0: always fused).
    pub gps_hold_after_vision_s: f64,
}

/// Finite state machine (paper II-A) and failsafes.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FsmParams {
    /// Stand By: take-off height above the start point, m.
    pub takeoff_height_m: f64,
    /// Stand By: climb speed of the take-off reference, m/s.
    pub takeoff_climb_speed_mps: f64,
    /// Stand By: altitude error under which the hover counts as reached, m.
    pub takeoff_tolerance_m: f64,
    /// Stand By: with the tag bundle in view, Landing may start once this high above the start
    /// point (before the take-off height is reached), m.
    pub landing_min_height_m: f64,
    /// Stand By: time to hold the hover before Search, s.
    pub standby_hold_s: f64,
    /// Landing: back to Search when the last detection is older than this, s (paper: 0.8).
    pub lost_detection_timeout_s: f64,
    /// Landing -> Search in the camera's blind zone over the deck (below
    /// `blind_zone_height_m` and within `blind_zone_radius_m` of the touchdown point, where the
    /// tags leave a forward camera's view): the last detection may be this old, s (the landing
    /// goes on with the estimate's prediction; at least `lost_detection_timeout_s`).
    pub lost_detection_blind_timeout_s: f64,
    /// Landing -> Search outside the blind zone: the time the view gate put the tags out of the
    /// camera's view does not count against `lost_detection_timeout_s`, but the last detection
    /// may be at most this old, s (at least `lost_detection_timeout_s`; equal: the paper's test).
    pub lost_detection_out_of_view_timeout_s: f64,
    /// The blind zone's height of the centre of mass above the deck, m.
    pub blind_zone_height_m: f64,
    /// The blind zone's horizontal radius around the touchdown point, m.
    pub blind_zone_radius_m: f64,
    /// End: highest centre of mass above the deck at which the motors are cut, m (the vehicle
    /// must also be over the deck's safe box, [`crate::planning::DeckBox`]).
    pub end_max_height_m: f64,
    /// End: the box test also holds for the position this far ahead at the relative velocity
    /// (where the feet meet the deck after the drop), s.
    pub end_lookahead_s: f64,
    /// End: UAV to platform relative speed threshold, m/s.
    pub end_rel_speed_mps: f64,
    /// End: largest tilt at which the motors may be cut (file key `end_max_tilt_deg`).
    #[serde(rename = "end_max_tilt_deg", deserialize_with = "deg_to_rad")]
    pub end_max_tilt_rad: f64,
    /// End: how long the controller keeps flying after End (holding the vehicle's position on
    /// the platform, the touchdown tilt limit, sinking) before the motors are cut, s (0: cut at
    /// once).
    pub end_track_s: f64,
    /// End: the sink speed of that reference, m/s.
    pub end_track_sink_mps: f64,
    /// Landing -> End on deck contact: held this long, s (0: off).
    pub contact_hold_s: f64,
    /// ... with the centre of mass at most this high above the deck, m,
    pub contact_max_height_m: f64,
    /// ... plus this many standard deviations of the deck height's estimate (up to
    /// `blind_zone_height_m`), 1.
    pub contact_height_margin_sigma: f64,
    /// ... and the relative speed to the platform at most this, m/s.
    pub contact_max_speed_mps: f64,
    /// ... and level within this tilt (file key `contact_max_tilt_deg`): four feet on a level
    /// deck hold the frame level; one held at rest low in the wind by its tilt is flying.
    #[serde(rename = "contact_max_tilt_deg", deserialize_with = "deg_to_rad")]
    pub contact_max_tilt_rad: f64,
    /// Failsafe: vehicle state older than this, s.
    pub state_stale_timeout_s: f64,
    /// Failsafe: no platform measurement (GPS or vision) for this long, s.
    pub platform_stale_timeout_s: f64,
    /// Failsafe: planner without a solved plan for this long, s.
    pub planner_fail_timeout_s: f64,
    /// Geofence: largest horizontal distance from the local origin, m.
    pub geofence_radius_m: f64,
    /// Geofence: largest height above the local origin, m.
    pub geofence_max_height_m: f64,
}

/// Geometry of the platform that the core needs.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlatformParams {
    /// Height of the horizontal deck above the local origin (flat ground), m.
    pub deck_height_m: f64,
    /// Length of the horizontal deck behind the vertical plate, m.
    pub deck_length_m: f64,
    /// Width of the horizontal deck, m.
    pub deck_width_m: f64,
    /// Standard deviation of `deck_height_m` as the prior of the deck height filter, m: how far
    /// the deck's height in the autopilot's local frame may be off (baro and EKF offsets,
    /// another deck). The tag pose measures it in flight.
    pub deck_height_prior_sigma_m: f64,
    /// Drift of the deck height in the local frame (the autopilot's vertical drift), m/sqrt(s).
    pub deck_height_drift_m_per_sqrt_s: f64,
    /// Tag-pose deck heights further than this many standard deviations from the filter's are
    /// rejected (a wrong pose).
    pub deck_height_gate_sigma: f64,
}

/// What the app does when it hands the vehicle back to the autopilot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FailsafeAction {
    /// PX4 AUTO.LOITER: hold the position.
    Hold,
    /// PX4 AUTO.LAND: land where it is.
    Land,
}

/// The networked app: links, ids, timeouts (the I/O shell; the core never reads these).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AppParams {
    /// Autopilot link: `udpin:IP:PORT` (listen; answer the sender), `udpout:IP:PORT` or
    /// `serial:DEVICE:BAUD` (e.g. a Pixhawk's TELEM2 at 921600).
    pub autopilot: String,
    /// The ground vehicle's link when it is another one (its own radio), same forms; empty: the
    /// ground vehicle talks on the autopilot's link.
    pub ground_vehicle_link: String,
    /// MAVLink system id of the autopilot; messages from other ids are ignored and counted.
    pub autopilot_sysid: u8,
    /// MAVLink system id of the ground vehicle (GLOBAL_POSITION_INT source).
    pub ground_vehicle_sysid: u8,
    /// The autopilot's network address (`IP:PORT`, or `IP` for any port); empty: the first
    /// address it is heard from (`udpout:` links: the link's peer). Its system id from any
    /// other address is spoofed and ignored ([`crate::node::pins`]).
    pub autopilot_peer: String,
    /// The ground vehicle's network address on its link, same forms; empty: the first one.
    pub ground_vehicle_peer: String,
    /// Our own system id (HEARTBEAT as MAV_TYPE_ONBOARD_CONTROLLER, component 191).
    pub own_sysid: u8,
    /// Local origin of the NED frame: [lat_deg, lon_deg, alt_m], or empty to take the
    /// autopilot's (GPS_GLOBAL_ORIGIN, else HOME_POSITION).
    pub origin_lat_lon_alt: Vec<f64>,
    /// Autopilot HEARTBEAT older than this is a lost link, s.
    pub heartbeat_timeout_s: f64,
    /// Setpoints streamed before asking for OFFBOARD, s (PX4 wants about 1 s).
    pub offboard_prestream_s: f64,
    /// Wait for a COMMAND_ACK this long before retrying, s.
    pub command_ack_timeout_s: f64,
    /// Attempts per command before giving up.
    pub command_max_attempts: u32,
    /// What PX4 should do when the app hands back: `hold` or `land`.
    pub failsafe_action: FailsafeAction,
    /// Ground-vehicle GPS fixes are dated this long before their arrival, s.
    pub gps_latency_s: f64,
    /// After End, disarm at the latest this long after the motors were cut, s.
    pub disarm_timeout_s: f64,
    /// After End, settle on reduced thrust this long before idling, s.
    pub end_settle_s: f64,
    /// Thrust while settling, as a fraction of the hover thrust (< 1: it still sinks).
    pub end_settle_thrust_ratio: f64,
    /// Attitude while settling: the last commanded one with its tilt limited to this (file key
    /// `end_settle_max_tilt_deg`; 0 = level at the vehicle's yaw). Leaning on into a strong wind
    /// keeps a level frame from being blown off the deck before its feet touch.
    #[serde(rename = "end_settle_max_tilt_deg", deserialize_with = "deg_to_rad")]
    pub end_settle_max_tilt_rad: f64,
    /// LOCAL_POSITION_NED rate asked of the autopilot (SET_MESSAGE_INTERVAL), Hz; 0: not asked.
    pub position_rate_hz: f64,
    /// ATTITUDE_QUATERNION rate asked of the autopilot, Hz; 0: not asked.
    pub attitude_rate_hz: f64,
    /// EXTENDED_SYS_STATE (PX4's land detector) rate asked of the autopilot, Hz; 0: not asked
    /// (then End disarms only on vision evidence).
    pub land_state_rate_hz: f64,
    /// A stream below this fraction of its asked rate is asked again, then warned about.
    pub rate_warn_ratio: f64,
    /// PX4's land detector state older than this is unknown (never landed), s.
    pub land_state_max_age_s: f64,
    /// Time constant of the vehicle-position smoothing (a complementary filter on the reported
    /// velocity), s (0: the positions as reported).
    pub position_smoothing_s: f64,
    /// End's vision evidence of being down: the tag-measured height of the vehicle above the
    /// deck at most this, m.
    pub end_rest_max_height_m: f64,
    /// End's vision evidence: the vertical speed at most this, m/s.
    pub end_rest_max_speed_mps: f64,
    /// End's vision evidence: both held this long on idle thrust, s.
    pub end_rest_s: f64,
    /// End's vision evidence: the newest tag measurement at most this old, s.
    pub end_vision_max_age_s: f64,
    /// Plausible state ([`crate::node::plausibility`]): a position more than
    /// `0.5 a dt² + state_gate_pos_margin_m` from the previous one carried with its velocity
    /// is a jump; this is `a`, above what the vehicle can do, m/s².
    pub state_gate_accel_mps2: f64,
    /// Plausible state: the position margin (above the estimator's noise), m.
    pub state_gate_pos_margin_m: f64,
    /// Plausible state: a velocity change beyond `a dt` plus this is a jump, m/s.
    pub state_gate_vel_margin_mps: f64,
    /// Plausible state: a jump whose samples agree with one another this long is the
    /// estimator's reset: taken before the flight (in flight the stale failsafe hands back), s.
    pub state_gate_persist_s: f64,
    /// Plausible state: an ATTITUDE_QUATERNION turned from the previous one by more than
    /// `r dt + state_gate_att_margin_rad` is a jump; this is `r`, above what the vehicle can
    /// turn, rad/s (params file: `state_gate_att_rate_dps`, deg/s).
    #[serde(rename = "state_gate_att_rate_dps", deserialize_with = "deg_to_rad")]
    pub state_gate_att_rate_radps: f64,
    /// Plausible state: the attitude margin, rad (params file: `state_gate_att_margin_deg`).
    #[serde(rename = "state_gate_att_margin_deg", deserialize_with = "deg_to_rad")]
    pub state_gate_att_margin_rad: f64,
    /// MAVLink 2 signing: the key file (one line: 64 hex digits, optionally after `hex:`, the
    /// raw key; or a passphrase, optionally after `passphrase:`, whose SHA-256 is the key, as
    /// MAVProxy's `signing setup`); empty: signing off. A relative path is taken from the
    /// working directory. With a key the app signs everything it sends and ignores unsigned,
    /// badly signed and replayed messages on every link ([`crate::node::signing`]).
    pub signing_key_file: String,
    /// MAVLink 2 signing: the link id in the app's signatures (0..=255).
    pub signing_link_id: u8,
    /// MAVLink 2 signing: where the last signing timestamp is kept across restarts (a decimal
    /// number of 10 µs ticks since 2015-01-01 GMT, written ahead of use); empty: the key
    /// file's path with `.timestamp` appended.
    pub signing_timestamp_file: String,
}

/// The quadrotor's front camera: frame source, intrinsics, distortion and mount (paper II-E).
///
/// Pixel convention: OpenCV's (the centre of pixel column `i` is at `u = i`), the one a
/// calibration and `solvePnP` use.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraParams {
    /// Frame source, URL-like: `sitl:HOST:PORT` (the simulator's frame stream), `v4l2:/dev/videoN`,
    /// `gst:PIPELINE`, `file:VIDEO`, `dir:FOLDER` (PGM/PNG images in name order).
    pub source: String,
    /// Image width, px.
    pub width_px: u32,
    /// Image height, px.
    pub height_px: u32,
    /// Focal length along x, px.
    pub fx_px: f64,
    /// Focal length along y, px.
    pub fy_px: f64,
    /// Principal point, column, px.
    pub cx_px: f64,
    /// Principal point, row, px.
    pub cy_px: f64,
    /// Brown-Conrady distortion `[k1, k2, p1, p2, k3]` (OpenCV order and model).
    pub distortion: [f64; 5],
    /// Optical centre in the body FRD frame, m.
    pub mount_t_frd_m: [f64; 3],
    /// Pitch-down angle of the optical axis from body x (file key `mount_pitch_down_deg`).
    #[serde(rename = "mount_pitch_down_deg", deserialize_with = "deg_to_rad")]
    pub mount_pitch_down_rad: f64,
    /// A source with no frame for this long is reported as stalled, s.
    pub stall_timeout_s: f64,
    /// Frame period assumed by sources without timestamps (`dir:`, `file:` without one), s.
    pub frame_period_s: f64,
    /// Live sources (`gst:`; `v4l2:` frames without a plausible driver buffer timestamp,
    /// [`crate::vision::buffer_time`]): exposure time = arrival time minus this latency, s.
    pub capture_latency_s: f64,
    /// Live sources (`sitl:`, `v4l2:`, `gst:`) not there or dropped are opened again after
    /// this wait, doubling per failed attempt, s.
    pub reopen_backoff_min_s: f64,
    /// The longest wait between two attempts to open a live source, s.
    pub reopen_backoff_max_s: f64,
}

/// Which OpenCV PnP solver gives the bundle pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PnpMethod {
    /// `SOLVEPNP_IPPE` (planar, both solutions of the ambiguity), then Levenberg-Marquardt
    /// refinement of the chosen one.
    IppeLm,
    /// `SOLVEPNP_IPPE` alone.
    Ippe,
    /// `SOLVEPNP_SQPNP` (global, not planar-specific).
    Sqpnp,
    /// `SOLVEPNP_ITERATIVE` (DLT/homography init + LM).
    Iterative,
}

/// AprilTag bundle detection and bundle pose (paper II-E).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisionParams {
    /// Tag family; only `tag36h11` is supported.
    pub family: String,
    /// Ids of the bundle's tags; any other id is ignored (and counted).
    pub tag_ids: Vec<u32>,
    /// Edge of each tag's black border square, m (AprilTag's tag size), same order as the ids.
    pub tag_sizes_m: Vec<f64>,
    /// Centre of each tag on the plate, `[y, z]` in the platform frame, m (z < 0: above the deck).
    pub tag_centres_yz_m: Vec<[f64; 2]>,
    /// libapriltag `quad_decimate`: quads are searched on an image decimated by this factor.
    pub decimation: f64,
    /// libapriltag `quad_sigma`: Gaussian blur before segmentation, px (0 = none).
    pub blur_sigma_px: f64,
    /// libapriltag `refine_edges`: snap the quad edges to the full-resolution gradients.
    pub refine_edges: bool,
    /// When a frame has no bundle tag at `decimation`, search it again at this decimation
    /// (finds the big tag at the far end of the range; 0 = never).
    pub fallback_decimation: f64,
    /// Region-of-interest detection: once the bundle was measured, the next frames are searched
    /// first in a crop around the tags predicted from the last measurement; the full frame is
    /// searched only when there is no recent measurement or the crop finds no bundle tag.
    pub roi_enable: bool,
    /// Crop margin on each side of the predicted tags, in edge lengths of the largest tracked
    /// tag (px per px), multiplied by the frames since the last measurement.
    pub roi_margin_factor: f64,
    /// Smallest crop margin on each side, px (multiplied by the frames since the last
    /// measurement like the proportional one).
    pub roi_min_margin_px: f64,
    /// The crop is used for frames up to this many frames after the last measurement (frame id
    /// difference); older, the full frame is searched.
    pub roi_max_age_frames: u32,
    /// libapriltag `qtp.min_white_black_diff`: smallest grey-level contrast of a quad edge;
    /// above the sensor noise it drops the noise clusters early (faster).
    pub min_white_black_diff: u32,
    /// libapriltag `decode_sharpening`.
    pub decode_sharpening: f64,
    /// libapriltag worker threads (1 is fastest on a 2-core machine).
    pub threads: u32,
    /// Bits the decoder may correct (0..=2; more accepts more false ids).
    pub max_bits_corrected: u32,
    /// Detections with a lower libapriltag decision margin are dropped.
    pub min_decision_margin: f64,
    /// Detections with a corner closer than this to the image border are dropped: a tag cut by
    /// the border can still decode (libapriltag 3.3) with a quad fitted to the border, px.
    pub border_margin_px: f64,
    /// PnP solver.
    pub pnp_method: PnpMethod,
    /// A pose whose RMS reprojection error is larger is rejected, px.
    pub max_reproj_rms_px: f64,
    /// Planar ambiguity: when the second IPPE solution's reprojection error is less than this
    /// factor times the best one's, the pose counts as ambiguous and is kept only if exactly
    /// one of the two solutions is level and faces the camera.
    pub ambiguity_ratio: f64,
    /// Planar ambiguity with both solutions level and facing the camera: merge them into one
    /// measurement (mean, covariance widened by their spread) instead of rejecting the frame.
    pub ambiguity_merge: bool,
    /// The platform must be level within this angle in NED (file key `max_platform_tilt_deg`).
    #[serde(rename = "max_platform_tilt_deg", deserialize_with = "deg_to_rad")]
    pub max_platform_tilt_rad: f64,
    /// Covariance model: floor of the corner noise, px (1 sigma per coordinate).
    pub corner_sigma_px: f64,
    /// Covariance model: attitude uncertainty of the vehicle pose (file key `attitude_sigma_deg`).
    #[serde(rename = "attitude_sigma_deg", deserialize_with = "deg_to_rad")]
    pub attitude_sigma_rad: f64,
    /// Covariance model: the autopilot's heading uncertainty, the slowly varying error of its yaw
    /// against true north (EKF2's yaw, magnetometer or GNSS aligned), 1 sigma, in place of
    /// `attitude_sigma_deg` in the platform heading's variance (file key `heading_sigma_deg`).
    #[serde(rename = "heading_sigma_deg", deserialize_with = "deg_to_rad")]
    pub heading_sigma_rad: f64,
    /// Covariance model: the autopilot's vehicle position noise per sample, 1 sigma per axis, m.
    pub vehicle_pos_sigma_m: f64,
    /// Vehicle poses kept to interpolate the pose at a frame's exposure time.
    pub pose_history_len: usize,
    /// A frame whose exposure time is farther than this from the nearest kept vehicle pose
    /// (extrapolation) gives no measurement, s.
    pub max_pose_gap_s: f64,
    /// View gate: with no recent measurement, a frame is searched only when the bundle can be in
    /// it according to the platform estimate (in range, its tag face turned to the camera, inside
    /// the image), each test widened by `gate_sigmas` times the estimate's uncertainty. Frames
    /// that cannot show the bundle are skipped (outcome `out_of_view`), which saves the
    /// full-frame search while the platform is behind, beside or far from the camera.
    pub gate_enable: bool,
    /// View gate: search only the crop where the estimate (widened as for the gate) puts the
    /// bundle (pinhole cameras; ignored with distortion).
    pub gate_crop: bool,
    /// View gate: uncertainty multiplier (k sigma) on position and heading.
    pub gate_sigmas: f64,
    /// View gate: floor of the platform position 1-sigma used by the gate, m (covers an
    /// over-confident GPS estimate).
    pub gate_min_sigma_pos_m: f64,
    /// View gate: the floor instead while the estimate holds a tag measurement at most
    /// `gate_vision_max_age_s` old (its frame is the camera's own), m.
    pub gate_min_sigma_pos_vision_m: f64,
    /// View gate: how long after the newest tag measurement the vision floor applies, s.
    pub gate_vision_max_age_s: f64,
    /// View gate: floor of the platform heading 1-sigma used by the gate (file key
    /// `gate_min_sigma_heading_deg`).
    #[serde(rename = "gate_min_sigma_heading_deg", deserialize_with = "deg_to_rad")]
    pub gate_min_sigma_heading_rad: f64,
    /// View gate: the bundle counts as out of range when its largest tag would be imaged
    /// smaller than this edge, px (fronto-parallel at the nearest distance the uncertainty
    /// allows).
    pub gate_min_tag_px: f64,
}

/// All parameters of the flight core.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// The quadrotor.
    pub vehicle: VehicleParams,
    /// The platform geometry.
    pub platform: PlatformParams,
    /// The wind profile behind the platform.
    pub wind: WindParams,
    /// The sliding controller.
    pub control: ControlParams,
    /// The MPC planner.
    pub planner: PlannerParams,
    /// The platform EKF.
    pub ekf: EkfParams,
    /// The state machine.
    pub fsm: FsmParams,
    /// The networked app shell.
    pub app: AppParams,
    /// The front camera.
    pub camera: CameraParams,
    /// Tag bundle detection and pose.
    pub vision: VisionParams,
}

/// Shorthand for building an [`InvalidParam`].
fn invalid(key: &str, value: impl fmt::Display, allowed: impl Into<String>) -> InvalidParam {
    InvalidParam {
        key: key.to_string(),
        value: value.to_string(),
        allowed: allowed.into(),
    }
}

/// `lo < v <= hi` style checks; all bounds inclusive unless `open_lo`.
fn check_range(key: &str, v: f64, lo: f64, hi: f64, open_lo: bool) -> Result<(), InvalidParam> {
    let ok = v.is_finite() && (if open_lo { v > lo } else { v >= lo }) && v <= hi;
    if ok {
        Ok(())
    } else {
        let l = if open_lo { "(" } else { "[" };
        Err(invalid(key, v, format!("{l}{lo}, {hi}]")))
    }
}

fn pos(key: &str, v: f64, hi: f64) -> Result<(), InvalidParam> {
    check_range(key, v, 0.0, hi, true)
}

fn nonneg(key: &str, v: f64, hi: f64) -> Result<(), InvalidParam> {
    check_range(key, v, 0.0, hi, false)
}

impl Params {
    /// The default parameters shipped in `params/default.toml` (compiled in).
    pub fn default_file_text() -> &'static str {
        include_str!("../params/default.toml")
    }

    /// Parses and validates the shipped defaults.
    pub fn defaults() -> Result<Self, ParamsError> {
        Self::from_toml_str(Self::default_file_text(), "params/default.toml")
    }

    /// Reads, parses and validates a params file, with its chain of `base` files (see
    /// [`Params::from_toml_str`]).
    pub fn load(path: &Path) -> Result<Self, ParamsError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ParamsError::Io {
            file: file.clone(),
            source,
        })?;
        Self::from_toml_str(&text, &file)
    }

    /// Parses and validates params from TOML text; `file` names the source in errors.
    ///
    /// A full file (every key, no `base`) is deserialised as it is. A file with a top-level
    /// `base = "FILE"` is layered: the base (a path relative to the directory of `file`, the
    /// current directory when `file` has none) is loaded the same way, recursively (at most
    /// [`MAX_BASE_DEPTH`] bases, no cycle), and this file's keys are merged over it: tables
    /// key by key, any other value (arrays included) replaces the base's. A key that is not in
    /// the base is an error naming this file. Every key is still required after the merge, and
    /// an error (wrong type, bad value) names the file that supplied the offending key.
    pub fn from_toml_str(text: &str, file: &str) -> Result<Self, ParamsError> {
        let mut stack = vec![(file_identity(Path::new(file)), file.to_string())];
        let layered = Layered::resolve(text, file, &mut stack)?;
        let p: Params = if layered.chain.len() == 1 {
            // A full file: the parser's message points at its own line.
            toml::from_str(text).map_err(|e| ParamsError::Parse {
                file: file.to_string(),
                message: e.to_string().trim_end().to_string(),
            })?
        } else {
            layered.deserialize()?
        };
        p.validate().map_err(|source| ParamsError::Invalid {
            file: layered.file_of(&source.key).to_string(),
            source,
        })?;
        Ok(p)
    }

    /// Checks every range and the consistency between keys; returns the first violation.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        let v = &self.vehicle;
        pos("vehicle.mass_kg", v.mass_kg, 100.0)?;
        check_range(
            "vehicle.thrust_to_weight",
            v.thrust_to_weight,
            1.05,
            10.0,
            false,
        )?;
        check_range(
            "vehicle.thrust_min_norm",
            v.thrust_min_norm,
            0.0,
            0.5,
            false,
        )?;
        check_range(
            "vehicle.thrust_max_norm",
            v.thrust_max_norm,
            0.1,
            1.0,
            false,
        )?;
        if v.thrust_min_norm >= v.thrust_max_norm {
            return Err(invalid(
                "vehicle.thrust_min_norm",
                v.thrust_min_norm,
                format!("below vehicle.thrust_max_norm = {}", v.thrust_max_norm),
            ));
        }
        check_range(
            "vehicle.hover_thrust_norm",
            v.hover_thrust_norm,
            v.thrust_min_norm,
            v.thrust_max_norm,
            true,
        )?;
        let tilt_deg = v.max_tilt_rad.to_degrees();
        check_range("vehicle.max_tilt_deg", tilt_deg, 5.0, 60.0, false)?;
        pos("vehicle.drag_coeff_hat_per_m", v.drag_coeff_hat_per_m, 5.0)?;
        nonneg(
            "vehicle.drag_coeff_err_bound_per_m",
            v.drag_coeff_err_bound_per_m,
            5.0,
        )?;
        nonneg("vehicle.rotor_drag_hat_per_s", v.rotor_drag_hat_per_s, 5.0)?;
        nonneg(
            "vehicle.rotor_drag_err_bound_per_s",
            v.rotor_drag_err_bound_per_s,
            5.0,
        )?;

        let pf = &self.platform;
        nonneg("platform.deck_height_m", pf.deck_height_m, 10.0)?;
        pos(
            "platform.deck_height_prior_sigma_m",
            pf.deck_height_prior_sigma_m,
            10.0,
        )?;
        nonneg(
            "platform.deck_height_drift_m_per_sqrt_s",
            pf.deck_height_drift_m_per_sqrt_s,
            1.0,
        )?;
        check_range(
            "platform.deck_height_gate_sigma",
            pf.deck_height_gate_sigma,
            1.0,
            100.0,
            false,
        )?;
        pos("platform.deck_length_m", pf.deck_length_m, 20.0)?;
        pos("platform.deck_width_m", pf.deck_width_m, 20.0)?;

        let w = &self.wind;
        let n = w.distance_m.len();
        if n < 2 {
            return Err(invalid(
                "wind.distance_m",
                format!("{} entries", n),
                "at least 2 entries",
            ));
        }
        for (key, len) in [
            ("wind.mean_mps", w.mean_mps.len()),
            ("wind.sigma_mps", w.sigma_mps.len()),
        ] {
            if len != n {
                return Err(invalid(
                    key,
                    format!("{len} entries"),
                    format!("as many entries as wind.distance_m ({n})"),
                ));
            }
        }
        for i in 0..n {
            nonneg(&format!("wind.distance_m[{i}]"), w.distance_m[i], 100.0)?;
            if i > 0 && w.distance_m[i] <= w.distance_m[i - 1] {
                return Err(invalid(
                    &format!("wind.distance_m[{i}]"),
                    w.distance_m[i],
                    format!(
                        "strictly increasing (previous entry {})",
                        w.distance_m[i - 1]
                    ),
                ));
            }
            nonneg(&format!("wind.mean_mps[{i}]"), w.mean_mps[i], 60.0)?;
            nonneg(&format!("wind.sigma_mps[{i}]"), w.sigma_mps[i], 30.0)?;
        }
        pos("wind.half_width_m", w.half_width_m, 50.0)?;
        let a = &w.adapt;
        pos("wind.adapt.time_constant_s", a.time_constant_s, 100.0)?;
        pos("wind.adapt.filter_s", a.filter_s, 10.0)?;
        check_range("wind.adapt.scale_min", a.scale_min, 0.0, 1.0, true)?;
        check_range("wind.adapt.scale_max", a.scale_max, 1.0, 10.0, false)?;
        nonneg("wind.adapt.min_mean_mps", a.min_mean_mps, 60.0)?;
        pos(
            "wind.adapt.max_height_above_deck_m",
            a.max_height_above_deck_m,
            100.0,
        )?;
        pos(
            "wind.adapt.gradient_floor_mps2",
            a.gradient_floor_mps2,
            100.0,
        )?;
        for (i, a) in w.ambient_ned_mps.iter().enumerate() {
            check_range(
                &format!("wind.ambient_ned_mps[{i}]"),
                *a,
                -30.0,
                30.0,
                false,
            )?;
        }

        let c = &self.control;
        check_range("control.rate_hz", c.rate_hz, 10.0, 1000.0, false)?;
        pos("control.lambda_xy_per_s", c.lambda_xy_per_s, 50.0)?;
        pos("control.lambda_z_per_s", c.lambda_z_per_s, 50.0)?;
        pos("control.phi_xy_mps", c.phi_xy_mps, 10.0)?;
        pos("control.phi_z_mps", c.phi_z_mps, 10.0)?;
        pos(
            "control.layer_gain_max_xy_per_s",
            c.layer_gain_max_xy_per_s,
            1000.0,
        )?;
        pos(
            "control.layer_gain_max_z_per_s",
            c.layer_gain_max_z_per_s,
            1000.0,
        )?;
        nonneg("control.attitude_lag_s", c.attitude_lag_s, 0.5)?;
        nonneg(
            "control.attitude_lag_full_within_m",
            c.attitude_lag_full_within_m,
            100.0,
        )?;
        check_range(
            "control.attitude_lag_off_beyond_m",
            c.attitude_lag_off_beyond_m,
            c.attitude_lag_full_within_m,
            100.0,
            false,
        )?;
        pos("control.eta_xy_mps2", c.eta_xy_mps2, 20.0)?;
        pos("control.eta_z_mps2", c.eta_z_mps2, 20.0)?;
        pos("control.k_max_mps2", c.k_max_mps2, 50.0)?;
        nonneg(
            "control.hover_adapt_gain_per_s",
            c.hover_adapt_gain_per_s,
            20.0,
        )?;
        nonneg("control.hover_adapt_max_mps2", c.hover_adapt_max_mps2, 9.0)?;
        nonneg(
            "control.disturbance_adapt_gain_xy_per_s",
            c.disturbance_adapt_gain_xy_per_s,
            20.0,
        )?;
        nonneg(
            "control.disturbance_adapt_max_xy_mps2",
            c.disturbance_adapt_max_xy_mps2,
            9.0,
        )?;
        check_range(
            "control.touchdown_max_tilt_deg",
            c.touchdown_max_tilt_rad.to_degrees(),
            2.0,
            self.vehicle.max_tilt_rad.to_degrees(),
            false,
        )?;
        nonneg(
            "control.touchdown_zone_height_m",
            c.touchdown_zone_height_m,
            5.0,
        )?;
        nonneg(
            "control.touchdown_zone_radius_m",
            c.touchdown_zone_radius_m,
            10.0,
        )?;
        nonneg(
            "control.touchdown_zone_margin_sigma",
            c.touchdown_zone_margin_sigma,
            10.0,
        )?;
        check_range(
            "control.touchdown_full_limit_height_m",
            c.touchdown_full_limit_height_m,
            0.0,
            c.touchdown_zone_height_m,
            false,
        )?;
        if c.k_max_mps2 < c.eta_xy_mps2.max(c.eta_z_mps2) {
            return Err(invalid(
                "control.k_max_mps2",
                c.k_max_mps2,
                format!(
                    "at least control.eta_xy_mps2 and control.eta_z_mps2 (max {})",
                    c.eta_xy_mps2.max(c.eta_z_mps2)
                ),
            ));
        }

        let p = &self.planner;
        check_range("planner.dt_s", p.dt_s, 0.005, 0.5, false)?;
        if p.horizon_steps < 2 || p.horizon_steps > 2000 {
            return Err(invalid(
                "planner.horizon_steps",
                p.horizon_steps,
                "[2, 2000]",
            ));
        }
        if p.max_steps < p.horizon_steps || p.max_steps > 2000 {
            return Err(invalid(
                "planner.max_steps",
                p.max_steps,
                format!("[planner.horizon_steps = {}, 2000]", p.horizon_steps),
            ));
        }
        pos("planner.j_max_mps3", p.j_max_mps3, 500.0)?;
        // Consistency with the vehicle: the plan may ask a_max on every axis at once, upwards on
        // z, and the controller needs the rest of the thrust for disturbances. The collective
        // thrust that takes, sqrt(2 a² + (g + a)²), must stay under the thrust available
        // (thrust_to_weight · thrust_max_norm · g), and the horizontal part under the tilt limit.
        let g = GRAVITY_MPS2;
        let t_avail = v.thrust_to_weight * v.thrust_max_norm * g;
        let a_thrust = {
            // Largest a with 3 a² + 2 g a + g² <= t_avail².
            let disc = (4.0 * g * g - 12.0 * (g * g - t_avail * t_avail)).max(0.0);
            (-2.0 * g + disc.sqrt()) / 6.0
        };
        let a_tilt = g * v.max_tilt_rad.tan() / std::f64::consts::SQRT_2;
        let a_lim = a_thrust.min(a_tilt);
        if !(p.a_max_mps2.is_finite() && p.a_max_mps2 > 0.0 && p.a_max_mps2 <= a_lim) {
            return Err(invalid(
                "planner.a_max_mps2",
                p.a_max_mps2,
                format!(
                    "(0, {a_lim:.3}]: vehicle.thrust_to_weight = {} at thrust_max_norm {} allows \
                     {a_thrust:.3} on all axes at once, vehicle.max_tilt_deg = {tilt_deg} allows {a_tilt:.3}",
                    v.thrust_to_weight, v.thrust_max_norm
                ),
            ));
        }
        check_range(
            "planner.min_jerk_time_factor",
            p.min_jerk_time_factor,
            1.0,
            5.0,
            false,
        )?;
        pos(
            "planner.search_cruise_speed_mps",
            p.search_cruise_speed_mps,
            50.0,
        )?;
        pos(
            "planner.landing_approach_speed_mps",
            p.landing_approach_speed_mps,
            50.0,
        )?;
        pos(
            "planner.hover_height_above_deck_m",
            p.hover_height_above_deck_m,
            10.0,
        )?;
        pos(
            "planner.hover_settle_radius_m",
            p.hover_settle_radius_m,
            5.0,
        )?;
        nonneg("planner.hover_settle_s", p.hover_settle_s, 60.0)?;
        pos(
            "planner.descent_approach_speed_mps",
            p.descent_approach_speed_mps,
            10.0,
        )?;
        nonneg(
            "planner.search_offset_behind_m",
            p.search_offset_behind_m,
            50.0,
        )?;
        nonneg(
            "planner.search_height_above_deck_m",
            p.search_height_above_deck_m,
            20.0,
        )?;
        nonneg(
            "planner.search_height_margin_sigma",
            p.search_height_margin_sigma,
            10.0,
        )?;
        check_range(
            "planner.landing_offset_behind_m",
            p.landing_offset_behind_m,
            0.0,
            pf.deck_length_m,
            false,
        )?;
        check_range(
            "planner.plate_clearance_m",
            p.plate_clearance_m,
            0.0,
            p.landing_offset_behind_m,
            false,
        )?;
        check_range(
            "planner.deck_guard_height_m",
            p.deck_guard_height_m,
            p.landing_height_above_deck_m,
            2.0,
            false,
        )?;
        nonneg("planner.deck_guard_slope", p.deck_guard_slope, 10.0)?;
        check_range(
            "planner.deck_guard_margin_m",
            p.deck_guard_margin_m,
            0.0,
            (pf.deck_length_m - p.landing_offset_behind_m).min(pf.deck_width_m / 2.0),
            false,
        )?;
        nonneg(
            "planner.deck_guard_rel_speed_mps",
            p.deck_guard_rel_speed_mps,
            20.0,
        )?;
        nonneg(
            "planner.landing_descent_speed_mps",
            p.landing_descent_speed_mps,
            2.0,
        )?;
        nonneg("planner.latency_s", p.latency_s, 1.0)?;
        nonneg(
            "planner.min_time_switch_distance_m",
            p.min_time_switch_distance_m,
            50.0,
        )?;
        nonneg(
            "planner.replan_continuity_pos_m",
            p.replan_continuity_pos_m,
            10.0,
        )?;
        nonneg(
            "planner.replan_continuity_vel_mps",
            p.replan_continuity_vel_mps,
            10.0,
        )?;

        let e = &self.ekf;
        pos("ekf.sigma_accel_mps2", e.sigma_accel_mps2, 50.0)?;
        nonneg(
            "ekf.maneuver_sigma_accel_mps2",
            e.maneuver_sigma_accel_mps2,
            100.0,
        )?;
        pos(
            "ekf.sigma_yaw_accel_dps2",
            e.sigma_yaw_accel_radps2.to_degrees(),
            3600.0,
        )?;
        pos("ekf.gps_sigma_pos_m", e.gps_sigma_pos_m, 100.0)?;
        nonneg("ekf.gps_sigma_vel_mps", e.gps_sigma_vel_mps, 50.0)?;
        pos(
            "ekf.gps_sigma_heading_deg",
            e.gps_sigma_heading_rad.to_degrees(),
            180.0,
        )?;
        pos("ekf.init_sigma_speed_mps", e.init_sigma_speed_mps, 100.0)?;
        pos(
            "ekf.init_sigma_yaw_rate_dps",
            e.init_sigma_yaw_rate_radps.to_degrees(),
            360.0,
        )?;
        if !(e.gate_probability > 0.5 && e.gate_probability < 1.0) {
            return Err(invalid(
                "ekf.gate_probability",
                e.gate_probability,
                "(0.5, 1)",
            ));
        }
        if e.gate_reinit_count == 0 {
            return Err(invalid(
                "ekf.gate_reinit_count",
                e.gate_reinit_count,
                "[1, 4294967295]",
            ));
        }
        check_range("ekf.history_s", e.history_s, 0.0, 10.0, false)?;
        pos("ekf.diverged_sigma_pos_m", e.diverged_sigma_pos_m, 1000.0)?;
        nonneg("ekf.gps_offset_sigma_m", e.gps_offset_sigma_m, 100.0)?;
        nonneg(
            "ekf.vision_heading_bias_sigma_deg",
            e.vision_heading_bias_sigma_rad.to_degrees(),
            30.0,
        )?;
        check_range(
            "ekf.vision_heading_bias_tau_s",
            e.vision_heading_bias_tau_s,
            1.0,
            1.0e6,
            false,
        )?;
        check_range(
            "ekf.gps_offset_tau_s",
            e.gps_offset_tau_s,
            1.0,
            1.0e6,
            false,
        )?;
        check_range(
            "ekf.gps_hold_after_vision_s",
            e.gps_hold_after_vision_s,
            0.0,
            e.history_s.max(10.0),
            false,
        )?;
        if e.diverged_sigma_pos_m <= e.gps_sigma_pos_m {
            return Err(invalid(
                "ekf.diverged_sigma_pos_m",
                e.diverged_sigma_pos_m,
                format!("above ekf.gps_sigma_pos_m = {}", e.gps_sigma_pos_m),
            ));
        }

        let f = &self.fsm;
        pos("fsm.takeoff_height_m", f.takeoff_height_m, 50.0)?;
        pos(
            "fsm.takeoff_climb_speed_mps",
            f.takeoff_climb_speed_mps,
            5.0,
        )?;
        pos("fsm.takeoff_tolerance_m", f.takeoff_tolerance_m, 5.0)?;
        check_range(
            "fsm.landing_min_height_m",
            f.landing_min_height_m,
            0.0,
            f.takeoff_height_m,
            false,
        )?;
        nonneg("fsm.standby_hold_s", f.standby_hold_s, 60.0)?;
        pos(
            "fsm.lost_detection_timeout_s",
            f.lost_detection_timeout_s,
            10.0,
        )?;
        check_range(
            "fsm.lost_detection_blind_timeout_s",
            f.lost_detection_blind_timeout_s,
            f.lost_detection_timeout_s,
            10.0,
            false,
        )?;
        check_range(
            "fsm.lost_detection_out_of_view_timeout_s",
            f.lost_detection_out_of_view_timeout_s,
            f.lost_detection_timeout_s,
            10.0,
            false,
        )?;
        nonneg("fsm.blind_zone_height_m", f.blind_zone_height_m, 2.0)?;
        nonneg("fsm.blind_zone_radius_m", f.blind_zone_radius_m, 2.0)?;
        pos("fsm.end_max_height_m", f.end_max_height_m, 1.0)?;
        nonneg("fsm.end_lookahead_s", f.end_lookahead_s, 1.0)?;
        pos("fsm.end_rel_speed_mps", f.end_rel_speed_mps, 5.0)?;
        check_range(
            "fsm.end_max_tilt_deg",
            f.end_max_tilt_rad.to_degrees(),
            1.0,
            45.0,
            false,
        )?;
        nonneg("fsm.end_track_s", f.end_track_s, 2.0)?;
        pos("fsm.end_track_sink_mps", f.end_track_sink_mps, 1.0)?;
        nonneg("fsm.contact_hold_s", f.contact_hold_s, 2.0)?;
        pos("fsm.contact_max_height_m", f.contact_max_height_m, 1.0)?;
        nonneg(
            "fsm.contact_height_margin_sigma",
            f.contact_height_margin_sigma,
            10.0,
        )?;
        pos("fsm.contact_max_speed_mps", f.contact_max_speed_mps, 2.0)?;
        check_range(
            "fsm.contact_max_tilt_deg",
            f.contact_max_tilt_rad.to_degrees(),
            1.0,
            45.0,
            false,
        )?;
        pos("fsm.state_stale_timeout_s", f.state_stale_timeout_s, 10.0)?;
        pos(
            "fsm.platform_stale_timeout_s",
            f.platform_stale_timeout_s,
            60.0,
        )?;
        pos("fsm.planner_fail_timeout_s", f.planner_fail_timeout_s, 10.0)?;
        pos("fsm.geofence_radius_m", f.geofence_radius_m, 100_000.0)?;
        pos(
            "fsm.geofence_max_height_m",
            f.geofence_max_height_m,
            10_000.0,
        )?;
        if f.geofence_max_height_m <= f.takeoff_height_m {
            return Err(invalid(
                "fsm.geofence_max_height_m",
                f.geofence_max_height_m,
                format!("above fsm.takeoff_height_m = {}", f.takeoff_height_m),
            ));
        }
        let a = &self.app;
        let link_forms = "udpin:IP:PORT, udpout:IP:PORT or serial:DEVICE:BAUD";
        if let Err(e) = crate::app::transport::LinkUrl::parse(&a.autopilot) {
            return Err(invalid(
                "app.autopilot",
                format!("\"{}\"", a.autopilot),
                format!("{link_forms} ({})", e.problem),
            ));
        }
        if !a.ground_vehicle_link.is_empty() {
            if let Err(e) = crate::app::transport::LinkUrl::parse(&a.ground_vehicle_link) {
                return Err(invalid(
                    "app.ground_vehicle_link",
                    format!("\"{}\"", a.ground_vehicle_link),
                    format!(
                        "empty (the autopilot's link), or {link_forms} ({})",
                        e.problem
                    ),
                ));
            }
        }
        for (key, text) in [
            ("app.autopilot_peer", &a.autopilot_peer),
            ("app.ground_vehicle_peer", &a.ground_vehicle_peer),
        ] {
            if let Err(e) = crate::node::pins::PeerSpec::parse(text) {
                return Err(invalid(
                    key,
                    format!("\"{text}\""),
                    format!("empty (learned from the first message), IP or IP:PORT ({e})"),
                ));
            }
        }
        for (key, id) in [
            ("app.autopilot_sysid", a.autopilot_sysid),
            ("app.ground_vehicle_sysid", a.ground_vehicle_sysid),
            ("app.own_sysid", a.own_sysid),
        ] {
            if id == 0 {
                return Err(invalid(key, id, "[1, 255]"));
            }
        }
        if a.ground_vehicle_sysid == a.autopilot_sysid {
            return Err(invalid(
                "app.ground_vehicle_sysid",
                a.ground_vehicle_sysid,
                format!("different from app.autopilot_sysid = {}", a.autopilot_sysid),
            ));
        }
        if !(a.origin_lat_lon_alt.is_empty()
            || (a.origin_lat_lon_alt.len() == 3
                && a.origin_lat_lon_alt[0].abs() <= 90.0
                && a.origin_lat_lon_alt[1].abs() <= 180.0))
        {
            return Err(invalid(
                "app.origin_lat_lon_alt",
                format!("{:?}", a.origin_lat_lon_alt),
                "[] or [lat in [-90, 90], lon in [-180, 180], alt_m]",
            ));
        }
        // PX4 sends HEARTBEAT at 1 Hz: a shorter timeout would fire between two of them.
        check_range(
            "app.heartbeat_timeout_s",
            a.heartbeat_timeout_s,
            1.1,
            10.0,
            false,
        )?;
        nonneg("app.offboard_prestream_s", a.offboard_prestream_s, 10.0)?;
        pos("app.command_ack_timeout_s", a.command_ack_timeout_s, 10.0)?;
        if a.command_max_attempts == 0 || a.command_max_attempts > 100 {
            return Err(invalid(
                "app.command_max_attempts",
                a.command_max_attempts,
                "[1, 100]",
            ));
        }
        nonneg("app.gps_latency_s", a.gps_latency_s, 5.0)?;
        pos("app.disarm_timeout_s", a.disarm_timeout_s, 30.0)?;
        nonneg("app.end_settle_s", a.end_settle_s, 2.0)?;
        check_range(
            "app.end_settle_thrust_ratio",
            a.end_settle_thrust_ratio,
            0.0,
            0.95,
            false,
        )?;
        check_range(
            "app.end_settle_max_tilt_deg",
            a.end_settle_max_tilt_rad.to_degrees(),
            0.0,
            self.fsm.end_max_tilt_rad.to_degrees().max(0.0),
            false,
        )?;
        for (key, v) in [
            ("app.position_rate_hz", a.position_rate_hz),
            ("app.attitude_rate_hz", a.attitude_rate_hz),
            ("app.land_state_rate_hz", a.land_state_rate_hz),
        ] {
            nonneg(key, v, 1000.0)?;
        }
        check_range("app.rate_warn_ratio", a.rate_warn_ratio, 0.0, 1.0, false)?;
        pos("app.land_state_max_age_s", a.land_state_max_age_s, 10.0)?;
        nonneg("app.position_smoothing_s", a.position_smoothing_s, 1.0)?;
        pos("app.end_rest_max_height_m", a.end_rest_max_height_m, 1.0)?;
        pos("app.end_rest_max_speed_mps", a.end_rest_max_speed_mps, 2.0)?;
        nonneg("app.end_rest_s", a.end_rest_s, 5.0)?;
        pos("app.end_vision_max_age_s", a.end_vision_max_age_s, 5.0)?;
        check_range(
            "app.state_gate_accel_mps2",
            a.state_gate_accel_mps2,
            5.0,
            200.0,
            false,
        )?;
        check_range(
            "app.state_gate_pos_margin_m",
            a.state_gate_pos_margin_m,
            0.05,
            10.0,
            false,
        )?;
        check_range(
            "app.state_gate_vel_margin_mps",
            a.state_gate_vel_margin_mps,
            0.1,
            20.0,
            false,
        )?;
        check_range(
            "app.state_gate_persist_s",
            a.state_gate_persist_s,
            0.05,
            10.0,
            false,
        )?;
        check_range(
            "app.state_gate_att_rate_dps",
            a.state_gate_att_rate_radps.to_degrees(),
            100.0,
            10000.0,
            false,
        )?;
        check_range(
            "app.state_gate_att_margin_deg",
            a.state_gate_att_margin_rad.to_degrees(),
            1.0,
            180.0,
            false,
        )?;
        if a.signing_key_file.is_empty() && !a.signing_timestamp_file.is_empty() {
            return Err(invalid(
                "app.signing_timestamp_file",
                format!("\"{}\"", a.signing_timestamp_file),
                "empty while app.signing_key_file is empty (signing off)",
            ));
        }
        if !a.signing_key_file.is_empty() && a.signing_timestamp_file == a.signing_key_file {
            return Err(invalid(
                "app.signing_timestamp_file",
                format!("\"{}\"", a.signing_timestamp_file),
                "another file than app.signing_key_file (empty: the key file's path + .timestamp)",
            ));
        }
        if a.end_settle_s + a.end_rest_s >= a.disarm_timeout_s {
            return Err(invalid(
                "app.disarm_timeout_s",
                a.disarm_timeout_s,
                "greater than app.end_settle_s + app.end_rest_s (End needs that long to see the vehicle at rest)",
            ));
        }
        self.validate_camera_vision()?;
        Ok(())
    }

    fn validate_camera_vision(&self) -> Result<(), InvalidParam> {
        let c = &self.camera;
        const SCHEMES: [&str; 5] = ["sitl:", "v4l2:", "gst:", "file:", "dir:"];
        // `none`: no camera; the app follows the ground vehicle on GPS and never lands.
        if c.source != "none"
            && !SCHEMES
                .iter()
                .any(|s| c.source.starts_with(s) && c.source.len() > s.len())
        {
            return Err(invalid(
                "camera.source",
                format!("\"{}\"", c.source),
                "one of sitl:HOST:PORT, v4l2:DEVICE, gst:PIPELINE, file:PATH, dir:FOLDER, none",
            ));
        }
        for (key, v) in [
            ("camera.width_px", c.width_px),
            ("camera.height_px", c.height_px),
        ] {
            if !(16..=8192).contains(&v) {
                return Err(invalid(key, v, "[16, 8192]"));
            }
        }
        let (w, h) = (f64::from(c.width_px), f64::from(c.height_px));
        check_range("camera.fx_px", c.fx_px, 1.0, 100.0 * w, false)?;
        check_range("camera.fy_px", c.fy_px, 1.0, 100.0 * h, false)?;
        check_range("camera.cx_px", c.cx_px, -0.5, w - 0.5, false)?;
        check_range("camera.cy_px", c.cy_px, -0.5, h - 0.5, false)?;
        for (i, k) in c.distortion.iter().enumerate() {
            check_range(&format!("camera.distortion[{i}]"), *k, -10.0, 10.0, false)?;
        }
        for (i, t) in c.mount_t_frd_m.iter().enumerate() {
            check_range(&format!("camera.mount_t_frd_m[{i}]"), *t, -2.0, 2.0, false)?;
        }
        check_range(
            "camera.mount_pitch_down_deg",
            c.mount_pitch_down_rad.to_degrees(),
            -90.0,
            90.0,
            false,
        )?;
        pos("camera.stall_timeout_s", c.stall_timeout_s, 60.0)?;
        pos("camera.frame_period_s", c.frame_period_s, 10.0)?;
        nonneg("camera.capture_latency_s", c.capture_latency_s, 1.0)?;
        check_range(
            "camera.reopen_backoff_min_s",
            c.reopen_backoff_min_s,
            0.01,
            60.0,
            false,
        )?;
        check_range(
            "camera.reopen_backoff_max_s",
            c.reopen_backoff_max_s,
            c.reopen_backoff_min_s,
            600.0,
            false,
        )?;

        let v = &self.vision;
        if v.family != "tag36h11" {
            return Err(invalid(
                "vision.family",
                format!("\"{}\"", v.family),
                "\"tag36h11\"",
            ));
        }
        let n = v.tag_ids.len();
        if n == 0 || n > 8 {
            return Err(invalid(
                "vision.tag_ids",
                format!("{n} entries"),
                "1 to 8 entries",
            ));
        }
        for (key, len) in [
            ("vision.tag_sizes_m", v.tag_sizes_m.len()),
            ("vision.tag_centres_yz_m", v.tag_centres_yz_m.len()),
        ] {
            if len != n {
                return Err(invalid(
                    key,
                    format!("{len} entries"),
                    format!("as many entries as vision.tag_ids ({n})"),
                ));
            }
        }
        for i in 0..n {
            if v.tag_ids[i] >= 587 {
                return Err(invalid(
                    &format!("vision.tag_ids[{i}]"),
                    v.tag_ids[i],
                    "[0, 586] (tag36h11)",
                ));
            }
            if v.tag_ids[..i].contains(&v.tag_ids[i]) {
                return Err(invalid(
                    &format!("vision.tag_ids[{i}]"),
                    v.tag_ids[i],
                    "distinct ids",
                ));
            }
            pos(&format!("vision.tag_sizes_m[{i}]"), v.tag_sizes_m[i], 5.0)?;
            for (k, x) in v.tag_centres_yz_m[i].iter().enumerate() {
                check_range(
                    &format!("vision.tag_centres_yz_m[{i}][{k}]"),
                    *x,
                    -5.0,
                    5.0,
                    false,
                )?;
            }
        }
        check_range("vision.decimation", v.decimation, 1.0, 8.0, false)?;
        nonneg("vision.blur_sigma_px", v.blur_sigma_px, 5.0)?;
        if v.fallback_decimation != 0.0 {
            check_range(
                "vision.fallback_decimation",
                v.fallback_decimation,
                1.0,
                v.decimation,
                false,
            )?;
        }
        check_range(
            "vision.roi_margin_factor",
            v.roi_margin_factor,
            0.0,
            10.0,
            false,
        )?;
        nonneg("vision.roi_min_margin_px", v.roi_min_margin_px, 1000.0)?;
        if !(1..=100).contains(&v.roi_max_age_frames) {
            return Err(invalid(
                "vision.roi_max_age_frames",
                v.roi_max_age_frames,
                "[1, 100]",
            ));
        }
        if !(1..=255).contains(&v.min_white_black_diff) {
            return Err(invalid(
                "vision.min_white_black_diff",
                v.min_white_black_diff,
                "[1, 255]",
            ));
        }
        nonneg("vision.decode_sharpening", v.decode_sharpening, 2.0)?;
        if !(1..=16).contains(&v.threads) {
            return Err(invalid("vision.threads", v.threads, "[1, 16]"));
        }
        if v.max_bits_corrected > 2 {
            return Err(invalid(
                "vision.max_bits_corrected",
                v.max_bits_corrected,
                "[0, 2]",
            ));
        }
        nonneg("vision.min_decision_margin", v.min_decision_margin, 255.0)?;
        nonneg("vision.border_margin_px", v.border_margin_px, 100.0)?;
        pos("vision.max_reproj_rms_px", v.max_reproj_rms_px, 50.0)?;
        check_range(
            "vision.ambiguity_ratio",
            v.ambiguity_ratio,
            1.0,
            100.0,
            false,
        )?;
        pos(
            "vision.max_platform_tilt_deg",
            v.max_platform_tilt_rad.to_degrees(),
            90.0,
        )?;
        pos("vision.corner_sigma_px", v.corner_sigma_px, 20.0)?;
        nonneg(
            "vision.attitude_sigma_deg",
            v.attitude_sigma_rad.to_degrees(),
            30.0,
        )?;
        nonneg(
            "vision.heading_sigma_deg",
            v.heading_sigma_rad.to_degrees(),
            45.0,
        )?;
        nonneg("vision.vehicle_pos_sigma_m", v.vehicle_pos_sigma_m, 5.0)?;
        if !(2..=100_000).contains(&v.pose_history_len) {
            return Err(invalid(
                "vision.pose_history_len",
                v.pose_history_len,
                "[2, 100000]",
            ));
        }
        pos("vision.max_pose_gap_s", v.max_pose_gap_s, 5.0)?;
        check_range("vision.gate_sigmas", v.gate_sigmas, 1.0, 10.0, false)?;
        nonneg("vision.gate_min_sigma_pos_m", v.gate_min_sigma_pos_m, 100.0)?;
        nonneg(
            "vision.gate_min_sigma_pos_vision_m",
            v.gate_min_sigma_pos_vision_m,
            100.0,
        )?;
        nonneg(
            "vision.gate_vision_max_age_s",
            v.gate_vision_max_age_s,
            60.0,
        )?;
        nonneg(
            "vision.gate_min_sigma_heading_deg",
            v.gate_min_sigma_heading_rad.to_degrees(),
            180.0,
        )?;
        check_range(
            "vision.gate_min_tag_px",
            v.gate_min_tag_px,
            1.0,
            200.0,
            false,
        )?;
        Ok(())
    }
}

/// Most `base` files a params file may chain through (itself not counted).
pub const MAX_BASE_DEPTH: usize = 8;

/// The top-level key that names a params file's base.
const BASE_KEY: &str = "base";

/// Identity of a params file for cycle detection: its canonical path when it exists.
fn file_identity(path: &Path) -> PathBuf {
    std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf())
}

fn dotted(prefix: &str, key: &str) -> String {
    if prefix.is_empty() {
        key.to_string()
    } else {
        format!("{prefix}.{key}")
    }
}

/// A params file merged over its chain of bases, with the file that supplied every value.
#[derive(Debug)]
struct Layered {
    /// The merged tables, `base` removed.
    table: toml::Table,
    /// Dotted leaf key (arrays are leaves) -> the file that supplied its value.
    origin: BTreeMap<String, String>,
    /// The files of the chain, the top-most (the one loaded) first.
    chain: Vec<String>,
}

impl Layered {
    /// Parses `text` (from `file`) and, when it names a base, loads the base and merges `text`
    /// over it. `stack` holds the files that include this one (identity, name), `file` last.
    fn resolve(
        text: &str,
        file: &str,
        stack: &mut Vec<(PathBuf, String)>,
    ) -> Result<Self, ParamsError> {
        let mut table: toml::Table =
            text.parse()
                .map_err(|e: toml::de::Error| ParamsError::Parse {
                    file: file.to_string(),
                    message: e.to_string().trim_end().to_string(),
                })?;
        let Some(base) = table.remove(BASE_KEY) else {
            let mut origin = BTreeMap::new();
            record(&toml::Value::Table(table.clone()), "", file, &mut origin);
            return Ok(Self {
                table,
                origin,
                chain: vec![file.to_string()],
            });
        };
        let base_err = |message: String| ParamsError::Base {
            file: file.to_string(),
            message,
        };
        let toml::Value::String(base) = base else {
            return Err(base_err(format!(
                "`{BASE_KEY}` = {base} must be a string: the base file's path, relative to this \
                 file's directory"
            )));
        };
        let dir = Path::new(file).parent().unwrap_or(Path::new(""));
        let base_path = dir.join(&base);
        let base_file = base_path.display().to_string();
        let id = file_identity(&base_path);
        let names = |stack: &[(PathBuf, String)]| {
            stack
                .iter()
                .map(|(_, name)| name.as_str())
                .chain([base_file.as_str()])
                .collect::<Vec<_>>()
                .join(" -> ")
        };
        if let Some(i) = stack.iter().position(|(p, _)| *p == id) {
            return Err(base_err(format!("base cycle: {}", names(&stack[i..]))));
        }
        if stack.len() > MAX_BASE_DEPTH {
            return Err(base_err(format!(
                "more than {MAX_BASE_DEPTH} bases: {}",
                names(stack)
            )));
        }
        let base_text = std::fs::read_to_string(&base_path)
            .map_err(|e| base_err(format!("cannot read base file {base_file}: {e}")))?;
        stack.push((id, base_file.clone()));
        let mut layered = Self::resolve(&base_text, &base_file, stack);
        stack.pop();
        if let Ok(l) = &mut layered {
            merge(&mut l.table, table, "", file, &base_file, &mut l.origin)?;
            l.chain.insert(0, file.to_string());
        }
        layered
    }

    /// The file that supplied `key` (a dotted key, possibly indexed as `wind.mean_mps[2]`),
    /// else the top-most file.
    fn file_of(&self, key: &str) -> &str {
        let key = key.split('[').next().unwrap_or(key);
        self.origin
            .get(key)
            .map_or(self.chain[0].as_str(), String::as_str)
    }

    /// Deserialises the merged tables; an error names the key and the file that supplied it.
    fn deserialize(&self) -> Result<Params, ParamsError> {
        let top = self.chain[0].as_str();
        // Through TOML text: its parser's errors carry the span of the offending key or value.
        let text = toml::to_string(&self.table).map_err(|e| ParamsError::Parse {
            file: top.to_string(),
            message: e.to_string(),
        })?;
        let e = match toml::from_str::<Params>(&text) {
            Ok(p) => return Ok(p),
            Err(e) => e,
        };
        let message = e.message().trim_end().to_string();
        let at = e.span().map(|s| key_at(&text, s.start));
        if let Some(field) = message
            .strip_prefix("missing field `")
            .and_then(|rest| rest.split('`').next())
        {
            let section = at.unwrap_or_default();
            return Err(ParamsError::Parse {
                file: top.to_string(),
                message: format!(
                    "missing key `{}`: the merged result of {} lacks it",
                    dotted(&section, field),
                    self.chain.join(" over ")
                ),
            });
        }
        match at {
            Some(key) if !key.is_empty() => Err(ParamsError::Parse {
                file: self.file_of(&key).to_string(),
                message: format!("key `{key}`: {message}"),
            }),
            _ => Err(ParamsError::Parse {
                file: top.to_string(),
                message,
            }),
        }
    }
}

/// Records `file` as the origin of every leaf under `key`.
fn record(value: &toml::Value, key: &str, file: &str, origin: &mut BTreeMap<String, String>) {
    match value {
        toml::Value::Table(t) if !t.is_empty() => {
            for (k, v) in t {
                record(v, &dotted(key, k), file, origin);
            }
        }
        _ => {
            origin.insert(key.to_string(), file.to_string());
        }
    }
}

/// Merges `over` (from `file`) into `base` (from `base_file` and its bases): tables key by key,
/// anything else replaces. A key of `over` that `base` lacks is an error.
fn merge(
    base: &mut toml::Table,
    over: toml::Table,
    prefix: &str,
    file: &str,
    base_file: &str,
    origin: &mut BTreeMap<String, String>,
) -> Result<(), ParamsError> {
    for (k, v) in over {
        let key = dotted(prefix, &k);
        match (base.get_mut(&k), v) {
            (None, _) => {
                return Err(ParamsError::Parse {
                    file: file.to_string(),
                    message: format!("unknown key `{key}`: not in base {base_file}"),
                })
            }
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => {
                merge(b, o, &key, file, base_file, origin)?;
            }
            (Some(slot), v) => {
                let nested = format!("{key}.");
                origin.retain(|k, _| *k != key && !k.starts_with(&nested));
                record(&v, &key, file, origin);
                *slot = v;
            }
        }
    }
    Ok(())
}

/// The dotted key whose line holds byte `offset` of `text` (TOML as `toml::to_string` writes
/// it: `[section]` headers, one `key = value` per line); the section alone on a header line.
fn key_at(text: &str, offset: usize) -> String {
    let mut section = String::new();
    let mut start = 0;
    for line in text.split_inclusive('\n') {
        let t = line.trim();
        let key = if t.starts_with('[') && !t.starts_with("[[") {
            section = t.trim_matches(['[', ']', ' ']).to_string();
            None
        } else {
            t.split_once('=')
                .map(|(k, _)| k.trim().trim_matches(['"', '\'']).to_string())
        };
        if offset < start + line.len() {
            return match key {
                Some(k) => dotted(&section, &k),
                None => section,
            };
        }
        start += line.len();
    }
    section
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with(key_line: &str, replacement: &str) -> String {
        let text = Params::default_file_text();
        assert!(text.contains(key_line), "default.toml lacks `{key_line}`");
        text.replacen(key_line, replacement, 1)
    }

    #[test]
    fn defaults_load_and_validate_with_paper_vehicle() {
        let p = Params::defaults().expect("defaults must be valid");
        assert_eq!(p.vehicle.mass_kg, 0.564);
        assert_eq!(p.vehicle.thrust_to_weight, 1.75);
        assert_eq!(p.fsm.lost_detection_timeout_s, 0.8);
    }

    #[test]
    fn degrees_are_converted_once_at_load() {
        let p = Params::defaults().unwrap();
        let file: toml::Value = toml::from_str(Params::default_file_text()).unwrap();
        let tilt_deg = file["vehicle"]["max_tilt_deg"].as_float().unwrap();
        assert!((p.vehicle.max_tilt_rad - tilt_deg.to_radians()).abs() < 1e-15);
    }

    #[test]
    fn a_max_above_thrust_to_weight_names_file_key_value_and_range() {
        let text = with("a_max_mps2 = 4.0", "a_max_mps2 = 12.0");
        let err = Params::from_toml_str(&text, "my.toml").unwrap_err();
        let msg = err.to_string();
        assert!(msg.starts_with("my.toml: "), "{msg}");
        assert!(msg.contains("planner.a_max_mps2"), "{msg}");
        assert!(msg.contains("= 12"), "{msg}");
        assert!(msg.contains("thrust_to_weight"), "{msg}");
        match err {
            ParamsError::Invalid { source, .. } => assert_eq!(source.key, "planner.a_max_mps2"),
            other => panic!("wrong error kind {other:?}"),
        }
    }

    #[test]
    fn non_positive_boundary_layer_is_rejected() {
        let text = with("phi_xy_mps = ", "phi_xy_mps = 0.0 #");
        let msg = Params::from_toml_str(&text, "f.toml")
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("control.phi_xy_mps") && msg.contains("(0, 10]"),
            "{msg}"
        );
    }

    #[test]
    fn unknown_key_is_rejected_with_its_name() {
        let text = with("[planner]", "[planner]\nhorizon_stepz = 3");
        let msg = Params::from_toml_str(&text, "f.toml")
            .unwrap_err()
            .to_string();
        assert!(msg.contains("horizon_stepz"), "{msg}");
        assert!(msg.starts_with("f.toml: "), "{msg}");
    }

    #[test]
    fn wrong_type_and_bad_variant_are_parse_errors() {
        let text = with("variant = \"turbulent\"", "variant = \"magic\"");
        let msg = Params::from_toml_str(&text, "f.toml")
            .unwrap_err()
            .to_string();
        assert!(msg.contains("magic") && msg.contains("turbulent"), "{msg}");
        let text = with("mass_kg = 0.564", "mass_kg = \"heavy\"");
        let msg = Params::from_toml_str(&text, "f.toml")
            .unwrap_err()
            .to_string();
        assert!(msg.contains("mass_kg"), "{msg}");
    }

    #[test]
    fn wind_table_must_be_consistent() {
        let text = with("sigma_mps  = [", "sigma_mps  = [0.1, ");
        let msg = Params::from_toml_str(&text, "f.toml")
            .unwrap_err()
            .to_string();
        assert!(msg.contains("wind.sigma_mps"), "{msg}");
        let text = with("distance_m = [0.5, 1.0", "distance_m = [1.0, 0.5");
        let msg = Params::from_toml_str(&text, "f.toml")
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("wind.distance_m[1]") && msg.contains("increasing"),
            "{msg}"
        );
    }

    #[test]
    fn missing_file_is_an_io_error_naming_the_path() {
        let err = Params::load(Path::new("/nonexistent/dynland.toml")).unwrap_err();
        assert!(err.to_string().contains("/nonexistent/dynland.toml"));
    }

    #[test]
    fn vision_and_camera_keys_are_checked() {
        let p = Params::defaults().unwrap();
        assert!((p.camera.mount_pitch_down_rad - 20f64.to_radians()).abs() < 1e-15);
        assert_eq!(p.vision.tag_ids, vec![0, 1]);
        let text = with("tag_sizes_m = [0.14, 0.05]", "tag_sizes_m = [0.14]");
        let msg = Params::from_toml_str(&text, "f.toml")
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("vision.tag_sizes_m") && msg.contains("1 entries"),
            "{msg}"
        );
        let text = with("source = \"sitl:127.0.0.1:5601\"", "source = \"rtsp://x\"");
        let msg = Params::from_toml_str(&text, "f.toml")
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("camera.source") && msg.contains("v4l2:"),
            "{msg}"
        );
        let text = with("tag_ids = [0, 1]", "tag_ids = [0, 0]");
        let msg = Params::from_toml_str(&text, "f.toml")
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("vision.tag_ids[1]") && msg.contains("distinct"),
            "{msg}"
        );
        let text = with("roi_max_age_frames = 3", "roi_max_age_frames = 0");
        let msg = Params::from_toml_str(&text, "f.toml")
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("vision.roi_max_age_frames") && msg.contains("[1, 100]"),
            "{msg}"
        );
        let text = with("roi_margin_factor = 0.5", "roi_margin_factor = -1.0");
        let msg = Params::from_toml_str(&text, "f.toml")
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("vision.roi_margin_factor") && msg.contains("[0, 10]"),
            "{msg}"
        );
        let text = with("roi_min_margin_px = 24.0", "roi_min_margin_px = nan");
        let msg = Params::from_toml_str(&text, "f.toml")
            .unwrap_err()
            .to_string();
        assert!(msg.contains("vision.roi_min_margin_px"), "{msg}");
        let text = with("pnp_method = \"ippe_lm\"", "pnp_method = \"epnp\"");
        let msg = Params::from_toml_str(&text, "f.toml")
            .unwrap_err()
            .to_string();
        assert!(msg.contains("epnp"), "{msg}");
    }

    #[test]
    fn nan_is_rejected() {
        let text = with("eta_xy_mps2 = ", "eta_xy_mps2 = nan #");
        let msg = Params::from_toml_str(&text, "f.toml")
            .unwrap_err()
            .to_string();
        assert!(msg.contains("control.eta_xy_mps2"), "{msg}");
    }

    // ---- layering (`base = "FILE"`) ----

    /// A fresh directory for one test's params files, holding a copy of default.toml.
    fn layer_dir(test: &str) -> std::path::PathBuf {
        let dir =
            std::env::temp_dir().join(format!("dynland-params-{}-{test}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("default.toml"), Params::default_file_text()).unwrap();
        dir
    }

    fn write(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path
    }

    fn repo_file(rel: &str) -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
    }

    #[test]
    fn given_override_with_bad_value_when_loaded_then_error_names_override_file() {
        let dir = layer_dir("bad-override");
        let over = write(
            &dir,
            "over.toml",
            "base = \"default.toml\"\n[control]\nphi_xy_mps = -1.0\n",
        );
        let err = Params::load(&over).unwrap_err();
        assert_eq!(
            err.to_string(),
            format!(
                "{}: key `control.phi_xy_mps` = -1 is invalid; allowed: (0, 10]",
                over.display()
            )
        );
        let over = write(
            &dir,
            "over2.toml",
            "base = \"default.toml\"\n[planner]\na_max_mps2 = -1.0\n",
        );
        let msg = Params::load(&over).unwrap_err().to_string();
        assert!(
            msg.starts_with(&format!(
                "{}: key `planner.a_max_mps2` = -1 is invalid; allowed: (0, ",
                over.display()
            )),
            "{msg}"
        );
    }

    #[test]
    fn given_bad_value_in_base_when_override_loaded_then_error_names_base_file() {
        let dir = layer_dir("bad-base");
        let bad = Params::default_file_text().replacen("phi_xy_mps = 0.3", "phi_xy_mps = 0.0", 1);
        let mid = write(&dir, "mid.toml", &bad);
        let top = write(
            &dir,
            "top.toml",
            "base = \"mid.toml\"\n[planner]\nj_max_mps3 = 20.0\n",
        );
        let err = Params::load(&top).unwrap_err();
        match &err {
            ParamsError::Invalid { file, source } => {
                assert_eq!(*file, mid.display().to_string());
                assert_eq!(source.key, "control.phi_xy_mps");
            }
            other => panic!("wrong error kind {other:?}"),
        }
        // Through two levels: the value comes from the middle file of top -> mid2 -> default.
        let mid2 = write(
            &dir,
            "mid2.toml",
            "base = \"default.toml\"\n[wind]\nmean_mps = [1.0, 2.0]\n",
        );
        let top2 = write(
            &dir,
            "top2.toml",
            "base = \"mid2.toml\"\n[fsm]\nend_max_height_m = 0.1\n",
        );
        let msg = Params::load(&top2).unwrap_err().to_string();
        assert!(
            msg.starts_with(&format!("{}: key `wind.mean_mps`", mid2.display())),
            "{msg}"
        );
        // A type error in the base names the base too, and the key.
        let typo =
            Params::default_file_text().replacen("mass_kg = 0.564", "mass_kg = \"heavy\"", 1);
        let base = write(&dir, "typed.toml", &typo);
        let top3 = write(
            &dir,
            "top3.toml",
            "base = \"typed.toml\"\n[fsm]\nend_max_height_m = 0.1\n",
        );
        let err = Params::load(&top3).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, ParamsError::Parse { .. }), "{err:?}");
        assert!(
            msg.starts_with(&format!("{}: key `vehicle.mass_kg`", base.display())),
            "{msg}"
        );
    }

    #[test]
    fn given_type_error_in_override_when_loaded_then_error_names_override_file_and_key() {
        let dir = layer_dir("type-override");
        let over = write(
            &dir,
            "over.toml",
            "base = \"default.toml\"\n[control]\nvariant = \"magic\"\n",
        );
        let msg = Params::load(&over).unwrap_err().to_string();
        assert!(
            msg.starts_with(&format!("{}: key `control.variant`", over.display())),
            "{msg}"
        );
        assert!(msg.contains("magic") && msg.contains("turbulent"), "{msg}");
    }

    #[test]
    fn given_unknown_key_in_override_when_loaded_then_error_names_file_and_dotted_key() {
        let dir = layer_dir("unknown-key");
        let base = dir.join("default.toml");
        let over = write(
            &dir,
            "over.toml",
            "base = \"default.toml\"\n[planner]\nhorizon_stepz = 3\n",
        );
        let err = Params::load(&over).unwrap_err();
        assert!(matches!(err, ParamsError::Parse { .. }), "{err:?}");
        assert_eq!(
            err.to_string(),
            format!(
                "{}: unknown key `planner.horizon_stepz`: not in base {}",
                over.display(),
                base.display()
            )
        );
        let over = write(
            &dir,
            "over2.toml",
            "base = \"default.toml\"\n[plannr]\ndt_s = 0.1\n",
        );
        let msg = Params::load(&over).unwrap_err().to_string();
        assert!(msg.contains("unknown key `plannr`"), "{msg}");
    }

    #[test]
    fn given_base_cycle_when_loaded_then_error_names_the_chain() {
        let dir = layer_dir("cycle");
        let a = write(&dir, "a.toml", "base = \"b.toml\"\n");
        let b = write(&dir, "b.toml", "base = \"a.toml\"\n");
        let err = Params::load(&a).unwrap_err();
        assert!(matches!(err, ParamsError::Base { .. }), "{err:?}");
        let (a, b) = (a.display().to_string(), b.display().to_string());
        assert_eq!(
            err.to_string(),
            format!("{b}: base cycle: {a} -> {b} -> {a}")
        );
        let own = write(&dir, "own.toml", "base = \"own.toml\"\n");
        let msg = Params::load(&own).unwrap_err().to_string();
        assert!(msg.contains("base cycle"), "{msg}");
    }

    #[test]
    fn given_more_than_eight_bases_when_loaded_then_error_names_the_chain() {
        let dir = layer_dir("deep");
        write(&dir, "l0.toml", "base = \"default.toml\"\n");
        for i in 1..=MAX_BASE_DEPTH {
            write(
                &dir,
                &format!("l{i}.toml"),
                &format!("base = \"l{}.toml\"\n", i - 1),
            );
        }
        // l7 -> ... -> l0 -> default: 8 bases, accepted.
        let ok = dir.join(format!("l{}.toml", MAX_BASE_DEPTH - 1));
        assert_eq!(Params::load(&ok).unwrap(), Params::defaults().unwrap());
        let deep = dir.join(format!("l{MAX_BASE_DEPTH}.toml"));
        let msg = Params::load(&deep).unwrap_err().to_string();
        assert!(msg.contains("more than 8 bases"), "{msg}");
        assert!(
            msg.contains("l8.toml -> ") && msg.contains("default.toml"),
            "{msg}"
        );
    }

    #[test]
    fn given_missing_base_file_when_loaded_then_error_names_including_file_and_base() {
        let dir = layer_dir("missing-base");
        let over = write(&dir, "over.toml", "base = \"nope.toml\"\n");
        let err = Params::load(&over).unwrap_err();
        match &err {
            ParamsError::Base { file, message } => {
                assert_eq!(*file, over.display().to_string());
                assert!(
                    message.contains(&dir.join("nope.toml").display().to_string()),
                    "{message}"
                );
            }
            other => panic!("wrong error kind {other:?}"),
        }
        let over = write(&dir, "num.toml", "base = 3\n");
        let msg = Params::load(&over).unwrap_err().to_string();
        assert!(msg.contains("must be a string"), "{msg}");
    }

    #[test]
    fn given_base_lacking_a_key_when_merged_then_top_file_says_merged_result_lacks_it() {
        let dir = layer_dir("missing-key");
        let short = Params::default_file_text().replacen("mass_kg = 0.564", "", 1);
        write(&dir, "short.toml", &short);
        let top = write(
            &dir,
            "top.toml",
            "base = \"short.toml\"\n[fsm]\nend_max_height_m = 0.1\n",
        );
        let err = Params::load(&top).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, ParamsError::Parse { .. }), "{err:?}");
        assert!(
            msg.starts_with(&format!(
                "{}: missing key `vehicle.mass_kg`: the merged result of",
                top.display()
            )),
            "{msg}"
        );
    }

    #[test]
    fn given_from_toml_str_with_base_then_base_is_relative_to_the_files_directory() {
        let file = repo_file("params/inline.toml");
        let p = Params::from_toml_str(
            "base = \"default.toml\"\n[fsm]\ngeofence_radius_m = 500.0\n",
            &file.display().to_string(),
        )
        .unwrap();
        let mut want = Params::defaults().unwrap();
        want.fsm.geofence_radius_m = 500.0;
        assert_eq!(p, want);
    }

    #[test]
    fn given_layered_scenario_files_when_loaded_then_equal_to_the_old_full_files() {
        for name in ["static", "truck"] {
            let layered = Params::load(&repo_file(&format!("params/{name}.toml"))).unwrap();
            let full =
                Params::load(&repo_file(&format!("tests/data/params_full/{name}.toml"))).unwrap();
            assert_eq!(layered, full, "{name}");
            assert_ne!(layered, Params::defaults().unwrap(), "{name}");
        }
    }

    #[test]
    fn given_layered_scenario_files_then_every_override_differs_from_the_default() {
        let default: toml::Table = Params::default_file_text().parse().unwrap();
        for name in ["static", "truck"] {
            let text = std::fs::read_to_string(repo_file(&format!("params/{name}.toml"))).unwrap();
            let mut over: toml::Table = text.parse().unwrap();
            assert_eq!(over.remove("base").unwrap().as_str(), Some("default.toml"));
            for (section, keys) in &over {
                for (key, value) in keys.as_table().unwrap() {
                    assert_ne!(
                        Some(value),
                        default[section].get(key),
                        "{name}: {section}.{key} repeats the default"
                    );
                }
            }
        }
    }

    #[test]
    fn given_values_the_constructors_used_to_reject_when_validated_then_validate_rejects_them() {
        // Params::validate is the one place of these ranges (Fsm::new, PlatformEkf::new,
        // Planner::new and TrajectorySolver::new no longer re-check them).
        for (line, bad, key, allowed) in [
            (
                "min_jerk_time_factor = 1.3",
                "min_jerk_time_factor = 0.9",
                "planner.min_jerk_time_factor",
                "[1, 5]",
            ),
            (
                "min_jerk_time_factor = 1.3",
                "min_jerk_time_factor = 6.0",
                "planner.min_jerk_time_factor",
                "[1, 5]",
            ),
            (
                "gate_probability = 0.999",
                "gate_probability = 1.0",
                "ekf.gate_probability",
                "(0.5, 1)",
            ),
            (
                "lost_detection_timeout_s = 0.8",
                "lost_detection_timeout_s = 0.0",
                "fsm.lost_detection_timeout_s",
                "(0, 10]",
            ),
            (
                "search_cruise_speed_mps = 2.0",
                "search_cruise_speed_mps = -1.0",
                "planner.search_cruise_speed_mps",
                "(0, 50]",
            ),
            ("dt_s = 0.05", "dt_s = 0.0", "planner.dt_s", "[0.005, 0.5]"),
            (
                "j_max_mps3 = 12.0",
                "j_max_mps3 = inf",
                "planner.j_max_mps3",
                "(0, 500]",
            ),
            (
                "horizon_steps = 20",
                "horizon_steps = 1",
                "planner.horizon_steps",
                "[2, 2000]",
            ),
            (
                "max_steps = 240",
                "max_steps = 10",
                "planner.max_steps",
                "[planner.horizon_steps = 20, 2000]",
            ),
        ] {
            match Params::from_toml_str(&with(line, bad), "f.toml").unwrap_err() {
                ParamsError::Invalid { source, .. } => {
                    assert_eq!(
                        (source.key.as_str(), source.allowed.as_str()),
                        (key, allowed),
                        "{bad}"
                    );
                }
                other => panic!("{bad}: wrong error kind {other:?}"),
            }
        }
    }

    #[test]
    fn given_stray_key_in_base_when_override_loaded_then_error_names_base_file_and_key() {
        let dir = layer_dir("stray-base");
        let stray = with("[planner]", "[planner]\nhorizon_stepz = 3");
        let base = write(&dir, "stray.toml", &stray);
        let top = write(
            &dir,
            "top.toml",
            "base = \"stray.toml\"\n[fsm]\nend_max_height_m = 0.1\n",
        );
        let msg = Params::load(&top).unwrap_err().to_string();
        assert!(
            msg.starts_with(&format!(
                "{}: key `planner.horizon_stepz`: unknown field",
                base.display()
            )),
            "{msg}"
        );
    }

    #[test]
    fn given_zero_sysid_when_validated_then_the_error_names_that_key() {
        let text = with("own_sysid = 1", "own_sysid = 0");
        match Params::from_toml_str(&text, "f.toml").unwrap_err() {
            ParamsError::Invalid { source, .. } => assert_eq!(source.key, "app.own_sysid"),
            other => panic!("wrong error kind {other:?}"),
        }
    }
}
