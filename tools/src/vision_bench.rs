//! Rendered test frames and the command logic of `dynland vision ...` / `dynland bench vision`.
//!
//! Frames come from the simulator's camera renderer (`dynland_sitl::camera`), configured from
//! the same `[camera]` / `[vision]` / `[platform]` params as the detector, at known poses: the
//! quadrotor behind the platform at a given distance, sideways offset and height, yawed to look
//! at the bundle.
//!
//! The bench times two sets: the standard set of independent views ([`standard_shots`]), each
//! searched in full (`vision.roi_enable` off: the cold, full-frame cost), and a flight-like
//! sequence ([`approach_shot`]: consecutive 30 fps frames of an approach from 3.5 m to 0.5 m
//! with attitude jitter, sideways drift and motion blur) processed as in flight, crops on.

use dynland::params::Params;
use dynland::vision::Frame;
use dynland::vision::VisionError;
use dynland::vision::{PoseHistory, VehiclePose};
use dynland::vision::{VisionOutcome, VisionPipeline};
use dynland_sitl::camera::{
    BodyState, CameraConfig, CameraError, PlatformPose, Renderer, SceneGeometry, TagSpec,
};
use nalgebra::{UnitQuaternion, Vector3};
use serde::Serialize;
use std::path::Path;
use std::time::Instant;

/// Errors of the bench / render commands.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// The renderer refused the config or scene.
    #[error("renderer: {0}")]
    Render(#[from] CameraError),
    /// The vision pipeline could not be built or failed.
    #[error("vision: {0}")]
    Vision(#[from] VisionError),
    /// A file could not be read or written.
    #[error("{path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// The error.
        message: String,
    },
}

/// One rendered view: the quadrotor `dist_m` behind the plate (horizontally, along −platform x),
/// `lateral_m` to the side (platform y), the optical axis aimed at `aim_z_m` (platform z of the
/// aim point on the plate), with extra body roll/pitch and yaw offsets.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Shot {
    /// Horizontal distance of the camera behind the plate, m.
    pub dist_m: f64,
    /// Sideways offset of the camera, platform y, m.
    pub lateral_m: f64,
    /// Platform z of the aim point, m (−0.20: the big tag's centre).
    pub aim_z_m: f64,
    /// Body roll, rad.
    pub roll_rad: f64,
    /// Body pitch (on top of the aim), rad.
    pub pitch_rad: f64,
    /// Body yaw offset from looking straight at the aim point, rad.
    pub yaw_offset_rad: f64,
}

impl Shot {
    /// Straight behind, aimed at the big tag.
    pub fn behind(dist_m: f64) -> Self {
        Self {
            dist_m,
            lateral_m: 0.0,
            aim_z_m: -0.20,
            roll_rad: 0.0,
            pitch_rad: 0.0,
            yaw_offset_rad: 0.0,
        }
    }
}

/// A rendered frame with the truth behind it.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderedFrame {
    /// Short label.
    pub label: String,
    /// The view.
    pub shot: Shot,
    /// The frame (exposure time = `vehicle.t_s`).
    pub frame: Frame,
    /// True vehicle pose.
    pub vehicle: VehiclePose,
    /// True platform P in NED, m.
    pub platform_p_ned_m: Vector3<f64>,
    /// True platform heading, rad.
    pub platform_heading_rad: f64,
    /// Ids of the tags fully in view.
    pub ids_in_view: Vec<u32>,
    /// True corners (OpenCV convention) of the tags fully in view, by id.
    pub corners_px: Vec<(u32, [[f64; 2]; 4])>,
}

/// The renderer's camera config from `[camera]` (noise `noise_sigma_grey`).
pub fn camera_config(params: &Params, noise_sigma_grey: f64) -> CameraConfig {
    let c = &params.camera;
    CameraConfig {
        width_px: c.width_px,
        height_px: c.height_px,
        fx_px: c.fx_px,
        fy_px: c.fy_px,
        cx_px: c.cx_px,
        cy_px: c.cy_px,
        distortion: c.distortion,
        mount_t_frd_m: c.mount_t_frd_m,
        mount_pitch_down_deg: c.mount_pitch_down_rad.to_degrees(),
        noise_sigma_grey,
        ..CameraConfig::default()
    }
}

/// The renderer's scene from `[platform]` and the bundle of `[vision]`; `ids` replaces the tag
/// ids (e.g. a foreign id) when given.
pub fn scene(params: &Params, ids: Option<&[u16]>) -> SceneGeometry {
    let v = &params.vision;
    let tags = v
        .tag_ids
        .iter()
        .enumerate()
        .map(|(i, &id)| TagSpec {
            id: ids.and_then(|x| x.get(i).copied()).unwrap_or(id as u16),
            size_m: v.tag_sizes_m[i],
            centre_yz_platform_m: v.tag_centres_yz_m[i],
        })
        .collect();
    SceneGeometry {
        deck_height_m: params.platform.deck_height_m,
        deck_length_m: params.platform.deck_length_m,
        deck_width_m: params.platform.deck_width_m,
        tags,
        ..SceneGeometry::default()
    }
}

/// The platform of every rendered set: P at (5, −3) m, heading 30°, level on the ground.
pub fn platform_pose(scene: &SceneGeometry) -> PlatformPose {
    PlatformPose::level_on_ground(5.0, -3.0, 30f64.to_radians(), scene)
}

/// The vehicle pose of `shot` relative to `platform` (pitch-down mount from `params`).
pub fn vehicle_for(params: &Params, platform: &PlatformPose, shot: &Shot, t_s: f64) -> VehiclePose {
    let pitch = params.camera.mount_pitch_down_rad;
    let q_np = platform.q_ned_platform();
    let aim_p = Vector3::new(0.0, 0.0, shot.aim_z_m);
    let aim_ned = platform.to_ned(&aim_p);
    // Camera position in the platform frame, above the aim point so that it lies on the axis.
    let cam_p = Vector3::new(
        -shot.dist_m,
        shot.lateral_m,
        shot.aim_z_m - shot.dist_m.hypot(shot.lateral_m) * pitch.tan(),
    );
    let cam_ned = platform.to_ned(&cam_p);
    let d = aim_ned - cam_ned;
    let yaw = d.y.atan2(d.x) + shot.yaw_offset_rad;
    let q = UnitQuaternion::from_euler_angles(shot.roll_rad, shot.pitch_rad, yaw);
    let _ = q_np;
    let t_frd_cam = Vector3::from(params.camera.mount_t_frd_m);
    VehiclePose {
        t_s,
        p_ned_m: cam_ned - q * t_frd_cam,
        v_ned_mps: Vector3::zeros(),
        q_ned_frd: q,
        w_frd_radps: Vector3::zeros(),
    }
}

/// Renders the shots (noise sigma in grey levels; `ids` as in [`scene`]), one every 1/30 s
/// from t = 10 s, the vehicle at rest in each.
pub fn render_shots(
    params: &Params,
    shots: &[(String, Shot)],
    noise_sigma_grey: f64,
    ids: Option<&[u16]>,
) -> Result<Vec<RenderedFrame>, BenchError> {
    let cfg = camera_config(params, noise_sigma_grey);
    let scene = scene(params, ids);
    let platform = platform_pose(&scene);
    let mut r = Renderer::with_seed(&cfg, 7)?;
    let mut out = Vec::with_capacity(shots.len());
    for (k, (label, shot)) in shots.iter().enumerate() {
        let t_s = 10.0 + k as f64 / 30.0;
        let vehicle = vehicle_for(params, &platform, shot, t_s);
        out.push(render_one(
            &mut r, &scene, &platform, k as u64, label, shot, vehicle,
        )?);
    }
    Ok(out)
}

fn render_one(
    r: &mut Renderer,
    scene: &SceneGeometry,
    platform: &PlatformPose,
    frame_id: u64,
    label: &str,
    shot: &Shot,
    vehicle: VehiclePose,
) -> Result<RenderedFrame, BenchError> {
    let cfg = r.config();
    let body = BodyState {
        p_ned_m: vehicle.p_ned_m,
        q_ned_frd: vehicle.q_ned_frd,
        v_ned_m_s: vehicle.v_ned_mps,
        w_frd_rad_s: vehicle.w_frd_radps,
    };
    let mut frame = Frame::new(cfg.width_px, cfg.height_px);
    frame.frame_id = frame_id;
    frame.t_exposure_s = vehicle.t_s;
    r.render(&body, platform, scene, vehicle.t_s, &mut frame.pixels)?;
    let tc = r.tag_corners_px(&body, platform, scene);
    let in_view: Vec<_> = tc
        .iter()
        .filter(|t| t.visible())
        .filter_map(|t| t.corners_px.map(|c| (u32::from(t.id), c)))
        .collect();
    Ok(RenderedFrame {
        label: label.to_string(),
        shot: *shot,
        frame,
        vehicle,
        platform_p_ned_m: platform.p_ned_m,
        platform_heading_rad: platform.heading_rad,
        ids_in_view: in_view.iter().map(|(id, _)| *id).collect(),
        corners_px: in_view,
    })
}

/// Length of the flight-like approach of the bench, s (150 frames at 30 fps).
pub const APPROACH_DURATION_S: f64 = 5.0;

/// The view at `t_s` of the flight-like approach: the distance behind the plate goes from
/// 3.5 m to 0.5 m over `duration_s` (smooth start and stop, 0.9 m/s at most over 5 s), the aim
/// moves from the big tag to the small one between 1.2 m and 0.6 m, the vehicle drifts sideways
/// (±0.15 m at 3.5 m, less closer) and jitters in roll, pitch (±3.5° together) and yaw (±4°),
/// with body rates up to about 40°/s.
pub fn approach_shot(t_s: f64, duration_s: f64) -> Shot {
    let smooth = |x: f64| {
        let x = x.clamp(0.0, 1.0);
        x * x * (3.0 - 2.0 * x)
    };
    let dist_m = 3.5 - 3.0 * smooth(t_s / duration_s);
    let aim_z_m = -0.20 + 0.13 * smooth((1.2 - dist_m) / 0.6);
    let w = std::f64::consts::TAU * t_s;
    let deg = |x: f64| x.to_radians();
    Shot {
        dist_m,
        lateral_m: (0.12 * (0.23 * w + 0.4).sin() + 0.03 * (1.3 * w).sin()) * dist_m / 3.5,
        aim_z_m,
        roll_rad: deg(2.0 * (1.1 * w).sin()
            + 1.0 * (2.7 * w + 1.0).sin()
            + 0.4 * (6.3 * w + 2.0).sin()),
        pitch_rad: deg(1.5 * (0.9 * w + 0.5).sin()
            + 0.8 * (3.1 * w + 2.2).sin()
            + 0.4 * (7.1 * w).sin()),
        yaw_offset_rad: deg(3.0 * (0.35 * w + 1.3).sin() + 1.0 * (1.9 * w).sin()),
    }
}

/// Renders `n_frames` consecutive frames at 30 fps of [`approach_shot`] (over `duration_s`),
/// frame ids 0.., t = 10 s + k / 30, with the vehicle's velocity and body rates (central
/// differences) and the renderer's motion blur over its default exposure; sensor noise
/// `noise_sigma_grey`.
pub fn render_approach(
    params: &Params,
    n_frames: usize,
    duration_s: f64,
    noise_sigma_grey: f64,
) -> Result<Vec<RenderedFrame>, BenchError> {
    let cfg = CameraConfig {
        motion_blur: true,
        ..camera_config(params, noise_sigma_grey)
    };
    let scene = scene(params, None);
    let platform = platform_pose(&scene);
    let mut r = Renderer::with_seed(&cfg, 11)?;
    let pose_at = |t: f64| vehicle_for(params, &platform, &approach_shot(t, duration_s), 10.0 + t);
    let h = 1e-3;
    let mut out = Vec::with_capacity(n_frames);
    for k in 0..n_frames {
        let t = k as f64 / 30.0;
        let (a, b) = (pose_at(t - h), pose_at(t + h));
        let mut vehicle = pose_at(t);
        vehicle.v_ned_mps = (b.p_ned_m - a.p_ned_m) / (2.0 * h);
        // Body rates: the body-frame rotation from a to b over 2h.
        vehicle.w_frd_radps = (a.q_ned_frd.inverse() * b.q_ned_frd).scaled_axis() / (2.0 * h);
        let shot = approach_shot(t, duration_s);
        out.push(render_one(
            &mut r,
            &scene,
            &platform,
            k as u64,
            &format!("approach_{k:03}"),
            &shot,
            vehicle,
        )?);
    }
    Ok(out)
}

/// One pose history with the true vehicle pose of every frame of a sequence.
pub fn history_of(params: &Params, frames: &[RenderedFrame]) -> PoseHistory {
    let mut h = PoseHistory::new(
        params.vision.pose_history_len.max(frames.len() + 2),
        params.vision.max_pose_gap_s,
    );
    for f in frames {
        h.push(f.vehicle);
    }
    h
}

/// The fixed set of the bench and the parity test: 24 views from 0.3 m (small tag only) to
/// 3.5 m, straight and sideways, with body tilt and yaw offsets; sensor noise 2 grey levels.
pub fn standard_shots() -> Vec<(String, Shot)> {
    let mut v = Vec::new();
    let dists = [0.3, 0.45, 0.7, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5];
    for (i, &d) in dists.iter().enumerate() {
        let aim = if d < 0.6 { -0.07 } else { -0.20 };
        v.push((
            format!("behind_{d:.2}m"),
            Shot {
                aim_z_m: aim,
                ..Shot::behind(d)
            },
        ));
        let s = if i % 2 == 0 { 1.0 } else { -1.0 };
        v.push((
            format!("side_{d:.2}m"),
            Shot {
                lateral_m: s * 0.3 * d,
                aim_z_m: aim,
                roll_rad: s * 3f64.to_radians(),
                pitch_rad: -2f64.to_radians(),
                yaw_offset_rad: s * 8f64.to_radians(),
                ..Shot::behind(d)
            },
        ));
    }
    for (k, &d) in [0.8, 1.2, 1.8, 2.2, 2.8, 3.2].iter().enumerate() {
        let s = if k % 2 == 0 { 1.0 } else { -1.0 };
        v.push((
            format!("offset_{d:.2}m"),
            Shot {
                lateral_m: s * 0.5,
                yaw_offset_rad: -s * 12f64.to_radians(),
                pitch_rad: 4f64.to_radians(),
                ..Shot::behind(d)
            },
        ));
    }
    v
}

/// Views of the search phase, the bundle out of view: the vehicle behind the platform at 1 to
/// 3.5 m, yawed 60-75° away from it (the ground, the deck and the plate's edge in view).
pub fn no_bundle_shots() -> Vec<(String, Shot)> {
    [
        (1.0, 60.0),
        (1.5, -65.0),
        (2.0, 70.0),
        (2.5, -75.0),
        (3.0, 65.0),
        (3.5, -60.0),
    ]
    .iter()
    .map(|&(d, yaw_deg): &(f64, f64)| {
        (
            format!("away_{d:.2}m"),
            Shot {
                yaw_offset_rad: yaw_deg.to_radians(),
                ..Shot::behind(d)
            },
        )
    })
    .collect()
}

/// A pose history holding the true vehicle pose around `v.t_s` (static vehicle).
pub fn history_at(params: &Params, v: &VehiclePose) -> PoseHistory {
    let mut h = PoseHistory::new(params.vision.pose_history_len, params.vision.max_pose_gap_s);
    for dt in [-0.02, 0.0, 0.02] {
        h.push(VehiclePose {
            t_s: v.t_s + dt,
            ..*v
        });
    }
    h
}

/// `dynland bench vision --json` output. The unprefixed figures are the in-flight ones: the
/// flight-like sequence processed as in flight (crops on); `full_frame_*` is the standard set of
/// independent views, each searched in full; `sequence_full_frame_*` the same sequence with
/// crops off.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VisionBench {
    /// Frames of the flight-like sequence.
    pub frames: usize,
    /// Sequence frames that gave a measurement, crops on.
    pub detected: usize,
    /// Repetitions of each set.
    pub repeats: usize,
    /// Median of detection + PnP (+ transforms, covariance) per sequence frame, crops on, µs.
    pub detect_pnp_p50_us: f64,
    /// 99th percentile of the same, µs.
    pub detect_pnp_p99_us: f64,
    /// Median of the libapriltag part (crop and full-frame searches), µs.
    pub detect_p50_us: f64,
    /// Median of the PnP part on frames with a bundle, µs.
    pub pnp_p50_us: f64,
    /// Fraction of the sequence frames searched in the crop alone (no full-frame search).
    pub roi_hit_rate: f64,
    /// Sequence frames with a full-frame search at the fallback decimation, crops on.
    pub fallback_frames: usize,
    /// Largest position error over the measured sequence frames, m.
    pub max_pos_err_m: f64,
    /// Mean on-CPU time of detection + PnP per sequence frame, µs (the thread's scheduler CPU
    /// time, so time spent waiting for a core on a loaded machine is left out; NaN where
    /// unavailable).
    pub detect_pnp_cpu_mean_us: f64,
    /// Mean time waiting for a core per sequence frame, µs (how loaded the machine was).
    pub run_queue_wait_mean_us: f64,
    /// Sequence frames that gave a measurement with crops off (never more than `detected`).
    pub sequence_full_frame_detected: usize,
    /// Median per sequence frame with crops off, µs.
    pub sequence_full_frame_p50_us: f64,
    /// Largest position error over the sequence with crops off, m.
    pub sequence_full_frame_max_pos_err_m: f64,
    /// Independent views of the standard set.
    pub full_frame_frames: usize,
    /// Standard-set views that gave a measurement (full frame).
    pub full_frame_detected: usize,
    /// Median of detection + PnP per standard-set view, full frame, µs.
    pub full_frame_p50_us: f64,
    /// 99th percentile of the same, µs.
    pub full_frame_p99_us: f64,
    /// Median of the libapriltag part on the standard set, µs.
    pub full_frame_detect_p50_us: f64,
    /// Mean on-CPU time per standard-set view, µs.
    pub full_frame_cpu_mean_us: f64,
    /// Largest position error over the measured standard-set views, m.
    pub full_frame_max_pos_err_m: f64,
    /// Standard-set views searched a second time at `vision.fallback_decimation`.
    pub full_frame_fallback_frames: usize,
    /// Median of the fallback views alone (both searches), µs.
    pub full_frame_fallback_p50_us: f64,
    /// Standard-set views measured without the fallback (`fallback_decimation = 0`).
    pub no_fallback_detected: usize,
    /// Median per standard-set view without the fallback, µs.
    pub no_fallback_p50_us: f64,
    /// Views without the bundle ([`no_bundle_shots`]: the search phase), full frame.
    pub no_bundle_frames: usize,
    /// Median per view without the bundle, with the fallback search, µs.
    pub no_bundle_p50_us: f64,
    /// Median per view without the bundle, without the fallback search, µs.
    pub no_bundle_no_fallback_p50_us: f64,
    /// libapriltag decimation.
    pub decimation: f64,
    /// libapriltag fallback decimation (0: none).
    pub fallback_decimation: f64,
    /// libapriltag threads.
    pub threads: u32,
    /// PnP method.
    pub pnp_method: dynland::params::PnpMethod,
}

/// Timings and outcomes of one set run `repeats` times through one pipeline.
#[derive(Debug, Clone, Default, PartialEq)]
struct SetRun {
    /// Detection + PnP per frame, µs, sorted.
    total_us: Vec<f64>,
    /// libapriltag part, µs, sorted.
    detect_us: Vec<f64>,
    /// PnP part on frames with a bundle, µs, sorted.
    pnp_us: Vec<f64>,
    /// Frames using the fallback decimation in a full-frame search: total, µs, sorted.
    fallback_us: Vec<f64>,
    /// First repetition: frames measured, frames without a full-frame search, frames with a
    /// full-frame fallback search.
    detected: usize,
    roi_only: usize,
    fallback_frames: usize,
    /// First repetition: measured per frame.
    measured: Vec<bool>,
    /// First repetition: ids of the tags used, per frame.
    tag_ids: Vec<Vec<u32>>,
    max_pos_err_m: f64,
    cpu_mean_us: f64,
    wait_mean_us: f64,
}

/// Runs `frames` through a pipeline built from `params`, `repeats` times; `histories[i]` (or
/// the single one) holds the vehicle poses of frame i. The pipeline forgets its track between
/// repetitions (and between frames when `independent`).
fn run_set(
    params: &Params,
    frames: &[RenderedFrame],
    histories: &[PoseHistory],
    repeats: usize,
    independent: bool,
) -> Result<SetRun, BenchError> {
    let mut p = VisionPipeline::new(params)?;
    let mut run = SetRun {
        measured: vec![false; frames.len()],
        tag_ids: vec![Vec::new(); frames.len()],
        ..SetRun::default()
    };
    let sched0 = sched_times_ns();
    for rep in 0..repeats.max(1) {
        p.reset_tracking();
        for (i, f) in frames.iter().enumerate() {
            if independent {
                p.reset_tracking();
            }
            let Some(h) = histories.get(i).or(histories.first()) else {
                continue;
            };
            let t0 = Instant::now();
            let out = p.detect(f.frame.t_exposure_s, &f.frame, h);
            let us = t0.elapsed().as_secs_f64() * 1e6;
            let c = &out.status.counts;
            run.total_us.push(us);
            run.detect_us.push(out.status.detect_us);
            if out.status.n_points > 0 {
                run.pnp_us.push(out.status.pnp_us);
            }
            let fallback = c.full_frame && c.fallback;
            if fallback {
                run.fallback_us.push(us);
            }
            if rep == 0 {
                run.tag_ids[i].clone_from(&out.status.tag_ids);
                run.roi_only += usize::from(!c.full_frame);
                run.fallback_frames += usize::from(fallback);
                if out.status.outcome == VisionOutcome::Measured {
                    run.detected += 1;
                    run.measured[i] = true;
                    if let Some(fix) = out.fix {
                        run.max_pos_err_m = run
                            .max_pos_err_m
                            .max((fix.p_ned_m - f.platform_p_ned_m).norm());
                    }
                }
            }
        }
    }
    (run.cpu_mean_us, run.wait_mean_us) = match (sched0, sched_times_ns()) {
        (Some((c0, w0)), Some((c1, w1))) => {
            let n = run.total_us.len().max(1) as f64;
            ((c1 - c0) * 1e-3 / n, (w1 - w0) * 1e-3 / n)
        }
        _ => (f64::NAN, f64::NAN),
    };
    for v in [
        &mut run.total_us,
        &mut run.detect_us,
        &mut run.pnp_us,
        &mut run.fallback_us,
    ] {
        v.sort_by(f64::total_cmp);
    }
    Ok(run)
}

/// Frames of the bench's flight-like sequence (5 s at 30 fps).
pub const APPROACH_FRAMES: usize = 150;

/// The flight-like sequence of the bench and its pose history.
pub fn approach_set(params: &Params) -> Result<(Vec<RenderedFrame>, PoseHistory), BenchError> {
    let frames = render_approach(params, APPROACH_FRAMES, APPROACH_DURATION_S, 2.0)?;
    let h = history_of(params, &frames);
    Ok((frames, h))
}

/// A sequence processed in order, as in flight, with crops on and off.
#[derive(Debug, Clone, PartialEq)]
pub struct RoiComparison {
    /// Per frame: measured with crops on.
    pub measured_roi: Vec<bool>,
    /// Per frame: measured with crops off (full frame).
    pub measured_full: Vec<bool>,
    /// Frames searched in the crop alone (crops on).
    pub crop_only_frames: usize,
    /// Frames whose used tags differ between crops on and off.
    pub tag_sets_differ: usize,
    /// Frames whose full-frame search ran at the fallback decimation (crops on).
    pub fallback_frames: usize,
    /// Largest position error of a measured frame, crops on, m.
    pub max_pos_err_roi_m: f64,
    /// The same, crops off, m.
    pub max_pos_err_full_m: f64,
}

/// Processes `frames` (a sequence, poses in `history`) in order with crops on and off.
pub fn compare_roi_on_sequence(
    params: &Params,
    frames: &[RenderedFrame],
    history: &PoseHistory,
) -> Result<RoiComparison, BenchError> {
    let hs = std::slice::from_ref(history);
    let on = run_set(&with_roi(params, true), frames, hs, 1, false)?;
    let off = run_set(&with_roi(params, false), frames, hs, 1, false)?;
    let tag_sets_differ = on
        .tag_ids
        .iter()
        .zip(&off.tag_ids)
        .filter(|(a, b)| a != b)
        .count();
    Ok(RoiComparison {
        tag_sets_differ,
        measured_roi: on.measured,
        measured_full: off.measured,
        crop_only_frames: on.roi_only,
        fallback_frames: on.fallback_frames,
        max_pos_err_roi_m: on.max_pos_err_m,
        max_pos_err_full_m: off.max_pos_err_m,
    })
}

fn with_roi(params: &Params, on: bool) -> Params {
    let mut p = params.clone();
    p.vision.roi_enable = on;
    p
}

/// This thread's (on-CPU, run-queue wait) times from `/proc/thread-self/schedstat`, ns.
fn sched_times_ns() -> Option<(f64, f64)> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let mut it = s.split_whitespace().map(|x| x.parse::<f64>().ok());
    Some((it.next()??, it.next()??))
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Times the pipeline, `repeats` times over each set: the flight-like sequence with crops on
/// (as `params` says) and off, the standard set of independent views in full, with and
/// without the fallback decimation.
pub fn bench(params: &Params, repeats: usize) -> Result<VisionBench, BenchError> {
    let shots = render_shots(params, &standard_shots(), 2.0, None)?;
    let shot_hist: Vec<PoseHistory> = shots
        .iter()
        .map(|f| history_at(params, &f.vehicle))
        .collect();
    let (seq, seq_hist) = approach_set(params)?;
    let seq_hist = std::slice::from_ref(&seq_hist);
    let full = with_roi(params, false);
    let mut no_fallback = full.clone();
    no_fallback.vision.fallback_decimation = 0.0;

    let empty = render_shots(params, &no_bundle_shots(), 2.0, None)?;
    let empty_hist: Vec<PoseHistory> = empty
        .iter()
        .map(|f| history_at(params, &f.vehicle))
        .collect();

    let flight = run_set(params, &seq, seq_hist, repeats, false)?;
    let seq_full = run_set(&full, &seq, seq_hist, repeats, false)?;
    let cold = run_set(&full, &shots, &shot_hist, repeats, true)?;
    let cold_nf = run_set(&no_fallback, &shots, &shot_hist, repeats, true)?;
    let search = run_set(&full, &empty, &empty_hist, repeats, true)?;
    let search_nf = run_set(&no_fallback, &empty, &empty_hist, repeats, true)?;
    Ok(VisionBench {
        frames: seq.len(),
        detected: flight.detected,
        repeats: repeats.max(1),
        detect_pnp_p50_us: percentile(&flight.total_us, 0.5),
        detect_pnp_p99_us: percentile(&flight.total_us, 0.99),
        detect_p50_us: percentile(&flight.detect_us, 0.5),
        pnp_p50_us: percentile(&flight.pnp_us, 0.5),
        roi_hit_rate: flight.roi_only as f64 / seq.len().max(1) as f64,
        fallback_frames: flight.fallback_frames,
        max_pos_err_m: flight.max_pos_err_m,
        detect_pnp_cpu_mean_us: flight.cpu_mean_us,
        run_queue_wait_mean_us: flight.wait_mean_us,
        sequence_full_frame_detected: seq_full.detected,
        sequence_full_frame_p50_us: percentile(&seq_full.total_us, 0.5),
        sequence_full_frame_max_pos_err_m: seq_full.max_pos_err_m,
        full_frame_frames: shots.len(),
        full_frame_detected: cold.detected,
        full_frame_p50_us: percentile(&cold.total_us, 0.5),
        full_frame_p99_us: percentile(&cold.total_us, 0.99),
        full_frame_detect_p50_us: percentile(&cold.detect_us, 0.5),
        full_frame_cpu_mean_us: cold.cpu_mean_us,
        full_frame_max_pos_err_m: cold.max_pos_err_m,
        full_frame_fallback_frames: cold.fallback_frames,
        full_frame_fallback_p50_us: percentile(&cold.fallback_us, 0.5),
        no_fallback_detected: cold_nf.detected,
        no_fallback_p50_us: percentile(&cold_nf.total_us, 0.5),
        no_bundle_frames: empty.len(),
        no_bundle_p50_us: percentile(&search.total_us, 0.5),
        no_bundle_no_fallback_p50_us: percentile(&search_nf.total_us, 0.5),
        decimation: params.vision.decimation,
        fallback_decimation: params.vision.fallback_decimation,
        threads: params.vision.threads,
        pnp_method: params.vision.pnp_method,
    })
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> BenchError + '_ {
    move |e| BenchError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Writes the standard set as `NN_label.pgm` into `dir`, with `truth.json` (true corners in
/// OpenCV's and libapriltag's conventions, poses).
pub fn render_set(params: &Params, dir: &Path) -> Result<usize, BenchError> {
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let frames = render_shots(params, &standard_shots(), 2.0, None)?;
    let mut truth = Vec::new();
    for (k, f) in frames.iter().enumerate() {
        let name = format!("{k:02}_{}.pgm", f.label);
        let path = dir.join(&name);
        dynland_sitl::camera::write_pgm(
            &path,
            f.frame.width_px as usize,
            f.frame.height_px as usize,
            &f.frame.pixels,
        )?;
        truth.push(serde_json::json!({
            "file": name,
            "t_exposure_s": f.frame.t_exposure_s,
            "shot": f.shot,
            "ids_in_view": f.ids_in_view,
            "corners_px": f.corners_px.iter().map(|(id, c)| serde_json::json!({"id": id, "corners": c})).collect::<Vec<_>>(),
            "vehicle_p_ned_m": f.vehicle.p_ned_m.as_slice(),
            "platform_p_ned_m": f.platform_p_ned_m.as_slice(),
            "platform_heading_rad": f.platform_heading_rad,
        }));
    }
    let p = dir.join("truth.json");
    let text = serde_json::to_string_pretty(&serde_json::json!({
        "pixel_convention": "opencv (pixel i centred at i); libapriltag = opencv + 0.5",
        "frames": truth,
    }))
    .map_err(|e| BenchError::Io {
        path: p.display().to_string(),
        message: e.to_string(),
    })?;
    std::fs::write(&p, text).map_err(io_err(&p))?;
    Ok(frames.len())
}

/// `dynland vision detect --json FRAMES...`: the bundle tags of each PGM/PNG (both pixel
/// conventions) and the platform pose in the camera frame.
pub fn detect_files(
    params: &Params,
    files: &[std::path::PathBuf],
) -> Result<serde_json::Value, BenchError> {
    let mut p = VisionPipeline::new(params)?;
    let mut pnp = dynland::vision::BundlePnp::new(&params.camera, &params.vision)?;
    let mut out = Vec::with_capacity(files.len());
    for path in files {
        let frame = read_image(path)?;
        let (tags, counts) = p.detect_tags(&frame)?;
        let tags = tags.to_vec();
        let pose = pnp.solve(&tags)?.map(|r| {
            let c = r.candidates[0];
            serde_json::json!({
                "t_cam_platform_m": c.t_cam_platform_m.as_slice(),
                "rvec": c.rvec.as_slice(),
                "reproj_rms_px": c.reproj_rms_px,
            })
        });
        out.push(serde_json::json!({
            "file": path.display().to_string(),
            "counts": counts,
            "tags": tags,
            "pose": pose,
        }));
    }
    Ok(serde_json::json!({ "frames": out }))
}

/// Reads a PGM/PNG as a grayscale frame (OpenCV imgcodecs).
pub fn read_image(path: &Path) -> Result<Frame, BenchError> {
    use opencv::prelude::*;
    let s = path.to_string_lossy();
    let m = opencv::imgcodecs::imread(path, opencv::imgcodecs::IMREAD_GRAYSCALE).map_err(|e| {
        BenchError::Io {
            path: s.to_string(),
            message: e.message,
        }
    })?;
    if m.empty() {
        return Err(BenchError::Io {
            path: s.to_string(),
            message: "not a readable image".into(),
        });
    }
    let (w, h) = (m.cols().max(0) as usize, m.rows().max(0) as usize);
    let mut f = Frame::new(w as u32, h as u32);
    for r in 0..h {
        let row = m.at_row::<u8>(r as i32).map_err(|e| BenchError::Io {
            path: s.to_string(),
            message: e.message,
        })?;
        f.pixels[r * w..(r + 1) * w].copy_from_slice(&row[..w]);
    }
    Ok(f)
}

/// `dynland vision ...` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum VisionCommand {
    /// Detect the bundle in PGM/PNG frames and print the tags (both pixel conventions) and the
    /// camera-frame pose.
    Detect {
        /// Print JSON (the only format).
        #[arg(long)]
        json: bool,
        /// Params file.
        #[arg(long, default_value = "params/default.toml")]
        params: std::path::PathBuf,
        /// Frames (PGM/PNG).
        frames: Vec<std::path::PathBuf>,
    },
    /// Render the standard frame set (PGM + truth.json) with the simulator's camera.
    RenderSet {
        /// Output folder.
        #[arg(long)]
        out: std::path::PathBuf,
        /// Params file.
        #[arg(long, default_value = "params/default.toml")]
        params: std::path::PathBuf,
    },
}

/// Arguments of `dynland bench vision`.
#[derive(Debug, clap::Args)]
pub struct BenchVisionArgs {
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Params file.
    #[arg(long, default_value = "params/default.toml")]
    pub params: std::path::PathBuf,
    /// Repetitions of each frame set.
    #[arg(long, default_value_t = 20)]
    pub repeats: usize,
}

fn load(path: &Path) -> Result<Params, String> {
    Params::load(path).map_err(|e| e.to_string())
}

/// Runs a `dynland vision ...` command; the error text is for stderr.
pub fn run_vision(cmd: VisionCommand) -> Result<(), String> {
    match cmd {
        VisionCommand::Detect {
            json: _,
            params,
            frames,
        } => {
            let p = load(&params)?;
            let v = detect_files(&p, &frames).map_err(|e| e.to_string())?;
            println!("{v}");
            Ok(())
        }
        VisionCommand::RenderSet { out, params } => {
            let p = load(&params)?;
            let n = render_set(&p, &out).map_err(|e| e.to_string())?;
            eprintln!("wrote {n} frames and truth.json to {}", out.display());
            Ok(())
        }
    }
}

/// Runs `dynland bench vision`.
pub fn run_bench_vision(args: BenchVisionArgs) -> Result<(), String> {
    let p = load(&args.params)?;
    let b = bench(&p, args.repeats).map_err(|e| e.to_string())?;
    if args.json {
        println!("{}", serde_json::to_string(&b).map_err(|e| e.to_string())?);
    } else {
        println!(
            "vision bench, flight-like sequence ({} frames x {}, crops on): {} measured \
             ({} with crops off); detect+pnp p50 {:.0} us, p99 {:.0} us (detect p50 {:.0} us, \
             pnp p50 {:.0} us; on-CPU mean {:.0} us, run-queue wait mean {:.0} us), crop \
             alone on {:.0} % of the frames; crops off p50 {:.0} us",
            b.frames,
            b.repeats,
            b.detected,
            b.sequence_full_frame_detected,
            b.detect_pnp_p50_us,
            b.detect_pnp_p99_us,
            b.detect_p50_us,
            b.pnp_p50_us,
            b.detect_pnp_cpu_mean_us,
            b.run_queue_wait_mean_us,
            100.0 * b.roi_hit_rate,
            b.sequence_full_frame_p50_us,
        );
        println!(
            "standard set, full frame ({} views): {} measured; p50 {:.0} us, p99 {:.0} us \
             (on-CPU mean {:.0} us); fallback decimation {} on {} views (p50 {:.0} us); without \
             it {} measured, p50 {:.0} us; without the bundle ({} views) p50 {:.0} us, {:.0} us \
             without the fallback; decimation {}, {} thread(s), {:?}",
            b.full_frame_frames,
            b.full_frame_detected,
            b.full_frame_p50_us,
            b.full_frame_p99_us,
            b.full_frame_cpu_mean_us,
            b.fallback_decimation,
            b.full_frame_fallback_frames,
            b.full_frame_fallback_p50_us,
            b.no_fallback_detected,
            b.no_fallback_p50_us,
            b.no_bundle_frames,
            b.no_bundle_p50_us,
            b.no_bundle_no_fallback_p50_us,
            b.decimation,
            b.threads,
            b.pnp_method
        );
    }
    Ok(())
}
