//! The app's view of the autopilot, built from its MAVLink messages; one block for the networked
//! shell (`fly`) and the lockstep campaign runner, so that both read the autopilot the same way:
//! heartbeat (armed, custom mode, when it was last heard), PX4's land detector, the local
//! origin (GPS_GLOBAL_ORIGIN, else HOME_POSITION), the vehicle telemetry and the command
//! acknowledgements. Pure: the shell passes each message with its arrival time on the shell's
//! own monotonic clock and acts on the returned [`AutopilotEvent`] (log, clock sync, poses).

use super::handshake::{AckResult, HandshakeCommand};
use super::telemetry::VehicleTelemetry;
use crate::geo::{Geodetic, LocalFrame};
use crate::vision::VehiclePose;
use mavlink::dialects::common::{self as c, MavMessage};
use nalgebra::Vector3;

/// What an autopilot message changed, for the shell to act on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AutopilotEvent {
    /// HEARTBEAT: `armed` and `custom_mode` are updated.
    Heartbeat,
    /// LOCAL_POSITION_NED at autopilot time `t_s`; the pose once the attitude is known too.
    LocalPosition {
        /// Autopilot time of the message, s.
        t_s: f64,
        /// The vehicle pose for the vision's history.
        pose: Option<VehiclePose>,
    },
    /// ATTITUDE_QUATERNION at autopilot time `t_s`.
    Attitude {
        /// Autopilot time of the message, s.
        t_s: f64,
        /// The vehicle pose for the vision's history.
        pose: Option<VehiclePose>,
    },
    /// COMMAND_ACK, with the handshake step it answers (if any).
    Ack {
        /// The acknowledged command.
        command: c::MavCmd,
        /// Its result.
        result: AckResult,
        /// The OFFBOARD handshake step it answers.
        handshake: Option<HandshakeCommand>,
    },
    /// The local origin became known.
    Origin {
        /// Which message gave it (`HOME_POSITION` or `GPS_GLOBAL_ORIGIN`).
        from: &'static str,
        /// The origin.
        origin: Geodetic,
    },
}

/// PX4's land detector as the app may use it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LandDetector {
    /// A fresh EXTENDED_SYS_STATE says on the ground.
    OnGround,
    /// A fresh EXTENDED_SYS_STATE says in the air, taking off or landing.
    InAir,
    /// No fresh state (never sent, not asked for, or stale): neither landed nor flying.
    Unknown,
}

/// The autopilot as the app knows it (see the module documentation).
#[derive(Debug, Clone)]
pub struct AutopilotState {
    /// HEARTBEAT's safety-armed flag.
    pub armed: bool,
    /// HEARTBEAT's custom mode (PX4 main and sub mode).
    pub custom_mode: u32,
    /// HEARTBEAT's system status (PX4: BOOT or UNINIT while starting, STANDBY when it could
    /// arm, ACTIVE when armed, CRITICAL or EMERGENCY in a failsafe).
    pub system_status: c::MavState,
    /// SYS_STATUS's pre-arm check health, when the autopilot reports the check (None: not
    /// reported, or no SYS_STATUS yet).
    pub prearm_ok: Option<bool>,
    /// EXTENDED_SYS_STATE: PX4's land detector state and its arrival time (shell clock), s.
    /// Unknown until it comes; see [`AutopilotState::land_detector`].
    pub land_state: Option<(c::MavLandedState, f64)>,
    /// Arrival time of the last HEARTBEAT (shell clock), s.
    pub last_heartbeat_s: Option<f64>,
    /// The local NED frame of the autopilot (its origin), once known.
    pub frame: Option<LocalFrame>,
    /// Vehicle state from LOCAL_POSITION_NED and ATTITUDE_QUATERNION.
    pub vehicle: VehicleTelemetry,
    /// When the origin was last requested (shell clock), s.
    origin_requested_s: Option<f64>,
}

/// Time between two requests for the origin messages, s.
pub const ORIGIN_REQUEST_PERIOD_S: f64 = 1.0;

/// REQUEST_MESSAGE for HOME_POSITION (242) and GPS_GLOBAL_ORIGIN (49) to `ap_sysid`.
pub fn origin_requests(ap_sysid: u8) -> [MavMessage; 2] {
    [49.0, 242.0].map(|id| {
        super::link::command_long(
            ap_sysid,
            c::MavCmd::MAV_CMD_REQUEST_MESSAGE,
            0,
            [id, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
    })
}

/// MAVLink's command result as the handshake's.
pub fn ack_result(r: c::MavResult) -> AckResult {
    match r {
        c::MavResult::MAV_RESULT_ACCEPTED => AckResult::Accepted,
        c::MavResult::MAV_RESULT_TEMPORARILY_REJECTED => AckResult::TemporarilyRejected,
        c::MavResult::MAV_RESULT_DENIED => AckResult::Denied,
        c::MavResult::MAV_RESULT_UNSUPPORTED => AckResult::Unsupported,
        c::MavResult::MAV_RESULT_IN_PROGRESS => AckResult::InProgress,
        _ => AckResult::Failed,
    }
}

impl AutopilotState {
    /// Nothing heard yet; `frame` is the configured local origin, if any
    /// (`app.origin_lat_lon_alt`), else it comes from the autopilot.
    pub fn new(frame: Option<LocalFrame>) -> Self {
        Self {
            armed: false,
            custom_mode: 0,
            system_status: c::MavState::MAV_STATE_UNINIT,
            prearm_ok: None,
            land_state: None,
            last_heartbeat_s: None,
            frame,
            vehicle: VehicleTelemetry::default(),
            origin_requested_s: None,
        }
    }

    /// As [`Self::new`], with the vehicle position smoothed with time constant
    /// `position_smoothing_s` (0: as reported; see [`VehicleTelemetry`]).
    pub fn with_smoothing(frame: Option<LocalFrame>, position_smoothing_s: f64) -> Self {
        let mut s = Self::new(frame);
        s.vehicle.position_smoothing_s = position_smoothing_s;
        s
    }

    /// Whether to send [`origin_requests`] now (shell time `t_s`): the origin is unknown, the
    /// link is `ready`, and the last request is older than [`ORIGIN_REQUEST_PERIOD_S`]; records
    /// the request.
    pub fn origin_request_due(&mut self, t_s: f64, ready: bool) -> bool {
        let due = self.frame.is_none()
            && ready
            && self
                .origin_requested_s
                .is_none_or(|t| t_s - t > ORIGIN_REQUEST_PERIOD_S);
        if due {
            self.origin_requested_s = Some(t_s);
        }
        due
    }

    /// Whether PX4 says it can arm: its HEARTBEAT status is STANDBY (or ACTIVE: armed already)
    /// and its pre-arm checks pass where SYS_STATUS reports them. While PX4 boots (BOOT, UNINIT)
    /// or a check fails, an arm request would be TEMPORARILY_REJECTED.
    pub fn ready_to_arm(&self) -> bool {
        matches!(
            self.system_status,
            c::MavState::MAV_STATE_STANDBY | c::MavState::MAV_STATE_ACTIVE
        ) && self.prearm_ok != Some(false)
    }

    /// What PX4 still lacks before it can arm, for the log.
    pub fn not_ready_reason(&self) -> String {
        match (self.system_status, self.prearm_ok) {
            (_, Some(false)) => "its pre-arm checks fail (SYS_STATUS)".into(),
            (st, _) => format!("its system status is {st:?}"),
        }
    }

    /// PX4's land detector at shell time `t_s`: what the newest EXTENDED_SYS_STATE said, or
    /// [`LandDetector::Unknown`] when none came or it is older than `max_age_s` (a stale
    /// "on ground" is never taken as landed).
    pub fn land_detector(&self, t_s: f64, max_age_s: f64) -> LandDetector {
        match self.land_state {
            Some((s, at)) if t_s - at <= max_age_s => {
                if s == c::MavLandedState::MAV_LANDED_STATE_ON_GROUND {
                    LandDetector::OnGround
                } else if s == c::MavLandedState::MAV_LANDED_STATE_UNDEFINED {
                    LandDetector::Unknown
                } else {
                    LandDetector::InAir
                }
            }
            _ => LandDetector::Unknown,
        }
    }

    /// Whether the last HEARTBEAT is older than `timeout_s` at shell time `t_s` (or never came).
    pub fn heartbeat_lost(&self, t_s: f64, timeout_s: f64) -> bool {
        self.last_heartbeat_s.is_none_or(|t| t_s - t > timeout_s)
    }

    /// Takes one message from the autopilot, arrived at shell time `t_s`.
    pub fn on_message(&mut self, t_s: f64, msg: &MavMessage) -> Option<AutopilotEvent> {
        match msg {
            MavMessage::HEARTBEAT(h) => {
                self.last_heartbeat_s = Some(t_s);
                self.armed = h
                    .base_mode
                    .contains(c::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                self.custom_mode = h.custom_mode;
                self.system_status = h.system_status;
                Some(AutopilotEvent::Heartbeat)
            }
            MavMessage::LOCAL_POSITION_NED(p) => Some(AutopilotEvent::LocalPosition {
                t_s: f64::from(p.time_boot_ms) * 1e-3,
                pose: self.vehicle.on_local_position(p),
            }),
            MavMessage::ATTITUDE_QUATERNION(a) => Some(AutopilotEvent::Attitude {
                t_s: f64::from(a.time_boot_ms) * 1e-3,
                pose: self.vehicle.on_attitude(a),
            }),
            MavMessage::SYS_STATUS(s) => {
                let bit = c::MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK;
                self.prearm_ok = s
                    .onboard_control_sensors_present
                    .contains(bit)
                    .then(|| s.onboard_control_sensors_health.contains(bit));
                None
            }
            MavMessage::EXTENDED_SYS_STATE(s) => {
                self.land_state = Some((s.landed_state, t_s));
                None
            }
            MavMessage::COMMAND_ACK(a) => Some(AutopilotEvent::Ack {
                command: a.command,
                result: ack_result(a.result),
                handshake: match a.command {
                    c::MavCmd::MAV_CMD_DO_SET_MODE => Some(HandshakeCommand::SetOffboard),
                    c::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => Some(HandshakeCommand::Arm),
                    _ => None,
                },
            }),
            MavMessage::HOME_POSITION(h) if self.frame.is_none() => {
                let home = Geodetic::from_mavlink(h.latitude, h.longitude, h.altitude);
                let home_local = Vector3::new(f64::from(h.x), f64::from(h.y), f64::from(h.z));
                let origin = LocalFrame::new(home).to_geodetic(&(-home_local));
                self.frame = Some(LocalFrame::new(origin));
                Some(AutopilotEvent::Origin {
                    from: "HOME_POSITION",
                    origin,
                })
            }
            MavMessage::GPS_GLOBAL_ORIGIN(g) if self.frame.is_none() => {
                let origin = Geodetic::from_mavlink(g.latitude, g.longitude, g.altitude);
                self.frame = Some(LocalFrame::new(origin));
                Some(AutopilotEvent::Origin {
                    from: "GPS_GLOBAL_ORIGIN",
                    origin,
                })
            }
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn heartbeat(armed: bool, custom_mode: u32) -> MavMessage {
        MavMessage::HEARTBEAT(c::HEARTBEAT_DATA {
            custom_mode,
            mavtype: c::MavType::MAV_TYPE_QUADROTOR,
            autopilot: c::MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: if armed {
                c::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                    | c::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            } else {
                c::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            },
            system_status: c::MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    #[test]
    fn given_heartbeats_then_armed_mode_and_age_follow_the_last_one() {
        let mut ap = AutopilotState::new(None);
        assert!(ap.heartbeat_lost(0.0, 1.5));
        assert_eq!(
            ap.on_message(1.0, &heartbeat(true, 6 << 16)),
            Some(AutopilotEvent::Heartbeat)
        );
        assert!(ap.armed && ap.custom_mode == 6 << 16);
        assert!(!ap.heartbeat_lost(2.0, 1.5));
        assert!(ap.heartbeat_lost(2.6, 1.5));
        ap.on_message(3.0, &heartbeat(false, 0));
        assert!(!ap.armed);
    }

    #[test]
    fn given_land_states_then_only_a_fresh_on_ground_is_landed() {
        // Given no EXTENDED_SYS_STATE yet: unknown (not landed, as the vehicle starts)
        let mut ap = AutopilotState::new(None);
        assert_eq!(ap.land_detector(0.0, 1.0), LandDetector::Unknown);
        let state = |landed_state| {
            MavMessage::EXTENDED_SYS_STATE(c::EXTENDED_SYS_STATE_DATA {
                landed_state,
                ..Default::default()
            })
        };
        // When it says on the ground: landed while fresh, unknown once stale
        ap.on_message(1.0, &state(c::MavLandedState::MAV_LANDED_STATE_ON_GROUND));
        assert_eq!(ap.land_detector(1.5, 1.0), LandDetector::OnGround);
        assert_eq!(ap.land_detector(2.01, 1.0), LandDetector::Unknown);
        // In the air and landing are flying; undefined is unknown
        ap.on_message(3.0, &state(c::MavLandedState::MAV_LANDED_STATE_LANDING));
        assert_eq!(ap.land_detector(3.0, 1.0), LandDetector::InAir);
        ap.on_message(4.0, &state(c::MavLandedState::MAV_LANDED_STATE_UNDEFINED));
        assert_eq!(ap.land_detector(4.0, 1.0), LandDetector::Unknown);
    }

    #[test]
    fn given_an_ack_then_its_handshake_step_and_result() {
        let mut ap = AutopilotState::new(None);
        let ack = |command, result| {
            MavMessage::COMMAND_ACK(c::COMMAND_ACK_DATA {
                command,
                result,
                ..Default::default()
            })
        };
        assert_eq!(
            ap.on_message(
                0.0,
                &ack(
                    c::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    c::MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                )
            ),
            Some(AutopilotEvent::Ack {
                command: c::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                result: AckResult::TemporarilyRejected,
                handshake: Some(HandshakeCommand::Arm),
            })
        );
        assert!(matches!(
            ap.on_message(
                0.0,
                &ack(
                    c::MavCmd::MAV_CMD_REQUEST_MESSAGE,
                    c::MavResult::MAV_RESULT_ACCEPTED
                )
            ),
            Some(AutopilotEvent::Ack {
                handshake: None,
                result: AckResult::Accepted,
                ..
            })
        ));
    }

    #[test]
    fn given_no_origin_then_it_is_requested_once_a_second_while_the_link_is_ready() {
        let mut ap = AutopilotState::new(None);
        assert!(!ap.origin_request_due(0.0, false));
        assert!(ap.origin_request_due(0.1, true));
        assert!(!ap.origin_request_due(0.5, true));
        assert!(ap.origin_request_due(1.2, true));
        ap.frame = Some(LocalFrame::new(Geodetic {
            lat_deg: 0.0,
            lon_deg: 0.0,
            alt_m: 0.0,
        }));
        assert!(!ap.origin_request_due(5.0, true));
        assert_eq!(origin_requests(1).len(), 2);
    }

    #[test]
    fn given_both_origin_messages_then_the_first_one_sets_the_frame() {
        let mut ap = AutopilotState::new(None);
        let origin = MavMessage::GPS_GLOBAL_ORIGIN(c::GPS_GLOBAL_ORIGIN_DATA {
            latitude: 423_613_900,
            longitude: -710_905_600,
            altitude: 10_000,
            ..Default::default()
        });
        assert!(matches!(
            ap.on_message(0.0, &origin),
            Some(AutopilotEvent::Origin {
                from: "GPS_GLOBAL_ORIGIN",
                ..
            })
        ));
        let home = MavMessage::HOME_POSITION(c::HOME_POSITION_DATA {
            latitude: 0,
            longitude: 0,
            ..Default::default()
        });
        assert_eq!(ap.on_message(0.1, &home), None);
        let f = ap.frame.expect("frame");
        let g = f.to_geodetic(&Vector3::zeros());
        assert!((g.lat_deg - 42.36139).abs() < 1e-6 && (g.alt_m - 10.0).abs() < 1e-6);
    }
}
