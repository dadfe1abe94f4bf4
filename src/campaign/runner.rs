//! The in-process lockstep runner: one simulated flight, the simulator library and the app's
//! flight core stepped together on one simulated clock.
//!
//! Sim side (as `sitl/src/main.rs`): [`World`] (physics substepped at the scenario's
//! `sim.max_substep_s`, 1 kHz), [`Px4Emulator`] (commands, modes, failsafes, telemetry at the
//! rates it schedules), [`RoverEmulator`] (the ground vehicle's HEARTBEAT and
//! GLOBAL_POSITION_INT from the world's GPS fixes, through the geodetic origin) and the camera
//! [`Renderer`] at its frame rate. App side (as `src/app/fly.rs`): every message is encoded to
//! MAVLink 2 bytes and parsed back; the vehicle state comes from LOCAL_POSITION_NED +
//! ATTITUDE_QUATERNION, the local origin from HOME_POSITION, the platform GPS from
//! GLOBAL_POSITION_INT through [`LocalFrame`]; rendered frames go through [`VisionPipeline`] with
//! a [`PoseHistory`] fed from the parsed telemetry; [`Lander`] ticks at `control.rate_hz`; the
//! autopilot's messages are read by [`crate::app::autopilot::AutopilotState`] and the mission
//! (handshake, End, hand-back) runs in [`Mission`], the same blocks as the networked shell.
//! End: thrust 0, disarm once landed; HandBack: AUTO.LOITER / AUTO.LAND.
//!
//! Only the transport (in-memory datagram queues instead of UDP/TCP) and the clock (simulated
//! instead of the wall clock; the autopilot time base is the world time, as `time_boot_ms`)
//! differ from the networked pair. The detector's processing time is modelled by delivering
//! each measurement `vision_latency_s` after its exposure.

use crate::app::autopilot::{origin_requests, AutopilotEvent, AutopilotState};
use crate::app::link::{self, classify, LinkCounters, Sender};
use crate::app::mission::{
    command_message, level_attitude_at_yaw, settle_attitude, Mission, MissionEnd, MissionPhase,
    MissionSetpoint,
};
use crate::estimation::PlatformMeasurement;
use crate::fsm::FlightState;
use crate::geo::{Geodetic, LocalFrame};
use crate::lander::{Lander, LanderCommand, LanderError, LanderInput};
use crate::params::{ControllerVariant, Params};
use crate::vision::{
    Frame, FramePixels, PixelRect, PlatformPrior, PoseHistory, VisionError, VisionPipeline,
};
use dynland_sitl::camera::{
    BodyState, CameraConfig, CameraError, FrameStamp, PixelWindow, PlatformPose as CamPlatformPose,
    Renderer, SceneGeometry,
};
use dynland_sitl::link::{encode_v2, parse_datagram};
use dynland_sitl::px4::{
    GlobalPosition, Px4Config, Px4ConfigError, Px4Emulator, RoverConfig, RoverEmulator, RoverFix,
    VehicleTruth,
};
use dynland_sitl::view::{camera_poses, scene_of};
use dynland_sitl::{AttitudeSetpoint, ContactState, Outcome, Scenario, SitlError, World};
use mavlink::dialects::common::MavMessage;
use mavlink::MavHeader;
use nalgebra::{UnitQuaternion, Vector2, Vector3};
use serde::{Deserialize, Serialize};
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
    /// Render only the pixels the detector reads (its crop; the rest of the frame only when it
    /// searches the whole of it): the same pixels there, the same flight, less rendering.
    /// `false` renders every searched frame whole (the parity test's reference).
    pub render_on_demand: bool,
}

/// One control tick of a traced run: the app's view next to the simulator's truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TraceRow {
    /// World / autopilot time, s.
    pub t_s: f64,
    /// FSM state (as a number: 0 Stand By, 1 Search, 2 Landing, 3 End, 4 Failsafe).
    pub state: u8,
    /// Vehicle position (truth), NED, m.
    pub p_ned_m: [f64; 3],
    /// Vehicle velocity (truth), NED, m/s.
    pub v_ned_mps: [f64; 3],
    /// Reference position tracked this tick, NED, m (NaN when none).
    pub ref_p_ned_m: [f64; 3],
    /// Platform estimate: P north, east (m), speed (m/s), heading (rad); NaN when none.
    pub est_platform: [f64; 4],
    /// Platform truth: P north, east (m), speed (m/s), heading (rad).
    pub true_platform: [f64; 4],
    /// Vision measurements fused this tick.
    pub vision_fused: u8,
    /// Vehicle tilt (truth), deg.
    pub tilt_deg: f64,
    /// Replan of this tick: target position NED (m), lead time (s), steps, objective
    /// (0 minimum jerk, 1 minimum time); NaN when no replan was accepted.
    pub replan: [f64; 6],
}

impl TraceRow {
    /// CSV header matching [`TraceRow::csv`].
    pub const CSV_HEADER: &'static str = "t_s,state,n_m,e_m,d_m,vn_mps,ve_mps,vd_mps,ref_n_m,ref_e_m,ref_d_m,est_n_m,est_e_m,est_speed_mps,est_heading_rad,true_n_m,true_e_m,true_speed_mps,true_heading_rad,vision_fused,tilt_deg,tgt_n_m,tgt_e_m,tgt_d_m,lead_s,steps,min_time";

    /// One CSV line (no newline).
    pub fn csv(&self) -> String {
        let mut v: Vec<String> = vec![format!("{:.3}", self.t_s), self.state.to_string()];
        for x in self
            .p_ned_m
            .iter()
            .chain(&self.v_ned_mps)
            .chain(&self.ref_p_ned_m)
            .chain(&self.est_platform)
            .chain(&self.true_platform)
        {
            v.push(format!("{x:.4}"));
        }
        v.push(self.vision_fused.to_string());
        v.push(format!("{:.2}", self.tilt_deg));
        for x in self.replan {
            v.push(format!("{x:.4}"));
        }
        v.join(",")
    }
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
            render_on_demand: true,
        }
    }
}

/// The result of one run (one JSON line of a campaign).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    /// Simulator seed.
    pub seed: u64,
    /// `landed`, `crashed`, `timeout` (world truth) or `handed_back` / `handshake_failed`
    /// (the app gave up before the world decided).
    pub outcome: String,
    /// Crash reason or hand-back reason.
    pub reason: Option<String>,
    /// Controller variant.
    pub controller: String,
    /// Landing strategy (`direct`, `hover-then-descend`).
    #[serde(default)]
    pub planner: String,
    /// Exposure time of the first accepted tag detection (world / autopilot time), s.
    pub first_detection_s: Option<f64>,
    /// Distance from the vehicle to P (base of the plate) at the first detection's exposure
    /// (truth; diagnostics: the landing clock starts there), m.
    #[serde(default)]
    pub first_detection_range_m: Option<f64>,
    /// Touchdown (world truth) minus the first detection, s; landed runs only.
    pub landing_time_s: Option<f64>,
    /// Touchdown time since the ground vehicle's maneuver began, s.
    pub since_maneuver_start_s: Option<f64>,
    /// Distance of the centre of mass from the deck centre at touchdown, m.
    pub touchdown_error_m: Option<f64>,
    /// Relative speed to the deck at touchdown, m/s.
    pub touchdown_rel_speed_mps: Option<f64>,
    /// Downward relative speed at touchdown, m/s.
    #[serde(default)]
    pub touchdown_down_speed_mps: Option<f64>,
    /// Tilt at touchdown, deg.
    #[serde(default)]
    pub touchdown_tilt_deg: Option<f64>,
    /// Largest distance between the vehicle (telemetry) and the tracked reference, m.
    pub max_tracking_error_m: f64,
    /// Replans the planner failed.
    pub solver_failures: u64,
    /// Replans accepted.
    pub replans: u64,
    /// Vision measurements delivered to the core.
    pub detections: u64,
    /// Camera frames taken (one per frame period; processed or skipped by the view gate).
    pub frames: u64,
    /// Frames the view gate skipped (`vision.gate_*`): not rendered in process (the networked
    /// simulator renders them and the app drops them unsearched).
    #[serde(default)]
    pub frames_out_of_view: u64,
    /// Ground-vehicle GPS fixes delivered to the core.
    pub gps_fixes: u64,
    /// Simulated time at the end of the run, s.
    pub sim_time_s: f64,
    /// Wall-clock time of the run, s (not deterministic).
    pub wall_s: f64,
    /// FNV-1a hash of every setpoint sent (time, quaternion, thrust): the determinism check.
    pub setpoint_hash: String,
    /// Setpoints sent.
    pub setpoints: u64,
    /// At End: the app's platform velocity estimate minus the truth (north, east), m/s.
    #[serde(default)]
    pub end_platform_velocity_error_mps: Option<[f64; 2]>,
    /// At End: the app's estimate of the relative speed to the platform, m/s.
    #[serde(default)]
    pub end_est_rel_speed_mps: Option<f64>,
    /// At End: the true relative speed (vehicle minus deck velocity), m/s.
    #[serde(default)]
    pub end_true_rel_speed_mps: Option<f64>,
    /// At End: the vehicle's position relative to P (base of the plate) in the platform frame
    /// (x forward, y right, z down), truth, m.
    #[serde(default)]
    pub end_true_offset_plat_m: Option<[f64; 3]>,
    /// Frames in which a bundle tag was fully inside the image (simulator truth, diagnostics).
    #[serde(default)]
    pub tag_visible_frames: u64,
    /// What became of the frames in which a bundle tag was fully visible: vision outcome (and
    /// `low_margin` / `at_border` when detections were dropped) -> frames (diagnostics).
    #[serde(default)]
    pub visible_frame_outcomes: std::collections::BTreeMap<String, u64>,
    /// When the world decided the outcome: the vehicle's position relative to P in the platform
    /// frame (x forward, y right, z down) and its velocity relative to the platform in the same
    /// axes (truth, diagnostics), m and m/s.
    #[serde(default)]
    pub outcome_offset_plat_m: Option<[f64; 3]>,
    /// See `outcome_offset_plat_m`, m/s.
    #[serde(default)]
    pub outcome_rel_v_plat_mps: Option<[f64; 3]>,
    /// FSM transitions (`t: from -> to: reason`).
    #[serde(default)]
    pub transitions: Vec<String>,
    /// Per-tick trace when [`RunOptions::trace`] is set (not in the JSON line).
    #[serde(skip)]
    pub trace: Vec<TraceRow>,
    /// Traced runs: every vision measurement against the truth at its exposure time:
    /// `[t_s, error along the platform heading (m), error to its right (m), heading error (rad),
    /// claimed 1-sigma position (m), tags used]` (not in the JSON line).
    #[serde(skip)]
    pub vision_trace: Vec<[f64; 6]>,
}

/// Failures that stop a run (configuration; a flight's own failures are outcomes).
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The world.
    #[error(transparent)]
    World(#[from] SitlError),
    /// The autopilot emulator's config.
    #[error(transparent)]
    Px4(#[from] Px4ConfigError),
    /// The renderer.
    #[error("camera: {0}")]
    Camera(#[from] CameraError),
    /// The vision pipeline.
    #[error(transparent)]
    Vision(#[from] VisionError),
    /// The flight core.
    #[error(transparent)]
    Lander(#[from] LanderError),
    /// A message could not be encoded.
    #[error("encode: {0}")]
    Encode(String),
}

/// A begun frame rendered as the detector reads it ([`FramePixels`]): the crop it asks for,
/// then the whole frame if it asks for that.
struct OnDemand<'a> {
    renderer: &'a mut Renderer,
    scene: &'a SceneGeometry,
    frame: &'a mut Frame,
    stamp: FrameStamp,
    body: BodyState,
    plat: CamPlatformPose,
    /// The window rendered so far.
    rendered: Option<PixelWindow>,
    /// The renderer's error, returned by the run after the detector gave up on the frame.
    error: Option<CameraError>,
}

impl FramePixels for OnDemand<'_> {
    fn frame_id(&self) -> u64 {
        self.frame.frame_id
    }

    fn t_exposure_s(&self) -> f64 {
        self.frame.t_exposure_s
    }

    fn frame_with(&mut self, rect: Option<PixelRect>) -> Result<&Frame, VisionError> {
        let r = rect.unwrap_or(PixelRect {
            x0: 0,
            y0: 0,
            width: self.frame.width_px,
            height: self.frame.height_px,
        });
        let want = PixelWindow {
            x0: r.x0 as usize,
            x1: (r.x0 + r.width) as usize,
            y0: r.y0 as usize,
            y1: (r.y0 + r.height) as usize,
        };
        if !self.rendered.is_some_and(|done| done.contains(&want)) {
            let t_s = self.frame.t_exposure_s;
            match self.renderer.render_window(
                &self.stamp,
                &self.body,
                &self.plat,
                self.scene,
                t_s,
                Some(want),
                &mut self.frame.pixels,
            ) {
                Ok((_, done)) => self.rendered = Some(done),
                Err(e) => {
                    let reason = format!("rendering frame {}: {e}", self.frame.frame_id);
                    self.error = Some(e);
                    return Err(VisionError::Detector { reason });
                }
            }
        }
        Ok(self.frame)
    }
}

/// FNV-1a, 64 bit.
#[derive(Debug, Clone, Copy)]
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    fn add(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.0 ^= u64::from(*b);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
}

fn truth_of(world: &World, origin: &dynland_sitl::GeodeticOrigin) -> VehicleTruth {
    let s = world.quad_state();
    let g = origin.ned_to_geodetic(&s.p_ned_m);
    VehicleTruth {
        p_ned_m: s.p_ned_m,
        v_ned_mps: s.v_ned_mps,
        q_ned_frd: s.q_ned_frd,
        omega_frd_radps: s.omega_frd_radps,
        in_contact: s.contact != ContactState::Airborne,
        global: Some(GlobalPosition {
            lat_deg: g.lat_rad.to_degrees(),
            lon_deg: g.lon_rad.to_degrees(),
            alt_m: g.alt_m,
        }),
    }
}

fn wrap_time_ms(t_s: f64) -> u32 {
    (t_s.max(0.0) * 1000.0) as u64 as u32
}

pub use crate::app::link::gps_measurement;

/// The app side: the same state and conversions as the networked shell.
struct App {
    params: Params,
    lander: Lander,
    mission: Mission,
    seq: u8,
    buf: Vec<u8>,
    counters: LinkCounters,
    /// The autopilot from its messages (as `fly.rs`).
    ap: AutopilotState,
    pending: Vec<PlatformMeasurement>,
    poses: PoseHistory,
    end_reason: Option<(String, Option<String>)>,
    hash: Fnv,
    setpoints: u64,
    max_tracking_error_m: f64,
    solver_failures: u64,
    replans: u64,
    gps_fixes: u64,
    transitions: Vec<String>,
    /// Platform velocity estimate (north, east) of the latest tick.
    est_platform_v: Option<Vector2<f64>>,
    end_est_rel_speed_mps: Option<f64>,
    /// The last flying tick: FSM state, reference, platform estimate, vision fused.
    last_tick: Option<LastTick>,
    /// The last attitude commanded in flight (the settle attitude after End leans from it).
    last_attitude_cmd: Option<UnitQuaternion<f64>>,
}

/// [`App::last_tick`]: FSM state, reference, platform estimate, vision fused, accepted replan.
type LastTick = (FlightState, [f64; 3], [f64; 4], u8, [f64; 6]);

impl App {
    fn new(params: &Params, variant: ControllerVariant) -> Result<Self, RunError> {
        let frame = (params.app.origin_lat_lon_alt.len() == 3).then(|| {
            LocalFrame::new(Geodetic {
                lat_deg: params.app.origin_lat_lon_alt[0],
                lon_deg: params.app.origin_lat_lon_alt[1],
                alt_m: params.app.origin_lat_lon_alt[2],
            })
        });
        Ok(Self {
            lander: Lander::with_variant(params, variant)?,
            mission: Mission::new(params),
            seq: 0,
            buf: Vec::with_capacity(300),
            counters: LinkCounters::default(),
            ap: AutopilotState::new(frame),
            pending: Vec::with_capacity(64),
            poses: PoseHistory::new(params.vision.pose_history_len, params.vision.max_pose_gap_s),
            end_reason: None,
            hash: Fnv::new(),
            setpoints: 0,
            max_tracking_error_m: 0.0,
            solver_failures: 0,
            replans: 0,
            gps_fixes: 0,
            transitions: vec![],
            est_platform_v: None,
            end_est_rel_speed_mps: None,
            last_tick: None,
            last_attitude_cmd: None,
            params: params.clone(),
        })
    }

    /// Encodes one message into the app → sim queue (one datagram per message).
    fn send(&mut self, out: &mut VecDeque<Vec<u8>>, msg: &MavMessage) {
        self.seq = self.seq.wrapping_add(1);
        if link::encode(&mut self.buf, self.params.app.own_sysid, self.seq, msg).is_err() {
            self.counters.send_errors += 1;
            return;
        }
        self.counters.sent += 1;
        out.push_back(self.buf.clone());
    }

    fn receive(&mut self, now: f64, datagram: &[u8]) {
        let mut msgs = Vec::new();
        link::parse_datagram(datagram, &mut msgs, &mut self.counters);
        for (h, m) in msgs {
            match classify(
                &h,
                self.params.app.autopilot_sysid,
                self.params.app.ground_vehicle_sysid,
            ) {
                Sender::Foreign => self.counters.foreign += 1,
                Sender::Autopilot => self.handle_autopilot(now, m),
                Sender::GroundVehicle => {
                    if let (MavMessage::GLOBAL_POSITION_INT(g), Some(frame)) = (&m, self.ap.frame) {
                        self.gps_fixes += 1;
                        self.pending
                            .push(gps_measurement(g, &frame, now, &self.params));
                    }
                }
            }
        }
    }

    fn handle_autopilot(&mut self, now: f64, msg: MavMessage) {
        let Some(ev) = self.ap.on_message(now, &msg) else {
            return;
        };
        if let AutopilotEvent::LocalPosition {
            pose: Some(pose), ..
        }
        | AutopilotEvent::Attitude {
            pose: Some(pose), ..
        } = ev
        {
            self.poses.push(pose);
        }
        if let Some(end) = self.mission.on_autopilot_event(now, &ev, &self.ap) {
            self.finish(end);
        }
    }

    fn idle_setpoint(&self, now: f64) -> MavMessage {
        self.attitude_setpoint(now, &level_attitude_at_yaw(&self.ap.vehicle.q_ned_frd), 0.0)
    }

    /// After End: the settle attitude (see [`settle_attitude`]) on the given thrust.
    fn settle_setpoint(&self, now: f64, thrust_norm: f64) -> MavMessage {
        let q = settle_attitude(
            &self.ap.vehicle.q_ned_frd,
            self.last_attitude_cmd.as_ref(),
            self.params.app.end_settle_max_tilt_rad,
        );
        self.attitude_setpoint(now, &q, thrust_norm)
    }

    fn attitude_setpoint(&self, now: f64, q: &UnitQuaternion<f64>, thrust_norm: f64) -> MavMessage {
        link::attitude_target(
            wrap_time_ms(now),
            self.params.app.autopilot_sysid,
            [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
            thrust_norm as f32,
        )
    }

    fn send_setpoint(&mut self, out: &mut VecDeque<Vec<u8>>, now: f64, msg: &MavMessage) {
        if let MavMessage::SET_ATTITUDE_TARGET(s) = msg {
            self.hash.add(&s.time_boot_ms.to_le_bytes());
            for v in s.q {
                self.hash.add(&v.to_le_bytes());
            }
            self.hash.add(&s.thrust.to_le_bytes());
            self.setpoints += 1;
        }
        let _ = now;
        self.send(out, msg);
    }

    fn finish(&mut self, end: MissionEnd) {
        self.end_reason = Some((end.kind().to_string(), end.reason().map(str::to_string)));
    }

    /// One control tick at `now` (the fly shell's `tick`).
    fn tick(&mut self, now: f64, out: &mut VecDeque<Vec<u8>>) {
        let ap = self.params.app.autopilot_sysid;
        let ready = self.ap.last_heartbeat_s.is_some();
        if self.ap.origin_request_due(now, ready) {
            for m in origin_requests(ap) {
                self.send(out, &m);
            }
        }
        if self.mission.phase() == MissionPhase::Handshake {
            // As fly.rs: the platform estimate follows the GPS before the flight.
            self.lander.observe_gps(now, &mut self.pending);
        }
        let step = self.mission.update(now, now, &self.ap, true);
        match step.setpoint {
            MissionSetpoint::None => {}
            MissionSetpoint::Idle => {
                let sp = self.idle_setpoint(now);
                self.send_setpoint(out, now, &sp);
            }
            MissionSetpoint::Level { thrust_norm } => {
                let sp = self.settle_setpoint(now, thrust_norm);
                self.send_setpoint(out, now, &sp);
            }
            MissionSetpoint::Fly => self.fly_tick(now, out),
        }
        if let Some(cmd) = step.command {
            let msg = command_message(ap, cmd);
            self.send(out, &msg);
        }
        if step.flight_started {
            self.pending.retain(|m| now - m.t_s < 1.0);
        }
        if let Some(end) = step.end {
            self.finish(end);
        }
    }

    fn fly_tick(&mut self, now: f64, out: &mut VecDeque<Vec<u8>>) {
        let vehicle = self.ap.vehicle.state();
        let measurements = std::mem::take(&mut self.pending);
        let o = self.lander.update(
            now,
            &LanderInput {
                vehicle,
                measurements: &measurements,
                autopilot_landed: self.ap.landed_on_ground,
            },
        );
        let vision_fused = self
            .lander
            .last_outcomes()
            .iter()
            .filter(|(m, u)| {
                m.source == crate::estimation::MeasurementSource::Vision
                    && matches!(
                        u,
                        crate::estimation::UpdateOutcome::Accepted { .. }
                            | crate::estimation::UpdateOutcome::Initialized
                            | crate::estimation::UpdateOutcome::Reinitialized { .. }
                    )
            })
            .count();
        self.last_tick = Some((
            o.state,
            o.reference
                .map_or([f64::NAN; 3], |r| [r.p_ned_m.x, r.p_ned_m.y, r.p_ned_m.z]),
            o.platform.map_or([f64::NAN; 4], |e| {
                [
                    e.state.p_ne_m.x,
                    e.state.p_ne_m.y,
                    e.state.speed_mps,
                    e.state.heading_rad,
                ]
            }),
            u8::try_from(vision_fused).unwrap_or(u8::MAX),
            match o.replan {
                Some(r) if r.accepted => {
                    let st = self.lander.planner_status();
                    [
                        r.target.p_ned_m.x,
                        r.target.p_ned_m.y,
                        r.target.p_ned_m.z,
                        st.lead_time_s,
                        st.steps as f64,
                        f64::from(u8::from(matches!(
                            st.objective,
                            Some(crate::planning::Objective::MinTime)
                        ))),
                    ]
                }
                _ => [f64::NAN; 6],
            },
        ));
        self.pending = measurements;
        self.pending.clear();
        if let Some(pf) = o.platform {
            self.est_platform_v = Some(pf.state.v_ne_mps());
        }
        if let Some(tr) = o.transition {
            if let crate::fsm::TransitionReason::Touchdown { rel_speed_mps, .. } = tr.reason {
                self.end_est_rel_speed_mps = Some(rel_speed_mps);
            }
            self.transitions.push(format!(
                "{:.3}: {} -> {}: {}",
                tr.t_s, tr.from, tr.to, tr.reason
            ));
        }
        if let Some(r) = o.replan {
            if r.accepted {
                self.replans += 1;
            } else {
                self.solver_failures += 1;
            }
        }
        if let (Some(r), true) = (o.reference, self.ap.vehicle.has_position()) {
            if o.state == FlightState::Landing {
                let e = (r.p_ned_m - self.ap.vehicle.p_ned_m).norm();
                if e.is_finite() && e > self.max_tracking_error_m {
                    self.max_tracking_error_m = e;
                }
            }
        }
        match o.command {
            LanderCommand::Idle => {
                let sp = self.idle_setpoint(now);
                self.send_setpoint(out, now, &sp);
            }
            LanderCommand::Setpoint(sp) => {
                let q = sp.q_ned_frd;
                self.last_attitude_cmd = Some(q);
                let msg = link::attitude_target(
                    wrap_time_ms(now),
                    self.params.app.autopilot_sysid,
                    [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
                    sp.thrust_norm as f32,
                );
                self.send_setpoint(out, now, &msg);
            }
            LanderCommand::MotorsOff => {
                self.mission.end_flight(now);
                let sp = self.settle_setpoint(
                    now,
                    self.params.app.end_settle_thrust_ratio * self.params.vehicle.hover_thrust_norm,
                );
                self.send_setpoint(out, now, &sp);
            }
            LanderCommand::HandBack => {
                let reason = o
                    .transition
                    .map(|t| t.reason.to_string())
                    .unwrap_or_else(|| "failsafe".into());
                self.mission.hand_back(now, reason);
            }
        }
    }
}

/// Runs one flight with `seed`, using `pipeline` (built for `opts.params`; reused between runs
/// of one worker thread: libapriltag handles are not `Send`).
pub fn run_one(
    opts: &RunOptions,
    seed: u64,
    pipeline: &mut VisionPipeline,
) -> Result<RunResult, RunError> {
    let wall0 = Instant::now();
    let mut world = World::new(&opts.scenario, seed)?;
    let origin = world.geodetic_origin();
    let px4_cfg = Px4Config {
        hover_thrust_norm: world.hover_thrust_norm(),
        ..Px4Config::default()
    };
    let mut px4 = Px4Emulator::new(&px4_cfg)?;
    let mut rover = RoverEmulator::new(&RoverConfig {
        system_id: opts.params.app.ground_vehicle_sysid,
        ..RoverConfig::default()
    });
    let scene = scene_of(&world);
    scene.validate()?;
    let mut renderer = Renderer::with_seed(&opts.camera, seed)?;
    let (w, h) = (opts.camera.width_px, opts.camera.height_px);
    let mut frame = Frame::new(w, h);
    let fps = opts.camera.fps_hz;
    let mut next_frame: u64 = 0;

    let mut app = App::new(&opts.params, opts.variant)?;
    let mut to_sim: VecDeque<Vec<u8>> = VecDeque::new();
    let mut to_app: VecDeque<Vec<u8>> = VecDeque::new();
    let mut pending_detect_s: Option<f64> = None;
    let mut visible_pending = false;
    let mut pending_truth: Option<(Vector2<f64>, f64)> = None;
    // Truth range vehicle - P at each exposure, until the app's first detection is known.
    let mut pending_range_m = f64::NAN;
    let mut measured_ranges: Vec<(f64, f64)> = Vec::new();
    let mut detections = 0u64;
    let mut frames = 0u64;
    let mut frames_out_of_view = 0u64;
    let mut pending_render: Option<(BodyState, CamPlatformPose)> = None;
    let mut tag_visible_frames = 0u64;
    let mut trace = Vec::new();
    let mut vision_trace = Vec::new();
    let mut visible_frame_outcomes = std::collections::BTreeMap::new();
    let mut outcome_rel: Option<([f64; 3], [f64; 3])> = None;

    let ctrl_dt = 1.0 / opts.params.control.rate_hz;
    let mut next_ctrl_s = 0.0;
    let mut next_hb_s = 0.0;
    let mut ending: Option<f64> = None;
    let mut end_truth: Option<([f64; 2], f64, [f64; 3])> = None;
    let hard_limit_s = opts.scenario.limits.time_limit_s + opts.linger_s + 5.0;
    let push = |q: &mut VecDeque<Vec<u8>>, (oh, om): &(MavHeader, MavMessage)| {
        encode_v2(*oh, om)
            .map(|b| q.push_back(b))
            .map_err(|e| RunError::Encode(e.to_string()))
    };

    loop {
        let now = world.time_s();
        // Sim: the app's datagrams, replies back on the same link.
        while let Some(d) = to_sim.pop_front() {
            for (hd, m) in parse_datagram(&d) {
                for reply in px4.handle(now, &hd, &m) {
                    push(&mut to_app, &reply)?;
                }
            }
        }
        let _ = px4.take_events();
        world.set_armed(px4.armed());
        let cmd = px4.attitude_command();
        // A setpoint the world rejects keeps the previous one (as the networked shell).
        let _ = world.set_setpoint(AttitudeSetpoint {
            q_ned_frd: cmd.q_ned_frd,
            thrust_norm: cmd.thrust_norm,
            body_rates_frd_radps: cmd.body_rates_frd_radps,
            yaw_rate_ff_radps: cmd.yaw_rate_ff_radps,
        });
        world.step(SHELL_DT_S)?;
        let now = world.time_s();
        let truth = truth_of(&world, &origin);
        for m in px4.tick(now, &truth) {
            push(&mut to_app, &m)?;
        }
        for m in rover.tick(now) {
            push(&mut to_app, &m)?;
        }
        while let Some(fix) = world.poll_gps() {
            let p = Vector3::new(fix.p_ne_m.x, fix.p_ne_m.y, fix.d_m);
            let g = origin.ned_to_geodetic(&p);
            let m = rover.fix_message(&RoverFix {
                t_s: fix.t_s,
                lat_deg: g.lat_rad.to_degrees(),
                lon_deg: g.lon_rad.to_degrees(),
                alt_m: g.alt_m,
                relative_alt_m: -fix.d_m,
                v_ned_mps: [fix.v_ne_mps.x, fix.v_ne_mps.y, 0.0],
                heading_rad: fix.heading_rad,
            });
            push(&mut to_app, &m)?;
        }

        // App: receive.
        while let Some(d) = to_app.pop_front() {
            app.receive(now, &d);
        }

        // Camera: render at each frame time; the detector runs `vision_latency_s` later (as the
        // networked app's worker, which sees the frame after its transfer), with the poses the
        // app knows then.
        let detect_due = pending_detect_s.is_some_and(|due| due <= now + 1e-9);
        let render_due = now + 1e-9 >= next_frame as f64 / fps;
        if pending_detect_s.is_some() && (detect_due || render_due) {
            pending_detect_s = None;
            let t_exp = frame.t_exposure_s;
            pipeline.set_prior(
                app.lander
                    .ekf()
                    .estimate_at(now)
                    .map(|e| PlatformPrior::from_estimate(&e)),
            );
            // Rendered only when it will be searched (the gate decides from what the app knows
            // now, as `detect` does below); a skipped frame still advances the renderer's noise.
            let mut job = None;
            if let Some((body, plat)) = pending_render.take() {
                if pipeline
                    .gate_miss(frame.frame_id, t_exp, &app.poses)
                    .is_none()
                {
                    let stamp = renderer.begin_frame();
                    if opts.render_on_demand {
                        job = Some((stamp, body, plat));
                    } else {
                        renderer.render_window(
                            &stamp,
                            &body,
                            &plat,
                            &scene,
                            t_exp,
                            None,
                            &mut frame.pixels,
                        )?;
                    }
                } else {
                    renderer.skip();
                    frames_out_of_view += 1;
                }
            }
            let out = match job {
                Some((stamp, body, plat)) => {
                    let mut src = OnDemand {
                        renderer: &mut renderer,
                        scene: &scene,
                        frame: &mut frame,
                        stamp,
                        body,
                        plat,
                        rendered: None,
                        error: None,
                    };
                    let out = pipeline.detect_pixels(now, &mut src, &app.poses);
                    if let Some(e) = src.error {
                        return Err(e.into());
                    }
                    out
                }
                None => pipeline.detect(now, &frame, &app.poses),
            };
            if visible_pending {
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
                *visible_frame_outcomes.entry(key).or_insert(0) += 1;
            }
            if let (Some(m), Some(p)) = (
                out.measurement.as_ref(),
                pending_truth.filter(|_| opts.trace),
            ) {
                let (sh, ch) = p.1.sin_cos();
                let d = m.p_ne_m - p.0;
                vision_trace.push([
                    t_exp,
                    ch * d.x + sh * d.y,
                    -sh * d.x + ch * d.y,
                    m.heading_rad
                        .map_or(f64::NAN, |h| crate::estimation::wrap_pi(h - p.1)),
                    m.cov_p_m2.trace().sqrt(),
                    out.status.tag_ids.len() as f64,
                ]);
            }
            if let Some(m) = out.measurement {
                if app.lander.first_detection_s().is_none() {
                    measured_ranges.push((m.t_s, pending_range_m));
                }
                detections += 1;
                app.pending.push(m);
            }
        }
        if render_due {
            while (next_frame + 1) as f64 / fps <= now + 1e-9 {
                next_frame += 1;
            }
            let (body, plat) = camera_poses(&world);
            let visible = renderer
                .tag_corners_px(&body, &plat, &scene)
                .iter()
                .any(|t| t.visible());
            if visible {
                tag_visible_frames += 1;
                if world.first_tag_visible_s().is_none() {
                    world.note_first_tag_visible(now);
                }
            }
            pending_render = Some((body, plat));
            frame.frame_id = next_frame;
            frame.t_exposure_s = now;
            next_frame += 1;
            frames += 1;
            visible_pending = visible;
            let pp = world.platform_pose();
            pending_truth = Some((pp.p_ned_m.xy(), pp.heading_rad));
            pending_range_m = (world.quad_state().p_ned_m - pp.p_ned_m).norm();
            pending_detect_s = Some(now + opts.vision_latency_s);
        }

        // App: control tick and heartbeat.
        if now + 1e-9 >= next_ctrl_s {
            next_ctrl_s += ctrl_dt;
            app.tick(now, &mut to_sim);
            if opts.trace {
                let ending = matches!(app.mission.phase(), MissionPhase::Ending { .. });
                let row = app.last_tick.take().or(ending.then_some((
                    FlightState::End,
                    [f64::NAN; 3],
                    [f64::NAN; 4],
                    0,
                    [f64::NAN; 6],
                )));
                if let Some((state, r, e, nv, rp)) = row {
                    let q = world.quad_state();
                    let p = world.platform_pose();
                    trace.push(TraceRow {
                        t_s: now,
                        state: state as u8,
                        p_ned_m: q.p_ned_m.into(),
                        v_ned_mps: q.v_ned_mps.into(),
                        ref_p_ned_m: r,
                        est_platform: e,
                        true_platform: [
                            p.p_ned_m.x,
                            p.p_ned_m.y,
                            p.v_ned_mps.xy().norm(),
                            p.heading_rad,
                        ],
                        vision_fused: nv,
                        tilt_deg: (q.q_ned_frd * Vector3::z())
                            .angle(&Vector3::z())
                            .to_degrees(),
                        replan: rp,
                    });
                }
            }
        }
        if now + 1e-9 >= next_hb_s {
            next_hb_s += 1.0;
            app.send(&mut to_sim, &link::heartbeat());
        }

        if end_truth.is_none() && matches!(app.mission.phase(), MissionPhase::Ending { .. }) {
            let q = world.quad_state();
            let p = world.platform_pose();
            let ev = app.est_platform_v.map_or([f64::NAN; 2], |v| {
                [v.x - p.v_ned_mps.x, v.y - p.v_ned_mps.y]
            });
            let d = q.p_ned_m - p.p_ned_m;
            let (sh, ch) = p.heading_rad.sin_cos();
            let off = [ch * d.x + sh * d.y, -sh * d.x + ch * d.y, d.z];
            end_truth = Some((ev, (q.v_ned_mps - p.v_ned_mps).norm(), off));
        }
        if world.outcome().is_some() && outcome_rel.is_none() {
            outcome_rel = Some(relative_to_platform(&world));
        }
        if world.outcome().is_some() {
            let t_end = *ending.get_or_insert(now + opts.linger_s);
            if now + 1e-9 >= t_end || app.mission.phase() == MissionPhase::Done {
                break;
            }
        } else if app.mission.phase() == MissionPhase::Done || now > hard_limit_s {
            break;
        }
    }

    let sim_time_s = world.time_s();
    let first_detection_s = app.lander.first_detection_s();
    let first_detection_range_m = first_detection_s.and_then(|t| {
        measured_ranges
            .iter()
            .find(|(te, _)| (te - t).abs() < 1e-9)
            .map(|(_, r)| *r)
    });
    let (outcome, reason, touchdown) = match world.outcome() {
        Some(Outcome::Landed(t)) => ("landed".to_string(), None, Some(t)),
        Some(Outcome::Crashed {
            reason, touchdown, ..
        }) => (
            "crashed".to_string(),
            Some(format!("{reason:?}")),
            touchdown,
        ),
        Some(Outcome::TimedOut { .. }) => ("timeout".to_string(), None, None),
        None => match app.end_reason.clone() {
            Some((k, r)) => (k, r, None),
            None => ("timeout".to_string(), None, None),
        },
    };
    let landed = outcome == "landed";
    Ok(RunResult {
        seed,
        outcome,
        reason,
        controller: opts.variant.to_string(),
        planner: opts.params.planner.strategy.to_string(),
        first_detection_s,
        first_detection_range_m,
        landing_time_s: match (landed, touchdown, first_detection_s) {
            (true, Some(t), Some(d)) => Some(t.t_s - d),
            _ => None,
        },
        since_maneuver_start_s: touchdown.and_then(|t| t.since_maneuver_start_s),
        touchdown_error_m: touchdown.map(|t| t.p_err_plat_m.norm()),
        touchdown_rel_speed_mps: touchdown.map(|t| t.v_rel_ned_mps.norm()),
        touchdown_down_speed_mps: touchdown.map(|t| t.v_rel_down_mps),
        touchdown_tilt_deg: touchdown.map(|t| t.tilt_rad.to_degrees()),
        max_tracking_error_m: app.max_tracking_error_m,
        solver_failures: app.solver_failures,
        replans: app.replans,
        detections,
        frames,
        frames_out_of_view,
        gps_fixes: app.gps_fixes,
        sim_time_s,
        wall_s: wall0.elapsed().as_secs_f64(),
        setpoint_hash: format!("{:016x}", app.hash.0),
        setpoints: app.setpoints,
        end_platform_velocity_error_mps: end_truth.map(|e| e.0),
        end_est_rel_speed_mps: app.end_est_rel_speed_mps,
        end_true_rel_speed_mps: end_truth.map(|e| e.1),
        end_true_offset_plat_m: end_truth.map(|e| e.2),
        tag_visible_frames,
        visible_frame_outcomes,
        outcome_offset_plat_m: outcome_rel.map(|r| r.0),
        outcome_rel_v_plat_mps: outcome_rel.map(|r| r.1),
        transitions: app.transitions,
        trace,
        vision_trace,
    })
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
