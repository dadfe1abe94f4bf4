//! V4L2 driver buffer timestamps as exposure times (pure: the timestamps and clocks are
//! inputs).
//!
//! OpenCV's V4L2 backend answers `CAP_PROP_POS_MSEC` with the dequeued buffer's `timestamp`
//! in ms (`1000 tv_sec + tv_usec / 1000`, `cap_v4l.cpp`; 0 before the first frame). The V4L2
//! drivers the app meets (uvcvideo by default, most CSI drivers) take it from
//! `CLOCK_MONOTONIC` (`V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC`), the clock behind Rust's `Instant`
//! on Linux. The frame's age is then `monotonic now − buffer time`, and its exposure on the
//! app's clock its arrival minus that age. A stamp that is absent (0, negative, not finite),
//! older than [`BUFFER_MAX_AGE_S`], ahead of the clock by more than [`BUFFER_MAX_LEAD_S`] (a
//! driver on `CLOCK_REALTIME`, or another clock), or not later than the previous frame's is
//! not used: that frame falls back to arrival − `camera.capture_latency_s`, and the first
//! fallback is told once.

/// A buffer older than this at its arrival is implausible, s.
pub const BUFFER_MAX_AGE_S: f64 = 0.5;
/// A buffer stamped this far after the clock's now is implausible, s (rounding of the ms).
pub const BUFFER_MAX_LEAD_S: f64 = 0.002;

/// Where one frame's exposure time came from.
#[derive(Debug, Clone, PartialEq)]
pub enum ExposureSource {
    /// The driver's buffer timestamp; its age at arrival, s.
    Buffer {
        /// Arrival minus buffer time, s.
        age_s: f64,
    },
    /// Arrival minus the configured latency; why the buffer time was not used.
    Arrival {
        /// Why.
        reason: String,
    },
}

/// Maps buffer timestamps to exposure times, remembering the previous stamp and whether the
/// fallback was told.
#[derive(Debug, Clone, Default)]
pub struct BufferClock {
    last_buffer_s: Option<f64>,
    told: bool,
    buffer_frames: u64,
}

impl BufferClock {
    /// A clock that has seen no frame.
    pub fn new() -> Self {
        Self::default()
    }

    /// The exposure time of a frame that arrived at `t_arrival_s` (app clock) when the
    /// monotonic clock read `monotonic_now_s`, whose buffer says `buffer_ms` (None: the
    /// backend gave none); `latency_s` is the fallback's. Returns the time, where it came
    /// from, and a line to log the first time the buffer time is not used.
    pub fn exposure(
        &mut self,
        buffer_ms: Option<f64>,
        monotonic_now_s: f64,
        t_arrival_s: f64,
        latency_s: f64,
    ) -> (f64, ExposureSource, Option<String>) {
        let verdict = match buffer_ms {
            None => Err("the backend gave no buffer timestamp".to_string()),
            Some(ms) if !ms.is_finite() || ms <= 0.0 => {
                Err(format!("no buffer timestamp (CAP_PROP_POS_MSEC = {ms})"))
            }
            Some(ms) => {
                let b = ms * 1e-3;
                let age = monotonic_now_s - b;
                if age > BUFFER_MAX_AGE_S {
                    Err(format!(
                        "the buffer timestamp is {age:.3} s old at arrival (above {BUFFER_MAX_AGE_S} s: not CLOCK_MONOTONIC?)"
                    ))
                } else if age < -BUFFER_MAX_LEAD_S {
                    Err(format!(
                        "the buffer timestamp is {:.3} s ahead of CLOCK_MONOTONIC (the driver stamps another clock?)",
                        -age
                    ))
                } else if self.last_buffer_s.is_some_and(|l| b <= l) {
                    Err("the buffer timestamp did not advance from the previous frame's".into())
                } else {
                    self.last_buffer_s = Some(b);
                    Ok(age.max(0.0))
                }
            }
        };
        match verdict {
            Ok(age_s) => {
                self.buffer_frames += 1;
                (t_arrival_s - age_s, ExposureSource::Buffer { age_s }, None)
            }
            Err(reason) => {
                let notice = (!self.told).then(|| {
                    format!(
                        "camera: V4L2 buffer timestamp not used ({reason}); exposure = arrival - camera.capture_latency_s ({latency_s} s) for such frames (told once)"
                    )
                });
                self.told = true;
                (
                    t_arrival_s - latency_s,
                    ExposureSource::Arrival { reason },
                    notice,
                )
            }
        }
    }

    /// Frames dated by their buffer timestamp so far.
    pub fn buffer_frames(&self) -> u64 {
        self.buffer_frames
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn given_fresh_monotonic_buffer_stamps_then_exposure_is_arrival_minus_their_age() {
        // Given a buffer stamped 30 ms before the monotonic now, arriving at 10 s app time.
        let mut c = BufferClock::new();
        let (t, src, notice) = c.exposure(Some(5_000.0), 5.030, 10.0, 0.05);
        assert!((t - 9.970).abs() < 1e-9, "{t}");
        assert!(matches!(src, ExposureSource::Buffer { age_s } if (age_s - 0.030).abs() < 1e-9));
        assert_eq!(notice, None);
        // The next one, 33 ms later; a stamp rounded 1 ms ahead of the clock counts as age 0.
        let (t, _, _) = c.exposure(Some(5_033.0), 5.050, 10.02, 0.05);
        assert!((t - 10.003).abs() < 1e-9, "{t}");
        let (t, src, _) = c.exposure(Some(5_051.0), 5.050, 10.03, 0.05);
        assert_eq!((t, src), (10.03, ExposureSource::Buffer { age_s: 0.0 }));
        assert_eq!(c.buffer_frames(), 3);
    }

    #[test]
    fn given_absent_or_implausible_stamps_then_arrival_minus_latency_and_told_once() {
        let mut c = BufferClock::new();
        // Absent (OpenCV says 0 before the first frame, or no backend value).
        let (t, src, notice) = c.exposure(Some(0.0), 5.0, 10.0, 0.05);
        assert_eq!(t, 9.95);
        assert!(matches!(src, ExposureSource::Arrival { .. }));
        assert!(notice.unwrap().contains("not used"));
        let (_, _, notice) = c.exposure(None, 5.0, 10.0, 0.05);
        assert_eq!(notice, None, "told once");
        // A realtime-clock stamp (1.7e12 ms) is far ahead of a monotonic now; an old one.
        for ms in [1.7e12, 1_000.0, f64::NAN, -3.0] {
            let (t, src, _) = c.exposure(Some(ms), 5.0, 10.0, 0.05);
            assert_eq!(t, 9.95, "{ms}");
            assert!(matches!(src, ExposureSource::Arrival { .. }), "{ms}");
        }
        // A stamp that does not advance.
        let mut c = BufferClock::new();
        assert!(matches!(
            c.exposure(Some(4_990.0), 5.0, 10.0, 0.05).1,
            ExposureSource::Buffer { .. }
        ));
        let (t, src, notice) = c.exposure(Some(4_990.0), 5.01, 10.01, 0.05);
        assert!((t - 9.96).abs() < 1e-9);
        assert!(matches!(src, ExposureSource::Arrival { reason } if reason.contains("advance")));
        assert!(notice.is_some());
    }
}
