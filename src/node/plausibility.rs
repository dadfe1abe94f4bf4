//! Plausible vehicle state: a LOCAL_POSITION_NED that jumps against the previous state is not
//! flown on (pure: the previous state and the new sample in, a verdict out; time is the
//! messages' own).
//!
//! A position is plausible when it is within `0.5 a dt² + margin` of the previous one carried
//! forward with its velocity (`a`: `app.state_gate_accel_mps2`, more than the vehicle can
//! do; `margin`: `app.state_gate_pos_margin_m`, above the estimator's noise), and its velocity
//! within `a dt + app.state_gate_vel_margin_mps` of the previous one. A sample older than the
//! newest one is implausible too. An ATTITUDE_QUATERNION is plausible when it turned from the
//! previous one by at most `r dt + margin` (`app.state_gate_att_rate_dps`, beyond what the
//! vehicle can turn; `app.state_gate_att_margin_deg`, 30: in two of the recorded campaign
//! flights, truck seed 3 and static seed 5, the simulated vehicle turns 18-21 degrees within
//! one 10 ms period when its feet hit the deck). A rejected attitude is not flown on (the
//! controller's attitude-lag prediction and the camera poses use the previous one); as it has
//! no stale failsafe behind it, an attitude jump that persists is the estimator's reset (PX4
//! resets its yaw in flight, on GPS or magnetometer yaw) and taken, before or in flight.
//!
//! A rejected sample leaves the state as it was: if the jump persists, the state goes stale and
//! the flight core's stale-state failsafe hands the vehicle back to PX4 (which flies on its own
//! estimate, right in both cases: PX4's own estimator reset, or an impostor). LOCAL_POSITION_NED
//! and ATTITUDE_QUATERNION carry no reset counter (MAVLink common; ODOMETRY has one), so a
//! reset is told from a glitch by persistence: rejected samples that agree with one another
//! (each plausible against the one before) for `app.state_gate_persist_s`, with no accepted
//! sample between them, are the estimator's new state. Before the flight (PX4 resets its
//! estimate on the ground when it starts fusing GPS, or reboots) that new state is taken
//! (re-anchored, logged); in flight it is not, and the stale failsafe hands back.

use super::telemetry::VehicleTelemetry;
use crate::params::AppParams;
use mavlink::dialects::common::{ATTITUDE_QUATERNION_DATA, LOCAL_POSITION_NED_DATA};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::Serialize;

/// A sample this much newer than the last accepted one is taken as it is (the stream had
/// stopped; the stale failsafe has fired in flight by then), s.
pub const MAX_GATE_GAP_S: f64 = 1.0;

/// What the gate says of one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GateVerdict {
    /// Plausible: take it.
    Accept,
    /// A jump that persisted before the flight: take it as the estimator's new state.
    Reanchor {
        /// How far it was from the old state, m.
        jump: f64,
    },
    /// A jump: do not fly on it.
    Reject {
        /// How far it was from the prediction, m.
        error: f64,
        /// The plausible bound it exceeded, m.
        bound: f64,
        /// The first rejection after an accepted sample (log it).
        first: bool,
    },
}

/// The gate's counters, for the report.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct GateStatus {
    /// Positions rejected as jumps.
    pub rejected_positions: u64,
    /// Persistent jumps taken as the estimator's reset before the flight.
    pub reanchors: u64,
    /// Attitudes rejected as jumps.
    pub rejected_attitudes: u64,
    /// Persistent attitude jumps taken as the estimator's reset.
    pub attitude_resets: u64,
}

#[derive(Debug, Clone, Copy)]
struct AttSample {
    t_s: f64,
    q_ned_frd: UnitQuaternion<f64>,
}

#[derive(Debug, Clone, Copy)]
struct PosSample {
    t_s: f64,
    p_ned_m: Vector3<f64>,
    v_ned_mps: Vector3<f64>,
}

/// A run of rejected samples that agree with one another, since `since_s`.
#[derive(Debug, Clone, Copy)]
struct Candidate<S> {
    since_s: f64,
    last: S,
}

/// The plausibility gate (module documentation).
#[derive(Debug, Clone)]
pub struct StateGate {
    accel_mps2: f64,
    pos_margin_m: f64,
    vel_margin_mps: f64,
    persist_s: f64,
    pos_candidate: Option<Candidate<PosSample>>,
    pos_rejecting: bool,
    att_rate_radps: f64,
    att_margin_rad: f64,
    att_candidate: Option<Candidate<AttSample>>,
    att_rejecting: bool,
    status: GateStatus,
}

impl StateGate {
    /// A gate with the app's bounds (validated params).
    pub fn new(app: &AppParams) -> Self {
        Self {
            accel_mps2: app.state_gate_accel_mps2,
            pos_margin_m: app.state_gate_pos_margin_m,
            vel_margin_mps: app.state_gate_vel_margin_mps,
            persist_s: app.state_gate_persist_s,
            pos_candidate: None,
            pos_rejecting: false,
            att_rate_radps: app.state_gate_att_rate_radps,
            att_margin_rad: app.state_gate_att_margin_rad,
            att_candidate: None,
            att_rejecting: false,
            status: GateStatus::default(),
        }
    }

    /// Back to nothing seen.
    pub fn reset(&mut self) {
        self.pos_candidate = None;
        self.pos_rejecting = false;
        self.att_candidate = None;
        self.att_rejecting = false;
        self.status = GateStatus::default();
    }

    /// The counters.
    pub fn status(&self) -> GateStatus {
        self.status
    }

    /// Position error of `new` against `old` carried with its velocity, and its plausible
    /// bound (m; a velocity jump is reported as its ratio times the position bound); `(0, 1)`
    /// when too far apart in time to compare, infinite when older.
    fn pos_jump(&self, old: &PosSample, new: &PosSample) -> (f64, f64) {
        let dt = new.t_s - old.t_s;
        if dt > MAX_GATE_GAP_S {
            return (0.0, 1.0);
        }
        if !(dt >= 0.0) {
            return (f64::INFINITY, 0.0);
        }
        let e_p = (new.p_ned_m - (old.p_ned_m + old.v_ned_mps * dt)).norm();
        let b_p = 0.5 * self.accel_mps2 * dt * dt + self.pos_margin_m;
        let e_v = (new.v_ned_mps - old.v_ned_mps).norm();
        let b_v = self.accel_mps2 * dt + self.vel_margin_mps;
        (e_p.max(e_v / b_v * b_p), b_p)
    }

    /// A LOCAL_POSITION_NED against the telemetry's newest position; `may_reanchor`: before
    /// the flight (a persistent jump is taken as the estimator's reset).
    pub fn check_position(
        &mut self,
        prev: &VehicleTelemetry,
        p: &LOCAL_POSITION_NED_DATA,
        may_reanchor: bool,
    ) -> GateVerdict {
        let new = PosSample {
            t_s: f64::from(p.time_boot_ms) * 1e-3,
            p_ned_m: Vector3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z)),
            v_ned_mps: Vector3::new(f64::from(p.vx), f64::from(p.vy), f64::from(p.vz)),
        };
        if !prev.has_position() {
            return GateVerdict::Accept;
        }
        let old = PosSample {
            t_s: prev.t_pos_s,
            p_ned_m: prev.p_ned_m,
            v_ned_mps: prev.v_ned_mps,
        };
        let mut run = Run {
            candidate: self.pos_candidate,
            rejecting: self.pos_rejecting,
        };
        let v = run.judge(
            &old,
            new,
            |a, b| self.pos_jump(a, b),
            |x| x.t_s,
            self.persist_s,
            may_reanchor,
            |a, b| (b.p_ned_m - a.p_ned_m).norm(),
        );
        (self.pos_candidate, self.pos_rejecting) = (run.candidate, run.rejecting);
        self.count(v);
        v
    }

    /// Rotation of `new` from `old` and its plausible bound (rad); `(0, 1)` when too far
    /// apart in time to compare, infinite when older.
    fn att_jump(&self, old: &AttSample, new: &AttSample) -> (f64, f64) {
        let dt = new.t_s - old.t_s;
        if dt > MAX_GATE_GAP_S {
            return (0.0, 1.0);
        }
        if !(dt >= 0.0) {
            return (f64::INFINITY, 0.0);
        }
        (
            old.q_ned_frd.angle_to(&new.q_ned_frd),
            self.att_rate_radps * dt + self.att_margin_rad,
        )
    }

    /// An ATTITUDE_QUATERNION against the telemetry's newest attitude (a quaternion far from
    /// unit norm is left to the telemetry, which ignores it). A persistent jump is taken as
    /// the estimator's reset, before or in flight (module documentation).
    pub fn check_attitude(
        &mut self,
        prev: &VehicleTelemetry,
        a: &ATTITUDE_QUATERNION_DATA,
    ) -> GateVerdict {
        let q = Quaternion::new(
            f64::from(a.q1),
            f64::from(a.q2),
            f64::from(a.q3),
            f64::from(a.q4),
        );
        if !(q.norm() > 0.5) || !prev.t_att_s.is_finite() {
            return GateVerdict::Accept;
        }
        let new = AttSample {
            t_s: f64::from(a.time_boot_ms) * 1e-3,
            q_ned_frd: UnitQuaternion::from_quaternion(q),
        };
        let old = AttSample {
            t_s: prev.t_att_s,
            q_ned_frd: prev.q_ned_frd,
        };
        let mut run = Run {
            candidate: self.att_candidate,
            rejecting: self.att_rejecting,
        };
        let v = run.judge(
            &old,
            new,
            |a, b| self.att_jump(a, b),
            |x| x.t_s,
            self.persist_s,
            true,
            |a, b| a.q_ned_frd.angle_to(&b.q_ned_frd),
        );
        (self.att_candidate, self.att_rejecting) = (run.candidate, run.rejecting);
        match v {
            GateVerdict::Reanchor { .. } => self.status.attitude_resets += 1,
            GateVerdict::Reject { .. } => self.status.rejected_attitudes += 1,
            GateVerdict::Accept => {}
        }
        v
    }

    fn count(&mut self, v: GateVerdict) {
        match v {
            GateVerdict::Reanchor { .. } => self.status.reanchors += 1,
            GateVerdict::Reject { .. } => self.status.rejected_positions += 1,
            GateVerdict::Accept => {}
        }
    }
}

/// The run of rejected samples of one stream.
struct Run<S> {
    candidate: Option<Candidate<S>>,
    rejecting: bool,
}

impl<S: Copy> Run<S> {
    /// Judges `new` against the last accepted `old`. A sample that agrees with the current run
    /// of rejected ones and is nearer to it than to `old` belongs to the run (however long ago
    /// `old` was: its bound grows with the time since, and a persistent jump must not become
    /// plausible just by lasting); else one that agrees with `old` is accepted (and ends the
    /// run); else it starts a new run.
    #[allow(clippy::too_many_arguments)]
    fn judge(
        &mut self,
        old: &S,
        new: S,
        jump: impl Fn(&S, &S) -> (f64, f64),
        t_s: impl Fn(&S) -> f64,
        persist_s: f64,
        may_reanchor: bool,
        magnitude: impl Fn(&S, &S) -> f64,
    ) -> GateVerdict {
        let (error, bound) = jump(old, &new);
        let in_run = self
            .candidate
            .map(|c| (c.since_s, jump(&c.last, &new)))
            .filter(|(_, (e, b))| *e <= *b && !(error <= *e))
            .map(|(since, _)| since);
        if in_run.is_none() && error <= bound {
            self.candidate = None;
            self.rejecting = false;
            return GateVerdict::Accept;
        }
        let since_s = in_run.unwrap_or(t_s(&new));
        self.candidate = Some(Candidate { since_s, last: new });
        if t_s(&new) - since_s >= persist_s && may_reanchor {
            self.candidate = None;
            self.rejecting = false;
            return GateVerdict::Reanchor {
                jump: magnitude(old, &new),
            };
        }
        let first = !self.rejecting;
        self.rejecting = true;
        GateVerdict::Reject {
            error,
            bound,
            first,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Params;

    fn gate() -> StateGate {
        StateGate::new(&Params::defaults().expect("defaults").app)
    }

    fn pos(t_ms: u32, x: f32, z: f32, vx: f32) -> LOCAL_POSITION_NED_DATA {
        LOCAL_POSITION_NED_DATA {
            time_boot_ms: t_ms,
            x,
            y: 0.0,
            z,
            vx,
            vy: 0.0,
            vz: 0.0,
        }
    }

    /// Feeds a position through the gate into the telemetry as the node does.
    fn feed(
        g: &mut StateGate,
        tm: &mut VehicleTelemetry,
        p: &LOCAL_POSITION_NED_DATA,
        pre: bool,
    ) -> GateVerdict {
        let v = g.check_position(tm, p, pre);
        if !matches!(v, GateVerdict::Reject { .. }) {
            tm.on_local_position(p);
        }
        v
    }

    #[test]
    fn given_a_smooth_flight_then_every_sample_is_accepted() {
        // Given a vehicle accelerating at 8 m/s^2 north, positions at 30 Hz with 2 cm noise
        let (mut g, mut tm) = (gate(), VehicleTelemetry::default());
        for k in 0..300u32 {
            let t = f64::from(k) / 30.0;
            let noise = if k % 2 == 0 { 0.02 } else { -0.02 };
            let x = 0.5 * 8.0 * t * t + noise;
            let p = pos(
                (t * 1000.0).round() as u32,
                x as f32,
                -1.0,
                (8.0 * t) as f32,
            );
            // Then none is rejected
            assert_eq!(
                feed(&mut g, &mut tm, &p, false),
                GateVerdict::Accept,
                "k {k}"
            );
        }
        assert_eq!(g.status(), GateStatus::default());
    }

    #[test]
    fn given_interleaved_spoofed_positions_3_m_high_then_all_rejected_and_the_real_ones_kept() {
        // Given a hovering vehicle at z = -1 m, 30 Hz
        let (mut g, mut tm) = (gate(), VehicleTelemetry::default());
        feed(&mut g, &mut tm, &pos(1000, 0.0, -1.0, 0.0), false);
        for k in 1..100u32 {
            let t = 1000 + k * 33;
            // When a spoofed sample 3 m higher comes between every two real ones, in flight
            let spoof = feed(&mut g, &mut tm, &pos(t + 10, 0.0, -4.0, 0.0), false);
            assert!(matches!(spoof, GateVerdict::Reject { .. }), "{spoof:?}");
            // Then the real ones are still accepted and the state never moved
            assert_eq!(
                feed(&mut g, &mut tm, &pos(t + 20, 0.0, -1.0, 0.0), false),
                GateVerdict::Accept
            );
            assert!((tm.p_ned_m.z + 1.0).abs() < 1e-6);
        }
        assert_eq!(g.status().rejected_positions, 99);
        assert_eq!(g.status().reanchors, 0);
    }

    #[test]
    fn given_a_persistent_jump_then_reanchored_before_the_flight_but_never_in_flight() {
        // Given a vehicle on the ground, and PX4's estimate then stepping 3 m (a reset)
        for before_flight in [true, false] {
            let (mut g, mut tm) = (gate(), VehicleTelemetry::default());
            feed(&mut g, &mut tm, &pos(1000, 0.0, 0.0, 0.0), before_flight);
            let mut verdicts = vec![];
            for k in 1..=30u32 {
                verdicts.push(feed(
                    &mut g,
                    &mut tm,
                    &pos(1000 + k * 33, 3.0, 0.0, 0.0),
                    before_flight,
                ));
            }
            let first = verdicts[0];
            assert!(
                matches!(first, GateVerdict::Reject { first: true, .. }),
                "{first:?}"
            );
            if before_flight {
                // Then, after app.state_gate_persist_s of agreeing samples, the new state is taken
                let k = verdicts
                    .iter()
                    .position(|v| matches!(v, GateVerdict::Reanchor { .. }))
                    .expect("re-anchored");
                assert!((15..=17).contains(&k), "after {k} samples");
                assert!(matches!(verdicts[k + 1], GateVerdict::Accept));
                assert!((tm.p_ned_m.x - 3.0).abs() < 1e-6);
            } else {
                // In flight it is never taken: the state stays old (and goes stale)
                assert!(verdicts
                    .iter()
                    .all(|v| matches!(v, GateVerdict::Reject { .. })));
                assert_eq!(tm.p_ned_m.x, 0.0);
                assert_eq!(tm.t_pos_s, 1.0);
            }
        }
    }

    #[test]
    fn given_an_older_sample_then_rejected() {
        let (mut g, mut tm) = (gate(), VehicleTelemetry::default());
        feed(&mut g, &mut tm, &pos(2000, 0.0, 0.0, 0.0), false);
        assert!(matches!(
            feed(&mut g, &mut tm, &pos(1990, 0.0, 0.0, 0.0), false),
            GateVerdict::Reject { .. }
        ));
        // After a long gap anything is taken (the stream had stopped).
        assert_eq!(
            feed(&mut g, &mut tm, &pos(3500, 9.0, 0.0, 0.0), false),
            GateVerdict::Accept
        );
    }

    /// An ATTITUDE_QUATERNION at `t_ms` of a yaw `yaw_deg` and a roll `roll_deg`.
    fn att(t_ms: u32, yaw_deg: f64, roll_deg: f64) -> ATTITUDE_QUATERNION_DATA {
        let q = UnitQuaternion::from_euler_angles(roll_deg.to_radians(), 0.0, yaw_deg.to_radians());
        ATTITUDE_QUATERNION_DATA {
            time_boot_ms: t_ms,
            q1: q.w as f32,
            q2: q.i as f32,
            q3: q.j as f32,
            q4: q.k as f32,
            ..Default::default()
        }
    }

    /// Feeds an attitude through the gate into the telemetry as the node does.
    fn feed_att(
        g: &mut StateGate,
        tm: &mut VehicleTelemetry,
        a: &ATTITUDE_QUATERNION_DATA,
    ) -> GateVerdict {
        let v = g.check_attitude(tm, a);
        if !matches!(v, GateVerdict::Reject { .. }) {
            tm.on_attitude(a);
        }
        v
    }

    #[test]
    fn given_a_glitched_attitude_then_it_is_not_flown_on_and_a_persistent_jump_is_a_reset() {
        let (mut g, mut tm) = (gate(), VehicleTelemetry::default());
        // Given a vehicle rolling at 200 deg/s (PX4's rate limit is 220), attitudes at 100 Hz:
        // all taken, and a 25 deg turn within one sample (a foot hitting the deck) too
        for k in 0..50u32 {
            let a = att(k * 10, 0.0, f64::from(k) * 2.0);
            assert_eq!(feed_att(&mut g, &mut tm, &a), GateVerdict::Accept, "k {k}");
        }
        assert_eq!(
            feed_att(&mut g, &mut tm, &att(500, 0.0, 123.0)),
            GateVerdict::Accept
        );
        // When three samples say it flipped 90 deg in yaw, then it is back
        for k in 51..54u32 {
            let v = feed_att(&mut g, &mut tm, &att(k * 10, 90.0, 123.0));
            // Then they are not flown on (the first one told), and the return is taken
            assert!(
                matches!(v, GateVerdict::Reject { first, .. } if first == (k == 51)),
                "{v:?}"
            );
        }
        assert!((tm.q_ned_frd.angle() - 123f64.to_radians()).abs() < 1e-3);
        assert_eq!(
            feed_att(&mut g, &mut tm, &att(540, 0.0, 123.0)),
            GateVerdict::Accept
        );
        // When the yaw jumps 45 deg and stays (PX4's yaw reset in flight)
        let mut verdicts = vec![];
        for k in 55..120u32 {
            verdicts.push(feed_att(&mut g, &mut tm, &att(k * 10, 45.0, 123.0)));
        }
        // Then it is rejected for state_gate_persist_s (0.5 s), then taken as a reset
        let rejected = verdicts
            .iter()
            .take_while(|v| matches!(v, GateVerdict::Reject { .. }))
            .count();
        assert_eq!(rejected, 50, "{verdicts:?}");
        assert!(
            matches!(verdicts[50], GateVerdict::Reanchor { jump } if (jump - 45f64.to_radians()).abs() < 0.01)
        );
        assert!(verdicts[51..].iter().all(|v| *v == GateVerdict::Accept));
        assert_eq!(g.status().rejected_attitudes, 53);
        assert_eq!(g.status().attitude_resets, 1);
    }
}
