//! Camera renderer of the simulator: renders the 8-bit grayscale frames of the quadrotor's
//! front camera (pinhole + optional Brown-Conrady distortion, mounted pitched down on the body)
//! showing the textured ground, the sky, and the platform's deck and vertical plate with its
//! tag36h11 bundle, for the app's AprilTag detector to work on real pixels.
//!
//! Frames: world local NED, body FRD, camera optical (x right, y down, z forward), platform
//! (origin at the centre of the plate's base line on the deck, x forward, y right, z down).
//! Pixels: OpenCV convention (centre of pixel column `i` at `u = i`). libapriltag reports
//! corners with the centre of pixel `i` at `i + 0.5`: add [`APRILTAG_PIXEL_OFFSET_PX`] to
//! go from this module's pixel coordinates to libapriltag's.
//!
//! Cost: rays through the pixels are fixed by the intrinsics and precomputed in
//! [`Renderer::new`] (or affine without distortion); per frame, ground and sky are a
//! vectorised per-row texture lookup, the deck/plate/tags are ray-cast only inside the
//! platform's projected bounding box, and only pixels whose corners see different surfaces or
//! tag colours are supersampled. Measure with `cargo bench -p dynland-sitl --bench render`.
//!
//! Self-contained: its own config ([`CameraConfig`]) and scene inputs ([`SceneGeometry`],
//! [`BodyState`], [`PlatformPose`]).

mod config;
mod model;
mod noise;
mod render;
mod scene;
mod tags;
mod texture;

pub use config::{CameraConfig, CameraError};
pub use model::{CameraModel, CameraPose};
pub use render::{write_pgm, FrameInfo, FrameStamp, Isa, PixelWindow, Renderer, TagCornersPx};
pub use scene::{BodyState, PlatformPose, SceneGeometry, Shading, TagSpec, MAX_TAGS};
pub use tags::{tag36h11_cell_mask, tag36h11_raster, TAG36H11_CODE_COUNT, TAG_TOTAL_CELLS};

/// Offset (px, both axes) from this module's pixel coordinates (pixel centre at integers) to
/// libapriltag's detection coordinates (pixel centre at `+0.5`).
pub const APRILTAG_PIXEL_OFFSET_PX: f64 = 0.5;
