//! Vision tests on frames rendered by the simulator's camera at known poses: accuracy, range,
//! rejections, corrupted frames and streams, the worker, and the PnP method comparison.
// Test helpers outside #[test] functions panic on purpose too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use dynland::estimation::MeasurementSource;
use dynland::params::PnpMethod;
use dynland::vision::source::{encode_header, FrameSource, SitlSource, SourceError};
use dynland::vision::worker::{VisionEvent, VisionWorker};
use dynland::vision::{
    Frame, FramePixels, PixelRect, PoseHistory, TagDetector, VehiclePose, VisionDemand,
    VisionError, VisionOutcome, VisionPipeline,
};
use dynland::Params;
use dynland_tools::vision_bench::{self as bench, render_shots, RenderedFrame, Shot};
use std::io::Write;
use std::net::TcpListener;
use std::sync::Arc;
use std::time::{Duration, Instant};

fn params() -> Params {
    Params::defaults().expect("default params")
}

fn shots(list: &[(&str, Shot)]) -> Vec<(String, Shot)> {
    list.iter().map(|(l, s)| (l.to_string(), *s)).collect()
}

struct Err {
    pos_m: f64,
    height_m: f64,
    heading_deg: f64,
    sigma_pos_m: f64,
    sigma_heading_deg: f64,
}

fn run(
    p: &mut VisionPipeline,
    params: &Params,
    f: &RenderedFrame,
) -> dynland::vision::VisionOutput {
    let h = bench::history_at(params, &f.vehicle);
    p.detect(f.frame.t_exposure_s + 0.03, &f.frame, &h)
}

fn errors(p: &mut VisionPipeline, params: &Params, f: &RenderedFrame) -> Option<Err> {
    let out = run(p, params, f);
    let m = out.measurement?;
    let fix = out.fix?;
    assert_eq!(m.source, MeasurementSource::Vision);
    assert_eq!(
        m.t_s, f.frame.t_exposure_s,
        "measurement dated at the exposure time"
    );
    let d = m.p_ne_m - f.platform_p_ned_m.xy();
    let dh = dynland::estimation::wrap_pi(m.heading_rad? - f.platform_heading_rad);
    Some(Err {
        pos_m: d.norm(),
        height_m: (fix.p_ned_m.z - f.platform_p_ned_m.z).abs(),
        heading_deg: dh.abs().to_degrees(),
        sigma_pos_m: m.cov_p_m2.trace().sqrt(),
        sigma_heading_deg: m.var_heading_rad2.sqrt().to_degrees(),
    })
}

/// 1.5 m behind the plate, 0.4 m to the side, rolled 4 deg, pitched -3 deg, yawed 6 deg.
fn side_tilted_1_5_m() -> Shot {
    Shot {
        lateral_m: 0.4,
        roll_rad: 4f64.to_radians(),
        pitch_rad: -3f64.to_radians(),
        yaw_offset_rad: 6f64.to_radians(),
        ..Shot::behind(1.5)
    }
}

#[test]
fn accurate_at_1_5_m() {
    let params = params();
    let frames = render_shots(
        &params,
        &shots(&[
            ("behind", Shot::behind(1.5)),
            ("side_tilted", side_tilted_1_5_m()),
        ]),
        2.0,
        None,
    )
    .unwrap();
    let mut p = VisionPipeline::new(&params).unwrap();
    for f in &frames {
        assert_eq!(f.ids_in_view, vec![0, 1], "{}", f.label);
        let e = errors(&mut p, &params, f).unwrap_or_else(|| panic!("{}: no measurement", f.label));
        eprintln!(
            "{}: pos {:.2} mm, height {:.2} mm, heading {:.3} deg",
            f.label,
            e.pos_m * 1e3,
            e.height_m * 1e3,
            e.heading_deg
        );
        assert!(e.pos_m < 0.01, "{}: position error {} m", f.label, e.pos_m);
        assert!(
            e.height_m < 0.01,
            "{}: height error {} m",
            f.label,
            e.height_m
        );
        assert!(
            e.heading_deg < 1.0,
            "{}: heading error {} deg",
            f.label,
            e.heading_deg
        );
    }
}

#[test]
fn detected_corners_match_the_renderer_projection() {
    let params = params();
    let frames = render_shots(&params, &shots(&[("b", Shot::behind(1.5))]), 0.0, None).unwrap();
    let mut p = VisionPipeline::new(&params).unwrap();
    let f = &frames[0];
    let (tags, _) = p.detect_tags(&f.frame).unwrap();
    assert_eq!(tags.len(), 2);
    for t in tags {
        let (_, truth) = f.corners_px.iter().find(|(id, _)| *id == t.id).unwrap();
        for (k, (c, tr)) in t.corners_px.iter().zip(truth).enumerate() {
            let e = (c[0] - tr[0]).hypot(c[1] - tr[1]);
            assert!(e < 0.5, "id {} corner {k}: {e} px", t.id);
        }
    }
}

#[test]
fn range_table_small_tag_close_big_tag_far_error_grows_smoothly() {
    let params = params();
    let dists = [
        0.25, 0.35, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.5, 3.0, 3.25, 3.5,
    ];
    let mut list = Vec::new();
    for &d in &dists {
        let aim = if d < 0.6 { -0.07 } else { -0.20 };
        for (k, lat) in [-0.1, 0.0, 0.1].iter().enumerate() {
            list.push((
                format!("{d:.2}m_{k}"),
                Shot {
                    lateral_m: lat * d,
                    aim_z_m: aim,
                    ..Shot::behind(d)
                },
            ));
        }
    }
    let frames = render_shots(&params, &list, 2.0, None).unwrap();
    let mut p = VisionPipeline::new(&params).unwrap();
    eprintln!("dist_m  ids     pos_err_mm  height_err_mm  heading_err_deg  sigma_pos_mm  sigma_heading_deg");
    let mut prev_sigma = 0.0;
    for (i, &d) in dists.iter().enumerate() {
        let (mut pe, mut he, mut hd, mut sp, mut sh) = (0.0f64, 0.0f64, 0.0f64, 0.0, 0.0);
        let mut ids = Vec::new();
        for f in &frames[3 * i..3 * i + 3] {
            let out = run(&mut p, &params, f);
            ids = out.status.tag_ids.clone();
            let e = errors(&mut p, &params, f)
                .unwrap_or_else(|| panic!("{}: no measurement ({:?})", f.label, out.status));
            pe = pe.max(e.pos_m);
            he = he.max(e.height_m);
            hd = hd.max(e.heading_deg);
            sp += e.sigma_pos_m / 3.0;
            sh += e.sigma_heading_deg / 3.0;
            // Errors consistent with the reported covariance (4 sigma, plus 2 mm of renderer bias).
            assert!(
                e.pos_m < 4.0 * e.sigma_pos_m + 0.002,
                "{}: {} m vs sigma {}",
                f.label,
                e.pos_m,
                e.sigma_pos_m
            );
            assert!(
                e.heading_deg < 4.0 * e.sigma_heading_deg + 0.2,
                "{}: {} deg vs sigma {}",
                f.label,
                e.heading_deg,
                e.sigma_heading_deg
            );
        }
        eprintln!(
            "{d:5.2}  {:<6}  {:10.2}  {:13.2}  {:15.3}  {:12.2}  {:17.3}",
            format!("{ids:?}"),
            pe * 1e3,
            he * 1e3,
            hd,
            sp * 1e3,
            sh
        );
        if d <= 0.35 {
            assert_eq!(ids, vec![1], "{d} m: the small tag alone at close range");
        }
        if d >= 2.5 {
            assert!(ids.contains(&0), "{d} m: the big tag");
        }
        // The reported uncertainty grows with the distance wherever the tag set is the same.
        if d >= 0.75 {
            assert!(
                sp >= prev_sigma * 0.95,
                "{d} m: sigma {sp} after {prev_sigma}"
            );
        }
        prev_sigma = sp;
        assert!(pe < 0.01 + 0.01 * d * d, "{d} m: position error {pe}");
    }
}

#[test]
fn no_bundle_in_view_gives_no_measurement() {
    let params = params();
    let frames = render_shots(
        &params,
        &shots(&[(
            "away",
            Shot {
                yaw_offset_rad: 120f64.to_radians(),
                ..Shot::behind(1.5)
            },
        )]),
        2.0,
        None,
    )
    .unwrap();
    let mut p = VisionPipeline::new(&params).unwrap();
    let out = run(&mut p, &params, &frames[0]);
    assert!(out.measurement.is_none());
    assert_eq!(out.status.outcome, VisionOutcome::NoBundle);
}

#[test]
fn foreign_ids_are_ignored_and_counted() {
    let params = params();
    let frames = render_shots(
        &params,
        &shots(&[("foreign", Shot::behind(1.2))]),
        2.0,
        Some(&[5, 6]),
    )
    .unwrap();
    let mut p = VisionPipeline::new(&params).unwrap();
    let out = run(&mut p, &params, &frames[0]);
    assert!(out.measurement.is_none());
    assert_eq!(out.status.outcome, VisionOutcome::NoBundle);
    assert_eq!(out.status.counts.foreign_id, 2, "{:?}", out.status.counts);
    // One foreign tag next to a bundle tag: the bundle tag alone is used.
    let frames = render_shots(
        &params,
        &shots(&[("mixed", Shot::behind(0.8))]),
        2.0,
        Some(&[0, 9]),
    )
    .unwrap();
    let out = run(&mut p, &params, &frames[0]);
    assert_eq!(out.status.counts.foreign_id, 1, "{:?}", out.status);
    assert_eq!(out.status.tag_ids, vec![0]);
}

#[test]
fn wrong_size_frame_is_a_clear_error() {
    let params = params();
    let mut p = VisionPipeline::new(&params).unwrap();
    let f = Frame::new(320, 240);
    let out = p.detect(0.0, &f, &PoseHistory::new(4, 0.1));
    assert_eq!(out.status.outcome, VisionOutcome::BadFrame);
    let msg = out.status.error.unwrap();
    assert!(msg.contains("320x240") && msg.contains("640x480"), "{msg}");
    let mut f = Frame::new(640, 480);
    f.pixels.truncate(1000);
    let out = p.detect(0.0, &f, &PoseHistory::new(4, 0.1));
    assert!(out.status.error.unwrap().contains("1000 bytes"));
}

#[test]
fn missing_vehicle_pose_or_tilted_platform_gives_no_measurement() {
    let params = params();
    let frames = render_shots(&params, &shots(&[("b", Shot::behind(1.5))]), 2.0, None).unwrap();
    let f = &frames[0];
    let mut p = VisionPipeline::new(&params).unwrap();
    let out = p.detect(f.frame.t_exposure_s, &f.frame, &PoseHistory::new(4, 0.1));
    assert_eq!(out.status.outcome, VisionOutcome::NoVehiclePose);
    // A vehicle attitude 25° off in roll: the platform would be tilted 25° in NED.
    let mut h = PoseHistory::new(4, 0.1);
    h.push(VehiclePose {
        q_ned_frd: f.vehicle.q_ned_frd
            * nalgebra::UnitQuaternion::from_euler_angles(25f64.to_radians(), 0.0, 0.0),
        ..f.vehicle
    });
    let out = p.detect(f.frame.t_exposure_s, &f.frame, &h);
    assert!(out.measurement.is_none());
    assert!(
        matches!(
            out.status.outcome,
            VisionOutcome::RejectedGeometry | VisionOutcome::RejectedAmbiguous
        ),
        "{:?}",
        out.status
    );
}

fn server(script: impl FnOnce(std::net::TcpStream) + Send + 'static) -> String {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap().to_string();
    std::thread::spawn(move || {
        if let Ok((s, _)) = l.accept() {
            script(s);
        }
    });
    addr
}

fn sitl_params(addr: &str) -> Params {
    let mut p = params();
    p.camera.source = format!("sitl:{addr}");
    p.camera.stall_timeout_s = 0.3;
    p
}

#[test]
fn sitl_stream_truncated_stall_and_end_are_reported() {
    let params = params();
    let frames = render_shots(&params, &shots(&[("b", Shot::behind(1.5))]), 2.0, None).unwrap();
    let px = frames[0].frame.pixels.clone();
    // One good frame, then a truncated one.
    let px2 = px.clone();
    let addr = server(move |mut s| {
        s.write_all(&encode_header(3, 1_500_000, 640, 480, 640 * 480))
            .unwrap();
        s.write_all(&px2).unwrap();
        s.write_all(&encode_header(4, 1_533_000, 640, 480, 640 * 480))
            .unwrap();
        s.write_all(&px2[..1000]).unwrap();
    });
    let p = sitl_params(&addr);
    let mut src = SitlSource::connect(&addr, &p.camera).unwrap();
    let mut f = Frame::new(640, 480);
    src.next_frame(&mut f).unwrap();
    assert_eq!((f.frame_id, f.t_exposure_s), (3, 1.5));
    assert_eq!(f.pixels, px);
    match src.next_frame(&mut f) {
        Err(SourceError::Truncated {
            got_bytes,
            expected_bytes,
            ..
        }) => {
            assert_eq!((got_bytes, expected_bytes), (1000, 640 * 480));
        }
        other => panic!("expected truncated, got {other:?}"),
    }
    // A server that sends nothing: stall after the timeout, not a hang.
    let addr = server(|s| {
        std::thread::sleep(Duration::from_secs(2));
        drop(s);
    });
    let p = sitl_params(&addr);
    let mut src = SitlSource::connect(&addr, &p.camera).unwrap();
    let t0 = Instant::now();
    assert!(matches!(
        src.next_frame(&mut f),
        Err(SourceError::Stalled { .. })
    ));
    assert!(t0.elapsed() < Duration::from_secs(1));
    // Clean close: ended; bad magic: a clear error.
    let addr = server(drop);
    let mut src = SitlSource::connect(&addr, &sitl_params(&addr).camera).unwrap();
    assert!(matches!(
        src.next_frame(&mut f),
        Err(SourceError::Ended { frames: 0, .. })
    ));
    let addr = server(|mut s| {
        let mut h = encode_header(0, 0, 640, 480, 640 * 480);
        h[0] = b'X';
        s.write_all(&h).unwrap();
    });
    let mut src = SitlSource::connect(&addr, &sitl_params(&addr).camera).unwrap();
    match src.next_frame(&mut f) {
        Err(e @ SourceError::BadFrame { .. }) => assert!(e.to_string().contains("magic")),
        other => panic!("expected bad frame, got {other:?}"),
    }
}

#[test]
fn worker_latest_frame_wins_and_reports_measurements_then_end() {
    let params = params();
    let frames = render_shots(&params, &shots(&[("b", Shot::behind(1.5))]), 2.0, None).unwrap();
    let f = frames[0].clone();
    let px = f.frame.pixels.clone();
    let n_frames = 40u64;
    let t0_us = (f.vehicle.t_s * 1e6) as u64;
    let addr = server(move |mut s| {
        for k in 0..n_frames {
            // 1 ms apart: faster than the detector, so frames get overwritten.
            let t = t0_us + k * 1000;
            s.write_all(&encode_header(k, t, 640, 480, 640 * 480))
                .unwrap();
            s.write_all(&px).unwrap();
            std::thread::sleep(Duration::from_millis(1));
        }
    });
    let p = sitl_params(&addr);
    let src = dynland::vision::source::open(&p.camera, Arc::new(|| 0.0)).unwrap();
    let clock_t = f.vehicle.t_s;
    let w = VisionWorker::spawn(&p, src, Arc::new(move || clock_t)).unwrap();
    for k in 0..10 {
        w.push_pose(VehiclePose {
            t_s: f.vehicle.t_s - 0.05 + 0.02 * f64::from(k),
            ..f.vehicle
        });
    }
    let (mut measured, mut ended) = (0, false);
    let deadline = Instant::now() + Duration::from_secs(20);
    while Instant::now() < deadline && !ended {
        match w.recv_timeout(Duration::from_millis(500)) {
            Some(VisionEvent::Output(o, _)) => {
                if let Some(m) = o.measurement {
                    measured += 1;
                    assert!((m.p_ne_m - f.platform_p_ned_m.xy()).norm() < 0.01);
                }
            }
            Some(VisionEvent::Source(SourceError::Ended { frames, .. })) => {
                assert_eq!(frames, n_frames);
                ended = true;
            }
            Some(other) => eprintln!("event {other:?}"),
            None => {}
        }
    }
    let stats = w.stats();
    eprintln!("worker: {stats:?}, measured {measured}");
    assert!(ended, "end of stream reported");
    assert!(measured >= 1);
    assert_eq!(stats.frames_captured, n_frames);
    // The frame left in the mailbox at the end may still be in processing.
    assert!(stats.frames_processed + stats.frames_overwritten >= n_frames - 2);
    w.stop();
}

#[test]
fn worker_reports_a_stall() {
    let addr = server(|s| {
        std::thread::sleep(Duration::from_secs(3));
        drop(s);
    });
    let p = sitl_params(&addr);
    let src = dynland::vision::source::open(&p.camera, Arc::new(|| 0.0)).unwrap();
    let w = VisionWorker::spawn(&p, src, Arc::new(|| 1.0)).unwrap();
    let t0 = Instant::now();
    let mut stalled = false;
    while t0.elapsed() < Duration::from_secs(2) && !stalled {
        stalled = matches!(
            w.recv_timeout(Duration::from_millis(200)),
            Some(VisionEvent::Stalled { .. } | VisionEvent::Source(SourceError::Stalled { .. }))
        );
    }
    assert!(stalled);
    w.stop();
}

#[test]
fn pnp_methods_compared_on_the_standard_set() {
    let base = params();
    let frames = render_shots(&base, &bench::standard_shots(), 2.0, None).unwrap();
    eprintln!("method     measured  mean_pos_mm  max_pos_mm  mean_heading_deg  max_heading_deg  pnp_p50_us");
    let mut results = Vec::new();
    for m in [
        PnpMethod::IppeLm,
        PnpMethod::Ippe,
        PnpMethod::Sqpnp,
        PnpMethod::Iterative,
    ] {
        let mut params = base.clone();
        params.vision.pnp_method = m;
        let mut p = VisionPipeline::new(&params).unwrap();
        let (mut n, mut sp, mut mp, mut sh, mut mh) = (0, 0.0, 0.0f64, 0.0, 0.0f64);
        let mut times = Vec::new();
        for _ in 0..3 {
            for f in &frames {
                let out = run(&mut p, &params, f);
                if out.status.n_points > 0 {
                    times.push(out.status.pnp_us);
                }
            }
        }
        for f in &frames {
            if let Some(e) = errors(&mut p, &params, f) {
                n += 1;
                sp += e.pos_m;
                mp = mp.max(e.pos_m);
                sh += e.heading_deg;
                mh = mh.max(e.heading_deg);
            }
        }
        times.sort_by(f64::total_cmp);
        let nn = n.max(1) as f64;
        eprintln!(
            "{:<10} {n:8}  {:11.2}  {:10.2}  {:16.3}  {:15.3}  {:10.1}",
            format!("{m:?}"),
            sp / nn * 1e3,
            mp * 1e3,
            sh / nn,
            mh,
            times[times.len() / 2]
        );
        results.push((m, n, mp));
    }
    for (m, n, mp) in &results[..2] {
        assert_eq!(*n, frames.len(), "{m:?} measures every frame of the set");
        assert!(*mp < 0.03, "{m:?} max position error {mp}");
    }
}

#[test]
fn tag_cut_by_the_image_border_is_dropped() {
    // At 0.4 m aimed at the small tag, the big tag's top is outside the image; libapriltag 3.3
    // still decodes it with a quad fitted to the border (corners ~8 px off): it must not reach
    // the PnP.
    let params = params();
    let frames = render_shots(
        &params,
        &shots(&[(
            "cut",
            Shot {
                aim_z_m: -0.07,
                ..Shot::behind(0.4)
            },
        )]),
        0.0,
        None,
    )
    .unwrap();
    let f = &frames[0];
    assert_eq!(f.ids_in_view, vec![1]);
    let mut p = VisionPipeline::new(&params).unwrap();
    let out = run(&mut p, &params, f);
    eprintln!("{:?}", out.status.counts);
    assert_eq!(out.status.tag_ids, vec![1]);
    assert_eq!(
        out.status.outlier_ids,
        vec![0],
        "the cut tag is dropped as an outlier"
    );
    let e = errors(&mut p, &params, f).unwrap();
    assert!(
        e.pos_m < 0.005 && e.heading_deg < 1.0,
        "{} m {} deg",
        e.pos_m,
        e.heading_deg
    );
}

#[test]
fn dir_source_reads_pgm_frames_in_order_then_ends() {
    let params = params();
    let dir = std::env::temp_dir().join(format!("dynland_vision_dir_{}", std::process::id()));
    let n = bench::render_set(&params, &dir).unwrap();
    let mut p = params.clone();
    p.camera.source = format!("dir:{}", dir.display());
    let mut src = dynland::vision::source::open(&p.camera, Arc::new(|| 0.0)).unwrap();
    let mut f = Frame::new(640, 480);
    let mut pipeline = VisionPipeline::new(&p).unwrap();
    let mut with_tags = 0;
    for k in 0..n {
        src.next_frame(&mut f).unwrap();
        assert_eq!(f.frame_id, k as u64);
        assert!((f.t_exposure_s - k as f64 * p.camera.frame_period_s).abs() < 1e-9);
        if !pipeline.detect_tags(&f).unwrap().0.is_empty() {
            with_tags += 1;
        }
    }
    assert_eq!(with_tags, n, "every frame of the set shows the bundle");
    assert!(matches!(
        src.next_frame(&mut f),
        Err(SourceError::Ended { .. })
    ));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn file_source_reads_a_video_then_ends() {
    use opencv::prelude::*;
    let params = params();
    let frames = render_shots(&params, &shots(&[("b", Shot::behind(1.0))]), 2.0, None).unwrap();
    let path = std::env::temp_dir().join(format!("dynland_vision_{}.avi", std::process::id()));
    let fourcc = opencv::videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap();
    let size = opencv::core::Size::new(640, 480);
    let Ok(mut w) =
        opencv::videoio::VideoWriter::new_def(path.to_str().unwrap(), fourcc, 30.0, size)
    else {
        eprintln!("no video writer backend: skipped");
        return;
    };
    if !w.is_opened().unwrap_or(false) {
        eprintln!("no MJPG writer in this OpenCV build: skipped");
        return;
    }
    let m = opencv::core::Mat::new_rows_cols_with_data(480, 640, &frames[0].frame.pixels).unwrap();
    let mut bgr = opencv::core::Mat::default();
    opencv::imgproc::cvt_color_def(&m, &mut bgr, opencv::imgproc::COLOR_GRAY2BGR).unwrap();
    for _ in 0..5 {
        w.write(&bgr).unwrap();
    }
    w.release().unwrap();
    let mut p = params.clone();
    p.camera.source = format!("file:{}", path.display());
    let mut src = dynland::vision::source::open(&p.camera, Arc::new(|| 0.0)).unwrap();
    let mut f = Frame::new(640, 480);
    let mut pipeline = VisionPipeline::new(&p).unwrap();
    let mut last_t = -1.0;
    for k in 0..5 {
        src.next_frame(&mut f).unwrap();
        assert_eq!(f.frame_id, k);
        assert!(f.t_exposure_s > last_t, "exposure times increase");
        last_t = f.t_exposure_s;
        let (tags, _) = pipeline.detect_tags(&f).unwrap();
        assert_eq!(tags.len(), 2, "frame {k}: both tags through MJPG");
    }
    assert!(matches!(
        src.next_frame(&mut f),
        Err(SourceError::Ended { frames: 5, .. })
    ));
    let _ = std::fs::remove_file(&path);
}

// ---- Region-of-interest (crop) detection ----

/// Tag ids with their corners, sorted by id.
type Observed = Vec<(u32, [[f64; 2]; 4])>;

/// A 200 x 400 px crop whose left edge runs through the centre of tag 0 (the big one) of `full`.
fn crop_through_big_tag(full: &Observed) -> PixelRect {
    let big = full.iter().find(|t| t.0 == 0).unwrap().1;
    let (u_mid, v_mid) = (
        big.iter().map(|p| p[0]).sum::<f64>() / 4.0,
        big.iter().map(|p| p[1]).sum::<f64>() / 4.0,
    );
    PixelRect::covering(u_mid, v_mid - 200.0, u_mid + 200.0, v_mid + 200.0, 640, 480).unwrap()
}

/// A 240 x 240 px crop on the 24 px tile grid whose left or top edge passes 1 to `edge_px`
/// - 2 px outside a tag of `full` (the tag inside): detected, but too near the inner edge.
fn crop_grazing_a_tag(full: &Observed, edge_px: f64) -> PixelRect {
    for (_, c) in full {
        for axis in 0..2 {
            let lo = c.iter().map(|p| p[axis]).fold(f64::INFINITY, f64::min);
            let edge = ((lo - 1.0) / 24.0).floor() * 24.0;
            if edge > 0.0 && lo - edge <= edge_px - 2.0 {
                let other = c.iter().map(|p| p[1 - axis]).fold(f64::INFINITY, f64::min);
                let o0 = (((other - 100.0) / 24.0).floor() * 24.0).max(0.0);
                let (x0, y0) = if axis == 0 { (edge, o0) } else { (o0, edge) };
                return PixelRect::covering(x0, y0, x0 + 239.0, y0 + 239.0, 640, 480).unwrap();
            }
        }
    }
    panic!("no tag edge near the tile grid in this view: pick another distance");
}

/// One rendered view `dist_m` behind the plate (sensor noise 2 grey levels), a detector, and
/// the tags it finds in the full frame.
fn view_behind(params: &Params, dist_m: f64) -> (RenderedFrame, TagDetector, Observed) {
    let frames = render_shots(params, &shots(&[("b", Shot::behind(dist_m))]), 2.0, None).unwrap();
    let f = frames[0].clone();
    let mut det = TagDetector::new(&params.camera, &params.vision).unwrap();
    let full = observations(det.detect(&f.frame).unwrap().0);
    (f, det, full)
}

fn observations(tags: &[dynland::vision::TagObservation]) -> Vec<(u32, [[f64; 2]; 4])> {
    let mut v: Vec<_> = tags.iter().map(|t| (t.id, t.corners_px)).collect();
    v.sort_by_key(|(id, _)| *id);
    v
}

fn max_corner_diff_px(a: &[(u32, [[f64; 2]; 4])], b: &[(u32, [[f64; 2]; 4])]) -> f64 {
    assert_eq!(
        a.iter().map(|t| t.0).collect::<Vec<_>>(),
        b.iter().map(|t| t.0).collect::<Vec<_>>(),
        "same tags"
    );
    a.iter()
        .zip(b)
        .flat_map(|((_, ca), (_, cb))| ca.iter().zip(cb))
        .map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1]))
        .fold(0.0, f64::max)
}

/// The box of the tags' corners grown by `margin_px` on each side.
fn rect_around(tags: &[(u32, [[f64; 2]; 4])], margin_px: f64) -> PixelRect {
    let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for (_, c) in tags {
        for p in c {
            (u0, v0, u1, v1) = (u0.min(p[0]), v0.min(p[1]), u1.max(p[0]), v1.max(p[1]));
        }
    }
    PixelRect::covering(
        u0 - margin_px,
        v0 - margin_px,
        u1 + margin_px,
        v1 + margin_px,
        640,
        480,
    )
    .unwrap()
}

/// `f` moved right by `dx` and down by `dy` px (grey 128 in the uncovered band).
fn translated(f: &Frame, dx: usize, dy: usize) -> Frame {
    let w = f.width_px as usize;
    let mut g = f.clone();
    for (y, row) in g.pixels.chunks_exact_mut(w).enumerate() {
        for (x, p) in row.iter_mut().enumerate() {
            *p = if x >= dx && y >= dy {
                f.pixels[(y - dy) * w + x - dx]
            } else {
                128
            };
        }
    }
    g
}

fn shifted_by(tags: &[(u32, [[f64; 2]; 4])], dx: f64, dy: f64) -> Vec<(u32, [[f64; 2]; 4])> {
    tags.iter()
        .map(|(id, c)| (*id, c.map(|[u, v]| [u + dx, v + dy])))
        .collect()
}

#[test]
fn given_rendered_frames_when_searched_in_a_crop_then_corners_equal_the_full_frame_ones() {
    // libapriltag 3.3 is not exactly translation invariant (its quad fit rounds absolute
    // coordinates to 32-bit floats): the same frame moved by (48, 24) px gives corners up to
    // ~0.15 px apart. So: (1) the same pixels at two crop origins give corners exactly the
    // origin difference apart, and a crop at the image origin exactly the full-frame corners
    // (the shift back and the crop itself add nothing); (2) a crop anywhere agrees with the
    // full frame within that translation effect.
    let params = params();
    let frames = render_shots(&params, &bench::standard_shots(), 2.0, None).unwrap();
    let mut det = TagDetector::new(&params.camera, &params.vision).unwrap();
    let (dx, dy) = (48u32, 24u32);
    let (mut exact, mut anywhere, mut translation): (f64, f64, f64) = (0.0, 0.0, 0.0);
    let mut compared = 0;
    for f in &frames {
        let (tags, full_counts) = det.detect(&f.frame).unwrap();
        let full = observations(tags);
        if full.is_empty() {
            continue;
        }
        // (2) A crop 40 px around the tags.
        let rect = rect_around(&full, 40.0);
        let (tags, counts) = det.detect_in(&f.frame, Some(rect)).unwrap();
        let crop = observations(tags);
        let searched = counts
            .roi
            .expect("a crop smaller than the image is searched");
        assert!(
            searched.x0 % 24 == 0 && searched.y0 % 24 == 0,
            "{}: crop {searched:?} on the tile grid",
            f.label
        );
        assert!(
            !counts.full_frame && !counts.roi_cut,
            "{}: the crop found the bundle, no full-frame search ({counts:?})",
            f.label
        );
        assert_eq!(
            counts.fallback, full_counts.fallback,
            "{}: same decimation",
            f.label
        );
        let d_any = max_corner_diff_px(&crop, &full);
        // The full frame itself, moved: libapriltag's own position dependence.
        let g = translated(&f.frame, dx as usize, dy as usize);
        let full_g = observations(det.detect(&g).unwrap().0);
        let d_tr = max_corner_diff_px(&shifted_by(&full, f64::from(dx), f64::from(dy)), &full_g);
        // (1) The same crop pixels at the origin moved by (dx, dy), when inside the image.
        let mut d_exact = None;
        if searched.x0 + searched.width + dx <= 640 && searched.y0 + searched.height + dy <= 480 {
            let moved = PixelRect {
                x0: searched.x0 + dx,
                y0: searched.y0 + dy,
                ..searched
            };
            let (tags, counts_g) = det.detect_in(&g, Some(moved)).unwrap();
            assert_eq!(counts_g.roi, Some(moved), "{}", f.label);
            assert!(!counts_g.full_frame, "{}", f.label);
            let crop_g = observations(tags);
            d_exact = Some(max_corner_diff_px(
                &shifted_by(&crop, f64::from(dx), f64::from(dy)),
                &crop_g,
            ));
        }
        // (1) A crop from the image origin to 40 px past the tags.
        let to_origin = PixelRect {
            x0: 0,
            y0: 0,
            width: rect.x0 + rect.width,
            height: rect.y0 + rect.height,
        };
        let (tags, counts_o) = det.detect_in(&f.frame, Some(to_origin)).unwrap();
        assert!(!counts_o.full_frame, "{}", f.label);
        let d_origin = max_corner_diff_px(&observations(tags), &full);
        eprintln!(
            "{}: crop {}x{} at ({}, {}), {} tags; corner difference to the full frame \
             {d_any:.1e} px (full frame moved: {d_tr:.1e} px), same pixels at another origin \
             {:.1e} px, crop at the origin {d_origin:.1e} px",
            f.label,
            searched.width,
            searched.height,
            searched.x0,
            searched.y0,
            crop.len(),
            d_exact.unwrap_or(f64::NAN),
        );
        exact = exact.max(d_exact.unwrap_or(0.0)).max(d_origin);
        anywhere = anywhere.max(d_any);
        translation = translation.max(d_tr);
        compared += 1;
    }
    assert_eq!(compared, frames.len(), "every frame of the set has tags");
    assert!(
        exact <= 1e-6,
        "crop corners shifted back differ by {exact} px"
    );
    assert!(
        anywhere <= 0.25 && anywhere <= 2.0 * translation.max(0.05),
        "crop and full-frame corners differ by {anywhere} px (full frame moved: {translation} px)"
    );
}

#[test]
fn given_a_crop_without_the_tags_or_cutting_one_when_detected_then_the_full_frame_finds_them_in_the_same_call(
) {
    let params = params();
    let (f, mut det, full) = view_behind(&params, 1.5);
    assert_eq!(full.len(), 2);

    // A crop in the top-left corner, away from the tags.
    let away = PixelRect {
        x0: 0,
        y0: 0,
        width: 96,
        height: 96,
    };
    let (tags, counts) = det.detect_in(&f.frame, Some(away)).unwrap();
    assert_eq!(observations(tags), full);
    assert!(counts.roi.is_some() && counts.full_frame, "{counts:?}");

    // A crop through the middle of the big tag: the tags are found in the same call, in a crop
    // grown around the one found cut (the small tag, below the big one) or the full frame.
    let through = crop_through_big_tag(&full);
    let (tags, counts) = det.detect_in(&f.frame, Some(through)).unwrap();
    assert!(max_corner_diff_px(&observations(tags), &full) <= 0.25);
    assert!(counts.full_frame || counts.roi_grown, "{counts:?}");

    // A crop whose edge passes a few px outside a tag (on the tile grid): the tag is found but
    // may be cut; the crop grown around it (not the full frame) is searched, in the same call,
    // and finds the tags where the full frame does (within libapriltag's translation effect,
    // see the test above).
    let through = crop_grazing_a_tag(&full, det.crop_edge_px());
    let (tags, counts) = det.detect_in(&f.frame, Some(through)).unwrap();
    let grown = observations(tags);
    let d = max_corner_diff_px(&grown, &full);
    eprintln!("cut crop {through:?} grown to {:?}: {d:.1e} px", counts.roi);
    assert!(d <= 0.25, "grown-crop corners {d} px from the full frame's");
    assert!(
        counts.roi_grown && !counts.full_frame && !counts.roi_cut,
        "{counts:?}"
    );
    let g = counts.roi.unwrap();
    assert!(
        g.x0 <= through.x0 && g.area() > through.area() && g.area() <= 640 * 480 / 2,
        "grown {g:?} from {through:?}"
    );
    // Grown past half the image, the crop gives way to the full frame.
    let (f1, mut det1, full1) = view_behind(&params, 0.7);
    if let Some(big) = full1.iter().find(|t| t.0 == 0) {
        let u = big.1.iter().map(|p| p[0]).sum::<f64>() / 4.0;
        let cut = PixelRect::covering(u, 0.0, u + 400.0, 479.0, 640, 480).unwrap();
        let (tags, counts) = det1.detect_in(&f1.frame, Some(cut)).unwrap();
        eprintln!("close: {counts:?}");
        assert_eq!(observations(tags), full1);
        assert!(counts.full_frame && !counts.roi_grown, "{counts:?}");
    }

    // Through the pipeline: a measured frame, then the next one with the vehicle turned away
    // by 12 degrees: the tags are outside the predicted crop and found in the same call.
    let seq = render_shots(
        &params,
        &shots(&[
            ("before", Shot::behind(1.5)),
            (
                "turned",
                Shot {
                    yaw_offset_rad: 12f64.to_radians(),
                    ..Shot::behind(1.5)
                },
            ),
        ]),
        2.0,
        None,
    )
    .unwrap();
    let mut p = VisionPipeline::new(&params).unwrap();
    let out = run(&mut p, &params, &seq[0]);
    assert_eq!(out.status.outcome, VisionOutcome::Measured);
    assert!(out.status.counts.full_frame && out.status.counts.roi.is_none());
    let predicted = p
        .roi_for(seq[1].frame.frame_id)
        .expect("a crop after a measurement");
    let out = run(&mut p, &params, &seq[1]);
    eprintln!("crop {predicted:?}, counts {:?}", out.status.counts);
    assert_eq!(out.status.outcome, VisionOutcome::Measured);
    let in_full: Vec<u32> = observations(det.detect(&seq[1].frame).unwrap().0)
        .iter()
        .map(|t| t.0)
        .collect();
    assert!(!in_full.is_empty());
    assert_eq!(out.status.tag_ids, in_full, "the full-frame search's tags");
    assert!(
        out.status.counts.roi.is_some() && out.status.counts.full_frame,
        "{:?}",
        out.status.counts
    );

    // A jump sideways and tilted: the crop still holds the small tag but the big one moved out
    // of it; the small tag's shift from its predicted place puts the big one outside the crop,
    // so the full frame is searched and the big tag is used.
    let seq = render_shots(
        &params,
        &shots(&[("before", Shot::behind(1.5)), ("jump", side_tilted_1_5_m())]),
        2.0,
        None,
    )
    .unwrap();
    let mut p = VisionPipeline::new(&params).unwrap();
    assert_eq!(
        run(&mut p, &params, &seq[0]).status.outcome,
        VisionOutcome::Measured
    );
    let predicted = p.roi_for(1).unwrap();
    let (in_crop, _) = det.detect_in(&seq[1].frame, Some(predicted)).unwrap();
    let in_crop: Vec<u32> = in_crop.iter().map(|t| t.id).collect();
    let out = run(&mut p, &params, &seq[1]);
    eprintln!(
        "crop {predicted:?} alone finds {in_crop:?}; counts {:?}",
        out.status.counts
    );
    assert_eq!(in_crop, vec![1], "the crop alone finds the small tag only");
    assert!(out.status.counts.roi_moved, "{:?}", out.status.counts);
    // Searched again where the big tag moved to (a grown crop), or in the full frame.
    let again = out.status.counts.roi.expect("the crop searched");
    assert!(
        out.status.counts.full_frame || again.area() > predicted.area(),
        "{:?}",
        out.status.counts
    );
    let in_full: Vec<u32> = observations(det.detect(&seq[1].frame).unwrap().0)
        .iter()
        .map(|t| t.0)
        .collect();
    assert!(in_full.contains(&0));
    assert!(
        out.status.tag_ids.contains(&0),
        "the big tag, missed by the crop, is used: {:?}",
        out.status.tag_ids
    );
}

#[test]
fn given_a_gate_crop_when_detected_then_only_the_crop_is_searched_unless_a_tag_is_cut() {
    let params = params();
    let (f, mut det, full) = view_behind(&params, 1.5);
    assert_eq!(full.len(), 2);
    let (u0, v0, u1, v1) = full.iter().flat_map(|t| t.1.iter()).fold(
        (
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ),
        |(a, b, c, d), p| (a.min(p[0]), b.min(p[1]), c.max(p[0]), d.max(p[1])),
    );
    // A crop around both tags: both found there, no full frame.
    let around = PixelRect::covering(u0 - 40.0, v0 - 40.0, u1 + 40.0, v1 + 40.0, 640, 480).unwrap();
    let (tags, counts) = det.detect_in_only(&f.frame, around).unwrap();
    assert_eq!(observations(tags).len(), 2);
    assert!(counts.gate_crop && !counts.full_frame, "{counts:?}");
    // A crop away from the tags: the miss is final (the gate says the bundle is not elsewhere).
    let away = PixelRect {
        x0: 0,
        y0: 0,
        width: 96,
        height: 96,
    };
    let (tags, counts) = det.detect_in_only(&f.frame, away).unwrap();
    assert!(tags.is_empty());
    assert!(counts.gate_crop && !counts.full_frame, "{counts:?}");
    // A crop through the middle of the big tag: it may be cut, the crop grown around it is
    // searched (the gate's: both tags are in it).
    let through = crop_through_big_tag(&full);
    let (tags, counts) = det.detect_in_only(&f.frame, through).unwrap();
    assert!(max_corner_diff_px(&observations(tags), &full) <= 0.25);
    assert!(
        counts.gate_crop && counts.roi_grown && !counts.full_frame,
        "{counts:?}"
    );
}

#[test]
fn given_empty_outside_or_whole_image_rois_when_detected_then_full_frame_without_panic() {
    let params = params();
    let (f, mut det, full) = view_behind(&params, 2.0);
    assert!(!full.is_empty());
    let rect = |x0, y0, width, height| PixelRect {
        x0,
        y0,
        width,
        height,
    };
    for r in [
        rect(100, 100, 0, 50),
        rect(100, 100, 50, 0),
        rect(640, 0, 10, 10),
        rect(0, 480, 10, 10),
        rect(u32::MAX, u32::MAX, u32::MAX, u32::MAX),
        rect(0, 0, u32::MAX, u32::MAX),
        rect(0, 0, 640, 480),
    ] {
        let (tags, counts) = det.detect_in(&f.frame, Some(r)).unwrap();
        assert_eq!(observations(tags), full, "{r:?}");
        assert!(
            counts.full_frame && counts.roi.is_none(),
            "{r:?}: {counts:?}"
        );
    }
    // A 1 px crop at the far corner: searched (rounded up to a small crop), then the full frame.
    let (tags, counts) = det.detect_in(&f.frame, Some(rect(639, 479, 1, 1))).unwrap();
    assert_eq!(observations(tags), full);
    assert!(counts.full_frame && counts.roi.is_some(), "{counts:?}");
    // Boxes that cover nothing, or are not finite, give no crop.
    assert_eq!(PixelRect::covering(10.0, 10.0, 5.0, 20.0, 640, 480), None);
    assert_eq!(PixelRect::covering(-50.0, 0.0, -1.0, 20.0, 640, 480), None);
    assert_eq!(PixelRect::covering(700.0, 0.0, 800.0, 20.0, 640, 480), None);
    assert_eq!(
        PixelRect::covering(f64::NAN, 0.0, 10.0, 20.0, 640, 480),
        None
    );
    assert_eq!(
        PixelRect::covering(0.0, 0.0, f64::INFINITY, 20.0, 640, 480),
        None
    );
    assert_eq!(
        PixelRect::covering(-10.0, -10.0, 1e9, 1e9, 640, 480),
        Some(rect(0, 0, 640, 480))
    );
    // A wrong-size frame is still an error, crop or not.
    let small = Frame::new(320, 240);
    assert!(det.detect_in(&small, Some(rect(0, 0, 64, 64))).is_err());
}

/// A frame that counts what the detector asks for: crops, and the whole frame.
struct Counting<'a> {
    frame: &'a Frame,
    crops: usize,
    whole: usize,
}

impl<'a> Counting<'a> {
    fn new(frame: &'a Frame) -> Self {
        Self {
            frame,
            crops: 0,
            whole: 0,
        }
    }
}

impl FramePixels for Counting<'_> {
    fn frame_id(&self) -> u64 {
        self.frame.frame_id
    }

    fn t_exposure_s(&self) -> f64 {
        self.frame.t_exposure_s
    }

    fn frame_with(&mut self, rect: Option<PixelRect>) -> Result<&Frame, VisionError> {
        match rect {
            Some(_) => self.crops += 1,
            None => self.whole += 1,
        }
        Ok(self.frame)
    }
}

/// Given the node's demand (Full until End, Crops in End, Off after), when frames are
/// processed, then Off reads no pixel, Crops without a track reads none either, Crops with a
/// track measures in the crop and, when the crop is empty, never reads the full frame, which
/// Full then does.
#[test]
fn given_a_demand_when_frames_are_processed_then_end_searches_crops_only_and_off_nothing() {
    let params = params();
    let frames = render_shots(&params, &shots(&[("b", Shot::behind(1.5))]), 2.0, None).unwrap();
    let mut tags = frames[0].clone();
    let h = bench::history_at(&params, &tags.vehicle);
    let now = tags.frame.t_exposure_s + 0.03;
    let mut blank = tags.frame.clone();
    blank.pixels.fill(128);

    let mut p = VisionPipeline::new(&params).unwrap();
    assert_eq!(
        p.demand(),
        VisionDemand::Full,
        "the default searches everything"
    );
    for (demand, why) in [
        (VisionDemand::Off, "off"),
        (VisionDemand::Crops, "crops without a track"),
    ] {
        p.set_demand(demand);
        let mut src = Counting::new(&tags.frame);
        let out = p.detect_pixels(now, &mut src, &h);
        assert_eq!(out.status.outcome, VisionOutcome::NotNeeded, "{why}");
        assert!(out.measurement.is_none(), "{why}");
        assert_eq!((src.crops, src.whole), (0, 0), "{why}: no pixel read");
    }

    p.set_demand(VisionDemand::Full);
    tags.frame.frame_id = 10;
    let out = p.detect_pixels(now, &mut Counting::new(&tags.frame), &h);
    assert_eq!(out.status.outcome, VisionOutcome::Measured);

    p.set_demand(VisionDemand::Crops);
    tags.frame.frame_id = 11;
    let mut src = Counting::new(&tags.frame);
    let out = p.detect_pixels(now, &mut src, &h);
    assert_eq!(
        out.status.outcome,
        VisionOutcome::Measured,
        "in the track's crop"
    );
    assert!(
        src.crops >= 1 && src.whole == 0,
        "{} crops, {} whole",
        src.crops,
        src.whole
    );

    blank.frame_id = 12;
    let mut src = Counting::new(&blank);
    let out = p.detect_pixels(now, &mut src, &h);
    assert_eq!(out.status.outcome, VisionOutcome::NoBundle);
    assert!(!out.status.counts.full_frame && src.crops >= 1 && src.whole == 0);

    p.set_demand(VisionDemand::Full);
    blank.frame_id = 13;
    let mut src = Counting::new(&blank);
    let out = p.detect_pixels(now, &mut src, &h);
    assert_eq!(out.status.outcome, VisionOutcome::NoBundle);
    assert!(
        out.status.counts.full_frame && src.whole >= 1,
        "full: the whole frame"
    );
}

#[test]
fn given_a_measurement_when_frames_follow_then_crops_only_while_recent_and_enabled() {
    let params = params();
    let frames = render_shots(&params, &shots(&[("b", Shot::behind(1.5))]), 2.0, None).unwrap();
    let mut f = frames[0].clone();
    f.frame.frame_id = 10;
    let mut p = VisionPipeline::new(&params).unwrap();
    assert_eq!(p.roi_for(10), None, "no measurement yet");
    assert_eq!(
        run(&mut p, &params, &f).status.outcome,
        VisionOutcome::Measured
    );
    let age = params.vision.roi_max_age_frames as u64;
    let near = p.roi_for(11).expect("crop on the next frame");
    let old = p.roi_for(10 + age).expect("crop up to the max age");
    assert!(old.area() > near.area(), "the margin grows with the age");
    assert_eq!(p.roi_for(11 + age), None, "too old: full frame");
    assert_eq!(p.roi_for(9), None, "frame id went back: full frame");
    f.frame.frame_id = 11;
    let out = run(&mut p, &params, &f);
    assert!(out.status.counts.roi.is_some() && !out.status.counts.full_frame);
    assert_eq!(out.status.tag_ids.len(), 2);
    p.reset_tracking();
    assert_eq!(p.roi_for(12), None);

    let mut off = params.clone();
    off.vision.roi_enable = false;
    let mut p = VisionPipeline::new(&off).unwrap();
    for id in 0..3 {
        f.frame.frame_id = id;
        let out = run(&mut p, &off, &f);
        assert_eq!(out.status.outcome, VisionOutcome::Measured);
        assert!(out.status.counts.roi.is_none() && out.status.counts.full_frame);
    }
}

#[test]
fn given_a_flight_like_approach_when_processed_with_crops_then_every_frame_measured_in_full_is_measured(
) {
    let params = params();
    let (frames, history) = bench::approach_set(&params).unwrap();
    let c = bench::compare_roi_on_sequence(&params, &frames, &history).unwrap();
    let n_roi = c.measured_roi.iter().filter(|&&m| m).count();
    let n_full = c.measured_full.iter().filter(|&&m| m).count();
    eprintln!(
        "{} frames: measured {n_roi} with crops, {n_full} in full; crop alone on {}, \
         full-frame fallback on {}, other tags used on {}; max position error {:.1} mm with \
         crops, {:.1} mm in full",
        frames.len(),
        c.crop_only_frames,
        c.fallback_frames,
        c.tag_sets_differ,
        c.max_pos_err_roi_m * 1e3,
        c.max_pos_err_full_m * 1e3
    );
    for (k, (roi, full)) in c.measured_roi.iter().zip(&c.measured_full).enumerate() {
        assert!(
            *roi || !*full,
            "frame {k}: measured in full, lost with crops"
        );
    }
    assert!(n_roi >= n_full && n_full >= frames.len() * 9 / 10);
    assert!(
        c.crop_only_frames >= frames.len() * 9 / 10,
        "the crop alone serves most frames"
    );
    assert!(c.max_pos_err_roi_m <= c.max_pos_err_full_m + 0.005);
}

#[test]
fn given_the_bench_search_views_then_no_bundle_tag_is_seen_and_both_decimations_are_searched() {
    let params = params();
    let frames = render_shots(&params, &bench::no_bundle_shots(), 2.0, None).unwrap();
    let mut p = VisionPipeline::new(&params).unwrap();
    for f in &frames {
        assert!(f.ids_in_view.is_empty(), "{}: {:?}", f.label, f.ids_in_view);
        let out = run(&mut p, &params, f);
        assert_eq!(out.status.outcome, VisionOutcome::NoBundle, "{}", f.label);
        let c = out.status.counts;
        assert!(
            c.full_frame && c.fallback && c.roi.is_none(),
            "{}: {c:?}",
            f.label
        );
    }
}

/// Head-on views (camera level, at the big tag's height, as the truck's) from 2.5 to 5 m,
/// straight behind and 0.3 m to the side: the frames where both planar solutions can be level
/// and face the camera.
fn head_on_views(params: &Params) -> Vec<RenderedFrame> {
    let mut list = Vec::new();
    for d in [2.5, 3.0, 3.5, 4.0, 4.5, 5.0] {
        for lat in [0.0, 0.3] {
            list.push((
                format!("{d} m, {lat} m aside"),
                Shot {
                    lateral_m: lat,
                    ..Shot::behind(d)
                },
            ));
        }
    }
    render_shots(params, &list, 2.0, None).unwrap()
}

#[test]
fn given_head_on_views_when_both_planar_solutions_pass_then_merged_measurements_cover_the_truth() {
    // Given the frames that the reject policy drops as ambiguous
    let mut merge = params();
    merge.camera.mount_pitch_down_rad = 0.0;
    let mut reject = merge.clone();
    reject.vision.ambiguity_merge = false;
    let frames = head_on_views(&reject);
    let mut p = VisionPipeline::new(&reject).unwrap();
    let ambiguous: Vec<&RenderedFrame> = frames
        .iter()
        .filter(|f| {
            let st = run(&mut p, &reject, f).status;
            eprintln!(
                "{}: {:?} rms {:.3} alt {:.3} tilt {:.1}",
                f.label,
                st.outcome,
                st.reproj_rms_px,
                st.alt_reproj_rms_px,
                st.tilt_rad.to_degrees()
            );
            st.outcome == VisionOutcome::RejectedAmbiguous
        })
        .collect();
    assert!(
        ambiguous.len() >= 3,
        "the views must exercise the ambiguity: {} of {} rejected",
        ambiguous.len(),
        frames.len()
    );
    // When the merge policy processes them
    assert!(merge.vision.ambiguity_merge, "the default merges");
    let mut p = VisionPipeline::new(&merge).unwrap();
    for f in ambiguous {
        let out = run(&mut p, &merge, f);
        // Then each is measured, flagged, and its error lies within 3 sigma of its covariance
        // (the spread of the two solutions is in it; 3 sigma: a Gaussian bound, not a fit)
        assert_eq!(out.status.outcome, VisionOutcome::Measured, "{}", f.label);
        assert!(out.status.ambiguity_merged, "{}", f.label);
        let m = out.measurement.unwrap();
        let d = m.p_ne_m - f.platform_p_ned_m.xy();
        let nis = (d.transpose() * m.cov_p_m2.try_inverse().unwrap() * d)[(0, 0)];
        let dh = dynland::estimation::wrap_pi(m.heading_rad.unwrap() - f.platform_heading_rad);
        eprintln!(
            "{}: position error {:.3} m (sigma {:.3}), heading error {:.2} deg (sigma {:.2})",
            f.label,
            d.norm(),
            m.cov_p_m2.trace().sqrt(),
            dh.to_degrees(),
            m.var_heading_rad2.sqrt().to_degrees()
        );
        assert!(nis < 9.0, "{}: position NIS {nis}", f.label);
        assert!(
            dh.abs() < 3.0 * m.var_heading_rad2.sqrt(),
            "{}: heading error {} deg",
            f.label,
            dh.to_degrees()
        );
    }
}
