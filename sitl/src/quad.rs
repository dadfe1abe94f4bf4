//! Quadrotor: 6-DOF rigid body, four motors in an X layout with first-order lag and thrust limits,
//! a mixer with roll/pitch priority over yaw, and a PX4-like attitude controller (quaternion
//! reduced-attitude P with yaw weight -> body-rate PID -> torque).
//!
//! Motor layout (PX4 quad X numbering): 1 front-right CCW, 2 rear-left CCW, 3 front-left CW,
//! 4 rear-right CW. A rotor spinning counter-clockwise seen from above pushes the body clockwise
//! seen from above, i.e. a positive yaw torque about FRD z.

use nalgebra::{Matrix4, Quaternion, UnitQuaternion, Vector3, Vector4};

use crate::error::SitlError;
use crate::scenario::{AttitudeConfig, QuadConfig};

/// Standard gravity, m/s^2.
pub const GRAVITY_MPS2: f64 = 9.80665;

/// What the autopilot is asked to track (SET_ATTITUDE_TARGET, decoded).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeSetpoint {
    /// Target attitude, body FRD -> NED rotation.
    pub q_ned_frd: UnitQuaternion<f64>,
    /// Normalised collective thrust, 0..1 (linear in total thrust; hover = 1 / thrust_to_weight).
    pub thrust_norm: f64,
    /// Body-rate setpoint; when present the attitude is ignored and the rates are tracked.
    pub body_rates_frd_radps: Option<Vector3<f64>>,
    /// Yaw-rate feed-forward (about NED down) added to the attitude loop's output (PX4's
    /// `yaw_sp_move_rate`, used when SET_ATTITUDE_TARGET carries an attitude and a yaw rate).
    pub yaw_rate_ff_radps: Option<f64>,
}

impl Default for AttitudeSetpoint {
    fn default() -> Self {
        Self {
            q_ned_frd: UnitQuaternion::identity(),
            thrust_norm: 0.0,
            body_rates_frd_radps: None,
            yaw_rate_ff_radps: None,
        }
    }
}

impl AttitudeSetpoint {
    /// Level attitude with the given yaw (rad) and thrust.
    pub fn level(yaw_rad: f64, thrust_norm: f64) -> Self {
        Self {
            q_ned_frd: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad),
            thrust_norm,
            ..Self::default()
        }
    }

    /// Whether every number is finite.
    pub fn is_finite(&self) -> bool {
        let q = self.q_ned_frd.quaternion();
        q.coords.iter().all(|v| v.is_finite())
            && self.thrust_norm.is_finite()
            && self
                .body_rates_frd_radps
                .is_none_or(|r| r.iter().all(|v| v.is_finite()))
            && self.yaw_rate_ff_radps.is_none_or(f64::is_finite)
    }
}

/// Constant model quantities derived from the scenario.
#[derive(Debug, Clone)]
pub struct QuadModel {
    /// Mass, kg.
    pub mass_kg: f64,
    /// Principal inertia, kg m^2.
    pub inertia_kgm2: Vector3<f64>,
    /// Maximum total thrust, N.
    pub thrust_max_n: f64,
    /// Maximum thrust of one motor, N.
    pub motor_max_n: f64,
    /// Motor lag, s.
    pub motor_tau_s: f64,
    /// True drag coefficient, 1/m.
    pub drag_coeff_per_m: f64,
    /// Rotor drag (linear H-force) coefficient, 1/s.
    pub rotor_drag_per_s: f64,
    /// Whether the rotor drag scales with thrust / weight.
    pub rotor_drag_thrust_scaled: bool,
    /// Propeller radius, m.
    pub prop_radius_m: f64,
    /// Cap of the ground-effect multiplier (1: none).
    pub ground_effect_max_gain: f64,
    /// Rotational damping, N m s/rad.
    pub rot_damping: Vector3<f64>,
    /// Rotor centres in FRD, m.
    pub rotors_frd_m: [Vector3<f64>; 4],
    /// Rotor spin sign (+1 CCW seen from above: positive yaw reaction torque).
    pub spin: [f64; 4],
    /// Yaw reaction moment per newton of thrust, m.
    pub yaw_moment_m: f64,
    /// Landing-gear feet in FRD, m.
    pub feet_frd_m: [Vector3<f64>; 4],
    /// Height of the centre of mass above the feet, m.
    pub gear_height_m: f64,
    /// Points sampled on the rotor discs for collision with the vertical plate, FRD, m.
    pub hull_frd_m: Vec<Vector3<f64>>,
    /// Inverse of the allocation matrix [T; tx; ty; tz] = B f.
    alloc_inv: Matrix4<f64>,
}

impl QuadModel {
    /// Builds the model; fails if the motor geometry is degenerate.
    pub fn new(c: &QuadConfig) -> Result<Self, SitlError> {
        let [ax, ay] = c.rotor_offset_m;
        let rotors = [
            Vector3::new(ax, ay, 0.0),
            Vector3::new(-ax, -ay, 0.0),
            Vector3::new(ax, -ay, 0.0),
            Vector3::new(-ax, ay, 0.0),
        ];
        let spin = [1.0, 1.0, -1.0, -1.0];
        let km = c.yaw_moment_per_thrust_m;
        let mut b = Matrix4::zeros();
        for i in 0..4 {
            b[(0, i)] = 1.0;
            b[(1, i)] = -rotors[i].y;
            b[(2, i)] = rotors[i].x;
            b[(3, i)] = spin[i] * km;
        }
        let alloc_inv = b.try_inverse().ok_or(SitlError::SingularAllocation {
            rotor_offset_m: c.rotor_offset_m,
            yaw_moment_per_thrust_m: km,
        })?;
        let [gx, gy] = c.gear_half_extent_m;
        let h = c.gear_height_m;
        let feet = [
            Vector3::new(gx, gy, h),
            Vector3::new(-gx, -gy, h),
            Vector3::new(gx, -gy, h),
            Vector3::new(-gx, gy, h),
        ];
        let r = c.prop_radius_m;
        let mut hull = vec![Vector3::zeros()];
        for rc in &rotors {
            hull.push(*rc);
            for d in [
                Vector3::new(r, 0.0, 0.0),
                Vector3::new(-r, 0.0, 0.0),
                Vector3::new(0.0, r, 0.0),
                Vector3::new(0.0, -r, 0.0),
            ] {
                hull.push(rc + d);
            }
        }
        let thrust_max_n = c.thrust_to_weight * c.mass_kg * GRAVITY_MPS2;
        Ok(Self {
            mass_kg: c.mass_kg,
            inertia_kgm2: Vector3::from(c.inertia_kgm2),
            thrust_max_n,
            motor_max_n: thrust_max_n / 4.0,
            motor_tau_s: c.motor_time_constant_s,
            drag_coeff_per_m: c.drag_coeff_per_m,
            rotor_drag_per_s: c.rotor_drag_per_s,
            rotor_drag_thrust_scaled: c.rotor_drag_thrust_scaled,
            prop_radius_m: c.prop_radius_m,
            ground_effect_max_gain: c.ground_effect_max_gain,
            rot_damping: Vector3::from(c.rot_damping_nms_per_rad),
            rotors_frd_m: rotors,
            spin,
            yaw_moment_m: km,
            feet_frd_m: feet,
            gear_height_m: h,
            hull_frd_m: hull,
            alloc_inv,
        })
    }

    /// Ground-effect thrust multiplier of a rotor `height_m` above the surface under it
    /// (Cheeseman-Bennett 1 / (1 - (R / 4z)^2), capped at `ground_effect_max_gain`; 1 far away
    /// or with no surface under it).
    pub fn ground_effect_gain(&self, height_m: Option<f64>) -> f64 {
        ground_effect_gain(self.prop_radius_m, height_m, self.ground_effect_max_gain)
    }

    /// Body torque (FRD, N m) produced by the four motor thrusts (N).
    pub fn motor_torque(&self, f: &Vector4<f64>) -> Vector3<f64> {
        let mut t = Vector3::zeros();
        for i in 0..4 {
            let r = &self.rotors_frd_m[i];
            t += Vector3::new(
                -r.y * f[i],
                r.x * f[i],
                self.spin[i] * self.yaw_moment_m * f[i],
            );
        }
        t
    }

    /// Motor thrusts (N) for a total thrust (N) and a body torque (N m), within [0, motor_max]:
    /// roll/pitch first (the collective is shifted, then the roll/pitch part scaled, to fit),
    /// yaw with what is left.
    pub fn mix(&self, thrust_n: f64, torque: &Vector3<f64>) -> Vector4<f64> {
        let fmax = self.motor_max_n;
        let col = self.alloc_inv * Vector4::new(1.0, 0.0, 0.0, 0.0);
        let mut d_rp = self.alloc_inv * Vector4::new(0.0, torque.x, torque.y, 0.0);
        let d_y = self.alloc_inv * Vector4::new(0.0, 0.0, 0.0, torque.z);
        // Collective: `col` is 1/4 on each motor.
        let mut c = thrust_n.clamp(0.0, self.thrust_max_n) * col[0];
        let (mut lo, mut hi) = (d_rp.min(), d_rp.max());
        if hi - lo > fmax {
            d_rp *= fmax / (hi - lo);
            lo = d_rp.min();
            hi = d_rp.max();
        }
        // max/min, not clamp: after the scaling above, -lo can exceed fmax - hi by round-off.
        c = c.min(fmax - hi).max(-lo);
        let f = Vector4::repeat(c) + d_rp;
        // Largest fraction of the yaw part that fits.
        let mut k: f64 = 1.0;
        for i in 0..4 {
            if d_y[i] > 0.0 {
                k = k.min(((fmax - f[i]) / d_y[i]).max(0.0));
            } else if d_y[i] < 0.0 {
                k = k.min((f[i] / -d_y[i]).max(0.0));
            }
        }
        (f + d_y * k).map(|v| v.clamp(0.0, fmax))
    }
}

/// Cheeseman-Bennett ground effect: 1 / (1 - (R / 4z)^2) for a rotor of radius `radius_m` at
/// `height_m` above the surface under it, capped at `cap` (also for z <= R / 4 and below);
/// 1 without a surface under it or with `cap` <= 1.
pub fn ground_effect_gain(radius_m: f64, height_m: Option<f64>, cap: f64) -> f64 {
    let Some(z) = height_m else {
        return 1.0;
    };
    if cap <= 1.0 || !z.is_finite() {
        return 1.0;
    }
    let r = radius_m / (4.0 * z.max(1e-9));
    if r >= 1.0 {
        return cap;
    }
    (1.0 / (1.0 - r * r)).min(cap)
}

/// PX4-like attitude and rate controller with its state (rate integrator, derivative filter).
#[derive(Debug, Clone)]
pub struct AttitudeController {
    cfg: AttitudeConfig,
    p_gain: Vector3<f64>,
    yaw_w: f64,
    integ: Vector3<f64>,
    prev_omega: Option<Vector3<f64>>,
    d_filt: Vector3<f64>,
    last_rate_sp: Vector3<f64>,
}

impl AttitudeController {
    /// A controller with zeroed state.
    pub fn new(cfg: &AttitudeConfig) -> Self {
        let yaw_w = cfg.yaw_weight.clamp(1e-4, 1.0);
        Self {
            cfg: cfg.clone(),
            // As PX4's setProportionalGain: the yaw gain is divided by the yaw weight to
            // compensate for the weighting of the yaw error below.
            p_gain: Vector3::new(cfg.roll_p_per_s, cfg.pitch_p_per_s, cfg.yaw_p_per_s / yaw_w),
            yaw_w,
            integ: Vector3::zeros(),
            prev_omega: None,
            d_filt: Vector3::zeros(),
            last_rate_sp: Vector3::zeros(),
        }
    }

    /// Clears the integrator and the derivative history (e.g. while on the ground).
    pub fn reset(&mut self) {
        self.integ = Vector3::zeros();
        self.prev_omega = None;
        self.d_filt = Vector3::zeros();
    }

    /// The last body-rate setpoint, rad/s.
    pub fn last_rate_setpoint(&self) -> Vector3<f64> {
        self.last_rate_sp
    }

    /// Body-rate setpoint from the attitude error (PX4 AttitudeControl::update): tilt first via the
    /// reduced attitude, yaw mixed in with the yaw weight, P gains, yaw-rate feed-forward, limits.
    pub fn rate_setpoint(&self, q: &UnitQuaternion<f64>, sp: &AttitudeSetpoint) -> Vector3<f64> {
        let lim = Vector3::from(self.cfg.rate_max_radps);
        if let Some(r) = sp.body_rates_frd_radps {
            return r.zip_map(&lim, |v, l| v.clamp(-l, l));
        }
        let qd = sp.q_ned_frd;
        let e_z = q * Vector3::z();
        let e_z_d = qd * Vector3::z();
        let qd_red = match UnitQuaternion::rotation_between(&e_z, &e_z_d) {
            Some(r) => {
                let red = r * q;
                let c = red.quaternion();
                if c.i.abs() > 1.0 - 1e-5 || c.j.abs() > 1.0 - 1e-5 {
                    qd
                } else {
                    red
                }
            }
            None => qd,
        };
        let mut q_mix = *(qd_red.inverse() * qd).quaternion();
        if q_mix.w < 0.0 {
            q_mix = -q_mix;
        }
        let w = q_mix.w.clamp(-1.0, 1.0);
        let k = q_mix.k.clamp(-1.0, 1.0);
        let yaw_part = Quaternion::new(
            (self.yaw_w * w.acos()).cos(),
            0.0,
            0.0,
            (self.yaw_w * k.asin()).sin(),
        );
        let qd_mixed = UnitQuaternion::new_normalize(qd_red.into_inner() * yaw_part);
        let qe = *(q.inverse() * qd_mixed).quaternion();
        let sign = if qe.w < 0.0 { -1.0 } else { 1.0 };
        let eq = qe.imag() * (2.0 * sign);
        let mut rate = eq.component_mul(&self.p_gain);
        if let Some(yr) = sp.yaw_rate_ff_radps {
            rate += (q.inverse() * Vector3::z()) * yr;
        }
        rate.zip_map(&lim, |v, l| v.clamp(-l, l))
    }

    /// One controller update: returns the body torque (FRD, N m) for the current attitude and
    /// rates; `integrate` = false freezes the integrator (on the ground).
    pub fn update(
        &mut self,
        model: &QuadModel,
        q: &UnitQuaternion<f64>,
        omega: &Vector3<f64>,
        sp: &AttitudeSetpoint,
        dt_s: f64,
        integrate: bool,
    ) -> Vector3<f64> {
        let rate_sp = self.rate_setpoint(q, sp);
        self.last_rate_sp = rate_sp;
        let err = rate_sp - omega;
        let kp = Vector3::from(self.cfg.rate_p_per_s);
        let ki = Vector3::from(self.cfg.rate_i_per_s2);
        let kd = Vector3::from(self.cfg.rate_d);
        let ilim = Vector3::from(self.cfg.rate_i_limit_radps2);
        // Derivative of the measurement, first-order low-pass.
        if let Some(prev) = self.prev_omega {
            let raw = (omega - prev) / dt_s;
            let rc = 1.0 / (2.0 * std::f64::consts::PI * self.cfg.rate_d_cutoff_hz);
            let alpha = dt_s / (rc + dt_s);
            self.d_filt += (raw - self.d_filt) * alpha;
        }
        self.prev_omega = Some(*omega);
        if integrate {
            self.integ += ki.component_mul(&err) * dt_s;
            self.integ = self.integ.zip_map(&ilim, |v, l| v.clamp(-l, l));
        }
        let alpha_cmd = kp.component_mul(&err) + self.integ - kd.component_mul(&self.d_filt);
        let j = model.inertia_kgm2;
        j.component_mul(&alpha_cmd) + omega.cross(&j.component_mul(omega))
    }
}

/// Full continuous state of the airborne quad (for the integrator).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidState {
    /// Position, NED, m.
    pub p_ned_m: Vector3<f64>,
    /// Velocity, NED, m/s.
    pub v_ned_mps: Vector3<f64>,
    /// Attitude FRD -> NED (kept unit by renormalising after each step).
    pub q_ned_frd: Quaternion<f64>,
    /// Body rates, FRD, rad/s.
    pub omega_frd_radps: Vector3<f64>,
    /// Motor thrusts, N.
    pub motor_n: Vector4<f64>,
}

impl RigidState {
    fn add_scaled(&self, d: &RigidState, h: f64) -> RigidState {
        RigidState {
            p_ned_m: self.p_ned_m + d.p_ned_m * h,
            v_ned_mps: self.v_ned_mps + d.v_ned_mps * h,
            q_ned_frd: self.q_ned_frd + d.q_ned_frd * h,
            omega_frd_radps: self.omega_frd_radps + d.omega_frd_radps * h,
            motor_n: self.motor_n + d.motor_n * h,
        }
    }
}

/// Time derivative of the state for held motor commands (N), wind (NED, m/s) and per-rotor
/// ground-effect gains (thrust multipliers, held over the step).
///
/// Forces: gravity, the rotors' thrust (motor thrust times the ground-effect gain) along body
/// -z, quadratic drag -c |v_air| v_air, and rotor drag (the linear H-force) -k (v_air_body_x,
/// v_air_body_y, 0) in the body frame (times thrust / weight when `rotor_drag_thrust_scaled`).
pub fn derivative(
    m: &QuadModel,
    s: &RigidState,
    motor_cmd_n: &Vector4<f64>,
    wind_ned_mps: &Vector3<f64>,
    gain: &Vector4<f64>,
) -> RigidState {
    let q = UnitQuaternion::new_normalize(s.q_ned_frd);
    let rotor_n = s.motor_n.component_mul(gain);
    let thrust: f64 = rotor_n.sum();
    let f_thrust_ned = q * Vector3::new(0.0, 0.0, -thrust);
    let v_air = s.v_ned_mps - wind_ned_mps;
    let mut a = Vector3::new(0.0, 0.0, GRAVITY_MPS2) + f_thrust_ned / m.mass_kg
        - v_air * (m.drag_coeff_per_m * v_air.norm());
    if m.rotor_drag_per_s > 0.0 {
        let v_b = q.inverse() * v_air;
        let scale = if m.rotor_drag_thrust_scaled {
            thrust / (m.mass_kg * GRAVITY_MPS2)
        } else {
            1.0
        };
        a -= q * Vector3::new(v_b.x, v_b.y, 0.0) * (m.rotor_drag_per_s * scale);
    }
    let w = s.omega_frd_radps;
    let j = m.inertia_kgm2;
    let tau =
        m.motor_torque(&rotor_n) - w.cross(&j.component_mul(&w)) - m.rot_damping.component_mul(&w);
    let w_dot = tau.component_div(&j);
    let q_dot = s.q_ned_frd * Quaternion::from_imag(w) * 0.5;
    RigidState {
        p_ned_m: s.v_ned_mps,
        v_ned_mps: a,
        q_ned_frd: q_dot,
        omega_frd_radps: w_dot,
        motor_n: (motor_cmd_n - s.motor_n) / m.motor_tau_s,
    }
}

/// One classical RK4 step of length `h` with held motor commands, wind and ground-effect gains;
/// the quaternion is renormalised afterwards.
pub fn rk4_step(
    m: &QuadModel,
    s: &RigidState,
    motor_cmd_n: &Vector4<f64>,
    wind_ned_mps: &Vector3<f64>,
    gain: &Vector4<f64>,
    h: f64,
) -> RigidState {
    let k1 = derivative(m, s, motor_cmd_n, wind_ned_mps, gain);
    let k2 = derivative(
        m,
        &s.add_scaled(&k1, h / 2.0),
        motor_cmd_n,
        wind_ned_mps,
        gain,
    );
    let k3 = derivative(
        m,
        &s.add_scaled(&k2, h / 2.0),
        motor_cmd_n,
        wind_ned_mps,
        gain,
    );
    let k4 = derivative(m, &s.add_scaled(&k3, h), motor_cmd_n, wind_ned_mps, gain);
    let mut out = RigidState {
        p_ned_m: s.p_ned_m
            + (k1.p_ned_m + (k2.p_ned_m + k3.p_ned_m) * 2.0 + k4.p_ned_m) * (h / 6.0),
        v_ned_mps: s.v_ned_mps
            + (k1.v_ned_mps + (k2.v_ned_mps + k3.v_ned_mps) * 2.0 + k4.v_ned_mps) * (h / 6.0),
        q_ned_frd: s.q_ned_frd
            + (k1.q_ned_frd + (k2.q_ned_frd + k3.q_ned_frd) * 2.0 + k4.q_ned_frd) * (h / 6.0),
        omega_frd_radps: s.omega_frd_radps
            + (k1.omega_frd_radps
                + (k2.omega_frd_radps + k3.omega_frd_radps) * 2.0
                + k4.omega_frd_radps)
                * (h / 6.0),
        motor_n: s.motor_n
            + (k1.motor_n + (k2.motor_n + k3.motor_n) * 2.0 + k4.motor_n) * (h / 6.0),
    };
    let n = out.q_ned_frd.norm();
    if n > 0.0 {
        out.q_ned_frd /= n;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> QuadConfig {
        QuadConfig {
            start_ne_m: [0.0, 0.0],
            start_yaw_rad: 0.0,
            paper_start_height_m: 1.0,
            mass_kg: 0.564,
            thrust_to_weight: 1.75,
            thrust_to_weight_spread: 0.0,
            inertia_kgm2: [3e-3, 3e-3, 5e-3],
            rotor_offset_m: [0.1165, 0.0815],
            prop_radius_m: 0.0635,
            yaw_moment_per_thrust_m: 0.016,
            motor_time_constant_s: 0.03,
            drag_coeff_per_m: 0.035,
            rotor_drag_per_s: 0.0,
            rotor_drag_thrust_scaled: false,
            ground_effect_max_gain: 1.0,
            rot_damping_nms_per_rad: [2e-4, 2e-4, 3e-4],
            gear_height_m: 0.05,
            gear_half_extent_m: [0.08, 0.07],
        }
    }

    /// Flies level-tilted at 20 deg (equal motors: no torque, the attitude holds) with the
    /// collective holding the altitude, for 60 s; the final horizontal speed.
    fn terminal_speed_at_20_deg(k: f64) -> f64 {
        let c = QuadConfig {
            rotor_drag_per_s: k,
            ..cfg()
        };
        let m = QuadModel::new(&c).unwrap();
        let tilt = 20f64.to_radians();
        let mut s = RigidState {
            p_ned_m: Vector3::zeros(),
            v_ned_mps: Vector3::zeros(),
            q_ned_frd: UnitQuaternion::from_euler_angles(0.0, -tilt, 0.0).into_inner(),
            omega_frd_radps: Vector3::zeros(),
            motor_n: Vector4::repeat(m.mass_kg * GRAVITY_MPS2 / 4.0),
        };
        let h = 1e-3;
        let mut dz = 0.0;
        for _ in 0..60_000 {
            // Altitude hold (PI on the height): the vertical thrust balances gravity and the
            // rotor drag's vertical part.
            dz += s.v_ned_mps.z * h;
            let t = m.mass_kg * (GRAVITY_MPS2 + 4.0 * s.v_ned_mps.z + 4.0 * dz) / tilt.cos();
            let cmd = Vector4::repeat(t / 4.0);
            s = rk4_step(&m, &s, &cmd, &Vector3::zeros(), &Vector4::repeat(1.0), h);
        }
        assert!(
            s.v_ned_mps.z.abs() < 1e-3,
            "altitude held: {}",
            s.v_ned_mps.z
        );
        s.v_ned_mps.xy().norm()
    }

    /// Given the paper vehicle at a steady 20 deg tilt in still air, when it reaches its
    /// terminal speed, then it is about 10.1 m/s with the quadratic drag alone (rotorpy's
    /// figure) and markedly lower, about 6 m/s, with a rotor drag of k = 0.4 1/s.
    #[test]
    fn rotor_drag_lowers_the_terminal_speed_at_20_deg() {
        let v0 = terminal_speed_at_20_deg(0.0);
        let v1 = terminal_speed_at_20_deg(0.4);
        assert!((v0 - 10.1).abs() < 0.15, "without rotor drag: {v0}");
        assert!(v1 > 5.5 && v1 < 6.5, "with rotor drag: {v1}");
    }

    /// Given a 5-inch rotor, when it is at R, 2R, far above a surface or with none under it,
    /// then the Cheeseman-Bennett gain is 1/(1 - 1/16), 1/(1 - 1/64), about 1 and 1; very close
    /// it is capped; a cap of 1 disables it.
    #[test]
    fn ground_effect_gain_follows_cheeseman_bennett_with_a_cap() {
        let r = 0.0635;
        let g = |z: Option<f64>| ground_effect_gain(r, z, 1.3);
        assert!((g(Some(r)) - 16.0 / 15.0).abs() < 1e-12);
        assert!((g(Some(2.0 * r)) - 64.0 / 63.0).abs() < 1e-12);
        assert!((g(Some(10.0)) - 1.0).abs() < 1e-5);
        assert_eq!(g(None), 1.0);
        assert_eq!(g(Some(0.01)), 1.3);
        assert_eq!(g(Some(-0.01)), 1.3);
        assert_eq!(ground_effect_gain(r, Some(r), 1.0), 1.0);
    }

    #[test]
    fn mixer_reproduces_feasible_demand_and_prioritises_roll() {
        let m = QuadModel::new(&cfg()).unwrap();
        let t = 0.6 * m.thrust_max_n;
        let tau = Vector3::new(0.05, -0.03, 0.01);
        let f = m.mix(t, &tau);
        assert!((f.sum() - t).abs() < 1e-9);
        assert!((m.motor_torque(&f) - tau).norm() < 1e-9);
        // Saturating yaw demand: roll/pitch kept exactly, yaw reduced.
        let tau2 = Vector3::new(0.05, 0.0, 1.0);
        let f2 = m.mix(t, &tau2);
        let got = m.motor_torque(&f2);
        assert!((got.x - 0.05).abs() < 1e-9 && got.z > 0.0 && got.z < 1.0);
        assert!(f2.iter().all(|v| *v >= 0.0 && *v <= m.motor_max_n + 1e-12));
    }
}
