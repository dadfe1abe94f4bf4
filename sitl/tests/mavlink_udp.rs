//! Loopback UDP test of the `dynland-sitl` binary: handshake, climb, telemetry, SIGTERM exit.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead, BufReader, Read};
use std::net::UdpSocket;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use dynland_sitl::link::{encode_v2, parse_datagram};
use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavAutopilot, MavCmd, MavLandedState, MavMessage, MavModeFlag,
    MavResult, MavState, MavType, COMMAND_LONG_DATA, HEARTBEAT_DATA, SET_ATTITUDE_TARGET_DATA,
};
use mavlink::MavHeader;

struct Sim {
    child: Child,
    ready: serde_json::Value,
}

impl Drop for Sim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start_sim(extra: &[&str]) -> Sim {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut child = Command::new(env!("CARGO_BIN_EXE_dynland-sitl"))
        .current_dir(&root)
        .args([
            "--scenario",
            "params/scenarios/moving.toml",
            "--json",
            "--offboard-port",
            "0",
            "--offboard-local-port",
            "0",
            "--no-gcs",
            "--camera-port",
            "0",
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
    Sim { child, ready }
}

const ME: MavHeader = MavHeader {
    system_id: 255,
    component_id: 190,
    sequence: 0,
};

fn send(sock: &UdpSocket, msg: &MavMessage) {
    sock.send(&encode_v2(ME, msg).unwrap()).unwrap();
}

fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn command(command: MavCmd, p1: f32, p2: f32, p3: f32) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p1,
        param2: p2,
        param3: p3,
        param4: 0.0,
        param5: 0.0,
        param6: 0.0,
        param7: 0.0,
        command,
        target_system: 1,
        target_component: 1,
        confirmation: 0,
    })
}

fn attitude(thrust: f32) -> MavMessage {
    MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        time_boot_ms: 0,
        q: [1.0, 0.0, 0.0, 0.0],
        body_roll_rate: 0.0,
        body_pitch_rate: 0.0,
        body_yaw_rate: 0.0,
        thrust,
        target_system: 1,
        target_component: 1,
        type_mask: AttitudeTargetTypemask::from_bits_truncate(7),
        thrust_body: [0.0; 3],
    })
}

#[derive(Default)]
struct Seen {
    heartbeat: Option<HEARTBEAT_DATA>,
    rover_heartbeat: bool,
    rover_fixes: usize,
    acks: Vec<(MavCmd, MavResult)>,
    lpn: Vec<(u32, f32)>,
    landed: Option<MavLandedState>,
}

fn drain(sock: &UdpSocket, seen: &mut Seen) {
    let mut buf = [0u8; 2048];
    while let Ok(n) = sock.recv(&mut buf) {
        for (h, m) in parse_datagram(&buf[..n]) {
            match (h.system_id, m) {
                (1, MavMessage::HEARTBEAT(hb)) => seen.heartbeat = Some(hb),
                (1, MavMessage::COMMAND_ACK(a)) => seen.acks.push((a.command, a.result)),
                (1, MavMessage::LOCAL_POSITION_NED(l)) => seen.lpn.push((l.time_boot_ms, l.z)),
                (1, MavMessage::EXTENDED_SYS_STATE(e)) => seen.landed = Some(e.landed_state),
                (2, MavMessage::HEARTBEAT(_)) => seen.rover_heartbeat = true,
                (2, MavMessage::GLOBAL_POSITION_INT(_)) => seen.rover_fixes += 1,
                _ => {}
            }
        }
    }
}

/// Runs `f` every 20 ms (streaming setpoints) for `dur`, draining the socket.
fn run_for(sock: &UdpSocket, seen: &mut Seen, dur: Duration, thrust: Option<f32>) {
    let t0 = Instant::now();
    while t0.elapsed() < dur {
        if let Some(t) = thrust {
            send(sock, &attitude(t));
        }
        std::thread::sleep(Duration::from_millis(20));
        drain(sock, seen);
    }
}

fn last_ack(seen: &Seen, cmd: MavCmd) -> Option<MavResult> {
    seen.acks.iter().rev().find(|(c, _)| *c == cmd).map(|a| a.1)
}

#[test]
fn binary_handshake_climb_and_clean_exit_over_udp() {
    let mut sim = start_sim(&[]);
    let port = sim.ready["offboard_local_port"].as_u64().unwrap() as u16;
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.connect(("127.0.0.1", port)).unwrap();
    sock.set_nonblocking(true).unwrap();
    let mut seen = Seen::default();

    // The sim has no configured peer: it answers once we talk. EXTENDED_SYS_STATE only streams
    // when asked for (as on PX4's onboard link).
    send(&sock, &heartbeat());
    send(
        &sock,
        &command(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, 245.0, 200_000.0, 0.0),
    );
    run_for(&sock, &mut seen, Duration::from_millis(1500), None);
    let hb = seen.heartbeat.clone().expect("no HEARTBEAT from system 1");
    assert_eq!(hb.mavtype, MavType::MAV_TYPE_QUADROTOR);
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
    assert!(seen.rover_heartbeat, "no ground-vehicle HEARTBEAT");
    assert!(
        seen.rover_fixes >= 2,
        "ground-vehicle fixes: {}",
        seen.rover_fixes
    );
    assert_eq!(
        seen.landed,
        Some(MavLandedState::MAV_LANDED_STATE_ON_GROUND)
    );

    // OFFBOARD while disarmed without a stream: accepted. Arming: refused.
    send(&sock, &command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 6.0, 0.0));
    run_for(&sock, &mut seen, Duration::from_millis(200), None);
    assert_eq!(
        last_ack(&seen, MavCmd::MAV_CMD_DO_SET_MODE),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    send(
        &sock,
        &command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0, 0.0),
    );
    run_for(&sock, &mut seen, Duration::from_millis(200), None);
    assert_eq!(
        last_ack(&seen, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM),
        Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
    );

    // Stream for ~1.3 s at 50 Hz, then arm: accepted.
    run_for(&sock, &mut seen, Duration::from_millis(1300), Some(0.2));
    send(
        &sock,
        &command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0, 0.0),
    );
    run_for(&sock, &mut seen, Duration::from_millis(200), Some(0.2));
    assert_eq!(
        last_ack(&seen, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );

    // Climb with thrust above hover (0.571).
    let n0 = seen.lpn.len();
    let z0 = seen.lpn.last().unwrap().1;
    run_for(&sock, &mut seen, Duration::from_millis(1500), Some(0.72));
    let z1 = seen.lpn.last().unwrap().1;
    assert!(z1 < z0 - 0.3, "did not climb: z {z0} -> {z1}");
    assert_eq!(seen.landed, Some(MavLandedState::MAV_LANDED_STATE_IN_AIR));
    // ~30 Hz LOCAL_POSITION_NED (PX4's onboard default) with increasing time_boot_ms.
    let got = &seen.lpn[n0..];
    assert!(
        got.len() >= 36,
        "only {} LOCAL_POSITION_NED in 1.5 s",
        got.len()
    );
    assert!(got.windows(2).all(|w| w[1].0 > w[0].0));

    // SIGTERM: clean exit with the outcome line.
    let pid = sim.child.id().to_string();
    let st = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    assert!(st.success());
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = sim.child.try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "no exit after SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "{status:?}");
    let mut out = String::new();
    sim.child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    let v: serde_json::Value = serde_json::from_str(out.trim()).expect("outcome JSON");
    assert_eq!(v["outcome"], "interrupted");
    assert!(v["sim_time_s"].as_f64().unwrap() > 4.0);
    assert_eq!(v["seed"], 1);
}

#[test]
fn bad_scenario_exits_2_with_a_message() {
    let dir = std::env::temp_dir().join(format!("dynland-sitl-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.toml");
    std::fs::write(&path, "name = 3\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_dynland-sitl"))
        .args([
            "--scenario",
            path.to_str().unwrap(),
            "--no-gcs",
            "--no-camera",
        ])
        .args(["--offboard-local-port", "0"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml"), "{err}");
}
