//! `dynland fly`: the networked shell around the [`CompanionNode`].
//!
//! One task, one `select!` loop: the autopilot's link and, when it is another one, the ground
//! vehicle's ([`super::transport`]: UDP in or out, or a serial port), the control tick at
//! `control.rate_hz`, camera results from the vision worker (its own threads; polled each
//! tick), and Ctrl-C / SIGTERM / the time limit. The shell alone reads the clock and does I/O:
//! it hands every message and measurement to the node with the time it arrived, sends what the
//! node asks, writes the node's records to the flight log, and shares the vehicle poses and the
//! clock offset with the camera threads. No mission, setpoint or time logic lives here.
//!
//! The log is flushed once a second and on every exit path.

use super::latency::{LatencySummary, LatencyTracker};
use super::transport::{Link, LinkError, LinkUrl};
use crate::lander::LanderError;
use crate::log::records::Record;
use crate::log::{FlightLog, LogError};
use crate::node::link::{classify, InboundSigning, LinkCounters, MavEncoder, Sender};
use crate::node::mission::MissionEnd;
use crate::node::pins::{PeerSpec, PinVerdict, SourcePins};
use crate::node::signing::{Signer, SigningMonitor, SigningVerifier, TimestampReserve};
use crate::node::{CompanionNode, NodeLimits, NodeOutput, NodeStatus, StopRequest, TimeBase};
use crate::params::{ControllerVariant, Params};
use crate::vision::worker::{VisionEvent, VisionWorker};
use mavlink::dialects::common::MavMessage;
use mavlink::MavHeader;
use serde::Serialize;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Options of one flight.
#[derive(Debug, Clone)]
pub struct FlyOptions {
    /// Validated params.
    pub params: Params,
    /// Flight log path.
    pub log_path: PathBuf,
    /// Controller variant (params default unless overridden).
    pub variant: ControllerVariant,
    /// Hand back after this long in flight, s of wall time (the wait does not count).
    pub time_limit_s: f64,
    /// Give up when the flight has not started this long after the start, s (None: wait).
    pub wait_limit_s: Option<f64>,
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
    /// The pilot or PX4 took the vehicle (a mode change or disarm the app did not ask for).
    TakenOver {
        /// What the autopilot did.
        reason: String,
    },
    /// The autopilot never appeared.
    NoAutopilot,
}

impl From<&MissionEnd> for FlyEnd {
    fn from(end: &MissionEnd) -> Self {
        match end {
            MissionEnd::Landed => FlyEnd::Landed,
            MissionEnd::HandshakeFailed { reason } => FlyEnd::HandshakeFailed {
                reason: reason.clone(),
            },
            MissionEnd::HandedBack { reason } => FlyEnd::HandedBack {
                reason: reason.clone(),
            },
            MissionEnd::TakenOver { reason } => FlyEnd::TakenOver {
                reason: reason.clone(),
            },
        }
    }
}

/// The flight's report (what the app itself knows; the simulator's truth is separate).
#[derive(Debug, Clone, Serialize)]
pub struct FlyReport {
    /// How it ended.
    pub end: FlyEnd,
    /// End minus first detection, s (landed flights).
    pub landing_time_s: Option<f64>,
    /// The companion node's view of the flight and its counters.
    #[serde(flatten)]
    pub status: NodeStatus,
    /// Link counters (both links together).
    pub link: LinkCounters,
    /// Flight log.
    pub log: PathBuf,
    /// Camera frame to setpoint latency (`None` without the camera or without a measurement
    /// that reached a setpoint).
    pub vision_latency: Option<LatencySummary>,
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
    /// MAVLink signing could not be set up (key or timestamp file).
    #[error(transparent)]
    Signing(#[from] super::signing::SigningSetupError),
    /// A link could not be opened.
    #[error("{which} link `{url}`: {message}")]
    Link {
        /// `autopilot` or `ground vehicle`.
        which: &'static str,
        /// Link URL.
        url: String,
        /// Cause.
        message: String,
    },
}

/// The shell's state besides its links (which the `select!` borrows on their own).
struct Shell {
    node: CompanionNode,
    out: NodeOutput,
    encoder: MavEncoder,
    counters: LinkCounters,
    t0: Instant,
    log: FlightLog,
    vision: Option<VisionWorker>,
    /// The clock model shared with the camera threads: offset and rate (f64 bits; NaN before
    /// sync), t_autopilot = rate (t_local − offset).
    shared_clock: Arc<[AtomicU64; 2]>,
    ap_sysid: u8,
    gv_sysid: u8,
    /// The pinned sources of the autopilot's link and of the ground vehicle's own link.
    ap_pins: SourcePins,
    gv_pins: SourcePins,
    /// MAVLink signing, when on.
    signing: Option<ShellSigning>,
    /// Frame-to-setpoint latency.
    latency: LatencyTracker,
    /// Scratch for the latency records of one send.
    latency_out: Vec<crate::log::records::LatencyRecord>,
}

/// The shell's signing state: the rejection monitor and the persisted timestamp.
struct ShellSigning {
    monitor: SigningMonitor,
    reserve: TimestampReserve,
    timestamp_file: PathBuf,
    key_file: String,
    persist_failed: bool,
}

/// Which link messages came on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum LinkSide {
    Autopilot,
    GroundVehicle,
}

impl Shell {
    fn local_s(&self) -> f64 {
        self.t0.elapsed().as_secs_f64()
    }

    /// Messages received on a link from `from` (None: serial); each is checked against the
    /// link's pinned sources first (spoofed ones are counted, logged now and then, and dropped;
    /// a second claimant of the autopilot before the handshake ends it with a clear reason). The
    /// autopilot link learns its peer from the autopilot's first message (udpin).
    fn receive(
        &mut self,
        side: LinkSide,
        link: Option<&mut Link>,
        from: Option<std::net::SocketAddr>,
        msgs: &mut Vec<(MavHeader, MavMessage)>,
    ) {
        let local = self.local_s();
        let mut link = link;
        for (h, m) in msgs.drain(..) {
            let sender = classify(&h, self.ap_sysid, self.gv_sysid);
            let before_handshake = self.node.before_handshake();
            let pins = match side {
                LinkSide::Autopilot => &mut self.ap_pins,
                LinkSide::GroundVehicle => &mut self.gv_pins,
            };
            match pins.check(local, sender, from, before_handshake) {
                PinVerdict::Accept => {}
                PinVerdict::Spoofed { log } => {
                    self.counters.spoofed += 1;
                    if let Some(line) = log {
                        let t = self.node.autopilot_time_s(local).unwrap_or(0.0);
                        self.out.records.push((t, event("spoofed", line)));
                    }
                    continue;
                }
                PinVerdict::Conflict { message, .. } => {
                    self.counters.spoofed += 1;
                    self.node.refuse_flight(local, message, &mut self.out);
                    continue;
                }
            }
            if let (Some(sg), Sender::Autopilot) = (self.signing.as_mut(), sender) {
                sg.monitor.on_autopilot_accepted();
            }
            if let (Some(l), Some(addr), Sender::Autopilot) = (link.as_deref_mut(), from, sender) {
                if l.peer().is_none() {
                    l.set_peer(addr);
                }
            }
            self.node.on_message(local, &h, &m, &mut self.out);
        }
    }

    /// Takes a link's signing rejections: a rate-limited `signing` event, and the refusal to
    /// fly when the autopilot signs with another key.
    fn signing_checks(&mut self, link: Option<&mut Link>) {
        let local = self.local_s();
        let Some(sg) = self.signing.as_mut() else {
            return;
        };
        if let Some(s) = link.and_then(Link::signing_mut) {
            for r in s.rejections.drain(..) {
                sg.monitor.on_rejection(r);
            }
        }
        let t = self.node.autopilot_time_s(local).unwrap_or(0.0);
        if let Some(line) = sg.monitor.log_line(local) {
            self.out.records.push((t, event("signing", line)));
        }
        if let Some(line) = sg.monitor.unsigned_warning() {
            self.out.records.push((t, event("signing", line)));
        }
        if let Some(why) = sg.monitor.refusal(&sg.key_file) {
            self.node.refuse_flight(local, why, &mut self.out);
        }
    }

    /// Persists the signing timestamp ahead of use when due (see [`TimestampReserve`]).
    fn persist_signing_timestamp(&mut self) {
        let Some(sg) = self.signing.as_mut() else {
            return;
        };
        let Some(next) = self.encoder.next_signing_ticks() else {
            return;
        };
        if let Some(ticks) = sg.reserve.due(next) {
            match super::signing::write_timestamp(&sg.timestamp_file, ticks) {
                Ok(()) => sg.reserve.confirm(ticks),
                Err(e) if !sg.persist_failed => {
                    sg.persist_failed = true;
                    let t = self.node.autopilot_time_s(self.t0.elapsed().as_secs_f64());
                    self.out.records.push((
                        t.unwrap_or(0.0),
                        event(
                            "signing",
                            format!(
                                "MAVLink signing: cannot persist the timestamp to `{}`: {e} (a restart within a minute may reuse timestamps)",
                                sg.timestamp_file.display()
                            ),
                        ),
                    ));
                }
                Err(_) => {}
            }
        }
    }

    /// Takes the camera results that arrived since the last tick.
    fn poll_vision(&mut self) {
        let local = self.local_s();
        let Some(w) = self.vision.as_ref() else {
            return;
        };
        let mut events = vec![];
        while let Some(ev) = w.try_recv() {
            events.push(ev);
        }
        let t = self.node.autopilot_time_s(local).unwrap_or(0.0);
        for ev in events {
            match ev {
                VisionEvent::Output(out, timing) => {
                    self.node.on_vision_frame(&out.status);
                    if let Some(m) = out.measurement {
                        self.node.on_vision(m);
                        self.latency.taken(timing, Instant::now());
                    }
                }
                VisionEvent::Source(e) => self
                    .out
                    .records
                    .push((t, event("camera", format!("camera source: {e}")))),
                VisionEvent::SourceNotice(text) => {
                    self.out.records.push((t, event("camera_open", text)))
                }
                VisionEvent::Stalled { t_s } => self.out.records.push((
                    t,
                    event("camera_stalled", format!("no camera frame at {t_s:.2} s")),
                )),
            }
        }
    }

    /// One control tick of the node; the wall time it took goes into its replan records.
    fn tick(&mut self) {
        self.poll_vision();
        let local = self.local_s();
        let t = Instant::now();
        self.node.tick(local, &mut self.out);
        let us = t.elapsed().as_secs_f64() * 1e6;
        for (_, r) in self.out.records.iter_mut() {
            if let Record::Plan(p) = r {
                p.solve_time_us = us;
            }
        }
        // The view gate's prior: the platform estimate now.
        if let (Some(w), Some(now)) = (self.vision.as_ref(), self.node.autopilot_time_s(local)) {
            w.push_prior(self.node.platform_prior_at(now));
        }
        if let Some(w) = self.vision.as_ref() {
            w.push_demand(self.node.vision_demand());
        }
    }

    /// Sends what the node asked, writes its records, shares poses and the clock offset.
    async fn drain(&mut self, link: &mut Link) {
        if self.signing.is_some() {
            self.encoder.set_signing_clock(super::signing::now_ticks());
            self.persist_signing_timestamp();
        }
        for msg in std::mem::take(&mut self.out.messages) {
            match self.encoder.encode(&msg) {
                Ok(bytes) => match link.send(bytes).await {
                    Ok(()) => {
                        self.counters.sent += 1;
                        if matches!(msg, MavMessage::SET_ATTITUDE_TARGET(_)) {
                            self.latency
                                .setpoint_sent(Instant::now(), &mut self.latency_out);
                        }
                    }
                    Err(_) => self.counters.send_errors += 1,
                },
                Err(_) => self.counters.send_errors += 1,
            }
        }
        if !self.latency_out.is_empty() {
            let t = self
                .node
                .autopilot_time_s(self.t0.elapsed().as_secs_f64())
                .unwrap_or(0.0);
            for r in self.latency_out.drain(..) {
                let _ = self.log.write_record(t, &Record::Latency(r));
            }
        }
        for (t, r) in self.out.records.drain(..) {
            match &r {
                Record::Event(e) => tracing::info!(kind = e.kind.as_str(), "{}", e.message),
                Record::Fsm(f) => tracing::info!("{t:.3} s: {} -> {}: {}", f.from, f.to, f.reason),
                _ => {}
            }
            let _ = self.log.write_record(t, &r);
        }
        if let Some((o, r)) = self.node.clock_model() {
            self.shared_clock[0].store(o.to_bits(), Ordering::Relaxed);
            self.shared_clock[1].store(r.to_bits(), Ordering::Relaxed);
        }
        if let Some(w) = self.vision.as_ref() {
            for p in self.out.poses.drain(..) {
                w.push_pose(p);
            }
        } else {
            self.out.poses.clear();
        }
    }

    fn stop(&mut self, why: StopRequest) {
        let local = self.local_s();
        self.node.stop(local, why, &mut self.out);
    }
}

fn event(kind: &str, message: String) -> Record {
    Record::Event(crate::log::records::EventRecord {
        kind: kind.to_string(),
        message,
    })
}

async fn open_link(which: &'static str, url: &str) -> Result<Link, AppError> {
    let err = |message: String| AppError::Link {
        which,
        url: url.to_string(),
        message,
    };
    let parsed = LinkUrl::parse(url).map_err(|e| err(e.to_string()))?;
    Link::open(&parsed)
        .await
        .map_err(|e: LinkError| err(e.to_string()))
}

/// The pinned sources of the autopilot's link and of the ground vehicle's own link (when it
/// has one): the addresses the params name, else on a `udpout:` link the link's peer for the
/// autopilot, else learned from the first message.
fn pins_for(
    params: &Params,
    ap_url: &LinkUrl,
    gv_url: Option<&LinkUrl>,
) -> Result<(SourcePins, SourcePins), AppError> {
    let a = &params.app;
    let spec = |which: &'static str, key: &str, text: &str| {
        PeerSpec::parse(text).map_err(|e| AppError::Link {
            which,
            url: key.to_string(),
            message: e.to_string(),
        })
    };
    let udpout = |url: Option<&LinkUrl>| match url {
        Some(LinkUrl::UdpOut(addr)) => Some(PeerSpec::Addr(*addr)),
        _ => None,
    };
    let ap_named = spec("autopilot", "app.autopilot_peer", &a.autopilot_peer)?;
    let gv_named = spec(
        "ground vehicle",
        "app.ground_vehicle_peer",
        &a.ground_vehicle_peer,
    )?;
    let ap_pins = SourcePins::new(
        a.autopilot_sysid,
        ap_named.or(udpout(Some(ap_url))),
        a.ground_vehicle_sysid,
        if gv_url.is_some() { None } else { gv_named },
    );
    let gv_pins = SourcePins::new(
        a.autopilot_sysid,
        None,
        a.ground_vehicle_sysid,
        gv_named.or(udpout(gv_url)),
    );
    Ok((ap_pins, gv_pins))
}

/// Receives on an optional link (a link that is not there never yields).
async fn recv_on(
    link: Option<&mut Link>,
    msgs: &mut Vec<(MavHeader, MavMessage)>,
    counters: &mut LinkCounters,
) -> Result<Option<std::net::SocketAddr>, LinkError> {
    match link {
        Some(l) => l.recv(msgs, counters).await,
        None => std::future::pending().await,
    }
}

/// Flies one mission. Returns the report on every flight outcome; errors only for setup.
pub async fn fly(opts: FlyOptions) -> Result<FlyReport, AppError> {
    let params = opts.params.clone();
    let mut autopilot = open_link("autopilot", &params.app.autopilot).await?;
    let gv_url = params.app.ground_vehicle_link.trim();
    let mut ground = if gv_url.is_empty() || gv_url == params.app.autopilot {
        None
    } else {
        Some(open_link("ground vehicle", gv_url).await?)
    };
    let mut node = CompanionNode::new(&params, opts.variant, TimeBase::Estimated, true)?;
    node.set_limits(NodeLimits {
        wait_s: opts.wait_limit_s,
        flight_s: Some(opts.time_limit_s),
    });
    let shared_clock = Arc::new([
        AtomicU64::new(f64::NAN.to_bits()),
        AtomicU64::new(1f64.to_bits()),
    ]);
    let t0 = Instant::now();
    // The detection thread wakes the loop after each frame: a measurement is used by a tick at
    // once instead of at the next periodic one (up to 1 / control.rate_hz later).
    let vision_wake = Arc::new(tokio::sync::Notify::new());
    let vision = if params.camera.source == "none" {
        None
    } else {
        let model = shared_clock.clone();
        let clock: crate::vision::source::Clock = Arc::new(move || {
            let o = f64::from_bits(model[0].load(Ordering::Relaxed));
            let r = f64::from_bits(model[1].load(Ordering::Relaxed));
            r * (t0.elapsed().as_secs_f64() - o)
        });
        let source =
            crate::vision::source::open_live(&params.camera, clock.clone()).map_err(|e| {
                AppError::Camera {
                    source_url: params.camera.source.clone(),
                    message: e.to_string(),
                }
            })?;
        Some(
            VisionWorker::spawn_with_waker(&params, source, clock, {
                let n = vision_wake.clone();
                Some(Arc::new(move || n.notify_one()))
            })
            .map_err(|e| AppError::Camera {
                source_url: params.camera.source.clone(),
                message: e.to_string(),
            })?,
        )
    };
    let log = FlightLog::create(&opts.log_path)?;
    let (ap_pins, gv_pins) = pins_for(&params, autopilot.url(), ground.as_ref().map(Link::url))?;
    let (encoder, signing) = if params.app.signing_key_file.is_empty() {
        (MavEncoder::new(params.app.own_sysid), None)
    } else {
        let setup = super::signing::load(
            &params.app.signing_key_file,
            &params.app.signing_timestamp_file,
        )?;
        let verifier =
            || InboundSigning::new(SigningVerifier::new(setup.key.clone(), setup.start_ticks));
        autopilot.set_signing(verifier());
        if let Some(g) = ground.as_mut() {
            g.set_signing(verifier());
        }
        let signer = Signer::new(
            setup.key.clone(),
            params.app.signing_link_id,
            setup.start_ticks,
        );
        tracing::info!(
            "MAVLink signing on: key from `{}`, timestamp kept in `{}`",
            setup.key_file,
            setup.timestamp_file.display()
        );
        (
            MavEncoder::with_signer(params.app.own_sysid, signer),
            Some(ShellSigning {
                monitor: SigningMonitor::new(params.app.autopilot_sysid),
                reserve: TimestampReserve::new(),
                timestamp_file: setup.timestamp_file,
                key_file: setup.key_file,
                persist_failed: false,
            }),
        )
    };
    let mut sh = Shell {
        node,
        out: NodeOutput::default(),
        encoder,
        counters: LinkCounters::default(),
        t0,
        log,
        vision,
        shared_clock,
        ap_sysid: params.app.autopilot_sysid,
        gv_sysid: params.app.ground_vehicle_sysid,
        ap_pins,
        gv_pins,
        signing,
        latency: LatencyTracker::new(),
        latency_out: Vec::with_capacity(16),
    };
    // The first reserve before anything is signed.
    sh.persist_signing_timestamp();
    let period = Duration::from_secs_f64(1.0 / params.control.rate_hz);
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut log_flush = tokio::time::interval(Duration::from_secs(1));
    let mut msgs = Vec::with_capacity(64);
    let mut gv_msgs = Vec::with_capacity(16);
    let mut gv_counters = LinkCounters::default();
    let mut sigterm = signal_term();
    while !sh.node.is_done() {
        tokio::select! {
            r = autopilot.recv(&mut msgs, &mut sh.counters) => {
                if let Ok(from) = r {
                    sh.receive(LinkSide::Autopilot, Some(&mut autopilot), from, &mut msgs);
                } else {
                    msgs.clear();
                }
                sh.signing_checks(Some(&mut autopilot));
            }
            r = recv_on(ground.as_mut(), &mut gv_msgs, &mut gv_counters) => {
                if let Ok(from) = r {
                    // The ground vehicle's own link carries only the ground vehicle: anything
                    // else on it is counted as foreign and dropped.
                    let gv = sh.gv_sysid;
                    let before = gv_msgs.len();
                    gv_msgs.retain(|(h, _)| h.system_id == u32::from(gv));
                    gv_counters.foreign += (before - gv_msgs.len()) as u64;
                    sh.receive(LinkSide::GroundVehicle, None, from, &mut gv_msgs);
                } else {
                    gv_msgs.clear();
                }
                sh.signing_checks(ground.as_mut());
            }
            _ = tick.tick() => sh.tick(),
            _ = vision_wake.notified() => sh.tick(),
            _ = log_flush.tick() => { let _ = sh.log.flush(); }
            _ = tokio::signal::ctrl_c() => sh.stop(StopRequest::Interrupt),
            _ = sigterm.recv() => sh.stop(StopRequest::Terminate),
        }
        sh.drain(&mut autopilot).await;
    }
    // The last timestamp used (below the reserve persisted ahead; a restart starts 1 s above).
    if let (Some(sg), Some(next)) = (sh.signing.as_ref(), sh.encoder.next_signing_ticks()) {
        if let Err(e) = super::signing::write_timestamp(&sg.timestamp_file, next) {
            tracing::warn!(
                "MAVLink signing: cannot persist the timestamp to `{}`: {e}",
                sg.timestamp_file.display()
            );
        }
    }
    let status = sh.node.status().clone();
    let mut link = sh.counters;
    link.datagrams += gv_counters.datagrams;
    link.messages += gv_counters.messages;
    link.garbage_datagrams += gv_counters.garbage_datagrams;
    link.unsigned_rejected += gv_counters.unsigned_rejected;
    link.bad_signature += gv_counters.bad_signature;
    link.replayed += gv_counters.replayed;
    link.unsigned_allowed += gv_counters.unsigned_allowed;
    link.foreign = status.foreign_messages + gv_counters.foreign;
    let end = status
        .end
        .as_ref()
        .map_or(FlyEnd::NoAutopilot, FlyEnd::from);
    let landing_time_s = match (status.first_detection_s, status.end_s) {
        (Some(a), Some(b)) if end == FlyEnd::Landed => Some(b - a),
        _ => None,
    };
    let vision_latency = sh.latency.summary();
    if let Some(l) = vision_latency {
        let line = format!(
            "camera frame to setpoint: {} frames, median {:.2} ms, p99 {:.2} ms, max {:.2} ms",
            l.frames, l.p50_ms, l.p99_ms, l.max_ms
        );
        tracing::info!(kind = "latency", "{line}");
        let t = sh.node.autopilot_time_s(t0.elapsed().as_secs_f64());
        let _ = sh
            .log
            .write_record(t.unwrap_or(0.0), &event("latency", line));
    }
    let report = FlyReport {
        end,
        landing_time_s,
        status,
        link,
        log: opts.log_path.clone(),
        vision_latency,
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
