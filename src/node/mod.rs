//! The companion node: everything the app does between its links, as one pure block.
//!
//! [`CompanionNode`] owns the autopilot's state as read from its messages, the mission phases
//! (wait, OFFBOARD handshake, flight, End, hand-back), the flight core ([`Lander`]), the vehicle
//! pose history for the camera, and the intake of platform measurements (the ground vehicle's
//! GPS and the vision's bundle poses). It has no sockets and no clock: every input comes with the
//! shell's own monotonic time (`local_s`), and every output is data — the MAVLink messages to
//! send to the autopilot, in order, and the records for the flight log.
//!
//! Two shells drive the very same node:
//! - `dynland fly` (`crate::app::fly`): real links, the wall clock, the vision worker thread;
//!   the autopilot's time base is estimated from its message stamps ([`TimeBase::Estimated`]);
//! - the in-process campaign runner (`dynland-tools`): the simulator stepped in lockstep,
//!   in-memory queues; the shell's clock is the simulated autopilot's ([`TimeBase::Lockstep`]).
//!
//! Call pattern: [`CompanionNode::on_message`] for every message received,
//! [`CompanionNode::on_vision_frame`] for every processed camera frame,
//! [`CompanionNode::on_vision`] for every bundle measurement, and [`CompanionNode::tick`] at the
//! control rate (`control.rate_hz`); [`CompanionNode::stop`] on a signal or a time limit. Each
//! call appends to a [`NodeOutput`] that the shell drains (send the messages, write the records).

pub mod autopilot;
pub mod clock;
pub mod handshake;
pub mod link;
pub mod mission;
pub mod pins;
pub mod plausibility;
pub mod rates;
pub mod signing;
pub mod telemetry;

use crate::estimation::{MeasurementSource, PlatformEstimate, PlatformMeasurement, UpdateOutcome};
use crate::fsm::{FlightState, TransitionReason};
use crate::geo::{Geodetic, LocalFrame};
use crate::lander::{FrameView, Lander, LanderCommand, LanderError, LanderInput, FRAMES_CAPACITY};
use crate::log::records::{
    EventRecord, FsmRecord, MeasurementRecord, PlanRecord, PlatformRecord, Record, ReferenceRecord,
    SetpointRecord, VehicleRecord,
};
use crate::params::{ControllerVariant, Params};
use crate::planning::Objective;
use crate::vision::{
    PlatformPrior, PoseHistory, VehiclePose, VisionDemand, VisionOutcome, VisionStatus,
};
use autopilot::{origin_requests, AutopilotEvent, AutopilotState, LandDetector};
use clock::AutopilotClock;
use handshake::AckResult;
use link::{classify, Sender};
use mavlink::dialects::common::{self as c, MavMessage};
use mavlink::MavHeader;
use mission::{
    command_message, level_attitude_at_yaw, settle_attitude, DisarmEvidence, DownInput, Mission,
    MissionEnd, MissionPhase, MissionSetpoint,
};
use nalgebra::{UnitQuaternion, Vector3};
use plausibility::{GateStatus, GateVerdict, StateGate};
use rates::RateMonitor;
use serde::Serialize;

/// How the node maps the shell's clock to the autopilot's time base.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeBase {
    /// The shell's clock is the autopilot's (a lockstep simulation: the world time is the
    /// autopilot's boot time).
    Lockstep,
    /// Estimated from the autopilot's message stamps ([`AutopilotClock`]): a real link.
    Estimated,
}

/// How long the node waits and flies (shell seconds; `None`: no limit).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct NodeLimits {
    /// Give up when the flight has not started this long after the first tick (the autopilot
    /// never appeared, never got ready, or refused OFFBOARD): stop, nothing to hand back.
    pub wait_s: Option<f64>,
    /// Hand the vehicle back this long after the flight started (the handshake completed): the
    /// wait for the autopilot does not count.
    pub flight_s: Option<f64>,
}

/// Why the shell asks the node to stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StopRequest {
    /// SIGINT (Ctrl-C).
    Interrupt,
    /// SIGTERM.
    Terminate,
    /// A limit of the shell's own, in s.
    TimeLimit(f64),
}

impl std::fmt::Display for StopRequest {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StopRequest::Interrupt => write!(f, "SIGINT"),
            StopRequest::Terminate => write!(f, "SIGTERM"),
            StopRequest::TimeLimit(s) => write!(f, "time limit {s} s"),
        }
    }
}

/// An accepted replan of one tick, for traces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplanSummary {
    /// The plan's target position, NED, m.
    pub target_p_ned_m: Vector3<f64>,
    /// Lead time of the target prediction, s.
    pub lead_time_s: f64,
    /// Horizon, steps.
    pub steps: usize,
    /// The plan's objective.
    pub objective: Option<Objective>,
}

/// What one flight tick did (the flight core's view, for traces and tests).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickSummary {
    /// FSM state after the tick.
    pub state: FlightState,
    /// The reference tracked this tick, NED, m.
    pub reference_p_ned_m: Option<Vector3<f64>>,
    /// The platform estimate after this tick's fusion.
    pub platform: Option<PlatformEstimate>,
    /// Vision measurements fused this tick.
    pub vision_fused: usize,
    /// The replan of this tick, when one was accepted.
    pub replan: Option<ReplanSummary>,
    /// The vehicle position the tick flew on (telemetry propagated to the tick), NED, m.
    pub vehicle_p_ned_m: Option<Vector3<f64>>,
    /// The vehicle velocity the tick flew on (telemetry), NED, m/s.
    pub vehicle_v_ned_mps: Option<Vector3<f64>>,
    /// The deck height the tick flew on (tag-measured, in the autopilot's frame), m.
    pub deck_height_m: f64,
    /// The controller's internals this tick (none when it did not run).
    pub control: Option<crate::control::blsc::BlscOutput>,
}

/// What the node asks of its shell (appended by every call; the shell drains it).
#[derive(Debug, Default)]
pub struct NodeOutput {
    /// MAVLink messages for the autopilot, in order.
    pub messages: Vec<MavMessage>,
    /// Flight-log records with their autopilot time, s.
    pub records: Vec<(f64, Record)>,
    /// New vehicle poses (for a vision worker that keeps its own history).
    pub poses: Vec<VehiclePose>,
    /// The flight tick of the last [`CompanionNode::tick`], when it flew.
    pub tick: Option<TickSummary>,
}

impl NodeOutput {
    /// Empties every buffer (keeps their capacity).
    pub fn clear(&mut self) {
        self.messages.clear();
        self.records.clear();
        self.poses.clear();
        self.tick = None;
    }
}

/// The node's counters and the app's own view of the flight (its report).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct NodeStatus {
    /// Autopilot time the handshake completed (mission start), s.
    pub mission_start_s: Option<f64>,
    /// Exposure time of the first accepted tag detection, s.
    pub first_detection_s: Option<f64>,
    /// Autopilot time of the End transition, s.
    pub end_s: Option<f64>,
    /// The app's estimate of the distance to the touchdown point at End, m.
    pub est_touchdown_error_m: Option<f64>,
    /// The app's estimate of the relative speed at End, m/s.
    pub est_rel_speed_mps: Option<f64>,
    /// The wind table's online scale at the last setpoint (`None` with `wind.adapt.enable`
    /// off).
    pub wind_scale: Option<f64>,
    /// FSM transitions as text (`t s: from -> to: reason`).
    pub transitions: Vec<String>,
    /// Messages from system ids that are neither the autopilot nor the ground vehicle.
    pub foreign_messages: u64,
    /// Ground-vehicle GPS fixes taken in.
    pub gps_fixes: u64,
    /// Vision measurements taken in.
    pub vision_measurements: u64,
    /// Replans accepted.
    pub replans_accepted: u64,
    /// Replans that failed.
    pub replans_failed: u64,
    /// Attitude setpoints sent.
    pub setpoints: u64,
    /// Largest distance between the vehicle (telemetry) and the reference in Landing, m.
    pub max_tracking_error_m: f64,
    /// How the mission ended, once it has.
    #[serde(skip)]
    pub end: Option<MissionEnd>,
    /// What End's disarm rested on (PX4's land detector, or the tag at rest on the deck).
    pub disarm_evidence: Option<DisarmEvidence>,
    /// The deck height the tag poses measured in the local frame, m (None: not measured).
    pub deck_height_m: Option<f64>,
    /// The platform estimate of the last flight tick.
    #[serde(skip)]
    pub last_platform: Option<PlatformEstimate>,
    /// The plausible-state gate's counters (jumps not flown on, resets taken).
    pub state_gate: GateStatus,
}

/// The companion node (module docs).
pub struct CompanionNode {
    params: Params,
    time_base: TimeBase,
    clock: AutopilotClock,
    ap: AutopilotState,
    mission: Mission,
    lander: Lander,
    poses: PoseHistory,
    pending: Vec<PlatformMeasurement>,
    /// The camera frames processed since the last flight tick (their view verdicts).
    pending_frames: Vec<FrameView>,
    /// The last attitude commanded in flight (the settle attitude after End leans from it).
    last_attitude_cmd: Option<UnitQuaternion<f64>>,
    next_heartbeat_s: Option<f64>,
    limits: NodeLimits,
    /// PX4's MPC_THR_HOVER: requests sent, last request (shell s), and the answer taken.
    hover_requests: u32,
    hover_requested_s: Option<f64>,
    hover_from_autopilot: Option<f64>,
    /// Shell time of the first tick, s.
    first_tick_s: Option<f64>,
    /// Build log records (off in campaigns: nothing reads them).
    records: bool,
    status: NodeStatus,
    /// The telemetry rates asked for and watched.
    rates: RateMonitor,
    /// The newest tag measurement's height of the vehicle above the deck: (autopilot time of
    /// the exposure, height of the centre of mass, m).
    vision_height: Option<(f64, f64)>,
    /// The deck height measured from the tag was logged.
    deck_said: bool,
    /// The plausible-state gate on the autopilot's position and attitude.
    gate: StateGate,
}

/// PX4's hover thrust parameter.
pub const HOVER_PARAM: &str = "MPC_THR_HOVER";
/// Plausible range of [`HOVER_PARAM`] (PX4 allows 0.1-0.8).
pub const HOVER_PARAM_MIN: f64 = 0.1;
/// See [`HOVER_PARAM_MIN`].
pub const HOVER_PARAM_MAX: f64 = 0.8;
/// Requests for [`HOVER_PARAM`] before flying with the params file's value.
pub const HOVER_PARAM_ATTEMPTS: u32 = 5;

/// Autopilot time as MAVLink's wrapping `time_boot_ms`.
fn wrap_time_ms(t_s: f64) -> u32 {
    (t_s.max(0.0) * 1000.0) as u64 as u32
}

/// The local frame configured in the params (`app.origin_lat_lon_alt`), if any.
pub fn configured_frame(params: &Params) -> Option<LocalFrame> {
    let o = &params.app.origin_lat_lon_alt;
    (o.len() == 3).then(|| {
        LocalFrame::new(Geodetic {
            lat_deg: o[0],
            lon_deg: o[1],
            alt_m: o[2],
        })
    })
}

impl CompanionNode {
    /// A node for validated `params`, flying `variant`; `records`: build flight-log records.
    pub fn new(
        params: &Params,
        variant: ControllerVariant,
        time_base: TimeBase,
        records: bool,
    ) -> Result<Self, LanderError> {
        Ok(Self {
            lander: Lander::with_variant(params, variant)?,
            mission: Mission::new(params),
            time_base,
            clock: AutopilotClock::new(),
            ap: AutopilotState::with_smoothing(
                configured_frame(params),
                params.app.position_smoothing_s,
            ),
            poses: PoseHistory::new(params.vision.pose_history_len, params.vision.max_pose_gap_s),
            pending: Vec::with_capacity(64),
            pending_frames: Vec::with_capacity(FRAMES_CAPACITY),
            last_attitude_cmd: None,
            next_heartbeat_s: None,
            limits: NodeLimits::default(),
            hover_requests: 0,
            hover_requested_s: None,
            hover_from_autopilot: None,
            first_tick_s: None,
            records,
            status: NodeStatus::default(),
            rates: RateMonitor::new(&params.app),
            vision_height: None,
            deck_said: false,
            gate: StateGate::new(&params.app),
            params: params.clone(),
        })
    }

    /// Sets the wait and flight limits (none by default).
    pub fn set_limits(&mut self, limits: NodeLimits) {
        self.limits = limits;
    }

    /// Back to the state of [`CompanionNode::new`].
    pub fn reset(&mut self) {
        self.lander.reset();
        self.mission = Mission::new(&self.params);
        self.clock = AutopilotClock::new();
        self.ap = AutopilotState::with_smoothing(
            configured_frame(&self.params),
            self.params.app.position_smoothing_s,
        );
        self.poses.clear();
        self.pending.clear();
        self.pending_frames.clear();
        self.last_attitude_cmd = None;
        self.next_heartbeat_s = None;
        self.first_tick_s = None;
        self.hover_requests = 0;
        self.hover_requested_s = None;
        self.hover_from_autopilot = None;
        self.status = NodeStatus::default();
        self.rates.reset();
        self.vision_height = None;
        self.deck_said = false;
        self.gate.reset();
    }

    /// Autopilot time at shell time `local_s` (None before the first stamped message on an
    /// estimated time base).
    pub fn autopilot_time_s(&self, local_s: f64) -> Option<f64> {
        match self.time_base {
            TimeBase::Lockstep => Some(local_s),
            TimeBase::Estimated => self.clock.to_autopilot(local_s),
        }
    }

    /// Shell time of autopilot time `t_autopilot_s` (None before sync).
    pub fn local_time_s(&self, t_autopilot_s: f64) -> Option<f64> {
        match self.time_base {
            TimeBase::Lockstep => Some(t_autopilot_s),
            TimeBase::Estimated => self.clock.to_local(t_autopilot_s),
        }
    }

    /// The time-base model, t_autopilot = rate (t_local − offset): `(offset_s, rate)`, once
    /// known (for threads that stamp with the shell's clock, e.g. the camera's).
    pub fn clock_model(&self) -> Option<(f64, f64)> {
        match self.time_base {
            TimeBase::Lockstep => Some((0.0, 1.0)),
            TimeBase::Estimated => self.clock.offset_s().map(|o| (o, self.clock.rate())),
        }
    }

    /// Where the mission is.
    pub fn phase(&self) -> MissionPhase {
        self.mission.phase()
    }

    /// How much of each camera frame the mission needs searched now: everything until End;
    /// from the flight core's End on (it tracks the deck for `fsm.end_track_s` before the
    /// mission's End begins; End is final) only the crops where the tags can be (a fresh tag
    /// height is evidence of being down, a full-frame search from the deck rarely finds the
    /// whole tags); nothing once the vehicle is handed back or the mission is over. The shells
    /// pass it to the pipeline before each frame.
    pub fn vision_demand(&self) -> VisionDemand {
        self.mission
            .phase()
            .vision_demand_in(self.lander.fsm().state())
    }

    /// Whether the mission is over (the shell may exit).
    pub fn is_done(&self) -> bool {
        self.mission.phase() == MissionPhase::Done
    }

    /// The autopilot as the node knows it.
    pub fn autopilot(&self) -> &AutopilotState {
        &self.ap
    }

    /// The flight core.
    pub fn lander(&self) -> &Lander {
        &self.lander
    }

    /// The vehicle pose history (autopilot time), for a camera pipeline in the shell's thread.
    pub fn poses(&self) -> &PoseHistory {
        &self.poses
    }

    /// The platform estimate propagated to autopilot time `t_s` (the view gate's prior).
    pub fn platform_estimate_at(&self, t_s: f64) -> Option<PlatformEstimate> {
        self.lander.ekf().estimate_at(t_s)
    }

    /// The view gate's prior at autopilot time `t_s`: the platform estimate there, with the
    /// deck at its tag-measured height.
    pub fn platform_prior_at(&self, t_s: f64) -> Option<PlatformPrior> {
        self.platform_estimate_at(t_s).map(|e| {
            let deck = self.lander.deck();
            PlatformPrior::from_estimate(
                &e,
                deck.height_m(),
                deck.sigma_at(e.t_s),
                self.lander.ekf().status().t_last_vision_s,
            )
        })
    }

    /// Counters and the app's view of the flight.
    pub fn status(&self) -> &NodeStatus {
        &self.status
    }

    fn event(&mut self, t_s: f64, kind: &str, message: String, out: &mut NodeOutput) {
        // Events are always recorded: the shell prints them, whether or not it logs.
        out.records.push((
            t_s,
            Record::Event(EventRecord {
                kind: kind.to_string(),
                message,
            }),
        ));
    }

    fn ap_now(&self, local_s: f64) -> f64 {
        self.autopilot_time_s(local_s).unwrap_or(0.0)
    }

    /// One message received at shell time `local_s`.
    pub fn on_message(
        &mut self,
        local_s: f64,
        header: &MavHeader,
        msg: &MavMessage,
        out: &mut NodeOutput,
    ) {
        let a = &self.params.app;
        match classify(header, a.autopilot_sysid, a.ground_vehicle_sysid) {
            Sender::Foreign => self.status.foreign_messages += 1,
            Sender::Autopilot => self.on_autopilot(local_s, msg, out),
            Sender::GroundVehicle => self.on_ground_vehicle(local_s, msg),
        }
    }

    fn on_autopilot(&mut self, local_s: f64, msg: &MavMessage, out: &mut NodeOutput) {
        self.rates
            .on_message(local_s, mavlink::Message::message_id(msg));
        if let MavMessage::PARAM_VALUE(p) = msg {
            if p.param_id.to_str().is_ok_and(|id| id == HOVER_PARAM) {
                self.on_hover_param(local_s, f64::from(p.param_value), out);
            }
            return;
        }
        if !self.plausible(local_s, msg, out) {
            return;
        }
        let Some(ev) = self.ap.on_message(local_s, msg) else {
            return;
        };
        match ev {
            AutopilotEvent::LocalPosition { t_s, pose }
            | AutopilotEvent::Attitude { t_s, pose } => {
                if self.time_base == TimeBase::Estimated {
                    self.clock.observe(local_s, t_s);
                }
                if let Some(pose) = pose {
                    self.poses.push(pose);
                    out.poses.push(pose);
                }
                if self.records && matches!(ev, AutopilotEvent::LocalPosition { .. }) {
                    let v = self.ap.vehicle;
                    let q = v.q_ned_frd;
                    out.records.push((
                        t_s,
                        Record::Vehicle(VehicleRecord {
                            p_ned_m: v.p_ned_m.into(),
                            v_ned_mps: v.v_ned_mps.into(),
                            q_ned_frd_wxyz: [q.w, q.i, q.j, q.k],
                        }),
                    ));
                }
            }
            AutopilotEvent::Ack {
                command,
                result,
                handshake,
            } => {
                let now = self.ap_now(local_s);
                if self.records {
                    self.event(now, "command_ack", format!("{command:?}: {result:?}"), out);
                }
                if let (Some(cmd), AckResult::TemporarilyRejected, MissionPhase::Handshake) =
                    (handshake, result, self.mission.phase())
                {
                    let a = &self.params.app;
                    let text = format!(
                        "PX4 temporarily rejected {cmd:?} (not ready yet): retrying every {} s, \
                         up to {} attempts",
                        a.command_ack_timeout_s, a.command_max_attempts
                    );
                    self.event(now, "handshake", text, out);
                }
            }
            AutopilotEvent::Origin { from, origin } => {
                let now = self.ap_now(local_s);
                self.event(
                    now,
                    "origin",
                    format!(
                        "local origin from {from}: {:.7}, {:.7}, {:.2} m",
                        origin.lat_deg, origin.lon_deg, origin.alt_m
                    ),
                    out,
                );
            }
            AutopilotEvent::Heartbeat => {}
        }
        let now = self.ap_now(local_s);
        if let Some(end) = self.mission.on_autopilot_event(now, &ev, &self.ap) {
            self.status.end = Some(end);
        }
    }

    /// The plausible-state gate on a position or an attitude (other messages pass): whether to take
    /// it; logs the first rejection of a run and a reset taken.
    fn plausible(&mut self, local_s: f64, msg: &MavMessage, out: &mut NodeOutput) -> bool {
        let pre = self.before_flight();
        let (what, unit, verdict) = match msg {
            MavMessage::LOCAL_POSITION_NED(p) => (
                "LOCAL_POSITION_NED",
                "m",
                self.gate.check_position(&self.ap.vehicle, p, pre),
            ),
            MavMessage::ATTITUDE_QUATERNION(a) => (
                "ATTITUDE_QUATERNION",
                "rad",
                self.gate.check_attitude(&self.ap.vehicle, a),
            ),
            _ => return true,
        };
        let attitude = matches!(msg, MavMessage::ATTITUDE_QUATERNION(_));
        self.status.state_gate = self.gate.status();
        let now = self.ap_now(local_s);
        match verdict {
            GateVerdict::Accept => true,
            GateVerdict::Reanchor { jump } => {
                let text = format!(
                    "{what} jumped {jump:.2} {unit} and stayed there for {} s{}: taken as the \
                     autopilot's estimator reset",
                    self.params.app.state_gate_persist_s,
                    if pre { " before the flight" } else { "" }
                );
                self.event(now, "state_reset", text, out);
                true
            }
            GateVerdict::Reject {
                error,
                bound,
                first,
            } => {
                if first {
                    let text = format!(
                        "{what} jumped {error:.2} {unit} from the previous state (at most \
                         {bound:.2} {unit} plausible): not flown on{}",
                        if attitude {
                            "; if it persists it is taken as the estimator's reset"
                        } else if pre {
                            ""
                        } else {
                            "; if it persists the state goes stale and the app hands back"
                        }
                    );
                    self.event(now, "implausible_state", text, out);
                }
                false
            }
        }
    }

    fn on_ground_vehicle(&mut self, local_s: f64, msg: &MavMessage) {
        let MavMessage::GLOBAL_POSITION_INT(g) = msg else {
            return;
        };
        let (Some(frame), Some(t_arrival)) = (self.ap.frame, self.autopilot_time_s(local_s)) else {
            return;
        };
        self.status.gps_fixes += 1;
        self.pending
            .push(link::gps_measurement(g, &frame, t_arrival, &self.params));
    }

    /// PX4's MPC_THR_HOVER answered: taken for b̂ before the flight, when plausible.
    fn on_hover_param(&mut self, local_s: f64, value: f64, out: &mut NodeOutput) {
        if self.hover_from_autopilot.is_some()
            || !matches!(
                self.mission.phase(),
                MissionPhase::WaitAutopilot | MissionPhase::Handshake
            )
        {
            return;
        }
        let now = self.ap_now(local_s);
        let params_h = self.params.vehicle.hover_thrust_norm;
        if (HOVER_PARAM_MIN..=HOVER_PARAM_MAX).contains(&value) {
            self.hover_from_autopilot = Some(value);
            self.lander.set_hover_thrust(value);
            self.mission.set_hover_thrust(value);
            let text = format!(
                "hover thrust {value:.3} from PX4's {HOVER_PARAM} (params file: {params_h:.3}); \
                 the vertical estimate corrects it in flight"
            );
            self.event(now, "hover_thrust", text, out);
        } else {
            self.hover_requests = HOVER_PARAM_ATTEMPTS;
            let text = format!(
                "PX4's {HOVER_PARAM} = {value} is outside [{HOVER_PARAM_MIN}, {HOVER_PARAM_MAX}]: \
                 ignored, flying with the params file's {params_h:.3}"
            );
            self.event(now, "hover_thrust", text, out);
        }
    }

    /// Asks PX4 for MPC_THR_HOVER once a second before the flight, a few times.
    fn request_hover_param(&mut self, local_s: f64, out: &mut NodeOutput) {
        let waiting = matches!(
            self.mission.phase(),
            MissionPhase::WaitAutopilot | MissionPhase::Handshake
        );
        if self.hover_from_autopilot.is_some()
            || !waiting
            || self.ap.last_heartbeat_s.is_none()
            || self.hover_requests >= HOVER_PARAM_ATTEMPTS
            || self.hover_requested_s.is_some_and(|t| local_s - t < 1.0)
        {
            return;
        }
        self.hover_requests += 1;
        self.hover_requested_s = Some(local_s);
        out.messages
            .push(MavMessage::PARAM_REQUEST_READ(c::PARAM_REQUEST_READ_DATA {
                param_index: -1,
                target_system: self.params.app.autopilot_sysid,
                target_component: 1,
                param_id: HOVER_PARAM.into(),
            }));
        if self.hover_requests == HOVER_PARAM_ATTEMPTS {
            let now = self.ap_now(local_s);
            let text = format!(
                "last request for PX4's {HOVER_PARAM}; without an answer the params file's {:.3} \
                 is flown, corrected in flight by the vertical estimate",
                self.params.vehicle.hover_thrust_norm
            );
            self.event(now, "hover_thrust", text, out);
        }
    }

    /// A processed camera frame, whatever became of it (call it for every frame, before
    /// [`Self::on_vision`] with its measurement): the frames the view gate skipped as out of view
    /// do not count towards a lost detection.
    pub fn on_vision_frame(&mut self, status: &VisionStatus) {
        if self.pending_frames.len() == FRAMES_CAPACITY {
            self.pending_frames.remove(0);
        }
        self.pending_frames.push(FrameView {
            t_exposure_s: status.t_exposure_s,
            out_of_view: status.outcome == VisionOutcome::OutOfView,
        });
    }

    /// A bundle measurement from the camera pipeline (autopilot time inside).
    pub fn on_vision(&mut self, measurement: PlatformMeasurement) {
        self.status.vision_measurements += 1;
        if let (Some(p_d_m), Ok(pose)) = (measurement.p_d_m, self.poses.at(measurement.t_s)) {
            // The pipeline put the deck at the vehicle's pose plus the tag's relative position:
            // their difference is the tag-measured height, whatever the local frame's offset.
            let newer = self.vision_height.is_none_or(|(t, _)| measurement.t_s >= t);
            if newer {
                self.vision_height = Some((measurement.t_s, p_d_m - pose.p_ned_m.z));
            }
        }
        self.pending.push(measurement);
    }

    /// The shell asks the node to stop (signal or time limit) at shell time `local_s`: in flight
    /// the vehicle is handed back to the autopilot; before it, the mission just stops.
    pub fn stop(&mut self, local_s: f64, why: StopRequest, out: &mut NodeOutput) {
        let now = self.ap_now(local_s);
        if !matches!(why, StopRequest::TimeLimit(_)) {
            self.event(now, "signal", why.to_string(), out);
        }
        match (self.mission.phase(), why) {
            (MissionPhase::Flying | MissionPhase::Ending { .. }, _) => {
                self.hand_back(local_s, why.to_string(), out)
            }
            (MissionPhase::HandingBack { .. }, StopRequest::TimeLimit(_)) => {}
            _ => self.mission.stop(),
        }
    }

    /// The shell refuses to fly at shell time `local_s` (e.g. two addresses claim the
    /// autopilot): while the node still waits for the autopilot (before the handshake) the
    /// mission ends as a failed handshake with `reason`, logged as a `source_conflict` event;
    /// later this is a no-op (the shell drops the impostor's traffic instead). Returns whether
    /// the mission was ended.
    pub fn refuse_flight(&mut self, local_s: f64, reason: String, out: &mut NodeOutput) -> bool {
        if !self.before_handshake() {
            return false;
        }
        let now = self.ap_now(local_s);
        self.event(now, "source_conflict", reason.clone(), out);
        self.mission.stop();
        self.status.end = Some(MissionEnd::HandshakeFailed { reason });
        true
    }

    /// Whether the flight has not started (waiting for the autopilot or in the handshake).
    pub fn before_flight(&self) -> bool {
        matches!(
            self.mission.phase(),
            MissionPhase::WaitAutopilot | MissionPhase::Handshake
        )
    }

    /// Whether the node still waits for the autopilot (nothing sent to arm it yet).
    pub fn before_handshake(&self) -> bool {
        self.mission.phase() == MissionPhase::WaitAutopilot
    }

    fn hand_back(&mut self, local_s: f64, reason: String, out: &mut NodeOutput) {
        if let Some((kind, text)) = self.mission.hand_back(local_s, reason) {
            let now = self.ap_now(local_s);
            self.event(now, kind, text, out);
        }
    }

    fn attitude_setpoint(
        &mut self,
        now: f64,
        q: &UnitQuaternion<f64>,
        thrust_norm: f64,
    ) -> MavMessage {
        self.status.setpoints += 1;
        link::attitude_target(
            wrap_time_ms(now),
            self.params.app.autopilot_sysid,
            [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
            thrust_norm as f32,
        )
    }

    fn idle_setpoint(&mut self, now: f64) -> MavMessage {
        let q = level_attitude_at_yaw(&self.ap.vehicle.q_ned_frd);
        self.attitude_setpoint(now, &q, 0.0)
    }

    /// After End: the settle attitude (see [`settle_attitude`]) on the given thrust.
    fn settle_setpoint(&mut self, now: f64, thrust_norm: f64) -> MavMessage {
        let q = settle_attitude(
            &self.ap.vehicle.q_ned_frd,
            self.last_attitude_cmd.as_ref(),
            self.params.app.end_settle_max_tilt_rad,
        );
        self.attitude_setpoint(now, &q, thrust_norm)
    }

    /// One control tick at shell time `local_s`: requests, the mission's setpoint and command,
    /// the flight core when flying, our 1 Hz HEARTBEAT.
    pub fn tick(&mut self, local_s: f64, out: &mut NodeOutput) {
        out.tick = None;
        self.check_limits(local_s, out);
        let Some(now) = self.autopilot_time_s(local_s) else {
            self.heartbeat(local_s, out);
            return;
        };
        let ap_sysid = self.params.app.autopilot_sysid;
        let ready = self.ap.last_heartbeat_s.is_some();
        if self.ap.origin_request_due(local_s, ready) {
            out.messages.extend(origin_requests(ap_sysid));
        }
        self.request_hover_param(local_s, out);
        let rs = self.rates.update(local_s, ready);
        out.messages.extend(rs.requests);
        for text in rs.events {
            self.event(now, "rates", text, out);
        }
        if self.mission.phase() == MissionPhase::Handshake {
            // The platform estimate follows the ground vehicle's GPS before the flight.
            self.lander.observe_gps(now, &mut self.pending);
            self.record_outcomes(now, out);
        }
        let down = self.down_input(local_s, now);
        let step = self.mission.update(local_s, now, &self.ap, true, &down);
        for (kind, text) in step.events {
            self.event(now, kind, text, out);
        }
        match step.setpoint {
            MissionSetpoint::None => {}
            MissionSetpoint::Idle => {
                let sp = self.idle_setpoint(now);
                out.messages.push(sp);
            }
            MissionSetpoint::Level { thrust_norm } => {
                let sp = self.settle_setpoint(now, thrust_norm);
                out.messages.push(sp);
            }
            MissionSetpoint::Fly => self.fly_tick(local_s, now, out),
        }
        if let Some(cmd) = step.command {
            out.messages.push(command_message(ap_sysid, cmd));
        }
        if step.flight_started {
            self.status.mission_start_s = Some(now);
            // Keep only recent measurements for the first fusion.
            self.pending.retain(|m| now - m.t_s < 1.0);
        }
        if let Some(end) = step.end {
            self.status.end = Some(end);
        }
        self.status.disarm_evidence = self.mission.disarm_evidence();
        let deck = self.lander.deck();
        self.status.deck_height_m = deck.measured().then(|| deck.height_m());
        self.heartbeat(local_s, out);
    }

    /// PX4's land detector at shell time `local_s` (unknown when stale).
    fn land_detector(&self, local_s: f64) -> LandDetector {
        self.ap
            .land_detector(local_s, self.params.app.land_state_max_age_s)
    }

    /// What End may disarm on at shell time `local_s` (autopilot time `now`).
    fn down_input(&self, local_s: f64, now: f64) -> DownInput {
        let max_age = self.params.app.end_vision_max_age_s;
        DownInput {
            land_detector: self.land_detector(local_s),
            vision_height_above_deck_m: self
                .vision_height
                .filter(|(t, _)| now - t <= max_age)
                .map(|(_, h)| h),
            v_down_mps: self.ap.vehicle.v_ned_mps.z,
        }
    }

    /// The wait and flight limits ([`NodeLimits`]).
    fn check_limits(&mut self, local_s: f64, out: &mut NodeOutput) {
        let first = *self.first_tick_s.get_or_insert(local_s);
        let now = self.ap_now(local_s);
        match self.mission.phase() {
            MissionPhase::WaitAutopilot | MissionPhase::Handshake => {
                if let Some(w) = self.limits.wait_s.filter(|w| local_s - first > *w) {
                    let text = format!("no flight within the wait limit of {w} s: stopping");
                    self.event(now, "wait_limit", text, out);
                    self.mission.stop();
                }
            }
            MissionPhase::Flying | MissionPhase::Ending { .. } => {
                let flown = self.mission.flight_start_s().map(|t0| local_s - t0);
                if let (Some(l), Some(f)) = (self.limits.flight_s, flown) {
                    if f > l {
                        self.hand_back(local_s, format!("time limit {l} s of flight"), out);
                    }
                }
            }
            _ => {}
        }
    }

    /// Our HEARTBEAT once a second (shell time), from the first tick on.
    fn heartbeat(&mut self, local_s: f64, out: &mut NodeOutput) {
        let due = self.next_heartbeat_s.is_none_or(|t| local_s + 1e-9 >= t);
        if due {
            self.next_heartbeat_s = Some(self.next_heartbeat_s.map_or(local_s, |t| t) + 1.0);
            out.messages.push(link::heartbeat());
        }
    }

    /// Logs once the deck height the tag measured, against the params file's.
    fn say_deck(&mut self, now: f64, out: &mut NodeOutput) {
        let d = self.lander.deck().status();
        if self.deck_said || d.measurements < 10 {
            return;
        }
        self.deck_said = true;
        let text = format!(
            "deck height {:.3} +- {:.3} m in the autopilot's frame from {} tag poses (params \
             file: {:.3} m, offset {:+.3} m)",
            d.height_m,
            d.sigma_m,
            d.measurements,
            self.params.platform.deck_height_m,
            d.offset_from_params_m
        );
        self.event(now, "deck", text, out);
    }

    /// Records the core's measurement outcomes of the last fusion.
    fn record_outcomes(&mut self, now: f64, out: &mut NodeOutput) {
        if !self.records {
            return;
        }
        for (m, o) in self.lander.last_outcomes() {
            let (outcome, nis) = match *o {
                UpdateOutcome::Accepted { nis } => ("accepted", Some(nis)),
                UpdateOutcome::Manoeuvre { nis } => ("manoeuvre", Some(nis)),
                UpdateOutcome::Rejected { nis, .. } => ("rejected", Some(nis)),
                UpdateOutcome::Reinitialized { nis } => ("reinitialized", Some(nis)),
                UpdateOutcome::Initialized => ("initialized", None),
                UpdateOutcome::TooOld => ("too_old", None),
                UpdateOutcome::Ignored => ("ignored", None),
                UpdateOutcome::Held => ("held", None),
            };
            out.records.push((
                now,
                Record::Measurement(MeasurementRecord {
                    source: match m.source {
                        MeasurementSource::Gps => "gps".into(),
                        MeasurementSource::Vision => "vision".into(),
                    },
                    t_valid_s: m.t_s,
                    p_ne_m: m.p_ne_m.into(),
                    heading_rad: m.heading_rad,
                    outcome: outcome.into(),
                    nis,
                }),
            ));
        }
    }

    fn fly_tick(&mut self, local_s: f64, now: f64, out: &mut NodeOutput) {
        let vehicle = self.ap.vehicle.state_at(now);
        let autopilot_landed = self.land_detector(local_s) == LandDetector::OnGround;
        let measurements = std::mem::take(&mut self.pending);
        let frames = std::mem::take(&mut self.pending_frames);
        let o = self.lander.update(
            now,
            &LanderInput {
                vehicle,
                measurements: &measurements,
                autopilot_landed,
                frames: &frames,
            },
        );
        self.pending = measurements;
        self.pending.clear();
        self.pending_frames = frames;
        self.pending_frames.clear();
        self.record_outcomes(now, out);
        self.say_deck(now, out);
        let vision_fused = self
            .lander
            .last_outcomes()
            .iter()
            .filter(|(m, u)| {
                m.source == MeasurementSource::Vision
                    && matches!(
                        u,
                        UpdateOutcome::Accepted { .. }
                            | UpdateOutcome::Manoeuvre { .. }
                            | UpdateOutcome::Initialized
                            | UpdateOutcome::Reinitialized { .. }
                    )
            })
            .count();
        let st = self.lander.planner_status();
        let replan = o.replan.filter(|r| r.accepted).map(|r| ReplanSummary {
            target_p_ned_m: r.target.p_ned_m,
            lead_time_s: st.lead_time_s,
            steps: st.steps,
            objective: st.objective,
        });
        out.tick = Some(TickSummary {
            state: o.state,
            reference_p_ned_m: o.reference.map(|r| r.p_ned_m),
            platform: o.platform,
            vision_fused,
            replan,
            vehicle_p_ned_m: vehicle.map(|v| v.p_ned_m),
            vehicle_v_ned_mps: vehicle.map(|v| v.v_ned_mps),
            deck_height_m: self.lander.deck().height_m(),
            control: o.control,
        });
        if o.platform.is_some() {
            self.status.last_platform = o.platform;
        }
        self.status.first_detection_s = self.lander.first_detection_s();
        if let Some(tr) = o.transition {
            let text = format!("{:.3} s: {} -> {}: {}", tr.t_s, tr.from, tr.to, tr.reason);
            self.status.transitions.push(text);
            out.records.push((
                now,
                Record::Fsm(FsmRecord {
                    from: tr.from.to_string(),
                    to: tr.to.to_string(),
                    reason: tr.reason.to_string(),
                }),
            ));
            if tr.to == FlightState::End {
                self.status.end_s = Some(now);
                match tr.reason {
                    TransitionReason::Touchdown {
                        distance_m,
                        rel_speed_mps,
                        ..
                    } => {
                        self.status.est_touchdown_error_m = Some(distance_m);
                        self.status.est_rel_speed_mps = Some(rel_speed_mps);
                    }
                    TransitionReason::AutopilotLanded { distance_m }
                    | TransitionReason::DeckContact { distance_m, .. } => {
                        self.status.est_touchdown_error_m = Some(distance_m);
                    }
                    _ => {}
                }
            }
        }
        if let Some(r) = o.replan {
            if r.accepted {
                self.status.replans_accepted += 1;
            } else {
                self.status.replans_failed += 1;
            }
            if self.records {
                let st = self.lander.planner_status();
                let path: Vec<[f64; 3]> = self
                    .lander
                    .planner()
                    .trajectory()
                    .map(|t| t.knots().iter().map(|k| k.p_ned_m.into()).collect())
                    .unwrap_or_default();
                out.records.push((
                    now,
                    Record::Plan(PlanRecord {
                        mode: format!("{:?}", r.mode),
                        accepted: r.accepted,
                        objective: format!("{:?}", st.objective),
                        steps: st.steps,
                        dt_s: self.params.planner.dt_s,
                        qp_solves: st.qp_solves,
                        iterations: st.iterations,
                        // The node has no clock: the shell fills in its tick's duration.
                        solve_time_us: f64::NAN,
                        failure: st.last_failure.as_ref().map(|f| f.to_string()),
                        target_p_ned_m: r.target.p_ned_m.into(),
                        target_v_ned_mps: r.target.v_ned_mps.into(),
                        path_ned_m: path,
                    }),
                ));
            }
        }
        if let (Some(r), true) = (o.reference, self.ap.vehicle.has_position()) {
            if o.state == FlightState::Landing {
                let e = (r.p_ned_m - self.ap.vehicle.p_ned_m).norm();
                if e.is_finite() && e > self.status.max_tracking_error_m {
                    self.status.max_tracking_error_m = e;
                }
            }
        }
        if self.records {
            if let Some(e) = o.platform {
                let cov = e.cov;
                out.records.push((
                    now,
                    Record::Platform(PlatformRecord {
                        p_ne_m: e.state.p_ne_m.into(),
                        speed_mps: e.state.speed_mps,
                        heading_rad: e.state.heading_rad,
                        yaw_rate_radps: e.state.yaw_rate_radps,
                        cov_p_m2: [cov[(0, 0)], cov[(0, 1)], cov[(1, 1)]],
                        var_heading_rad2: cov[(3, 3)],
                        v_ne_mps: e.state.v_ne_mps().into(),
                    }),
                ));
            }
            if let Some(r) = o.reference {
                out.records.push((
                    now,
                    Record::Reference(ReferenceRecord {
                        p_ned_m: r.p_ned_m.into(),
                        v_ned_mps: r.v_ned_mps.into(),
                        a_ned_mps2: r.a_ned_mps2.into(),
                    }),
                ));
            }
        }
        match o.command {
            LanderCommand::Idle => {
                let sp = self.idle_setpoint(now);
                out.messages.push(sp);
            }
            LanderCommand::Setpoint(sp) => {
                let blsc = self.lander.blsc();
                if blsc.wind_adapt_enabled() {
                    self.status.wind_scale = Some(blsc.status().wind_adapt.scale);
                }
                let q = sp.q_ned_frd;
                self.last_attitude_cmd = Some(q);
                let msg = self.attitude_setpoint(now, &q, sp.thrust_norm);
                out.messages.push(msg);
                if let (true, Some(ctl)) = (self.records, o.control) {
                    out.records.push((
                        now,
                        Record::Setpoint(SetpointRecord {
                            state: o.state.to_string(),
                            q_ned_frd_wxyz: [q.w, q.i, q.j, q.k],
                            thrust_norm: sp.thrust_norm,
                            a_cmd_ned_mps2: ctl.a_cmd_ned_mps2.into(),
                            s_ned_mps: ctl.s_ned_mps.into(),
                            k_ned_mps2: ctl.k_ned_mps2.into(),
                            f_hat_ned_mps2: ctl.f_hat_ned_mps2.into(),
                            wind_ned_mps: ctl.wind.v_w_ned_mps.into(),
                            wind_sigma_mps: ctl.wind.sigma_mps,
                            wind_scale: self.lander.blsc().status().wind_adapt.scale,
                        }),
                    ));
                }
            }
            LanderCommand::MotorsOff => {
                self.event(now, "end", "touchdown: cutting the motors".into(), out);
                self.mission.end_flight(local_s);
                let hover = self.lander.hover_thrust_est_norm();
                self.mission.set_hover_thrust(hover);
                let thrust = self.params.app.end_settle_thrust_ratio * hover;
                let sp = self.settle_setpoint(now, thrust);
                out.messages.push(sp);
            }
            LanderCommand::HandBack => {
                let reason = o
                    .transition
                    .map(|t| t.reason.to_string())
                    .or_else(|| self.status.transitions.last().cloned())
                    .unwrap_or_else(|| "failsafe".into());
                self.hand_back(local_s, reason, out);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{self as c, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA};

    fn node(time_base: TimeBase) -> CompanionNode {
        let p = Params::defaults().expect("defaults");
        CompanionNode::new(&p, ControllerVariant::Turbulent, time_base, true).expect("node")
    }

    fn from(system_id: u32) -> MavHeader {
        MavHeader {
            system_id,
            component_id: 1,
            sequence: 0,
        }
    }

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: c::MavType::MAV_TYPE_QUADROTOR,
            autopilot: c::MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: c::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: c::MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    fn position(time_boot_ms: u32) -> MavMessage {
        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms,
            ..Default::default()
        })
    }

    fn setpoints(out: &NodeOutput) -> usize {
        out.messages
            .iter()
            .filter(|m| matches!(m, MavMessage::SET_ATTITUDE_TARGET(_)))
            .count()
    }

    #[test]
    fn given_a_foreign_sender_when_its_messages_arrive_then_they_are_counted_and_ignored() {
        let mut n = node(TimeBase::Lockstep);
        let mut out = NodeOutput::default();
        n.on_message(0.1, &from(42), &heartbeat(), &mut out);
        n.on_message(0.1, &from(42), &position(100), &mut out);
        assert_eq!(n.status().foreign_messages, 2);
        assert!(n.autopilot().last_heartbeat_s.is_none());
        assert!(!n.autopilot().vehicle.has_position());
        assert!(n.poses().is_empty());
    }

    #[test]
    fn given_an_estimated_clock_when_nothing_stamped_arrived_then_only_our_heartbeat_is_sent() {
        // Given a real link's node that has heard nothing
        let mut n = node(TimeBase::Estimated);
        let mut out = NodeOutput::default();
        n.tick(0.0, &mut out);
        // Then it sends its HEARTBEAT and no setpoint (it has no autopilot time to stamp one)
        assert_eq!(out.messages.len(), 1);
        assert!(matches!(out.messages[0], MavMessage::HEARTBEAT(_)));
        assert_eq!(n.autopilot_time_s(0.0), None);
        // When the autopilot's position stamped 100 s arrives at local 1 s
        n.on_message(1.0, &from(1), &position(100_000), &mut out);
        // Then the autopilot's time base is known: local 2 s is autopilot 101 s
        let t = n.autopilot_time_s(2.0).expect("synced");
        assert!((t - 101.0).abs() < 1e-9, "{t}");
        assert!((n.local_time_s(101.0).expect("synced") - 2.0).abs() < 1e-9);
    }

    #[test]
    fn given_an_autopilot_when_ticking_then_idle_setpoints_stream_and_the_heartbeat_is_1_hz() {
        // Given an autopilot heard with a position (lockstep clock)
        let mut n = node(TimeBase::Lockstep);
        let mut out = NodeOutput::default();
        n.on_message(0.0, &from(1), &heartbeat(), &mut out);
        n.on_message(0.0, &from(1), &position(0), &mut out);
        // When ticking at 100 Hz for 2.5 s
        let (mut heartbeats, mut streamed) = (0, 0);
        for k in 0..250 {
            out.clear();
            n.tick(f64::from(k) * 0.01, &mut out);
            heartbeats += out
                .messages
                .iter()
                .filter(|m| matches!(m, MavMessage::HEARTBEAT(_)))
                .count();
            streamed += setpoints(&out);
        }
        // Then the handshake streams one setpoint per tick from the first on, and our
        // HEARTBEAT goes out at t = 0, 1 and 2 s
        assert_eq!(n.phase(), MissionPhase::Handshake);
        assert_eq!(n.vision_demand(), VisionDemand::Full, "before the flight");
        assert!(streamed >= 248, "{streamed}");
        assert_eq!(heartbeats, 3);
        assert_eq!(n.status().setpoints, streamed as u64);
    }

    #[test]
    fn given_no_flight_when_interrupted_then_it_stops_and_says_why() {
        let mut n = node(TimeBase::Lockstep);
        let mut out = NodeOutput::default();
        assert_eq!(n.vision_demand(), VisionDemand::Full, "waiting");
        n.stop(0.5, StopRequest::Interrupt, &mut out);
        assert!(n.is_done());
        assert_eq!(n.vision_demand(), VisionDemand::Off, "done: no search");
        assert!(out.records.iter().any(
            |(_, r)| matches!(r, Record::Event(e) if e.kind == "signal" && e.message == "SIGINT")
        ));
        // A done node asks for nothing more (its HEARTBEAT aside).
        out.clear();
        n.tick(0.6, &mut out);
        assert_eq!(setpoints(&out), 0);
    }

    #[test]
    fn given_limits_then_the_wait_stops_and_the_flight_time_counts_from_the_handshake() {
        // Given a wait limit of 2 s and nobody answering
        let mut n = node(TimeBase::Lockstep);
        n.set_limits(NodeLimits {
            wait_s: Some(2.0),
            flight_s: Some(5.0),
        });
        let mut out = NodeOutput::default();
        for k in 0..=150 {
            n.tick(f64::from(k) * 0.02, &mut out);
        }
        // Then it has stopped after 2 s, saying so
        assert!(n.is_done());
        assert!(out
            .records
            .iter()
            .any(|(_, r)| matches!(r, Record::Event(e) if e.kind == "wait_limit")));
    }

    #[test]
    fn given_an_attitude_flip_then_the_node_keeps_its_attitude_and_says_why() {
        // Given the autopilot's attitude level
        let mut n = node(TimeBase::Lockstep);
        let mut out = NodeOutput::default();
        let at = |t_ms, yaw_deg: f64| {
            let q = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_deg.to_radians());
            MavMessage::ATTITUDE_QUATERNION(c::ATTITUDE_QUATERNION_DATA {
                time_boot_ms: t_ms,
                q1: q.w as f32,
                q2: q.i as f32,
                q3: q.j as f32,
                q4: q.k as f32,
                ..Default::default()
            })
        };
        n.on_message(0.0, &from(1), &at(1000, 0.0), &mut out);
        // When the next one, 10 ms later, says it turned 120 deg
        n.on_message(0.01, &from(1), &at(1010, 120.0), &mut out);
        // Then the node's attitude is the level one, the jump is counted and logged
        assert!(n.autopilot().vehicle.q_ned_frd.angle() < 1e-6);
        assert_eq!(n.status().state_gate.rejected_attitudes, 1);
        assert!(out.records.iter().any(|(_, r)| matches!(r,
            Record::Event(e) if e.kind == "implausible_state" && e.message.contains("ATTITUDE_QUATERNION"))));
        // And a turn within the rate bound is taken
        n.on_message(0.02, &from(1), &at(1020, 5.0), &mut out);
        assert!((n.autopilot().vehicle.q_ned_frd.angle() - 5f64.to_radians()).abs() < 1e-4);
    }

    #[test]
    fn given_a_position_jump_then_the_node_keeps_its_state_and_says_why() {
        // Given the autopilot's position at 1 m up
        let mut n = node(TimeBase::Lockstep);
        let mut out = NodeOutput::default();
        let at = |t_ms, z| {
            MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: t_ms,
                z,
                ..Default::default()
            })
        };
        n.on_message(0.0, &from(1), &at(1000, -1.0), &mut out);
        // When the next one, 20 ms later, says 3 m higher
        n.on_message(0.02, &from(1), &at(1020, -4.0), &mut out);
        // Then the node's vehicle is where it was, the jump is counted and logged once
        assert_eq!(n.autopilot().vehicle.p_ned_m.z, -1.0);
        assert_eq!(n.status().state_gate.rejected_positions, 1);
        let said = |out: &NodeOutput| {
            out.records
                .iter()
                .filter(|(_, r)| matches!(r, Record::Event(e) if e.kind == "implausible_state"))
                .count()
        };
        assert_eq!(said(&out), 1);
        n.on_message(0.04, &from(1), &at(1040, -4.0), &mut out);
        assert_eq!(said(&out), 1, "a run of rejections is logged once");
        // And the real stream goes on being taken
        n.on_message(0.06, &from(1), &at(1060, -1.0), &mut out);
        assert_eq!(n.autopilot().vehicle.t_pos_s, 1.06);
    }

    #[test]
    fn given_a_refusal_before_the_handshake_then_the_mission_ends_with_the_reason_and_not_later() {
        let mut n = node(TimeBase::Lockstep);
        let mut out = NodeOutput::default();
        assert!(n.before_handshake());
        assert!(n.refuse_flight(0.1, "two addresses claim the autopilot".into(), &mut out));
        assert!(n.is_done());
        assert_eq!(
            n.status().end,
            Some(MissionEnd::HandshakeFailed {
                reason: "two addresses claim the autopilot".into()
            })
        );
        assert!(out
            .records
            .iter()
            .any(|(_, r)| matches!(r, Record::Event(e) if e.kind == "source_conflict")));
        // A done node refuses nothing more.
        assert!(!n.refuse_flight(0.2, "again".into(), &mut out));
    }
}
