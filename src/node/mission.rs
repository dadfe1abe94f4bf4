//! The mission around the flight core, one block for the networked shell (`fly`) and the
//! lockstep campaign runner: wait for the autopilot, the OFFBOARD handshake, the flight, End
//! (level out on reduced thrust, idle, disarm) and the hand-back to the autopilot (AUTO.LOITER
//! or AUTO.LAND) when the app cannot go on. Pure: the shell passes its own monotonic time, the
//! autopilot time (for the handshake) and the [`AutopilotState`]; each [`Mission::update`] says
//! which setpoint to stream, which command to send, what to log and how the mission ended.

use super::autopilot::{AutopilotEvent, AutopilotState};
use super::handshake::{
    px4_modes, AckResult, HandshakeCommand, HandshakePhase, OffboardHandshake, PX4_AUTO_SUB_LAND,
    PX4_AUTO_SUB_LOITER, PX4_MAIN_MODE_AUTO, PX4_MAIN_MODE_OFFBOARD,
};
use super::link;
use crate::params::{AppParams, FailsafeAction, Params};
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
    /// Disarm (forced after the disarm timeout).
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
    /// send to the autopilot (its address is known).
    pub fn update(
        &mut self,
        t_s: f64,
        ap_now_s: f64,
        ap: &AutopilotState,
        link_ready: bool,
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
                let a = &self.app;
                // Level out on reduced thrust for a moment (the attitude loop needs thrust to
                // level the frame; a cut while tilted lands tilted), then idle.
                let settling = t_s - cut_s < a.end_settle_s && !ap.landed_on_ground;
                let mut step = MissionStep::new(if settling {
                    MissionSetpoint::Level {
                        thrust_norm: a.end_settle_thrust_ratio * self.hover_thrust_norm,
                    }
                } else {
                    MissionSetpoint::Idle
                });
                let timeout = t_s - cut_s > a.disarm_timeout_s;
                if (ap.landed_on_ground && !settling) || timeout {
                    // Force after the timeout: the motors must stop on the deck.
                    step.command = Some(MissionCommand::Disarm { force: timeout });
                }
                if !ap.armed && ap.last_heartbeat_s.is_some_and(|t| t > cut_s) {
                    step.end = Some(MissionEnd::Landed);
                    self.phase = MissionPhase::Done;
                } else if hb_lost {
                    // Nobody left to confirm the disarm: say so and stop (idle was commanded).
                    let reason = "autopilot heartbeat lost after End (idle thrust commanded, \
                                  disarm not confirmed)"
                        .to_string();
                    step.events.push(("failsafe", reason.clone()));
                    step.end = Some(MissionEnd::HandedBack { reason });
                    self.phase = MissionPhase::Done;
                }
                step
            }
            MissionPhase::HandingBack { attempts, last_s } => {
                let mut step = MissionStep::new(MissionSetpoint::None);
                let (main, sub) = px4_modes(ap.custom_mode);
                let want_sub = match a.failsafe_action {
                    FailsafeAction::Hold => PX4_AUTO_SUB_LOITER,
                    FailsafeAction::Land => PX4_AUTO_SUB_LAND,
                };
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
            m.update(0.0, 0.0, &ap, false).setpoint,
            MissionSetpoint::None
        );
        let s = m.update(0.02, 0.02, &ap, true);
        assert_eq!(m.phase(), MissionPhase::Handshake);
        assert_eq!(s.events[0].0, "handshake");
        // After the prestream it asks for OFFBOARD; the autopilot accepts both steps
        let mut t = 0.02;
        let mut started = false;
        while t < 10.0 && !started {
            t += 0.02;
            let s = m.update(t, t, &ap, true);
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
        assert_eq!(m.update(t, t, &ap, true).setpoint, MissionSetpoint::Fly);
        // Then End (in the air: the land detector says flying): level out on reduced thrust,
        // then idle and disarm once on the ground
        ap.landed_on_ground = false;
        m.end_flight(t);
        let s = m.update(t + 0.01, t, &ap, true);
        assert!(matches!(s.setpoint, MissionSetpoint::Level { thrust_norm } if thrust_norm > 0.0));
        ap.landed_on_ground = true;
        let s = m.update(t + 0.02, t, &ap, true);
        assert_eq!(s.setpoint, MissionSetpoint::Idle);
        assert_eq!(s.command, Some(MissionCommand::Disarm { force: false }));
        heard(&mut ap, t + 0.5, false, 6 << 16);
        let s = m.update(t + 0.5, t, &ap, true);
        assert_eq!(s.end, Some(MissionEnd::Landed));
        assert_eq!(m.phase(), MissionPhase::Done);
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
        let s = m.update(t, t, &ap, true);
        // Then it says so and asks for the AUTO mode of app.failsafe_action
        assert_eq!(s.events[0].0, "failsafe");
        assert!(matches!(m.phase(), MissionPhase::HandingBack { .. }));
        let s = m.update(t + 0.02, t, &ap, true);
        let want = match p.app.failsafe_action {
            FailsafeAction::Hold => PX4_AUTO_SUB_LOITER,
            FailsafeAction::Land => PX4_AUTO_SUB_LAND,
        };
        assert_eq!(s.command, Some(MissionCommand::SetAuto { sub_mode: want }));
        // Not again before the ack timeout; done once the autopilot reports AUTO
        assert_eq!(m.update(t + 0.03, t, &ap, true).command, None);
        let custom = (u32::from(want) << 24) | (u32::from(PX4_MAIN_MODE_AUTO) << 16);
        heard(&mut ap, t + 0.1, true, custom);
        let s = m.update(t + 0.1, t, &ap, true);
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
            assert_eq!(m.update(0.1, 0.1, &ap, true).setpoint, MissionSetpoint::Fly);
            // When a HEARTBEAT shows a mode (or a disarm) the app did not ask for
            heard(&mut ap, 0.2, armed, mode);
            let s = m.update(0.21, 0.21, &ap, true);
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
            let s = m.update(1.0, 1.0, &ap, true);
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
        let s = m.update(0.1, 0.1, &ap, true);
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
        let s = m.update(0.1, 0.1, &ap, true);
        assert_eq!(m.phase(), MissionPhase::WaitAutopilot);
        assert_eq!(s.setpoint, MissionSetpoint::None);
        assert!(s.events[0].1.contains("MAV_STATE_UNINIT"), "{:?}", s.events);
        assert!(m.update(0.2, 0.2, &ap, true).events.is_empty(), "said once");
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
        m.update(0.3, 0.3, &ap, true);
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
        let s = m.update(0.4, 0.4, &ap, true);
        assert_eq!(m.phase(), MissionPhase::Handshake);
        assert!(s.events[0].1.contains("ready"), "{:?}", s.events);
    }
}
