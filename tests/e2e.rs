//! End to end over loopback with the real binaries (`target/<profile>/dynland` and
//! `dynland-sitl`, built first if the simulator is missing): landings in the static and the
//! moving scenario, and the app's robustness (simulator killed mid-flight, garbage and spoofed
//! datagrams on its port, a camera that stops, a bad params file).
//!
//! These tests check the networked shells, the links and the mission against the simulator's
//! PX4 emulation (telemetry errors, battery sag, hover-thrust mismatch and all): the flights
//! that must land fly the bundled scenario as shipped ([`e2e_scenario`]), rotor drag and ground
//! effect included. The landing rate is the campaign's figure (README, `dynland campaign`), not
//! these tests': a flight that must land tries up to three seeds.
//!
//! The flights are real time; they run one at a time (a process-wide lock), so the whole file
//! takes about two minutes on the 2-core machine. Run: `cargo test --release --test e2e`.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use dynland::node::link;
use mavlink::dialects::common::{self as c, MavMessage};
use serde_json::Value;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{channel, Receiver};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// One flight at a time: they are real time and the machine is small.
static FLIGHT: Mutex<()> = Mutex::new(());

fn one_at_a_time() -> MutexGuard<'static, ()> {
    FLIGHT.lock().unwrap_or_else(|p| p.into_inner())
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn app_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_dynland"))
}

/// A workspace binary next to the app binary, built when missing (same profile).
fn sibling_bin(name: &str) -> PathBuf {
    let bin = app_bin().with_file_name(name);
    if !bin.exists() {
        let mut cmd = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
        cmd.current_dir(root()).args(["build", "-p", name]);
        if app_bin().parent().is_some_and(|d| d.ends_with("release")) {
            cmd.arg("--release");
        }
        let st = cmd
            .status()
            .unwrap_or_else(|e| panic!("run cargo build -p {name}: {e}"));
        assert!(
            st.success() && bin.exists(),
            "cannot build {}",
            bin.display()
        );
    }
    bin
}

/// `dynland-sitl` next to the app binary.
fn sitl_bin() -> PathBuf {
    sibling_bin("dynland-sitl")
}

/// `dynland-tools` next to the app binary (`dynland demo` runs it).
fn tools_bin() -> PathBuf {
    sibling_bin("dynland-tools")
}

fn tmp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dynland-e2e-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("tmp dir");
    d
}

/// The bundled scenario `name`, as shipped. (Until session 14 these flights switched rotor drag
/// and ground effect off; since the app models rotor drag, k-hat 0.3 +- 0.2 1/s, a world without
/// it is outside the controller's bound: on the static scenario without them the networked demo
/// hit the plate on seeds 0, 1 and 2, and the in-process campaign landed 17 of seeds 0..20.)
fn e2e_scenario(name: &str) -> PathBuf {
    root().join(format!("params/scenarios/{name}.toml"))
}

/// Seeds a flight that must land is tried on, in order, until one lands: on the simulated
/// world the app lands 94 of 100 moving seeds (`dynland campaign`, README),
/// so one seed alone would make the suite fail for a miss the campaign counts; three misses in
/// a row fail the test (and name the outcomes).
const LANDING_SEEDS: [u64; 3] = [0, 1, 2];

fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("free udp port")
        .port()
}

fn free_tcp_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("free tcp port")
        .port()
}

/// Waits for a child with a bound; kills it (and fails) when it overruns.
fn wait_bounded(child: &mut Child, limit: Duration, what: &str) -> ExitStatus {
    let t0 = Instant::now();
    loop {
        if let Some(st) = child.try_wait().expect("try_wait") {
            return st;
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what} did not exit within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A normal exit (0 or 1): no panic (101), no signal, no setup error (2).
fn assert_clean_exit(st: ExitStatus, what: &str) {
    assert!(
        matches!(st.code(), Some(0) | Some(1)),
        "{what} exited with {st:?} (0 or 1 expected: no panic, no signal, no setup error)"
    );
}

/// The default params with Stand By taking the quad to the scenario's paper start height, as
/// `dynland demo` does.
fn params_for(scenario: &str, dir: &Path) -> PathBuf {
    let sc: toml::Value = toml::from_str(
        &std::fs::read_to_string(root().join(format!("params/scenarios/{scenario}.toml")))
            .expect("scenario file"),
    )
    .expect("scenario toml");
    let h = sc["quad"]["paper_start_height_m"]
        .as_float()
        .expect("paper_start_height_m");
    let text = std::fs::read_to_string(root().join("params/default.toml")).expect("params");
    let line = text
        .lines()
        .find(|l| l.trim_start().starts_with("takeoff_height_m"))
        .expect("takeoff_height_m line");
    let text = text.replacen(line, &format!("takeoff_height_m = {h:?}"), 1);
    let p = dir.join("params.toml");
    std::fs::write(&p, text).expect("write params");
    p
}

/// The simulator process: event lines from stderr on a channel; killed on drop.
struct Sim {
    child: Child,
    events: Receiver<String>,
}

impl Sim {
    /// Starts `dynland-sitl` sending the offboard link to `app_port`; `camera_port` None = no camera.
    fn start(scenario: &str, seed: u64, app_port: u16, camera_port: Option<u16>) -> Sim {
        Sim::start_with(scenario, seed, app_port, camera_port, &["--no-gcs"])
    }

    /// [`Sim::start`] with more simulator arguments (`--no-gcs` is not implied).
    fn start_with(
        scenario: &str,
        seed: u64,
        app_port: u16,
        camera_port: Option<u16>,
        extra: &[&str],
    ) -> Sim {
        let mut cmd = Command::new(sitl_bin());
        cmd.current_dir(root())
            .arg("--scenario")
            .arg(e2e_scenario(scenario))
            .args(["--seed", &seed.to_string(), "--json"])
            .args(extra)
            .args(["--offboard-port", &app_port.to_string(), "--linger-s", "3"]);
        if !extra.contains(&"--offboard-local-port") {
            cmd.args(["--offboard-local-port", "0"]);
        }
        match camera_port {
            Some(p) => cmd.args(["--camera-port", &p.to_string()]),
            None => cmd.arg("--no-camera"),
        };
        let mut child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start dynland-sitl");
        let mut lines = BufReader::new(child.stderr.take().expect("stderr")).lines();
        let first = lines.next().and_then(Result::ok).unwrap_or_default();
        assert!(first.contains("\"ready\""), "sitl first line: {first}");
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for l in lines.map_while(Result::ok) {
                if tx.send(l).is_err() {
                    break;
                }
            }
        });
        Sim { child, events: rx }
    }

    /// Waits for an event line containing `needle`.
    fn wait_event(&self, needle: &str, limit: Duration) -> String {
        let t0 = Instant::now();
        while let Some(left) = limit.checked_sub(t0.elapsed()) {
            match self.events.recv_timeout(left) {
                Ok(l) if l.contains(needle) => return l,
                Ok(_) => {}
                Err(_) => break,
            }
        }
        panic!("no sitl event `{needle}` within {limit:?}");
    }

    /// Waits for the simulator to end by itself and returns its outcome JSON.
    fn outcome(mut self, limit: Duration) -> Value {
        let st = wait_bounded(&mut self.child, limit, "dynland-sitl");
        let mut s = String::new();
        if let Some(mut out) = self.child.stdout.take() {
            out.read_to_string(&mut s).expect("sitl stdout");
        }
        let v = s
            .lines()
            .rev()
            .find_map(|l| serde_json::from_str::<Value>(l).ok())
            .unwrap_or(Value::Null);
        assert!(st.code().is_some(), "sitl ended by a signal: {st:?}");
        v
    }
}

impl Drop for Sim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A camera flight in `tmp_dir(dir_name)`: `dynland-sitl` on `scenario` (`seed`, camera on,
/// `sim_args`) and `dynland fly` against it with the scenario's test params and `time_limit_s`;
/// the log is `{log_name}.mcap` there.
struct CameraFlight {
    sim: Sim,
    app: Child,
    log: PathBuf,
    app_port: u16,
}

impl CameraFlight {
    fn start(
        dir_name: &str,
        log_name: &str,
        scenario: &str,
        seed: u64,
        sim_args: &[&str],
        time_limit_s: f64,
    ) -> Self {
        let dir = tmp_dir(dir_name);
        let params = params_for(scenario, &dir);
        let (app_port, cam_port) = (free_udp_port(), free_tcp_port());
        let sim = Sim::start_with(scenario, seed, app_port, Some(cam_port), sim_args);
        let log = dir.join(format!("{log_name}.mcap"));
        let app = start_fly(
            &params,
            app_port,
            &format!("sitl:127.0.0.1:{cam_port}"),
            &log,
            time_limit_s,
            &dir.join("fly.stderr"),
        );
        Self {
            sim,
            app,
            log,
            app_port,
        }
    }
}

/// Starts `dynland fly --json` against the simulator.
fn start_fly(
    params: &Path,
    app_port: u16,
    camera: &str,
    log: &Path,
    time_limit_s: f64,
    stderr: &Path,
) -> Child {
    start_fly_with(params, app_port, camera, log, time_limit_s, stderr, &[])
}

/// [`start_fly`] with more `dynland fly` arguments.
fn start_fly_with(
    params: &Path,
    app_port: u16,
    camera: &str,
    log: &Path,
    time_limit_s: f64,
    stderr: &Path,
    extra: &[&str],
) -> Child {
    Command::new(app_bin())
        .current_dir(root())
        .arg("fly")
        .arg("--params")
        .arg(params)
        .args(["--autopilot", &format!("udpin:127.0.0.1:{app_port}")])
        .args(["--camera", camera])
        .arg("--log")
        .arg(log)
        .args(["--time-limit-s", &time_limit_s.to_string(), "--json"])
        .args(extra)
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(stderr).expect("stderr file"))
        .spawn()
        .expect("start dynland fly")
}

/// Waits for `dynland fly` and returns its exit status and JSON report.
fn finish_fly(mut app: Child, limit: Duration) -> (ExitStatus, Value) {
    let mut out = app.stdout.take().expect("stdout");
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = out.read_to_string(&mut s);
        s
    });
    let st = wait_bounded(&mut app, limit, "dynland fly");
    let s = reader.join().expect("stdout reader");
    let report = s
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str::<Value>(l).ok())
        .unwrap_or_else(|| panic!("no JSON report from dynland fly (exit {st:?}): {s}"));
    (st, report)
}

/// The log was finished (footer and summary written) and every message is JSON on a JSON channel.
fn assert_log_complete(path: &Path) {
    let bytes = std::fs::read(path).expect("read log");
    assert!(
        bytes.ends_with(b"\x89MCAP0\r\n"),
        "{}: no MCAP footer magic (log not finished)",
        path.display()
    );
    let summary = mcap::Summary::read(&bytes)
        .expect("mcap summary")
        .expect("the log has a summary section");
    assert!(!summary.channels.is_empty(), "no channels in the summary");
    for ch in summary.channels.values() {
        assert_eq!(ch.message_encoding, "json", "channel {}", ch.topic);
    }
    let mut n = 0;
    for m in mcap::MessageStream::new(&bytes).expect("message stream") {
        let m = m.expect("mcap message");
        serde_json::from_slice::<Value>(&m.data).expect("JSON message");
        n += 1;
    }
    assert!(n > 100, "only {n} messages in the log");
}

fn events(log: &Path) -> Vec<(String, String)> {
    dynland::log::read_topic::<Value>(log, "/app/event")
        .expect("read /app/event")
        .into_iter()
        .map(|(_, v)| {
            (
                v["kind"].as_str().unwrap_or_default().to_string(),
                v["message"].as_str().unwrap_or_default().to_string(),
            )
        })
        .collect()
}

fn end_kind(report: &Value) -> &str {
    report["end"]["kind"].as_str().unwrap_or("?")
}

/// `dynland demo --json` on a scenario; returns the exit status and the outcome.
fn demo(scenario: &str, seed: u64, out: &Path) -> (ExitStatus, Value) {
    let _ = sitl_bin();
    let _ = tools_bin();
    let mut app = Command::new(app_bin())
        .current_dir(root())
        .args(["demo", "--scenario"])
        .arg(e2e_scenario(scenario))
        .args(["--seed", &seed.to_string()])
        .args(["--json", "--time-limit-s", "60", "--out"])
        .arg(out)
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(out.join("stderr.txt")).expect("stderr file"))
        .spawn()
        .expect("start dynland demo");
    finish_fly_like(&mut app)
}

fn finish_fly_like(app: &mut Child) -> (ExitStatus, Value) {
    let mut out = app.stdout.take().expect("stdout");
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = out.read_to_string(&mut s);
        s
    });
    let st = wait_bounded(app, Duration::from_secs(120), "dynland demo");
    let s = reader.join().expect("stdout reader");
    let v = serde_json::from_str::<Value>(s.trim()).unwrap_or_else(|e| {
        panic!("demo printed no JSON outcome ({e}, exit {st:?}): {s}");
    });
    (st, v)
}

/// Landing-time limit, s from the first detection. Measured in the in-process campaign
/// (`dynland campaign --scenario params/scenarios/S.toml --seeds 0..100 --json`): static median
/// 4.0 s, p95 4.3 s (paper 3.2 s); moving median 2.3 s, p95 3.9 s (paper 6.8 s); in real-time
/// SITL on the 2-core machine seeds 0-2 took 3.8-4.0 s (static) and 2.0-3.0 s (moving). 8 s is
/// about twice the p95, so a loaded machine does not fail the test, and below a Search that
/// loops (a lost bundle costs at least 0.8 s plus a new approach).
const LANDING_LIMIT_S: f64 = 8.0;

/// Flies `scenario` (seed 0) with the real binaries and asserts the landing: the app and the
/// simulator agree it landed, within [`LANDING_LIMIT_S`] of the first detection (app view and
/// simulator truth), on the deck, with a clean link and a complete log. Campaign success on
/// seeds 0..100: moving 100 %, static 98 %.
fn assert_lands(scenario: &str) {
    let _g = one_at_a_time();
    let mut misses = Vec::new();
    let mut landed = None;
    for seed in LANDING_SEEDS {
        let dir = tmp_dir(&format!("{scenario}-{seed}"));
        let (st, o) = demo(scenario, seed, &dir);
        assert_clean_exit(st, &format!("dynland demo --scenario {scenario}"));
        let t = o["landing_time_s"].as_f64().unwrap_or(f64::NAN);
        if o["sim"]["outcome"] == "landed" && t < LANDING_LIMIT_S {
            landed = Some((st, o));
            break;
        }
        misses.push(format!(
            "seed {seed}: {} ({}), {t:.2} s after the first detection",
            o["sim"]["outcome"], o["sim"]["crash_reason"]
        ));
    }
    let Some((st, o)) = landed else {
        panic!(
            "{scenario}: no landing within {LANDING_LIMIT_S} s on seeds {LANDING_SEEDS:?}: \
             {misses:?}"
        );
    };
    let sim = &o["sim"];
    let transitions = o["app"]["transitions"].to_string();
    assert!(
        transitions.contains("-> landing: tag bundle detected"),
        "the bundle was never detected: {transitions}"
    );
    assert_eq!(o["app"]["link"]["garbage_datagrams"], 0);
    assert_eq!(o["app"]["link"]["foreign"], 0);
    assert_log_complete(Path::new(o["log"].as_str().expect("log")));
    // Every measured frame's latency, arrival to the setpoint that used it, is in the log, its
    // split adding up; the report's count is the log's (no timing bound: shared machines).
    let lat = dynland::log::read_topic::<Value>(
        Path::new(o["log"].as_str().expect("log")),
        "/vision/latency",
    )
    .expect("read /vision/latency");
    assert!(lat.len() >= 10, "{} latency records", lat.len());
    for (_, r) in &lat {
        let part = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
        let (d, h, c, t) = (
            part("detect_ms"),
            part("handover_ms"),
            part("control_ms"),
            part("total_ms"),
        );
        assert!(d >= 0.0 && h >= 0.0 && c >= 0.0, "{r}");
        assert!((d + h + c - t).abs() < 1e-6, "{r}");
    }
    assert_eq!(
        o["app"]["vision_latency"]["frames"].as_u64(),
        Some(lat.len() as u64)
    );
    assert_eq!(
        sim["outcome"], "landed",
        "{scenario}: simulator {} ({}): {o}",
        sim["outcome"], sim["crash_reason"]
    );
    assert_eq!(st.code(), Some(0), "demo exit: {st:?}");
    assert_eq!(o["landed"], true);
    assert_eq!(end_kind(&o["app"]), "landed");
    let app_t = o["landing_time_s"].as_f64().expect("landing_time_s");
    assert!(
        app_t > 0.0 && app_t < LANDING_LIMIT_S,
        "{scenario}: landing took {app_t:.2} s after the first detection (limit {LANDING_LIMIT_S} s)"
    );
    // Truth: from the first time the whole tag was in the image to touchdown.
    let truth_t = sim["since_first_tag_s"]
        .as_f64()
        .expect("since_first_tag_s");
    assert!(
        truth_t < LANDING_LIMIT_S + 2.0,
        "{scenario}: simulator {truth_t:.2} s from the first tag in view (limit {} s: the \
         first frames with the whole tag can be too small to decode)",
        LANDING_LIMIT_S + 2.0
    );
    // Landed implies on the 0.6 x 0.6 m deck; the touchdown point is on its centre line.
    let err = o["touchdown_error_m"].as_f64().expect("touchdown_error_m");
    assert!(err < 0.3, "touchdown {err:.3} m from the deck centre");
    eprintln!(
        "{scenario}: landed, {app_t:.2} s after first detection (truth {truth_t:.2} s), error {err:.3} m"
    );
}

#[test]
fn given_static_scenario_when_demo_flies_then_it_lands_within_the_limit() {
    assert_lands("static");
}

#[test]
fn given_moving_scenario_when_demo_flies_then_it_lands_within_the_limit() {
    assert_lands("moving");
}

/// The robustness tests' flight: `dynland-sitl` on the static scenario (seed 0, camera on) and
/// `dynland fly` against it (60 s limit), in `tmp_dir(name)`, the log `name.mcap`.
fn static_flight(name: &str) -> CameraFlight {
    CameraFlight::start(name, name, "static", 0, &["--no-gcs"], 60.0)
}

#[test]
fn given_sitl_killed_mid_flight_then_app_hands_back_and_finishes_the_log() {
    let _g = one_at_a_time();
    let CameraFlight { sim, app, log, .. } = static_flight("kill");
    sim.wait_event("\"armed\"", Duration::from_secs(20));
    // Mid-flight: the static flight lands about 5-6 s after arming now.
    std::thread::sleep(Duration::from_secs(3));
    drop(sim); // SIGKILL: the link and the camera vanish mid-flight.
    let t_kill = Instant::now();
    let (st, report) = finish_fly(app, Duration::from_secs(20));
    let took = t_kill.elapsed();
    assert_clean_exit(st, "dynland fly");
    assert_eq!(st.code(), Some(1), "not landed: exit 1");
    assert_eq!(end_kind(&report), "handed_back", "report: {report}");
    let reason = report["end"]["reason"].as_str().unwrap_or_default();
    assert!(
        reason.contains("vehicle state stale") || reason.contains("heartbeat lost"),
        "hand-back reason: {reason}"
    );
    // Stale after 0.5 s, then at most command_max_attempts (6) mode requests 0.5 s apart.
    assert!(took < Duration::from_secs(8), "hand-back took {took:?}");
    assert_log_complete(&log);
    let ev = events(&log);
    assert!(
        ev.iter()
            .any(|(k, m)| k == "failsafe" && m.contains("handing back")),
        "no failsafe event: {ev:?}"
    );
    eprintln!("kill: handed back ({reason}) {took:?} after the kill");
}

/// What the third socket sent.
#[derive(Default)]
struct Noise {
    garbage: AtomicU64,
    spoofed: AtomicU64,
}

/// Garbage, truncated, bad-CRC and empty datagrams and a spoofed HEARTBEAT (system 42, an armed
/// PX4 in OFFBOARD) to the app's port, 50 datagrams a second, until `stop`.
fn noise_thread(
    app_port: u16,
    stop: Arc<AtomicBool>,
    sent: Arc<Noise>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let s = UdpSocket::bind("127.0.0.1:0").expect("noise socket");
        let to = ("127.0.0.1", app_port);
        let mut frame = vec![];
        let pos = MavMessage::LOCAL_POSITION_NED(c::LOCAL_POSITION_NED_DATA {
            time_boot_ms: 1,
            x: 100.0,
            y: 100.0,
            z: -50.0,
            vx: 9.0,
            vy: 9.0,
            vz: 9.0,
        });
        let spoof = MavMessage::HEARTBEAT(c::HEARTBEAT_DATA {
            custom_mode: 6 << 16,
            mavtype: c::MavType::MAV_TYPE_QUADROTOR,
            autopilot: c::MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: c::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                | c::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
            system_status: c::MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        let mut rng: u64 = 0x9e37_79b9_7f4a_7c15;
        let mut i: u64 = 0;
        while !stop.load(Ordering::Relaxed) {
            let d: Vec<u8> = match i % 5 {
                // Random bytes, 1..280 long.
                0 => {
                    rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1);
                    let n = 1 + (rng >> 33) as usize % 280;
                    (0..n)
                        .map(|k| {
                            (rng.wrapping_mul(k as u64 + 1) >> 56) as u8
                                ^ if k == 0 { 0 } else { 0x5a }
                        })
                        .collect()
                }
                // A LOCAL_POSITION_NED "from the autopilot", truncated.
                1 => {
                    link::encode(&mut frame, 1, i as u8, &pos).expect("encode");
                    frame.truncate(frame.len() / 2);
                    frame.clone()
                }
                // The same with a bad CRC.
                2 => {
                    link::encode(&mut frame, 1, i as u8, &pos).expect("encode");
                    let n = frame.len();
                    frame[n - 1] ^= 0xff;
                    frame.clone()
                }
                // Empty.
                3 => vec![],
                // A well-formed HEARTBEAT from system 42.
                _ => {
                    link::encode(&mut frame, 42, i as u8, &spoof).expect("encode");
                    frame.clone()
                }
            };
            if s.send_to(&d, to).is_ok() {
                if i % 5 == 4 {
                    sent.spoofed.fetch_add(1, Ordering::Relaxed);
                } else {
                    sent.garbage.fetch_add(1, Ordering::Relaxed);
                }
            }
            i += 1;
            std::thread::sleep(Duration::from_millis(20));
        }
    })
}

#[test]
fn given_garbage_and_spoofed_datagrams_when_flying_then_counted_and_flight_lands() {
    let _g = one_at_a_time();
    let CameraFlight {
        sim,
        app,
        log,
        app_port,
    } = static_flight("garbage");
    // Seed 0, as the static landing test: seed 1 tipped over at touchdown (tilt > 20 deg) in 2 of
    // 3 runs with the noise and in a plain `dynland demo --scenario static --seed 1` as well: the
    // landing's own margin, not the link's.
    // From the first arming on, so that the app's socket is surely bound.
    sim.wait_event("\"armed\"", Duration::from_secs(20));
    let stop = Arc::new(AtomicBool::new(false));
    let sent = Arc::new(Noise::default());
    let noise = noise_thread(app_port, stop.clone(), sent.clone());
    let (st, report) = finish_fly(app, Duration::from_secs(70));
    stop.store(true, Ordering::Relaxed);
    noise.join().expect("noise thread");
    let outcome = sim.outcome(Duration::from_secs(15));
    let (garbage, spoofed) = (
        sent.garbage.load(Ordering::Relaxed),
        sent.spoofed.load(Ordering::Relaxed),
    );
    let link = &report["link"];
    let counted_garbage = link["garbage_datagrams"]
        .as_u64()
        .expect("garbage_datagrams");
    let counted_foreign = link["foreign"].as_u64().expect("foreign");
    eprintln!("garbage: sent {garbage} garbage + {spoofed} spoofed; app counted {link}");
    assert!(
        garbage > 50,
        "the flight was too short to test: {garbage} sent"
    );
    // Loopback does not drop at 50 datagrams/s; each of ours is garbage or foreign, and the
    // simulator sends none of either. The noise runs until the app has exited and been reaped,
    // so the datagrams of that window (a few 20 ms periods on a loaded machine, measured up to 4)
    // are never read: counted <= sent, and at least 90 % of them.
    assert!(
        counted_garbage <= garbage && counted_garbage * 10 >= garbage * 9,
        "garbage datagrams: sent {garbage}, counted {counted_garbage}"
    );
    assert!(
        counted_foreign <= spoofed && counted_foreign * 10 >= spoofed * 9,
        "foreign messages (spoofed HEARTBEATs): sent {spoofed}, counted {counted_foreign}"
    );
    // Unaffected: the flight ends as without the noise (the static scenario lands in 96 of 100
    // campaign seeds, so a crash is possible; the app must then still end safely).
    let kind = end_kind(&report);
    assert!(
        kind == "landed" || kind == "handed_back",
        "report: {report}"
    );
    assert_log_complete(&log);
    // No landing-time limit here: on the shipped world this seed lands 12-13 s after the first
    // detection without any noise as well (`dynland demo --scenario static --seed 0`: 12.1 and
    // 12.6 s, the camera losing the tags by the deck), so a limit would test the landing, whose
    // time is the campaign's figure, not the link.
    if outcome["outcome"] == "landed" {
        assert_eq!(kind, "landed", "report: {report}");
        assert_eq!(st.code(), Some(0));
        let t = report["landing_time_s"].as_f64().expect("landing_time_s");
        assert!(t > 0.0, "landing time {t:.2} s");
    }
}

/// A DLF1 proxy between the simulator's camera and the app: forwards `frames` frames, then sends
/// nothing for `silence` (the connection open), then closes it.
fn camera_proxy(
    listener: TcpListener,
    sim_port: u16,
    frames: usize,
    silence: Duration,
) -> std::thread::JoinHandle<usize> {
    std::thread::spawn(move || {
        let (mut app, _) = listener.accept().expect("app connects");
        let mut sim = TcpStream::connect(("127.0.0.1", sim_port)).expect("sim camera");
        let mut n = 0;
        let mut header = [0u8; 32];
        let mut payload = vec![];
        while n < frames {
            if sim.read_exact(&mut header).is_err() {
                break;
            }
            assert_eq!(&header[0..4], b"DLF1");
            let len = u32::from_le_bytes([header[28], header[29], header[30], header[31]]);
            payload.resize(len as usize, 0);
            sim.read_exact(&mut payload).expect("frame payload");
            if app
                .write_all(&header)
                .and_then(|_| app.write_all(&payload))
                .is_err()
            {
                break;
            }
            n += 1;
        }
        drop(sim);
        std::thread::sleep(silence);
        let _ = app.shutdown(std::net::Shutdown::Both);
        n
    })
}

#[test]
fn given_camera_that_stops_then_app_logs_the_stall_and_ends_safely() {
    let _g = one_at_a_time();
    let dir = tmp_dir("camera");
    let params = params_for("static", &dir);
    let (app_port, cam_port) = (free_udp_port(), free_tcp_port());
    let sim = Sim::start("static", 0, app_port, Some(cam_port));
    let listener = TcpListener::bind("127.0.0.1:0").expect("proxy");
    let proxy_port = listener.local_addr().expect("addr").port();
    // 90 frames = 3 s at 30 fps: the stream stops during the take-off, before the first
    // detection; then 3 s of silence on an open connection (a stall), then the end of the stream.
    let proxy = camera_proxy(listener, cam_port, 90, Duration::from_secs(3));
    let log = dir.join("camera.mcap");
    let app = start_fly(
        &params,
        app_port,
        &format!("sitl:127.0.0.1:{proxy_port}"),
        &log,
        20.0,
        &dir.join("fly.stderr"),
    );
    let (st, report) = finish_fly(app, Duration::from_secs(40));
    let forwarded = proxy.join().expect("proxy");
    drop(sim);
    assert_eq!(forwarded, 90, "proxy forwarded {forwarded} frames");
    assert_clean_exit(st, "dynland fly");
    let kind = end_kind(&report);
    assert!(kind == "landed" || kind == "handed_back", "end: {report}");
    assert_log_complete(&log);
    let ev = events(&log);
    assert!(
        ev.iter().any(|(k, _)| k == "camera_stalled"),
        "no camera_stalled event: {ev:?}"
    );
    assert!(
        ev.iter().any(|(k, _)| k == "camera"),
        "no camera (source ended) event: {ev:?}"
    );
    eprintln!(
        "camera: {kind}; {} camera events",
        ev.iter().filter(|(k, _)| k.starts_with("camera")).count()
    );
}

#[test]
fn given_params_with_a_bad_value_then_fly_refuses_to_start_and_names_file_and_key() {
    let dir = tmp_dir("badparams");
    let text = std::fs::read_to_string(root().join("params/default.toml")).expect("params");
    let line = text
        .lines()
        .find(|l| l.trim_start().starts_with("a_max_mps2"))
        .expect("a_max_mps2 line");
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, text.replacen(line, "a_max_mps2 = -1.0", 1)).expect("write");
    let port = free_udp_port();
    let out = Command::new(app_bin())
        .current_dir(root())
        .arg("fly")
        .arg("--params")
        .arg(&bad)
        .args(["--autopilot", &format!("udpin:127.0.0.1:{port}")])
        .args(["--camera", "none", "--log"])
        .arg(dir.join("never.mcap"))
        .output()
        .expect("run dynland fly");
    assert_eq!(out.status.code(), Some(2), "exit {:?}", out.status);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&bad.display().to_string()),
        "file not named: {err}"
    );
    assert!(err.contains("planner.a_max_mps2"), "key not named: {err}");
    assert!(!dir.join("never.mcap").exists(), "a log was created");
}

/// Given a flight in OFFBOARD, when a GCS switches PX4 to POSCTL (the pilot takes over), then
/// the app ends the mission as taken over within a heartbeat or two, stops streaming, never asks
/// for OFFBOARD again, and exits cleanly with its log finished.
#[test]
fn given_a_pilot_mode_switch_in_flight_then_the_app_stops_and_never_asks_for_offboard_again() {
    let _g = one_at_a_time();
    let dir = tmp_dir("takeover");
    let params = params_for("moving", &dir);
    let (app_port, gcs_port) = (free_udp_port(), free_udp_port());
    let sim = Sim::start_with(
        "moving",
        0,
        app_port,
        None,
        &["--gcs-local-port", &gcs_port.to_string(), "--gcs-port", "0"],
    );
    let log = dir.join("takeover.mcap");
    let app = start_fly(
        &params,
        app_port,
        "none",
        &log,
        60.0,
        &dir.join("fly.stderr"),
    );
    sim.wait_event("\"armed\"", Duration::from_secs(20));
    std::thread::sleep(Duration::from_secs(4));
    // The pilot's GCS (system 255) asks PX4 for POSCTL on the GCS link.
    let gcs = UdpSocket::bind("127.0.0.1:0").expect("gcs socket");
    let mut buf = vec![];
    let cmd = link::set_px4_mode(1, 3, 0, 0);
    link::encode(&mut buf, 255, 0, &cmd).expect("encode");
    gcs.send_to(&buf, ("127.0.0.1", gcs_port)).expect("send");
    let t_switch = Instant::now();
    sim.wait_event("POSCTL", Duration::from_secs(5));
    let (st, report) = finish_fly(app, Duration::from_secs(20));
    let took = t_switch.elapsed();
    assert_clean_exit(st, "dynland fly");
    assert_eq!(end_kind(&report), "taken_over", "report: {report}");
    let reason = report["end"]["reason"].as_str().unwrap_or_default();
    assert!(reason.contains("POSCTL"), "reason: {reason}");
    // PX4 sends HEARTBEAT at 1 Hz: the app sees the switch with the next one.
    assert!(took < Duration::from_secs(4), "took {took:?}");
    assert_log_complete(&log);
    // After the takeover nothing asks PX4 for OFFBOARD (the simulator logs every mode change).
    let mut after = vec![];
    while let Ok(l) = sim.events.recv_timeout(Duration::from_millis(1500)) {
        after.push(l);
    }
    assert!(
        !after
            .iter()
            .any(|l| l.contains("OFFBOARD") || l.contains("Offboard")),
        "events after the takeover: {after:?}"
    );
    eprintln!("takeover: ended {took:?} after the switch ({reason})");
}

/// Given no camera (`--camera none`), when the app flies the moving scenario, then it takes off,
/// follows the ground vehicle at the Search standoff on GPS alone and never goes to Landing (no
/// descent to the deck without vision); at its time limit it hands back.
#[test]
fn given_no_camera_when_flying_then_it_follows_on_gps_and_never_lands() {
    let _g = one_at_a_time();
    let dir = tmp_dir("nocamera");
    let params = params_for("moving", &dir);
    let app_port = free_udp_port();
    let sim = Sim::start("moving", 1, app_port, None);
    let log = dir.join("nocamera.mcap");
    let app = start_fly(
        &params,
        app_port,
        "none",
        &log,
        25.0,
        &dir.join("fly.stderr"),
    );
    let (st, report) = finish_fly(app, Duration::from_secs(60));
    drop(sim);
    assert_clean_exit(st, "dynland fly");
    let transitions = report["transitions"].to_string();
    assert!(
        transitions.contains("stand_by -> search"),
        "it took off and followed: {transitions}"
    );
    assert!(
        !transitions.contains("-> landing") && !transitions.contains("-> end"),
        "never lands without vision: {transitions}"
    );
    assert_eq!(end_kind(&report), "handed_back", "report: {report}");
    assert!(
        report["end"]["reason"]
            .as_str()
            .is_some_and(|r| r.contains("time limit")),
        "report: {report}"
    );
    assert!(
        report["gps_fixes"].as_u64().unwrap_or(0) > 20,
        "report: {report}"
    );
    assert_eq!(report["vision_measurements"], 0);
    assert_log_complete(&log);
}

/// `dynland-sitl` on `scenario` (seed 0, camera on, `sim_args` added) and `dynland fly` against
/// it with `time_limit_s`, in `tmp_dir(name)`; asserts a clean exit and that the app and the
/// simulator both say landed, with a complete log. Returns the app's report and the log path.
fn fly_and_land(
    name: &str,
    scenario: &str,
    sim_args: &[&str],
    time_limit_s: f64,
) -> (Value, PathBuf) {
    let mut misses = Vec::new();
    for seed in LANDING_SEEDS {
        let CameraFlight { sim, app, log, .. } = CameraFlight::start(
            &format!("{name}-{seed}"),
            name,
            scenario,
            seed,
            sim_args,
            time_limit_s,
        );
        let (st, report) = finish_fly(app, Duration::from_secs_f64(time_limit_s + 30.0));
        let outcome = sim.outcome(Duration::from_secs(20));
        assert_clean_exit(st, "dynland fly");
        assert_log_complete(&log);
        if outcome["outcome"] == "landed" {
            assert_eq!(end_kind(&report), "landed", "report: {report}");
            return (report, log);
        }
        misses.push(format!("seed {seed}: {outcome}"));
    }
    panic!("{name}: no landing on seeds {LANDING_SEEDS:?}: {misses:?}");
}

/// Given the simulator's clock running at 0.7x the wall clock (as PX4 SITL in lockstep does),
/// when the app flies the moving scenario, then no false "vehicle state stale" failsafe fires
/// and it lands.
#[test]
fn given_a_slow_autopilot_clock_when_flying_then_no_false_stale_failsafe_and_it_lands() {
    let _g = one_at_a_time();
    let (report, _) = fly_and_land("slowclock", "moving", &["--no-gcs", "--speed", "0.7"], 90.0);
    let transitions = report["transitions"].to_string();
    assert!(!transitions.contains("stale"), "transitions: {transitions}");
}

/// Given a simulated PX4 that refuses to arm for its first 6 s (its pre-arm checks, as PX4 SIH
/// does for 3-5 s after start), when the app is started at once and flies the static scenario,
/// then it waits for PX4 to be ready (saying so), arms without a refused attempt, and lands.
#[test]
fn given_px4_not_ready_yet_when_the_app_starts_then_it_waits_arms_once_ready_and_lands() {
    let _g = one_at_a_time();
    let (report, log) = fly_and_land(
        "early",
        "static",
        &["--no-gcs", "--ready-after-s", "6"],
        40.0,
    );
    assert!(
        report["mission_start_s"].as_f64().unwrap_or(0.0) > 6.0,
        "armed only once PX4 was ready: {report}"
    );
    let ev = events(&log);
    assert!(
        ev.iter()
            .any(|(k, m)| k == "handshake" && m.contains("not ready to arm yet")),
        "it said it waits: {ev:?}"
    );
    assert!(
        !ev.iter().any(|(_, m)| m.contains("TemporarilyRejected")),
        "no arm attempt before PX4 was ready: {ev:?}"
    );
}

/// Given the ground vehicle's GPS on a link of its own (its radio: here dynland-sitl's second
/// link, which also carries the autopilot's telemetry, dropped there), when the app flies the
/// static scenario with `--ground-vehicle-link`, then the fixes arrive on that link and it lands.
#[test]
fn given_the_ground_vehicle_on_its_own_link_when_flying_then_it_lands() {
    let _g = one_at_a_time();
    let mut misses = Vec::new();
    let mut landed = None;
    for seed in LANDING_SEEDS {
        let dir = tmp_dir(&format!("gvlink-{seed}"));
        let params = params_for("static", &dir);
        let (app_port, gv_port, cam_port) = (free_udp_port(), free_udp_port(), free_tcp_port());
        let sim = Sim::start_with(
            "static",
            seed,
            app_port,
            Some(cam_port),
            &[
                "--rover-link",
                "gcs",
                "--gcs-local-port",
                "0",
                "--gcs-port",
                &gv_port.to_string(),
            ],
        );
        let log = dir.join("gvlink.mcap");
        let app = Command::new(app_bin())
            .current_dir(root())
            .arg("fly")
            .arg("--params")
            .arg(&params)
            .args(["--autopilot", &format!("udpin:127.0.0.1:{app_port}")])
            .args([
                "--ground-vehicle-link",
                &format!("udpin:127.0.0.1:{gv_port}"),
            ])
            .args(["--camera", &format!("sitl:127.0.0.1:{cam_port}")])
            .arg("--log")
            .arg(&log)
            .args(["--time-limit-s", "40", "--json"])
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(dir.join("fly.stderr")).expect("stderr file"))
            .spawn()
            .expect("start dynland fly");
        let (st, report) = finish_fly(app, Duration::from_secs(60));
        let outcome = sim.outcome(Duration::from_secs(20));
        assert_clean_exit(st, "dynland fly");
        // The fixes came on the ground vehicle's own link, landing or not.
        assert!(
            report["gps_fixes"].as_u64().unwrap_or(0) > 5,
            "report: {report}"
        );
        if outcome["outcome"] == "landed" {
            assert_eq!(end_kind(&report), "landed", "report: {report}");
            landed = Some(report);
            break;
        }
        misses.push(format!("seed {seed}: {outcome}"));
    }
    let Some(report) = landed else {
        panic!("no landing on seeds {LANDING_SEEDS:?}: {misses:?}");
    };
    // The second link also carried the autopilot's telemetry: counted as foreign there.
    assert!(
        report["link"]["foreign"].as_u64().unwrap_or(0) > 100,
        "report: {report}"
    );
}

/// Encodes `msg` as the autopilot's (system 1, component 1: what [`link::classify`] takes for
/// the autopilot; [`link::encode`] writes the app's component 191).
fn encode_as_autopilot(buf: &mut Vec<u8>, sequence: u8, msg: &MavMessage) {
    buf.clear();
    let header = mavlink::MavHeader {
        system_id: 1,
        component_id: 1,
        sequence,
    };
    mavlink::write_v2_msg(buf, header, msg).expect("encode");
}

/// A HEARTBEAT as PX4's (system 1, component 1) in POSCTL, ready to arm: what an impostor of
/// the autopilot sends.
fn px4_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(c::HEARTBEAT_DATA {
        custom_mode: 3 << 16,
        mavtype: c::MavType::MAV_TYPE_QUADROTOR,
        autopilot: c::MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: c::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        system_status: c::MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    })
}

/// Sends the autopilot's HEARTBEAT (system 1) to the app's port from a socket of its own, 5 a
/// second, until `stop`; returns the socket's address at once and the count sent at the end.
fn impostor_heartbeats(
    app_port: u16,
    stop: Arc<AtomicBool>,
) -> (std::net::SocketAddr, std::thread::JoinHandle<u64>) {
    let s = UdpSocket::bind("127.0.0.1:0").expect("impostor socket");
    let addr = s.local_addr().expect("impostor addr");
    let h = std::thread::spawn(move || {
        let mut frame = vec![];
        let mut n = 0u64;
        while !stop.load(Ordering::Relaxed) {
            encode_as_autopilot(&mut frame, n as u8, &px4_heartbeat());
            if s.send_to(&frame, ("127.0.0.1", app_port)).is_ok() {
                n += 1;
            }
            std::thread::sleep(Duration::from_millis(200));
        }
        n
    });
    (addr, h)
}

/// Given heartbeats with the autopilot's system id from another address before the autopilot
/// speaks, when the simulator then starts, then the app does not fly: it ends the handshake
/// with a reason naming both addresses and the params key that fixes it, and the simulated PX4
/// is never armed.
#[test]
fn given_two_addresses_claiming_the_autopilot_before_the_handshake_then_both_are_named_and_it_does_not_fly(
) {
    let _g = one_at_a_time();
    let dir = tmp_dir("claimants");
    let params = params_for("static", &dir);
    let app_port = free_udp_port();
    let log = dir.join("claimants.mcap");
    let app = start_fly(
        &params,
        app_port,
        "none",
        &log,
        30.0,
        &dir.join("fly.stderr"),
    );
    let stop = Arc::new(AtomicBool::new(false));
    let (impostor, sender) = impostor_heartbeats(app_port, stop.clone());
    // The impostor speaks first (the app binds its port at once; a second is ample).
    std::thread::sleep(Duration::from_secs(1));
    let sim = Sim::start("static", 0, app_port, None);
    let (st, report) = finish_fly(app, Duration::from_secs(30));
    stop.store(true, Ordering::Relaxed);
    let sent = sender.join().expect("impostor");
    assert!(sent > 3, "impostor sent {sent}");
    assert_clean_exit(st, "dynland fly");
    assert_eq!(end_kind(&report), "handshake_failed", "report: {report}");
    let reason = report["end"]["reason"].as_str().unwrap_or_default();
    assert!(
        reason.contains(&impostor.to_string()) && reason.contains("two addresses claim"),
        "the impostor {impostor} is named: {reason}"
    );
    assert!(reason.contains("app.autopilot_peer"), "the fix: {reason}");
    // Both addresses: the impostor's and the simulator's (another 127.0.0.1 port).
    assert_eq!(reason.matches("127.0.0.1:").count(), 2, "{reason}");
    assert_log_complete_or_short(&log);
    assert!(
        events(&log).iter().any(|(k, _)| k == "source_conflict"),
        "no source_conflict event"
    );
    // PX4 was never armed.
    let mut sim_events = vec![];
    while let Ok(l) = sim.events.recv_timeout(Duration::from_millis(500)) {
        sim_events.push(l);
    }
    assert!(
        !sim_events.iter().any(|l| l.contains("\"armed\"")),
        "{sim_events:?}"
    );
    eprintln!("claimants: {reason}");
}

/// A log that was finished (footer written), however few messages it has.
fn assert_log_complete_or_short(path: &Path) {
    let bytes = std::fs::read(path).expect("read log");
    assert!(
        bytes.ends_with(b"\x89MCAP0\r\n"),
        "{}: log not finished",
        path.display()
    );
}

/// A socket standing in for the simulator's GCS peer (5 ms reads), and its port.
fn gcs_listener() -> (UdpSocket, u16) {
    let gcs = UdpSocket::bind("127.0.0.1:0").expect("gcs socket");
    gcs.set_read_timeout(Some(Duration::from_millis(5)))
        .expect("timeout");
    let port = gcs.local_addr().expect("gcs addr").port();
    (gcs, port)
}

/// Whether the simulator says landed; if so, the app's report says so too and its log is
/// complete (asserted).
fn landed_with_log(outcome: &Value, report: &Value, log: &Path) -> bool {
    if outcome["outcome"] != "landed" {
        return false;
    }
    assert_eq!(end_kind(report), "landed", "report: {report}");
    assert_log_complete(log);
    true
}

/// Given a flight with the simulator's GCS link on, when a third socket repeats the vehicle's
/// own LOCAL_POSITION_NED (read on the GCS link) 3 m higher, with the autopilot's system id,
/// at 100 Hz from the arming on, then the app does not fly on it (every one counted as
/// spoofed) and it lands. Before the pinned sources the vehicle flew into the ground.
#[test]
fn given_a_state_spoof_from_another_address_when_flying_then_ignored_and_it_lands() {
    let _g = one_at_a_time();
    let mut misses = Vec::new();
    for seed in LANDING_SEEDS {
        let (gcs, gcs_port) = gcs_listener();
        let CameraFlight {
            sim,
            app,
            log,
            app_port,
        } = CameraFlight::start(
            &format!("statespoof-{seed}"),
            "statespoof",
            "static",
            seed,
            &["--gcs-local-port", "0", "--gcs-port", &gcs_port.to_string()],
            40.0,
        );
        sim.wait_event("\"armed\"", Duration::from_secs(20));
        let stop = Arc::new(AtomicBool::new(false));
        let stop2 = stop.clone();
        let spoofer = std::thread::spawn(move || {
            let s = UdpSocket::bind("127.0.0.1:0").expect("spoofer socket");
            let (mut rx, mut msgs, mut counters) = (vec![0u8; 2048], vec![], Default::default());
            let mut frame = vec![];
            let mut last: Option<(c::LOCAL_POSITION_NED_DATA, Instant)> = None;
            let (mut n, mut next) = (0u64, Instant::now());
            while !stop2.load(Ordering::Relaxed) {
                if let Ok((len, _)) = gcs.recv_from(&mut rx) {
                    msgs.clear();
                    link::parse_datagram(&rx[..len], &mut msgs, &mut counters);
                    for (h, m) in &msgs {
                        if let (1, MavMessage::LOCAL_POSITION_NED(p)) = (h.system_id, m) {
                            last = Some((p.clone(), Instant::now()));
                        }
                    }
                }
                if let (Some((p, at)), true) = (last.as_ref(), Instant::now() >= next) {
                    next += Duration::from_millis(10);
                    let mut q = p.clone();
                    q.time_boot_ms = p.time_boot_ms + at.elapsed().as_millis() as u32;
                    q.z = p.z - 3.0;
                    let m = MavMessage::LOCAL_POSITION_NED(q);
                    encode_as_autopilot(&mut frame, n as u8, &m);
                    if s.send_to(&frame, ("127.0.0.1", app_port)).is_ok() {
                        n += 1;
                    }
                }
            }
            n
        });
        let (st, report) = finish_fly(app, Duration::from_secs(70));
        stop.store(true, Ordering::Relaxed);
        let sent = spoofer.join().expect("spoofer");
        let outcome = sim.outcome(Duration::from_secs(20));
        assert_clean_exit(st, "dynland fly");
        let spoofed = report["link"]["spoofed"].as_u64().expect("spoofed");
        eprintln!("statespoof seed {seed}: sent {sent}, spoofed {spoofed}, {outcome}");
        assert!(sent > 200, "the spoof ran too short: {sent}");
        assert!(
            spoofed <= sent && spoofed * 10 >= sent * 9,
            "sent {sent}, spoofed {spoofed}: {report}"
        );
        assert_ne!(
            outcome["crash_reason"], "Ground",
            "flew into the ground: {outcome}"
        );
        if landed_with_log(&outcome, &report, &log) {
            return;
        }
        misses.push(format!("seed {seed}: {outcome}"));
    }
    panic!("no landing on seeds {LANDING_SEEDS:?}: {misses:?}");
}

/// The largest jump between consecutive vehicle records (LOCAL_POSITION_NED taken) in a log:
/// the distance of each position from the previous one carried with its velocity, m.
fn largest_vehicle_step_m(log: &Path) -> f64 {
    largest_vehicle_step_until_m(log, f64::INFINITY)
}

/// [`largest_vehicle_step_m`] over the records before autopilot time `t_max_s`.
fn largest_vehicle_step_until_m(log: &Path, t_max_s: f64) -> f64 {
    let mut recs = dynland::log::read_topic::<Value>(log, "/vehicle/state").expect("read vehicle");
    recs.retain(|(t, _)| *t < t_max_s);
    assert!(recs.len() > 50, "{} vehicle records", recs.len());
    let get = |v: &Value, key: &str| -> [f64; 3] {
        [0, 1, 2].map(|i| v[key][i].as_f64().expect("vector"))
    };
    recs.windows(2)
        .map(|w| {
            let dt = w[1].0 - w[0].0;
            let (a, va, b) = (
                get(&w[0].1, "p_ned_m"),
                get(&w[0].1, "v_ned_mps"),
                get(&w[1].1, "p_ned_m"),
            );
            (0..3)
                .map(|i| (b[i] - a[i] - va[i] * dt).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .fold(0.0, f64::max)
}

/// Given the autopilot itself (its pinned address) reporting the vehicle 3 m higher for 0.2 s in
/// flight (a glitch of its estimate: `dynland-sitl --position-glitch-at-s`), when the app flies
/// the static scenario, then it does not fly on those positions (rejected, logged, the app's
/// vehicle state never steps by more than 0.5 m) and it lands.
#[test]
fn given_a_position_glitch_from_the_autopilot_in_flight_then_not_flown_on_and_it_lands() {
    let _g = one_at_a_time();
    // The static flight arms at about 4 s and lands about 6 s later: the glitch is mid-flight.
    let (report, log) = fly_and_land(
        "glitch",
        "static",
        &["--no-gcs", "--position-glitch-at-s", "7.0"],
        40.0,
    );
    let rejected = report["state_gate"]["rejected_positions"]
        .as_u64()
        .expect("rejected_positions");
    // 0.2 s of the 50 Hz stream the app asks for.
    assert!(
        (5..=12).contains(&rejected),
        "rejected {rejected}: {report}"
    );
    let step = largest_vehicle_step_m(&log);
    assert!(step < 0.5, "the app's vehicle state stepped {step:.2} m");
    assert!(
        events(&log)
            .iter()
            .any(|(k, m)| k == "implausible_state" && m.contains("LOCAL_POSITION_NED")),
        "no implausible_state event"
    );
}

/// Given the autopilot's position stepping 3 m up in flight and staying there (an estimator
/// reset the app cannot tell from an impostor: LOCAL_POSITION_NED has no reset counter), when
/// the app flies, then it does not fly on it: the state goes stale and it hands the vehicle
/// back to PX4 (which flies on its own estimate) within a second.
#[test]
fn given_a_persistent_position_jump_in_flight_then_the_app_hands_back() {
    let _g = one_at_a_time();
    let CameraFlight { sim, app, log, .. } = CameraFlight::start(
        "jump",
        "jump",
        "static",
        0,
        &[
            "--no-gcs",
            "--position-glitch-at-s",
            "7.0",
            "--position-glitch-s",
            "1000",
        ],
        40.0,
    );
    let (st, report) = finish_fly(app, Duration::from_secs(60));
    drop(sim);
    assert_clean_exit(st, "dynland fly");
    assert_eq!(end_kind(&report), "handed_back", "report: {report}");
    let reason = report["end"]["reason"].as_str().unwrap_or_default();
    assert!(reason.contains("vehicle state stale"), "reason: {reason}");
    assert_eq!(report["state_gate"]["reanchors"], 0, "{report}");
    // Until the hand-back (after it the app flies nothing; a sample 1 s after the last taken
    // one is taken as a new start).
    let t_failsafe = dynland::log::read_topic::<Value>(&log, "/app/event")
        .expect("events")
        .into_iter()
        .find(|(_, v)| v["kind"] == "failsafe")
        .map(|(t, _)| t)
        .expect("failsafe event");
    let step = largest_vehicle_step_until_m(&log, t_failsafe);
    assert!(step < 0.5, "the app's vehicle state stepped {step:.2} m");
    let ev = events(&log);
    let jump = ev
        .iter()
        .position(|(k, _)| k == "implausible_state")
        .expect("implausible_state event");
    let failsafe = ev
        .iter()
        .position(|(k, _)| k == "failsafe")
        .expect("failsafe event");
    assert!(jump < failsafe, "{ev:?}");
}

/// Given the autopilot's address named (`--autopilot-peer`, the simulator's fixed local port)
/// and an impostor sending the autopilot's HEARTBEAT from the start, when the app is started
/// before the simulator (its camera server not up yet either) and flies the static scenario,
/// then the impostor is ignored (counted as spoofed), the app waits for its camera (saying so)
/// and it lands.
#[test]
fn given_the_autopilot_peer_named_when_an_impostor_claims_its_id_then_ignored_and_it_lands() {
    let _g = one_at_a_time();
    let mut misses = Vec::new();
    for seed in LANDING_SEEDS {
        let dir = tmp_dir(&format!("peer-{seed}"));
        let params = params_for("static", &dir);
        let (app_port, sim_port, cam_port) = (free_udp_port(), free_udp_port(), free_tcp_port());
        let log = dir.join("peer.mcap");
        let stop = Arc::new(AtomicBool::new(false));
        let app = start_fly_with(
            &params,
            app_port,
            &format!("sitl:127.0.0.1:{cam_port}"),
            &log,
            40.0,
            &dir.join("fly.stderr"),
            &["--autopilot-peer", &format!("127.0.0.1:{sim_port}")],
        );
        let (_, sender) = impostor_heartbeats(app_port, stop.clone());
        std::thread::sleep(Duration::from_millis(500));
        let sim = Sim::start_with(
            "static",
            seed,
            app_port,
            Some(cam_port),
            &["--no-gcs", "--offboard-local-port", &sim_port.to_string()],
        );
        let (st, report) = finish_fly(app, Duration::from_secs(70));
        stop.store(true, Ordering::Relaxed);
        let sent = sender.join().expect("impostor");
        let outcome = sim.outcome(Duration::from_secs(20));
        assert_clean_exit(st, "dynland fly");
        let spoofed = report["link"]["spoofed"].as_u64().expect("spoofed");
        // Every impostor heartbeat that was read is spoofed (the last few after the app's exit
        // are not read).
        assert!(
            spoofed <= sent && spoofed + 10 >= sent && spoofed > 10,
            "impostor sent {sent}, spoofed {spoofed}: {report}"
        );
        if outcome["outcome"] == "landed" {
            assert_eq!(end_kind(&report), "landed", "report: {report}");
            assert_log_complete(&log);
            let ev = events(&log);
            assert!(ev.iter().any(|(k, _)| k == "spoofed"));
            assert!(
                ev.iter()
                    .any(|(k, m)| k == "camera" && m.contains("not available")),
                "it said it waits for the camera: {ev:?}"
            );
            assert!(ev.iter().any(|(k, _)| k == "camera_open"), "{ev:?}");
            return;
        }
        misses.push(format!("seed {seed}: {outcome}"));
    }
    panic!("no landing on seeds {LANDING_SEEDS:?}: {misses:?}");
}

/// A DLF1 proxy between the simulator's camera and the app that drops the app's connection
/// after `frames` frames, then accepts its next connection (waited for at most 30 s) and
/// forwards every frame until the simulator's stream ends; returns the connections accepted.
fn dropping_camera_proxy(
    listener: TcpListener,
    sim_port: u16,
    frames: usize,
) -> std::thread::JoinHandle<usize> {
    std::thread::spawn(move || {
        let mut sim = TcpStream::connect(("127.0.0.1", sim_port)).expect("sim camera");
        let (mut header, mut payload) = ([0u8; 32], vec![]);
        let mut accepted = 0;
        // The second connection is waited for at most 30 s (an app that never reopens).
        listener.set_nonblocking(true).expect("nonblocking");
        for limit in [Some(frames), None] {
            let t0 = Instant::now();
            let mut app = loop {
                match listener.accept() {
                    Ok((a, _)) => break a,
                    Err(_) if t0.elapsed() < Duration::from_secs(30) => {
                        std::thread::sleep(Duration::from_millis(20))
                    }
                    Err(_) => return accepted,
                }
            };
            app.set_nonblocking(false).expect("blocking");
            accepted += 1;
            let mut n = 0;
            while limit.is_none_or(|l| n < l) {
                if sim.read_exact(&mut header).is_err() {
                    return accepted;
                }
                let len = u32::from_le_bytes([header[28], header[29], header[30], header[31]]);
                payload.resize(len as usize, 0);
                if sim.read_exact(&mut payload).is_err() {
                    return accepted;
                }
                if app
                    .write_all(&header)
                    .and_then(|_| app.write_all(&payload))
                    .is_err()
                {
                    break;
                }
                n += 1;
            }
            let _ = app.shutdown(std::net::Shutdown::Both);
        }
        accepted
    })
}

/// Given a camera stream that drops 2 s after it started (during the take-off, before the
/// first detection), when the app flies the static scenario, then it reports the end, opens the
/// stream again (with its backoff) and lands on the frames of the new connection.
#[test]
fn given_a_camera_stream_that_drops_then_the_app_reopens_it_and_lands() {
    let _g = one_at_a_time();
    let mut misses = Vec::new();
    for seed in LANDING_SEEDS {
        let dir = tmp_dir(&format!("reopen-{seed}"));
        let params = params_for("static", &dir);
        let (app_port, cam_port) = (free_udp_port(), free_tcp_port());
        let sim = Sim::start("static", seed, app_port, Some(cam_port));
        let listener = TcpListener::bind("127.0.0.1:0").expect("proxy");
        let proxy_port = listener.local_addr().expect("addr").port();
        let proxy = dropping_camera_proxy(listener, cam_port, 60);
        let log = dir.join("reopen.mcap");
        let app = start_fly(
            &params,
            app_port,
            &format!("sitl:127.0.0.1:{proxy_port}"),
            &log,
            40.0,
            &dir.join("fly.stderr"),
        );
        let (st, report) = finish_fly(app, Duration::from_secs(70));
        let outcome = sim.outcome(Duration::from_secs(20));
        let accepted = proxy.join().expect("proxy");
        assert_clean_exit(st, "dynland fly");
        assert_eq!(accepted, 2, "the app connected again");
        let ev = events(&log);
        assert!(
            ev.iter().any(|(k, m)| k == "camera" && m.contains("ended")),
            "{ev:?}"
        );
        assert!(
            ev.iter()
                .any(|(k, m)| k == "camera_open" && m.contains("open again")),
            "{ev:?}"
        );
        if landed_with_log(&outcome, &report, &log) {
            return;
        }
        misses.push(format!("seed {seed}: {outcome}"));
    }
    panic!("no landing on seeds {LANDING_SEEDS:?}: {misses:?}");
}

/// Given a flight in OFFBOARD, when another address sends heartbeats with the autopilot's id
/// claiming POSCTL (a pilot's takeover, forged) at 5 Hz and, once, a burst of five ground-vehicle
/// fixes 40 m north of the real ones (copied from the simulator's GCS link), then neither
/// moves the app: all counted as spoofed, no takeover, and it lands.
#[test]
fn given_a_forged_takeover_and_ground_vehicle_fixes_from_another_address_then_ignored_and_it_lands()
{
    let _g = one_at_a_time();
    let mut misses = Vec::new();
    for seed in LANDING_SEEDS {
        let (gcs, gcs_port) = gcs_listener();
        let CameraFlight {
            sim,
            app,
            log,
            app_port,
        } = CameraFlight::start(
            &format!("forged-{seed}"),
            "forged",
            "static",
            seed,
            &[
                "--gcs-local-port",
                "0",
                "--gcs-port",
                &gcs_port.to_string(),
                "--rover-link",
                "both",
            ],
            40.0,
        );
        sim.wait_event("\"armed\"", Duration::from_secs(20));
        let stop = Arc::new(AtomicBool::new(false));
        let stop2 = stop.clone();
        let forger = std::thread::spawn(move || {
            let s = UdpSocket::bind("127.0.0.1:0").expect("forger socket");
            let (mut rx, mut msgs, mut counters) = (vec![0u8; 2048], vec![], Default::default());
            let (mut frame, mut sent, mut burst_sent) = (vec![], 0u64, false);
            let mut posctl = px4_heartbeat();
            if let MavMessage::HEARTBEAT(h) = &mut posctl {
                h.base_mode |= c::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
                h.system_status = c::MavState::MAV_STATE_ACTIVE;
            }
            let mut next = Instant::now();
            while !stop2.load(Ordering::Relaxed) {
                if let Ok((len, _)) = gcs.recv_from(&mut rx) {
                    msgs.clear();
                    link::parse_datagram(&rx[..len], &mut msgs, &mut counters);
                    for (h, m) in &msgs {
                        if let (2, MavMessage::GLOBAL_POSITION_INT(g), false) =
                            (h.system_id, m, burst_sent)
                        {
                            // 40 m north: 3.6e-4 degrees of latitude.
                            let mut g = g.clone();
                            g.lat += 3_597;
                            let m = MavMessage::GLOBAL_POSITION_INT(g);
                            for k in 0..5u8 {
                                let header = mavlink::MavHeader {
                                    system_id: 2,
                                    component_id: 1,
                                    sequence: k,
                                };
                                frame.clear();
                                mavlink::write_v2_msg(&mut frame, header, &m).expect("encode");
                                if s.send_to(&frame, ("127.0.0.1", app_port)).is_ok() {
                                    sent += 1;
                                }
                            }
                            burst_sent = true;
                        }
                    }
                }
                if Instant::now() >= next {
                    next += Duration::from_millis(200);
                    encode_as_autopilot(&mut frame, sent as u8, &posctl);
                    if s.send_to(&frame, ("127.0.0.1", app_port)).is_ok() {
                        sent += 1;
                    }
                }
            }
            (sent, burst_sent)
        });
        let (st, report) = finish_fly(app, Duration::from_secs(70));
        stop.store(true, Ordering::Relaxed);
        let (sent, burst) = forger.join().expect("forger");
        assert_ne!(end_kind(&report), "taken_over", "report: {report}");
        let outcome = sim.outcome(Duration::from_secs(20));
        assert_clean_exit(st, "dynland fly");
        assert!(burst, "no ground-vehicle fix seen on the GCS link");
        let spoofed = report["link"]["spoofed"].as_u64().expect("spoofed");
        eprintln!("forged seed {seed}: sent {sent}, spoofed {spoofed}, {outcome}");
        assert!(
            spoofed <= sent && spoofed + 3 >= sent && spoofed >= 10,
            "sent {sent}, spoofed {spoofed}: {report}"
        );
        if landed_with_log(&outcome, &report, &log) {
            return;
        }
        misses.push(format!("seed {seed}: {outcome}"));
    }
    panic!("no landing on seeds {LANDING_SEEDS:?}: {misses:?}");
}

/// `params_for(scenario)` with MAVLink signing on: the key file `key` (its timestamp file next
/// to it).
fn signing_params(scenario: &str, dir: &Path, key: &Path) -> PathBuf {
    let p = params_for(scenario, dir);
    let text = std::fs::read_to_string(&p).expect("params");
    let line = text
        .lines()
        .find(|l| l.trim_start().starts_with("signing_key_file"))
        .expect("signing_key_file line");
    let text = text.replacen(
        line,
        &format!("signing_key_file = {:?}", key.display().to_string()),
        1,
    );
    std::fs::write(&p, text).expect("write params");
    p
}

/// A key file with `text` in `dir`.
fn key_file(dir: &Path, name: &str, text: &str) -> PathBuf {
    let k = dir.join(name);
    std::fs::write(&k, format!("{text}\n")).expect("key file");
    let _ = std::fs::remove_file(dir.join(format!("{name}.timestamp")));
    k
}

/// Given MAVLink signing on in the app and the simulated PX4 (one key) and the autopilot's
/// address named only by its IP (`--autopilot-peer 127.0.0.1`: on loopback every sender has
/// it, so the pinned sources do not tell the impostor), when an unsigned sender with the
/// autopilot's system id repeats the vehicle's LOCAL_POSITION_NED 3 m higher at 100 Hz and
/// sends HEARTBEATs in POSCTL at 5 Hz from the arming on, then every one of them is ignored as
/// unsigned (counted), the mission goes on and it lands. Without signing the heartbeats end the
/// flight as a pilot takeover (checked by hand: `taken_over`).
#[test]
fn given_signing_on_when_an_unsigned_sender_claims_the_autopilot_then_nothing_changes_and_it_lands()
{
    let _g = one_at_a_time();
    let mut misses = Vec::new();
    for seed in LANDING_SEEDS {
        let dir = tmp_dir(&format!("signing-{seed}"));
        let key = key_file(&dir, "fleet.key", "dynland e2e passphrase");
        let params = signing_params("static", &dir, &key);
        let (gcs, gcs_port) = gcs_listener();
        let (app_port, cam_port) = (free_udp_port(), free_tcp_port());
        let key_arg = key.display().to_string();
        let sim = Sim::start_with(
            "static",
            seed,
            app_port,
            Some(cam_port),
            &[
                "--gcs-local-port",
                "0",
                "--gcs-port",
                &gcs_port.to_string(),
                "--signing-key",
                &key_arg,
            ],
        );
        let log = dir.join("signing.mcap");
        let app = start_fly_with(
            &params,
            app_port,
            &format!("sitl:127.0.0.1:{cam_port}"),
            &log,
            40.0,
            &dir.join("fly.stderr"),
            &["--autopilot-peer", "127.0.0.1"],
        );
        sim.wait_event("\"armed\"", Duration::from_secs(20));
        let stop = Arc::new(AtomicBool::new(false));
        let stop2 = stop.clone();
        let spoofer = std::thread::spawn(move || {
            let s = UdpSocket::bind("127.0.0.1:0").expect("spoofer socket");
            let (mut rx, mut msgs, mut counters) = (vec![0u8; 2048], vec![], Default::default());
            let mut frame = vec![];
            let mut last: Option<(c::LOCAL_POSITION_NED_DATA, Instant)> = None;
            let (mut n, mut next, mut i) = (0u64, Instant::now(), 0u64);
            while !stop2.load(Ordering::Relaxed) {
                // The GCS link's frames are signed; the spoofer reads them without the key.
                if let Ok((len, _)) = gcs.recv_from(&mut rx) {
                    msgs.clear();
                    link::parse_datagram(&rx[..len], &mut msgs, &mut counters);
                    for (h, m) in &msgs {
                        if let (1, MavMessage::LOCAL_POSITION_NED(p)) = (h.system_id, m) {
                            last = Some((p.clone(), Instant::now()));
                        }
                    }
                }
                if let (Some((p, at)), true) = (last.as_ref(), Instant::now() >= next) {
                    next += Duration::from_millis(10);
                    let m = if i % 20 == 0 {
                        px4_heartbeat()
                    } else {
                        let mut q = p.clone();
                        q.time_boot_ms = p.time_boot_ms + at.elapsed().as_millis() as u32;
                        q.z = p.z - 3.0;
                        MavMessage::LOCAL_POSITION_NED(q)
                    };
                    i += 1;
                    encode_as_autopilot(&mut frame, n as u8, &m);
                    if s.send_to(&frame, ("127.0.0.1", app_port)).is_ok() {
                        n += 1;
                    }
                }
            }
            n
        });
        let (st, report) = finish_fly(app, Duration::from_secs(70));
        stop.store(true, Ordering::Relaxed);
        let sent = spoofer.join().expect("spoofer");
        let outcome = sim.outcome(Duration::from_secs(20));
        assert_clean_exit(st, "dynland fly");
        let l = &report["link"];
        let unsigned = l["unsigned_rejected"].as_u64().expect("unsigned_rejected");
        eprintln!("signing seed {seed}: sent {sent} unsigned, app counted {l}, {outcome}");
        assert!(sent > 200, "the spoof ran too short: {sent}");
        assert!(
            unsigned <= sent && unsigned * 10 >= sent * 9,
            "sent {sent}, unsigned_rejected {unsigned}: {report}"
        );
        assert_eq!(l["bad_signature"], 0, "{report}");
        assert_eq!(l["replayed"], 0, "{report}");
        assert_ne!(end_kind(&report), "taken_over", "{report}");
        assert_ne!(
            outcome["crash_reason"], "Ground",
            "flew into the ground: {outcome}"
        );
        let persisted = std::fs::read_to_string(dir.join("fleet.key.timestamp"))
            .expect("the signing timestamp is persisted");
        assert!(persisted.trim().parse::<u64>().is_ok(), "{persisted}");
        if landed_with_log(&outcome, &report, &log) {
            let ev = events(&log);
            assert!(
                ev.iter()
                    .any(|(k, m)| k == "signing" && m.contains("unsigned")),
                "no signing event: {ev:?}"
            );
            return;
        }
        misses.push(format!("seed {seed}: {outcome}"));
    }
    panic!("no landing on seeds {LANDING_SEEDS:?}: {misses:?}");
}

/// Given the simulated PX4 signing with one key and the app given another, then the app does
/// not fly: the handshake fails with a reason naming MAVLink signing and the key file, and PX4
/// is never armed (it ignores the app's badly signed messages as well).
#[test]
fn given_the_app_with_a_wrong_signing_key_then_it_does_not_fly_and_says_why() {
    let _g = one_at_a_time();
    let dir = tmp_dir("signing-wrong");
    let right = key_file(&dir, "px4.key", &"5a".repeat(32));
    let wrong = key_file(&dir, "app.key", "not the fleet key");
    let params = signing_params("static", &dir, &wrong);
    let app_port = free_udp_port();
    let right_arg = right.display().to_string();
    let sim = Sim::start_with(
        "static",
        0,
        app_port,
        None,
        &["--no-gcs", "--signing-key", &right_arg],
    );
    let log = dir.join("wrong.mcap");
    let app = start_fly(
        &params,
        app_port,
        "none",
        &log,
        30.0,
        &dir.join("fly.stderr"),
    );
    let (st, report) = finish_fly(app, Duration::from_secs(30));
    assert_clean_exit(st, "dynland fly");
    assert_eq!(end_kind(&report), "handshake_failed", "report: {report}");
    let reason = report["end"]["reason"].as_str().unwrap_or_default();
    assert!(
        reason.contains("MAVLink signing") && reason.contains("app.key"),
        "{reason}"
    );
    assert!(
        report["link"]["bad_signature"].as_u64().unwrap_or(0) >= 10,
        "{report}"
    );
    let mut sim_events = vec![];
    while let Ok(l) = sim.events.recv_timeout(Duration::from_millis(500)) {
        sim_events.push(l);
    }
    assert!(
        !sim_events.iter().any(|l| l.contains("\"armed\"")),
        "{sim_events:?}"
    );
    eprintln!("wrong key: {reason}");
}

/// Given a key file that is not a key, then `dynland fly` refuses to start, naming the file,
/// the params key and what is wrong (no panic).
#[test]
fn given_a_bad_signing_key_file_then_fly_refuses_to_start_and_names_it() {
    let dir = tmp_dir("signing-badkey");
    let bad = key_file(&dir, "bad.key", "hex:0123");
    let params = signing_params("static", &dir, &bad);
    let out = Command::new(app_bin())
        .current_dir(root())
        .arg("fly")
        .arg("--params")
        .arg(&params)
        .args([
            "--autopilot",
            &format!("udpin:127.0.0.1:{}", free_udp_port()),
        ])
        .args(["--camera", "none", "--log"])
        .arg(dir.join("bad.mcap"))
        .output()
        .expect("run dynland fly");
    assert!(!out.status.success());
    assert!(
        out.status.code().is_some(),
        "no signal death: {:?}",
        out.status
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad.key")
            && err.contains("app.signing_key_file")
            && err.contains("64 hex digits"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}
