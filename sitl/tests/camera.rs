//! Camera renderer tests: frames detected by libapriltag (through the `apriltag` crate) give
//! the rendered tag ids with corners where `tag_corners_px` projects them; no-tag frames give no
//! detection; noise sigma, determinism, config validation.

#![allow(clippy::expect_used, clippy::unwrap_used)] // test helpers outside #[test] fns

use apriltag::{Detector, DetectorBuilder, Family, Image};
use dynland_sitl::camera::{
    BodyState, CameraConfig, CameraError, Isa, PixelWindow, PlatformPose, Renderer, SceneGeometry,
    APRILTAG_PIXEL_OFFSET_PX,
};
use nalgebra::{UnitQuaternion, Vector3};

/// Corner tolerance (px), after moving libapriltag's corners to this crate's pixel convention
/// (`APRILTAG_PIXEL_OFFSET_PX`). The renderer itself places edges to about 0.02 px (see
/// `edge_coverage_matches_projection`: 16-sample coverage of edge pixels, then 8-bit rounding);
/// what remains is libapriltag's own corner bias on a noise-free synthetic image (its
/// `refine_edges` samples integer-truncated pixels at 0.25 px steps and fits lines), measured
/// here at up to 0.3 px. 0.5 px leaves margin for poses other than the tested ones.
const CORNER_TOL_PX: f64 = 0.5;

fn detector() -> Detector {
    let mut d = DetectorBuilder::new()
        .add_family_bits(Family::tag_36h11(), 1)
        .build()
        .expect("detector");
    d.set_decimation(1.0);
    d.set_thread_number(1);
    d
}

fn to_image(pixels: &[u8], w: usize, h: usize) -> Image {
    let mut im = Image::zeros_with_stride(w, h, w).expect("image");
    for y in 0..h {
        for x in 0..w {
            im[(x, y)] = pixels[y * w + x];
        }
    }
    im
}

/// Quad level (no tilt), yaw `yaw_rad`, at `p_ned`.
fn body(p_ned: [f64; 3], yaw_rad: f64) -> BodyState {
    BodyState::at_rest(
        Vector3::from(p_ned),
        UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad),
    )
}

/// Platform at the origin heading north (platform x = NED north).
fn platform(scene: &SceneGeometry) -> PlatformPose {
    PlatformPose::level_on_ground(0.0, 0.0, 0.0, scene)
}

/// A quad `dist_m` behind the plate, at a height that puts the tag centre `tag_z` at the
/// 20°-down optical axis.
fn behind(
    dist_m: f64,
    aim_z_platform_m: f64,
    cfg: &CameraConfig,
    scene: &SceneGeometry,
) -> BodyState {
    let pitch = cfg.mount_pitch_down_deg.to_radians();
    let aim_down = -scene.deck_height_m + aim_z_platform_m; // NED z of the aim point
    let cam_x = -dist_m; // camera north of the plate (m)
    let cam_z = aim_down - dist_m * pitch.tan();
    body([cam_x - cfg.mount_t_frd_m[0], 0.0, cam_z], 0.0)
}

struct Outcome {
    ids: Vec<usize>,
    max_err_px: f64,
}

fn render_and_detect(
    cfg: &CameraConfig,
    b: &BodyState,
    scene: &SceneGeometry,
    expect_ids: &[u16],
    label: &str,
) -> Outcome {
    let mut r = Renderer::new(cfg).expect("renderer");
    let p = platform(scene);
    let (w, h) = (cfg.width_px as usize, cfg.height_px as usize);
    let mut out = vec![0u8; w * h];
    r.render(b, &p, scene, 0.0, &mut out).expect("render");
    if let Some(dir) = std::env::var_os("DYNLAND_CAMERA_DEBUG_DIR") {
        let path = std::path::Path::new(&dir).join(format!("{label}.pgm"));
        dynland_sitl::camera::write_pgm(&path, w, h, &out).expect("pgm");
    }
    let dets = detector().detect(&to_image(&out, w, h));
    let expected = r.tag_corners_px(b, &p, scene);
    let mut ids: Vec<usize> = Vec::new();
    let mut max_err_px: f64 = 0.0;
    for d in &dets {
        let e = expected
            .iter()
            .find(|e| usize::from(e.id) == d.id())
            .unwrap_or_else(|| panic!("{label}: unexpected id {}", d.id()));
        if !e.fully_in_image {
            // Debian's libapriltag 3.3 (not the bundled 3.2) also decodes a tag cut by the
            // image border, with its outside corners extrapolated: allowed, not checked.
            eprintln!(
                "{label}: id {} detected although cut by the image border",
                d.id()
            );
            continue;
        }
        ids.push(d.id());
        let c = e.corners_px.expect("corners in front");
        for (k, dc) in d.corners().iter().enumerate() {
            let du = dc[0] - APRILTAG_PIXEL_OFFSET_PX - c[k][0];
            let dv = dc[1] - APRILTAG_PIXEL_OFFSET_PX - c[k][1];
            eprintln!("{label}: id {} corner {k}: du {du:+.3} dv {dv:+.3}", d.id());
            max_err_px = max_err_px.max(du.hypot(dv));
        }
    }
    ids.sort_unstable();
    let want: Vec<usize> = expect_ids.iter().map(|&i| usize::from(i)).collect();
    assert_eq!(
        ids, want,
        "{label}: detected ids (of the tags fully in view)"
    );
    for &id in expect_ids {
        let e = expected.iter().find(|e| e.id == id).expect("expected tag");
        assert!(
            e.fully_in_image,
            "{label}: tag {id} should be fully in view"
        );
    }
    eprintln!("{label}: max corner error {max_err_px:.3} px");
    Outcome { ids, max_err_px }
}

fn noiseless() -> CameraConfig {
    CameraConfig {
        noise_sigma_grey: 0.0,
        ..CameraConfig::default()
    }
}

#[test]
fn both_tags_at_1_5_m() {
    let cfg = noiseless();
    let scene = SceneGeometry::default();
    let b = behind(1.5, -0.14, &cfg, &scene);
    let o = render_and_detect(&cfg, &b, &scene, &[0, 1], "both_1_5m");
    assert_eq!(o.ids, vec![0, 1]);
    assert!(o.max_err_px < CORNER_TOL_PX, "{}", o.max_err_px);
}

#[test]
fn small_tag_only_at_0_4_m() {
    let cfg = noiseless();
    let scene = SceneGeometry::default();
    let b = behind(0.4, -0.07, &cfg, &scene);
    let corners =
        Renderer::new(&cfg)
            .expect("renderer")
            .tag_corners_px(&b, &platform(&scene), &scene);
    assert!(
        !corners[0].fully_in_image,
        "the 14 cm tag must not be fully in view"
    );
    let o = render_and_detect(&cfg, &b, &scene, &[1], "small_0_4m");
    assert!(o.max_err_px < CORNER_TOL_PX, "{}", o.max_err_px);
}

#[test]
fn big_tag_at_3_5_m() {
    let cfg = noiseless();
    let scene = SceneGeometry::default();
    let b = behind(3.5, -0.20, &cfg, &scene);
    let o = render_and_detect(&cfg, &b, &scene, &[0], "big_3_5m");
    assert!(o.ids.contains(&0));
    assert!(o.max_err_px < CORNER_TOL_PX, "{}", o.max_err_px);
}

#[test]
fn with_noise_and_distortion_and_yaw() {
    let cfg = CameraConfig {
        noise_sigma_grey: 3.0,
        distortion: [-0.25, 0.08, 0.001, -0.0005, 0.0],
        ..CameraConfig::default()
    };
    let scene = SceneGeometry::default();
    // Platform heading 30° east of north, quad 2 m behind it and offset sideways, yawed to look
    // at it so that the tags sit off-centre where the distortion is strong.
    let heading: f64 = 30f64.to_radians();
    let p = PlatformPose::level_on_ground(5.0, -2.0, heading, &scene);
    let back = Vector3::new(-heading.cos(), -heading.sin(), 0.0);
    let pos = p.p_ned_m + back * 2.0 + Vector3::new(0.0, 0.0, -0.6);
    let b = body([pos.x, pos.y, pos.z], heading + 12f64.to_radians());
    let mut r = Renderer::new(&cfg).expect("renderer");
    let mut out = vec![0u8; 640 * 480];
    r.render(&b, &p, &scene, 0.0, &mut out).expect("render");
    let dets = detector().detect(&to_image(&out, 640, 480));
    let expected = r.tag_corners_px(&b, &p, &scene);
    let mut ids: Vec<usize> = dets.iter().map(|d| d.id()).collect();
    ids.sort_unstable();
    assert_eq!(ids, vec![0, 1]);
    for d in &dets {
        let e = expected
            .iter()
            .find(|e| usize::from(e.id) == d.id())
            .expect("id");
        let c = e.corners_px.expect("in front");
        for (k, dc) in d.corners().iter().enumerate() {
            let err = (dc[0] - APRILTAG_PIXEL_OFFSET_PX - c[k][0])
                .hypot(dc[1] - APRILTAG_PIXEL_OFFSET_PX - c[k][1]);
            eprintln!("distorted: id {} corner {k}: {err:.3}", d.id());
            // Distortion bends the tag's straight edges slightly; the detector fits lines.
            assert!(err < 1.0, "id {} corner {k}: {err}", d.id());
        }
    }
}

#[test]
fn looking_away_detects_nothing() {
    let cfg = CameraConfig::default();
    let scene = SceneGeometry::default();
    let mut b = behind(1.5, -0.14, &cfg, &scene);
    b.q_ned_frd = UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::PI);
    let mut r = Renderer::new(&cfg).expect("renderer");
    let mut out = vec![0u8; 640 * 480];
    r.render(&b, &platform(&scene), &scene, 0.0, &mut out)
        .expect("render");
    assert!(detector().detect(&to_image(&out, 640, 480)).is_empty());
    // The texture is not a plain colour.
    let mean = out.iter().map(|&v| f64::from(v)).sum::<f64>() / out.len() as f64;
    let var = out
        .iter()
        .map(|&v| (f64::from(v) - mean).powi(2))
        .sum::<f64>()
        / out.len() as f64;
    assert!(var.sqrt() > 10.0, "std {}", var.sqrt());
}

#[test]
fn noise_has_configured_sigma() {
    let scene = SceneGeometry::default();
    // Looking up at the sky: a flat 215 before noise.
    let b = BodyState::at_rest(
        Vector3::new(0.0, 0.0, -5.0),
        UnitQuaternion::from_euler_angles(0.0, 1.2, 0.0),
    );
    for sigma in [0.0, 2.0, 5.0] {
        let cfg = CameraConfig {
            noise_sigma_grey: sigma,
            ..CameraConfig::default()
        };
        let mut r = Renderer::new(&cfg).expect("renderer");
        let mut out = vec![0u8; 640 * 480];
        let p = PlatformPose::level_on_ground(100.0, 0.0, 0.0, &scene);
        r.render(&b, &p, &scene, 0.0, &mut out).expect("render");
        let n = out.len() as f64;
        let mean = out.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let var = out
            .iter()
            .map(|&v| (f64::from(v) - mean).powi(2))
            .sum::<f64>()
            / n;
        // Rounding to integers adds 1/12 of variance.
        let expect_var = sigma * sigma + if sigma > 0.0 { 1.0 / 12.0 } else { 0.0 };
        assert!((mean - 215.0).abs() < 0.05, "sigma {sigma}: mean {mean}");
        assert!(
            (var - expect_var).abs() < 0.02 * expect_var + 1e-9,
            "sigma {sigma}: var {var}, expected {expect_var}"
        );
    }
}

/// The default camera without and with motion blur, and with lens distortion.
fn blur_and_distortion_configs() -> [CameraConfig; 3] {
    [
        (false, [0.0; 5]),
        (true, [0.0; 5]),
        (false, [-0.25, 0.08, 0.001, -0.0005, 0.0]),
    ]
    .map(|(motion_blur, distortion)| CameraConfig {
        motion_blur,
        distortion,
        ..CameraConfig::default()
    })
}

/// Given a frame rendered whole, when the same frame (same seed and index) is rendered in a
/// window around the tags, then every pixel of the widened window is the same byte (noise, mip
/// levels and supersampling included: with and without motion blur and lens distortion), the
/// pixels outside it are untouched, and completing it with the whole frame gives the whole
/// render: a runner that renders only what the detector reads sees the same pixels.
#[test]
fn windowed_render_gives_the_same_pixels_as_the_whole_frame() {
    let scene = SceneGeometry::default();
    let p = platform(&scene);
    for cfg in blur_and_distortion_configs() {
        let (blur, distortion) = (cfg.motion_blur, cfg.distortion);
        for dist_m in [0.6, 1.5, 3.0] {
            let mut b = behind(dist_m, -0.14, &cfg, &scene);
            b.v_ned_m_s = Vector3::new(1.0, 0.2, 0.0);
            b.w_frd_rad_s = Vector3::new(0.0, 0.5, 0.3);
            let (w, h) = (cfg.width_px as usize, cfg.height_px as usize);
            let mut whole = vec![0u8; w * h];
            let mut r = Renderer::with_seed(&cfg, 11).expect("renderer");
            r.skip();
            r.render(&b, &p, &scene, 0.0, &mut whole).expect("render");

            let mut part = vec![0xAAu8; w * h];
            let mut r = Renderer::with_seed(&cfg, 11).expect("renderer");
            r.skip();
            let stamp = r.begin_frame();
            let ask = PixelWindow {
                x0: 250,
                x1: 397,
                y0: 130,
                y1: 301,
            };
            let (_, done) = r
                .render_window(&stamp, &b, &p, &scene, 0.0, Some(ask), &mut part)
                .expect("window");
            assert!(done.contains(&ask) && done.x0 % 16 == 0, "{done:?}");
            let mut differ = 0;
            for j in 0..h {
                for i in 0..w {
                    let inside = done.contains(&PixelWindow {
                        x0: i,
                        x1: i + 1,
                        y0: j,
                        y1: j + 1,
                    });
                    let want = if inside { whole[j * w + i] } else { 0xAA };
                    differ += usize::from(part[j * w + i] != want);
                }
            }
            assert_eq!(
                differ, 0,
                "blur {blur}, distortion {distortion:?}, {dist_m} m"
            );
            r.render_window(&stamp, &b, &p, &scene, 0.0, None, &mut part)
                .expect("whole");
            assert!(part == whole, "completed frame, {dist_m} m");
        }
    }
}

/// Given the same frame rendered on the baseline instruction set and on AVX2 (where the CPU
/// has it), then the bytes are the same: with and without noise, blur and distortion, from the
/// deck's edge to 3.5 m (the campaign's setpoint hashes do not depend on the build machine).
#[test]
fn every_instruction_set_renders_the_same_bytes() {
    if Isa::detect() == Isa::Baseline {
        eprintln!("skipped: this CPU has no AVX2, only the baseline renderer runs here");
        return;
    }
    let scene = SceneGeometry::default();
    let p = platform(&scene);
    for cfg in blur_and_distortion_configs() {
        let (blur, distortion) = (cfg.motion_blur, cfg.distortion);
        for (dist_m, aim_z_m) in [(0.4, -0.05), (1.5, -0.14), (3.5, 0.0)] {
            let mut b = behind(dist_m, aim_z_m, &cfg, &scene);
            b.v_ned_m_s = Vector3::new(1.0, 0.2, 0.0);
            b.w_frd_rad_s = Vector3::new(0.0, 0.5, 0.3);
            let (w, h) = (cfg.width_px as usize, cfg.height_px as usize);
            let mut frames = Vec::new();
            for isa in [Isa::Baseline, Isa::Avx2] {
                let mut r = Renderer::with_seed(&cfg, 5).expect("renderer");
                assert_eq!(r.set_isa(isa), isa);
                let mut px = vec![0u8; w * h];
                r.render(&b, &p, &scene, 0.0, &mut px).expect("render");
                frames.push(px);
            }
            let differ = frames[0]
                .iter()
                .zip(&frames[1])
                .filter(|(a, b)| a != b)
                .count();
            assert_eq!(
                differ, 0,
                "blur {blur}, distortion {distortion:?}, {dist_m} m"
            );
        }
    }
}

#[test]
fn same_seed_same_bytes() {
    let cfg = CameraConfig {
        motion_blur: true,
        ..CameraConfig::default()
    };
    let scene = SceneGeometry::default();
    let mut b = behind(1.5, -0.14, &cfg, &scene);
    b.v_ned_m_s = Vector3::new(1.0, 0.2, 0.0);
    b.w_frd_rad_s = Vector3::new(0.0, 0.5, 0.3);
    let p = platform(&scene);
    let frames = |seed: u64| {
        let mut r = Renderer::with_seed(&cfg, seed).expect("renderer");
        let mut out = vec![0u8; 640 * 480 * 2];
        let (a, c) = out.split_at_mut(640 * 480);
        r.render(&b, &p, &scene, 0.0, a).expect("render");
        r.render(&b, &p, &scene, 1.0 / 30.0, c).expect("render");
        out
    };
    let a = frames(7);
    assert_eq!(a, frames(7));
    assert_ne!(a, frames(8));
    assert_ne!(
        a[..640 * 480],
        a[640 * 480..],
        "noise changes between frames"
    );
}

#[test]
fn motion_blur_still_detects_and_reports_exposure() {
    let cfg = CameraConfig {
        motion_blur: true,
        exposure_s: 0.01,
        ..CameraConfig::default()
    };
    let scene = SceneGeometry::default();
    let mut b = behind(1.5, -0.14, &cfg, &scene);
    b.v_ned_m_s = Vector3::new(1.0, 0.0, 0.0);
    let mut r = Renderer::new(&cfg).expect("renderer");
    let mut out = vec![0u8; 640 * 480];
    let info = r
        .render(&b, &platform(&scene), &scene, 2.5, &mut out)
        .expect("render");
    assert_eq!(info.t_exposure_mid_s, 2.5);
    assert_eq!(info.exposure_s, 0.01);
    assert_eq!(info.frame_index, 0);
    let mut ids: Vec<usize> = detector()
        .detect(&to_image(&out, 640, 480))
        .iter()
        .map(|d| d.id())
        .collect();
    ids.sort_unstable();
    assert_eq!(ids, vec![0, 1]);
}

#[test]
fn config_validation_names_key_value_range() {
    let cfg = CameraConfig {
        fx_px: -3.0,
        ..CameraConfig::default()
    };
    let err = cfg.validate().expect_err("negative fx");
    let msg = err.to_string();
    assert!(
        msg.contains("fx_px") && msg.contains("-3") && msg.contains("[1, 64000]"),
        "{msg}"
    );
    assert!(matches!(err, CameraError::Invalid { .. }));

    let cfg = CameraConfig {
        exposure_s: 0.05,
        ..CameraConfig::default()
    };
    let msg = cfg.validate().expect_err("exposure > frame").to_string();
    assert!(msg.contains("exposure_s") && msg.contains("0.05"), "{msg}");

    // Strong barrel distortion that folds over inside the image.
    let cfg = CameraConfig {
        distortion: [-1.5, 0.0, 0.0, 0.0, 0.0],
        ..CameraConfig::default()
    };
    assert!(Renderer::new(&cfg).is_err());

    let mut scene = SceneGeometry::default();
    scene.tags[1].id = 600;
    let msg = scene.validate().expect_err("id").to_string();
    assert!(
        msg.contains("tags[1].id") && msg.contains("600") && msg.contains("0..587"),
        "{msg}"
    );
    let mut scene = SceneGeometry::default();
    scene.tags[0].centre_yz_platform_m = [0.0, -0.08];
    let msg = scene.validate().expect_err("overlap").to_string();
    assert!(
        msg.contains("tags[") && msg.contains("overlap") || msg.contains("plate"),
        "{msg}"
    );

    let toml_text = "width_px = 640\nheight_px = 480\nfps_hz = 30.0\nfx_px = 460.0\n\
        fy_px = 460.0\ncx_px = 319.5\ncy_px = 239.5\ndistortion = [0.0, 0.0, 0.0, 0.0, 0.0]\n\
        mount_t_frd_m = [0.1, 0.0, 0.0]\nmount_pitch_down_deg = 20.0\nnoise_sigma_grey = 2.0\n\
        motion_blur = false\nexposure_s = 0.005\nblur_samples = 4\nseed_offset = 0\n";
    assert_eq!(
        CameraConfig::from_toml_str(toml_text).expect("parse"),
        CameraConfig::default()
    );
    let bad = toml_text.replace("seed_offset", "sede_offset");
    let msg = CameraConfig::from_toml_str(&bad)
        .expect_err("unknown")
        .to_string();
    assert!(msg.contains("sede_offset"), "{msg}");
    let bad = toml_text.replace(
        "mount_pitch_down_deg = 20.0",
        "mount_pitch_down_deg = 120.0",
    );
    let msg = CameraConfig::from_toml_str(&bad)
        .expect_err("range")
        .to_string();
    assert!(
        msg.contains("mount_pitch_down_deg") && msg.contains("120"),
        "{msg}"
    );
}

#[test]
fn project_matches_render_of_a_point() {
    // The optical axis of a level quad pitched 20° down hits the ground where project says the
    // principal point is.
    let cfg = noiseless();
    let r = Renderer::new(&cfg).expect("renderer");
    let b = body([0.0, 0.0, -2.0], 0.0);
    let pitch = cfg.mount_pitch_down_deg.to_radians();
    let c = b.p_ned_m + Vector3::new(cfg.mount_t_frd_m[0], 0.0, 0.0);
    let hit = c + Vector3::new(2.0 / pitch.tan(), 0.0, 2.0);
    let (u, v) = r.project(&b, &hit).expect("in front");
    assert!(
        (u - cfg.cx_px).abs() < 1e-9 && (v - cfg.cy_px).abs() < 1e-9,
        "{u} {v}"
    );
    // Behind the camera: none.
    assert!(r.project(&b, &Vector3::new(-5.0, 0.0, 0.0)).is_none());
}

/// Timing helper, not a check: renders `DYNLAND_CAMERA_FRAMES` frames (default 0) at 1.5 m.
/// Run under `perf stat -e task-clock` to get CPU time per frame on a loaded machine.
#[test]
#[ignore = "timing helper"]
fn render_timing_helper() {
    let n: usize = std::env::var("DYNLAND_CAMERA_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    let dist: f64 = std::env::var("DYNLAND_CAMERA_DIST_M")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1.5);
    let cfg = CameraConfig::default();
    let scene = SceneGeometry::default();
    let b = behind(dist, -0.14, &cfg, &scene);
    let p = platform(&scene);
    let mut r = Renderer::new(&cfg).expect("renderer");
    let mut out = vec![0u8; 640 * 480];
    let t0 = std::time::Instant::now();
    let mut min = std::time::Duration::MAX;
    let mut times = Vec::with_capacity(n);
    for k in 0..n {
        let t = std::time::Instant::now();
        r.render(&b, &p, &scene, k as f64 / 30.0, &mut out)
            .expect("render");
        min = min.min(t.elapsed());
        times.push(t.elapsed());
    }
    times.sort_unstable();
    let median = times.get(n / 2).copied().unwrap_or_default();
    eprintln!(
        "{n} frames: {:?} wall, min {min:?}, median {median:?} a frame",
        t0.elapsed()
    );
}

/// Renderer accuracy independent of the detector: seen face-on, the tag's left black-border
/// edge lies where the model projects it, to within the 16-sample coverage resolution (1/16 px
/// for an axis-aligned edge) plus 8-bit rounding.
#[test]
fn edge_coverage_matches_projection() {
    let cfg = CameraConfig {
        noise_sigma_grey: 0.0,
        mount_pitch_down_deg: 0.0,
        mount_t_frd_m: [0.0, 0.0, 0.0],
        ..CameraConfig::default()
    };
    let scene = SceneGeometry::default();
    let p = platform(&scene);
    let tag = &scene.tags[0];
    let [ty, tz] = tag.centre_yz_platform_m;
    // 1 m behind the tag, optical axis through its centre; a little sideways so that the edge
    // falls at a fractional pixel position.
    let b = body([-1.0, ty - 0.0123, -scene.deck_height_m + tz], 0.0);
    let mut r = Renderer::new(&cfg).expect("renderer");
    let mut out = vec![0u8; 640 * 480];
    r.render(&b, &p, &scene, 0.0, &mut out).expect("render");
    let (white, black) = (scene.shading.tag_white_grey, scene.shading.tag_black_grey);
    for dz in [-0.02, 0.0, 0.013] {
        let edge = Vector3::new(0.0, ty - 0.5 * tag.size_m, tz + dz);
        let (u, v) = r.project(&b, &p.to_ned(&edge)).expect("in view");
        let j = v.round() as usize;
        // Sum the white fraction from a pure-white pixel left of the edge to a pure-black one.
        let i_a = u.round() as usize - 3;
        let sum: f64 = (i_a..i_a + 7)
            .map(|i| (f64::from(out[j * 640 + i]) - black) / (white - black))
            .sum();
        let u_edge = i_a as f64 - 0.5 + sum;
        eprintln!("edge at row {j}: rendered {u_edge:.4}, projected {u:.4}");
        assert!(
            (u_edge - u).abs() < 0.05,
            "rendered {u_edge}, projected {u}"
        );
    }
}
