//! Vehicle pose history: the pose at a frame's exposure time, interpolated between the two
//! nearest poses (position lerp, attitude slerp) in a bounded ring.

use nalgebra::{UnitQuaternion, Vector3};
use std::collections::VecDeque;

/// One vehicle pose sample (autopilot time base).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehiclePose {
    /// Time of validity, s of autopilot time.
    pub t_s: f64,
    /// Body origin in local NED, m.
    pub p_ned_m: Vector3<f64>,
    /// Body velocity in local NED, m/s (carries the position across short gaps).
    pub v_ned_mps: Vector3<f64>,
    /// Rotation of body FRD vectors into NED.
    pub q_ned_frd: UnitQuaternion<f64>,
    /// Body angular rate (FRD), rad/s (carries the attitude across short gaps).
    pub w_frd_radps: Vector3<f64>,
}

/// Why no pose could be given at a time.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum PoseLookupError {
    /// No pose was ever pushed.
    #[error("pose history is empty")]
    Empty,
    /// The time lies outside the kept poses by more than the allowed gap.
    #[error(
        "no vehicle pose near t = {t_s:.4} s: kept poses span [{first_s:.4}, {last_s:.4}] s, \
         allowed gap {max_gap_s} s"
    )]
    OutOfRange {
        /// Requested time, s.
        t_s: f64,
        /// Oldest kept pose, s.
        first_s: f64,
        /// Newest kept pose, s.
        last_s: f64,
        /// Largest allowed extrapolation, s.
        max_gap_s: f64,
    },
}

/// Bounded, time-ordered history of vehicle poses. Pure: time is an input.
#[derive(Debug, Clone)]
pub struct PoseHistory {
    poses: VecDeque<VehiclePose>,
    capacity: usize,
    max_gap_s: f64,
}

impl PoseHistory {
    /// A history keeping at most `capacity` (>= 2) poses; lookups may extrapolate by at most
    /// `max_gap_s` outside the kept span (position carried with the nearest pose's velocity,
    /// attitude held).
    pub fn new(capacity: usize, max_gap_s: f64) -> Self {
        let capacity = capacity.max(2);
        Self {
            poses: VecDeque::with_capacity(capacity),
            capacity,
            max_gap_s,
        }
    }

    /// Forgets every pose (keeps the capacity).
    pub fn clear(&mut self) {
        self.poses.clear();
    }

    /// Number of poses kept.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// Whether no pose is kept.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Replaces the content with `other`'s, reusing this history's buffer (no allocation
    /// when the capacities match).
    pub fn copy_from(&mut self, other: &PoseHistory) {
        self.poses.clear();
        self.poses.extend(other.poses.iter().copied());
        self.capacity = other.capacity;
        self.max_gap_s = other.max_gap_s;
    }

    /// Adds a pose. Poses must come in time order: one older than (or as old as) the newest kept
    /// is ignored (returns false). The oldest pose is dropped when the history is full.
    pub fn push(&mut self, pose: VehiclePose) -> bool {
        if !pose.t_s.is_finite() || self.poses.back().is_some_and(|b| pose.t_s <= b.t_s) {
            return false;
        }
        if self.poses.len() == self.capacity {
            self.poses.pop_front();
        }
        self.poses.push_back(pose);
        true
    }

    /// The pose at `t_s`: linear interpolation of the position and slerp of the attitude between
    /// the two kept poses around `t_s`; within `max_gap_s` outside the span, the nearest pose
    /// with its position carried by its velocity, `p + v (t − t_pose)`.
    pub fn at(&self, t_s: f64) -> Result<VehiclePose, PoseLookupError> {
        let (first, last) = match (self.poses.front(), self.poses.back()) {
            (Some(f), Some(l)) => (*f, *l),
            _ => return Err(PoseLookupError::Empty),
        };
        let out_of_range = || PoseLookupError::OutOfRange {
            t_s,
            first_s: first.t_s,
            last_s: last.t_s,
            max_gap_s: self.max_gap_s,
        };
        if !t_s.is_finite() {
            return Err(out_of_range());
        }
        if t_s <= first.t_s {
            return if first.t_s - t_s <= self.max_gap_s {
                Ok(first.carried_to(t_s))
            } else {
                Err(out_of_range())
            };
        }
        if t_s >= last.t_s {
            return if t_s - last.t_s <= self.max_gap_s {
                Ok(last.carried_to(t_s))
            } else {
                Err(out_of_range())
            };
        }
        // First pose strictly after t (exists: t < last.t).
        let i = self.poses.partition_point(|p| p.t_s <= t_s);
        let (a, b) = (self.poses[i - 1], self.poses[i]);
        if b.t_s - a.t_s > 2.0 * self.max_gap_s {
            // A hole in the history (pose stream paused): interpolating across it is a guess.
            return Err(out_of_range());
        }
        let s = (t_s - a.t_s) / (b.t_s - a.t_s);
        let q = a
            .q_ned_frd
            .try_slerp(&b.q_ned_frd, s, 1e-12)
            .unwrap_or(if s < 0.5 { a.q_ned_frd } else { b.q_ned_frd });
        Ok(VehiclePose {
            t_s,
            p_ned_m: a.p_ned_m.lerp(&b.p_ned_m, s),
            v_ned_mps: a.v_ned_mps.lerp(&b.v_ned_mps, s),
            q_ned_frd: q,
            w_frd_radps: a.w_frd_radps.lerp(&b.w_frd_radps, s),
        })
    }
}

impl VehiclePose {
    /// This pose moved to `t_s` at its velocity and body rate:
    /// `p + v Δt`, `q ⊗ exp(ω Δt)` (ω in FRD).
    pub fn carried_to(&self, t_s: f64) -> VehiclePose {
        let dt = t_s - self.t_s;
        VehiclePose {
            t_s,
            p_ned_m: self.p_ned_m + self.v_ned_mps * dt,
            q_ned_frd: self.q_ned_frd * UnitQuaternion::from_scaled_axis(self.w_frd_radps * dt),
            ..*self
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(t: f64, n: f64, yaw: f64) -> VehiclePose {
        VehiclePose {
            t_s: t,
            p_ned_m: Vector3::new(n, 0.0, -1.0),
            v_ned_mps: Vector3::zeros(),
            q_ned_frd: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
            w_frd_radps: Vector3::zeros(),
        }
    }

    #[test]
    fn interpolates_lerp_and_slerp() {
        let mut h = PoseHistory::new(4, 0.05);
        assert_eq!(h.at(0.0), Err(PoseLookupError::Empty));
        assert!(h.push(pose(0.0, 0.0, 0.0)));
        assert!(h.push(pose(0.1, 1.0, 0.2)));
        let p = h.at(0.025).unwrap();
        assert!((p.p_ned_m.x - 0.25).abs() < 1e-12);
        assert!((p.q_ned_frd.euler_angles().2 - 0.05).abs() < 1e-12);
        // Held within the gap, refused beyond.
        assert!((h.at(0.14).unwrap().p_ned_m.x - 1.0).abs() < 1e-12);
        assert!(matches!(h.at(0.2), Err(PoseLookupError::OutOfRange { .. })));
        assert!(matches!(
            h.at(f64::NAN),
            Err(PoseLookupError::OutOfRange { .. })
        ));
    }

    #[test]
    fn given_moving_pose_when_extrapolated_then_position_follows_velocity() {
        // Given one pose at 1 s moving east at 2 m/s
        let mut h = PoseHistory::new(4, 0.05);
        h.push(VehiclePose {
            v_ned_mps: Vector3::new(0.0, 2.0, 0.0),
            ..pose(1.0, 0.0, 0.0)
        });
        // When asked 30 ms later and 10 ms earlier
        // Then the position moved 6 cm east, and 2 cm west
        assert!((h.at(1.03).unwrap().p_ned_m.y - 0.06).abs() < 1e-12);
        assert!((h.at(0.99).unwrap().p_ned_m.y + 0.02).abs() < 1e-12);
    }

    #[test]
    fn given_yawing_pose_when_extrapolated_then_attitude_follows_body_rate() {
        // Given a level pose yawing at 1 rad/s
        let mut h = PoseHistory::new(4, 0.05);
        h.push(VehiclePose {
            w_frd_radps: Vector3::new(0.0, 0.0, 1.0),
            ..pose(1.0, 0.0, 0.0)
        });
        // When asked 40 ms later, then the yaw is 0.04 rad
        let yaw = h.at(1.04).unwrap().q_ned_frd.euler_angles().2;
        assert!((yaw - 0.04).abs() < 1e-12, "{yaw}");
    }

    #[test]
    fn bounded_and_ordered() {
        let mut h = PoseHistory::new(3, 0.05);
        for k in 0..10 {
            assert!(h.push(pose(f64::from(k) * 0.01, f64::from(k), 0.0)));
        }
        assert_eq!(h.len(), 3);
        assert!(!h.push(pose(0.05, 0.0, 0.0)), "older pose ignored");
        assert!(matches!(h.at(0.0), Err(PoseLookupError::OutOfRange { .. })));
        assert!((h.at(0.075).unwrap().p_ned_m.x - 7.5).abs() < 1e-9);
    }

    #[test]
    fn hole_in_history_is_refused() {
        let mut h = PoseHistory::new(8, 0.05);
        h.push(pose(0.0, 0.0, 0.0));
        h.push(pose(1.0, 1.0, 0.0));
        assert!(matches!(h.at(0.5), Err(PoseLookupError::OutOfRange { .. })));
    }
}
