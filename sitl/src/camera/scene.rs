//! Scene inputs of the renderer: platform geometry with its tags, and the poses of the quadrotor
//! and of the platform. Self-contained (no dependency on the world/physics modules).

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::config::{check_range, invalid, CameraError};
use super::tags::TAG36H11_CODE_COUNT;

/// Largest number of tags a scene may carry (buffers are sized for it in `Renderer::new`).
pub const MAX_TAGS: usize = 8;

/// One tag36h11 tag on the back face (the face looking towards platform −x) of the vertical
/// plate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TagSpec {
    /// tag36h11 id (0..587).
    pub id: u16,
    /// Edge length of the black border square (m), as AprilTag defines the tag size. The white
    /// outer border adds one more cell (size/8) on each side.
    pub size_m: f64,
    /// Centre of the tag on the plate, `[y, z]` in the platform frame (m); x is 0 (the plate).
    /// Negative z is above the deck.
    pub centre_yz_platform_m: [f64; 2],
}

/// Grey levels (0..255, before noise) of the scene's surfaces.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Shading {
    /// Sky, above the horizon.
    pub sky_grey: f64,
    /// Mean of the ground texture.
    pub ground_mean_grey: f64,
    /// Peak deviation of the ground texture around its mean.
    pub ground_contrast_grey: f64,
    /// Horizontal deck surface.
    pub deck_grey: f64,
    /// Vertical plate, both faces (outside the tags).
    pub plate_grey: f64,
    /// White cells of the tags (including the outer white border).
    pub tag_white_grey: f64,
    /// Black cells of the tags.
    pub tag_black_grey: f64,
}

impl Default for Shading {
    fn default() -> Self {
        Self {
            sky_grey: 215.0,
            ground_mean_grey: 105.0,
            ground_contrast_grey: 45.0,
            deck_grey: 150.0,
            plate_grey: 165.0,
            tag_white_grey: 235.0,
            tag_black_grey: 25.0,
        }
    }
}

/// Geometry of the platform (in its own frame: origin at the centre of the base line of the
/// vertical plate on the deck surface, x forward, y right, z down) and its tags.
///
/// Deck: `x ∈ [−deck_length_m, 0]`, `y ∈ ±deck_width_m/2`, `z = 0`.
/// Plate: `x = 0`, `y ∈ ±plate_width_m/2`, `z ∈ [−plate_height_m, 0]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneGeometry {
    /// Height of the deck surface above the ground (m); used by
    /// [`PlatformPose::level_on_ground`].
    pub deck_height_m: f64,
    /// Deck length along platform x (m).
    pub deck_length_m: f64,
    /// Deck width along platform y (m).
    pub deck_width_m: f64,
    /// Plate width along platform y (m).
    pub plate_width_m: f64,
    /// Plate height above the deck (m).
    pub plate_height_m: f64,
    /// Tags on the plate's back face.
    pub tags: Vec<TagSpec>,
    /// Surface grey levels.
    #[serde(default)]
    pub shading: Shading,
}

impl Default for SceneGeometry {
    /// The paper's platform: 60 x 60 cm deck 0.4 m above the ground, 60 x 30 cm plate, a 14 cm
    /// tag (id 0, centre 20 cm above the deck) above a 5 cm tag (id 1, centre 7 cm above).
    fn default() -> Self {
        Self {
            deck_height_m: 0.4,
            deck_length_m: 0.6,
            deck_width_m: 0.6,
            plate_width_m: 0.6,
            plate_height_m: 0.3,
            tags: vec![
                TagSpec {
                    id: 0,
                    size_m: 0.14,
                    centre_yz_platform_m: [0.0, -0.20],
                },
                TagSpec {
                    id: 1,
                    size_m: 0.05,
                    centre_yz_platform_m: [0.0, -0.07],
                },
            ],
            shading: Shading::default(),
        }
    }
}

impl SceneGeometry {
    /// Checks sizes, tag ids, that every tag (with its white border) lies on the plate and that
    /// tags do not overlap.
    pub fn validate(&self) -> Result<(), CameraError> {
        check_range("deck_height_m", self.deck_height_m, 0.0, 10.0)?;
        check_range("deck_length_m", self.deck_length_m, 0.01, 20.0)?;
        check_range("deck_width_m", self.deck_width_m, 0.01, 20.0)?;
        check_range("plate_width_m", self.plate_width_m, 0.01, 20.0)?;
        check_range("plate_height_m", self.plate_height_m, 0.01, 20.0)?;
        let s = &self.shading;
        for (key, v) in [
            ("shading.sky_grey", s.sky_grey),
            ("shading.ground_mean_grey", s.ground_mean_grey),
            ("shading.ground_contrast_grey", s.ground_contrast_grey),
            ("shading.deck_grey", s.deck_grey),
            ("shading.plate_grey", s.plate_grey),
            ("shading.tag_white_grey", s.tag_white_grey),
            ("shading.tag_black_grey", s.tag_black_grey),
        ] {
            check_range(key, v, 0.0, 255.0)?;
        }
        if self.tags.len() > MAX_TAGS {
            return Err(invalid(
                "tags",
                format!("{} tags", self.tags.len()),
                &format!("expected at most {MAX_TAGS}"),
            ));
        }
        for (i, t) in self.tags.iter().enumerate() {
            if usize::from(t.id) >= TAG36H11_CODE_COUNT {
                return Err(invalid(
                    &format!("tags[{i}].id"),
                    t.id,
                    &format!("expected a tag36h11 id in 0..{TAG36H11_CODE_COUNT}"),
                ));
            }
            check_range(&format!("tags[{i}].size_m"), t.size_m, 0.005, 10.0)?;
            let half = 0.5 * t.outer_size_m();
            let [y, z] = t.centre_yz_platform_m;
            let (yl, zl) = (0.5 * self.plate_width_m, self.plate_height_m);
            let key = format!("tags[{i}].centre_yz_platform_m");
            if !(y.is_finite() && z.is_finite())
                || y - half < -yl - 1e-9
                || y + half > yl + 1e-9
                || z - half < -zl - 1e-9
                || z + half > 1e-9
            {
                return Err(invalid(
                    &key,
                    format!("[{y}, {z}]"),
                    &format!(
                        "the tag with its white border ({:.4} m) must lie on the plate, \
                         y in [{}, {}], z in [{}, 0]",
                        2.0 * half,
                        -yl,
                        yl,
                        -zl
                    ),
                ));
            }
            for (j, u) in self.tags.iter().enumerate().take(i) {
                let d = 0.5 * (t.outer_size_m() + u.outer_size_m());
                let dy = (y - u.centre_yz_platform_m[0]).abs();
                let dz = (z - u.centre_yz_platform_m[1]).abs();
                if dy < d && dz < d {
                    return Err(invalid(
                        &key,
                        format!("[{y}, {z}]"),
                        &format!("tag {i} overlaps tag {j} (white borders included)"),
                    ));
                }
            }
        }
        Ok(())
    }
}

impl TagSpec {
    /// Edge of the whole tag including the white outer border (m): 10/8 of `size_m`.
    pub fn outer_size_m(&self) -> f64 {
        self.size_m * 10.0 / 8.0
    }

    /// The 4 corners of the black border square in the platform frame, in libapriltag's
    /// detection order: tag-frame (−1, +1), (+1, +1), (+1, −1), (−1, −1), where the tag frame
    /// has x to the viewer's right (platform +y) and y down (platform +z). Seen from behind the
    /// plate: bottom-left, bottom-right, top-right, top-left.
    pub fn corners_platform_m(&self) -> [Vector3<f64>; 4] {
        let h = 0.5 * self.size_m;
        let [y, z] = self.centre_yz_platform_m;
        [(-1.0, 1.0), (1.0, 1.0), (1.0, -1.0), (-1.0, -1.0)]
            .map(|(tx, ty)| Vector3::new(0.0, y + tx * h, z + ty * h))
    }
}

/// Pose (and optional velocity, for motion blur) of the quadrotor body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyState {
    /// Body origin in local NED (m).
    pub p_ned_m: Vector3<f64>,
    /// Rotation of body FRD vectors into NED.
    pub q_ned_frd: UnitQuaternion<f64>,
    /// Body velocity in NED (m/s); only used for motion blur.
    pub v_ned_m_s: Vector3<f64>,
    /// Body angular rate in FRD (rad/s); only used for motion blur.
    pub w_frd_rad_s: Vector3<f64>,
}

impl BodyState {
    /// A body at rest with the given pose.
    pub fn at_rest(p_ned_m: Vector3<f64>, q_ned_frd: UnitQuaternion<f64>) -> Self {
        Self {
            p_ned_m,
            q_ned_frd,
            v_ned_m_s: Vector3::zeros(),
            w_frd_rad_s: Vector3::zeros(),
        }
    }

    /// The pose extrapolated `dt_s` seconds ahead at constant velocity and body rate.
    pub fn extrapolated(&self, dt_s: f64) -> Self {
        Self {
            p_ned_m: self.p_ned_m + self.v_ned_m_s * dt_s,
            q_ned_frd: self.q_ned_frd * UnitQuaternion::from_scaled_axis(self.w_frd_rad_s * dt_s),
            ..*self
        }
    }
}

/// Pose of the (level) platform, and its motion for motion blur.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlatformPose {
    /// Platform origin P (centre of the plate's base line on the deck surface) in NED (m).
    pub p_ned_m: Vector3<f64>,
    /// Heading of platform x, from north towards east (rad).
    pub heading_rad: f64,
    /// Velocity of P in NED (m/s); only used for motion blur.
    pub v_ned_m_s: Vector3<f64>,
    /// Heading rate (rad/s); only used for motion blur.
    pub heading_rate_rad_s: f64,
}

impl PlatformPose {
    /// A platform at rest with P at `(north, east)` and the deck `scene.deck_height_m` above the
    /// ground.
    pub fn level_on_ground(
        north_m: f64,
        east_m: f64,
        heading_rad: f64,
        scene: &SceneGeometry,
    ) -> Self {
        Self {
            p_ned_m: Vector3::new(north_m, east_m, -scene.deck_height_m),
            heading_rad,
            v_ned_m_s: Vector3::zeros(),
            heading_rate_rad_s: 0.0,
        }
    }

    /// The pose extrapolated `dt_s` seconds ahead at constant velocity and heading rate.
    pub fn extrapolated(&self, dt_s: f64) -> Self {
        Self {
            p_ned_m: self.p_ned_m + self.v_ned_m_s * dt_s,
            heading_rad: self.heading_rad + self.heading_rate_rad_s * dt_s,
            ..*self
        }
    }

    /// Rotation of platform-frame vectors into NED (a yaw about NED z).
    pub fn q_ned_platform(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.heading_rad)
    }

    /// A platform-frame point expressed in NED (m).
    pub fn to_ned(&self, p_platform_m: &Vector3<f64>) -> Vector3<f64> {
        self.p_ned_m + self.q_ned_platform() * p_platform_m
    }

    /// NED point → platform frame (inverse of [`Self::to_ned`]).
    pub fn to_platform(&self, p_ned_m: &Vector3<f64>) -> Vector3<f64> {
        self.q_ned_platform().inverse() * (p_ned_m - self.p_ned_m)
    }
}
