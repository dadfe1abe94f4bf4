//! The companion computer's local (wall) clock against the simulated autopilot's clock, for the
//! in-process lockstep campaign: real PX4 SITL's lockstep `time_boot_ms` runs slower than the
//! wall clock (0.99x in flight, 0.72-0.89x booting or idle, measured), so a companion that
//! assumes autopilot time = its own drifts. Model: local = offset + autopilot / rate, with the
//! rate (autopilot s per local s) uniform in `[autopilot.clock_rate_min, clock_rate_max]` and
//! the offset uniform in `[0, local_clock_offset_max_s]`, both drawn from ChaCha stream 6 of the
//! seed; constant over a run. Pure: times are inputs.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::scenario::Scenario;

/// The local clock of one run (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalClock {
    /// Autopilot seconds per local second.
    pub rate: f64,
    /// Local time at the autopilot's boot, s.
    pub offset_s: f64,
}

impl LocalClock {
    /// The identity (local = autopilot time).
    pub const LOCKSTEP: LocalClock = LocalClock {
        rate: 1.0,
        offset_s: 0.0,
    };

    /// The clock of `scenario` for `seed`; the identity without an `[autopilot]` section.
    pub fn of(scenario: &Scenario, seed: u64) -> Self {
        let Some(ap) = &scenario.autopilot else {
            return Self::LOCKSTEP;
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(6);
        let u: f64 = rng.random_range(0.0..=1.0);
        let v: f64 = rng.random_range(0.0..=1.0);
        Self {
            rate: ap.clock_rate_min + (ap.clock_rate_max - ap.clock_rate_min) * u,
            offset_s: ap.local_clock_offset_max_s * v,
        }
    }

    /// Local time at autopilot time `autopilot_s`.
    pub fn local_s(&self, autopilot_s: f64) -> f64 {
        self.offset_s + autopilot_s / self.rate
    }

    /// Autopilot time at local time `local_s`.
    pub fn autopilot_s(&self, local_s: f64) -> f64 {
        (local_s - self.offset_s) * self.rate
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Given a clock, when a local time is mapped to autopilot time and back, then it is the
    /// same; a local second is `rate` autopilot seconds.
    #[test]
    fn local_and_autopilot_time_map_both_ways() {
        let c = LocalClock {
            rate: 0.85,
            offset_s: 123.0,
        };
        assert!((c.autopilot_s(c.local_s(7.5)) - 7.5).abs() < 1e-12);
        assert!((c.autopilot_s(c.local_s(1.0) + 1.0) - 1.85).abs() < 1e-12);
        assert_eq!(c.local_s(0.0), 123.0);
    }
}
