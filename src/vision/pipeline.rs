//! The pure vision core: frame → bundle tags → PnP → platform pose in local NED → EKF
//! measurement, with its status for the log. No clock: the frame carries its exposure time
//! and the vehicle pose at that time comes from a [`PoseHistory`].

use super::detector::{DetectCounts, PixelRect, TagDetector, TagObservation};
use super::error::VisionError;
use super::frame::{Frame, FramePixels};
use super::gate::{GateMiss, GateVerdict, PlatformPrior, ViewGate};
use super::history::{PoseHistory, VehiclePose};
use super::pnp::{BundlePnp, CameraPose};
use crate::estimation::{wrap_pi, MeasurementSource, PlatformMeasurement};
use crate::params::{CameraParams, Params, VisionParams};
use nalgebra::{Matrix2, Matrix3, Rotation3, UnitQuaternion, Vector2, Vector3};
use serde::Serialize;
use std::time::Instant;

/// Camera mount: the optical frame (x right, y down, z forward) in body FRD.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraExtrinsic {
    /// Rotation of camera-frame vectors into body FRD.
    pub r_frd_cam: Rotation3<f64>,
    /// Optical centre in body FRD, m.
    pub t_frd_cam_m: Vector3<f64>,
}

impl CameraExtrinsic {
    /// From the params: at zero pitch camera x = body y, camera y = body z, camera z = body x;
    /// pitched down by θ = a rotation about body y by −θ.
    pub fn new(camera: &CameraParams) -> Self {
        let base = Rotation3::from_matrix_unchecked(Matrix3::new(
            0.0, 0.0, 1.0, //
            1.0, 0.0, 0.0, //
            0.0, 1.0, 0.0,
        ));
        let pitch = Rotation3::from_axis_angle(&Vector3::y_axis(), -camera.mount_pitch_down_rad);
        Self {
            r_frd_cam: pitch * base,
            t_frd_cam_m: Vector3::from(camera.mount_t_frd_m),
        }
    }
}

/// How much of a frame the mission needs searched ([`VisionPipeline::set_demand`]; the node
/// says it per phase, `CompanionNode::vision_demand`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum VisionDemand {
    /// Every search: the predicted crop, the view gate's, and the full frame when they do not
    /// answer (take-off, Search, Landing: the tags must be found wherever they are).
    #[default]
    Full,
    /// Only where the tags can be: the crop predicted from the last measurement or the view
    /// gate's, never the full frame (End: a fresh tag height is evidence of being down, but the
    /// camera on the deck rarely sees the whole tags, and a full-frame search that finds
    /// nothing costs 3-7 ms a frame).
    Crops,
    /// No search (the vehicle is handed back, or the mission is over).
    Off,
}

/// What became of one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum VisionOutcome {
    /// A platform measurement was produced.
    Measured,
    /// No bundle tag in the frame.
    NoBundle,
    /// Not searched: the view gate puts the bundle out of this frame (see `status.gate`).
    OutOfView,
    /// Not searched: the mission needs no search of this frame ([`VisionDemand`]: after the
    /// hand-back, or in End with no crop where the tags can be).
    NotNeeded,
    /// OpenCV found no pose.
    PnpFailed,
    /// RMS reprojection error above `vision.max_reproj_rms_px`.
    RejectedReprojection,
    /// Planar ambiguity not resolved by the level / facing tests.
    RejectedAmbiguous,
    /// The best pose puts the platform out of level or the plate facing away.
    RejectedGeometry,
    /// No vehicle pose at the exposure time.
    NoVehiclePose,
    /// The frame was unusable (size); see the error in the status.
    BadFrame,
}

/// Status of one processed frame, for the log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VisionStatus {
    /// Frame id.
    pub frame_id: u64,
    /// Exposure time, s.
    pub t_exposure_s: f64,
    /// Processing time minus exposure time (`now_s − t_exposure_s`), s.
    pub age_s: f64,
    /// Outcome.
    pub outcome: VisionOutcome,
    /// Detection counts.
    pub counts: DetectCounts,
    /// Ids of the bundle tags used.
    pub tag_ids: Vec<u32>,
    /// Corners used by the PnP.
    pub n_points: usize,
    /// Ids of detected bundle tags dropped as inconsistent with the others (a wrong quad: the
    /// joint pose reprojected badly and fitted once the tag was removed).
    pub outlier_ids: Vec<u32>,
    /// RMS reprojection error of the chosen pose, px (NaN without a pose).
    pub reproj_rms_px: f64,
    /// RMS reprojection error of the other planar solution, px (NaN without one).
    pub alt_reproj_rms_px: f64,
    /// Both planar solutions passed the level and facing tests and were merged into one
    /// measurement (`vision.ambiguity_merge`).
    pub ambiguity_merged: bool,
    /// Camera to P distance, m (NaN without a pose).
    pub range_m: f64,
    /// Platform tilt from level in NED, rad (NaN without a vehicle pose).
    pub tilt_rad: f64,
    /// Time in libapriltag (crop and full-frame searches), µs (wall clock, for the log only).
    pub detect_us: f64,
    /// Time in the PnP, covariance and transforms, µs (wall clock, for the log only).
    pub pnp_us: f64,
    /// Why the view gate skipped the frame (`outcome == OutOfView`).
    pub gate: Option<GateMiss>,
    /// Error text when the frame was unusable.
    pub error: Option<String>,
}

/// The bundle pose in local NED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlatformFix {
    /// Platform reference point P in local NED, m (its down component: minus the deck height).
    pub p_ned_m: Vector3<f64>,
    /// Heading of platform x, from north towards east, rad.
    pub heading_rad: f64,
    /// Platform tilt from level, rad.
    pub tilt_rad: f64,
    /// The platform pose in the camera frame.
    pub camera_pose: CameraPose,
}

/// Result of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct VisionOutput {
    /// The EKF measurement (`None` unless `status.outcome == Measured`).
    pub measurement: Option<PlatformMeasurement>,
    /// The full fix behind the measurement (height of P included).
    pub fix: Option<PlatformFix>,
    /// Status for the log.
    pub status: VisionStatus,
}

/// Detector + PnP + frame transforms. See the module documentation of [`crate::vision`].
#[derive(Debug)]
pub struct VisionPipeline {
    vision: VisionParams,
    extrinsic: CameraExtrinsic,
    detector: TagDetector,
    pnp: BundlePnp,
    used: Vec<TagObservation>,
    tag_rms: Vec<f64>,
    last_best: CameraPose,
    width_px: u32,
    height_px: u32,
    /// The last measurement's tags, for the next frames' crop (`vision.roi_*`).
    track: Option<Track>,
    /// Scratch: every bundle corner projected with the last measured pose.
    predicted: Vec<[f64; 2]>,
    /// The view gate and the platform estimate it tests against.
    gate: ViewGate,
    prior: Option<PlatformPrior>,
    /// What the mission needs searched ([`Self::set_demand`]).
    demand: VisionDemand,
}

/// Where the bundle was at the last measurement.
#[derive(Debug, Clone, PartialEq)]
struct Track {
    frame_id: u64,
    /// Per bundle tag (`vision.tag_ids` order): its detected corners if it was used, else its
    /// corners projected with the measured pose (`None` without a projection), OpenCV px.
    tags: Vec<Option<[[f64; 2]; 4]>>,
    /// Bounding box of every corner of `tags`: `[u_min, v_min, u_max, v_max]`, OpenCV px.
    box_px: [f64; 4],
    /// Longest edge of a used tag, px.
    tag_px: f64,
}

struct Candidate {
    pose: CameraPose,
    r_ned_platform: Rotation3<f64>,
    p_ned_m: Vector3<f64>,
    tilt_rad: f64,
    facing: bool,
}

impl VisionPipeline {
    /// Builds the detector and the PnP from `params.camera` and `params.vision`.
    pub fn new(params: &Params) -> Result<Self, VisionError> {
        Ok(Self {
            vision: params.vision.clone(),
            extrinsic: CameraExtrinsic::new(&params.camera),
            detector: TagDetector::new(&params.camera, &params.vision)?,
            pnp: BundlePnp::new(&params.camera, &params.vision)?,
            used: Vec::with_capacity(params.vision.tag_ids.len()),
            tag_rms: Vec::with_capacity(params.vision.tag_ids.len()),
            last_best: CameraPose {
                rvec: Vector3::zeros(),
                t_cam_platform_m: Vector3::zeros(),
                reproj_rms_px: f64::NAN,
            },
            width_px: params.camera.width_px,
            height_px: params.camera.height_px,
            track: None,
            predicted: Vec::with_capacity(4 * params.vision.tag_ids.len()),
            gate: ViewGate::new(params),
            prior: None,
            demand: VisionDemand::Full,
        })
    }

    /// How much of the next frames the mission needs searched (the shell passes the node's
    /// [`VisionDemand`] before each frame, as the prior).
    pub fn set_demand(&mut self, demand: VisionDemand) {
        self.demand = demand;
    }

    /// The demand the next frame is searched with.
    pub fn demand(&self) -> VisionDemand {
        self.demand
    }

    /// The platform estimate for the view gate (`None`: every frame is searched). The shell
    /// passes the estimator's newest estimate before each frame (`vision.gate_*`).
    pub fn set_prior(&mut self, prior: Option<PlatformPrior>) {
        self.prior = prior;
    }

    /// Why the view gate skips frame `frame_id` exposed at `t_exposure_s`, or `None` when it is
    /// to be searched: always with the gate off, without a prior or a vehicle pose, and while
    /// the bundle is tracked (a crop is due, [`Self::roi_for`]). [`Self::detect`] makes the
    /// same call first; a lockstep simulator may ask before rendering the frame.
    pub fn gate_miss(
        &self,
        frame_id: u64,
        t_exposure_s: f64,
        poses: &PoseHistory,
    ) -> Option<GateMiss> {
        match self.gate_verdict(frame_id, t_exposure_s, poses) {
            Some(GateVerdict::Skip(m)) => Some(m),
            _ => None,
        }
    }

    /// The gate's verdict, `None` when it does not apply (see [`Self::gate_miss`]).
    fn gate_verdict(
        &self,
        frame_id: u64,
        t_exposure_s: f64,
        poses: &PoseHistory,
    ) -> Option<GateVerdict> {
        if !self.gate.enabled() || self.roi_for(frame_id).is_some() {
            return None;
        }
        let prior = self.prior.as_ref()?;
        let vehicle = poses.at(t_exposure_s).ok()?;
        Some(self.gate.decide(prior, &vehicle, t_exposure_s))
    }

    /// Forgets the last measurement: the next frame is searched in full (e.g. after a source
    /// restart, or between unrelated frames).
    pub fn reset_tracking(&mut self) {
        self.track = None;
    }

    /// The crop to search first in frame `frame_id` (before alignment): the box of the last
    /// measurement's tags and predicted bundle corners, grown on each side by
    /// `max(roi_min_margin_px, roi_margin_factor x tag edge px)` times the frames elapsed.
    /// `None` (full frame) with `roi_enable = false`, without a measurement in the last
    /// `roi_max_age_frames` frames, or when the frame id went back (source restart).
    pub fn roi_for(&self, frame_id: u64) -> Option<PixelRect> {
        let v = &self.vision;
        if !v.roi_enable {
            return None;
        }
        let t = self.track.as_ref()?;
        let age = frame_id
            .checked_sub(t.frame_id)
            .filter(|&a| a <= u64::from(v.roi_max_age_frames))?
            .max(1);
        let m = v.roi_min_margin_px.max(v.roi_margin_factor * t.tag_px) * age as f64;
        self.crop_around(&t.box_px, m)
    }

    /// The crop covering `box_px` (`[u_min, v_min, u_max, v_max]`, px) grown by `margin_px` on
    /// each side, clamped to the image (`None` when it covers no pixel).
    fn crop_around(&self, box_px: &[f64; 4], margin_px: f64) -> Option<PixelRect> {
        let [u0, v0, u1, v1] = *box_px;
        PixelRect::covering(
            u0 - margin_px,
            v0 - margin_px,
            u1 + margin_px,
            v1 + margin_px,
            self.width_px,
            self.height_px,
        )
    }

    /// Remembers where the bundle is after a measurement of frame `frame_id` with `pose`.
    fn update_track(&mut self, frame_id: u64, pose: &CameraPose) {
        let n = self.vision.tag_ids.len();
        let mut tags: Vec<Option<[[f64; 2]; 4]>> = match self.track.take() {
            Some(mut t) => {
                t.tags.clear();
                t.tags
            }
            None => Vec::with_capacity(n),
        };
        tags.resize(n, None);
        // Tags not detected this time (out of view, too small) are where the pose puts them.
        if matches!(self.pnp.project_bundle(pose, &mut self.predicted), Ok(true)) {
            for (slot, c) in tags.iter_mut().zip(self.predicted.chunks_exact(4)) {
                if c.iter().all(|p| p[0].is_finite() && p[1].is_finite()) {
                    *slot = Some([c[0], c[1], c[2], c[3]]);
                }
            }
        }
        let mut tag_px: f64 = 0.0;
        for t in &self.used {
            for k in 0..4 {
                let (p, q) = (t.corners_px[k], t.corners_px[(k + 1) % 4]);
                tag_px = tag_px.max((p[0] - q[0]).hypot(p[1] - q[1]));
            }
            if let Some(slot) = tags.get_mut(t.bundle_index) {
                *slot = Some(t.corners_px);
            }
        }
        let mut b = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        for p in tags.iter().flatten().flatten() {
            b = [
                b[0].min(p[0]),
                b[1].min(p[1]),
                b[2].max(p[0]),
                b[3].max(p[1]),
            ];
        }
        self.track = (b[0] <= b[2] && b[1] <= b[3]).then_some(Track {
            frame_id,
            tags,
            box_px: b,
            tag_px,
        });
    }

    /// Whether a crop search that found `self.used` in `rect` can stand for the full frame: the
    /// found tags moved (mean centroid shift from the track) so little that every other bundle
    /// tag of the track, moved the same, is inside the crop (clear of its inner edges) or not
    /// fully in the image. A tag there that was not found is not detectable in this frame;
    /// one predicted outside the crop could have been missed.
    fn crop_covers_track(&self, rect: &PixelRect) -> bool {
        self.uncovered_track_box(rect).is_none()
    }

    /// `None` when [`Self::crop_covers_track`]; else the box `[u_min, v_min, u_max, v_max]`
    /// (OpenCV px) of every bundle tag of the track moved by the found tags' mean shift and
    /// fully in the image, with the crop: where a second crop must reach to stand for the full
    /// frame (empty, `u_min > u_max`, when nothing found matches the track).
    fn uncovered_track_box(&self, rect: &PixelRect) -> Option<[f64; 4]> {
        const NO_BOX: [f64; 4] = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        let track = self.track.as_ref()?;
        let centroid = |c: &[[f64; 2]; 4]| {
            let s = c.iter().fold([0.0, 0.0], |a, p| [a[0] + p[0], a[1] + p[1]]);
            [s[0] / 4.0, s[1] / 4.0]
        };
        let (mut sx, mut sy, mut n) = (0.0, 0.0, 0.0);
        for o in &self.used {
            if let Some(Some(p)) = track.tags.get(o.bundle_index) {
                let (a, b) = (centroid(&o.corners_px), centroid(p));
                (sx, sy, n) = (sx + a[0] - b[0], sy + a[1] - b[1], n + 1.0);
            }
        }
        if n == 0.0 {
            return Some(NO_BOX);
        }
        let (sx, sy) = (sx / n, sy / n);
        let (w, h) = (f64::from(self.width_px), f64::from(self.height_px));
        let m = self.vision.border_margin_px;
        let e = self.detector.crop_edge_px();
        // Crop and image in OpenCV coordinates (pixel i spans i - 0.5 .. i + 0.5).
        let (x0, y0) = (f64::from(rect.x0) - 0.5, f64::from(rect.y0) - 0.5);
        let (x1, y1) = (x0 + f64::from(rect.width), y0 + f64::from(rect.height));
        let lim = [
            if rect.x0 > 0 {
                x0 + e
            } else {
                f64::NEG_INFINITY
            },
            if rect.y0 > 0 {
                y0 + e
            } else {
                f64::NEG_INFINITY
            },
            if x1 < w - 0.5 { x1 - e } else { f64::INFINITY },
            if y1 < h - 0.5 { y1 - e } else { f64::INFINITY },
        ];
        let mut covered = true;
        let mut b = [x0 + 0.5, y0 + 0.5, x1 - 0.5, y1 - 0.5];
        for (j, p) in track.tags.iter().enumerate() {
            let Some(p) = p else {
                continue;
            };
            if self.used.iter().any(|o| o.bundle_index == j) {
                continue;
            }
            let moved = p.map(|[u, v]| [u + sx, v + sy]);
            let in_image = moved.iter().all(|&[u, v]| {
                u >= m - 0.5 && v >= m - 0.5 && u <= w - 0.5 - m && v <= h - 0.5 - m
            });
            let in_crop = moved
                .iter()
                .all(|&[u, v]| u >= lim[0] && v >= lim[1] && u <= lim[2] && v <= lim[3]);
            if in_image && !in_crop {
                covered = false;
                for [u, v] in moved {
                    b = [b[0].min(u), b[1].min(v), b[2].max(u), b[3].max(v)];
                }
            }
        }
        (!covered).then_some(b)
    }

    /// The crop that covers `box_px` (from [`Self::uncovered_track_box`]) with the crop margin
    /// (`vision.roi_min_margin_px`) plus the detector's crop edge on each side; `None` for an
    /// empty box or one that covers the image.
    fn regrown_crop(&self, box_px: &[f64; 4]) -> Option<PixelRect> {
        let [u0, v0, u1, v1] = *box_px;
        if u0 > u1 || v0 > v1 {
            return None;
        }
        self.crop_around(
            box_px,
            self.vision.roi_min_margin_px + self.detector.crop_edge_px(),
        )
    }

    /// Detects the bundle tags in `frame` (crop `roi` first) into `used`.
    fn search(
        &mut self,
        src: &mut dyn FramePixels,
        roi: Option<PixelRect>,
    ) -> Result<DetectCounts, VisionError> {
        let (tags, counts) = self.detector.detect_pixels(src, roi, false)?;
        self.used.clear();
        self.used.extend_from_slice(tags);
        Ok(counts)
    }

    /// Detects the bundle tags in the crop `rect` only (the view gate's), into `used`.
    fn search_only(
        &mut self,
        src: &mut dyn FramePixels,
        rect: PixelRect,
    ) -> Result<DetectCounts, VisionError> {
        let (tags, counts) = self.detector.detect_pixels(src, Some(rect), true)?;
        self.used.clear();
        self.used.extend_from_slice(tags);
        Ok(counts)
    }

    /// The camera mount.
    pub fn extrinsic(&self) -> &CameraExtrinsic {
        &self.extrinsic
    }

    /// Detects the bundle tags only (no pose), in the full frame (no crop, the track is left as
    /// it is); the slice is valid until the next call.
    pub fn detect_tags(
        &mut self,
        frame: &Frame,
    ) -> Result<(&[TagObservation], DetectCounts), VisionError> {
        self.detector.set_full_frame_allowed(true);
        self.detector.detect(frame)
    }

    /// Processes one frame: tags, PnP, then P and the heading in local NED with the vehicle pose
    /// interpolated at the frame's exposure time. `now_s` (autopilot time) only dates the status.
    /// After a measurement the next frames are searched in a crop first ([`Self::roi_for`]);
    /// the full frame when the crop gives no bundle tag, in the same call.
    pub fn detect(&mut self, now_s: f64, frame: &Frame, poses: &PoseHistory) -> VisionOutput {
        self.detect_pixels(now_s, &mut &*frame, poses)
    }

    /// As [`Self::detect`], on a frame whose pixels are asked for as the detector reads them
    /// ([`FramePixels`]: a lockstep simulator renders only the crop that is searched).
    pub fn detect_pixels(
        &mut self,
        now_s: f64,
        src: &mut dyn FramePixels,
        poses: &PoseHistory,
    ) -> VisionOutput {
        let (frame_id, t_exposure_s) = (src.frame_id(), src.t_exposure_s());
        let t0 = Instant::now();
        let mut status = VisionStatus {
            frame_id,
            t_exposure_s,
            age_s: now_s - t_exposure_s,
            outcome: VisionOutcome::NoBundle,
            counts: DetectCounts::default(),
            tag_ids: Vec::new(),
            n_points: 0,
            outlier_ids: Vec::new(),
            reproj_rms_px: f64::NAN,
            alt_reproj_rms_px: f64::NAN,
            ambiguity_merged: false,
            range_m: f64::NAN,
            tilt_rad: f64::NAN,
            detect_us: 0.0,
            pnp_us: 0.0,
            gate: None,
            error: None,
        };
        let done = |status: VisionStatus| VisionOutput {
            measurement: None,
            fix: None,
            status,
        };
        let gate_crop = match self.gate_verdict(frame_id, t_exposure_s, poses) {
            Some(GateVerdict::Skip(miss)) => {
                status.outcome = VisionOutcome::OutOfView;
                status.gate = Some(miss);
                return done(status);
            }
            Some(GateVerdict::Search { crop_px: Some(b) }) => {
                PixelRect::covering(b[0], b[1], b[2], b[3], self.width_px, self.height_px)
            }
            _ => None,
        };
        let roi = self.roi_for(frame_id);
        let full_allowed = self.demand == VisionDemand::Full;
        if self.demand == VisionDemand::Off || (!full_allowed && gate_crop.or(roi).is_none()) {
            status.outcome = VisionOutcome::NotNeeded;
            return done(status);
        }
        self.detector.set_full_frame_allowed(full_allowed);
        let mut searched = match gate_crop {
            Some(rect) => self.search_only(src, rect),
            None => self.search(src, roi),
        };
        // The tags moved from the track: with the full frame allowed, look again.
        let recheck = match &searched {
            Ok(c) if full_allowed => Some(*c),
            _ => None,
        };
        if let Some(c) = recheck {
            if let Some(rect) = c.roi.filter(|_| !c.full_frame && !c.gate_crop) {
                if let Some(uncovered) = self.uncovered_track_box(&rect) {
                    // The tags moved from the track: a crop that reaches the other tags moved
                    // the same way first, the full frame when that does not cover them either.
                    let grown = match self.regrown_crop(&uncovered) {
                        Some(g) => self.search(src, Some(g)).ok(),
                        None => None,
                    };
                    let stands = grown.as_ref().is_some_and(|again| {
                        again.full_frame || again.roi.is_some_and(|r| self.crop_covers_track(&r))
                    });
                    searched = match grown.filter(|_| stands) {
                        Some(again) => Ok(DetectCounts {
                            roi_moved: true,
                            ..again
                        }),
                        None => self.search(src, None).map(|full| DetectCounts {
                            roi: Some(rect),
                            roi_moved: true,
                            ..full
                        }),
                    };
                }
            }
        }
        match searched {
            Ok(counts) => status.counts = counts,
            Err(e) => {
                status.outcome = VisionOutcome::BadFrame;
                status.error = Some(e.to_string());
                return done(status);
            }
        }
        let t1 = Instant::now();
        status.detect_us = (t1 - t0).as_secs_f64() * 1e6;
        if self.used.is_empty() {
            status.tag_ids = Vec::new();
            return done(status);
        }
        let mut out = self.solve(t_exposure_s, poses, &mut status);
        // One tag with a wrong quad spoils the joint fit: drop the worst-fitting tag and retry.
        while matches!(out, Ok(None))
            && matches!(
                status.outcome,
                VisionOutcome::RejectedReprojection
                    | VisionOutcome::RejectedGeometry
                    | VisionOutcome::RejectedAmbiguous
            )
            && self.used.len() > 1
        {
            let worst = match self.worst_tag() {
                Ok(w) => w,
                Err(e) => {
                    out = Err(e);
                    break;
                }
            };
            status.outlier_ids.push(self.used[worst].id);
            self.used.remove(worst);
            out = self.solve(t_exposure_s, poses, &mut status);
        }
        status.tag_ids = self.used.iter().map(|t| t.id).collect();
        status.pnp_us = t1.elapsed().as_secs_f64() * 1e6;
        match out {
            Ok(Some((m, fix))) => {
                status.outcome = VisionOutcome::Measured;
                self.update_track(frame_id, &fix.camera_pose);
                VisionOutput {
                    measurement: Some(m),
                    fix: Some(fix),
                    status,
                }
            }
            Ok(None) => done(status),
            Err(e) => {
                status.outcome = VisionOutcome::PnpFailed;
                status.error = Some(e.to_string());
                done(status)
            }
        }
    }

    /// Index in `used` of the tag worst reprojected by the best pose of the last solve.
    fn worst_tag(&mut self) -> Result<usize, VisionError> {
        let best = self.last_best;
        self.pnp.per_tag_rms(&best, &mut self.tag_rms)?;
        Ok(self
            .tag_rms
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map_or(0, |(i, _)| i))
    }

    fn candidate(&self, pose: &CameraPose, vehicle: &VehiclePose) -> Candidate {
        let r_ned_frd: Rotation3<f64> = vehicle.q_ned_frd.to_rotation_matrix();
        let r_ned_cam = r_ned_frd * self.extrinsic.r_frd_cam;
        let c_ned = vehicle.p_ned_m + r_ned_frd * self.extrinsic.t_frd_cam_m;
        let r_cam_platform = pose.r_cam_platform();
        let r_ned_platform = r_ned_cam * r_cam_platform;
        let p_ned_m = c_ned + r_ned_cam * pose.t_cam_platform_m;
        let tilt_rad = r_ned_platform[(2, 2)].clamp(-1.0, 1.0).acos();
        // Camera centre in the platform frame: behind the plate (x < 0) sees its back face.
        let cam_in_platform = -(r_cam_platform.inverse() * pose.t_cam_platform_m);
        Candidate {
            pose: *pose,
            r_ned_platform,
            p_ned_m,
            tilt_rad,
            facing: cam_in_platform.x < 0.0,
        }
    }

    fn solve(
        &mut self,
        t_exposure_s: f64,
        poses: &PoseHistory,
        status: &mut VisionStatus,
    ) -> Result<Option<(PlatformMeasurement, PlatformFix)>, VisionError> {
        let v = &self.vision;
        let Some(res) = self.pnp.solve(&self.used)? else {
            status.outcome = VisionOutcome::PnpFailed;
            return Ok(None);
        };
        status.n_points = res.n_points;
        self.last_best = res.candidates[0];
        let vehicle = match poses.at(t_exposure_s) {
            Ok(p) => p,
            Err(e) => {
                status.outcome = VisionOutcome::NoVehiclePose;
                status.reproj_rms_px = res.candidates[0].reproj_rms_px;
                status.error = Some(e.to_string());
                return Ok(None);
            }
        };
        let ok = |c: &Candidate| c.facing && c.tilt_rad <= v.max_platform_tilt_rad;
        let best = self.candidate(&res.candidates[0], &vehicle);
        let chosen = if res.n_candidates == 2 {
            let alt = self.candidate(&res.candidates[1], &vehicle);
            status.alt_reproj_rms_px = alt.pose.reproj_rms_px;
            let ambiguous = alt.pose.reproj_rms_px
                < v.ambiguity_ratio * best.pose.reproj_rms_px.max(v.corner_sigma_px);
            match (ok(&best), ok(&alt), ambiguous) {
                (true, false, _) => best,
                (true, true, false) => best,
                (false, true, true) => alt,
                (true, true, true) if v.ambiguity_merge => {
                    return self.merge_ambiguous(t_exposure_s, &best, &alt, &vehicle, status);
                }
                (true, true, true) | (false, false, true) => {
                    status.outcome = VisionOutcome::RejectedAmbiguous;
                    status.reproj_rms_px = best.pose.reproj_rms_px;
                    status.tilt_rad = best.tilt_rad;
                    return Ok(None);
                }
                (false, _, false) => {
                    status.outcome = VisionOutcome::RejectedGeometry;
                    status.reproj_rms_px = best.pose.reproj_rms_px;
                    status.tilt_rad = best.tilt_rad;
                    return Ok(None);
                }
            }
        } else if ok(&best) {
            best
        } else {
            status.outcome = VisionOutcome::RejectedGeometry;
            status.reproj_rms_px = best.pose.reproj_rms_px;
            status.tilt_rad = best.tilt_rad;
            return Ok(None);
        };
        self.measure(t_exposure_s, &chosen, &vehicle, status)
    }

    /// Both planar solutions are level, face the camera and fit about as well: each is refined
    /// and measured, and the two are merged as an equal-weight Gaussian mixture collapsed to its
    /// mean and covariance, `p = (p₁ + p₂)/2`, `Σ = (Σ₁ + Σ₂)/2 + Δp Δpᵀ/4` (heading likewise, on
    /// the circle). Seen nearly head-on the two solutions share the position and differ in
    /// heading by about twice the bearing off the plate's normal, so the merge keeps the
    /// position and widens the heading by half the split. One solution rejected after
    /// refinement: the other alone.
    fn merge_ambiguous(
        &mut self,
        t_exposure_s: f64,
        best: &Candidate,
        alt: &Candidate,
        vehicle: &VehiclePose,
        status: &mut VisionStatus,
    ) -> Result<Option<(PlatformMeasurement, PlatformFix)>, VisionError> {
        let first = self.measure(t_exposure_s, best, vehicle, status)?;
        // The fields `measure` writes, as the first left them (no clone of the whole status on
        // this per-frame path).
        let after_first = (
            status.outcome,
            status.reproj_rms_px,
            status.range_m,
            status.tilt_rad,
            status.error.take(),
        );
        let second = self.measure(t_exposure_s, alt, vehicle, status)?;
        let restore_first = move |status: &mut VisionStatus| {
            (
                status.outcome,
                status.reproj_rms_px,
                status.range_m,
                status.tilt_rad,
                status.error,
            ) = after_first;
        };
        match (first, second) {
            (Some((m1, f1)), Some((m2, f2))) => {
                restore_first(status);
                status.ambiguity_merged = true;
                Ok(Some(merge_measurements(&m1, &f1, &m2, &f2)))
            }
            (Some(one), None) => {
                restore_first(status);
                Ok(Some(one))
            }
            (None, Some(one)) => Ok(Some(one)),
            (None, None) => {
                restore_first(status);
                Ok(None)
            }
        }
    }

    /// Refines a chosen planar solution and turns it into the EKF measurement, or rejects it
    /// (reprojection, geometry) and says why in `status`.
    fn measure(
        &mut self,
        t_exposure_s: f64,
        chosen: &Candidate,
        vehicle: &VehiclePose,
        status: &mut VisionStatus,
    ) -> Result<Option<(PlatformMeasurement, PlatformFix)>, VisionError> {
        let v = &self.vision;
        let ok = |c: &Candidate| c.facing && c.tilt_rad <= v.max_platform_tilt_rad;
        let refined = self.pnp.refine(&chosen.pose)?;
        self.last_best = refined;
        let c = self.candidate(&refined, vehicle);
        status.reproj_rms_px = c.pose.reproj_rms_px;
        status.range_m = c.pose.t_cam_platform_m.norm();
        status.tilt_rad = c.tilt_rad;
        if !(c.pose.reproj_rms_px <= v.max_reproj_rms_px) {
            status.outcome = VisionOutcome::RejectedReprojection;
            return Ok(None);
        }
        if !ok(&c) {
            status.outcome = VisionOutcome::RejectedGeometry;
            return Ok(None);
        }
        let Some((cov6, _sigma)) = self.pnp.covariance(&c.pose, v.corner_sigma_px)? else {
            status.outcome = VisionOutcome::PnpFailed;
            status.error = Some("singular PnP information matrix".into());
            return Ok(None);
        };
        let r_ned_cam = vehicle.q_ned_frd.to_rotation_matrix() * self.extrinsic.r_frd_cam;
        let heading_rad = heading_of(&c.r_ned_platform);
        let (cov_p_m2, var_heading_rad2, var_d_m2) = measurement_covariance(
            &cov6,
            &c.pose,
            &r_ned_cam,
            status.range_m,
            v.attitude_sigma_rad,
            v.heading_sigma_rad,
            v.vehicle_pos_sigma_m,
        );
        let m = PlatformMeasurement {
            t_s: t_exposure_s,
            source: MeasurementSource::Vision,
            p_ne_m: Vector2::new(c.p_ned_m.x, c.p_ned_m.y),
            heading_rad: Some(heading_rad),
            cov_p_m2,
            var_heading_rad2,
            p_d_m: Some(c.p_ned_m.z),
            var_d_m2,
            v_ne_mps: None,
            var_v_m2ps2: 0.0,
        };
        let fix = PlatformFix {
            p_ned_m: c.p_ned_m,
            heading_rad,
            tilt_rad: c.tilt_rad,
            camera_pose: c.pose,
        };
        Ok(Some((m, fix)))
    }
}

/// The equal-weight mixture of two measurements of one frame, collapsed to one Gaussian (see
/// `BundlePipeline::merge_ambiguous`). The fix keeps the first's camera pose (the crop tracker
/// needs the image position, which both share).
fn merge_measurements(
    m1: &PlatformMeasurement,
    f1: &PlatformFix,
    m2: &PlatformMeasurement,
    f2: &PlatformFix,
) -> (PlatformMeasurement, PlatformFix) {
    let d = m2.p_ne_m - m1.p_ne_m;
    let cov_p_m2 = (m1.cov_p_m2 + m2.cov_p_m2) * 0.5 + d * d.transpose() * 0.25;
    let half_split = wrap_pi(f2.heading_rad - f1.heading_rad) * 0.5;
    let heading_rad = wrap_pi(f1.heading_rad + half_split);
    let var_heading_rad2 =
        (m1.var_heading_rad2 + m2.var_heading_rad2) * 0.5 + half_split * half_split;
    let (p_d_m, var_d_m2) = match (m1.p_d_m, m2.p_d_m) {
        (Some(a), Some(b)) => (
            Some(0.5 * (a + b)),
            0.5 * (m1.var_d_m2 + m2.var_d_m2) + 0.25 * (b - a) * (b - a),
        ),
        _ => (m1.p_d_m, m1.var_d_m2),
    };
    let m = PlatformMeasurement {
        p_ne_m: m1.p_ne_m + d * 0.5,
        heading_rad: Some(heading_rad),
        cov_p_m2,
        var_heading_rad2,
        p_d_m,
        var_d_m2,
        ..*m1
    };
    let fix = PlatformFix {
        p_ned_m: (f1.p_ned_m + f2.p_ned_m) * 0.5,
        heading_rad,
        tilt_rad: 0.5 * (f1.tilt_rad + f2.tilt_rad),
        camera_pose: f1.camera_pose,
    };
    (m, fix)
}

/// Yaw of platform x from north towards east, rad in (−π, π].
fn heading_of(r_ned_platform: &Rotation3<f64>) -> f64 {
    wrap_pi(r_ned_platform[(1, 0)].atan2(r_ned_platform[(0, 0)]))
}

/// The measurement covariance (see the module documentation of [`crate::vision`]):
/// PnP part `R Σt Rᵀ` (NE block) and `gᵀ Σr g` for the heading (g = ∂heading/∂rvec by central
/// differences), plus the vehicle attitude uncertainty `σatt² d² I` on the position, the
/// autopilot's heading uncertainty `σyaw²` on the heading, and the vehicle position noise `σveh² I` (the measurement is the
/// autopilot's vehicle position plus the tag's offset, so the position's sample noise is in it);
/// the down coordinate's variance is `(R Σt Rᵀ)_zz + σatt² d² + σveh²`.
fn measurement_covariance(
    cov6: &nalgebra::Matrix6<f64>,
    pose: &CameraPose,
    r_ned_cam: &Rotation3<f64>,
    range_m: f64,
    attitude_sigma_rad: f64,
    heading_sigma_rad: f64,
    vehicle_pos_sigma_m: f64,
) -> (Matrix2<f64>, f64, f64) {
    let r = r_ned_cam.matrix();
    let cov_t: Matrix3<f64> = cov6.fixed_view::<3, 3>(3, 3).into_owned();
    let cov_ned = r * cov_t * r.transpose();
    let att2 = attitude_sigma_rad * attitude_sigma_rad;
    let veh2 = vehicle_pos_sigma_m * vehicle_pos_sigma_m;
    let cov_p = cov_ned.fixed_view::<2, 2>(0, 0).into_owned()
        + Matrix2::identity() * (att2 * range_m * range_m + veh2);
    let h = |rv: Vector3<f64>| heading_of(&(r_ned_cam * Rotation3::new(rv)));
    let eps = 1e-6;
    let mut g = Vector3::zeros();
    for k in 0..3 {
        let mut d = Vector3::zeros();
        d[k] = eps;
        g[k] = wrap_pi(h(pose.rvec + d) - h(pose.rvec - d)) / (2.0 * eps);
    }
    let cov_r: Matrix3<f64> = cov6.fixed_view::<3, 3>(0, 0).into_owned();
    let var_h = (g.transpose() * cov_r * g)[(0, 0)] + heading_sigma_rad * heading_sigma_rad;
    // Symmetrise against round-off.
    let cov_p = (cov_p + cov_p.transpose()) * 0.5;
    let var_d = cov_ned[(2, 2)] + att2 * range_m * range_m + veh2;
    (cov_p, var_h, var_d)
}

/// The yaw-only attitude `q_ned_frd` of a level body heading `yaw_rad` (test and bench helper).
pub fn level_attitude(yaw_rad: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn measurement(p_ne_m: Vector2<f64>, heading_rad: f64) -> (PlatformMeasurement, PlatformFix) {
        let m = PlatformMeasurement {
            t_s: 1.0,
            source: MeasurementSource::Vision,
            p_ne_m,
            heading_rad: Some(heading_rad),
            cov_p_m2: Matrix2::identity() * 1e-4,
            var_heading_rad2: 1e-4,
            p_d_m: None,
            var_d_m2: 0.0,
            v_ne_mps: None,
            var_v_m2ps2: 0.0,
        };
        let fix = PlatformFix {
            p_ned_m: Vector3::new(p_ne_m.x, p_ne_m.y, -0.4),
            heading_rad,
            tilt_rad: 0.0,
            camera_pose: CameraPose {
                rvec: Vector3::zeros(),
                t_cam_platform_m: Vector3::new(0.0, 0.0, 3.0),
                reproj_rms_px: 0.3,
            },
        };
        (m, fix)
    }

    #[test]
    fn given_two_solutions_when_merged_then_mean_and_covariance_of_the_mixture() {
        // Given two solutions 2 cm apart north whose headings straddle ±π
        let (m1, f1) = measurement(Vector2::new(1.0, 2.0), 3.1);
        let (m2, f2) = measurement(Vector2::new(1.02, 2.0), -3.1);
        // When merged
        let (m, f) = merge_measurements(&m1, &f1, &m2, &f2);
        // Then the mean, the spread added to the covariance, the circular mean of the headings
        assert!((m.p_ne_m - Vector2::new(1.01, 2.0)).norm() < 1e-12);
        assert!((m.cov_p_m2[(0, 0)] - (1e-4 + 1e-4)).abs() < 1e-12);
        assert!((m.cov_p_m2[(1, 1)] - 1e-4).abs() < 1e-12);
        let h = m.heading_rad.unwrap_or(f64::NAN);
        assert!(wrap_pi(h - std::f64::consts::PI).abs() < 1e-12, "{h}");
        let half = std::f64::consts::PI - 3.1;
        assert!((m.var_heading_rad2 - (1e-4 + half * half)).abs() < 1e-12);
        assert_eq!(f.heading_rad, h);
        assert_eq!(m.t_s, 1.0);
    }

    #[test]
    fn given_equal_solutions_when_merged_then_unchanged() {
        let (m1, f1) = measurement(Vector2::new(-4.0, 0.5), 0.3);
        let (m, f) = merge_measurements(&m1, &f1, &m1, &f1);
        assert_eq!(m.p_ne_m, m1.p_ne_m);
        assert!((m.cov_p_m2 - m1.cov_p_m2).norm() < 1e-18);
        assert!((m.var_heading_rad2 - m1.var_heading_rad2).abs() < 1e-18);
        assert!((f.heading_rad - 0.3).abs() < 1e-15);
    }

    #[test]
    fn given_a_heading_sigma_when_the_covariance_is_formed_then_it_alone_adds_to_the_heading() {
        // Given a PnP covariance, a pose 2 m away and a camera looking north
        let cov6 = nalgebra::Matrix6::<f64>::identity() * 1e-6;
        let pose = CameraPose {
            rvec: Vector3::new(0.1, -0.2, 0.05),
            t_cam_platform_m: Vector3::new(0.0, 0.0, 2.0),
            reproj_rms_px: 0.3,
        };
        let r = Rotation3::identity();
        let att = 0.5f64.to_radians();
        // When formed with no heading uncertainty and with 3 deg of it
        let (p0, h0, d0) = measurement_covariance(&cov6, &pose, &r, 2.0, att, 0.0, 0.04);
        let yaw = 3f64.to_radians();
        let (p3, h3, d3) = measurement_covariance(&cov6, &pose, &r, 2.0, att, yaw, 0.04);
        // Then the heading variance grows by exactly sigma_yaw^2 (not by the attitude's), and the
        // position and down variances do not change
        assert!((h3 - h0 - yaw * yaw).abs() < 1e-12, "{h0} {h3}");
        assert!(h0 > 0.0 && h0 < 1e-4, "PnP part only: {h0}");
        assert!((p3 - p0).norm() < 1e-15);
        assert_eq!(d0, d3);
        // And the attitude still widens the position by sigma_att^2 d^2 (+ the vehicle's noise)
        let (pz, _, _) = measurement_covariance(&cov6, &pose, &r, 2.0, 0.0, yaw, 0.04);
        assert!(((p0 - pz)[(0, 0)] - att * att * 4.0).abs() < 1e-12);
    }
}
