//! `dynland-sitl --px4-sim` against a scripted stand-in for PX4's side of the simulator
//! interface (what PX4 v1.17's `simulator_mavlink` does: connect over TCP, one HEARTBEAT, a
//! SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION, then one HIL_ACTUATOR_CONTROLS per
//! HIL_SENSOR). Checks the lockstep, the message set and rates, the sensor frames and units, and
//! PX4's quad-X motor order, without PX4. (The full landing with real PX4 is the opt-in
//! `tests/interop/test_px4_world.py`.)
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use dynland_sitl::link::encode_v2;
use dynland_sitl::link::tcp::take_frames;
use dynland_sitl::px4sim::sensors::isa_pressure_pa;
use mavlink::dialects::common::{
    HilActuatorControlsFlags, HilSensorUpdatedFlags, MavCmd, MavMessage, MavModeFlag,
    COMMAND_LONG_DATA, HEARTBEAT_DATA, HIL_ACTUATOR_CONTROLS_DATA, HIL_SENSOR_DATA,
};
use mavlink::MavHeader;

/// PX4's simulator_mavlink sends as system 1, component 1.
const PX4: MavHeader = MavHeader {
    system_id: 1,
    component_id: 1,
    sequence: 0,
};

struct Sim {
    child: Child,
    ready: serde_json::Value,
    stderr: mpsc::Receiver<String>,
}

impl Drop for Sim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn free_tcp_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn start_sim(extra: &[&str]) -> Sim {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let port = free_tcp_port().to_string();
    let mut child = Command::new(env!("CARGO_BIN_EXE_dynland-sitl"))
        .current_dir(&root)
        .args([
            "--scenario",
            "params/scenarios/moving.toml",
            "--json",
            "--px4-sim",
            "--px4-sim-port",
            &port,
            "--offboard-port",
            "0",
            "--no-camera",
            "--px4-connect-timeout-s",
            "20",
            // Longer than the 600 ms the lockstep check stays silent.
            "--px4-answer-timeout-ms",
            "2000",
        ])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn dynland-sitl");
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let line = rx
        .recv_timeout(Duration::from_secs(20))
        .expect("ready line");
    let ready: serde_json::Value = serde_json::from_str(&line).expect("ready JSON");
    assert_eq!(ready["event"], "ready");
    assert_eq!(ready["mode"], "px4-sim");
    Sim {
        child,
        ready,
        stderr: rx,
    }
}

/// PX4's end of the connection.
struct FakePx4 {
    stream: TcpStream,
    rx: Vec<u8>,
    /// Parsed, not yet handed out.
    pending: std::collections::VecDeque<MavMessage>,
    seq: u8,
}

impl FakePx4 {
    fn connect(sim: &Sim) -> Self {
        let port = sim.ready["px4_sim_port"].as_u64().unwrap() as u16;
        let t0 = Instant::now();
        let stream = loop {
            match TcpStream::connect(("127.0.0.1", port)) {
                Ok(s) => break s,
                Err(_) if t0.elapsed() < Duration::from_secs(10) => {
                    std::thread::sleep(Duration::from_millis(20))
                }
                Err(e) => panic!("connect: {e}"),
            }
        };
        stream.set_nodelay(true).unwrap();
        Self {
            stream,
            rx: Vec::new(),
            pending: std::collections::VecDeque::new(),
            seq: 0,
        }
    }

    fn send(&mut self, msg: &MavMessage) {
        let h = MavHeader {
            sequence: self.seq,
            ..PX4
        };
        self.seq = self.seq.wrapping_add(1);
        self.stream.write_all(&encode_v2(h, msg).unwrap()).unwrap();
    }

    /// What arrives within `wait` (and what was left over).
    fn recv(&mut self, wait: Duration) -> Vec<MavMessage> {
        if !self.pending.is_empty() {
            return self.pending.drain(..).collect();
        }
        self.stream
            .set_read_timeout(Some(wait.max(Duration::from_millis(1))))
            .unwrap();
        let mut buf = [0u8; 16384];
        if let Ok(n) = self.stream.read(&mut buf) {
            self.rx.extend_from_slice(&buf[..n]);
        }
        let mut out = Vec::new();
        take_frames(&mut self.rx, &mut out);
        out.into_iter().map(|(_, m)| m).collect()
    }

    /// Reads until the next HIL_SENSOR (and returns it with everything before it).
    fn until_sensor(&mut self, wait: Duration) -> (Option<HIL_SENSOR_DATA>, Vec<MavMessage>) {
        let t0 = Instant::now();
        let mut seen = Vec::new();
        while t0.elapsed() < wait {
            let mut batch: std::collections::VecDeque<MavMessage> =
                self.recv(Duration::from_millis(50)).into();
            while let Some(m) = batch.pop_front() {
                if let MavMessage::HIL_SENSOR(s) = &m {
                    let s = s.clone();
                    seen.push(m);
                    self.pending.extend(batch);
                    return (Some(s), seen);
                }
                seen.push(m);
            }
        }
        (None, seen)
    }

    /// One lockstep answer: armed or not, motor outputs 0..1 (PX4's quad-X order).
    fn answer(&mut self, time_usec: u64, armed: bool, motors: [f32; 4]) {
        let mut controls = [0.0f32; 16];
        controls[..4].copy_from_slice(&motors);
        let mut mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if armed {
            mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        self.send(&MavMessage::HIL_ACTUATOR_CONTROLS(
            HIL_ACTUATOR_CONTROLS_DATA {
                time_usec,
                flags: HilActuatorControlsFlags::HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP,
                controls,
                mode,
            },
        ));
    }

    /// Flies `steps` lockstep steps at `motors`; every message the simulator sent, in order.
    fn fly(&mut self, steps: usize, armed: bool, motors: [f32; 4]) -> Vec<MavMessage> {
        let mut all = Vec::new();
        for _ in 0..steps {
            let (s, seen) = self.until_sensor(Duration::from_secs(5));
            let s = s.expect("a HIL_SENSOR every lockstep step");
            all.extend(seen);
            self.answer(s.time_usec, armed, motors);
        }
        all
    }
}

fn hello(px4: &mut FakePx4) {
    px4.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        autopilot: mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_PX4,
        ..HEARTBEAT_DATA::default()
    }));
    px4.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        param1: 115.0,
        param2: 5000.0,
        ..COMMAND_LONG_DATA::default()
    }));
}

fn sensors(msgs: &[MavMessage]) -> Vec<&HIL_SENSOR_DATA> {
    msgs.iter()
        .filter_map(|m| match m {
            MavMessage::HIL_SENSOR(s) => Some(s),
            _ => None,
        })
        .collect()
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    s / n.max(1) as f64
}

/// Given the simulator waiting for PX4, when the stand-in connects and says hello, then
/// HIL_SENSOR flows at 4 ms of PX4 time per message; at rest the accelerometer reads -g on FRD z,
/// the gyro zero, the magnetometer the scenario's earth field (north-facing: x = H cos D, y =
/// H sin D, z = |B| sin I) in gauss, the barometer the ISA pressure of the origin's altitude in
/// hPa (within its seeded offset) with all three baro bits set; HIL_GPS is at the origin-relative
/// start point; once lockstep begins, no HIL_SENSOR comes without an answer.
#[test]
fn at_rest_sensors_frames_units_and_lockstep() {
    let sim = start_sim(&["--speed", "20", "--time-limit-s", "30"]);
    let mut px4 = FakePx4::connect(&sim);
    hello(&mut px4);
    // Before the first answer the simulator free-runs (PX4 boots on these).
    let mut boot = Vec::new();
    let t0 = Instant::now();
    while sensors(&boot).len() < 250 && t0.elapsed() < Duration::from_secs(20) {
        boot.extend(px4.recv(Duration::from_millis(50)));
    }
    let s = sensors(&boot);
    assert!(s.len() >= 250, "only {} HIL_SENSOR in free run", s.len());
    for w in s.windows(2) {
        assert_eq!(w[1].time_usec - w[0].time_usec, 4000, "one step = 4 ms");
    }
    let ax = mean(s.iter().map(|m| f64::from(m.xacc)));
    let ay = mean(s.iter().map(|m| f64::from(m.yacc)));
    let az = mean(s.iter().map(|m| f64::from(m.zacc)));
    assert!(ax.abs() < 0.2 && ay.abs() < 0.2, "level: ({ax}, {ay})");
    assert!((az + 9.80665).abs() < 0.2, "FRD z reads -g at rest: {az}");
    let gz = mean(s.iter().map(|m| f64::from(m.zgyro).abs()));
    assert!(gz < 0.03, "gyro at rest: {gz}");
    let mag: Vec<_> = s
        .iter()
        .filter(|m| {
            m.fields_updated
                .contains(HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_XMAG)
        })
        .collect();
    let (d, i, b) = (-14.083f64.to_radians(), 66.264f64.to_radians(), 0.5122);
    let mx = mean(mag.iter().map(|m| f64::from(m.xmag)));
    let my = mean(mag.iter().map(|m| f64::from(m.ymag)));
    let mz = mean(mag.iter().map(|m| f64::from(m.zmag)));
    assert!((mx - b * i.cos() * d.cos()).abs() < 0.03, "mag x {mx}");
    assert!((my - b * i.cos() * d.sin()).abs() < 0.03, "mag y {my}");
    assert!((mz - b * i.sin()).abs() < 0.03, "mag z {mz}");
    let baro: Vec<_> = s
        .iter()
        .filter(|m| m.fields_updated.bits() & 0x1A00 == 0x1A00)
        .collect();
    assert!(
        !baro.is_empty(),
        "PX4 takes baro only with bits 9, 11, 12 together"
    );
    let p = mean(baro.iter().map(|m| f64::from(m.abs_pressure)));
    // Origin 10 m AMSL, feet on the ground: the centre of mass 5 cm up; offset 1 sigma 0.5 m.
    let p_ref = isa_pressure_pa(10.05) / 100.0;
    assert!((p - p_ref).abs() < 0.25, "baro {p} hPa vs ISA {p_ref} hPa");
    let gps: Vec<_> = boot
        .iter()
        .filter_map(|m| match m {
            MavMessage::HIL_GPS(g) => Some(g),
            _ => None,
        })
        .collect();
    assert!(!gps.is_empty());
    let g = gps[gps.len() - 1];
    assert_eq!(g.fix_type, 3);
    assert!(g.satellites_visible >= 6 && g.eph <= 300 && g.epv <= 500);
    // Start point (-1.5, -2.7) m NE of the origin 42.36139 N, -71.09056 E (1e-5 deg ~ 1.1 m).
    let lat = f64::from(g.lat) * 1e-7;
    let lon = f64::from(g.lon) * 1e-7;
    assert!(
        (lat - (42.36139 - 1.5 / 111_000.0)).abs() < 2e-5,
        "lat {lat}"
    );
    assert!(
        (lon - (-71.09056 - 2.7 / (111_000.0 * 42.36139f64.to_radians().cos()))).abs() < 3e-5,
        "lon {lon}"
    );
    assert!(
        boot.iter()
            .any(|m| matches!(m, MavMessage::HIL_STATE_QUATERNION(_))),
        "ground truth at the interval PX4 asked for"
    );

    // Lockstep: from the first answer on, one HIL_SENSOR per answer.
    px4.fly(50, false, [0.0; 4]);
    let (last, _) = px4.until_sensor(Duration::from_secs(2));
    let last = last.unwrap();
    let silent = px4.recv(Duration::from_millis(600));
    assert!(
        sensors(&silent).is_empty(),
        "no step without PX4's answer: {} HIL_SENSOR arrived",
        sensors(&silent).len()
    );
    px4.answer(last.time_usec, false, [0.0; 4]);
    let (next, _) = px4.until_sensor(Duration::from_secs(2));
    assert_eq!(next.unwrap().time_usec, last.time_usec + 4000);
}

/// Given the stand-in armed in lockstep, when it commands the motors in PX4's quad-X order
/// (1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW), then: all four above
/// hover climb (HIL_STATE vz < 0, the baro pressure falls, the GPS altitude rises); more on the
/// right pair rolls left (gyro x falls), more on the front pair pitches up (gyro y rises), more
/// on the counter-clockwise pair yaws right (gyro z rises).
#[test]
fn motor_order_and_body_frame() {
    let sim = start_sim(&["--speed", "20", "--time-limit-s", "60"]);
    let hover = sim.ready["hover_thrust"].as_f64().unwrap() as f32;
    let mut px4 = FakePx4::connect(&sim);
    hello(&mut px4);
    px4.fly(50, false, [0.0; 4]);
    let up = hover + 0.15;
    let climb = px4.fly(250, true, [up; 4]);
    let s = sensors(&climb);
    let baro: Vec<f64> = s
        .iter()
        .filter(|m| m.fields_updated.bits() & 0x1A00 == 0x1A00)
        .map(|m| f64::from(m.abs_pressure))
        .collect();
    assert!(
        baro[baro.len() - 1] < baro[0] - 0.03,
        "pressure falls in the climb: {} -> {}",
        baro[0],
        baro[baro.len() - 1]
    );
    let vz: Vec<i16> = climb
        .iter()
        .filter_map(|m| match m {
            MavMessage::HIL_STATE_QUATERNION(q) => Some(q.vz),
            _ => None,
        })
        .collect();
    assert!(
        *vz.last().unwrap() < -30,
        "climbing: vz {} cm/s",
        vz.last().unwrap()
    );
    let alts: Vec<i32> = climb
        .iter()
        .filter_map(|m| match m {
            MavMessage::HIL_GPS(g) => Some(g.alt),
            _ => None,
        })
        .collect();
    assert!(
        alts[alts.len() - 1] > alts[0] + 200,
        "GPS altitude rises: {alts:?}"
    );

    let gyro = |msgs: &[MavMessage]| {
        let s = sensors(msgs);
        let n = s.len();
        let tail = &s[n - 5..];
        (
            mean(tail.iter().map(|m| f64::from(m.xgyro))),
            mean(tail.iter().map(|m| f64::from(m.ygyro))),
            mean(tail.iter().map(|m| f64::from(m.zgyro))),
        )
    };
    let d = 0.08f32;
    let base = gyro(&px4.fly(5, true, [hover; 4]));
    // Right pair (1 front-right, 4 rear-right) up: roll left.
    let r = gyro(&px4.fly(25, true, [hover + d, hover - d, hover - d, hover + d]));
    assert!(r.0 < base.0 - 0.3, "roll rate {} -> {}", base.0, r.0);
    px4.fly(25, true, [hover - d, hover + d, hover + d, hover - d]);
    let base = gyro(&px4.fly(5, true, [hover; 4]));
    // Front pair (1 front-right, 3 front-left) up: pitch up.
    let p = gyro(&px4.fly(25, true, [hover + d, hover - d, hover + d, hover - d]));
    assert!(p.1 > base.1 + 0.3, "pitch rate {} -> {}", base.1, p.1);
    px4.fly(25, true, [hover - d, hover + d, hover - d, hover + d]);
    let base = gyro(&px4.fly(5, true, [hover; 4]));
    // Counter-clockwise pair (1, 2) up: their reaction turns the body clockwise from above.
    let y = gyro(&px4.fly(50, true, [hover + d, hover + d, hover - d, hover - d]));
    assert!(y.2 > base.2 + 0.05, "yaw rate {} -> {}", base.2, y.2);
}

/// Given PX4 connected and in lockstep, when it goes away (its connection closes), then the
/// simulator ends by itself with the outcome `px4_gone` and exit code 1.
#[test]
fn px4_leaving_ends_the_run() {
    let mut sim = start_sim(&["--speed", "20", "--time-limit-s", "60"]);
    let mut px4 = FakePx4::connect(&sim);
    hello(&mut px4);
    px4.fly(20, false, [0.0; 4]);
    drop(px4);
    let t0 = Instant::now();
    let status = loop {
        if let Some(st) = sim.child.try_wait().unwrap() {
            break st;
        }
        assert!(t0.elapsed() < Duration::from_secs(20), "still running");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(status.code(), Some(1));
    let mut out = String::new();
    sim.child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["outcome"], "px4_gone", "{out}");
    while let Ok(l) = sim.stderr.try_recv() {
        assert!(!l.contains("panicked"), "{l}");
    }
}
