//! The autopilot's time base, seen from the companion computer (pure: local times are inputs).
//!
//! Every timestamped autopilot message gives a sample d = t_local − t_autopilot; transport
//! latency only makes d larger, so the offset is the smallest recent d. The minimum leaks upward
//! slowly (`LEAK_S_PER_S`) so that a clock drift or a reboot is followed. TIMESYNC round trips,
//! when available, give samples with half the round trip removed.

/// Upward leak of the minimum, s per s (covers crystal drift of about 100 ppm).
const LEAK_S_PER_S: f64 = 1e-4;

/// Maps local monotonic seconds to autopilot seconds.
#[derive(Debug, Clone, Copy, Default)]
pub struct AutopilotClock {
    offset_s: Option<f64>,
    last_local_s: f64,
    samples: u64,
}

impl AutopilotClock {
    /// No sample yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Whether at least one sample arrived.
    pub fn is_synced(&self) -> bool {
        self.offset_s.is_some()
    }

    /// Samples taken.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// A message stamped `t_autopilot_s` arrived at local time `t_local_s`.
    pub fn observe(&mut self, t_local_s: f64, t_autopilot_s: f64) {
        let d = t_local_s - t_autopilot_s;
        if !d.is_finite() {
            return;
        }
        self.samples += 1;
        self.offset_s = Some(match self.offset_s {
            None => d,
            Some(o) => {
                let leaked = o + LEAK_S_PER_S * (t_local_s - self.last_local_s).max(0.0);
                leaked.min(d)
            }
        });
        self.last_local_s = t_local_s;
    }

    /// A TIMESYNC round trip: sent at local `t_sent_s`, answered at autopilot `t_remote_s`,
    /// received at local `t_recv_s`.
    pub fn observe_roundtrip(&mut self, t_sent_s: f64, t_remote_s: f64, t_recv_s: f64) {
        let mid = 0.5 * (t_sent_s + t_recv_s);
        self.observe(mid, t_remote_s);
    }

    /// Autopilot time at local time `t_local_s` (None before the first sample).
    pub fn to_autopilot(&self, t_local_s: f64) -> Option<f64> {
        self.offset_s.map(|o| t_local_s - o)
    }

    /// Local time of autopilot time `t_autopilot_s` (None before the first sample).
    pub fn to_local(&self, t_autopilot_s: f64) -> Option<f64> {
        self.offset_s.map(|o| t_autopilot_s + o)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn given_jittery_latency_then_offset_is_the_smallest_delay() {
        let mut c = AutopilotClock::new();
        // Autopilot booted 100 s before the local clock's zero; latency 2..12 ms.
        for i in 0..100 {
            let t_ap = 100.0 + i as f64 * 0.02;
            let latency = 0.002 + 0.01 * ((i * 7919) % 13) as f64 / 13.0;
            c.observe(t_ap - 100.0 + latency, t_ap);
        }
        let err = c.to_autopilot(1.0).unwrap() - 101.0;
        assert!((-0.0025..=0.0).contains(&err), "err {err}");
        assert!((c.to_local(101.0).unwrap() - 1.0 - (-err)).abs() < 1e-12);
    }

    #[test]
    fn given_no_sample_then_not_synced() {
        let c = AutopilotClock::new();
        assert!(!c.is_synced());
        assert_eq!(c.to_autopilot(1.0), None);
    }
}
