//! `dynland-sitl`: the networked simulator. Plays PX4 SITL (MAVLink over UDP), the ground
//! vehicle (its own MAVLink system) and the camera (TCP frame stream) towards the app, in real
//! time (or scaled by `--speed`), and prints the outcome when the scenario ends or on
//! SIGINT / SIGTERM.
//!
//! This file is the thin shell: it alone reads the clock and does I/O. The world
//! ([`dynland_sitl::World`]) and the autopilot ([`dynland_sitl::px4::Px4Emulator`]) are pure.

use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::{Parser, ValueEnum};
use dynland_sitl::link::{LinkError, UdpLink};
use dynland_sitl::px4::{OffboardLossAction, Px4Config, Px4Event, RoverConfig};
use dynland_sitl::{Outcome, Scenario, StepOutput, StepperConfig, World, WorldStepper};
use mavlink::dialects::common::MavMessage;
use serde_json::json;

/// Where the ground vehicle's MAVLink goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum RoverLink {
    /// On the offboard link (with the autopilot), as one radio / one UDP port for the app.
    Offboard,
    /// On the GCS link.
    Gcs,
    /// On both.
    Both,
    /// Not sent.
    None,
}

/// The offboard-loss failsafe action (PX4's COM_OBL_RC_ACT).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum LossAction {
    /// AUTO.LOITER.
    Hold,
    /// AUTO.LAND.
    Land,
}

/// dynland-sitl: PX4 SITL-like simulator of a quadrotor landing on a moving ground vehicle.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    /// Scenario file (TOML), e.g. params/scenarios/moving.toml.
    #[arg(long)]
    scenario: PathBuf,
    /// Seed of every random number (turbulence, GPS noise, camera noise).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Simulated seconds per wall-clock second.
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Print the outcome as one JSON object (stdout).
    #[arg(long)]
    json: bool,
    /// Print only the ready line and errors on stderr (no event lines), for parents that do
    /// not drain stderr.
    #[arg(long)]
    quiet: bool,
    /// Overrides the scenario's time limit, simulated s.
    #[arg(long)]
    time_limit_s: Option<f64>,
    /// Offboard link: UDP port on 127.0.0.1 it sends to (PX4: 14540; 0 = only answer senders).
    #[arg(long, default_value_t = 14540)]
    offboard_port: u16,
    /// Offboard link: local UDP port (PX4: 14580; 0 = a free port, printed at start).
    #[arg(long, default_value_t = 14580)]
    offboard_local_port: u16,
    /// GCS link: UDP port on 127.0.0.1 it sends to (PX4: 14550; 0 = only answer senders).
    #[arg(long, default_value_t = 14550)]
    gcs_port: u16,
    /// GCS link: local UDP port (PX4: 18570; 0 = a free port).
    #[arg(long, default_value_t = 18570)]
    gcs_local_port: u16,
    /// No GCS link.
    #[arg(long)]
    no_gcs: bool,
    /// Camera frame stream: TCP port on 127.0.0.1 (0 = a free port).
    #[arg(long, default_value_t = 5601)]
    camera_port: u16,
    /// No camera stream.
    #[arg(long)]
    no_camera: bool,
    /// Camera model (TOML: width_px, height_px, fps_hz, fx_px, ..., see sitl/README.md);
    /// default: the scenario's `[camera]`, else 640 x 480 at 30 fps, fx = fy = 460 px,
    /// pitched down 20 degrees.
    #[arg(long)]
    camera_config: Option<PathBuf>,
    /// Where the ground vehicle's MAVLink (HEARTBEAT, GLOBAL_POSITION_INT) goes.
    #[arg(long, value_enum, default_value_t = RoverLink::Offboard)]
    rover_link: RoverLink,
    /// MAVLink system id of the ground vehicle.
    #[arg(long, default_value_t = 2)]
    rover_sysid: u8,
    /// Offboard-loss failsafe action (COM_OBL_RC_ACT).
    #[arg(long, value_enum, default_value_t = LossAction::Hold)]
    offboard_loss: LossAction,
    /// Offboard-loss timeout, s (COM_OF_LOSS_T).
    #[arg(long, default_value_t = 1.0)]
    offboard_loss_timeout_s: f64,
    /// Boot time before PX4's pre-arm checks pass, simulated s: until then HEARTBEAT says
    /// UNINIT and arming is TEMPORARILY_REJECTED (PX4 SIH: about 3-5 s; 0: ready at once).
    #[arg(long, default_value_t = 3.0)]
    ready_after_s: f64,
    /// Rate of LOCAL_POSITION_NED, ATTITUDE_QUATERNION and ATTITUDE, Hz (default: PX4's
    /// onboard-link rates, 30, 50 and 145 Hz; SET_MESSAGE_INTERVAL changes them at run time).
    #[arg(long)]
    telemetry_hz: Option<f64>,
    /// Simulated seconds the links stay up after the outcome is decided (landed, crashed,
    /// timed out) before the process exits.
    #[arg(long, default_value_t = 1.0)]
    linger_s: f64,
    /// Emulates an autopilot whose position estimate jumps (a glitch, or an estimator reset
    /// without a counter): from this simulated time on, the LOCAL_POSITION_NED sent on the
    /// offboard link says the vehicle is `--position-glitch-up-m` higher, for
    /// `--position-glitch-s` (the world, the GCS link and the PX4 emulation are unchanged).
    #[arg(long)]
    position_glitch_at_s: Option<f64>,
    /// Height added by the glitch, m.
    #[arg(long, default_value_t = 3.0)]
    position_glitch_up_m: f64,
    /// Duration of the glitch, simulated s.
    #[arg(long, default_value_t = 0.2)]
    position_glitch_s: f64,
    /// MAVLink 2 signing as PX4 v1.17 with a key provisioned and MAV_SIGN_CFG = 2: every link
    /// signs all it sends (the ground vehicle's messages too) and ignores unsigned messages
    /// (except RADIO_STATUS, ADSB_VEHICLE, COLLISION), badly signed and replayed ones. The file:
    /// one line, 64 hex digits (the raw key, optionally after `hex:`) or a passphrase (its
    /// SHA-256, as MAVProxy's `signing setup`; optionally after `passphrase:`).
    #[arg(long)]
    signing_key: Option<PathBuf>,
    /// Rate of the shell's loop (autopilot tick; the physics substeps at the scenario's rate
    /// inside each step), Hz.
    #[arg(long, default_value_t = 500.0)]
    tick_hz: f64,
    /// Be real PX4 SITL's simulator (jMAVSim's and Gazebo Classic's role): listen on
    /// `--px4-sim-port` for PX4's `simulator_mavlink`, send it HIL_SENSOR / HIL_GPS /
    /// HIL_STATE_QUATERNION and fly its HIL_ACTUATOR_CONTROLS at motor level, in lockstep. The
    /// PX4 emulation is off: PX4 itself talks to the app. The ground vehicle's MAVLink goes to
    /// 127.0.0.1:`--offboard-port` from a free port; the camera stream is unchanged; no GCS link.
    /// The scenario needs a `[sensors]` section.
    #[arg(long)]
    px4_sim: bool,
    /// TCP port PX4's simulator_mavlink connects to (PX4 instance N: 4560 + N).
    #[arg(long, default_value_t = 4560)]
    px4_sim_port: u16,
    /// How long to wait for PX4 to connect, wall s.
    #[arg(long, default_value_t = 120.0)]
    px4_connect_timeout_s: f64,
    /// In lockstep, how long to wait for PX4's answer to a step before stepping on (counted as
    /// a miss; PX4 gone for 10 s ends the run), wall ms.
    #[arg(long, default_value_t = 500)]
    px4_answer_timeout_ms: u64,
}

/// Largest lag behind the wall clock that is caught up by running faster.
const MAX_LAG: Duration = Duration::from_millis(100);

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq)]
enum End {
    Outcome(Outcome),
    Interrupted,
    /// `--px4-sim`: PX4 closed the connection or stopped answering.
    Px4Gone,
}

fn loopback(port: u16) -> SocketAddr {
    SocketAddr::V4(SocketAddrV4::new(Ipv4Addr::LOCALHOST, port))
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("dynland-sitl: error: {e}");
            ExitCode::from(2)
        }
    }
}

/// A failure that ends the process with exit code 2.
#[derive(Debug, thiserror::Error)]
enum RunError {
    #[error(transparent)]
    Scenario(#[from] dynland_sitl::ScenarioError),
    #[error(transparent)]
    World(#[from] dynland_sitl::SitlError),
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error(transparent)]
    Stepper(#[from] dynland_sitl::StepperError),
    #[error(transparent)]
    SigningKey(#[from] dynland_sitl::link::signing::KeyFileError),
    #[error("{0}")]
    Usage(String),
    #[error(transparent)]
    Camera(#[from] camera::CameraShellError),
    #[error("cannot install the signal handler: {0}")]
    Signal(#[from] ctrlc::Error),
}

fn run(cli: &Cli) -> Result<ExitCode, RunError> {
    if !(cli.speed.is_finite() && cli.speed > 0.0 && cli.speed <= 1000.0) {
        return Err(RunError::Usage(format!(
            "--speed {} must be in (0, 1000]",
            cli.speed
        )));
    }
    if !(cli.tick_hz.is_finite() && (50.0..=5000.0).contains(&cli.tick_hz)) {
        return Err(RunError::Usage(format!(
            "--tick-hz {} must be in [50, 5000]",
            cli.tick_hz
        )));
    }
    if !(cli.linger_s.is_finite() && cli.linger_s >= 0.0) {
        return Err(RunError::Usage(format!(
            "--linger-s {} must be >= 0",
            cli.linger_s
        )));
    }
    let mut scenario = Scenario::load(&cli.scenario)?;
    if let Some(t) = cli.time_limit_s {
        scenario.limits.time_limit_s = t;
    }
    let scenario_camera = scenario.camera.clone();
    let camera_cfg = if cli.no_camera {
        None
    } else {
        Some(match (&cli.camera_config, &scenario_camera) {
            (None, Some(c)) => c.clone(),
            (path, _) => camera::load_config(path.as_deref())?,
        })
    };
    let mut px4_cfg = Px4Config {
        offboard_loss_action: match cli.offboard_loss {
            LossAction::Hold => OffboardLossAction::Hold,
            LossAction::Land => OffboardLossAction::Land,
        },
        offboard_loss_timeout_s: cli.offboard_loss_timeout_s,
        ready_after_s: cli.ready_after_s,
        ..Px4Config::default()
    };
    if let Some(hz) = cli.telemetry_hz {
        px4_cfg.rates.local_position_ned_hz = hz;
        px4_cfg.rates.attitude_quaternion_hz = hz;
        px4_cfg.rates.attitude_hz = hz;
    }
    let mut sim = WorldStepper::new(
        &scenario,
        cli.seed,
        &StepperConfig {
            px4: px4_cfg,
            px4_hover_from_world: true,
            rover: RoverConfig {
                system_id: cli.rover_sysid,
                ..RoverConfig::default()
            },
            camera: camera_cfg.clone(),
            external_autopilot: cli.px4_sim,
        },
    )?;
    if cli.px4_sim {
        return px4_sim::run(cli, sim, camera_cfg.as_ref());
    }

    let peer = |port: u16| (port != 0).then(|| loopback(port));
    let mut offboard = UdpLink::bind(
        "offboard",
        loopback(cli.offboard_local_port),
        peer(cli.offboard_port),
    )?;
    let mut gcs = if cli.no_gcs {
        None
    } else {
        Some(UdpLink::bind(
            "gcs",
            loopback(cli.gcs_local_port),
            peer(cli.gcs_port),
        )?)
    };
    if let Some(path) = &cli.signing_key {
        let key = dynland_sitl::link::signing::read_key_file(path)?;
        // PX4 SITL: the GCS link is MAVLink instance 0, the offboard one 1.
        offboard.set_signing(dynland_sitl::link::signing::LinkSigning::new(key, 1));
        if let Some(g) = gcs.as_mut() {
            g.set_signing(dynland_sitl::link::signing::LinkSigning::new(key, 0));
        }
    }
    let mut camera = start_camera(cli, camera_cfg.as_ref(), &sim)?;
    let stop = stop_on_signal()?;

    let ready = json!({
        "event": "ready",
        "scenario": scenario.name,
        "seed": cli.seed,
        "speed": cli.speed,
        "offboard_local_port": offboard.local_addr()?.port(),
        "offboard_peer": offboard.peer().map(|a| a.to_string()),
        "gcs_local_port": match &gcs { Some(g) => Some(g.local_addr()?.port()), None => None },
        "gcs_peer": gcs.as_ref().and_then(|g| g.peer()).map(|a| a.to_string()),
        "camera_port": camera.as_ref().map(|c| c.local_addr().port()),
        "autopilot_sysid": px4_cfg.system_id,
        "rover_sysid": cli.rover_sysid,
        "hover_thrust": sim.world().hover_thrust_norm(),
        "signing": cli.signing_key.is_some(),
    });
    eprintln!("{ready}");

    let dt = 1.0 / cli.tick_hz;
    let mut pacer = Pacer::start();
    let mut rx = Vec::new();
    let mut ending: Option<f64> = None;
    let mut lag_events = 0u64;
    let mut step = StepOutput::default();
    let end = loop {
        if stop.load(Ordering::SeqCst) {
            break End::Interrupted;
        }
        let now = sim.time_s();

        // Receive and answer on the link each message came from.
        rx.clear();
        offboard.recv_all(&mut rx)?;
        for (h, m) in &rx {
            for (oh, om) in sim.handle(h, m) {
                if !cli.quiet {
                    log_ack(now, h, &om);
                }
                offboard.send(oh, &om)?;
            }
        }
        if let Some(g) = gcs.as_mut() {
            rx.clear();
            g.recv_all(&mut rx)?;
            for (h, m) in &rx {
                for (oh, om) in sim.handle(h, m) {
                    if !cli.quiet {
                        log_ack(now, h, &om);
                    }
                    g.send(oh, &om)?;
                }
            }
        }

        sim.step(dt, &mut step)?;
        let now = sim.time_s();
        for ev in &step.events {
            if !cli.quiet {
                log_event(ev);
            }
        }
        let glitch = cli
            .position_glitch_at_s
            .is_some_and(|t0| now >= t0 && now < t0 + cli.position_glitch_s);
        for (oh, om) in &step.autopilot {
            match om {
                MavMessage::LOCAL_POSITION_NED(p) if glitch => {
                    let mut p = p.clone();
                    p.z -= cli.position_glitch_up_m as f32;
                    offboard.send(*oh, &MavMessage::LOCAL_POSITION_NED(p))?;
                }
                _ => offboard.send(*oh, om)?,
            }
            if let Some(g) = gcs.as_mut() {
                g.send(*oh, om)?;
            }
        }
        for (oh, om) in &step.rover {
            if matches!(cli.rover_link, RoverLink::Offboard | RoverLink::Both) {
                offboard.send(*oh, om)?;
            }
            if matches!(cli.rover_link, RoverLink::Gcs | RoverLink::Both) {
                if let Some(g) = gcs.as_mut() {
                    g.send(*oh, om)?;
                }
            }
        }
        if let (Some(c), Some(f)) = (camera.as_mut(), step.frame.as_ref()) {
            c.publish(f);
        }

        // The outcome is latched by the world; the links stay up for `--linger-s` more so
        // that the app sees the touchdown and can disarm.
        if let Some(o) = lingered(&sim, &mut ending, cli.linger_s) {
            break End::Outcome(o);
        }
        if let Some(behind) = pacer.pace(now, cli.speed) {
            lag_events += 1;
            if lag_events <= 10 && !cli.quiet {
                eprintln!(
                    "{}",
                    json!({"event": "lag", "t_s": now, "behind_s": behind.as_secs_f64()})
                );
            }
        }
    };

    let sim_time_s = sim.time_s();
    let report = outcome_json(&end, sim.world(), cli.seed, sim_time_s);
    if cli.json {
        println!("{report}");
    } else {
        println!("{}", outcome_text(&end, sim.world(), sim_time_s));
    }
    Ok(match end {
        End::Outcome(o) if o.is_landed() => ExitCode::SUCCESS,
        End::Interrupted => ExitCode::SUCCESS,
        End::Outcome(_) | End::Px4Gone => ExitCode::from(1),
    })
}

/// The camera's server and render thread, when the run has a camera and the world a scene.
fn start_camera(
    cli: &Cli,
    cfg: Option<&dynland_sitl::camera::CameraConfig>,
    sim: &WorldStepper,
) -> Result<Option<camera::CameraShell>, RunError> {
    Ok(match (cfg, sim.scene()) {
        (Some(cfg), Some(scene)) => Some(camera::CameraShell::start(
            loopback(cli.camera_port),
            cfg,
            scene,
            cli.seed,
        )?),
        _ => None,
    })
}

/// A flag SIGINT and SIGTERM set.
fn stop_on_signal() -> Result<Arc<AtomicBool>, RunError> {
    let stop = Arc::new(AtomicBool::new(false));
    let s2 = Arc::clone(&stop);
    ctrlc::set_handler(move || s2.store(true, Ordering::SeqCst))?;
    Ok(stop)
}

/// The outcome once the world decided it and `linger_s` of simulated time have passed since
/// (`ending` holds when that will be).
fn lingered(sim: &WorldStepper, ending: &mut Option<f64>, linger_s: f64) -> Option<Outcome> {
    let o = sim.world().outcome()?;
    let now = sim.time_s();
    let t_end = *ending.get_or_insert(now + linger_s);
    (now + 1e-9 >= t_end).then_some(o)
}

/// Paces simulated time at `speed` times the wall clock. When the loop falls behind by more than
/// MAX_LAG (an overloaded machine), the wall reference is moved instead of running a burst: the
/// app sees a pause, never compressed time.
struct Pacer {
    wall0: Instant,
    shift: Duration,
}

impl Pacer {
    fn start() -> Self {
        Self {
            wall0: Instant::now(),
            shift: Duration::ZERO,
        }
    }

    /// Sleeps until simulated `now_s` is due; how far behind it was when it moved the
    /// reference.
    fn pace(&mut self, now_s: f64, speed: f64) -> Option<Duration> {
        let target = Duration::from_secs_f64(now_s / speed) + self.shift;
        let elapsed = self.wall0.elapsed();
        if target > elapsed {
            std::thread::sleep(target - elapsed);
            None
        } else if elapsed - target > MAX_LAG {
            self.shift += elapsed - target;
            Some(elapsed - target)
        } else {
            None
        }
    }
}

/// Logs every command answered (one JSON line on stderr).
fn log_ack(now: f64, from: &mavlink::MavHeader, reply: &mavlink::dialects::common::MavMessage) {
    if let mavlink::dialects::common::MavMessage::COMMAND_ACK(a) = reply {
        let line = json!({
            "event": "command",
            "t_s": now,
            "from_sysid": from.system_id,
            "command": format!("{:?}", a.command),
            "result": format!("{:?}", a.result),
        });
        eprintln!("{line}");
    }
}

fn log_event(ev: &Px4Event) {
    let line = match ev {
        Px4Event::Armed { t_s } => json!({"event": "armed", "t_s": t_s}),
        Px4Event::Disarmed { t_s } => json!({"event": "disarmed", "t_s": t_s}),
        Px4Event::ModeChanged { t_s, mode } => {
            json!({"event": "mode", "t_s": t_s, "mode": mode.name()})
        }
        Px4Event::OffboardLost { t_s, to } => {
            json!({"event": "offboard_lost", "t_s": t_s, "to": to.name()})
        }
    };
    eprintln!("{line}");
}

fn outcome_name(end: &End) -> &'static str {
    match end {
        End::Outcome(Outcome::Landed(_)) => "landed",
        End::Outcome(Outcome::Crashed { .. }) => "crashed",
        End::Outcome(Outcome::TimedOut { .. }) => "timeout",
        End::Interrupted => "interrupted",
        End::Px4Gone => "px4_gone",
    }
}

fn outcome_json(end: &End, world: &World, seed: u64, sim_time_s: f64) -> serde_json::Value {
    let (touchdown, crash_reason) = match end {
        End::Outcome(Outcome::Landed(t)) => (Some(*t), None),
        End::Outcome(Outcome::Crashed {
            reason, touchdown, ..
        }) => (*touchdown, Some(format!("{reason:?}"))),
        _ => (None, None),
    };
    let outcome_t_s = match end {
        End::Outcome(Outcome::Landed(t)) => Some(t.t_s),
        End::Outcome(Outcome::Crashed { t_s, .. }) | End::Outcome(Outcome::TimedOut { t_s }) => {
            Some(*t_s)
        }
        End::Interrupted | End::Px4Gone => None,
    };
    json!({
        "outcome": outcome_name(end),
        "outcome_t_s": outcome_t_s,
        "crash_reason": crash_reason,
        "scenario": world.scenario().name,
        "seed": seed,
        "sim_time_s": sim_time_s,
        "first_tag_visible_s": world.first_tag_visible_s(),
        "first_liftoff_s": world.first_liftoff_s(),
        "maneuver_start_s": world.maneuver_start_s(),
        "touchdown_s": touchdown.map(|t| t.t_s),
        "touchdown_error_m": touchdown.map(|t| t.p_err_plat_m.norm()),
        "touchdown_error_plat_m": touchdown.map(|t| [t.p_err_plat_m.x, t.p_err_plat_m.y]),
        "touchdown_rel_speed_mps": touchdown.map(|t| t.v_rel_ned_mps.norm()),
        "touchdown_rel_down_speed_mps": touchdown.map(|t| t.v_rel_down_mps),
        "touchdown_rel_horiz_speed_mps": touchdown.map(|t| t.v_rel_horiz_mps),
        "touchdown_tilt_deg": touchdown.map(|t| t.tilt_rad.to_degrees()),
        "since_first_tag_s": touchdown.and_then(|t| t.since_first_tag_s),
    })
}

fn outcome_text(end: &End, world: &World, sim_time_s: f64) -> String {
    let mut s = format!(
        "outcome: {} at sim t = {:.2} s",
        outcome_name(end),
        sim_time_s
    );
    match end {
        End::Outcome(Outcome::Crashed { reason, .. }) => s.push_str(&format!(" ({reason:?})")),
        End::Outcome(Outcome::Landed(t)) => s.push_str(&format!(
            "; touchdown {:.2} s, error {:.3} m, relative speed {:.2} m/s",
            t.t_s,
            t.p_err_plat_m.norm(),
            t.v_rel_ned_mps.norm()
        )),
        _ => {}
    }
    if let Some(t) = world.first_tag_visible_s() {
        s.push_str(&format!("; first tag visible {t:.2} s"));
    }
    s
}

mod px4_sim {
    //! `--px4-sim`: the shell of the bridge to real PX4 ([`dynland_sitl::px4sim`]): TCP to PX4,
    //! lockstep pacing at `--speed`, the ground vehicle over UDP, the camera as usual.

    use std::sync::atomic::Ordering;
    use std::time::{Duration, Instant};

    use dynland_sitl::link::tcp::SimListener;
    use dynland_sitl::link::UdpLink;
    use dynland_sitl::px4sim::{FromPx4, Px4SimBridge};
    use dynland_sitl::{StepOutput, WorldStepper};
    use mavlink::dialects::common::MavMessage;
    use serde_json::json;

    use super::{loopback, outcome_json, outcome_text, Cli, End, RunError};
    use std::process::ExitCode;

    /// How long PX4 may stay silent in lockstep before the run ends, wall s.
    const PX4_GONE_S: f64 = 10.0;

    /// Runs the world as PX4's simulator until the outcome, SIGINT or PX4 leaving.
    pub fn run(
        cli: &Cli,
        mut sim: WorldStepper,
        camera_cfg: Option<&dynland_sitl::camera::CameraConfig>,
    ) -> Result<ExitCode, RunError> {
        if !(cli.px4_connect_timeout_s.is_finite() && cli.px4_connect_timeout_s > 0.0) {
            return Err(RunError::Usage(format!(
                "--px4-connect-timeout-s {} must be > 0",
                cli.px4_connect_timeout_s
            )));
        }
        let sensors = sim.world().scenario().sensors.clone().ok_or_else(|| {
            RunError::Usage(format!(
                "--px4-sim: scenario {} has no [sensors] section (the vehicle's IMU, magnetometer, \
                 barometer and GPS; at least mag_declination_deg, mag_inclination_deg and \
                 mag_strength_gauss at its origin)",
                cli.scenario.display()
            ))
        })?;
        let mut bridge = Px4SimBridge::new(&sensors, sim.world().geodetic_origin(), cli.seed);
        let listener = SimListener::bind(loopback(cli.px4_sim_port))?;
        let mut rover = UdpLink::bind(
            "ground-vehicle",
            loopback(0),
            (cli.offboard_port != 0).then(|| loopback(cli.offboard_port)),
        )?;
        let mut cam = super::start_camera(cli, camera_cfg, &sim)?;
        let stop = super::stop_on_signal()?;
        let scenario_name = sim.world().scenario().name.clone();
        eprintln!(
            "{}",
            json!({
                "event": "ready",
                "mode": "px4-sim",
                "scenario": scenario_name,
                "seed": cli.seed,
                "speed": cli.speed,
                "px4_sim_port": listener.local_addr()?.port(),
                "rover_local_port": rover.local_addr()?.port(),
                "rover_peer": rover.peer().map(|a| a.to_string()),
                "camera_port": cam.as_ref().map(|c| c.local_addr().port()),
                "rover_sysid": cli.rover_sysid,
                "hover_thrust": sim.world().hover_thrust_norm(),
                "lockstep_step_s": bridge.step_s(),
            })
        );

        // PX4 connects when its simulator_mavlink starts (a few seconds into its boot).
        let t_wait = Instant::now();
        let mut conn = loop {
            if stop.load(Ordering::SeqCst) {
                return finish(cli, &sim, &bridge, End::Interrupted, 0);
            }
            if let Some(c) = listener.accept(Duration::from_millis(100))? {
                break c;
            }
            if t_wait.elapsed().as_secs_f64() > cli.px4_connect_timeout_s {
                return Err(RunError::Usage(format!(
                    "--px4-sim: PX4 did not connect to 127.0.0.1:{} within {} s (is PX4 SITL \
                     started with a non-SIH airframe, PX4_SIMULATOR unset?)",
                    cli.px4_sim_port, cli.px4_connect_timeout_s
                )));
            }
        };
        if !cli.quiet {
            eprintln!(
                "{}",
                json!({"event": "px4_connected", "peer": conn.peer().to_string()})
            );
        }

        let dt = bridge.step_s();
        let answer_wait = Duration::from_millis(cli.px4_answer_timeout_ms.max(1));
        let mut rx = Vec::new();
        let mut out = Vec::new();
        let mut step = StepOutput::default();
        let mut ending: Option<f64> = None;
        let mut misses = 0u64;
        let mut last_answer = Instant::now();
        let mut was_armed = false;
        let mut pacer = super::Pacer::start();
        let end = loop {
            if stop.load(Ordering::SeqCst) {
                break End::Interrupted;
            }
            if conn.closed() {
                break End::Px4Gone;
            }
            // 1. The world one step on, under PX4's last outputs.
            if let Some(a) = bridge.actuators() {
                sim.set_actuators(a.armed, a.motors)?;
                if a.armed != was_armed && !cli.quiet {
                    let ev = if a.armed { "armed" } else { "disarmed" };
                    eprintln!("{}", json!({"event": ev, "t_s": sim.time_s()}));
                }
                was_armed = a.armed;
            }
            sim.step(dt, &mut step)?;
            let now = sim.time_s();
            for (oh, om) in &step.rover {
                rover.send(*oh, om)?;
            }
            if let (Some(c), Some(f)) = (cam.as_mut(), step.frame.as_ref()) {
                c.publish(f);
            }
            // 2. Its sensors to PX4.
            if bridge.connected() {
                out.clear();
                bridge.messages(sim.world(), &mut out);
                for m in &out {
                    let h = bridge.next_header();
                    conn.queue(h, m)?;
                }
                conn.flush()?;
            }
            // 3. PX4's answer: in lockstep, wait for it (PX4's clock stands still meanwhile).
            let lockstep = bridge.in_lockstep();
            let before = bridge.stats().actuators;
            let t_ask = Instant::now();
            loop {
                let wait = if lockstep {
                    answer_wait.saturating_sub(t_ask.elapsed())
                } else {
                    Duration::ZERO
                };
                rx.clear();
                conn.recv(wait, &mut rx)?;
                for (_, m) in &rx {
                    if let FromPx4::StateInterval { interval_s } = bridge.handle(m) {
                        if !cli.quiet {
                            eprintln!(
                                "{}",
                                json!({"event": "px4_state_interval", "interval_s": interval_s})
                            );
                        }
                    }
                    if matches!(m, MavMessage::HEARTBEAT(_)) && !cli.quiet {
                        eprintln!("{}", json!({"event": "px4_heartbeat", "t_s": now}));
                    }
                }
                let answered = bridge.stats().actuators > before;
                if !lockstep || answered || conn.closed() || t_ask.elapsed() >= answer_wait {
                    break;
                }
            }
            if bridge.stats().actuators > before {
                last_answer = Instant::now();
            } else if lockstep {
                misses += 1;
                if misses <= 10 && !cli.quiet {
                    eprintln!("{}", json!({"event": "px4_no_answer", "t_s": now}));
                }
                if last_answer.elapsed().as_secs_f64() > PX4_GONE_S {
                    break End::Px4Gone;
                }
            }

            if let Some(o) = super::lingered(&sim, &mut ending, cli.linger_s) {
                break End::Outcome(o);
            }
            // 4. Pace at `--speed` (lockstep only ever slows it).
            pacer.pace(now, cli.speed);
        };
        finish(cli, &sim, &bridge, end, misses)
    }

    fn finish(
        cli: &Cli,
        sim: &WorldStepper,
        bridge: &Px4SimBridge,
        end: End,
        misses: u64,
    ) -> Result<ExitCode, RunError> {
        let t = sim.time_s();
        let mut report = outcome_json(&end, sim.world(), cli.seed, t);
        if let Some(o) = report.as_object_mut() {
            o.insert("px4_sim".into(), json!(bridge.stats()));
            o.insert("px4_missed_steps".into(), json!(misses));
        }
        if cli.json {
            println!("{report}");
        } else {
            println!("{}", outcome_text(&end, sim.world(), t));
        }
        Ok(match end {
            End::Outcome(o) if o.is_landed() => ExitCode::SUCCESS,
            End::Interrupted => ExitCode::SUCCESS,
            _ => ExitCode::from(1),
        })
    }
}

mod camera {
    //! The camera shell: for every frame the world stepper says is due, when a client is
    //! connected, it hands the poses to a render thread that encodes the `DLF1` frame and
    //! publishes it. A render
    //! thread that is still busy makes the frame be dropped (latest wins): the simulation loop
    //! never waits for the camera.

    use std::net::SocketAddr;
    use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};
    use std::sync::Arc;
    use std::thread;

    use dynland_sitl::camera::{BodyState, CameraConfig, PlatformPose, Renderer, SceneGeometry};
    use dynland_sitl::link::frames::encode_gray8_frame;
    use dynland_sitl::link::{FrameServer, LinkError};
    use dynland_sitl::FrameDue;

    /// What a frame needs, at its exposure time.
    struct Job {
        frame_id: u64,
        t_s: f64,
        body: BodyState,
        platform: PlatformPose,
    }

    /// The camera's server and render thread.
    pub struct CameraShell {
        addr: SocketAddr,
        server: Arc<std::sync::Mutex<FrameServer>>,
        jobs: SyncSender<Job>,
        pub skipped: u64,
    }

    /// Setup failures of the camera.
    #[derive(Debug, thiserror::Error)]
    pub enum CameraShellError {
        /// The frame server.
        #[error(transparent)]
        Link(#[from] LinkError),
        /// The camera model or scene.
        #[error("camera: {0}")]
        Camera(#[from] dynland_sitl::camera::CameraError),
        /// The config file.
        #[error("camera config {path}: {message}")]
        File {
            /// The file.
            path: String,
            /// What went wrong.
            message: String,
        },
        /// The render thread.
        #[error("camera: cannot start the render thread: {0}")]
        Thread(std::io::Error),
    }

    /// The camera config: from a TOML file, or the default (640 x 480, 30 fps).
    pub fn load_config(path: Option<&std::path::Path>) -> Result<CameraConfig, CameraShellError> {
        match path {
            None => Ok(CameraConfig::default()),
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|e| CameraShellError::File {
                    path: p.display().to_string(),
                    message: e.to_string(),
                })?;
                CameraConfig::from_toml_str(&text).map_err(|e| CameraShellError::File {
                    path: p.display().to_string(),
                    message: e.to_string(),
                })
            }
        }
    }

    impl CameraShell {
        /// Starts the frame server and the render thread.
        pub fn start(
            addr: SocketAddr,
            cfg: &CameraConfig,
            scene: &SceneGeometry,
            seed: u64,
        ) -> Result<Self, CameraShellError> {
            let mut renderer = Renderer::with_seed(cfg, seed)?;
            let server = FrameServer::bind(addr)?;
            let addr = server.local_addr();
            let server = Arc::new(std::sync::Mutex::new(server));
            let (tx, rx) = sync_channel::<Job>(1);
            let (w, h) = (cfg.width_px, cfg.height_px);
            let s2 = Arc::clone(&server);
            let scene2 = scene.clone();
            thread::Builder::new()
                .name("camera-render".into())
                .spawn(move || {
                    let (Ok(w16), Ok(h16)) = (u16::try_from(w), u16::try_from(h)) else {
                        return;
                    };
                    let mut pixels = vec![0u8; usize::from(w16) * usize::from(h16)];
                    for job in rx {
                        if renderer
                            .render(&job.body, &job.platform, &scene2, job.t_s, &mut pixels)
                            .is_err()
                        {
                            continue;
                        }
                        let t_us = (job.t_s.max(0.0) * 1e6).round() as u64;
                        if let Ok(frame) = encode_gray8_frame(job.frame_id, t_us, w16, h16, &pixels)
                        {
                            if let Ok(mut srv) = s2.lock() {
                                srv.publish(Arc::new(frame));
                            }
                        }
                    }
                })
                .map_err(CameraShellError::Thread)?;
            Ok(Self {
                addr,
                server,
                jobs: tx,
                skipped: 0,
            })
        }

        /// The server's address.
        pub fn local_addr(&self) -> SocketAddr {
            self.addr
        }

        /// A frame the world stepper says is due: a render job if anyone watches.
        pub fn publish(&mut self, f: &FrameDue) {
            let watched = self.server.lock().map(|s| s.has_clients()).unwrap_or(false);
            if !watched {
                return;
            }
            let job = Job {
                frame_id: f.frame_id,
                t_s: f.t_s,
                body: f.body,
                platform: f.platform,
            };
            match self.jobs.try_send(job) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                    self.skipped += 1;
                }
            }
        }
    }
}
