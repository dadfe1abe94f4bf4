//! Record types of the flight log, one per channel. Plain arrays, SI units in the names.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Topic names.
pub mod topics {
    /// [`super::VehicleRecord`]: the autopilot's state estimate.
    pub const VEHICLE: &str = "/vehicle/state";
    /// [`super::ReferenceRecord`]: the planned state the controller tracks.
    pub const REFERENCE: &str = "/plan/reference";
    /// [`super::PlanRecord`]: one replan with its statistics.
    pub const PLAN: &str = "/plan/replan";
    /// [`super::PlatformRecord`]: the platform estimate with covariance.
    pub const PLATFORM: &str = "/platform/estimate";
    /// [`super::MeasurementRecord`]: a GPS or vision measurement and what the EKF did with it.
    pub const MEASUREMENT: &str = "/platform/measurement";
    /// [`super::FsmRecord`]: a state transition and its reason.
    pub const FSM: &str = "/fsm/transition";
    /// [`super::SetpointRecord`]: the attitude/thrust setpoint and the controller internals.
    pub const SETPOINT: &str = "/control/setpoint";
    /// [`super::EventRecord`]: link, failsafe and operator events.
    pub const EVENT: &str = "/app/event";
    /// [`super::LatencyRecord`]: one camera frame's time from arrival to the setpoint that used
    /// it (networked app).
    pub const LATENCY: &str = "/vision/latency";
}

/// The autopilot's state estimate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct VehicleRecord {
    /// Position, NED, m.
    pub p_ned_m: [f64; 3],
    /// Velocity, NED, m/s.
    pub v_ned_mps: [f64; 3],
    /// Attitude FRD → NED (w, x, y, z).
    pub q_ned_frd_wxyz: [f64; 4],
}

/// The planned state that the controller tracks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ReferenceRecord {
    /// Desired position, NED, m.
    pub p_ned_m: [f64; 3],
    /// Desired velocity, NED, m/s.
    pub v_ned_mps: [f64; 3],
    /// Desired acceleration, NED, m/s².
    pub a_ned_mps2: [f64; 3],
}

/// One replan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PlanRecord {
    /// FSM state that asked for it.
    pub mode: String,
    /// Accepted (solved) or fallback to the previous plan.
    pub accepted: bool,
    /// Objective of the plan in use.
    pub objective: String,
    /// Horizon N, steps.
    pub steps: usize,
    /// Step, s.
    pub dt_s: f64,
    /// Single-axis QPs solved.
    pub qp_solves: u32,
    /// Interior-point iterations.
    pub iterations: u32,
    /// Wall time of the replan measured by the shell, µs.
    pub solve_time_us: f64,
    /// Why it failed, if it did.
    pub failure: Option<String>,
    /// Target (final) position, NED, m.
    pub target_p_ned_m: [f64; 3],
    /// Target velocity, NED, m/s.
    pub target_v_ned_mps: [f64; 3],
    /// The planned positions at every step, NED, m.
    pub path_ned_m: Vec<[f64; 3]>,
}

/// Platform estimate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PlatformRecord {
    /// Reference point (north, east), m.
    pub p_ne_m: [f64; 2],
    /// Speed, m/s.
    pub speed_mps: f64,
    /// Heading, rad.
    pub heading_rad: f64,
    /// Yaw rate, rad/s.
    pub yaw_rate_radps: f64,
    /// Position covariance [nn, ne, ee], m².
    pub cov_p_m2: [f64; 3],
    /// Heading variance, rad².
    pub var_heading_rad2: f64,
    /// Velocity of the reference point (north, east), m/s.
    pub v_ne_mps: [f64; 2],
}

/// A measurement and its fate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct MeasurementRecord {
    /// `gps` or `vision`.
    pub source: String,
    /// Time of validity, s.
    pub t_valid_s: f64,
    /// Measured reference point (north, east), m.
    pub p_ne_m: [f64; 2],
    /// Measured heading, rad (None if the source has none).
    pub heading_rad: Option<f64>,
    /// Accepted, rejected, too_old, ...
    pub outcome: String,
    /// Normalised innovation squared (None if not computed).
    pub nis: Option<f64>,
}

/// One camera frame's latency, from its arrival to the first SET_ATTITUDE_TARGET sent after the
/// control loop took its measurement (`crate::app::latency`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LatencyRecord {
    /// The source's frame counter.
    pub frame_id: u64,
    /// Arrival -> the pipeline finished (mailbox wait and detection), ms.
    pub detect_ms: f64,
    /// Finished -> the control loop took the measurement, ms.
    pub handover_ms: f64,
    /// Taken -> the setpoint that used it was sent, ms.
    pub control_ms: f64,
    /// Arrival -> sent, ms.
    pub total_ms: f64,
    /// The search that gave the frame's tags (`None` in logs written before it was recorded).
    #[serde(default)]
    pub search: Option<crate::vision::SearchKind>,
    /// The detector's fallback decimation was used (a second search of that region).
    #[serde(default)]
    pub fallback: bool,
}

/// A state transition.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct FsmRecord {
    /// Previous state.
    pub from: String,
    /// New state.
    pub to: String,
    /// Human-readable reason.
    pub reason: String,
}

/// Setpoint and controller internals.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SetpointRecord {
    /// FSM state.
    pub state: String,
    /// Attitude FRD → NED (w, x, y, z).
    pub q_ned_frd_wxyz: [f64; 4],
    /// Normalised collective thrust.
    pub thrust_norm: f64,
    /// Commanded acceleration, NED, m/s².
    pub a_cmd_ned_mps2: [f64; 3],
    /// Sliding variable, m/s.
    pub s_ned_mps: [f64; 3],
    /// Switching gain, m/s².
    pub k_ned_mps2: [f64; 3],
    /// Drag estimate, m/s².
    pub f_hat_ned_mps2: [f64; 3],
    /// Modelled mean wind, NED, m/s.
    pub wind_ned_mps: [f64; 3],
    /// Modelled turbulence sigma, m/s.
    pub wind_sigma_mps: f64,
    /// The wind table's online scale (1: the table as written).
    #[serde(default = "one")]
    pub wind_scale: f64,
}

/// A free-form event.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EventRecord {
    /// Event kind, e.g. `failsafe`, `link_lost`, `handshake`.
    pub kind: String,
    /// Details.
    pub message: String,
}

/// One flight-log record of any channel, as the companion node produces them.
#[derive(Debug, Clone, PartialEq)]
pub enum Record {
    /// [`topics::VEHICLE`].
    Vehicle(VehicleRecord),
    /// [`topics::REFERENCE`].
    Reference(ReferenceRecord),
    /// [`topics::PLAN`].
    Plan(PlanRecord),
    /// [`topics::PLATFORM`].
    Platform(PlatformRecord),
    /// [`topics::MEASUREMENT`].
    Measurement(MeasurementRecord),
    /// [`topics::FSM`].
    Fsm(FsmRecord),
    /// [`topics::SETPOINT`].
    Setpoint(SetpointRecord),
    /// [`topics::EVENT`].
    Event(EventRecord),
    /// [`topics::LATENCY`].
    Latency(LatencyRecord),
}

impl Record {
    /// The record's topic.
    pub fn topic(&self) -> &'static str {
        match self {
            Record::Vehicle(_) => topics::VEHICLE,
            Record::Reference(_) => topics::REFERENCE,
            Record::Plan(_) => topics::PLAN,
            Record::Platform(_) => topics::PLATFORM,
            Record::Measurement(_) => topics::MEASUREMENT,
            Record::Fsm(_) => topics::FSM,
            Record::Setpoint(_) => topics::SETPOINT,
            Record::Event(_) => topics::EVENT,
            Record::Latency(_) => topics::LATENCY,
        }
    }
}

/// Serde default of a scale: 1.
fn one() -> f64 {
    1.0
}
