//! Vision (paper II-E): the AprilTag bundle on the platform's vertical plate, its pose from the
//! camera pixels, and the platform measurement for the EKF.
//!
//! # Pipeline
//! 1. A camera source ([`source`]) delivers 8-bit grayscale [`Frame`]s, each with its exposure
//!    time in the autopilot time base. Sources are chosen by `camera.source`: `sitl:HOST:PORT`
//!    (the simulator's frame stream, framing in [`source`]), `v4l2:`, `gst:`, `file:` (OpenCV
//!    `VideoCapture`), `dir:` (PGM/PNG through OpenCV imgcodecs).
//! 2. [`TagDetector`]: libapriltag tag36h11 on the full frame or a crop (see *Region of
//!    interest*); only the ids of `vision.tag_ids` are kept, the others (and low-margin or
//!    duplicated ids) are counted in [`DetectCounts`].
//! 3. [`BundlePnp`]: one OpenCV PnP over the corners of every detected bundle tag (4 or 8
//!    points, all on the plate plane). Default `ippe_lm`: `SOLVEPNP_IPPE`, which returns both
//!    solutions of the planar ambiguity, then Levenberg-Marquardt on the chosen one. Measured
//!    (`pnp_methods_compared_on_the_standard_set`, range table): IPPE alone ~60 µs on 8 points,
//!    the LM step ~100 µs more (3 % of a frame) for the same position error (mean 3.7 mm on the
//!    standard set) and a smaller worst heading error (2.4° → 1.4° on the 1.75 m frames);
//!    SQPnP returns one solution and picks the flipped one on far single-tag frames (heading
//!    up to 7°, 2 of 24 frames rejected); `iterative` equals `ippe_lm` at a higher cost.
//! 4. [`VisionPipeline`]: camera → body (fixed extrinsic [`CameraExtrinsic`]) → local NED with
//!    the vehicle pose interpolated at the exposure time ([`PoseHistory`]); P's (north, east),
//!    heading and height, as a [`crate::estimation::PlatformMeasurement`] (`source = Vision`).
//! 5. [`ViewGate`]: with no recent measurement, a frame is searched only if the platform
//!    estimate (widened by its uncertainty) puts the bundle in it; otherwise it is skipped with
//!    outcome `out_of_view` (module `vision::gate`).
//! 6. [`worker::VisionWorker`]: the detector runs off the control path: a capture thread fills a
//!    single-slot mailbox (latest frame wins), a detection thread processes the newest frame and
//!    sends results through a bounded channel (dropped, and counted, when the consumer lags).
//!
//! # Region of interest
//! Once the bundle was measured, the next frames (up to `vision.roi_max_age_frames` later, by
//! frame id) are searched first in a crop ([`PixelRect`]): the box of the used tags' corners and
//! of every bundle corner projected with the measured pose (tags out of view or too small
//! included), grown on each side by `max(roi_min_margin_px, roi_margin_factor x tag edge px)`
//! times the frames elapsed, clamped to the image. The crop is copied into a cached libapriltag
//! image of its size (sizes rounded up to 32 px, origins on a 24 px grid: whole threshold tiles
//! at decimation 2 and 1.5) and its corners are shifted back to full-image coordinates, so the
//! PnP, covariance and rejections see the same kind of corners. The full frame is searched in
//! the same call when the crop gives no bundle tag (at the normal, then the fallback
//! decimation). When a bundle id there has a corner within two threshold tiles of an inner crop
//! edge (`roi_cut`: it may be cut), the crop grown around the cut tags (their box grown by
//! their edge and two tiles, at most half the image: `roi_grown`) is searched once more first;
//! when the found tags moved so far from their prediction that another bundle tag could lie
//! outside the crop (`roi_moved`), a crop that reaches the other tags moved the same way is.
//! Only when that one still cuts a tag or misses one, the full frame. A miss in the crop costs a
//! full frame but loses no detection; the fallback decimation's second full-frame search runs
//! only after a full-frame miss (`dynland bench vision` measures both). The grown crops took
//! the networked app's frame-to-setpoint p99 from 7.1 to 5.6 ms and its p90 from 3.8 to 1.8 ms
//! (`dynland bench latency --seeds 0..3`, moving, session 21): a tag moving more than the crop
//! margin between frames had cost a 6 ms full-frame search.
//!
//! libapriltag is not exactly translation invariant (its quad fit rounds absolute coordinates to
//! 32-bit floats): the same pixels at another image position give corners up to ~0.15 px apart
//! (measured on the standard set), and a crop gives the same spread against the full frame. The
//! same pixels at two crop origins give corners exactly the origin difference apart, and a crop
//! starting at the image origin exactly the full-frame corners.
//!
//! # Frames and conventions
//! - Camera optical frame: x right, y down, z forward. Pixels: OpenCV's convention (centre of
//!   pixel `i` at `u = i`); libapriltag's corners (centre at `i + 0.5`) are shifted by
//!   [`APRILTAG_TO_OPENCV_OFFSET_PX`] before the PnP.
//! - Platform frame: origin P = centre of the base line of the vertical plate on the deck, x
//!   forward, y right, z down. Tags on the plate's back face (plane x = 0, facing −x); tag frame
//!   x = platform +y, tag y = platform +z; corner order as libapriltag's.
//!
//! # Rejection
//! - RMS reprojection error above `vision.max_reproj_rms_px`;
//! - planar ambiguity: IPPE returns the two solutions of the planar pose; the best is kept if
//!   it is level (platform z within `vision.max_platform_tilt_deg` of NED down) and the camera is
//!   behind the plate (sees its back face). If the other solution's error is within
//!   `vision.ambiguity_ratio` of the best's, the frame is used when exactly one of the two
//!   passes those tests; when both pass (seen nearly head-on: the same position, headings apart
//!   by about twice the bearing off the plate's normal) and `vision.ambiguity_merge` is set, both
//!   are refined and merged into one measurement, an equal-weight mixture collapsed to its mean
//!   and covariance (the spread widens it); otherwise the frame is rejected as ambiguous.
//!
//! # Covariance model
//! With J the 2N x 6 Jacobian of the reprojected corners with respect to `[rvec, tvec]`
//! (OpenCV `projectPoints`), the pose covariance is `Σ = σ² (JᵀJ)⁻¹`, σ (px) = max of
//! `vision.corner_sigma_px` and the unbiased residual RMS `sqrt(Σ r² / (2N − 6))`: it grows with
//! the reprojection error, and with the distance d (lateral ∝ σ d / f, along the line of sight
//! ∝ σ d² / (f s), s the tag size) through J. Position: NE block of `R_ned_cam Σ_t R_ned_camᵀ`
//! plus `σ_att² d² I` (vehicle attitude uncertainty `vision.attitude_sigma_deg`) plus `σ_veh² I`
//! (the autopilot's position noise `vision.vehicle_pos_sigma_m`); heading:
//! `gᵀ Σ_r g + σ_yaw²` with g = ∂heading/∂rvec and σ_yaw the autopilot's heading uncertainty
//! (`vision.heading_sigma_deg`): the tag's heading is measured against the vehicle's yaw, whose
//! error against true north is slow (a bias, not noise), so the filter must not average it away;
//! with a wide σ_yaw the platform's course comes from the track of its measured positions,
//! which that bias does not turn.
//!
//! # Linking Debian's libapriltag 3.3
//! The `apriltag` crate (apriltag-sys 0.3) finds Debian's library through pkg-config, which
//! links only `-lapriltag`; that library does not export `image_u8_*` (in
//! `libapriltag-utils.so`) nor `matd_destroy` (exported by no Debian library). The build script
//! (`build_support/apriltag_debian.rs`) adds `-lapriltag-utils` and a one-line C shim for
//! `matd_destroy` (`free`, as upstream: a `matd_t` is one calloc). The 3.2 → 3.3 header change
//! (`int` → `bool` for `refine_edges`/`debug`) keeps every field offset, so the crate's 3.2
//! bindings stay valid. Fallback without libapriltag-dev: `APRILTAG_SYS_METHOD=raw,static`
//! builds the crate's bundled 3.2 source (then the build script adds nothing).

pub mod buffer_time;
mod detector;
mod error;
mod frame;
mod gate;
mod history;
mod pipeline;
mod pnp;
pub mod source;
pub mod worker;

pub use detector::{
    DetectCounts, PixelRect, SearchKind, TagDetector, TagObservation, APRILTAG_TO_OPENCV_OFFSET_PX,
};
pub use error::VisionError;
pub use frame::{Frame, FramePixels};
pub use gate::{GateMiss, PlatformPrior, ViewGate};
pub use history::{PoseHistory, PoseLookupError, VehiclePose};
pub use pipeline::{
    level_attitude, CameraExtrinsic, PlatformFix, VisionDemand, VisionOutcome, VisionOutput,
    VisionPipeline, VisionStatus,
};
pub use pnp::{BundleModel, BundlePnp, CameraPose, PnpResult};
