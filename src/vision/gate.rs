//! The view gate: can the bundle be in this frame at all, according to the platform estimate?
//!
//! With no recent measurement every frame costs a full-frame search (and the fallback
//! decimation's second one when it finds nothing): about 6 ms on this machine, most of the
//! vision budget while the platform is still behind, beside or far from the camera. The gate
//! skips those frames. It is conservative: each test is widened by `k = vision.gate_sigmas`
//! times the estimate's uncertainty (1-sigma floors `gate_min_sigma_pos_m` and
//! `gate_min_sigma_heading_deg` cover an over-confident GPS estimate), and without an estimate
//! or a vehicle pose every frame is searched.
//!
//! With the camera centre `c`, P the platform reference point (`-deck_height_m` down), the
//! bundle centre `B` (mean of the tag centres) and its radius `ρ` (farthest tag corner from `B`),
//! `σp`, `σθ` the floored 1-sigma of position and heading, the frame is searched unless one of:
//! 1. *Facing away*: the tags are on the plate's back face (normal `−x_platform`); the camera
//!    is in front of that plane by more than `k (σp + σθ |y_c|)`, `y_c` its lateral offset
//!    (a heading error `δθ` moves the plane by about `δθ |y_c|` at the camera).
//! 2. *Out of range*: `|B − c| − k σp − ρ > fx s_max / gate_min_tag_px` (the largest tag,
//!    fronto-parallel at the nearest distance allowed, would be imaged smaller than
//!    `gate_min_tag_px`).
//! 3. *Outside the image*: with `r = k σp + ρ + k σθ |B − P|` and `b` = B in the camera frame
//!    (x right, y down, z forward), the angles `atan2(b_x, b_z)` and `atan2(b_y, b_z)` lie
//!    outside the image's half fields of view (pinhole, from the principal point to each edge)
//!    by more than `asin(r / |b|)` (any `|b| ≤ r` passes; behind the camera the angles exceed
//!    90°).
//!
//! When the frame is searched and `vision.gate_crop` is on (pinhole camera, no distortion),
//! the same angular box, `±asin(r / |b|)` around B's direction, gives the crop where the bundle
//! can be (plus 8 px): the detector searches only there, and the full frame only when a tag
//! found may be cut by the crop's edge.

use super::history::VehiclePose;
use super::pipeline::CameraExtrinsic;
use crate::estimation::PlatformEstimate;
use crate::params::Params;
use nalgebra::{Vector2, Vector3};
use serde::Serialize;

/// The platform as the estimator believes it, for the gate (from a [`PlatformEstimate`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlatformPrior {
    /// Time of the estimate, s.
    pub t_s: f64,
    /// P (north, east), m.
    pub p_ne_m: Vector2<f64>,
    /// Speed along the heading, m/s (carries P to the exposure time).
    pub speed_mps: f64,
    /// Heading, rad.
    pub heading_rad: f64,
    /// 1-sigma of the position along its worst direction, m.
    pub sigma_pos_m: f64,
    /// 1-sigma of the heading, rad.
    pub sigma_heading_rad: f64,
    /// Deck height above the local origin (the tag-measured one in flight), m.
    pub deck_height_m: f64,
}

impl PlatformPrior {
    /// The gate's view of an EKF estimate with the deck at `deck_height_m`.
    pub fn from_estimate(e: &PlatformEstimate, deck_height_m: f64) -> Self {
        Self {
            deck_height_m,
            t_s: e.t_s,
            p_ne_m: e.state.p_ne_m,
            speed_mps: e.state.speed_mps,
            heading_rad: e.state.heading_rad,
            sigma_pos_m: e.sigma_pos_max_m(),
            sigma_heading_rad: e.cov[(3, 3)].max(0.0).sqrt(),
        }
    }
}

/// Why the gate skipped a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum GateMiss {
    /// The camera is in front of the plate: the tag face is turned away.
    FacingAway,
    /// Too far for the largest tag to be detected.
    OutOfRange,
    /// The bundle is outside the image (or behind the camera).
    OutsideImage,
}

/// What the gate says of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GateVerdict {
    /// The bundle cannot be in the frame.
    Skip(GateMiss),
    /// Search the frame; with `crop_px` (`[u_min, v_min, u_max, v_max]`, OpenCV px, unclamped)
    /// only that box can hold the bundle (`vision.gate_crop`, pinhole camera); `None`: the
    /// whole frame.
    Search {
        /// Where the bundle can be.
        crop_px: Option<[f64; 4]>,
    },
}

/// The view gate (see the module documentation). Pure: no clock, no state but the geometry.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewGate {
    enabled: bool,
    crop: bool,
    k: f64,
    min_sigma_pos_m: f64,
    min_sigma_heading_rad: f64,
    max_range_m: f64,
    /// Bundle centre B in the platform frame, m.
    b_plat_m: Vector3<f64>,
    /// Farthest tag corner from B, m.
    radius_m: f64,
    extrinsic: CameraExtrinsic,
    /// Angles from the optical axis to the image edges: left, right, top, bottom, rad.
    half_fov_rad: [f64; 4],
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
}

/// Pixels added on each side of the gate's crop (the quad fit and the threshold tiles want a
/// little context around a tag's border).
const CROP_EDGE_PX: f64 = 8.0;

impl ViewGate {
    /// The gate of `params.vision` for the bundle of `params.vision.tag_*` seen by
    /// `params.camera`.
    pub fn new(params: &Params) -> Self {
        let v = &params.vision;
        let c = &params.camera;
        let n = v.tag_centres_yz_m.len().max(1) as f64;
        let (sy, sz) = v
            .tag_centres_yz_m
            .iter()
            .fold((0.0, 0.0), |(a, b), t| (a + t[0], b + t[1]));
        let b_plat_m = Vector3::new(0.0, sy / n, sz / n);
        let radius_m = v
            .tag_centres_yz_m
            .iter()
            .zip(&v.tag_sizes_m)
            .map(|(t, s)| {
                (Vector3::new(0.0, t[0], t[1]) - b_plat_m).norm()
                    + s * std::f64::consts::FRAC_1_SQRT_2
            })
            .fold(0.0, f64::max);
        let s_max = v.tag_sizes_m.iter().copied().fold(0.0, f64::max);
        Self {
            enabled: v.gate_enable,
            crop: v.gate_crop && c.distortion.iter().all(|&d| d == 0.0),
            k: v.gate_sigmas,
            min_sigma_pos_m: v.gate_min_sigma_pos_m,
            min_sigma_heading_rad: v.gate_min_sigma_heading_rad,
            max_range_m: c.fx_px.max(c.fy_px) * s_max / v.gate_min_tag_px,
            b_plat_m,
            radius_m,
            extrinsic: CameraExtrinsic::new(c),
            half_fov_rad: [
                ((c.cx_px + 0.5) / c.fx_px).atan(),
                ((f64::from(c.width_px) - 0.5 - c.cx_px) / c.fx_px).atan(),
                ((c.cy_px + 0.5) / c.fy_px).atan(),
                ((f64::from(c.height_px) - 0.5 - c.cy_px) / c.fy_px).atan(),
            ],
            fx: c.fx_px,
            fy: c.fy_px,
            cx: c.cx_px,
            cy: c.cy_px,
        }
    }

    /// Whether the gate is on (`vision.gate_enable`).
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    /// The distance beyond which the largest tag is out of range (before the uncertainty), m.
    pub fn max_range_m(&self) -> f64 {
        self.max_range_m
    }

    /// `None` when the bundle can be in a frame exposed at `t_s` by the camera of `vehicle`
    /// (the prior carried to `t_s` along its heading), else why not.
    pub fn check(
        &self,
        prior: &PlatformPrior,
        vehicle: &VehiclePose,
        t_s: f64,
    ) -> Option<GateMiss> {
        match self.decide(prior, vehicle, t_s) {
            GateVerdict::Skip(m) => Some(m),
            GateVerdict::Search { .. } => None,
        }
    }

    /// The verdict on a frame exposed at `t_s` by the camera of `vehicle`: skip it, or search
    /// it (in the crop where the bundle can be, when the gate crops).
    pub fn decide(&self, prior: &PlatformPrior, vehicle: &VehiclePose, t_s: f64) -> GateVerdict {
        let full = GateVerdict::Search { crop_px: None };
        let k = self.k;
        let sp = prior.sigma_pos_m.max(self.min_sigma_pos_m);
        let sh = prior.sigma_heading_rad.max(self.min_sigma_heading_rad);
        let (sin_h, cos_h) = prior.heading_rad.sin_cos();
        let dt = t_s - prior.t_s;
        let p = Vector3::new(
            prior.p_ne_m.x + prior.speed_mps * dt * cos_h,
            prior.p_ne_m.y + prior.speed_mps * dt * sin_h,
            -prior.deck_height_m,
        );
        let rot = |q: &Vector3<f64>| {
            Vector3::new(cos_h * q.x - sin_h * q.y, sin_h * q.x + cos_h * q.y, q.z)
        };
        let r_ned_frd = vehicle.q_ned_frd.to_rotation_matrix();
        let c = vehicle.p_ned_m + r_ned_frd * self.extrinsic.t_frd_cam_m;
        // 1. Facing: camera in the platform frame (inverse heading rotation).
        let d = c - p;
        let x_c = cos_h * d.x + sin_h * d.y;
        let y_c = -sin_h * d.x + cos_h * d.y;
        if x_c > k * (sp + sh * y_c.abs()) {
            return GateVerdict::Skip(GateMiss::FacingAway);
        }
        // 2. Range.
        let b_off = rot(&self.b_plat_m);
        let b = p + b_off;
        let range = (b - c).norm();
        if range - k * sp - self.radius_m > self.max_range_m {
            return GateVerdict::Skip(GateMiss::OutOfRange);
        }
        // 3. Image.
        let r_ned_cam = r_ned_frd * self.extrinsic.r_frd_cam;
        let bc = r_ned_cam.inverse() * (b - c);
        let r = k * sp + self.radius_m + k * sh * b_off.norm();
        let dist = bc.norm();
        if dist <= r {
            return full;
        }
        let margin = (r / dist).asin();
        let (ax, ay) = (bc.x.atan2(bc.z), bc.y.atan2(bc.z));
        let inside = ax >= -self.half_fov_rad[0] - margin
            && ax <= self.half_fov_rad[1] + margin
            && ay >= -self.half_fov_rad[2] - margin
            && ay <= self.half_fov_rad[3] + margin;
        if !inside {
            return GateVerdict::Skip(GateMiss::OutsideImage);
        }
        // The angular box, in pixels when it stays well in front of the camera.
        let lim = 70f64.to_radians();
        if !self.crop || ax.abs() + margin > lim || ay.abs() + margin > lim {
            return full;
        }
        let e = CROP_EDGE_PX;
        GateVerdict::Search {
            crop_px: Some([
                self.fx * (ax - margin).tan() + self.cx - e,
                self.fy * (ay - margin).tan() + self.cy - e,
                self.fx * (ax + margin).tan() + self.cx + e,
                self.fy * (ay + margin).tan() + self.cy + e,
            ]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::level_attitude;
    use nalgebra::UnitQuaternion;

    fn params() -> Params {
        Params::from_toml_str(Params::default_file_text(), "default.toml").expect("default params")
    }

    /// The default gate with the sigma floors set (so the priors below are used as given).
    fn gate_with_floors(pos_m: f64, heading_rad: f64) -> ViewGate {
        let mut p = params();
        p.vision.gate_min_sigma_pos_m = pos_m;
        p.vision.gate_min_sigma_heading_rad = heading_rad;
        ViewGate::new(&p)
    }

    fn pose_at(p_ned_m: Vector3<f64>, yaw_rad: f64) -> VehiclePose {
        VehiclePose {
            t_s: 0.0,
            p_ned_m,
            v_ned_mps: Vector3::zeros(),
            q_ned_frd: level_attitude(yaw_rad),
            w_frd_radps: Vector3::zeros(),
        }
    }

    fn prior(sigma_pos_m: f64, sigma_heading_rad: f64) -> PlatformPrior {
        PlatformPrior {
            deck_height_m: params().platform.deck_height_m,
            t_s: 0.0,
            p_ne_m: Vector2::zeros(),
            speed_mps: 0.0,
            heading_rad: 0.0,
            sigma_pos_m,
            sigma_heading_rad,
        }
    }

    #[test]
    fn given_camera_behind_plate_facing_it_then_frame_is_searched() {
        // Given the platform at the origin heading north and the vehicle 2.5 m behind, facing north
        let gate = ViewGate::new(&params());
        let v = pose_at(Vector3::new(-2.5, 0.0, -1.0), 0.0);
        // Then the frame is searched, however certain the estimate
        assert_eq!(gate.check(&prior(0.0, 0.0), &v, 0.0), None);
        assert_eq!(gate.check(&prior(2.0, 0.5), &v, 0.0), None);
    }

    #[test]
    fn given_camera_ahead_of_plate_then_it_faces_away_unless_uncertain() {
        // Given the vehicle 3 m ahead of the plate, looking back at it (yaw south)
        let gate = ViewGate::new(&params());
        let v = pose_at(Vector3::new(3.0, 0.0, -1.0), std::f64::consts::PI);
        // Then a confident estimate skips the frame; one with sigma 1.2 m (3 sigma > 3 m) does not
        assert_eq!(
            gate.check(&prior(0.3, 0.05), &v, 0.0),
            Some(GateMiss::FacingAway)
        );
        assert_eq!(gate.check(&prior(1.2, 0.05), &v, 0.0), None);
    }

    #[test]
    fn given_platform_far_away_then_out_of_range() {
        // Given the vehicle 30 m behind the platform, facing it (max range 8 m at 8 px)
        let gate = ViewGate::new(&params());
        assert!((gate.max_range_m() - 460.0 * 0.14 / 8.0).abs() < 1e-9);
        let v = pose_at(Vector3::new(-30.0, 0.0, -1.0), 0.0);
        // Then the frame is skipped, and searched again once 3 sigma could bring it in range
        assert_eq!(
            gate.check(&prior(0.5, 0.05), &v, 0.0),
            Some(GateMiss::OutOfRange)
        );
        assert_eq!(gate.check(&prior(8.0, 0.05), &v, 0.0), None);
    }

    #[test]
    fn given_camera_turned_away_then_outside_image_until_the_margin_covers_it() {
        // Given the vehicle 3 m behind the plate but looking east (bundle 90 deg off the axis)
        let gate = gate_with_floors(0.0, 0.0);
        let v = pose_at(Vector3::new(-3.0, 0.0, -1.0), std::f64::consts::FRAC_PI_2);
        // Then it is outside the image (90 deg off the axis, margin asin(0.6 m / 3.2 m) = 11 deg)
        assert_eq!(
            gate.check(&prior(0.3, 0.05), &v, 0.0),
            Some(GateMiss::OutsideImage)
        );
        // And looking 54 deg off (half field of view 34.8 deg, margin 9 deg) with a tight estimate
        let v45 = pose_at(
            Vector3::new(-3.0, 0.0, -1.0),
            std::f64::consts::FRAC_PI_4 * 1.2,
        );
        assert_eq!(
            gate.check(&prior(0.1, 0.01), &v45, 0.0),
            Some(GateMiss::OutsideImage)
        );
        // But a loose estimate (3 sigma = 3 m at 3 m) keeps it searched
        assert_eq!(gate.check(&prior(1.0, 0.01), &v45, 0.0), None);
    }

    #[test]
    fn given_prior_from_the_past_then_it_is_carried_along_the_heading() {
        // Given a platform estimate 1 s old, at the origin, moving north at 5 m/s
        let gate = ViewGate::new(&params());
        let p = PlatformPrior {
            speed_mps: 5.0,
            ..prior(0.2, 0.02)
        };
        // When the camera is 2 m behind where it is now (5 m north), facing north
        let v = pose_at(Vector3::new(3.0, 0.0, -1.0), 0.0);
        // Then the frame is searched (without the motion the camera would be ahead of the plate)
        assert_eq!(gate.check(&p, &v, 1.0), None);
        assert_eq!(gate.check(&p, &v, 0.0), Some(GateMiss::FacingAway));
    }

    #[test]
    fn given_pitched_camera_then_the_extrinsic_is_used() {
        // Given the vehicle 2.5 m behind the plate, 1 m up, pitched nose up by 60 deg
        let gate = gate_with_floors(0.0, 0.0);
        let mut v = pose_at(Vector3::new(-2.5, 0.0, -1.0), 0.0);
        v.q_ned_frd = UnitQuaternion::from_euler_angles(0.0, 60f64.to_radians(), 0.0);
        // Then the camera (mounted 20 deg down) looks 40 deg up, the bundle is about 10 deg
        // below the horizon, beyond the 27.5 deg half vertical field of view: outside the image
        // with a tight estimate
        assert_eq!(
            gate.check(&prior(0.05, 0.01), &v, 0.0),
            Some(GateMiss::OutsideImage)
        );
    }
}
