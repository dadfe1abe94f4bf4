//! The in-process campaign runner: determinism, and a short campaign's summary.
// Test helpers outside #[test] functions panic on purpose too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use dynland::params::ControllerVariant;
use dynland::vision::VisionPipeline;
use dynland_tools::campaign::result::{RunOutcome, RunResult};
use dynland_tools::campaign::runner::run_one;
use dynland_tools::campaign::{load_options, parse_seed_range, read_runs, run_seeds, stats};
use std::path::Path;

/// Tests run from the workspace root (the params and scenario paths are relative to it; every
/// test sets the same directory).
fn at_root() {
    std::env::set_current_dir(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(".."))
        .expect("cd to the workspace root");
}

/// Options for a short moving-platform flight (time limit cut so that the debug build stays
/// quick; the first detection is at about 7 s).
fn short_options(limit_s: f64) -> dynland_tools::campaign::runner::RunOptions {
    let mut o = load_options(
        Path::new("params/default.toml"),
        "moving",
        Some(ControllerVariant::Turbulent),
    )
    .expect("options");
    o.scenario.limits.time_limit_s = limit_s;
    o
}

fn without_wall(mut r: RunResult) -> RunResult {
    r.wall_s = 0.0;
    r
}

/// Given the bundled scenarios, when each is loaded with the params file that the campaign and
/// the demo pick for it, then both load and agree on what the app is told of the simulated world:
/// the camera (`load_options` checks it) and the blower field (frame and table); and every
/// bundled params file validates.
#[test]
fn bundled_scenarios_and_their_params_agree() {
    at_root();
    for name in ["static", "moving", "truck", "badgps", "fast"] {
        let file = dynland_tools::demo::default_params_for(name);
        let o = load_options(&file, name, None).unwrap_or_else(|e| panic!("{name}: {e}"));
        let (sim, app) = (&o.scenario.wind.blower, &o.params.wind);
        assert_eq!(
            format!("{:?}", sim.frame),
            format!("{:?}", app.frame),
            "{name}"
        );
        assert_eq!(sim.distance_m, app.distance_m, "{name}");
        assert_eq!(sim.mean_mps, app.mean_mps, "{name}");
        assert_eq!(sim.sigma_mps, app.sigma_mps, "{name}");
        assert_eq!(sim.half_width_m, app.half_width_m, "{name}");
    }
    let mut n = 0;
    for entry in std::fs::read_dir("params").expect("params/") {
        let path = entry.expect("entry").path();
        if path.extension().is_some_and(|e| e == "toml") {
            dynland::params::Params::load(&path)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            n += 1;
        }
    }
    assert!(n >= 3, "{n} params files");
}

/// Given the moving scenario's autopilot clock (slower than the node's local clock by a seeded
/// factor in [0.8, 1.0], with an offset), when a short flight runs, then the result records a
/// rate below 1, the node flies on its estimate of the autopilot's time (TimeBase::Estimated),
/// and that estimate is within 50 ms of the truth at every control tick after 2 s; the node's
/// setpoints carry that time (their count over 9 simulated seconds is the control rate in local
/// seconds, i.e. more than 50 Hz x 9 s when the clock is slow).
#[test]
fn the_node_flies_on_its_estimate_of_the_slow_autopilot_clock() {
    at_root();
    let opts = short_options(9.0);
    let mut pipe = VisionPipeline::new(&opts.params).expect("pipeline");
    let r = run_one(&opts, 0, &mut pipe).expect("run");
    let rate = r.clock_rate.expect("a clock rate");
    assert!((0.8..0.999).contains(&rate), "rate {rate}");
    let err = r.clock_error_max_ms.expect("a clock error");
    assert!(err < 50.0, "clock error {err} ms");
    let hz = opts.params.control.rate_hz;
    let expected = hz * r.sim_time_s / rate;
    assert!(
        (r.setpoints as f64) > 0.9 * expected && (r.setpoints as f64) < 1.1 * expected,
        "{} setpoints, {expected:.0} expected",
        r.setpoints
    );
}

#[test]
fn same_seed_gives_the_same_run_twice() {
    at_root();
    let opts = short_options(9.0);
    let mut pipe = VisionPipeline::new(&opts.params).expect("pipeline");
    let a = run_one(&opts, 3, &mut pipe).expect("run a");
    // A fresh pipeline for the second run: nothing may leak between runs.
    let mut pipe2 = VisionPipeline::new(&opts.params).expect("pipeline");
    let b = run_one(&opts, 3, &mut pipe2).expect("run b");
    assert!(a.setpoints > 500, "the app flew: {a:?}");
    assert!(a.frames > 200, "frames rendered: {a:?}");
    assert!(a.gps_fixes > 5, "GPS through GLOBAL_POSITION_INT: {a:?}");
    assert!(
        a.first_detection_s.is_some() && a.detections > 0,
        "the tag was detected: {a:?}"
    );
    assert_eq!(a.setpoint_hash, b.setpoint_hash);
    assert_eq!(without_wall(a.clone()), without_wall(b));
    // Another seed flies differently (noise is seeded).
    let c = run_one(&opts, 4, &mut pipe).expect("run c");
    assert_ne!(a.setpoint_hash, c.setpoint_hash);
}

#[test]
fn view_gate_skips_frames_without_changing_the_flight() {
    at_root();
    // Given the moving scenario flown with the view gate on (whole frames), and with it off
    let opts = short_options(9.0);
    let mut whole = opts.clone();
    whole.params.vision.gate_crop = false;
    let mut pipe = VisionPipeline::new(&whole.params).expect("pipeline");
    let gated = run_one(&whole, 5, &mut pipe).expect("gated run");
    let mut off = opts.clone();
    off.params.vision.gate_enable = false;
    let mut pipe_off = VisionPipeline::new(&off.params).expect("pipeline");
    let full = run_one(&off, 5, &mut pipe_off).expect("ungated run");
    // Then the gate skipped frames (the vehicle starts ahead of the plate)...
    assert!(
        gated.frames_out_of_view > 20,
        "frames skipped: {}",
        gated.frames_out_of_view
    );
    assert_eq!(full.frames_out_of_view, 0);
    // ...none of them with a bundle tag in view (truth), and the flight is the same setpoint
    // for setpoint: every skipped frame would have given no measurement.
    assert!(
        !gated.visible_frame_outcomes.contains_key("out_of_view"),
        "{:?}",
        gated.visible_frame_outcomes
    );
    assert_eq!(gated.detections, full.detections);
    assert_eq!(gated.setpoint_hash, full.setpoint_hash);

    // Given the gate's crops too (the default): libapriltag's corners in a crop differ from the
    // full frame's by up to ~0.25 px, so the flight is not bit-identical, but
    let mut pipe_crop = VisionPipeline::new(&opts.params).expect("pipeline");
    let cropped = run_one(&opts, 5, &mut pipe_crop).expect("cropped run");
    // then no visible frame is skipped and the first detection is the same frame
    assert!(
        !cropped.visible_frame_outcomes.contains_key("out_of_view"),
        "{:?}",
        cropped.visible_frame_outcomes
    );
    assert_eq!(cropped.first_detection_s, full.first_detection_s);
    assert!(cropped.detections + 3 >= full.detections, "{cropped:?}");
}

#[test]
fn rendering_on_demand_flies_the_same_flight() {
    at_root();
    // Given the moving scenario flown with only the pixels the detector reads rendered (the
    // default), and with every searched frame rendered whole
    let opts = short_options(9.0);
    assert!(opts.render_on_demand);
    let mut pipe = VisionPipeline::new(&opts.params).expect("pipeline");
    let lazy = run_one(&opts, 6, &mut pipe).expect("on-demand run");
    let mut whole = opts.clone();
    whole.render_on_demand = false;
    let mut pipe_whole = VisionPipeline::new(&whole.params).expect("pipeline");
    let full = run_one(&whole, 6, &mut pipe_whole).expect("whole-frame run");
    // Then the detector saw the same pixels: the same detections and setpoints.
    assert!(full.detections > 10, "{full:?}");
    assert_eq!(lazy.detections, full.detections);
    assert_eq!(lazy.visible_frame_outcomes, full.visible_frame_outcomes);
    assert_eq!(lazy.setpoint_hash, full.setpoint_hash);
}

#[test]
fn short_campaign_summary_is_consistent() {
    at_root();
    let opts = short_options(5.0);
    let bar = indicatif::ProgressBar::hidden();
    let seen = std::sync::atomic::AtomicU64::new(0);
    let runs = run_seeds(
        &opts,
        parse_seed_range("10..12").expect("range"),
        &bar,
        &|_| {
            seen.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        },
    );
    assert_eq!(seen.load(std::sync::atomic::Ordering::SeqCst), 2);
    assert_eq!(
        runs.iter().map(|r| r.seed).collect::<Vec<_>>(),
        vec![10, 11]
    );
    for r in &runs {
        assert_ne!(r.outcome, RunOutcome::Error, "{r:?}");
        // 5 s is before any landing: the world times out.
        assert_eq!(r.outcome, RunOutcome::Timeout, "{r:?}");
        assert!(r.sim_time_s >= 5.0 && r.sim_time_s < 12.0, "{r:?}");
    }
    let s = stats::summarize(&runs);
    assert_eq!(s.runs, 2);
    assert_eq!(s.landed, 0);
    assert_eq!(s.success_rate, 0.0);
    assert!(s.success_ci95_low == 0.0 && s.success_ci95_high > 0.5);
    assert_eq!(s.outcomes, vec![("timeout".to_string(), 2)]);
    assert_eq!(s.landing_time_p50_s, None);
    let sim: f64 = runs.iter().map(|r| r.sim_time_s).sum();
    assert!((s.sim_time_s - sim).abs() < 1e-9);
    assert!(s.realtime_factor > 0.0 && s.wall_s > 0.0);
    // The summary JSON has the documented keys.
    let v = serde_json::to_value(&s).expect("json");
    for k in [
        "runs",
        "success_rate",
        "landing_time_p50_s",
        "landing_time_p95_s",
        "touchdown_error_p95_m",
        "realtime_factor",
    ] {
        assert!(v.get(k).is_some(), "missing {k}");
    }
    // JSON lines round-trip through merge's reader.
    let dir = std::env::temp_dir().join(format!("dynland-campaign-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let f = dir.join("runs.jsonl");
    let text: String = runs
        .iter()
        .map(|r| serde_json::to_string(r).expect("line") + "\n")
        .collect();
    std::fs::write(&f, text).expect("write");
    let back = read_runs(&[f.clone(), f]).expect("read");
    assert_eq!(back.len(), 4);
    assert_eq!(stats::summarize(&back).runs, 4);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn seed_ranges_parse() {
    at_root();
    assert_eq!(parse_seed_range("3..7").expect("ok"), 3..7);
    assert!(parse_seed_range("7..3").is_err());
    assert!(parse_seed_range("7").is_err());
}

/// Given the autopilot's vertical estimate off by 0.5 m (the baro offset at boot, either sign),
/// when the moving scenario flies, then the app learns the deck's height in the autopilot's frame
/// from the tag poses (its error is the autopilot's vertical error at that time, within 7 cm:
/// the offset plus the drift since boot, as the tag poses measure it; on cc3d47b seeds 0..6
/// were off by +2.3, +5.7, -0.7, -1.5, +1.0 and -2.8 cm, the PnP height's own error at 0.3-2 m
/// and the filter's lag behind the drift), and
/// the height above the deck it flies on in Landing near the deck matches the truth to within
/// 6 cm in 95 % of the ticks: the offset does not move the touchdown.
#[test]
fn a_half_metre_baro_offset_does_not_move_the_touchdown() {
    at_root();
    let mut opts = short_options(25.0);
    let telemetry = opts
        .scenario
        .telemetry
        .as_mut()
        .expect("the moving scenario has EKF-like telemetry");
    telemetry.baro_offset_min_m = 0.5;
    telemetry.baro_offset_max_m = 0.5;
    // The offset alone: the smooth vertical error (PX4 SIH's EKF2 height, 0.1 m a second) moves
    // the frame within the camera's blind second by the deck, which the deck-contact window
    // and the campaign's figures answer for, not this test.
    telemetry.vert_rate_sigma_mps = 0.0;
    // Nor the attitude bias (up to 2 deg, as PX4 SIH's): it tilts every tag pose's height by
    // range x bias, 7 cm at 2 m, an error of its own.
    telemetry.att_bias_max_deg = 0.0;
    opts.trace = true;
    let mut pipe = VisionPipeline::new(&opts.params).expect("pipeline");
    let (mut signs, mut ends) = ([0usize; 2], 0);
    for seed in 0..6 {
        let r = run_one(&opts, seed, &mut pipe).expect("run");
        let near: Vec<_> = r
            .trace
            .iter()
            .filter(|t| t.state == 2 && t.app_p_ned_m[2].is_finite())
            .filter(|t| -t.p_ned_m[2] - t.true_deck_height_m < 0.3)
            .collect();
        assert!(!near.is_empty(), "seed {seed}: no Landing near the deck");
        let last = near[near.len() - 1];
        // The autopilot's vertical error then (the boot offset plus its drift since, NED z:
        // positive = reports the vehicle lower), and the app's deck height error.
        let frame_m = last.app_p_ned_m[2] - last.p_ned_m[2];
        let offset = last.app_deck_height_m - last.true_deck_height_m;
        assert!(
            frame_m.abs() > 0.3,
            "seed {seed}: the autopilot's vertical error is only {frame_m:+.3} m"
        );
        assert!(
            (offset + frame_m).abs() < 0.07,
            "seed {seed}: the app's deck is {offset:+.3} m from the true one, the autopilot's \
             frame {frame_m:+.3} m"
        );
        signs[usize::from(offset > 0.0)] += 1;
        let bad = near
            .iter()
            .filter(|t| {
                let app_h = -t.app_p_ned_m[2] - t.app_deck_height_m;
                let true_h = -t.p_ned_m[2] - t.true_deck_height_m;
                (app_h - true_h).abs() > 0.06
            })
            .count();
        assert!(
            bad * 20 <= near.len(),
            "seed {seed}: {bad} of {} ticks off by more than 6 cm",
            near.len()
        );
        ends += usize::from(r.end_true_offset_plat_m.is_some());
    }
    assert!(signs[0] > 0 && signs[1] > 0, "both signs flown: {signs:?}");
    assert!(ends > 0, "no run reached End");
}
