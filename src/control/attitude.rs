//! From a desired specific-force (thrust) acceleration to PX4's attitude + collective-thrust
//! setpoint (SET_ATTITUDE_TARGET: q local NED → body FRD, thrust normalised 0..1).
//!
//! The thrust model is the paper's b-hat calibration from a hover test: a normalised thrust t
//! produces a specific force of t · b̂ with b̂ = g / t_hover. Limits, in this order:
//! 1. the thrust cannot pull down: the upward component is at least `thrust_min_norm · b̂`;
//! 2. tilt: the horizontal part is scaled so the thrust axis stays within `max_tilt` of vertical;
//! 3. thrust saturation with vertical priority: above `thrust_max_norm · b̂` the vertical part is
//!    kept (itself capped) and the horizontal part gets what remains.
//!
//! The body z axis (down) is −f/|f|; the body x axis is the yaw setpoint's heading projected on
//! the plane normal to it (as PX4's `bodyzToAttitude`).

use crate::params::{VehicleParams, GRAVITY_MPS2};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// The setpoint sent to the autopilot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeSetpoint {
    /// Attitude: rotation from body FRD to local NED (MAVLink's "q local NED to body FRD").
    pub q_ned_frd: UnitQuaternion<f64>,
    /// Collective thrust, normalised 0..1.
    pub thrust_norm: f64,
    /// Specific force that this setpoint realises, NED, m/s².
    pub f_ned_mps2: Vector3<f64>,
    /// The tilt limit cut the horizontal command.
    pub tilt_limited: bool,
    /// The thrust limits cut the command.
    pub thrust_saturated: bool,
}

/// Maps specific-force commands to attitude and thrust. Stateless; built once.
#[derive(Debug, Clone, Copy)]
pub struct AttitudeMapper {
    b_hat_mps2: f64,
    tan_tilt: f64,
    thrust_min_norm: f64,
    thrust_max_norm: f64,
}

impl AttitudeMapper {
    /// Builds the mapper from validated vehicle params.
    pub fn new(v: &VehicleParams) -> Self {
        Self {
            b_hat_mps2: GRAVITY_MPS2 / v.hover_thrust_norm,
            tan_tilt: v.max_tilt_rad.tan(),
            thrust_min_norm: v.thrust_min_norm,
            thrust_max_norm: v.thrust_max_norm,
        }
    }

    /// Takes a measured hover thrust (e.g. PX4's MPC_THR_HOVER): b̂ = g / `hover_thrust_norm`.
    pub fn set_hover_thrust(&mut self, hover_thrust_norm: f64) {
        if hover_thrust_norm > 0.0 && hover_thrust_norm.is_finite() {
            self.b_hat_mps2 = GRAVITY_MPS2 / hover_thrust_norm;
        }
    }

    /// The hover thrust b̂ stands for, g / b̂.
    pub fn hover_thrust_norm(&self) -> f64 {
        GRAVITY_MPS2 / self.b_hat_mps2
    }

    /// b̂: specific force per unit of normalised thrust, m/s².
    pub fn b_hat_mps2(&self) -> f64 {
        self.b_hat_mps2
    }

    /// Attitude and thrust for the specific force `f_ned_mps2` (thrust / mass, NED; hover is
    /// (0, 0, −g)) with heading `yaw_rad` (from north towards east).
    pub fn map(&self, f_ned_mps2: &Vector3<f64>, yaw_rad: f64) -> AttitudeSetpoint {
        self.map_with_tilt(f_ned_mps2, yaw_rad, None)
    }

    /// As [`AttitudeMapper::map`], with a tighter tilt limit when `max_tilt_rad` is given (a
    /// looser one than the vehicle's is ignored).
    pub fn map_with_tilt(
        &self,
        f_ned_mps2: &Vector3<f64>,
        yaw_rad: f64,
        max_tilt_rad: Option<f64>,
    ) -> AttitudeSetpoint {
        let tan_tilt = max_tilt_rad
            .filter(|t| t.is_finite() && *t > 0.0)
            .map_or(self.tan_tilt, |t| t.tan().min(self.tan_tilt));
        let f_min = self.thrust_min_norm * self.b_hat_mps2;
        let f_max = self.thrust_max_norm * self.b_hat_mps2;
        let finite = f_ned_mps2.iter().all(|v| v.is_finite());
        let f_in = if finite {
            *f_ned_mps2
        } else {
            Vector3::new(0.0, 0.0, -GRAVITY_MPS2)
        };
        let mut up = (-f_in.z).max(f_min);
        let mut h = Vector3::new(f_in.x, f_in.y, 0.0);
        let mut tilt_limited = false;
        let mut thrust_saturated = -f_in.z < f_min || !finite;
        let h_max = up * tan_tilt;
        if h.norm() > h_max {
            h *= h_max / h.norm();
            tilt_limited = true;
        }
        if (h.norm_squared() + up * up).sqrt() > f_max {
            thrust_saturated = true;
            up = up.min(f_max);
            let room = (f_max * f_max - up * up).max(0.0).sqrt();
            if h.norm() > room {
                h *= room / h.norm();
            }
        }
        let mut f = Vector3::new(h.x, h.y, -up);
        let mag = f.norm();
        if mag < f_min {
            f *= f_min / mag;
            thrust_saturated = true;
        }
        let mag = f.norm();
        let z_b = -f / mag;
        let y_c = Vector3::new(-yaw_rad.sin(), yaw_rad.cos(), 0.0);
        let x_raw = y_c.cross(&z_b);
        // |z_b · up| >= cos(max tilt) > 0, so x_raw is never degenerate.
        let x_b = x_raw / x_raw.norm();
        let y_b = z_b.cross(&x_b);
        let r = Matrix3::from_columns(&[x_b, y_b, z_b]);
        let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
        AttitudeSetpoint {
            q_ned_frd: q,
            thrust_norm: mag / self.b_hat_mps2,
            f_ned_mps2: f,
            tilt_limited,
            thrust_saturated,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Params;

    fn mapper() -> (AttitudeMapper, VehicleParams) {
        let v = Params::defaults().unwrap().vehicle;
        (AttitudeMapper::new(&v), v)
    }

    /// Specific force realised by a setpoint: R · (0, 0, −t b̂).
    fn realised(m: &AttitudeMapper, sp: &AttitudeSetpoint) -> Vector3<f64> {
        sp.q_ned_frd * Vector3::new(0.0, 0.0, -sp.thrust_norm * m.b_hat_mps2())
    }

    #[test]
    fn given_hover_command_then_level_attitude_at_hover_thrust() {
        let (m, v) = mapper();
        let sp = m.map(&Vector3::new(0.0, 0.0, -GRAVITY_MPS2), 0.0);
        assert!(sp.q_ned_frd.angle() < 1e-12);
        assert!((sp.thrust_norm - v.hover_thrust_norm).abs() < 1e-12);
        assert!(!sp.tilt_limited && !sp.thrust_saturated);
    }

    #[test]
    fn given_forward_accel_and_yaw_then_realised_force_and_heading_match() {
        let (m, _) = mapper();
        for yaw in [0.0, 1.0, -2.5, 3.1] {
            let f = Vector3::new(2.0, -1.0, -GRAVITY_MPS2 - 0.5);
            let sp = m.map(&f, yaw);
            assert!((realised(&m, &sp) - f).norm() < 1e-9);
            // Body x projected on the horizontal plane points at the yaw setpoint.
            let x_b = sp.q_ned_frd * Vector3::x();
            let heading = x_b.y.atan2(x_b.x);
            assert!(crate::estimation::wrap_pi(heading - yaw).abs() < 1e-9);
        }
    }

    #[test]
    fn given_north_accel_then_nose_pitches_down() {
        let (m, _) = mapper();
        let sp = m.map(&Vector3::new(3.0, 0.0, -GRAVITY_MPS2), 0.0);
        let (_, pitch, _) = sp.q_ned_frd.euler_angles();
        assert!(pitch < -0.2, "pitch {pitch}");
    }

    #[test]
    fn given_excessive_horizontal_command_then_tilt_limited_keeping_vertical() {
        let (m, v) = mapper();
        let sp = m.map(&Vector3::new(30.0, 0.0, -GRAVITY_MPS2), 0.0);
        assert!(sp.tilt_limited);
        let tilt = (sp.q_ned_frd * Vector3::z()).angle(&Vector3::z());
        assert!(tilt <= v.max_tilt_rad + 1e-9);
        assert!(
            (sp.f_ned_mps2.z + GRAVITY_MPS2).abs() < 1e-9,
            "vertical kept"
        );
    }

    #[test]
    fn given_thrust_beyond_max_then_vertical_priority() {
        let (m, v) = mapper();
        let f_max = v.thrust_max_norm * m.b_hat_mps2();
        let sp = m.map(&Vector3::new(5.0, 5.0, -f_max * 1.2), 0.0);
        assert!(sp.thrust_saturated);
        assert!((sp.thrust_norm - v.thrust_max_norm).abs() < 1e-9);
        // All the thrust went to the vertical axis.
        assert!((sp.f_ned_mps2.z + f_max).abs() < 1e-9);
        assert!(sp.f_ned_mps2.xy().norm() < 1e-6);
    }

    #[test]
    fn given_downward_or_nan_command_then_minimum_upward_thrust() {
        let (m, v) = mapper();
        for f in [
            Vector3::new(0.0, 0.0, 5.0),
            Vector3::new(f64::NAN, 0.0, 0.0),
        ] {
            let sp = m.map(&f, 0.0);
            assert!(sp.thrust_norm >= v.thrust_min_norm - 1e-12);
            assert!(
                sp.thrust_norm.is_finite() && sp.q_ned_frd.coords.iter().all(|c| c.is_finite())
            );
            assert!(sp.thrust_saturated);
        }
    }
}
