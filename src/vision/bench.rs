//! Rendered test frames and the command logic of `dynland vision ...` / `dynland bench vision`.
//!
//! Frames come from the simulator's camera renderer (`dynland_sitl::camera`), configured from
//! the same `[camera]` / `[vision]` / `[platform]` params as the detector, at known poses: the
//! quadrotor behind the platform at a given distance, sideways offset and height, yawed to look
//! at the bundle.

use super::frame::Frame;
use super::history::{PoseHistory, VehiclePose};
use super::pipeline::{VisionOutcome, VisionPipeline};
use super::VisionError;
use crate::params::Params;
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

/// Renders the shots (noise sigma in grey levels; `ids` as in [`scene`]).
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
        let body = BodyState::at_rest(vehicle.p_ned_m, vehicle.q_ned_frd);
        let mut frame = Frame::new(cfg.width_px, cfg.height_px);
        frame.frame_id = k as u64;
        frame.t_exposure_s = t_s;
        r.render(&body, &platform, &scene, t_s, &mut frame.pixels)?;
        let tc = r.tag_corners_px(&body, &platform, &scene);
        let in_view: Vec<_> = tc
            .iter()
            .filter(|t| t.fully_in_image)
            .filter_map(|t| t.corners_px.map(|c| (u32::from(t.id), c)))
            .collect();
        out.push(RenderedFrame {
            label: label.clone(),
            shot: *shot,
            frame,
            vehicle,
            platform_p_ned_m: platform.p_ned_m,
            platform_heading_rad: platform.heading_rad,
            ids_in_view: in_view.iter().map(|(id, _)| *id).collect(),
            corners_px: in_view,
        });
    }
    Ok(out)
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

/// `dynland bench vision --json` output.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VisionBench {
    /// Frames timed.
    pub frames: usize,
    /// Frames that gave a measurement.
    pub detected: usize,
    /// Repetitions of the set.
    pub repeats: usize,
    /// Median of detection + PnP (+ transforms, covariance) per frame, µs.
    pub detect_pnp_p50_us: f64,
    /// 99th percentile of the same, µs.
    pub detect_pnp_p99_us: f64,
    /// Median of the libapriltag part, µs.
    pub detect_p50_us: f64,
    /// Median of the PnP part on frames with a bundle, µs.
    pub pnp_p50_us: f64,
    /// libapriltag decimation.
    pub decimation: f64,
    /// libapriltag threads.
    pub threads: u32,
    /// PnP method.
    pub pnp_method: crate::params::PnpMethod,
    /// Largest position error over the measured frames, m.
    pub max_pos_err_m: f64,
    /// Mean on-CPU time of detection + PnP per frame, µs (the thread's scheduler CPU time, so
    /// time spent waiting for a core on a loaded machine is left out; NaN where unavailable).
    pub detect_pnp_cpu_mean_us: f64,
    /// Mean time waiting for a core per frame, µs (how loaded the machine was).
    pub run_queue_wait_mean_us: f64,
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

/// Times the pipeline on the standard set, `repeats` times.
pub fn bench(params: &Params, repeats: usize) -> Result<VisionBench, BenchError> {
    let frames = render_shots(params, &standard_shots(), 2.0, None)?;
    let mut p = VisionPipeline::new(params)?;
    let hist: Vec<PoseHistory> = frames
        .iter()
        .map(|f| history_at(params, &f.vehicle))
        .collect();
    let (mut total, mut det, mut pnp) = (Vec::new(), Vec::new(), Vec::new());
    let mut detected = 0;
    let mut max_err: f64 = 0.0;
    let sched0 = sched_times_ns();
    for rep in 0..repeats.max(1) {
        for (f, h) in frames.iter().zip(&hist) {
            let t0 = Instant::now();
            let out = p.detect(f.frame.t_exposure_s, &f.frame, h);
            total.push(t0.elapsed().as_secs_f64() * 1e6);
            det.push(out.status.detect_us);
            if out.status.n_points > 0 {
                pnp.push(out.status.pnp_us);
            }
            if rep == 0 && out.status.outcome == VisionOutcome::Measured {
                detected += 1;
                if let Some(fix) = out.fix {
                    max_err = max_err.max((fix.p_ned_m - f.platform_p_ned_m).norm());
                }
            }
        }
    }
    let (cpu_us, wait_us) = match (sched0, sched_times_ns()) {
        (Some((c0, w0)), Some((c1, w1))) => {
            let n = total.len().max(1) as f64;
            ((c1 - c0) * 1e-3 / n, (w1 - w0) * 1e-3 / n)
        }
        _ => (f64::NAN, f64::NAN),
    };
    for v in [&mut total, &mut det, &mut pnp] {
        v.sort_by(f64::total_cmp);
    }
    Ok(VisionBench {
        frames: frames.len(),
        detected,
        repeats: repeats.max(1),
        detect_pnp_p50_us: percentile(&total, 0.5),
        detect_pnp_p99_us: percentile(&total, 0.99),
        detect_p50_us: percentile(&det, 0.5),
        pnp_p50_us: percentile(&pnp, 0.5),
        decimation: params.vision.decimation,
        threads: params.vision.threads,
        pnp_method: params.vision.pnp_method,
        max_pos_err_m: max_err,
        detect_pnp_cpu_mean_us: cpu_us,
        run_queue_wait_mean_us: wait_us,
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
    let mut pnp = super::pnp::BundlePnp::new(&params.camera, &params.vision)?;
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
    /// Repetitions of the frame set.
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
            "vision bench: {} frames x {}, {} measured; detect+pnp p50 {:.0} us, p99 {:.0} us \
             (detect p50 {:.0} us, pnp p50 {:.0} us; on-CPU mean {:.0} us, run-queue wait \
             mean {:.0} us), decimation {}, {} thread(s), {:?}",
            b.frames,
            b.repeats,
            b.detected,
            b.detect_pnp_p50_us,
            b.detect_pnp_p99_us,
            b.detect_p50_us,
            b.pnp_p50_us,
            b.detect_pnp_cpu_mean_us,
            b.run_queue_wait_mean_us,
            b.decimation,
            b.threads,
            b.pnp_method
        );
    }
    Ok(())
}
