//! The view gate: can the bundle be in this frame at all, according to the platform estimate?
//!
//! With no recent measurement every frame costs a full-frame search (and the fallback
//! decimation's second one when it finds nothing): about 6 ms on this machine, most of the
//! vision budget while the platform is still behind, beside or far from the camera, or while a
//! gust or the deck's blind zone has turned the tags out of the image. The gate skips those
//! frames. It is conservative: each test is widened by `k = vision.gate_sigmas` times the
//! estimate's uncertainty, and without an estimate or a vehicle pose every frame is searched.
//! The uncertainty: the platform position's 1 sigma `σp` (horizontal, worst direction) with a
//! floor, `gate_min_sigma_pos_m` on GPS alone (it covers an over-confident GPS estimate: the
//! two receivers' common error, EKF2's offset) and `gate_min_sigma_pos_vision_m` while the
//! estimate holds a tag measurement at most `gate_vision_max_age_s` old (its frame is then the
//! camera's own); the deck height's `σd` (the autopilot's vertical offset: the params' prior
//! before a tag measured it); the heading's `σθ`, floored at `gate_min_sigma_heading_deg`.
//!
//! With the camera centre `c`, P the platform reference point (`-deck_height_m` down), the
//! bundle centre `B` (mean of the tag centres) and its radius `ρ` (farthest tag corner from `B`),
//! tag `i`'s centre `T_i` and half diagonal `ρ_i`, the frame is searched unless one of:
//! 1. *Facing away*: the tags are on the plate's back face (normal `−x_platform`); the camera
//!    is in front of that plane by more than `k (σp + σθ |y_c|)`, `y_c` its lateral offset
//!    (a heading error `δθ` moves the plane by about `δθ |y_c|` at the camera).
//! 2. *Out of range*: `|B − c| − k sqrt(σp² + σd²) − ρ > fx s_max / gate_min_tag_px` (the
//!    largest tag, fronto-parallel at the nearest distance allowed, would be imaged smaller
//!    than `gate_min_tag_px`).
//! 3. *Outside the image*: no tag's centre can be in the image. The detector keeps a tag only
//!    with its four corners in the image, and the image of a square's centre (the crossing of
//!    its diagonals) lies inside the image of its corners, so a tag whose centre is out of the
//!    image gives nothing. The position error is an ellipsoid, `k σp` across and `k σd` up and
//!    down; its projection on the camera's xz plane (x right, y down, z forward) lies in a
//!    disc of radius `e_xz = k sqrt(σp² + σd² (x_D² + z_D²))`, `x_D`, `z_D` the camera axes'
//!    down components, and likewise on the yz plane (`e_yz`). With `r_xi = e_xz + k σθ |T_i − P|`
//!    (`r_yi` likewise) and `t_i` = T_i in the camera frame, tag `i` can be in the image unless
//!    the angles `atan2(t_x, t_z)` and `atan2(t_y, t_z)` lie outside the image's half fields of
//!    view (pinhole, from the principal point to each edge) by more than
//!    `asin(r_xi / |(t_x, t_z)|)` and `asin(r_yi / |(t_y, t_z)|)` (a disc of radius r around a
//!    point at distance d subtends ±asin(r / d); a nearer one can; behind the camera the angles
//!    exceed 90°).
//!
//! When the frame is searched and `vision.gate_crop` is on (pinhole camera, no distortion),
//! the union over the tags that can be in the image of their angular boxes (the same bounds
//! with `r_xi + ρ_i` and `r_yi + ρ_i`) around `T_i`'s direction, gives the crop where they can be
//! (plus 8 px): the detector searches only there, and the full frame only when a tag found may
//! be cut by the crop's edge.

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
    /// 1-sigma of the deck height at `t_s` (the autopilot's vertical offset), m.
    pub sigma_deck_m: f64,
    /// Time since the newest tag measurement the estimate holds, at `t_s` (infinite: none), s.
    pub vision_age_s: f64,
}

impl PlatformPrior {
    /// The gate's view of an EKF estimate with the deck at `deck_height_m` (1-sigma
    /// `sigma_deck_m`); `t_last_vision_s` is the newest tag measurement the filter fused (NaN:
    /// none).
    pub fn from_estimate(
        e: &PlatformEstimate,
        deck_height_m: f64,
        sigma_deck_m: f64,
        t_last_vision_s: f64,
    ) -> Self {
        let age = e.t_s - t_last_vision_s;
        Self {
            deck_height_m,
            sigma_deck_m,
            vision_age_s: if age.is_nan() {
                f64::INFINITY
            } else {
                age.max(0.0)
            },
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
    min_sigma_pos_vision_m: f64,
    vision_max_age_s: f64,
    min_sigma_heading_rad: f64,
    max_range_m: f64,
    /// Bundle centre B in the platform frame, m.
    b_plat_m: Vector3<f64>,
    /// Farthest tag corner from B, m.
    radius_m: f64,
    /// Each tag's centre in the platform frame and its half diagonal, m.
    tags: Vec<(Vector3<f64>, f64)>,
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
            min_sigma_pos_vision_m: v.gate_min_sigma_pos_vision_m,
            vision_max_age_s: v.gate_vision_max_age_s,
            min_sigma_heading_rad: v.gate_min_sigma_heading_rad,
            max_range_m: c.fx_px.max(c.fy_px) * s_max / v.gate_min_tag_px,
            b_plat_m,
            radius_m,
            tags: v
                .tag_centres_yz_m
                .iter()
                .zip(&v.tag_sizes_m)
                .map(|(t, s)| {
                    (
                        Vector3::new(0.0, t[0], t[1]),
                        s * std::f64::consts::FRAC_1_SQRT_2,
                    )
                })
                .collect(),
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
        let floor = if prior.vision_age_s <= self.vision_max_age_s {
            self.min_sigma_pos_vision_m
        } else {
            self.min_sigma_pos_m
        };
        let sp = prior.sigma_pos_m.max(floor);
        let sd = prior.sigma_deck_m.max(0.0);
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
        let b = p + rot(&self.b_plat_m);
        let range = (b - c).norm();
        if range - k * sp.hypot(sd) - self.radius_m > self.max_range_m {
            return GateVerdict::Skip(GateMiss::OutOfRange);
        }
        // 3. Image, tag by tag: the union of the angular boxes of the tags that can be in it.
        let r_cam_ned = (r_ned_frd * self.extrinsic.r_frd_cam).inverse();
        // The position error: a disc of k sp across, k sd up and down (an ellipsoid). Its
        // projection on the camera's xz plane lies in a disc of radius
        // k sqrt(sp^2 + sd^2 (x_D^2 + z_D^2)), x_D and z_D the camera axes' down components;
        // likewise on the yz plane.
        let axes = r_cam_ned.matrix();
        let (x_d, y_d, z_d) = (axes[(0, 2)], axes[(1, 2)], axes[(2, 2)]);
        let (sd2, zd2) = (sd * sd, z_d * z_d);
        let e_xz = k * (sp * sp + sd2 * (x_d * x_d + zd2)).sqrt();
        let e_yz = k * (sp * sp + sd2 * (y_d * y_d + zd2)).sqrt();
        let lim = 70f64.to_radians();
        let mut any = false;
        let mut whole = !self.crop;
        let mut bx = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        for (t_plat, half_diag) in &self.tags {
            let t_off = rot(t_plat);
            let tc = r_cam_ned * (p + t_off - c);
            let heading = k * sh * t_off.norm();
            let (r_x, r_y) = (e_xz + heading, e_yz + heading);
            // A ball of radius R around the tag's centre projects on the camera's xz (yz) plane
            // to a disc of radius R: its azimuth (elevation) lies within asin(R / d_xz) of the
            // centre's.
            let (d_x, d_y) = (tc.x.hypot(tc.z), tc.y.hypot(tc.z));
            let (ax, ay) = (tc.x.atan2(tc.z), tc.y.atan2(tc.z));
            // Either bound may be void (the camera within the ball's disc on that plane).
            let az_in = within_fov(ax, self.half_fov_rad[0], self.half_fov_rad[1], r_x, d_x);
            let el_in = within_fov(ay, self.half_fov_rad[2], self.half_fov_rad[3], r_y, d_y);
            if !(az_in && el_in) {
                continue;
            }
            any = true;
            let (rr_x, rr_y) = (r_x + half_diag, r_y + half_diag);
            if whole || d_x <= rr_x || d_y <= rr_y {
                whole = true;
                continue;
            }
            let (mx, my) = ((rr_x / d_x).asin(), (rr_y / d_y).asin());
            if ax.abs() + mx > lim || ay.abs() + my > lim {
                whole = true;
                continue;
            }
            bx = [
                bx[0].min(self.fx * (ax - mx).tan() + self.cx),
                bx[1].min(self.fy * (ay - my).tan() + self.cy),
                bx[2].max(self.fx * (ax + mx).tan() + self.cx),
                bx[3].max(self.fy * (ay + my).tan() + self.cy),
            ];
        }
        if !any {
            return GateVerdict::Skip(GateMiss::OutsideImage);
        }
        if whole {
            return full;
        }
        let e = CROP_EDGE_PX;
        GateVerdict::Search {
            crop_px: Some([bx[0] - e, bx[1] - e, bx[2] + e, bx[3] + e]),
        }
    }
}

/// Whether a disc of radius `r_m` whose centre is `d_m` away, in direction `angle_rad`, reaches
/// the field of view `[-lo_rad, hi_rad]`: it spans `±asin(r / d)` around `angle_rad`; a disc
/// that holds the camera (`d <= r`) reaches every direction.
fn within_fov(angle_rad: f64, lo_rad: f64, hi_rad: f64, r_m: f64, d_m: f64) -> bool {
    d_m <= r_m || {
        let m = (r_m / d_m).asin();
        angle_rad >= -lo_rad - m && angle_rad <= hi_rad + m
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
            sigma_deck_m: 0.0,
            vision_age_s: f64::INFINITY,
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

    /// The corners of each bundle tag imaged by the camera of `v` (pinhole, OpenCV px), with the
    /// platform truly at `p_ne_m`, heading `heading_rad`, deck `deck_height_m` up.
    fn true_corners(
        p: &Params,
        v: &VehiclePose,
        p_ne_m: Vector2<f64>,
        heading_rad: f64,
        deck_height_m: f64,
    ) -> Vec<Option<[[f64; 2]; 4]>> {
        let ext = CameraExtrinsic::new(&p.camera);
        let r_ned_frd = v.q_ned_frd.to_rotation_matrix();
        let c = v.p_ned_m + r_ned_frd * ext.t_frd_cam_m;
        let r_cam_ned = (r_ned_frd * ext.r_frd_cam).inverse();
        let (sh, ch) = heading_rad.sin_cos();
        let cam = &p.camera;
        p.vision
            .tag_centres_yz_m
            .iter()
            .zip(&p.vision.tag_sizes_m)
            .map(|(t, size)| {
                let h = size / 2.0;
                let mut out = [[0.0; 2]; 4];
                for (k, (dy, dz)) in [(-h, -h), (h, -h), (h, h), (-h, h)].iter().enumerate() {
                    let (y, z) = (t[0] + dy, t[1] + dz);
                    let w = Vector3::new(p_ne_m.x - sh * y, p_ne_m.y + ch * y, -deck_height_m + z);
                    let q = r_cam_ned * (w - c);
                    if q.z <= 1e-3 {
                        return None;
                    }
                    out[k] = [
                        cam.fx_px * q.x / q.z + cam.cx_px,
                        cam.fy_px * q.y / q.z + cam.cy_px,
                    ];
                }
                Some(out)
            })
            .collect()
    }

    #[test]
    fn given_errors_within_the_gate_sigmas_then_no_tag_in_view_is_skipped_or_cropped_out() {
        use rand::{Rng, SeedableRng};
        // Given random camera poses around the platform and priors whose errors (position,
        // deck height, heading) stay within 0.95 k sigma of the truth
        let p = params();
        let gate = ViewGate::new(&p);
        let k = p.vision.gate_sigmas;
        let (w, h) = (f64::from(p.camera.width_px), f64::from(p.camera.height_px));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17);
        let (mut in_view, mut cropped) = (0, 0);
        for _ in 0..20_000 {
            let truth_ne = Vector2::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            let truth_heading = rng.random_range(-0.5..0.5);
            let truth_deck = 0.4 + rng.random_range(-0.6..0.6);
            let vision = rng.random_bool(0.5);
            let sp: f64 = if vision {
                rng.random_range(0.0..0.15)
            } else {
                rng.random_range(0.0..0.6)
            };
            let sd = if vision {
                rng.random_range(0.0..0.1)
            } else {
                0.5
            };
            let sh: f64 = rng.random_range(0.0..0.1);
            let floor = if vision {
                p.vision.gate_min_sigma_pos_vision_m
            } else {
                p.vision.gate_min_sigma_pos_m
            };
            let (ep, ed, eh) = (
                0.95 * k * sp.max(floor),
                0.95 * k * sd,
                0.95 * k * sh.max(p.vision.gate_min_sigma_heading_rad),
            );
            // An error inside the ellipsoid (x^2 + y^2) / ep^2 + z^2 / ed^2 <= 1.
            let (ex, ey, ez) = loop {
                let e = (
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                );
                if e.0 * e.0 + e.1 * e.1 + e.2 * e.2 <= 1.0 {
                    break (e.0 * ep, e.1 * ep, e.2 * ed);
                }
            };
            let prior = PlatformPrior {
                t_s: 0.0,
                p_ne_m: truth_ne + Vector2::new(ex, ey),
                speed_mps: 0.0,
                heading_rad: truth_heading + rng.random_range(-1.0..1.0) * eh,
                sigma_pos_m: sp,
                sigma_heading_rad: sh,
                deck_height_m: truth_deck - ez,
                sigma_deck_m: sd,
                vision_age_s: if vision { 0.5 } else { f64::INFINITY },
            };
            // The camera 0.2-4 m behind the plate, up to 1.5 m aside and 0-2 m above the deck,
            // looking roughly forward with up to 35 deg of roll and pitch.
            let (bx, by) = (-rng.random_range(0.2..4.0), rng.random_range(-1.5..1.5));
            let (sh_t, ch_t) = truth_heading.sin_cos();
            let pos = Vector3::new(
                truth_ne.x + ch_t * bx - sh_t * by,
                truth_ne.y + sh_t * bx + ch_t * by,
                -truth_deck - rng.random_range(0.0..2.0),
            );
            let q = UnitQuaternion::from_euler_angles(
                rng.random_range(-0.6..0.6),
                rng.random_range(-0.6..0.6),
                truth_heading + rng.random_range(-0.8..0.8),
            );
            let v = VehiclePose {
                q_ned_frd: q,
                ..pose_at(pos, 0.0)
            };
            let verdict = gate.decide(&prior, &v, 0.0);
            for corners in true_corners(&p, &v, truth_ne, truth_heading, truth_deck)
                .into_iter()
                .flatten()
            {
                let whole = corners
                    .iter()
                    .all(|&[u, vv]| u >= -0.5 && vv >= -0.5 && u <= w - 0.5 && vv <= h - 0.5);
                if !whole {
                    continue;
                }
                in_view += 1;
                // Then a tag wholly in the image is searched, inside the crop when there is one
                match verdict {
                    GateVerdict::Skip(m) => {
                        panic!("{m:?}: a tag in view skipped ({prior:?}, {v:?})")
                    }
                    GateVerdict::Search { crop_px: Some(b) } => {
                        cropped += 1;
                        for [u, vv] in corners {
                            assert!(
                                u >= b[0] && vv >= b[1] && u <= b[2] && vv <= b[3],
                                "corner ({u:.1}, {vv:.1}) outside the crop {b:?}"
                            );
                        }
                    }
                    GateVerdict::Search { crop_px: None } => {}
                }
            }
        }
        assert!(
            in_view > 2_000 && cropped > 500,
            "{in_view} tags in view, {cropped} cropped"
        );
    }

    #[test]
    fn given_a_recent_tag_measurement_then_the_smaller_floor_lets_a_turned_away_view_be_skipped() {
        // Given the vehicle 1.8 m behind the plate, level, 0.3 m above the deck, pitched nose
        // down by 35 deg (a gust): the tags (0.07-0.2 m above the deck) lie above the image
        let gate = gate_with_floors(0.3, 0.02);
        let mut v = pose_at(Vector3::new(-1.8, 0.0, -0.7), 0.0);
        v.q_ned_frd = UnitQuaternion::from_euler_angles(0.0, -35f64.to_radians(), 0.0);
        let tight = PlatformPrior {
            sigma_deck_m: 0.04,
            ..prior(0.03, 0.01)
        };
        // When the estimate holds a tag measurement 0.5 s old, the vision floor (0.05 m) applies:
        // skipped
        let anchored = PlatformPrior {
            vision_age_s: 0.5,
            ..tight
        };
        assert_eq!(gate.check(&anchored, &v, 0.0), Some(GateMiss::OutsideImage));
        // But on GPS alone (or a measurement older than gate_vision_max_age_s) the 0.3 m floor
        // keeps it searched
        let stale = PlatformPrior {
            vision_age_s: 2.5,
            ..tight
        };
        assert_eq!(gate.check(&stale, &v, 0.0), None);
        assert_eq!(gate.check(&tight, &v, 0.0), None);
    }

    #[test]
    fn given_the_deck_height_unknown_then_a_view_above_the_tags_is_still_searched() {
        // Given the vehicle 3 m behind the plate, 4.5 m above the deck, level (the camera 20 deg
        // down): by the estimate's deck height the tags are 37 deg below the optical axis, below
        // the image (27.5 deg)
        let gate = gate_with_floors(0.1, 0.02);
        let v = pose_at(Vector3::new(-3.0, 0.0, -4.9), 0.0);
        let known = PlatformPrior {
            sigma_deck_m: 0.0,
            ..prior(0.1, 0.01)
        };
        assert_eq!(gate.check(&known, &v, 0.0), Some(GateMiss::OutsideImage));
        // When the deck height is only known to 0.5 m (1 sigma: the prior before any tag), they
        // may be 1.5 m higher: searched
        let unknown = PlatformPrior {
            sigma_deck_m: 0.5,
            ..known
        };
        assert_eq!(gate.check(&unknown, &v, 0.0), None);
    }
}
