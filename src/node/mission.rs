//! The mission around the flight core, one block for the networked shell (`fly`) and the
//! lockstep campaign runner: wait for the autopilot, the OFFBOARD handshake, the flight, End
//! (level out on reduced thrust, idle, disarm on evidence of being down) and the hand-back to the autopilot (AUTO.LOITER
//! or AUTO.LAND) when the app cannot go on. Pure: the shell passes its own monotonic time, the
//! autopilot time (for the handshake) and the [`AutopilotState`]; each [`Mission::update`] says
//! which setpoint to stream, which command to send, what to log and how the mission ended.

use super::autopilot::{AutopilotEvent, AutopilotState, LandDetector};
use super::handshake::{
    px4_modes, AckResult, HandshakeCommand, HandshakePhase, OffboardHandshake, PX4_AUTO_SUB_LAND,
    PX4_AUTO_SUB_LOITER, PX4_MAIN_MODE_AUTO, PX4_MAIN_MODE_OFFBOARD,
};
use super::link;
use crate::fsm::FlightState;
use crate::params::{AppParams, FailsafeAction, Params};
use crate::vision::VisionDemand;
use mavlink::dialects::common::{self as c, MavMessage};
use nalgebra::{UnitQuaternion, Vector3};

/// Where the mission is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MissionPhase {
    /// No autopilot position or heartbeat yet.
    WaitAutopilot,
    /// Streaming idle setpoints, selecting OFFBOARD and arming.
    Handshake,
    /// The flight core flies.
    Flying,
    /// End: the motors are being cut since shell time `cut_s`.
    Ending {
        /// Shell time of the cut, s.
        cut_s: f64,
    },
    /// Asking the autopilot to take over.
    HandingBack {
        /// AUTO mode requests sent.
        attempts: u32,
        /// Shell time of the last request, s.
        last_s: f64,
    },
    /// Finished.
    Done,
}

impl MissionPhase {
    /// How much of a camera frame this phase needs searched: everything until End, only the
    /// crops where the tags can be in End, nothing once handed back or done
    /// (`CompanionNode::vision_demand`).
    pub fn vision_demand(self) -> VisionDemand {
        match self {
            MissionPhase::WaitAutopilot | MissionPhase::Handshake | MissionPhase::Flying => {
                VisionDemand::Full
            }
            MissionPhase::Ending { .. } => VisionDemand::Crops,
            MissionPhase::HandingBack { .. } | MissionPhase::Done => VisionDemand::Off,
        }
    }

    /// [`Self::vision_demand`] with the flight core in `state`: the core's End (final; it
    /// tracks the deck for `fsm.end_track_s` while the mission is still Flying) needs the
    /// crops where the tags can be, never the full frame, as the mission's End.
    pub fn vision_demand_in(self, state: FlightState) -> VisionDemand {
        match self.vision_demand() {
            VisionDemand::Full if state == FlightState::End => VisionDemand::Crops,
            d => d,
        }
    }
}

/// What End's disarm rested on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DisarmEvidence {
    /// PX4's fresh land detector said on the ground (a plain disarm).
    LandDetector,
    /// The tag put the vehicle at rest on the deck on idle thrust (a forced disarm).
    VisionAtRest,
}

/// What End's disarm may rest on, from the node each tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DownInput {
    /// PX4's land detector (fresh, else unknown).
    pub land_detector: LandDetector,
    /// The vehicle's height above the deck from the newest tag measurement (centre of mass, m),
    /// when that is at most `app.end_vision_max_age_s` old.
    pub vision_height_above_deck_m: Option<f64>,
    /// The vehicle's vertical speed (telemetry, down positive), m/s.
    pub v_down_mps: f64,
}

impl DownInput {
    /// No evidence at all (before the flight, in tests).
    pub const NONE: DownInput = DownInput {
        land_detector: LandDetector::Unknown,
        vision_height_above_deck_m: None,
        v_down_mps: 0.0,
    };
}

/// The setpoint to stream this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MissionSetpoint {
    /// None.
    None,
    /// Level at the current yaw, zero thrust.
    Idle,
    /// Level at the current yaw with this thrust.
    Level {
        /// Normalised thrust.
        thrust_norm: f64,
    },
    /// The flight core's (the shell runs its flight tick).
    Fly,
}

/// A command for the autopilot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MissionCommand {
    /// An OFFBOARD handshake step.
    Handshake(HandshakeCommand),
    /// Disarm (forced only on the tag's evidence of rest on the deck, which PX4's land
    /// detector may never confirm on a moving deck).
    Disarm {
        /// Force (param2 = 21196).
        force: bool,
    },
    /// Select PX4's AUTO mode with this sub mode.
    SetAuto {
        /// PX4 AUTO sub mode (loiter or land).
        sub_mode: u8,
    },
}

/// The MAVLink message of a [`MissionCommand`] for the autopilot `ap_sysid`.
pub fn command_message(ap_sysid: u8, cmd: MissionCommand) -> MavMessage {
    match cmd {
        MissionCommand::Handshake(HandshakeCommand::SetOffboard) => {
            link::set_px4_mode(ap_sysid, super::handshake::PX4_MAIN_MODE_OFFBOARD, 0, 0)
        }
        MissionCommand::Handshake(HandshakeCommand::Arm) => {
            link::arm_disarm(ap_sysid, true, false, 0)
        }
        MissionCommand::Disarm { force } => link::arm_disarm(ap_sysid, false, force, 0),
        MissionCommand::SetAuto { sub_mode } => {
            link::set_px4_mode(ap_sysid, PX4_MAIN_MODE_AUTO, sub_mode, 0)
        }
    }
}

/// How the mission ended.
#[derive(Debug, Clone, PartialEq)]
pub enum MissionEnd {
    /// Landed and disarmed.
    Landed,
    /// OFFBOARD or arming was refused.
    HandshakeFailed {
        /// What was refused, after how many attempts, with the last answer.
        reason: String,
    },
    /// The autopilot has (or was asked to take) the vehicle.
    HandedBack {
        /// Why.
        reason: String,
    },
    /// The pilot or PX4 took the vehicle: a mode change or a disarm the app did not ask for.
    /// The app stops streaming and never asks for OFFBOARD again.
    TakenOver {
        /// What the autopilot did (the mode it went to, or the disarm).
        reason: String,
    },
}

impl MissionEnd {
    /// Its name in reports: `landed`, `handshake_failed`, `handed_back`, `taken_over`.
    pub fn kind(&self) -> &'static str {
        match self {
            MissionEnd::Landed => "landed",
            MissionEnd::HandshakeFailed { .. } => "handshake_failed",
            MissionEnd::HandedBack { .. } => "handed_back",
            MissionEnd::TakenOver { .. } => "taken_over",
        }
    }

    /// Why, when it did not land.
    pub fn reason(&self) -> Option<&str> {
        match self {
            MissionEnd::Landed => None,
            MissionEnd::HandshakeFailed { reason }
            | MissionEnd::HandedBack { reason }
            | MissionEnd::TakenOver { reason } => Some(reason),
        }
    }
}

/// What one [`Mission::update`] asks of the shell.
#[derive(Debug, Clone, PartialEq)]
pub struct MissionStep {
    /// The setpoint to stream.
    pub setpoint: MissionSetpoint,
    /// A command to send after the setpoint.
    pub command: Option<MissionCommand>,
    /// Events for the log: (kind, text).
    pub events: Vec<(&'static str, String)>,
    /// The handshake completed this tick: the flight starts.
    pub flight_started: bool,
    /// The mission ended this tick.
    pub end: Option<MissionEnd>,
}

impl MissionStep {
    fn new(setpoint: MissionSetpoint) -> Self {
        Self {
            setpoint,
            command: None,
            events: Vec::new(),
            flight_started: false,
            end: None,
        }
    }
}

/// The mission block (see the module documentation).
#[derive(Debug, Clone)]
pub struct Mission {
    app: AppParams,
    hover_thrust_norm: f64,
    handshake: OffboardHandshake,
    phase: MissionPhase,
    hand_back_reason: Option<String>,
    /// The "not ready yet" line was logged.
    waiting_said: bool,
    /// Shell time the flight started (the handshake completed), s.
    flight_start_s: Option<f64>,
    /// The AUTO sub mode of the hand-back when it is not `app.failsafe_action`'s (End without
    /// evidence of being down: AUTO.LAND).
    hand_back_sub: Option<u8>,
    /// End: since when the vision evidence of being at rest on the deck holds (shell s).
    rest_since_s: Option<f64>,
    /// End: shell time of the last disarm request, s.
    disarm_sent_s: Option<f64>,
    /// End: the evidence of the last disarm request.
    disarm_evidence: Option<DisarmEvidence>,
}

impl Mission {
    /// Waiting for the autopilot.
    pub fn new(params: &Params) -> Self {
        let a = &params.app;
        Self {
            app: a.clone(),
            hover_thrust_norm: params.vehicle.hover_thrust_norm,
            handshake: OffboardHandshake::new(
                a.offboard_prestream_s,
                a.command_ack_timeout_s,
                a.command_max_attempts,
            ),
            phase: MissionPhase::WaitAutopilot,
            hand_back_reason: None,
            waiting_said: false,
            flight_start_s: None,
            hand_back_sub: None,
            rest_since_s: None,
            disarm_sent_s: None,
            disarm_evidence: None,
        }
    }

    /// Where the mission is.
    pub fn phase(&self) -> MissionPhase {
        self.phase
    }

    /// The hover thrust End's settle thrust is a fraction of (PX4's, or the in-flight estimate).
    pub fn set_hover_thrust(&mut self, hover_thrust_norm: f64) {
        self.hover_thrust_norm = hover_thrust_norm;
    }

    /// What End's (last) disarm request rested on.
    pub fn disarm_evidence(&self) -> Option<DisarmEvidence> {
        self.disarm_evidence
    }

    /// Shell time the flight started (the handshake completed), s.
    pub fn flight_start_s(&self) -> Option<f64> {
        self.flight_start_s
    }

    /// Feeds an autopilot event (`ap_now_s`: autopilot time) to the handshake; a disarm
    /// accepted during End ends the mission as landed (returned).
    pub fn on_autopilot_event(
        &mut self,
        ap_now_s: f64,
        ev: &AutopilotEvent,
        ap: &AutopilotState,
    ) -> Option<MissionEnd> {
        match *ev {
            AutopilotEvent::Heartbeat => {
                self.handshake.on_heartbeat(ap.armed, ap.custom_mode);
                None
            }
            AutopilotEvent::Ack {
                command,
                result,
                handshake,
            } => {
                if let (Some(cmd), MissionPhase::Handshake) = (handshake, self.phase) {
                    self.handshake.on_ack(ap_now_s, cmd, result);
                }
                let disarmed = command == c::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
                    && result == AckResult::Accepted
                    && matches!(self.phase, MissionPhase::Ending { .. });
                disarmed.then(|| {
                    self.phase = MissionPhase::Done;
                    MissionEnd::Landed
                })
            }
            _ => None,
        }
    }

    /// The flight core said End at shell time `t_s`: cut the motors.
    pub fn end_flight(&mut self, t_s: f64) {
        if self.phase == MissionPhase::Flying {
            self.phase = MissionPhase::Ending { cut_s: t_s };
        }
    }

    /// Starts handing the vehicle back to the autopilot (failsafe, time limit, signal); the
    /// event to log, or `None` when already handing back or done.
    pub fn hand_back(&mut self, t_s: f64, reason: String) -> Option<(&'static str, String)> {
        if matches!(
            self.phase,
            MissionPhase::HandingBack { .. } | MissionPhase::Done
        ) {
            return None;
        }
        let event = (
            "failsafe",
            format!("handing back to the autopilot: {reason}"),
        );
        self.hand_back_reason = Some(reason);
        self.phase = MissionPhase::HandingBack {
            attempts: 0,
            last_s: t_s - 1e9,
        };
        Some(event)
    }

    /// Stops where it is (nothing to hand back: before the flight).
    pub fn stop(&mut self) {
        self.phase = MissionPhase::Done;
    }

    /// One tick at shell time `t_s` (autopilot time `ap_now_s`); `link_ready`: the shell can
    /// send to the autopilot (its address is known); `down`: the evidence of being down that
    /// End disarms on.
    pub fn update(
        &mut self,
        t_s: f64,
        ap_now_s: f64,
        ap: &AutopilotState,
        link_ready: bool,
        down: &DownInput,
    ) -> MissionStep {
        let a = &self.app;
        let hb_lost = ap.heartbeat_lost(t_s, a.heartbeat_timeout_s);
        match self.phase {
            MissionPhase::WaitAutopilot => {
                let mut step = MissionStep::new(MissionSetpoint::None);
                if ap.vehicle.has_position() && !hb_lost && link_ready {
                    if ap.ready_to_arm() {
                        self.phase = MissionPhase::Handshake;
                        step.events
                            .push(("handshake", "autopilot ready; streaming setpoints".into()));
                    } else if !self.waiting_said {
                        self.waiting_said = true;
                        step.events.push((
                            "handshake",
                            format!(
                                "autopilot seen, not ready to arm yet: {}; waiting",
                                ap.not_ready_reason()
                            ),
                        ));
                    }
                }
                step
            }
            MissionPhase::Handshake => {
                let mut step = MissionStep::new(MissionSetpoint::Idle);
                if let Some(cmd) = self.handshake.update(ap_now_s) {
                    step.events.push(("handshake", format!("sending {cmd:?}")));
                    step.command = Some(MissionCommand::Handshake(cmd));
                }
                match self.handshake.phase() {
                    HandshakePhase::Done => {
                        self.phase = MissionPhase::Flying;
                        self.flight_start_s = Some(t_s);
                        step.flight_started = true;
                        step.events.push(("handshake", "armed in OFFBOARD".into()));
                    }
                    HandshakePhase::Failed {
                        command,
                        result,
                        attempts,
                    } => {
                        let reason = format!(
                            "{command:?} not accepted after {attempts} attempts (last answer: {result:?})"
                        );
                        step.events.push(("handshake_failed", reason.clone()));
                        step.end = Some(MissionEnd::HandshakeFailed { reason });
                        self.phase = MissionPhase::Done;
                    }
                    _ => {}
                }
                step
            }
            MissionPhase::Flying => {
                if let Some(step) = self.taken_over(ap, true) {
                    step
                } else if hb_lost {
                    let mut step = MissionStep::new(MissionSetpoint::None);
                    step.events
                        .extend(self.hand_back(t_s, "autopilot heartbeat lost".into()));
                    step
                } else {
                    MissionStep::new(MissionSetpoint::Fly)
                }
            }
            MissionPhase::Ending { cut_s } => {
                // A disarm is what End asks for; any other mode, while armed, is a takeover.
                if let Some(step) = self.taken_over(ap, false) {
                    return step;
                }
                self.ending_step(t_s, cut_s, ap, down, hb_lost)
            }
            MissionPhase::HandingBack { attempts, last_s } => {
                let mut step = MissionStep::new(MissionSetpoint::None);
                let (main, sub) = px4_modes(ap.custom_mode);
                let want_sub = self.hand_back_sub.unwrap_or(match a.failsafe_action {
                    FailsafeAction::Hold => PX4_AUTO_SUB_LOITER,
                    FailsafeAction::Land => PX4_AUTO_SUB_LAND,
                });
                let reason = self.hand_back_reason.clone().unwrap_or_default();
                if (main == PX4_MAIN_MODE_AUTO && sub == want_sub) || !ap.armed {
                    step.end = Some(MissionEnd::HandedBack { reason });
                    self.phase = MissionPhase::Done;
                } else if attempts >= a.command_max_attempts {
                    step.events.push((
                        "hand_back",
                        format!("PX4 did not confirm the {want_sub} mode; it will leave OFFBOARD by itself when our setpoints stop"),
                    ));
                    step.end = Some(MissionEnd::HandedBack { reason });
                    self.phase = MissionPhase::Done;
                } else if t_s - last_s >= a.command_ack_timeout_s {
                    step.command = Some(MissionCommand::SetAuto { sub_mode: want_sub });
                    self.phase = MissionPhase::HandingBack {
                        attempts: attempts + 1,
                        last_s: t_s,
                    };
                }
                step
            }
            MissionPhase::Done => MissionStep::new(MissionSetpoint::None),
        }
    }
}

impl Mission {
    /// End after the cut at `cut_s`: settle, idle, and disarm only with evidence of being down
    /// (see [`DownInput`]); without it by `app.disarm_timeout_s`, hand the vehicle to PX4's
    /// AUTO.LAND (its own land detector disarms), never a forced disarm in the air.
    fn ending_step(
        &mut self,
        t_s: f64,
        cut_s: f64,
        ap: &AutopilotState,
        down: &DownInput,
        hb_lost: bool,
    ) -> MissionStep {
        let a = &self.app;
        let px4_landed = down.land_detector == LandDetector::OnGround;
        // Level out on reduced thrust for a moment (the attitude loop needs thrust to level the
        // frame; a cut while tilted lands tilted), then idle.
        let settling = t_s - cut_s < a.end_settle_s && !px4_landed;
        let mut step = MissionStep::new(if settling {
            MissionSetpoint::Level {
                thrust_norm: a.end_settle_thrust_ratio * self.hover_thrust_norm,
            }
        } else {
            MissionSetpoint::Idle
        });
        if !ap.armed && ap.last_heartbeat_s.is_some_and(|t| t > cut_s) {
            step.end = Some(MissionEnd::Landed);
            self.phase = MissionPhase::Done;
            return step;
        }
        if hb_lost {
            // Nobody left to confirm the disarm: say so and stop (idle was commanded).
            let reason = "autopilot heartbeat lost after End (idle thrust commanded, \
                          disarm not confirmed)"
                .to_string();
            step.events.push(("failsafe", reason.clone()));
            step.end = Some(MissionEnd::HandedBack { reason });
            self.phase = MissionPhase::Done;
            return step;
        }
        // The vision's evidence: at rest on the deck, on idle thrust, for end_rest_s.
        let at_rest = !settling
            && down
                .vision_height_above_deck_m
                .is_some_and(|h| h <= a.end_rest_max_height_m)
            && down.v_down_mps.abs() <= a.end_rest_max_speed_mps;
        let rested_s = if at_rest {
            t_s - *self.rest_since_s.get_or_insert(t_s)
        } else {
            self.rest_since_s = None;
            0.0
        };
        let disarm = if settling {
            None
        } else if px4_landed {
            Some((
                DisarmEvidence::LandDetector,
                "PX4's land detector says landed".to_string(),
            ))
        } else if at_rest && rested_s >= a.end_rest_s {
            // A moving deck: PX4's land detector may never say landed (it wants the vehicle
            // still in its local frame), and PX4 denies a plain disarm then. The tag says the
            // vehicle sits on the deck, on idle thrust: force it.
            Some((
                DisarmEvidence::VisionAtRest,
                format!(
                    "the tag puts the vehicle {:.2} m above the deck, at rest for {rested_s:.2} s \
                     on idle thrust (PX4's land detector: {:?})",
                    down.vision_height_above_deck_m.unwrap_or(f64::NAN),
                    down.land_detector
                ),
            ))
        } else {
            None
        };
        let resend = self
            .disarm_sent_s
            .is_none_or(|t| t_s - t >= a.command_ack_timeout_s);
        let has_evidence = disarm.is_some();
        if let (Some((evidence, why)), true) = (disarm, resend) {
            if self.disarm_evidence != Some(evidence) {
                step.events.push(("end", format!("disarming: {why}")));
            }
            self.disarm_sent_s = Some(t_s);
            self.disarm_evidence = Some(evidence);
            step.command = Some(MissionCommand::Disarm {
                force: evidence == DisarmEvidence::VisionAtRest,
            });
        } else if !has_evidence && t_s - cut_s > a.disarm_timeout_s {
            let reason = format!(
                "no evidence of being down {:.1} s after End (PX4's land detector: {:?}, tag \
                 height above the deck: {}): handing to PX4's AUTO.LAND, no forced disarm",
                a.disarm_timeout_s,
                down.land_detector,
                down.vision_height_above_deck_m
                    .map_or("none".into(), |h| format!("{h:.2} m"))
            );
            self.hand_back_sub = Some(PX4_AUTO_SUB_LAND);
            step.events.extend(self.hand_back(t_s, reason));
        }
        step
    }

    /// In OFFBOARD under the app's control (confirmed by a HEARTBEAT when the flight started):
    /// a HEARTBEAT showing another mode, or disarmed (when `disarm_is_takeover`), means the pilot
    /// or PX4 took the vehicle. The mission ends there: no setpoint, no command, ever again.
    fn taken_over(&mut self, ap: &AutopilotState, disarm_is_takeover: bool) -> Option<MissionStep> {
        let (main, _) = px4_modes(ap.custom_mode);
        let reason = if main != PX4_MAIN_MODE_OFFBOARD && (ap.armed || disarm_is_takeover) {
            format!(
                "PX4 left OFFBOARD for {} (not asked by the app)",
                px4_mode_name(ap.custom_mode)
            )
        } else if !ap.armed && disarm_is_takeover {
            "PX4 disarmed (not asked by the app)".to_string()
        } else {
            return None;
        };
        let mut step = MissionStep::new(MissionSetpoint::None);
        step.events.push((
            "taken_over",
            format!("{reason}: the pilot or the autopilot has the vehicle; setpoints stopped"),
        ));
        step.end = Some(MissionEnd::TakenOver { reason });
        self.phase = MissionPhase::Done;
        Some(step)
    }
}

/// PX4's name of a HEARTBEAT `custom_mode` (main and sub mode), for the log.
pub fn px4_mode_name(custom_mode: u32) -> String {
    let (main, sub) = px4_modes(custom_mode);
    let name = match (main, sub) {
        (1, _) => "MANUAL",
        (2, _) => "ALTCTL",
        (3, _) => "POSCTL",
        (4, 1) => "AUTO.READY",
        (4, 2) => "AUTO.TAKEOFF",
        (4, 3) => "AUTO.LOITER",
        (4, 4) => "AUTO.MISSION",
        (4, 5) => "AUTO.RTL",
        (4, 6) => "AUTO.LAND",
        (4, 8) => "AUTO.FOLLOW_TARGET",
        (4, 9) => "AUTO.PRECLAND",
        (4, _) => "AUTO",
        (5, _) => "ACRO",
        (6, _) => "OFFBOARD",
        (7, _) => "STABILIZED",
        _ => return format!("mode {main}.{sub}"),
    };
    name.to_string()
}

/// The level attitude at the yaw of `q_ned_frd` (body x projected on the horizontal).
pub fn level_attitude_at_yaw(q_ned_frd: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    let x = q_ned_frd * Vector3::x();
    UnitQuaternion::from_euler_angles(0.0, 0.0, x.y.atan2(x.x))
}

/// The attitude while settling after End (`app.end_settle_max_tilt_deg`): the last commanded
/// attitude with its tilt scaled down to at most `max_tilt_rad` (a slerp from the level attitude
/// at the vehicle's yaw), or that level attitude when the limit is 0 or nothing was commanded.
pub fn settle_attitude(
    vehicle_q_ned_frd: &UnitQuaternion<f64>,
    last_cmd_q_ned_frd: Option<&UnitQuaternion<f64>>,
    max_tilt_rad: f64,
) -> UnitQuaternion<f64> {
    let level = level_attitude_at_yaw(vehicle_q_ned_frd);
    let Some(q) = last_cmd_q_ned_frd.filter(|_| max_tilt_rad > 0.0) else {
        return level;
    };
    let tilt_rad = (q * Vector3::z()).z.clamp(-1.0, 1.0).acos();
    let f = if tilt_rad > max_tilt_rad {
        max_tilt_rad / tilt_rad
    } else {
        1.0
    };
    level.try_slerp(q, f, 1e-9).unwrap_or(level)
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::LOCAL_POSITION_NED_DATA;

    /// Given each phase, then the camera is searched in full until End, in crops only in End,
    /// and not at all once handed back or done.
    #[test]
    fn given_each_phase_then_the_vision_demand_follows_the_mission() {
        use MissionPhase as P;
        let handing_back = P::HandingBack {
            attempts: 1,
            last_s: 3.0,
        };
        for (phase, want) in [
            (P::WaitAutopilot, VisionDemand::Full),
            (P::Handshake, VisionDemand::Full),
            (P::Flying, VisionDemand::Full),
            (P::Ending { cut_s: 9.0 }, VisionDemand::Crops),
            (handing_back, VisionDemand::Off),
            (P::Done, VisionDemand::Off),
        ] {
            assert_eq!(phase.vision_demand(), want, "{phase:?}");
            // And the flight core's End lowers a full demand to the crops, nothing else
            for state in [
                FlightState::StandBy,
                FlightState::Search,
                FlightState::Landing,
                FlightState::Failsafe,
            ] {
                assert_eq!(phase.vision_demand_in(state), want, "{phase:?} {state:?}");
            }
            let in_end = if want == VisionDemand::Full {
                VisionDemand::Crops
            } else {
                want
            };
            assert_eq!(
                phase.vision_demand_in(FlightState::End),
                in_end,
                "{phase:?}"
            );
        }
    }

    #[test]
    fn given_a_leaning_command_when_settling_then_the_lean_is_kept_within_the_limit() {
        // Given the vehicle yawed 30 deg and a last command leaning 25 deg forward at that yaw
        let yaw = 30f64.to_radians();
        let vehicle = UnitQuaternion::from_euler_angles(0.02, -0.05, yaw);
        let cmd = UnitQuaternion::from_euler_angles(0.0, -25f64.to_radians(), yaw);
        let tilt = |q: &UnitQuaternion<f64>| (q * Vector3::z()).z.acos().to_degrees();
        // When settling with a 12 deg limit: 12 deg, forward, at the yaw
        let q = settle_attitude(&vehicle, Some(&cmd), 12f64.to_radians());
        assert!((tilt(&q) - 12.0).abs() < 0.01, "{}", tilt(&q));
        assert!((q * Vector3::x()).z > 0.0, "nose down: leaning forward");
        let (_, _, y) = q.euler_angles();
        assert!((y - yaw).abs() < 1e-9);
        // A command leaning less than the limit is kept as it is
        let small = UnitQuaternion::from_euler_angles(0.0, -5f64.to_radians(), yaw);
        let q = settle_attitude(&vehicle, Some(&small), 12f64.to_radians());
        assert!(q.angle_to(&small) < 1e-9);
        // Limit 0 or no command: level at the vehicle's yaw
        for q in [
            settle_attitude(&vehicle, Some(&cmd), 0.0),
            settle_attitude(&vehicle, None, 12f64.to_radians()),
        ] {
            assert!(tilt(&q) < 1e-9);
            let (_, _, y) = q.euler_angles();
            assert!((y - yaw).abs() < 1e-9);
        }
    }

    fn params() -> Params {
        Params::from_toml_str(Params::default_file_text(), "default.toml").expect("defaults")
    }

    fn heard(ap: &mut AutopilotState, t_s: f64, armed: bool, custom_mode: u32) {
        ap.on_message(
            t_s,
            &MavMessage::HEARTBEAT(c::HEARTBEAT_DATA {
                custom_mode,
                base_mode: if armed {
                    c::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                } else {
                    c::MavModeFlag::empty()
                },
                system_status: if armed {
                    c::MavState::MAV_STATE_ACTIVE
                } else {
                    c::MavState::MAV_STATE_STANDBY
                },
                ..Default::default()
            }),
        );
    }

    #[test]
    fn given_an_autopilot_when_it_accepts_then_handshake_flight_end_and_landed() {
        // Given an autopilot that is heard and has a position
        let p = params();
        let mut m = Mission::new(&p);
        let mut ap = AutopilotState::new(None);
        heard(&mut ap, 0.0, false, 0);
        ap.on_message(
            0.0,
            &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA::default()),
        );
        // When the link is not ready yet, it waits; then it streams idle setpoints
        assert_eq!(
            m.update(0.0, 0.0, &ap, false, &DownInput::NONE).setpoint,
            MissionSetpoint::None
        );
        let s = m.update(0.02, 0.02, &ap, true, &DownInput::NONE);
        assert_eq!(m.phase(), MissionPhase::Handshake);
        assert_eq!(s.events[0].0, "handshake");
        // After the prestream it asks for OFFBOARD; the autopilot accepts both steps
        let mut t = 0.02;
        let mut started = false;
        while t < 10.0 && !started {
            t += 0.02;
            let s = m.update(t, t, &ap, true, &DownInput::NONE);
            assert!(matches!(
                s.setpoint,
                MissionSetpoint::Idle | MissionSetpoint::Fly
            ));
            if let Some(MissionCommand::Handshake(cmd)) = s.command {
                // Logged once, by the mission.
                let sending = format!("sending {cmd:?}");
                assert_eq!(s.events.iter().filter(|e| e.1 == sending).count(), 1);
                let ev = AutopilotEvent::Ack {
                    command: match cmd {
                        HandshakeCommand::SetOffboard => c::MavCmd::MAV_CMD_DO_SET_MODE,
                        HandshakeCommand::Arm => c::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    },
                    result: AckResult::Accepted,
                    handshake: Some(cmd),
                };
                let armed = cmd == HandshakeCommand::Arm;
                heard(&mut ap, t, armed, 6 << 16);
                m.on_autopilot_event(t, &AutopilotEvent::Heartbeat, &ap);
                assert_eq!(m.on_autopilot_event(t, &ev, &ap), None);
            }
            started = s.flight_started;
        }
        assert!(started, "flight started");
        assert_eq!(m.phase(), MissionPhase::Flying);
        assert_eq!(
            m.update(t, t, &ap, true, &DownInput::NONE).setpoint,
            MissionSetpoint::Fly
        );
        // Then End (in the air: the land detector says flying): level out on reduced thrust,
        // then idle and disarm once PX4's fresh land detector says on the ground
        let air = DownInput {
            land_detector: LandDetector::InAir,
            ..DownInput::NONE
        };
        m.end_flight(t);
        let s = m.update(t + 0.01, t, &ap, true, &air);
        assert!(matches!(s.setpoint, MissionSetpoint::Level { thrust_norm } if thrust_norm > 0.0));
        let landed = DownInput {
            land_detector: LandDetector::OnGround,
            ..DownInput::NONE
        };
        let s = m.update(t + 0.02, t, &ap, true, &landed);
        assert_eq!(s.setpoint, MissionSetpoint::Idle);
        assert_eq!(s.command, Some(MissionCommand::Disarm { force: false }));
        // Not again within the ack timeout
        assert_eq!(m.update(t + 0.03, t, &ap, true, &landed).command, None);
        heard(&mut ap, t + 0.5, false, 6 << 16);
        let s = m.update(t + 0.5, t, &ap, true, &landed);
        assert_eq!(s.end, Some(MissionEnd::Landed));
        assert_eq!(m.phase(), MissionPhase::Done);
    }

    fn ending(p: &Params) -> (Mission, AutopilotState) {
        let mut m = Mission::new(p);
        let mut ap = AutopilotState::new(None);
        heard(&mut ap, 0.0, true, 6 << 16);
        m.phase = MissionPhase::Flying;
        m.end_flight(0.0);
        (m, ap)
    }

    #[test]
    fn given_end_on_a_moving_deck_when_the_tag_shows_rest_then_a_forced_disarm_after_the_rest_time()
    {
        // Given End with PX4's land detector saying in the air (the deck moves at 5 m/s)
        let p = params();
        let (mut m, ap) = ending(&p);
        let a = &p.app;
        let on_deck = DownInput {
            land_detector: LandDetector::InAir,
            vision_height_above_deck_m: Some(0.05),
            v_down_mps: 0.02,
        };
        // While settling: no disarm, whatever the tag says
        assert_eq!(m.update(0.01, 0.0, &ap, true, &on_deck).command, None);
        // On idle, at rest: nothing before end_rest_s, then a forced disarm, said once
        let t_idle = a.end_settle_s + 0.01;
        let s = m.update(t_idle, 0.0, &ap, true, &on_deck);
        assert_eq!((s.setpoint, s.command), (MissionSetpoint::Idle, None));
        let t = t_idle + a.end_rest_s + 0.01;
        let s = m.update(t, 0.0, &ap, true, &on_deck);
        assert_eq!(s.command, Some(MissionCommand::Disarm { force: true }));
        assert!(s.events[0].1.contains("at rest"), "{:?}", s.events);
    }

    #[test]
    fn given_end_without_evidence_then_never_a_disarm_and_auto_land_after_the_timeout() {
        let p = params();
        let a = p.app.clone();
        for (what, down) in [
            ("nothing known (no land detector, no tag)", DownInput::NONE),
            (
                "a stale or in-air land detector and a tag 0.6 m above the deck",
                DownInput {
                    land_detector: LandDetector::InAir,
                    vision_height_above_deck_m: Some(0.6),
                    v_down_mps: 0.0,
                },
            ),
            (
                "the tag low but the vehicle still sinking fast",
                DownInput {
                    land_detector: LandDetector::Unknown,
                    vision_height_above_deck_m: Some(0.1),
                    v_down_mps: 0.8,
                },
            ),
        ] {
            let (mut m, mut ap) = ending(&p);
            let mut t = 0.0;
            while t < a.disarm_timeout_s - 0.05 {
                t += 0.02;
                heard(&mut ap, t, true, 6 << 16);
                let s = m.update(t, t, &ap, true, &down);
                assert_eq!(s.command, None, "{what}: no disarm at {t}");
            }
            // After the timeout: hand back to AUTO.LAND (whatever app.failsafe_action says)
            let s = m.update(t + 0.05, t, &ap, true, &down);
            assert!(
                s.events.iter().any(|e| e.1.contains("no evidence")),
                "{what}: {:?}",
                s.events
            );
            let s = m.update(t + 0.1, t, &ap, true, &down);
            assert_eq!(
                s.command,
                Some(MissionCommand::SetAuto {
                    sub_mode: PX4_AUTO_SUB_LAND
                }),
                "{what}"
            );
        }
    }

    #[test]
    fn given_a_flight_when_the_heartbeat_stops_then_it_hands_back_until_auto_is_confirmed() {
        let p = params();
        let mut m = Mission::new(&p);
        let mut ap = AutopilotState::new(None);
        heard(&mut ap, 0.0, true, 6 << 16);
        m.phase = MissionPhase::Flying;
        // When the heartbeat is older than the timeout
        let t = p.app.heartbeat_timeout_s + 0.1;
        let s = m.update(t, t, &ap, true, &DownInput::NONE);
        // Then it says so and asks for the AUTO mode of app.failsafe_action
        assert_eq!(s.events[0].0, "failsafe");
        assert!(matches!(m.phase(), MissionPhase::HandingBack { .. }));
        let s = m.update(t + 0.02, t, &ap, true, &DownInput::NONE);
        let want = match p.app.failsafe_action {
            FailsafeAction::Hold => PX4_AUTO_SUB_LOITER,
            FailsafeAction::Land => PX4_AUTO_SUB_LAND,
        };
        assert_eq!(s.command, Some(MissionCommand::SetAuto { sub_mode: want }));
        // Not again before the ack timeout; done once the autopilot reports AUTO
        assert_eq!(
            m.update(t + 0.03, t, &ap, true, &DownInput::NONE).command,
            None
        );
        let custom = (u32::from(want) << 24) | (u32::from(PX4_MAIN_MODE_AUTO) << 16);
        heard(&mut ap, t + 0.1, true, custom);
        let s = m.update(t + 0.1, t, &ap, true, &DownInput::NONE);
        assert!(
            matches!(s.end, Some(MissionEnd::HandedBack { ref reason }) if reason.contains("heartbeat"))
        );
        // A second hand-back request is ignored
        assert_eq!(m.hand_back(t + 0.2, "again".into()), None);
    }

    #[test]
    fn given_a_flight_when_the_pilot_switches_mode_then_the_mission_ends_as_taken_over() {
        // Given a flight in OFFBOARD, armed
        let p = params();
        for (armed, mode, want) in [
            (true, 3u32 << 16, "POSCTL"),
            (true, (5u32 << 24) | (4 << 16), "AUTO.RTL"),
            (false, 6u32 << 16, "disarmed"),
        ] {
            let mut m = Mission::new(&p);
            let mut ap = AutopilotState::new(None);
            heard(&mut ap, 0.0, true, 6 << 16);
            m.phase = MissionPhase::Flying;
            assert_eq!(
                m.update(0.1, 0.1, &ap, true, &DownInput::NONE).setpoint,
                MissionSetpoint::Fly
            );
            // When a HEARTBEAT shows a mode (or a disarm) the app did not ask for
            heard(&mut ap, 0.2, armed, mode);
            let s = m.update(0.21, 0.21, &ap, true, &DownInput::NONE);
            // Then it stops streaming, sends nothing, and ends as taken over, saying what PX4 did
            assert_eq!(s.setpoint, MissionSetpoint::None);
            assert_eq!(s.command, None);
            assert!(
                matches!(&s.end, Some(MissionEnd::TakenOver { reason }) if reason.contains(want)),
                "{:?}",
                s.end
            );
            assert_eq!(m.phase(), MissionPhase::Done);
            // And never asks for anything again (no OFFBOARD, no hand-back)
            heard(&mut ap, 1.0, true, 6 << 16);
            let s = m.update(1.0, 1.0, &ap, true, &DownInput::NONE);
            assert_eq!((s.setpoint, s.command), (MissionSetpoint::None, None));
            assert_eq!(m.hand_back(1.1, "late".into()), None);
        }
    }

    #[test]
    fn given_end_when_px4_disarms_then_landed_but_a_mode_switch_is_a_takeover() {
        let p = params();
        let mut m = Mission::new(&p);
        let mut ap = AutopilotState::new(None);
        heard(&mut ap, 0.0, true, 6 << 16);
        m.phase = MissionPhase::Flying;
        m.end_flight(0.0);
        // A pilot switch to POSCTL while still armed after End: taken over
        heard(&mut ap, 0.1, true, 3 << 16);
        let s = m.update(0.1, 0.1, &ap, true, &DownInput::NONE);
        assert!(
            matches!(s.end, Some(MissionEnd::TakenOver { .. })),
            "{:?}",
            s.end
        );
    }

    #[test]
    fn given_px4_still_booting_when_heard_then_the_handshake_waits_until_it_is_ready() {
        // Given PX4 heard with a position but still booting (system status UNINIT)
        let p = params();
        let mut m = Mission::new(&p);
        let mut ap = AutopilotState::new(None);
        ap.on_message(
            0.0,
            &MavMessage::HEARTBEAT(c::HEARTBEAT_DATA {
                system_status: c::MavState::MAV_STATE_UNINIT,
                ..Default::default()
            }),
        );
        ap.on_message(
            0.0,
            &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA::default()),
        );
        // Then it waits, says why once, and streams nothing
        let s = m.update(0.1, 0.1, &ap, true, &DownInput::NONE);
        assert_eq!(m.phase(), MissionPhase::WaitAutopilot);
        assert_eq!(s.setpoint, MissionSetpoint::None);
        assert!(s.events[0].1.contains("MAV_STATE_UNINIT"), "{:?}", s.events);
        assert!(
            m.update(0.2, 0.2, &ap, true, &DownInput::NONE)
                .events
                .is_empty(),
            "said once"
        );
        // A failing pre-arm check (SYS_STATUS) keeps it waiting even in STANDBY
        let prearm = c::MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK;
        ap.system_status = c::MavState::MAV_STATE_STANDBY;
        ap.on_message(
            0.3,
            &MavMessage::SYS_STATUS(c::SYS_STATUS_DATA {
                onboard_control_sensors_present: prearm,
                ..Default::default()
            }),
        );
        assert_eq!(ap.prearm_ok, Some(false));
        m.update(0.3, 0.3, &ap, true, &DownInput::NONE);
        assert_eq!(m.phase(), MissionPhase::WaitAutopilot);
        // When the checks pass, the handshake starts
        ap.on_message(
            0.4,
            &MavMessage::SYS_STATUS(c::SYS_STATUS_DATA {
                onboard_control_sensors_present: prearm,
                onboard_control_sensors_health: prearm,
                ..Default::default()
            }),
        );
        let s = m.update(0.4, 0.4, &ap, true, &DownInput::NONE);
        assert_eq!(m.phase(), MissionPhase::Handshake);
        assert!(s.events[0].1.contains("ready"), "{:?}", s.events);
    }
}
