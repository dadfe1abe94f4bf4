//! Frame-to-setpoint latency of the networked app: from a camera frame's arrival (the source
//! handed it over) to the first SET_ATTITUDE_TARGET sent after the node took its measurement.
//! The shell feeds the instants (time is an input); the tracker keeps the per-frame split for the
//! log and the flight's quantiles for the report.
//!
//! Split of one frame: `detect` = arrival -> the pipeline finished (queue in the mailbox and
//! detection), `handover` = finished -> the control loop took the measurement, `control` = taken
//! -> the setpoint that used it was sent (the node's tick, encoding, the send).

use crate::log::records::LatencyRecord;
use crate::vision::worker::FrameTiming;
use serde::Serialize;
use std::time::Instant;

/// Frames waiting for their setpoint at most (a stream of measurements with no setpoints, e.g.
/// before the handshake, keeps only the newest).
const MAX_PENDING: usize = 16;
/// Per-frame totals kept for the quantiles (about 9 hours at 30 frames/s).
const MAX_SAMPLES: usize = 1 << 20;

/// The flight's frame-to-setpoint latency.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LatencySummary {
    /// Frames whose measurement reached a setpoint.
    pub frames: usize,
    /// Median, ms.
    pub p50_ms: f64,
    /// 99th percentile, ms.
    pub p99_ms: f64,
    /// Largest, ms.
    pub max_ms: f64,
}

/// Tracks measurements from their frame's arrival to the setpoint that used them.
#[derive(Debug, Clone)]
pub struct LatencyTracker {
    pending: Vec<(FrameTiming, Instant)>,
    total_ms: Vec<f64>,
}

impl Default for LatencyTracker {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyTracker {
    /// An empty tracker (its buffers allocated once here).
    pub fn new() -> Self {
        Self {
            pending: Vec::with_capacity(MAX_PENDING),
            total_ms: Vec::with_capacity(4096),
        }
    }

    /// Forgets everything.
    pub fn reset(&mut self) {
        self.pending.clear();
        self.total_ms.clear();
    }

    /// The control loop took a frame's measurement at `taken`.
    pub fn taken(&mut self, timing: FrameTiming, taken: Instant) {
        if self.pending.len() == MAX_PENDING {
            self.pending.remove(0);
        }
        self.pending.push((timing, taken));
    }

    /// A SET_ATTITUDE_TARGET left at `sent`: every frame taken before it is done; their records
    /// are appended to `out`.
    pub fn setpoint_sent(&mut self, sent: Instant, out: &mut Vec<LatencyRecord>) {
        let ms = |a: Instant, b: Instant| b.saturating_duration_since(a).as_secs_f64() * 1e3;
        for (t, taken) in self.pending.drain(..) {
            let total_ms = ms(t.arrived, sent);
            if self.total_ms.len() < MAX_SAMPLES {
                self.total_ms.push(total_ms);
            }
            out.push(LatencyRecord {
                frame_id: t.frame_id,
                detect_ms: ms(t.arrived, t.detected),
                handover_ms: ms(t.detected, taken),
                control_ms: ms(taken, sent),
                total_ms,
                search: Some(t.search),
                fallback: t.fallback,
            });
        }
    }

    /// The quantiles so far (`None` before the first frame reached a setpoint).
    pub fn summary(&self) -> Option<LatencySummary> {
        if self.total_ms.is_empty() {
            return None;
        }
        let mut v = self.total_ms.clone();
        v.sort_by(f64::total_cmp);
        let q = |p: f64| {
            let pos = p * (v.len() - 1) as f64;
            let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
            v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
        };
        Some(LatencySummary {
            frames: v.len(),
            p50_ms: q(0.5),
            p99_ms: q(0.99),
            max_ms: v[v.len() - 1],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn timing(id: u64, arrived: Instant, detect_ms: u64) -> FrameTiming {
        FrameTiming {
            frame_id: id,
            arrived,
            detected: arrived + Duration::from_millis(detect_ms),
            search: crate::vision::SearchKind::Crop,
            fallback: false,
        }
    }

    /// Given two frames taken before one setpoint and a third after it, when the setpoints are
    /// sent, then each frame is closed by the first setpoint after it was taken, with its split
    /// adding up to its total.
    #[test]
    fn given_frames_when_setpoints_leave_then_each_is_closed_by_the_first_after_it() {
        let t0 = Instant::now();
        let ms = Duration::from_millis;
        let mut tr = LatencyTracker::new();
        let mut recs = vec![];
        tr.taken(timing(1, t0, 3), t0 + ms(4));
        tr.taken(timing(2, t0 + ms(1), 2), t0 + ms(4));
        tr.setpoint_sent(t0 + ms(5), &mut recs);
        tr.setpoint_sent(t0 + ms(15), &mut recs);
        tr.taken(timing(3, t0 + ms(20), 2), t0 + ms(30));
        tr.setpoint_sent(t0 + ms(31), &mut recs);
        let ids: Vec<u64> = recs.iter().map(|r| r.frame_id).collect();
        assert_eq!(ids, vec![1, 2, 3]);
        for (r, total) in recs.iter().zip([5.0, 4.0, 11.0]) {
            assert!((r.total_ms - total).abs() < 1e-9, "{r:?}");
            assert!((r.detect_ms + r.handover_ms + r.control_ms - r.total_ms).abs() < 1e-9);
        }
        assert!((recs[2].handover_ms - 8.0).abs() < 1e-9);
        let s = tr.summary().unwrap();
        assert_eq!(s.frames, 3);
        assert!((s.p50_ms - 5.0).abs() < 1e-9 && (s.max_ms - 11.0).abs() < 1e-9);
    }

    /// Given measurements with no setpoint (before the handshake), when more than the pending
    /// bound arrive, then only the newest wait and nothing is counted before a setpoint.
    #[test]
    fn given_no_setpoints_when_frames_pile_up_then_only_the_newest_wait() {
        let t0 = Instant::now();
        let mut tr = LatencyTracker::new();
        for k in 0..(MAX_PENDING as u64 + 5) {
            tr.taken(timing(k, t0, 1), t0 + Duration::from_millis(2));
        }
        assert_eq!(tr.summary(), None);
        let mut recs = vec![];
        tr.setpoint_sent(t0 + Duration::from_millis(3), &mut recs);
        assert_eq!(recs.len(), MAX_PENDING);
        assert_eq!(recs[0].frame_id, 5);
        tr.reset();
        assert_eq!(tr.summary(), None);
    }
}
