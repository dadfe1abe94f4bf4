//! The PX4 offboard handshake, as a pure state machine (time is an input).
//!
//! PX4 refuses OFFBOARD (and arming in it) until a setpoint stream has been live for a while
//! (seen on real PX4 SITL here: about 1 s of SET_ATTITUDE_TARGET at 50 Hz). So:
//! 1. stream setpoints for `prestream_s` (the caller streams from the first tick);
//! 2. send DO_SET_MODE(OFFBOARD) and wait for its COMMAND_ACK;
//! 3. send COMPONENT_ARM_DISARM(1) and wait for its COMMAND_ACK;
//! 4. done when a HEARTBEAT shows armed and OFFBOARD.
//!
//! Every command is retried up to `max_attempts` times, `ack_timeout_s` apart;
//! MAV_RESULT_TEMPORARILY_REJECTED (stream not yet accepted) is retried too; DENIED, FAILED or
//! UNSUPPORTED end the handshake with a clear reason, as does running out of attempts.

use serde::Serialize;

/// PX4 main mode number of OFFBOARD (custom_mode byte 2).
pub const PX4_MAIN_MODE_OFFBOARD: u8 = 6;
/// PX4 main mode number of AUTO (custom_mode byte 2).
pub const PX4_MAIN_MODE_AUTO: u8 = 4;
/// PX4 AUTO sub mode LOITER (hold).
pub const PX4_AUTO_SUB_LOITER: u8 = 3;
/// PX4 AUTO sub mode LAND.
pub const PX4_AUTO_SUB_LAND: u8 = 6;

/// PX4 custom_mode decoded: (main mode, sub mode).
pub fn px4_modes(custom_mode: u32) -> (u8, u8) {
    (
        ((custom_mode >> 16) & 0xff) as u8,
        ((custom_mode >> 24) & 0xff) as u8,
    )
}

/// A command the shell must send (as COMMAND_LONG).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum HandshakeCommand {
    /// MAV_CMD_DO_SET_MODE with param1 = custom mode enabled, param2 = 6 (OFFBOARD).
    SetOffboard,
    /// MAV_CMD_COMPONENT_ARM_DISARM with param1 = 1.
    Arm,
}

/// Result code of a COMMAND_ACK, reduced to what the handshake needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AckResult {
    /// MAV_RESULT_ACCEPTED.
    Accepted,
    /// MAV_RESULT_TEMPORARILY_REJECTED.
    TemporarilyRejected,
    /// MAV_RESULT_DENIED.
    Denied,
    /// MAV_RESULT_UNSUPPORTED.
    Unsupported,
    /// MAV_RESULT_FAILED or anything else.
    Failed,
    /// MAV_RESULT_IN_PROGRESS: keep waiting.
    InProgress,
}

/// Where the handshake is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "phase", rename_all = "snake_case")]
pub enum HandshakePhase {
    /// Streaming setpoints before asking.
    Prestream,
    /// Waiting for the ACK of a command.
    Waiting {
        /// The command in flight.
        command: HandshakeCommand,
        /// Attempt number, from 1.
        attempt: u32,
    },
    /// Both commands accepted; waiting for the HEARTBEAT to confirm.
    Confirming,
    /// Armed in OFFBOARD.
    Done,
    /// Gave up.
    Failed {
        /// The command that failed.
        command: HandshakeCommand,
        /// Last result (None: no answer).
        result: Option<AckResult>,
        /// Attempts made.
        attempts: u32,
    },
}

/// The handshake state machine.
#[derive(Debug, Clone)]
pub struct OffboardHandshake {
    prestream_s: f64,
    ack_timeout_s: f64,
    max_attempts: u32,
    started_s: Option<f64>,
    sent_s: f64,
    phase: HandshakePhase,
    last_result: Option<AckResult>,
}

impl OffboardHandshake {
    /// New handshake; `prestream_s` of setpoints before asking, `ack_timeout_s` between tries.
    pub fn new(prestream_s: f64, ack_timeout_s: f64, max_attempts: u32) -> Self {
        Self {
            prestream_s,
            ack_timeout_s,
            max_attempts: max_attempts.max(1),
            started_s: None,
            sent_s: f64::NEG_INFINITY,
            phase: HandshakePhase::Prestream,
            last_result: None,
        }
    }

    /// Current phase.
    pub fn phase(&self) -> HandshakePhase {
        self.phase
    }

    /// Whether the vehicle is armed in OFFBOARD.
    pub fn is_done(&self) -> bool {
        self.phase == HandshakePhase::Done
    }

    /// Back to the start.
    pub fn reset(&mut self) {
        self.started_s = None;
        self.sent_s = f64::NEG_INFINITY;
        self.phase = HandshakePhase::Prestream;
        self.last_result = None;
    }

    /// Advances with time; returns a command to send now, if any.
    pub fn update(&mut self, now_s: f64) -> Option<HandshakeCommand> {
        let started = *self.started_s.get_or_insert(now_s);
        match self.phase {
            HandshakePhase::Prestream if now_s - started >= self.prestream_s => {
                self.send(now_s, HandshakeCommand::SetOffboard, 1)
            }
            HandshakePhase::Waiting { command, attempt }
                if now_s - self.sent_s >= self.ack_timeout_s =>
            {
                if attempt >= self.max_attempts {
                    self.phase = HandshakePhase::Failed {
                        command,
                        result: self.last_result,
                        attempts: attempt,
                    };
                    None
                } else {
                    self.send(now_s, command, attempt + 1)
                }
            }
            _ => None,
        }
    }

    fn send(
        &mut self,
        now_s: f64,
        command: HandshakeCommand,
        attempt: u32,
    ) -> Option<HandshakeCommand> {
        self.phase = HandshakePhase::Waiting { command, attempt };
        self.sent_s = now_s;
        Some(command)
    }

    /// A COMMAND_ACK for `command` arrived.
    pub fn on_ack(&mut self, _now_s: f64, command: HandshakeCommand, result: AckResult) {
        let HandshakePhase::Waiting {
            command: waiting,
            attempt,
        } = self.phase
        else {
            return;
        };
        if waiting != command {
            return;
        }
        self.last_result = Some(result);
        match result {
            AckResult::Accepted => match command {
                HandshakeCommand::SetOffboard => {
                    // Attempt 0 with an expired timer: the next update sends attempt 1.
                    self.sent_s = f64::NEG_INFINITY;
                    self.last_result = None;
                    self.phase = HandshakePhase::Waiting {
                        command: HandshakeCommand::Arm,
                        attempt: 0,
                    };
                }
                HandshakeCommand::Arm => self.phase = HandshakePhase::Confirming,
            },
            AckResult::InProgress => {}
            // Retried at the next timeout (the stream may not be accepted yet).
            AckResult::TemporarilyRejected => {}
            AckResult::Denied | AckResult::Unsupported | AckResult::Failed => {
                self.phase = HandshakePhase::Failed {
                    command,
                    result: Some(result),
                    attempts: attempt,
                };
            }
        }
    }

    /// A HEARTBEAT from the autopilot: armed flag and PX4 custom mode.
    pub fn on_heartbeat(&mut self, armed: bool, custom_mode: u32) {
        let (main, _) = px4_modes(custom_mode);
        let offboard = main == PX4_MAIN_MODE_OFFBOARD;
        if armed && offboard && !matches!(self.phase, HandshakePhase::Failed { .. }) {
            self.phase = HandshakePhase::Done;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OFFBOARD_MODE: u32 = (PX4_MAIN_MODE_OFFBOARD as u32) << 16;

    #[test]
    fn given_stream_then_offboard_then_arm_then_done() {
        let mut h = OffboardHandshake::new(1.5, 0.5, 5);
        assert_eq!(h.update(0.0), None);
        assert_eq!(h.update(1.4), None, "streams first");
        assert_eq!(h.update(1.5), Some(HandshakeCommand::SetOffboard));
        h.on_ack(1.52, HandshakeCommand::SetOffboard, AckResult::Accepted);
        assert_eq!(h.update(1.53), Some(HandshakeCommand::Arm));
        h.on_ack(1.55, HandshakeCommand::Arm, AckResult::Accepted);
        assert_eq!(h.phase(), HandshakePhase::Confirming);
        h.on_heartbeat(false, OFFBOARD_MODE);
        assert!(!h.is_done());
        h.on_heartbeat(true, OFFBOARD_MODE);
        assert!(h.is_done());
    }

    #[test]
    fn given_temporarily_rejected_then_retried_until_accepted() {
        let mut h = OffboardHandshake::new(0.0, 0.5, 5);
        assert_eq!(h.update(0.0), Some(HandshakeCommand::SetOffboard));
        h.on_ack(0.0, HandshakeCommand::SetOffboard, AckResult::Accepted);
        assert_eq!(h.update(0.01), Some(HandshakeCommand::Arm));
        h.on_ack(0.02, HandshakeCommand::Arm, AckResult::TemporarilyRejected);
        assert_eq!(h.update(0.3), None, "waits for the retry period");
        assert_eq!(h.update(0.52), Some(HandshakeCommand::Arm));
        h.on_ack(0.55, HandshakeCommand::Arm, AckResult::Accepted);
        assert_eq!(h.phase(), HandshakePhase::Confirming);
    }

    #[test]
    fn given_denied_then_failed_with_reason() {
        let mut h = OffboardHandshake::new(0.0, 0.5, 5);
        h.update(0.0);
        h.on_ack(0.0, HandshakeCommand::SetOffboard, AckResult::Denied);
        assert!(matches!(
            h.phase(),
            HandshakePhase::Failed {
                command: HandshakeCommand::SetOffboard,
                result: Some(AckResult::Denied),
                ..
            }
        ));
        assert_eq!(h.update(10.0), None);
    }

    #[test]
    fn given_no_answer_then_bounded_retries_then_failed() {
        let mut h = OffboardHandshake::new(0.0, 0.5, 3);
        let mut sent = 0;
        let mut t = 0.0;
        while t < 10.0 {
            if h.update(t).is_some() {
                sent += 1;
            }
            t += 0.1;
        }
        assert_eq!(sent, 3);
        assert!(matches!(
            h.phase(),
            HandshakePhase::Failed {
                result: None,
                attempts: 3,
                ..
            }
        ));
    }

    #[test]
    fn px4_custom_mode_decoding() {
        let lh = ((PX4_AUTO_SUB_LOITER as u32) << 24) | ((PX4_MAIN_MODE_AUTO as u32) << 16);
        assert_eq!(px4_modes(lh), (PX4_MAIN_MODE_AUTO, PX4_AUTO_SUB_LOITER));
    }
}
