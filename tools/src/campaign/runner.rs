//! The in-process lockstep shell: one simulated flight, the simulator's [`WorldStepper`] and the
//! app's [`CompanionNode`] stepped together on one simulated clock.
//!
//! It is the networked pair (`dynland-sitl` + `dynland fly`) with the transport and the clock
//! swapped: every message is encoded to MAVLink 2 bytes and parsed back through in-memory
//! datagram queues, and the clock is simulated: the world time is the autopilot's boot time, and
//! the node runs on a local ("wall") clock that runs faster than it by a seeded factor, with a
//! seeded offset ([`LocalClock`], the scenario's `[autopilot]` clock keys), so it estimates the
//! autopilot's time base from the message stamps ([`TimeBase::Estimated`]) exactly as
//! `dynland fly` does against PX4 SITL's slow lockstep clock. Its control ticks are at its rate
//! in local seconds; the figures (times after the first detection, ...) are in sim seconds.
//! The world stepper is the simulator binary's; the companion node is the
//! flight binary's; this file only moves bytes and frames between them and records the truth
//! next to the app's view. The camera: at each frame the stepper says is due, the vision
//! pipeline runs `vision_latency_s` later (the detector's run time) with the poses the app knows
//! then, on pixels rendered on demand ([`super::pixels::OnDemand`]).

use super::pixels::OnDemand;
use super::result::{
    PlatformTrace, ReplanTrace, RunOutcome, RunResult, SetpointHash, TraceRow, VisionTraceRow,
};
use dynland::control::blsc::BlscOutput;
use dynland::estimation::wrap_pi;
use dynland::fsm::FlightState;
use dynland::lander::LanderError;
use dynland::node::link::{parse_datagram, LinkCounters, MavEncoder};
use dynland::node::mission::{MissionEnd, MissionPhase};
use dynland::node::{CompanionNode, NodeOutput, TimeBase};
use dynland::params::{ControllerVariant, Params};
use dynland::planning::Objective;
use dynland::vision::{Frame, VisionDemand, VisionError, VisionPipeline};
use dynland_sitl::camera::{CameraConfig, CameraError, Renderer};
use dynland_sitl::clock::LocalClock;
use dynland_sitl::link::{encode_v2, parse_datagram as sim_parse};
use dynland_sitl::px4::RoverConfig;
use dynland_sitl::{
    FrameDue, Outcome, Scenario, SitlError, StepOutput, StepperConfig, StepperError, World,
    WorldStepper,
};
use mavlink::dialects::common::MavMessage;
use nalgebra::Vector3;
use std::collections::VecDeque;
use std::time::Instant;

/// Period of the shell loop (autopilot tick, message exchange), s: the networked simulator's
/// default `--tick-hz 500`.
pub const SHELL_DT_S: f64 = 0.002;

/// Options of one in-process flight.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Validated app params.
    pub params: Params,
    /// The scenario.
    pub scenario: Scenario,
    /// Controller variant.
    pub variant: ControllerVariant,
    /// Camera model of the renderer (must match `params.camera`).
    pub camera: CameraConfig,
    /// Time from exposure to the measurement reaching the core (detector run time), s.
    pub vision_latency_s: f64,
    /// Simulated time the run continues after the world's outcome, for the app to disarm, s.
    pub linger_s: f64,
    /// Record a [`TraceRow`] at every control tick of the flying phase (diagnostics).
    pub trace: bool,
    /// What the emulated PX4 answers for MPC_THR_HOVER (`None`: the simulated vehicle's true
    /// hover thrust, as a PX4 whose estimate converged and was saved).
    pub px4_hover_param: Option<f64>,
    /// Render only the pixels the detector reads (its crop; the rest of the frame only when it
    /// searches the whole of it): the same pixels there, the same flight, less rendering.
    /// `false` renders every searched frame whole (the parity test's reference).
    pub render_on_demand: bool,
}

impl RunOptions {
    /// Options with the scenario's camera (the renderer's default without a `[camera]`), 20 ms
    /// vision latency, 1 s linger.
    pub fn new(params: Params, scenario: Scenario, variant: ControllerVariant) -> Self {
        Self {
            camera: scenario.camera.clone().unwrap_or_default(),
            params,
            scenario,
            variant,
            vision_latency_s: 0.02,
            linger_s: 1.0,
            trace: false,
            px4_hover_param: None,
            render_on_demand: true,
        }
    }

    /// Fingerprint of everything here that shapes a flight, the seed aside: FNV-1a (64 bit, hex)
    /// of the resolved params, scenario, controller, camera, vision latency, linger and the
    /// emulated MPC_THR_HOVER. `trace` and `render_on_demand` are left out: they change what is
    /// recorded or rendered, not the flight. Two runs with the same id and seed fly the same.
    pub fn config_id(&self) -> String {
        let text = format!(
            "{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}",
            self.params,
            self.scenario,
            self.variant,
            self.camera,
            self.vision_latency_s,
            self.linger_s,
            self.px4_hover_param
        );
        let mut h = SetpointHash::default();
        h.add(text.as_bytes());
        h.hex()
    }
}

/// Failures that stop a run (configuration; a flight's own failures are outcomes).
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The world stepper could not be built.
    #[error(transparent)]
    Stepper(#[from] StepperError),
    /// The world.
    #[error(transparent)]
    World(#[from] SitlError),
    /// The renderer.
    #[error("camera: {0}")]
    Camera(#[from] CameraError),
    /// The vision pipeline.
    #[error(transparent)]
    Vision(#[from] VisionError),
    /// The companion node.
    #[error(transparent)]
    Node(#[from] LanderError),
    /// A message could not be encoded.
    #[error("encode: {0}")]
    Encode(String),
}

/// A frame taken, waiting for its detection (`vision_latency_s` after the exposure).
struct PendingFrame {
    due: FrameDue,
    detect_at_s: f64,
    /// Platform truth at the exposure (position NE, heading).
    platform_ne_m: nalgebra::Vector2<f64>,
    platform_heading_rad: f64,
    /// Truth range vehicle - P at the exposure, m.
    range_m: f64,
}

/// What the shell keeps of the truth while the run goes on.
#[derive(Default)]
struct Observed {
    detections: u64,
    frames: u64,
    frames_out_of_view: u64,
    tag_visible_frames: u64,
    visible_frame_outcomes: std::collections::BTreeMap<String, u64>,
    /// (exposure time, truth range) of the measurements before the first detection is known.
    measured_ranges: Vec<(f64, f64)>,
    trace: Vec<TraceRow>,
    vision_trace: Vec<VisionTraceRow>,
    hash: SetpointHash,
    setpoints: u64,
    clock_rate: f64,
    clock_error_max_s: Option<f64>,
    /// At End: platform velocity error (N, E), true relative speed, true offset in the platform
    /// frame.
    end_truth: Option<([f64; 2], f64, [f64; 3])>,
    outcome_rel: Option<([f64; 3], [f64; 3])>,
}

/// Moves the node's messages into the app → sim queue, hashing the setpoints on the way.
fn send_all(
    out: &mut NodeOutput,
    enc: &mut MavEncoder,
    counters: &mut LinkCounters,
    obs: &mut Observed,
    q: &mut VecDeque<Vec<u8>>,
) {
    for msg in out.messages.drain(..) {
        if let MavMessage::SET_ATTITUDE_TARGET(s) = &msg {
            obs.hash.add(&s.time_boot_ms.to_le_bytes());
            for v in s.q {
                obs.hash.add(&v.to_le_bytes());
            }
            obs.hash.add(&s.thrust.to_le_bytes());
            obs.setpoints += 1;
        }
        match enc.encode(&msg) {
            Ok(bytes) => {
                counters.sent += 1;
                q.push_back(bytes.to_vec());
            }
            Err(_) => counters.send_errors += 1,
        }
    }
    // Nothing reads the records in process (they are off but for events).
    out.records.clear();
    out.poses.clear();
}

/// Runs one flight with `seed`, using `pipeline` (built for `opts.params`; reused between runs
/// of one worker thread: libapriltag handles are not `Send`).
pub fn run_one(
    opts: &RunOptions,
    seed: u64,
    pipeline: &mut VisionPipeline,
) -> Result<RunResult, RunError> {
    let wall0 = Instant::now();
    let mut sim = WorldStepper::new(
        &opts.scenario,
        seed,
        &StepperConfig {
            px4: dynland_sitl::px4::Px4Config {
                hover_param_norm: opts.px4_hover_param,
                ..Default::default()
            },
            px4_hover_from_world: true,
            rover: RoverConfig {
                system_id: opts.params.app.ground_vehicle_sysid,
                ..RoverConfig::default()
            },
            camera: Some(opts.camera.clone()),
            external_autopilot: false,
        },
    )?;
    let scene = sim
        .scene()
        .cloned()
        .ok_or_else(|| RunError::Encode("the stepper has no camera".into()))?;
    let mut renderer = Renderer::with_seed(&opts.camera, seed)?;
    let mut frame = Frame::new(opts.camera.width_px, opts.camera.height_px);

    let clock = LocalClock::of(&opts.scenario, seed);
    let mut node = CompanionNode::new(&opts.params, opts.variant, TimeBase::Estimated, false)?;
    let mut out = NodeOutput::default();
    let mut enc = MavEncoder::new(opts.params.app.own_sysid);
    let mut counters = LinkCounters::default();
    let mut msgs = Vec::with_capacity(64);
    let mut step = StepOutput::default();
    let mut to_sim: VecDeque<Vec<u8>> = VecDeque::new();
    let mut to_app: VecDeque<Vec<u8>> = VecDeque::new();
    let mut pending: Option<PendingFrame> = None;
    let mut obs = Observed {
        clock_rate: clock.rate,
        ..Observed::default()
    };

    // The node's control rate is in its local seconds.
    let ctrl_dt = 1.0 / opts.params.control.rate_hz;
    let mut next_ctrl_local_s = clock.local_s(0.0);
    let mut ending: Option<f64> = None;
    let hard_limit_s = opts.scenario.limits.time_limit_s + opts.linger_s + 5.0;
    let push = |q: &mut VecDeque<Vec<u8>>, (oh, om): &(mavlink::MavHeader, MavMessage)| {
        encode_v2(*oh, om)
            .map(|b| q.push_back(b))
            .map_err(|e| RunError::Encode(e.to_string()))
    };

    loop {
        // Sim: the app's datagrams, replies back on the same link; one world step.
        while let Some(d) = to_sim.pop_front() {
            for (hd, m) in sim_parse(&d) {
                for reply in sim.handle(&hd, &m) {
                    push(&mut to_app, &reply)?;
                }
            }
        }
        sim.step(SHELL_DT_S, &mut step)?;
        let now = sim.time_s();
        let local = clock.local_s(now);
        for m in step.autopilot.iter().chain(&step.rover) {
            push(&mut to_app, m)?;
        }

        // App: receive.
        while let Some(d) = to_app.pop_front() {
            msgs.clear();
            parse_datagram(&d, &mut msgs, &mut counters);
            for (h, m) in &msgs {
                node.on_message(local, h, m, &mut out);
            }
        }

        // Camera: the pending frame's detection when due (or when the next frame comes).
        let detect_due = pending
            .as_ref()
            .is_some_and(|p| p.detect_at_s <= now + 1e-9);
        if detect_due || (pending.is_some() && step.frame.is_some()) {
            if let Some(p) = pending.take() {
                // The pipeline works in the autopilot time the node estimates (as in `fly`).
                let ap_now = node.autopilot_time_s(local).unwrap_or(now);
                detect(
                    opts,
                    &mut node,
                    pipeline,
                    &mut renderer,
                    &scene,
                    &mut frame,
                    p,
                    ap_now,
                    &mut obs,
                )?;
            }
        }
        if let Some(due) = step.frame.take() {
            obs.frames += 1;
            if due.tag_visible {
                obs.tag_visible_frames += 1;
            }
            let w = sim.world();
            let pp = w.platform_pose();
            pending = Some(PendingFrame {
                // The detector's run time is wall (local) time.
                detect_at_s: now + opts.vision_latency_s * clock.rate,
                platform_ne_m: pp.p_ned_m.xy(),
                platform_heading_rad: pp.heading_rad,
                range_m: (w.quad_state().p_ned_m - pp.p_ned_m).norm(),
                due,
            });
        }

        // App: control tick (and its heartbeat).
        if local + 1e-9 >= next_ctrl_local_s {
            next_ctrl_local_s += ctrl_dt;
            node.tick(local, &mut out);
            if now > 2.0 {
                let e = node
                    .autopilot_time_s(local)
                    .map_or(f64::NAN, |t| (t - now).abs());
                let m = obs.clock_error_max_s.get_or_insert(0.0);
                *m = if e.is_nan() { f64::NAN } else { m.max(e) };
            }
            if opts.trace {
                trace_tick(&node, &out, sim.world(), now, &mut obs);
            }
            send_all(&mut out, &mut enc, &mut counters, &mut obs, &mut to_sim);
        }

        if obs.end_truth.is_none() && matches!(node.phase(), MissionPhase::Ending { .. }) {
            obs.end_truth = Some(end_truth(&node, sim.world()));
        }
        let world = sim.world();
        if world.outcome().is_some() && obs.outcome_rel.is_none() {
            obs.outcome_rel = Some(relative_to_platform(world));
        }
        if world.outcome().is_some() {
            let t_end = *ending.get_or_insert(now + opts.linger_s);
            if now + 1e-9 >= t_end || node.is_done() {
                break;
            }
        } else if (node.is_done() && world.pending_touchdown().is_none()) || now > hard_limit_s {
            // A touchdown is decided by the world after the disarm (its confirmation time).
            break;
        }
    }
    Ok(result(opts, seed, &node, sim.world(), obs, wall0))
}

/// Runs the vision pipeline on a pending frame: rendered only when the view gate searches it
/// (decided from what the app knows now); a skipped frame still advances the renderer's noise.
#[allow(clippy::too_many_arguments)]
fn detect(
    opts: &RunOptions,
    node: &mut CompanionNode,
    pipeline: &mut VisionPipeline,
    renderer: &mut Renderer,
    scene: &dynland_sitl::camera::SceneGeometry,
    frame: &mut Frame,
    p: PendingFrame,
    now: f64,
    obs: &mut Observed,
) -> Result<(), RunError> {
    frame.frame_id = p.due.frame_id;
    frame.t_exposure_s = p.due.t_s;
    let t_exp = p.due.t_s;
    pipeline.set_prior(node.platform_prior_at(now));
    pipeline.set_demand(node.vision_demand());
    let searched = pipeline.demand() != VisionDemand::Off
        && pipeline
            .gate_miss(frame.frame_id, t_exp, node.poses())
            .is_none();
    let out = if searched {
        let stamp = renderer.begin_frame();
        if opts.render_on_demand {
            let mut src = OnDemand::new(renderer, scene, frame, stamp, p.due.body, p.due.platform);
            let out = pipeline.detect_pixels(now, &mut src, node.poses());
            if let Some(e) = src.take_error() {
                return Err(e.into());
            }
            out
        } else {
            renderer.render_window(
                &stamp,
                &p.due.body,
                &p.due.platform,
                scene,
                t_exp,
                None,
                &mut frame.pixels,
            )?;
            pipeline.detect(now, frame, node.poses())
        }
    } else {
        renderer.skip();
        obs.frames_out_of_view += 1;
        pipeline.detect(now, frame, node.poses())
    };
    node.on_vision_frame(&out.status);
    if p.due.tag_visible {
        let st = &out.status;
        let mut key = serde_json::to_value(st.outcome)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_default();
        if st.counts.low_margin > 0 {
            key.push_str("+low_margin");
        }
        if st.counts.at_border > 0 {
            key.push_str("+at_border");
        }
        if st.ambiguity_merged {
            key.push_str("+merged");
        }
        *obs.visible_frame_outcomes.entry(key).or_insert(0) += 1;
    }
    if let (Some(m), true) = (out.measurement.as_ref(), opts.trace) {
        let (sh, ch) = p.platform_heading_rad.sin_cos();
        let d = m.p_ne_m - p.platform_ne_m;
        obs.vision_trace.push(VisionTraceRow {
            t_s: t_exp,
            err_fwd_m: ch * d.x + sh * d.y,
            err_right_m: -sh * d.x + ch * d.y,
            err_heading_rad: m
                .heading_rad
                .map_or(f64::NAN, |h| wrap_pi(h - p.platform_heading_rad)),
            sigma_pos_m: m.cov_p_m2.trace().sqrt(),
            tags: out.status.tag_ids.len(),
        });
    }
    if let Some(m) = out.measurement {
        if node.lander().first_detection_s().is_none() {
            obs.measured_ranges.push((m.t_s, p.range_m));
        }
        obs.detections += 1;
        node.on_vision(m);
    }
    Ok(())
}

/// A trace row of the tick just run: the node's view next to the world's truth.
fn trace_tick(node: &CompanionNode, out: &NodeOutput, world: &World, now: f64, obs: &mut Observed) {
    let ending = matches!(node.phase(), MissionPhase::Ending { .. });
    let (app_p, app_v, app_deck) = out
        .tick
        .map_or(([f64::NAN; 3], [f64::NAN; 3], f64::NAN), |t| {
            (
                t.vehicle_p_ned_m.map_or([f64::NAN; 3], Into::into),
                t.vehicle_v_ned_mps.map_or([f64::NAN; 3], Into::into),
                t.deck_height_m,
            )
        });
    let row = match out.tick {
        Some(t) => Some((
            t.state,
            t.reference_p_ned_m.map_or([f64::NAN; 3], Into::into),
            t.platform.map_or(PlatformTrace::NONE, |e| PlatformTrace {
                n_m: e.state.p_ne_m.x,
                e_m: e.state.p_ne_m.y,
                speed_mps: e.state.speed_mps,
                heading_rad: e.state.heading_rad,
            }),
            u8::try_from(t.vision_fused).unwrap_or(u8::MAX),
            t.replan.map_or(ReplanTrace::NONE, |r| ReplanTrace {
                target_p_ned_m: r.target_p_ned_m.into(),
                lead_time_s: r.lead_time_s,
                steps: r.steps as f64,
                min_time: f64::from(u8::from(r.objective == Some(Objective::MinTime))),
            }),
        )),
        None if ending => Some((
            FlightState::End,
            [f64::NAN; 3],
            PlatformTrace::NONE,
            0,
            ReplanTrace::NONE,
        )),
        None => None,
    };
    let Some((state, reference, est, fused, replan)) = row else {
        return;
    };
    let q = world.quad_state();
    let p = world.platform_pose();
    let ctl = out.tick.and_then(|t| t.control);
    let v3 =
        |f: fn(&BlscOutput) -> Vector3<f64>| ctl.as_ref().map_or([f64::NAN; 3], |c| f(c).into());
    obs.trace.push(TraceRow {
        t_s: now,
        state: state as u8,
        p_ned_m: q.p_ned_m.into(),
        v_ned_mps: q.v_ned_mps.into(),
        ref_p_ned_m: reference,
        est_platform: est,
        true_platform: PlatformTrace {
            n_m: p.p_ned_m.x,
            e_m: p.p_ned_m.y,
            speed_mps: p.v_ned_mps.xy().norm(),
            heading_rad: p.heading_rad,
        },
        vision_fused: fused,
        tilt_deg: (q.q_ned_frd * Vector3::z())
            .angle(&Vector3::z())
            .to_degrees(),
        replan,
        app_p_ned_m: app_p,
        app_v_ned_mps: app_v,
        app_deck_height_m: app_deck,
        true_deck_height_m: -p.p_ned_m.z,
        a_cmd_ned_mps2: v3(|c| c.a_cmd_ned_mps2),
        f_hat_ned_mps2: v3(|c| c.f_hat_ned_mps2),
        s_ned_mps: v3(|c| c.s_ned_mps),
        cmd_tilt_deg: ctl.map_or(f64::NAN, |c| {
            (c.setpoint.q_ned_frd * Vector3::z())
                .angle(&Vector3::z())
                .to_degrees()
        }),
        cmd_thrust_norm: ctl.map_or(f64::NAN, |c| c.setpoint.thrust_norm),
        wind_model_mps: ctl.map_or(f64::NAN, |c| c.wind.v_w_ned_mps.norm()),
    });
}

/// At End: the app's platform velocity error, the true relative speed and offset.
fn end_truth(node: &CompanionNode, world: &World) -> ([f64; 2], f64, [f64; 3]) {
    let q = world.quad_state();
    let p = world.platform_pose();
    let ev = node
        .status()
        .last_platform
        .map(|e| e.state.v_ne_mps())
        .map_or([f64::NAN; 2], |v| {
            [v.x - p.v_ned_mps.x, v.y - p.v_ned_mps.y]
        });
    let d = q.p_ned_m - p.p_ned_m;
    let (sh, ch) = p.heading_rad.sin_cos();
    let off = [ch * d.x + sh * d.y, -sh * d.x + ch * d.y, d.z];
    (ev, (q.v_ned_mps - p.v_ned_mps).norm(), off)
}

/// The run's JSON line from the world's truth and the node's view.
fn result(
    opts: &RunOptions,
    seed: u64,
    node: &CompanionNode,
    world: &World,
    obs: Observed,
    wall0: Instant,
) -> RunResult {
    let st = node.status();
    let first_detection_s = node.lander().first_detection_s();
    let first_detection_range_m = first_detection_s.and_then(|t| {
        obs.measured_ranges
            .iter()
            .find(|(te, _)| (te - t).abs() < 1e-9)
            .map(|(_, r)| *r)
    });
    let (outcome, reason, touchdown) = match world.outcome() {
        Some(Outcome::Landed(t)) => (RunOutcome::Landed, None, Some(t)),
        Some(Outcome::Crashed {
            reason, touchdown, ..
        }) => (RunOutcome::Crashed, Some(format!("{reason:?}")), touchdown),
        Some(Outcome::TimedOut { .. }) => (RunOutcome::Timeout, None, None),
        None => match &st.end {
            Some(MissionEnd::Landed) | None => (RunOutcome::Timeout, None, None),
            Some(MissionEnd::HandedBack { reason }) => {
                (RunOutcome::HandedBack, Some(reason.clone()), None)
            }
            Some(MissionEnd::HandshakeFailed { reason }) => {
                (RunOutcome::HandshakeFailed, Some(reason.clone()), None)
            }
            Some(MissionEnd::TakenOver { reason }) => {
                (RunOutcome::TakenOver, Some(reason.clone()), None)
            }
        },
    };
    let landed = outcome == RunOutcome::Landed;
    let mut r = RunResult::error(
        seed,
        opts.variant.to_string(),
        opts.params.planner.strategy.to_string(),
        String::new(),
    );
    r.scenario = opts.scenario.name.clone();
    r.config_id = opts.config_id();
    r.outcome = outcome;
    r.reason = reason;
    r.first_detection_s = first_detection_s;
    r.first_detection_range_m = first_detection_range_m;
    r.landing_time_s = match (landed, touchdown, first_detection_s) {
        (true, Some(t), Some(d)) => Some(t.t_s - d),
        _ => None,
    };
    r.since_maneuver_start_s = touchdown.and_then(|t| t.since_maneuver_start_s);
    r.touchdown_error_m = touchdown.map(|t| t.p_err_plat_m.norm());
    r.touchdown_rel_speed_mps = touchdown.map(|t| t.v_rel_ned_mps.norm());
    r.touchdown_down_speed_mps = touchdown.map(|t| t.v_rel_down_mps);
    r.touchdown_tilt_deg = touchdown.map(|t| t.tilt_rad.to_degrees());
    r.max_tracking_error_m = st.max_tracking_error_m;
    r.solver_failures = st.replans_failed;
    r.replans = st.replans_accepted;
    r.detections = obs.detections;
    r.frames = obs.frames;
    r.frames_out_of_view = obs.frames_out_of_view;
    r.gps_fixes = st.gps_fixes;
    r.sim_time_s = world.time_s();
    r.wall_s = wall0.elapsed().as_secs_f64();
    r.setpoint_hash = obs.hash.hex();
    r.setpoints = obs.setpoints;
    r.clock_rate = Some(obs.clock_rate);
    r.clock_error_max_ms = obs.clock_error_max_s.map(|e| e * 1e3);
    r.end_platform_velocity_error_mps = obs.end_truth.map(|e| e.0);
    r.end_est_rel_speed_mps = st.est_rel_speed_mps;
    r.wind_scale = st.wind_scale;
    r.end_true_rel_speed_mps = obs.end_truth.map(|e| e.1);
    r.end_true_offset_plat_m = obs.end_truth.map(|e| e.2);
    r.tag_visible_frames = obs.tag_visible_frames;
    r.visible_frame_outcomes = obs.visible_frame_outcomes;
    r.outcome_offset_plat_m = obs.outcome_rel.map(|x| x.0);
    r.outcome_rel_v_plat_mps = obs.outcome_rel.map(|x| x.1);
    r.transitions = st.transitions.clone();
    r.trace = obs.trace;
    r.vision_trace = obs.vision_trace;
    r
}

/// The vehicle's position relative to P and its velocity relative to the platform, both in the
/// platform frame (x forward, y right, z down), from the world's truth.
fn relative_to_platform(world: &World) -> ([f64; 3], [f64; 3]) {
    let q = world.quad_state();
    let p = world.platform_pose();
    let (sh, ch) = p.heading_rad.sin_cos();
    let rot = |d: Vector3<f64>| [ch * d.x + sh * d.y, -sh * d.x + ch * d.y, d.z];
    (rot(q.p_ned_m - p.p_ned_m), rot(q.v_ned_mps - p.v_ned_mps))
}
