//! The camera's inputs from the world (one place for the simulator's camera shell and the
//! in-process campaign runner): the platform and tag geometry as a [`SceneGeometry`], and the
//! body and platform poses with their rates for the renderer. The camera module itself knows
//! nothing of [`World`].

use crate::camera::{BodyState, PlatformPose as CameraPlatformPose, SceneGeometry, TagSpec};
use crate::world::World;

/// The renderer's scene from the world's platform and tags.
pub fn scene_of(world: &World) -> SceneGeometry {
    let g = world.platform_geometry();
    SceneGeometry {
        deck_height_m: g.deck_height_m,
        deck_length_m: g.deck_length_m,
        deck_width_m: g.deck_width_m,
        plate_width_m: g.plate_width_m,
        plate_height_m: g.plate_height_m,
        tags: world
            .tag_layout()
            .iter()
            .map(|t| TagSpec {
                id: u16::try_from(t.id).unwrap_or(u16::MAX),
                size_m: t.size_m,
                centre_yz_platform_m: [t.centre_plat_m.y, t.centre_plat_m.z],
            })
            .collect(),
        shading: Default::default(),
    }
}

/// The quadrotor body and the platform as the renderer wants them (with their rates, for
/// motion blur), at the world's current time.
pub fn camera_poses(world: &World) -> (BodyState, CameraPlatformPose) {
    let q = world.quad_state();
    let p = world.platform_pose();
    (
        BodyState {
            p_ned_m: q.p_ned_m,
            q_ned_frd: q.q_ned_frd,
            v_ned_m_s: q.v_ned_mps,
            w_frd_rad_s: q.omega_frd_radps,
        },
        CameraPlatformPose {
            p_ned_m: p.p_ned_m,
            heading_rad: p.heading_rad,
            v_ned_m_s: p.v_ned_mps,
            heading_rate_rad_s: p.yaw_rate_radps,
        },
    )
}
