//! The vehicle's state from the autopilot's telemetry (LOCAL_POSITION_NED +
//! ATTITUDE_QUATERNION), one block for both shells (networked `fly` and the in-process
//! campaign), and the camera pose samples it yields.
//!
//! PX4 streams the attitude several times faster than the position (about 145 Hz and 29 Hz on
//! its offboard link). A frame's exposure falls between position messages, where a held position
//! is off by v · Δt (3 cm at 1 m/s and 30 ms, seen as a sawtooth in the vision error). So every
//! attitude message yields a pose sample at its own time with the position carried forward with
//! the reported velocity, `p(t_att) = p(t_pos) + v (t_att − t_pos)`, and the pose history
//! interpolates between these dense samples (and carries the newest one with its velocity and
//! body rates up to `vision.max_pose_gap_s`).
//!
//! The position may be smoothed (`app.position_smoothing_s` = τ > 0): a complementary filter
//! on the reported velocity, p̂ ← p̂⁻ + α (p − p̂⁻) with p̂⁻ = p̂ + v Δt and α = Δt / (τ + Δt),
//! so the white noise of each LOCAL_POSITION_NED (a few cm per sample at 50 Hz) does not reach
//! the controller's position error, the End test or the vision measurements undamped. A sample
//! farther than [`SMOOTHING_SNAP_M`] from the prediction, or after a gap, is taken as it is (an
//! estimator reset is not smeared over τ).

use crate::lander::VehicleState;
use crate::vision::VehiclePose;
use mavlink::dialects::common::{ATTITUDE_QUATERNION_DATA, LOCAL_POSITION_NED_DATA};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// Longest carry-forward of a position with its velocity, s: beyond it the attitude sample is
/// not turned into a pose (the position stream has stopped).
pub const MAX_CARRY_S: f64 = 0.1;

/// A position this far from the smoothed prediction is taken as it is, m.
pub const SMOOTHING_SNAP_M: f64 = 0.3;

/// The newest vehicle state from telemetry. Pure: times are the messages' own.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleTelemetry {
    /// Time of the newest position, s of autopilot time (NaN before the first).
    pub t_pos_s: f64,
    /// Position, local NED, m.
    pub p_ned_m: Vector3<f64>,
    /// Velocity, local NED, m/s.
    pub v_ned_mps: Vector3<f64>,
    /// Attitude (FRD → NED).
    pub q_ned_frd: UnitQuaternion<f64>,
    /// Body rates (FRD), rad/s.
    pub w_frd_radps: Vector3<f64>,
    /// Time of the newest attitude, s (NaN before the first).
    pub t_att_s: f64,
    /// Time constant τ of the position smoothing, s (0: the positions as reported).
    pub position_smoothing_s: f64,
}

impl Default for VehicleTelemetry {
    fn default() -> Self {
        Self {
            t_pos_s: f64::NAN,
            p_ned_m: Vector3::zeros(),
            v_ned_mps: Vector3::zeros(),
            q_ned_frd: UnitQuaternion::identity(),
            w_frd_radps: Vector3::zeros(),
            t_att_s: f64::NAN,
            position_smoothing_s: 0.0,
        }
    }
}

impl VehicleTelemetry {
    /// Whether a position has been received.
    pub fn has_position(&self) -> bool {
        self.t_pos_s.is_finite()
    }

    /// LOCAL_POSITION_NED: the new position and velocity; returns the pose sample at its time.
    pub fn on_local_position(&mut self, p: &LOCAL_POSITION_NED_DATA) -> Option<VehiclePose> {
        let t_s = f64::from(p.time_boot_ms) * 1e-3;
        let p_meas = Vector3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z));
        let dt_s = t_s - self.t_pos_s;
        let tau = self.position_smoothing_s;
        self.p_ned_m = if tau > 0.0 && dt_s > 0.0 && dt_s <= MAX_CARRY_S {
            let pred = self.p_ned_m + self.v_ned_mps * dt_s;
            if (p_meas - pred).norm() <= SMOOTHING_SNAP_M {
                pred + (p_meas - pred) * (dt_s / (tau + dt_s))
            } else {
                p_meas
            }
        } else {
            p_meas
        };
        self.t_pos_s = t_s;
        self.v_ned_mps = Vector3::new(f64::from(p.vx), f64::from(p.vy), f64::from(p.vz));
        Some(self.pose_at(self.t_pos_s))
    }

    /// ATTITUDE_QUATERNION: the new attitude (a quaternion far from unit norm is ignored);
    /// returns the pose sample at its time, the position carried forward with the velocity
    /// (none before the first position or when that is older than [`MAX_CARRY_S`]).
    pub fn on_attitude(&mut self, a: &ATTITUDE_QUATERNION_DATA) -> Option<VehiclePose> {
        let q = Quaternion::new(
            f64::from(a.q1),
            f64::from(a.q2),
            f64::from(a.q3),
            f64::from(a.q4),
        );
        if !(q.norm() > 0.5) {
            return None;
        }
        self.q_ned_frd = UnitQuaternion::from_quaternion(q);
        let w = Vector3::new(
            f64::from(a.rollspeed),
            f64::from(a.pitchspeed),
            f64::from(a.yawspeed),
        );
        self.w_frd_radps = if w.iter().all(|x| x.is_finite()) {
            w
        } else {
            Vector3::zeros()
        };
        self.t_att_s = f64::from(a.time_boot_ms) * 1e-3;
        let dt = self.t_att_s - self.t_pos_s;
        (self.has_position() && dt.abs() <= MAX_CARRY_S).then(|| self.pose_at(self.t_att_s))
    }

    /// The pose at `t_s` (near the newest position): position carried with the velocity,
    /// newest attitude.
    fn pose_at(&self, t_s: f64) -> VehiclePose {
        VehiclePose {
            t_s,
            p_ned_m: self.p_ned_m + self.v_ned_mps * (t_s - self.t_pos_s),
            v_ned_mps: self.v_ned_mps,
            q_ned_frd: self.q_ned_frd,
            w_frd_radps: self.w_frd_radps,
        }
    }

    /// The state for the flight core at autopilot time `now_s`, once a position arrived: the
    /// position propagated from its message to `now_s` with the reported velocity, by at most
    /// [`MAX_CARRY_S`] (PX4 streams it at 29-50 Hz, the control loop runs at its own rate:
    /// without it the controller sees a position up to a period old, 3.5 cm at 1 m/s and 29 Hz);
    /// `t_s` stays the message's time, so that a stopped stream is still seen as stale.
    pub fn state_at(&self, now_s: f64) -> Option<VehicleState> {
        let dt = (now_s - self.t_pos_s).clamp(0.0, MAX_CARRY_S);
        self.has_position().then(|| VehicleState {
            t_s: self.t_pos_s,
            p_ned_m: self.p_ned_m + self.v_ned_mps * dt,
            v_ned_mps: self.v_ned_mps,
            q_ned_frd: self.q_ned_frd,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn given_a_position_then_the_state_is_propagated_to_the_tick_but_not_beyond_the_carry() {
        // Given a position at 1.000 s, 1 m/s north
        let mut t = VehicleTelemetry::default();
        assert!(t.state_at(1.0).is_none());
        t.on_local_position(&pos(1000, 2.0, 1.0));
        // At a tick 30 ms later: 3 cm further, still dated by the message
        let s = t.state_at(1.03).expect("state");
        assert!((s.p_ned_m.x - 2.03).abs() < 1e-6 && s.t_s == 1.0);
        // Long after (the stream stopped): carried at most MAX_CARRY_S, and stale by its time
        let s = t.state_at(5.0).expect("state");
        assert!((s.p_ned_m.x - (2.0 + MAX_CARRY_S)).abs() < 1e-6 && s.t_s == 1.0);
        // A tick before the message (clock jitter): not propagated backwards
        assert!((t.state_at(0.99).expect("state").p_ned_m.x - 2.0).abs() < 1e-9);
    }

    #[test]
    fn given_smoothing_when_positions_are_noisy_then_the_noise_is_damped_and_a_jump_is_taken() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        // Given 2 cm white noise on a vehicle moving north at 1 m/s, 50 Hz
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let n = Normal::new(0.0, 0.02).unwrap();
        let run = |tau: f64, rng: &mut rand_chacha::ChaCha8Rng| {
            let mut t = VehicleTelemetry {
                position_smoothing_s: tau,
                ..VehicleTelemetry::default()
            };
            let mut sq = 0.0;
            for k in 0..500u32 {
                let truth = 0.02 * f64::from(k);
                t.on_local_position(&pos(1000 + 20 * k, (truth + n.sample(rng)) as f32, 1.0));
                if k >= 50 {
                    sq += (t.p_ned_m.x - truth).powi(2);
                }
            }
            (sq / 450.0).sqrt()
        };
        let (raw, smoothed) = (run(0.0, &mut rng), run(0.1, &mut rng));
        // When smoothed with tau = 0.1 s: alpha = 1/6, the white noise's sigma falls by
        // sqrt(alpha / (2 - alpha)) = 0.30 (0.6 cm), with no lag on the constant velocity
        // Then (0.45: room for the sample's spread)
        assert!(smoothed < 0.45 * raw, "{smoothed} vs {raw}");
        // And a jump beyond SMOOTHING_SNAP_M (an estimator reset) is taken as it is
        let mut t = VehicleTelemetry {
            position_smoothing_s: 0.1,
            ..VehicleTelemetry::default()
        };
        t.on_local_position(&pos(1000, 0.0, 0.0));
        t.on_local_position(&pos(1020, 1.0, 0.0));
        assert!((t.p_ned_m.x - 1.0).abs() < 1e-6);
    }

    fn pos(t_ms: u32, x: f32, vx: f32) -> LOCAL_POSITION_NED_DATA {
        LOCAL_POSITION_NED_DATA {
            time_boot_ms: t_ms,
            x,
            y: 0.0,
            z: -1.0,
            vx,
            vy: 0.0,
            vz: 0.0,
        }
    }

    fn att(t_ms: u32) -> ATTITUDE_QUATERNION_DATA {
        ATTITUDE_QUATERNION_DATA {
            time_boot_ms: t_ms,
            q1: 1.0,
            ..Default::default()
        }
    }

    #[test]
    fn given_attitude_between_positions_then_position_is_carried_with_velocity() {
        // Given a position at 1.000 s moving north at 2 m/s
        let mut t = VehicleTelemetry::default();
        assert!(t.on_attitude(&att(990)).is_none(), "no position yet");
        let p0 = t.on_local_position(&pos(1000, 5.0, 2.0)).unwrap();
        assert_eq!(p0.t_s, 1.0);
        // When an attitude arrives 20 ms later
        let p = t.on_attitude(&att(1020)).unwrap();
        // Then the pose sample is at 1.020 s, 4 cm further north
        assert!((p.t_s - 1.02).abs() < 1e-9);
        assert!((p.p_ned_m.x - 5.04).abs() < 1e-6, "{}", p.p_ned_m.x);
        // and the core's state keeps the position's own time.
        assert_eq!(t.state_at(1.0).unwrap().t_s, 1.0);
    }

    #[test]
    fn given_stale_position_then_attitude_gives_no_pose() {
        let mut t = VehicleTelemetry::default();
        t.on_local_position(&pos(1000, 0.0, 1.0));
        assert!(t.on_attitude(&att(1200)).is_none());
        let bad = ATTITUDE_QUATERNION_DATA {
            time_boot_ms: 1001,
            ..Default::default()
        };
        assert!(t.on_attitude(&bad).is_none(), "zero quaternion ignored");
    }
}
