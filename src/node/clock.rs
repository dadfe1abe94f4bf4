//! The autopilot's time base, seen from the companion computer (pure: local times are inputs).
//!
//! Model: t_autopilot = r (t_local − o), with the rate r (autopilot seconds per local second) and
//! the offset o estimated from the autopilot's stamped messages. A real PX4 runs at r = 1 (give or
//! take crystal drift); PX4 SITL in lockstep runs slower than the wall clock (0.99x in flight,
//! 0.72-0.89x while booting or idle, measured) and its rate changes with the load, so r is
//! estimated, not assumed.
//!
//! - Offset: every sample gives o_i = t_local,i − t_autopilot,i / r; transport latency only makes
//!   o_i larger, so o is the smallest o_i of the last [`WINDOW_S`] (a short window: a rate error
//!   moves the o_i, and the window bounds how long a stale minimum is kept).
//! - Rate: the slope of the estimated autopilot time over the last [`RATE_BASELINE_S`] of local
//!   time, smoothed ([`RATE_GAIN`]) and bounded to [[`RATE_MIN`], [`RATE_MAX`]].
//! - A step back of more than [`STEP_S`] (the autopilot rebooted) restarts the estimate (the rate
//!   is kept); a step forward is simply followed (the minimum takes it).
//!
//! TIMESYNC round trips, when available, give samples with half the round trip removed.

use std::collections::VecDeque;

/// Window of the offset's minimum, local s.
pub const WINDOW_S: f64 = 0.25;
/// Baseline of one rate measurement, local s.
pub const RATE_BASELINE_S: f64 = 1.0;
/// Weight of a new rate measurement.
pub const RATE_GAIN: f64 = 0.5;
/// Smallest rate believed (a lockstep simulator at half speed and a margin).
pub const RATE_MIN: f64 = 0.2;
/// Largest rate believed.
pub const RATE_MAX: f64 = 2.0;
/// A sample this far (autopilot s) behind the estimate means the autopilot's clock restarted.
pub const STEP_S: f64 = 1.0;
/// Samples kept in the window at most (the window is short; this bounds the memory).
const MAX_SAMPLES: usize = 256;

/// Maps local monotonic seconds to autopilot seconds (module docs).
#[derive(Debug, Clone)]
pub struct AutopilotClock {
    rate: f64,
    offset_s: Option<f64>,
    /// Recent samples (local s, autopilot s), oldest first.
    window: VecDeque<(f64, f64)>,
    /// (local s, estimated autopilot s) at the start of the current rate baseline.
    rate_ref: Option<(f64, f64)>,
    samples: u64,
    restarts: u64,
}

impl Default for AutopilotClock {
    fn default() -> Self {
        Self::new()
    }
}

impl AutopilotClock {
    /// No sample yet; rate 1.
    pub fn new() -> Self {
        Self {
            rate: 1.0,
            offset_s: None,
            window: VecDeque::with_capacity(MAX_SAMPLES),
            rate_ref: None,
            samples: 0,
            restarts: 0,
        }
    }

    /// Whether at least one sample arrived.
    pub fn is_synced(&self) -> bool {
        self.offset_s.is_some()
    }

    /// Samples taken.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// Times the autopilot's clock was seen to restart.
    pub fn restarts(&self) -> u64 {
        self.restarts
    }

    /// The estimated rate, autopilot s per local s.
    pub fn rate(&self) -> f64 {
        self.rate
    }

    /// The model's offset o (local s; t_autopilot = r (t_local − o)), once synced.
    pub fn offset_s(&self) -> Option<f64> {
        self.offset_s
    }

    /// A message stamped `t_autopilot_s` arrived at local time `t_local_s`.
    pub fn observe(&mut self, t_local_s: f64, t_autopilot_s: f64) {
        if !(t_local_s.is_finite() && t_autopilot_s.is_finite()) {
            return;
        }
        if let Some(pred) = self.to_autopilot(t_local_s) {
            if t_autopilot_s < pred - STEP_S {
                self.window.clear();
                self.offset_s = None;
                self.rate_ref = None;
                self.restarts += 1;
            }
        }
        self.samples += 1;
        if self.window.len() == MAX_SAMPLES {
            self.window.pop_front();
        }
        self.window.push_back((t_local_s, t_autopilot_s));
        while self
            .window
            .front()
            .is_some_and(|&(l, _)| t_local_s - l > WINDOW_S)
        {
            self.window.pop_front();
        }
        self.offset_s = self.window_offset();
        let Some(pred_now) = self.to_autopilot(t_local_s) else {
            return;
        };
        match self.rate_ref {
            None => self.rate_ref = Some((t_local_s, pred_now)),
            Some((l0, p0)) if t_local_s - l0 >= RATE_BASELINE_S => {
                let r = ((pred_now - p0) / (t_local_s - l0)).clamp(RATE_MIN, RATE_MAX);
                self.rate += RATE_GAIN * (r - self.rate);
                self.offset_s = self.window_offset();
                self.rate_ref = self.to_autopilot(t_local_s).map(|p| (t_local_s, p));
            }
            Some(_) => {}
        }
    }

    /// The smallest o_i of the window at the current rate.
    fn window_offset(&self) -> Option<f64> {
        self.window
            .iter()
            .map(|&(l, a)| l - a / self.rate)
            .reduce(f64::min)
    }

    /// A TIMESYNC round trip: sent at local `t_sent_s`, answered at autopilot `t_remote_s`,
    /// received at local `t_recv_s`.
    pub fn observe_roundtrip(&mut self, t_sent_s: f64, t_remote_s: f64, t_recv_s: f64) {
        let mid = 0.5 * (t_sent_s + t_recv_s);
        self.observe(mid, t_remote_s);
    }

    /// Autopilot time at local time `t_local_s` (None before the first sample).
    pub fn to_autopilot(&self, t_local_s: f64) -> Option<f64> {
        self.offset_s.map(|o| self.rate * (t_local_s - o))
    }

    /// Local time of autopilot time `t_autopilot_s` (None before the first sample).
    pub fn to_local(&self, t_autopilot_s: f64) -> Option<f64> {
        self.offset_s.map(|o| t_autopilot_s / self.rate + o)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic latency in [2, 12) ms.
    fn latency(i: u64) -> f64 {
        0.002 + 0.01 * ((i * 7919) % 13) as f64 / 13.0
    }

    #[test]
    fn given_jittery_latency_then_offset_is_the_smallest_delay() {
        let mut c = AutopilotClock::new();
        // Autopilot booted 100 s before the local clock's zero; latency 2..12 ms.
        for i in 0..100 {
            let t_ap = 100.0 + i as f64 * 0.02;
            c.observe(t_ap - 100.0 + latency(i), t_ap);
        }
        let err = c.to_autopilot(1.98).unwrap() - 101.98;
        assert!((-0.0025..=0.0).contains(&err), "err {err}");
        let back = c.to_local(c.to_autopilot(1.5).unwrap()).unwrap();
        assert!((back - 1.5).abs() < 1e-9);
    }

    #[test]
    fn given_no_sample_then_not_synced() {
        let c = AutopilotClock::new();
        assert!(!c.is_synced());
        assert_eq!(c.to_autopilot(1.0), None);
    }

    /// The largest |estimate − truth| over local times `t0..t1`, sampled every 10 ms, of a clock
    /// fed at 50 Hz by an autopilot whose time is `ap(t_local)`.
    fn worst_error(
        c: &mut AutopilotClock,
        ap: impl Fn(f64) -> f64,
        t0: f64,
        t1: f64,
        k: &mut u64,
    ) -> f64 {
        let mut worst: f64 = 0.0;
        let mut t = t0;
        let mut next_msg = t0;
        while t < t1 {
            if t >= next_msg {
                // Stamped now, arrives after the latency.
                let lat = latency(*k);
                *k += 1;
                c.observe(t + lat, ap(t));
                next_msg += 0.02;
            }
            if let Some(est) = c.to_autopilot(t) {
                worst = worst.max((est - ap(t)).abs());
            }
            t += 0.01;
        }
        worst
    }

    #[test]
    fn given_a_lockstep_clock_at_half_to_full_speed_then_the_estimate_follows_within_a_few_ms() {
        // Given autopilots whose clock runs at 0.5x, 0.7x, 0.99x and 1.0x the local clock
        for rate in [0.5, 0.7, 0.99, 1.0] {
            let mut c = AutopilotClock::new();
            let mut k = 0;
            let ap = |t: f64| 3.0 + rate * t;
            // When it has watched for 5 s
            let _ = worst_error(&mut c, ap, 0.0, 5.0, &mut k);
            // Then over the next 20 s the estimate is within 20 ms of the truth (latency 2-12 ms)
            let w = worst_error(&mut c, ap, 5.0, 25.0, &mut k);
            assert!(w < 0.02, "rate {rate}: worst error {w}");
            assert!((c.rate() - rate).abs() < 0.01, "rate {rate}: {}", c.rate());
        }
    }

    #[test]
    fn given_the_rate_changes_from_boot_to_flight_then_the_error_stays_far_below_a_stale_timeout() {
        // Given a SITL clock at 0.72x while booting that runs at 0.99x from local 10 s on (the
        // measured extremes), and back to 0.8x at 20 s
        let ap = |t: f64| {
            if t < 10.0 {
                0.72 * t
            } else if t < 20.0 {
                7.2 + 0.99 * (t - 10.0)
            } else {
                7.2 + 9.9 + 0.8 * (t - 20.0)
            }
        };
        let mut c = AutopilotClock::new();
        let mut k = 0;
        // Then the estimate never strays by more than 0.1 s (the state-stale timeout is 0.5 s)
        let w = worst_error(&mut c, ap, 0.0, 30.0, &mut k);
        assert!(w < 0.1, "worst error {w}");
    }

    #[test]
    fn given_the_autopilot_reboots_then_the_new_time_base_is_taken_within_a_window() {
        let mut c = AutopilotClock::new();
        let mut k = 0;
        let _ = worst_error(&mut c, |t| 500.0 + t, 0.0, 5.0, &mut k);
        assert!((c.to_autopilot(5.0).unwrap() - 505.0).abs() < 0.02);
        // A reboot at local 5 s: its clock restarts at 0; the first sample restarts the estimate.
        let w = worst_error(&mut c, |t| t - 5.0, 5.0, 6.0, &mut k);
        assert_eq!(c.restarts(), 1);
        assert!(w < 0.05, "from the first sample after the reboot on: {w}");
        let w = worst_error(&mut c, |t| t - 5.0, 6.0, 15.0, &mut k);
        assert!(w < 0.02, "after the reboot: {w}");
    }

    #[test]
    fn given_a_gap_then_the_estimate_runs_on_at_the_rate() {
        // A real gap is not hidden: with no message, autopilot time still advances (at the
        // estimated rate), so the age of the last state grows and the stale failsafe can fire.
        let mut c = AutopilotClock::new();
        let mut k = 0;
        let _ = worst_error(&mut c, |t| 0.7 * t, 0.0, 10.0, &mut k);
        let a = c.to_autopilot(10.0).unwrap();
        let b = c.to_autopilot(11.0).unwrap();
        assert!((b - a - 0.7).abs() < 0.01, "{}", b - a);
    }
}
