//! `dynland fly`: the tokio shell that flies PX4 in OFFBOARD with the flight core.
//!
//! One task, one `select!` loop: UDP datagrams from the autopilot and the ground vehicle, the
//! control tick at `control.rate_hz`, our 1 Hz HEARTBEAT, camera results from the vision worker
//! (its own threads; polled each tick), and Ctrl-C / SIGTERM. The shell alone reads the clock; it
//! converts it to the autopilot's time base ([`super::clock`]) and hands every input to the pure
//! [`crate::lander::Lander`] with that time.
//!
//! Phases: wait for the autopilot → stream idle setpoints and run the offboard handshake
//! ([`super::handshake`]) → fly (Stand By, Search, Landing) → End: thrust to zero, disarm once
//! landed → done. Any failsafe (stale state, lost heartbeat, estimator, planner, geofence, signal)
//! hands the vehicle back to PX4's hold or land mode, so the autopilot flies it when the app
//! cannot. The log is flushed on every exit path.

use super::autopilot::{origin_requests, AutopilotEvent, AutopilotState};
use super::clock::AutopilotClock;
use super::link::{self, classify, LinkCounters, Sender};
use super::mission::{
    command_message, level_attitude_at_yaw, settle_attitude, Mission, MissionEnd, MissionPhase,
    MissionSetpoint,
};
use crate::estimation::{MeasurementSource, PlatformEstimate, PlatformMeasurement, UpdateOutcome};
use crate::fsm::FlightState;
use crate::geo::{Geodetic, LocalFrame};
use crate::lander::{Lander, LanderCommand, LanderError, LanderInput};
use crate::log::records::*;
use crate::log::{FlightLog, LogError};
use crate::params::{ControllerVariant, Params};
use crate::vision::worker::{VisionEvent, VisionWorker};
use crate::vision::PlatformPrior;
use crate::vision::VehiclePose;
use mavlink::dialects::common::MavMessage;
use mavlink::MavHeader;
use nalgebra::UnitQuaternion;
use serde::Serialize;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::net::UdpSocket;

/// Options of one flight.
#[derive(Debug, Clone)]
pub struct FlyOptions {
    /// Validated params.
    pub params: Params,
    /// Flight log path.
    pub log_path: PathBuf,
    /// Controller variant (params default unless overridden).
    pub variant: ControllerVariant,
    /// Give up (hand back) after this long, s of wall time.
    pub time_limit_s: f64,
}

/// How the flight ended.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum FlyEnd {
    /// End reached, motors stopped and disarmed.
    Landed,
    /// The app handed the vehicle back to the autopilot.
    HandedBack {
        /// Why.
        reason: String,
    },
    /// The offboard handshake failed (the vehicle never left the ground under our control).
    HandshakeFailed {
        /// What PX4 answered.
        reason: String,
    },
    /// The autopilot never appeared.
    NoAutopilot,
}

/// The flight's report (what the app itself knows; the simulator's truth is separate).
#[derive(Debug, Clone, Serialize)]
pub struct FlyReport {
    /// How it ended.
    pub end: FlyEnd,
    /// Autopilot time the handshake completed (mission start), s.
    pub mission_start_s: Option<f64>,
    /// Exposure time of the first accepted tag detection, s.
    pub first_detection_s: Option<f64>,
    /// Autopilot time of the End transition, s.
    pub end_s: Option<f64>,
    /// End minus first detection, s.
    pub landing_time_s: Option<f64>,
    /// The app's own estimate of the distance to the touchdown point at End, m.
    pub est_touchdown_error_m: Option<f64>,
    /// The app's own estimate of the relative speed at End, m/s.
    pub est_rel_speed_mps: Option<f64>,
    /// FSM transitions as text.
    pub transitions: Vec<String>,
    /// Link counters.
    pub link: LinkCounters,
    /// Ground-vehicle GPS fixes received.
    pub gps_fixes: u64,
    /// Vision measurements received.
    pub vision_measurements: u64,
    /// Replans (accepted, failed).
    pub replans: (u64, u64),
    /// Flight log.
    pub log: PathBuf,
}

/// Errors that stop the app before or outside a flight.
#[derive(Debug, thiserror::Error)]
pub enum AppError {
    /// Building the core failed.
    #[error(transparent)]
    Core(#[from] LanderError),
    /// The log failed.
    #[error(transparent)]
    Log(#[from] LogError),
    /// The camera could not be opened.
    #[error("camera `{source_url}`: {message}")]
    Camera {
        /// Source URL.
        source_url: String,
        /// Cause.
        message: String,
    },
    /// A socket could not be opened.
    #[error("autopilot link `{url}`: {message}")]
    Link {
        /// Link URL.
        url: String,
        /// Cause.
        message: String,
    },
}

struct Shell {
    params: Params,
    own_sysid: u8,
    ap_sysid: u8,
    gv_sysid: u8,
    socket: UdpSocket,
    peer: Option<SocketAddr>,
    buf: Vec<u8>,
    seq: u8,
    counters: LinkCounters,
    clock: AutopilotClock,
    t0: Instant,
    /// The autopilot from its messages (heartbeat time on the local clock).
    ap: AutopilotState,
    /// The last attitude commanded in flight (the settle attitude after End leans from it).
    last_attitude_cmd: Option<UnitQuaternion<f64>>,
    pending: Vec<PlatformMeasurement>,
    lander: Lander,
    mission: Mission,
    log: FlightLog,
    report: FlyReport,
    end: Option<FlyEnd>,
    vision: Option<VisionWorker>,
    /// The clock offset shared with the camera threads (f64 bits; NaN before sync).
    shared_offset: Arc<AtomicU64>,
}

fn wrap_time_ms(t_s: f64) -> u32 {
    (t_s.max(0.0) * 1000.0) as u64 as u32
}

impl Shell {
    fn local_s(&self) -> f64 {
        self.t0.elapsed().as_secs_f64()
    }

    async fn send(&mut self, msg: &MavMessage) {
        let Some(peer) = self.peer else {
            return;
        };
        self.seq = self.seq.wrapping_add(1);
        if link::encode(&mut self.buf, self.own_sysid, self.seq, msg).is_err() {
            self.counters.send_errors += 1;
            return;
        }
        match self.socket.send_to(&self.buf, peer).await {
            Ok(_) => self.counters.sent += 1,
            Err(_) => self.counters.send_errors += 1,
        }
    }

    fn event(&mut self, kind: &str, message: String) {
        tracing::info!(kind, "{message}");
        let t = self.now_s().unwrap_or(0.0);
        let _ = self.log.write(
            topics::EVENT,
            t,
            &EventRecord {
                kind: kind.to_string(),
                message,
            },
        );
    }

    fn now_s(&self) -> Option<f64> {
        self.clock.to_autopilot(self.local_s())
    }

    fn handle(&mut self, from: SocketAddr, header: MavHeader, msg: MavMessage) {
        let local = self.local_s();
        match classify(&header, self.ap_sysid, self.gv_sysid) {
            Sender::Foreign => {
                self.counters.foreign += 1;
            }
            Sender::Autopilot => {
                if self.peer.is_none() {
                    self.peer = Some(from);
                }
                self.handle_autopilot(local, msg);
            }
            Sender::GroundVehicle => self.handle_ground_vehicle(local, msg),
        }
    }

    fn handle_autopilot(&mut self, local: f64, msg: MavMessage) {
        match self.ap.on_message(local, &msg) {
            Some(ev @ AutopilotEvent::Heartbeat) => {
                let now = self.now_s().unwrap_or(0.0);
                self.mission.on_autopilot_event(now, &ev, &self.ap);
            }
            Some(AutopilotEvent::LocalPosition { t_s, pose }) => {
                self.clock.observe(local, t_s);
                self.publish_clock_and_pose(pose);
                let v = self.ap.vehicle;
                let q = v.q_ned_frd;
                let _ = self.log.write(
                    topics::VEHICLE,
                    t_s,
                    &VehicleRecord {
                        p_ned_m: v.p_ned_m.into(),
                        v_ned_mps: v.v_ned_mps.into(),
                        q_ned_frd_wxyz: [q.w, q.i, q.j, q.k],
                    },
                );
            }
            Some(AutopilotEvent::Attitude { t_s, pose }) => {
                self.clock.observe(local, t_s);
                self.publish_clock_and_pose(pose);
            }
            Some(
                ev @ AutopilotEvent::Ack {
                    command, result, ..
                },
            ) => {
                let now = self.now_s().unwrap_or(0.0);
                self.event("command_ack", format!("{command:?}: {result:?}"));
                if let Some(end) = self.mission.on_autopilot_event(now, &ev, &self.ap) {
                    self.end_with(end);
                }
            }
            Some(AutopilotEvent::Origin { from, origin }) => self.event(
                "origin",
                format!(
                    "local origin from {from}: {:.7}, {:.7}, {:.2} m",
                    origin.lat_deg, origin.lon_deg, origin.alt_m
                ),
            ),
            None => {}
        }
    }

    /// Shares the clock offset and the newest pose with the camera threads.
    fn publish_clock_and_pose(&mut self, pose: Option<VehiclePose>) {
        if let Some(o) = self.clock.to_local(0.0) {
            self.shared_offset.store(o.to_bits(), Ordering::Relaxed);
        }
        if let (Some(w), Some(pose)) = (self.vision.as_ref(), pose) {
            w.push_pose(pose);
        }
    }

    /// Takes the camera results that arrived since the last tick.
    fn poll_vision(&mut self) {
        let mut events = vec![];
        if let Some(w) = self.vision.as_ref() {
            while let Some(ev) = w.try_recv() {
                events.push(ev);
            }
        }
        for ev in events {
            match ev {
                VisionEvent::Output(out) => {
                    if let Some(m) = out.measurement {
                        self.report.vision_measurements += 1;
                        self.pending.push(m);
                    }
                }
                VisionEvent::Source(e) => self.event("camera", format!("camera source: {e}")),
                VisionEvent::Stalled { t_s } => {
                    self.event("camera_stalled", format!("no camera frame at {t_s:.2} s"))
                }
            }
        }
    }

    fn handle_ground_vehicle(&mut self, local: f64, msg: MavMessage) {
        let MavMessage::GLOBAL_POSITION_INT(g) = msg else {
            return;
        };
        let (Some(frame), Some(t_arrival)) = (self.ap.frame, self.clock.to_autopilot(local)) else {
            return;
        };
        self.report.gps_fixes += 1;
        self.pending
            .push(link::gps_measurement(&g, &frame, t_arrival, &self.params));
    }

    fn idle_setpoint(&self) -> MavMessage {
        self.attitude_setpoint(&level_attitude_at_yaw(&self.ap.vehicle.q_ned_frd), 0.0)
    }

    /// After End: the settle attitude (see [`settle_attitude`]) on the given thrust.
    fn settle_setpoint(&self, thrust_norm: f64) -> MavMessage {
        let q = settle_attitude(
            &self.ap.vehicle.q_ned_frd,
            self.last_attitude_cmd.as_ref(),
            self.params.app.end_settle_max_tilt_rad,
        );
        self.attitude_setpoint(&q, thrust_norm)
    }

    fn attitude_setpoint(&self, q: &UnitQuaternion<f64>, thrust_norm: f64) -> MavMessage {
        link::attitude_target(
            wrap_time_ms(self.now_s().unwrap_or(0.0)),
            self.ap_sysid,
            [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
            thrust_norm as f32,
        )
    }

    async fn tick(&mut self) {
        let local = self.local_s();
        let Some(now) = self.now_s() else {
            return;
        };
        if self.mission.phase() == MissionPhase::Handshake {
            // The platform estimate follows the ground vehicle's GPS before the flight.
            self.lander.observe_gps(now, &mut self.pending);
            self.log_outcomes(now);
            self.push_prior(self.lander.ekf().estimate_at(now));
        }
        let step = self
            .mission
            .update(local, now, &self.ap, self.peer.is_some());
        for (kind, text) in step.events {
            self.event(kind, text);
        }
        match step.setpoint {
            MissionSetpoint::None => {}
            MissionSetpoint::Idle => {
                let sp = self.idle_setpoint();
                self.send(&sp).await;
            }
            MissionSetpoint::Level { thrust_norm } => {
                let sp = self.settle_setpoint(thrust_norm);
                self.send(&sp).await;
            }
            MissionSetpoint::Fly => self.fly_tick(now, local).await,
        }
        if let Some(cmd) = step.command {
            // (the mission's events above already say which handshake step is sent)
            let msg = command_message(self.ap_sysid, cmd);
            self.send(&msg).await;
        }
        if step.flight_started {
            self.report.mission_start_s = Some(now);
            // Keep only recent measurements for the first fusion.
            self.pending.retain(|m| now - m.t_s < 1.0);
        }
        if let Some(end) = step.end {
            self.end_with(end);
        }
    }

    /// Records how the mission ended.
    fn end_with(&mut self, end: MissionEnd) {
        self.end = Some(match end {
            MissionEnd::Landed => FlyEnd::Landed,
            MissionEnd::HandshakeFailed { reason } => FlyEnd::HandshakeFailed { reason },
            MissionEnd::HandedBack { reason } => FlyEnd::HandedBack { reason },
        });
    }

    fn start_hand_back(&mut self, local: f64, reason: String) {
        if let Some((kind, text)) = self.mission.hand_back(local, reason) {
            self.event(kind, text);
        }
    }

    /// Gives the vision worker's view gate the newest platform estimate.
    fn push_prior(&self, estimate: Option<PlatformEstimate>) {
        if let Some(w) = self.vision.as_ref() {
            w.push_prior(estimate.map(|e| PlatformPrior::from_estimate(&e)));
        }
    }

    /// Logs the core's measurement outcomes of the last fusion.
    fn log_outcomes(&mut self, now: f64) {
        for (m, o) in self.lander.last_outcomes().to_vec() {
            let (outcome, nis) = match o {
                UpdateOutcome::Accepted { nis } => ("accepted", Some(nis)),
                UpdateOutcome::Rejected { nis, .. } => ("rejected", Some(nis)),
                UpdateOutcome::Reinitialized { nis } => ("reinitialized", Some(nis)),
                UpdateOutcome::Initialized => ("initialized", None),
                UpdateOutcome::TooOld => ("too_old", None),
                UpdateOutcome::Ignored => ("ignored", None),
            };
            let _ = self.log.write(
                topics::MEASUREMENT,
                now,
                &MeasurementRecord {
                    source: match m.source {
                        MeasurementSource::Gps => "gps".into(),
                        MeasurementSource::Vision => "vision".into(),
                    },
                    t_valid_s: m.t_s,
                    p_ne_m: m.p_ne_m.into(),
                    heading_rad: m.heading_rad,
                    outcome: outcome.into(),
                    nis,
                },
            );
        }
    }

    async fn fly_tick(&mut self, now: f64, local: f64) {
        self.poll_vision();
        let vehicle = self.ap.vehicle.state();
        let measurements = std::mem::take(&mut self.pending);
        let t_solve = Instant::now();
        let out = self.lander.update(
            now,
            &LanderInput {
                vehicle,
                measurements: &measurements,
                autopilot_landed: self.ap.landed_on_ground,
            },
        );
        let solve_us = t_solve.elapsed().as_secs_f64() * 1e6;
        self.pending = measurements;
        self.pending.clear();
        // The lander's own estimate at `now` (after this tick's fusion).
        self.push_prior(out.platform);
        self.log_outcomes(now);
        if let Some(tr) = out.transition {
            let text = format!("{:.3} s: {} -> {}: {}", tr.t_s, tr.from, tr.to, tr.reason);
            tracing::info!("{text}");
            self.report.transitions.push(text);
            let _ = self.log.write(
                topics::FSM,
                now,
                &FsmRecord {
                    from: tr.from.to_string(),
                    to: tr.to.to_string(),
                    reason: tr.reason.to_string(),
                },
            );
            if tr.to == FlightState::End {
                self.report.end_s = Some(now);
                match tr.reason {
                    crate::fsm::TransitionReason::Touchdown {
                        distance_m,
                        rel_speed_mps,
                    } => {
                        self.report.est_touchdown_error_m = Some(distance_m);
                        self.report.est_rel_speed_mps = Some(rel_speed_mps);
                    }
                    crate::fsm::TransitionReason::AutopilotLanded { distance_m } => {
                        self.report.est_touchdown_error_m = Some(distance_m);
                    }
                    _ => {}
                }
            }
        }
        if let Some(r) = out.replan {
            if r.accepted {
                self.report.replans.0 += 1;
            } else {
                self.report.replans.1 += 1;
            }
            let st = self.lander.planner_status();
            let path: Vec<[f64; 3]> = self
                .lander
                .planner()
                .trajectory()
                .map(|t| t.knots().iter().map(|k| k.p_ned_m.into()).collect())
                .unwrap_or_default();
            let rec = PlanRecord {
                mode: format!("{:?}", r.mode),
                accepted: r.accepted,
                objective: format!("{:?}", st.objective),
                steps: st.steps,
                dt_s: self.params.planner.dt_s,
                qp_solves: st.qp_solves,
                iterations: st.iterations,
                solve_time_us: solve_us,
                failure: st.last_failure.as_ref().map(|f| f.to_string()),
                target_p_ned_m: r.target.p_ned_m.into(),
                target_v_ned_mps: r.target.v_ned_mps.into(),
                path_ned_m: path,
            };
            let _ = self.log.write(topics::PLAN, now, &rec);
        }
        if let Some(e) = out.platform {
            let cov = e.cov;
            let v = e.state.v_ne_mps();
            let _ = self.log.write(
                topics::PLATFORM,
                now,
                &PlatformRecord {
                    p_ne_m: e.state.p_ne_m.into(),
                    speed_mps: e.state.speed_mps,
                    heading_rad: e.state.heading_rad,
                    yaw_rate_radps: e.state.yaw_rate_radps,
                    cov_p_m2: [cov[(0, 0)], cov[(0, 1)], cov[(1, 1)]],
                    var_heading_rad2: cov[(3, 3)],
                    v_ne_mps: v.into(),
                },
            );
        }
        if let Some(r) = out.reference {
            let _ = self.log.write(
                topics::REFERENCE,
                now,
                &ReferenceRecord {
                    p_ned_m: r.p_ned_m.into(),
                    v_ned_mps: r.v_ned_mps.into(),
                    a_ned_mps2: r.a_ned_mps2.into(),
                },
            );
        }
        self.report.first_detection_s = self.lander.first_detection_s();
        match out.command {
            LanderCommand::Idle => {
                let sp = self.idle_setpoint();
                self.send(&sp).await;
            }
            LanderCommand::Setpoint(sp) => {
                let q = sp.q_ned_frd;
                self.last_attitude_cmd = Some(q);
                let msg = link::attitude_target(
                    wrap_time_ms(now),
                    self.ap_sysid,
                    [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
                    sp.thrust_norm as f32,
                );
                self.send(&msg).await;
                if let Some(ctl) = out.control {
                    let _ = self.log.write(
                        topics::SETPOINT,
                        now,
                        &SetpointRecord {
                            state: out.state.to_string(),
                            q_ned_frd_wxyz: [q.w, q.i, q.j, q.k],
                            thrust_norm: sp.thrust_norm,
                            a_cmd_ned_mps2: ctl.a_cmd_ned_mps2.into(),
                            s_ned_mps: ctl.s_ned_mps.into(),
                            k_ned_mps2: ctl.k_ned_mps2.into(),
                            f_hat_ned_mps2: ctl.f_hat_ned_mps2.into(),
                            wind_ned_mps: ctl.wind.v_w_ned_mps.into(),
                            wind_sigma_mps: ctl.wind.sigma_mps,
                        },
                    );
                }
            }
            LanderCommand::MotorsOff => {
                self.event("end", "touchdown: cutting the motors".into());
                self.mission.end_flight(local);
                let sp = self.settle_setpoint(
                    self.params.app.end_settle_thrust_ratio * self.params.vehicle.hover_thrust_norm,
                );
                self.send(&sp).await;
            }
            LanderCommand::HandBack => {
                let reason = out
                    .transition
                    .map(|t| t.reason.to_string())
                    .or_else(|| self.report.transitions.last().cloned())
                    .unwrap_or_else(|| "failsafe".into());
                self.start_hand_back(local, reason);
            }
        }
    }
}

fn bind_addr(url: &str) -> Result<(SocketAddr, Option<SocketAddr>), String> {
    if let Some(rest) = url.strip_prefix("udpin:") {
        let a: SocketAddr = rest
            .parse()
            .map_err(|e| format!("bad address `{rest}`: {e}"))?;
        Ok((a, None))
    } else if let Some(rest) = url.strip_prefix("udpout:") {
        let a: SocketAddr = rest
            .parse()
            .map_err(|e| format!("bad address `{rest}`: {e}"))?;
        let any: SocketAddr = if a.is_ipv4() {
            SocketAddr::from(([0, 0, 0, 0], 0))
        } else {
            SocketAddr::from(([0u16; 8], 0))
        };
        Ok((any, Some(a)))
    } else {
        Err("expected udpin:IP:PORT or udpout:IP:PORT".into())
    }
}

/// Flies one mission. Returns the report on every flight outcome; errors only for setup.
pub async fn fly(opts: FlyOptions) -> Result<FlyReport, AppError> {
    let params = opts.params.clone();
    let url = params.app.autopilot.clone();
    let (bind, peer) = bind_addr(&url).map_err(|message| AppError::Link {
        url: url.clone(),
        message,
    })?;
    let socket = UdpSocket::bind(bind).await.map_err(|e| AppError::Link {
        url: url.clone(),
        message: e.to_string(),
    })?;
    let lander = Lander::with_variant(&params, opts.variant)?;
    let shared_offset = Arc::new(AtomicU64::new(f64::NAN.to_bits()));
    let t0 = Instant::now();
    let vision = if params.camera.source == "none" {
        None
    } else {
        let off = shared_offset.clone();
        let clock: crate::vision::source::Clock = Arc::new(move || {
            t0.elapsed().as_secs_f64() - f64::from_bits(off.load(Ordering::Relaxed))
        });
        let source = crate::vision::source::open(&params.camera, clock.clone()).map_err(|e| {
            AppError::Camera {
                source_url: params.camera.source.clone(),
                message: e.to_string(),
            }
        })?;
        Some(
            VisionWorker::spawn(&params, source, clock).map_err(|e| AppError::Camera {
                source_url: params.camera.source.clone(),
                message: e.to_string(),
            })?,
        )
    };
    let log = FlightLog::create(&opts.log_path)?;
    let frame = (params.app.origin_lat_lon_alt.len() == 3).then(|| {
        LocalFrame::new(Geodetic {
            lat_deg: params.app.origin_lat_lon_alt[0],
            lon_deg: params.app.origin_lat_lon_alt[1],
            alt_m: params.app.origin_lat_lon_alt[2],
        })
    });
    let mut sh = Shell {
        own_sysid: params.app.own_sysid,
        ap_sysid: params.app.autopilot_sysid,
        gv_sysid: params.app.ground_vehicle_sysid,
        socket,
        peer,
        buf: Vec::with_capacity(512),
        seq: 0,
        counters: LinkCounters::default(),
        clock: AutopilotClock::new(),
        t0,
        ap: AutopilotState::new(frame),
        last_attitude_cmd: None,
        pending: Vec::with_capacity(64),
        lander,
        mission: Mission::new(&params),
        log,
        report: FlyReport {
            end: FlyEnd::NoAutopilot,
            mission_start_s: None,
            first_detection_s: None,
            end_s: None,
            landing_time_s: None,
            est_touchdown_error_m: None,
            est_rel_speed_mps: None,
            transitions: vec![],
            link: LinkCounters::default(),
            gps_fixes: 0,
            vision_measurements: 0,
            replans: (0, 0),
            log: opts.log_path.clone(),
        },
        end: None,
        vision,
        shared_offset,
        params,
    };
    let period = Duration::from_secs_f64(1.0 / sh.params.control.rate_hz);
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut heartbeat = tokio::time::interval(Duration::from_secs(1));
    let mut rx = vec![0u8; 65_536];
    let mut msgs = Vec::with_capacity(64);
    let deadline = tokio::time::sleep(Duration::from_secs_f64(opts.time_limit_s));
    tokio::pin!(deadline);
    let mut sigterm = signal_term();
    loop {
        if sh.mission.phase() == MissionPhase::Done {
            break;
        }
        tokio::select! {
            r = sh.socket.recv_from(&mut rx) => {
                if let Ok((n, from)) = r {
                    msgs.clear();
                    link::parse_datagram(&rx[..n], &mut msgs, &mut sh.counters);
                    for (h, m) in msgs.drain(..) {
                        sh.handle(from, h, m);
                    }
                }
            }
            _ = tick.tick() => {
                sh.tick().await;
                let local = sh.local_s();
                let ready = sh.peer.is_some();
                if sh.ap.origin_request_due(local, ready) {
                    for m in origin_requests(sh.ap_sysid) {
                        sh.send(&m).await;
                    }
                }
            }
            _ = heartbeat.tick() => {
                sh.send(&link::heartbeat()).await;
                let _ = sh.log.flush();
            }
            _ = &mut deadline => {
                let local = sh.local_s();
                match sh.mission.phase() {
                    MissionPhase::Flying | MissionPhase::Ending { .. } => sh.start_hand_back(local, format!("time limit {} s", opts.time_limit_s)),
                    MissionPhase::HandingBack { .. } => {}
                    _ => sh.mission.stop(),
                }
                deadline.as_mut().reset(tokio::time::Instant::now() + Duration::from_secs(5));
            }
            _ = tokio::signal::ctrl_c() => {
                let local = sh.local_s();
                sh.event("signal", "SIGINT".into());
                if matches!(sh.mission.phase(), MissionPhase::Flying | MissionPhase::Ending { .. }) { sh.start_hand_back(local, "SIGINT".into()); } else { sh.mission.stop(); }
            }
            _ = sigterm.recv() => {
                let local = sh.local_s();
                sh.event("signal", "SIGTERM".into());
                if matches!(sh.mission.phase(), MissionPhase::Flying | MissionPhase::Ending { .. }) { sh.start_hand_back(local, "SIGTERM".into()); } else { sh.mission.stop(); }
            }
        }
    }
    let mut report = sh.report.clone();
    report.end = sh.end.clone().unwrap_or(FlyEnd::NoAutopilot);
    report.link = sh.counters;
    report.first_detection_s = sh.lander.first_detection_s();
    report.landing_time_s = match (report.first_detection_s, report.end_s) {
        (Some(a), Some(b)) if report.end == FlyEnd::Landed => Some(b - a),
        _ => None,
    };
    if let Some(w) = sh.vision.take() {
        w.stop();
    }
    sh.log.finish()?;
    Ok(report)
}

/// SIGTERM as a stream (a never-firing one where signals are unavailable).
fn signal_term() -> SignalStream {
    #[cfg(unix)]
    {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(s) => SignalStream(Some(s)),
            Err(_) => SignalStream(None),
        }
    }
    #[cfg(not(unix))]
    {
        SignalStream(None)
    }
}

struct SignalStream(
    #[cfg(unix)] Option<tokio::signal::unix::Signal>,
    #[cfg(not(unix))] Option<()>,
);

impl SignalStream {
    async fn recv(&mut self) {
        #[cfg(unix)]
        if let Some(s) = self.0.as_mut() {
            s.recv().await;
            return;
        }
        std::future::pending::<()>().await
    }
}
