//! The telemetry rates the app needs, asked for and watched: MAV_CMD_SET_MESSAGE_INTERVAL for
//! LOCAL_POSITION_NED, ATTITUDE_QUATERNION and EXTENDED_SYS_STATE (PX4's onboard link streams
//! the position at about 29 Hz and the land detector not at all unless asked), and a monitor
//! that counts what arrives and says when a stream runs below what was asked.
//!
//! Pure: times are the shell's monotonic clock (the rates are measured on the computer's clock,
//! which is what the control loop lives on; an autopilot whose clock runs slow, as PX4 SITL's
//! lockstep clock does, delivers fewer messages per wall second than per autopilot second).

use super::link;
use crate::params::AppParams;
use mavlink::dialects::common::{self as c, MavMessage};

/// MAVLink message ids of the watched streams.
pub const LOCAL_POSITION_NED_ID: u32 = 32;
/// See [`LOCAL_POSITION_NED_ID`].
pub const ATTITUDE_QUATERNION_ID: u32 = 31;
/// See [`LOCAL_POSITION_NED_ID`].
pub const EXTENDED_SYS_STATE_ID: u32 = 245;

/// Width of the window a rate is measured over, s.
pub const RATE_WINDOW_S: f64 = 2.0;
/// Time after a request before its stream is judged, s.
pub const SETTLE_S: f64 = 2.0;
/// Requests per stream before the app flies with what it gets.
pub const MAX_REQUESTS: u32 = 3;
/// Time between two requests for a stream still below its rate, s.
pub const REQUEST_PERIOD_S: f64 = 3.0;

/// One watched stream.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamStatus {
    /// The message's name.
    pub name: &'static str,
    /// Its MAVLink id.
    pub message_id: u32,
    /// The rate asked for, Hz.
    pub requested_hz: f64,
    /// The rate over the last [`RATE_WINDOW_S`], Hz (None until a window has passed).
    pub measured_hz: Option<f64>,
    /// Requests sent.
    pub requests: u32,
    /// Shell time of the last request, s.
    last_request_s: Option<f64>,
    /// Start of the current counting window (shell s) and the messages counted in it.
    window_start_s: Option<f64>,
    window_count: u32,
    /// The "below its rate" warning is out (said again only after it recovered).
    warned: bool,
}

/// What [`RateMonitor::update`] asks of the shell.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RateStep {
    /// SET_MESSAGE_INTERVAL commands to send.
    pub requests: Vec<MavMessage>,
    /// Lines for the log (kind `rates`).
    pub events: Vec<String>,
}

/// Requests and watches the streams (module documentation).
#[derive(Debug, Clone)]
pub struct RateMonitor {
    streams: Vec<StreamStatus>,
    warn_ratio: f64,
    ap_sysid: u8,
}

/// MAV_CMD_SET_MESSAGE_INTERVAL for `message_id` at `hz` to `ap_sysid`.
pub fn interval_request(ap_sysid: u8, message_id: u32, hz: f64) -> MavMessage {
    let interval_us = (1e6 / hz).round() as f32;
    link::command_long(
        ap_sysid,
        c::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        0,
        [message_id as f32, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

impl RateMonitor {
    /// The streams of `app` (`app.*_rate_hz`; 0 leaves a stream as the autopilot has it and
    /// does not watch it).
    pub fn new(app: &AppParams) -> Self {
        let streams = [
            (
                "LOCAL_POSITION_NED",
                LOCAL_POSITION_NED_ID,
                app.position_rate_hz,
            ),
            (
                "ATTITUDE_QUATERNION",
                ATTITUDE_QUATERNION_ID,
                app.attitude_rate_hz,
            ),
            (
                "EXTENDED_SYS_STATE",
                EXTENDED_SYS_STATE_ID,
                app.land_state_rate_hz,
            ),
        ]
        .into_iter()
        .filter(|s| s.2 > 0.0)
        .map(|(name, message_id, requested_hz)| StreamStatus {
            name,
            message_id,
            requested_hz,
            measured_hz: None,
            requests: 0,
            last_request_s: None,
            window_start_s: None,
            window_count: 0,
            warned: false,
        })
        .collect();
        Self {
            streams,
            warn_ratio: app.rate_warn_ratio,
            ap_sysid: app.autopilot_sysid,
        }
    }

    /// Back to [`RateMonitor::new`].
    pub fn reset(&mut self) {
        for s in &mut self.streams {
            s.measured_hz = None;
            s.requests = 0;
            s.last_request_s = None;
            s.window_start_s = None;
            s.window_count = 0;
            s.warned = false;
        }
    }

    /// The watched streams.
    pub fn streams(&self) -> &[StreamStatus] {
        &self.streams
    }

    /// A message from the autopilot with this id arrived at shell time `t_s`.
    pub fn on_message(&mut self, t_s: f64, message_id: u32) {
        if let Some(s) = self.streams.iter_mut().find(|s| s.message_id == message_id) {
            let start = *s.window_start_s.get_or_insert(t_s);
            if t_s - start >= RATE_WINDOW_S {
                s.measured_hz = Some(f64::from(s.window_count) / (t_s - start));
                s.window_start_s = Some(t_s);
                s.window_count = 0;
            }
            s.window_count += 1;
        }
    }

    /// One step at shell time `t_s`; `heard`: the autopilot is heard (requests go out only
    /// then). A stream that has been silent for a whole window counts as 0 Hz.
    pub fn update(&mut self, t_s: f64, heard: bool) -> RateStep {
        let mut step = RateStep::default();
        if !heard {
            return step;
        }
        for s in &mut self.streams {
            // A stream that stopped: its rate is what arrived since the window opened.
            if let Some(start) = s.window_start_s {
                if t_s - start >= 2.0 * RATE_WINDOW_S {
                    s.measured_hz = Some(f64::from(s.window_count) / (t_s - start));
                    s.window_start_s = Some(t_s);
                    s.window_count = 0;
                }
            } else if s
                .last_request_s
                .is_some_and(|r| t_s - r >= SETTLE_S + RATE_WINDOW_S)
            {
                s.measured_hz = Some(0.0);
            }
            let judged = s.last_request_s.is_some_and(|r| t_s - r >= SETTLE_S);
            let low = s
                .measured_hz
                .is_some_and(|hz| hz < self.warn_ratio * s.requested_hz);
            let due = match s.last_request_s {
                None => true,
                Some(r) => {
                    judged && low && s.requests < MAX_REQUESTS && t_s - r >= REQUEST_PERIOD_S
                }
            };
            if due {
                s.requests += 1;
                s.last_request_s = Some(t_s);
                step.requests.push(interval_request(
                    self.ap_sysid,
                    s.message_id,
                    s.requested_hz,
                ));
                if s.requests == 1 {
                    step.events.push(format!(
                        "asking the autopilot for {} at {} Hz (SET_MESSAGE_INTERVAL)",
                        s.name, s.requested_hz
                    ));
                }
                continue;
            }
            if judged && low && !s.warned && s.requests >= MAX_REQUESTS {
                s.warned = true;
                step.events.push(format!(
                    "{} arrives at {:.1} Hz, asked for {} Hz ({} requests): {}",
                    s.name,
                    s.measured_hz.unwrap_or(0.0),
                    s.requested_hz,
                    s.requests,
                    consequence(s.message_id)
                ));
            } else if s.warned && !low {
                s.warned = false;
                step.events.push(format!(
                    "{} back at {:.1} Hz",
                    s.name,
                    s.measured_hz.unwrap_or(0.0)
                ));
            }
        }
        step
    }
}

/// What a slow stream costs, for the warning.
fn consequence(message_id: u32) -> &'static str {
    match message_id {
        EXTENDED_SYS_STATE_ID => {
            "PX4's land detector is unknown when stale; End disarms only on vision evidence"
        }
        LOCAL_POSITION_NED_ID => "the vehicle state is propagated further between messages",
        _ => "the camera poses are interpolated over longer gaps",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Params;

    fn monitor() -> RateMonitor {
        let p = Params::from_toml_str(Params::default_file_text(), "default.toml").expect("p");
        RateMonitor::new(&p.app)
    }

    fn interval_of(m: &MavMessage) -> (u32, f32) {
        match m {
            MavMessage::COMMAND_LONG(c) => {
                assert_eq!(c.command, c::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL);
                (c.param1 as u32, c.param2)
            }
            other => panic!("not a command: {other:?}"),
        }
    }

    #[test]
    fn given_the_autopilot_heard_then_each_stream_is_requested_once_at_its_rate() {
        let mut m = monitor();
        // Nothing before the autopilot is heard
        assert!(m.update(0.0, false).requests.is_empty());
        // Then one request per stream, with the interval in microseconds
        let s = m.update(0.1, true);
        let got: Vec<(u32, f32)> = s.requests.iter().map(interval_of).collect();
        assert_eq!(
            got,
            vec![
                (LOCAL_POSITION_NED_ID, 20_000.0),
                (ATTITUDE_QUATERNION_ID, 10_000.0),
                (EXTENDED_SYS_STATE_ID, 200_000.0)
            ]
        );
        assert_eq!(s.events.len(), 3);
        // And not again while the streams arrive at their rates
        let mut t = 0.1;
        while t < 20.0 {
            t += 0.01;
            m.on_message(t, ATTITUDE_QUATERNION_ID);
            if ((t * 100.0).round() as i64) % 2 == 0 {
                m.on_message(t, LOCAL_POSITION_NED_ID);
            }
            if ((t * 100.0).round() as i64) % 20 == 0 {
                m.on_message(t, EXTENDED_SYS_STATE_ID);
            }
            let s = m.update(t, true);
            assert!(s.requests.is_empty() && s.events.is_empty(), "{t}: {s:?}");
        }
        let hz: Vec<f64> = m.streams().iter().map(|s| s.measured_hz.unwrap()).collect();
        assert!(
            (hz[0] - 50.0).abs() < 2.0 && (hz[1] - 100.0).abs() < 2.0,
            "{hz:?}"
        );
    }

    #[test]
    fn given_a_stream_below_its_rate_then_it_is_asked_again_then_a_warning_once() {
        // Given an autopilot that ignores the request for EXTENDED_SYS_STATE (never sent) and
        // sends the position at 29 Hz
        let mut m = monitor();
        let mut requests = 0;
        let mut warnings = Vec::new();
        let mut t = 0.0;
        while t < 30.0 {
            t += 0.01;
            m.on_message(t, ATTITUDE_QUATERNION_ID);
            if ((t * 100.0).round() as i64) % 3 == 0 {
                m.on_message(t, LOCAL_POSITION_NED_ID);
            }
            let s = m.update(t, true);
            requests += s
                .requests
                .iter()
                .filter(|r| interval_of(r).0 != ATTITUDE_QUATERNION_ID)
                .count();
            warnings.extend(s.events.into_iter().filter(|e| e.contains("arrives at")));
        }
        // Then both are asked MAX_REQUESTS times, and each is warned about once, with its rate
        assert_eq!(requests, 2 * MAX_REQUESTS as usize);
        assert_eq!(warnings.len(), 2, "{warnings:?}");
        assert!(warnings
            .iter()
            .any(|w| w.starts_with("LOCAL_POSITION_NED arrives at 33")
                || w.starts_with("LOCAL_POSITION_NED arrives at 32")
                || w.starts_with("LOCAL_POSITION_NED arrives at 34")));
        assert!(warnings
            .iter()
            .any(|w| w.starts_with("EXTENDED_SYS_STATE arrives at 0.0") && w.contains("land")));
    }
}
