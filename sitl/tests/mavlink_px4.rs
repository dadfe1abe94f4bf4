//! The pure PX4 emulator's handshake rules, encodings and failsafes.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use dynland_sitl::px4::{
    LandedState, OffboardLossAction, Px4Config, Px4Emulator, Px4Mode, RoverConfig, RoverEmulator,
    RoverFix, VehicleTruth, FORCE_ARM_DISARM_MAGIC,
};
use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavCmd, MavMessage, MavResult, COMMAND_LONG_DATA,
    SET_ATTITUDE_TARGET_DATA, TIMESYNC_DATA,
};
use mavlink::MavHeader;
use nalgebra::{UnitQuaternion, Vector3};

const APP: MavHeader = MavHeader {
    system_id: 255,
    component_id: 190,
    sequence: 0,
};

fn emu() -> Px4Emulator {
    Px4Emulator::new(&Px4Config {
        hover_thrust_norm: 0.57,
        ..Px4Config::default()
    })
    .unwrap()
}

fn cmd(command: MavCmd, p: [f32; 7]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command,
        target_system: 1,
        target_component: 1,
        confirmation: 0,
    })
}

fn arm(force: bool) -> MavMessage {
    let p2 = if force { FORCE_ARM_DISARM_MAGIC } else { 0.0 };
    cmd(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, p2, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

fn disarm(force: bool) -> MavMessage {
    let p2 = if force { FORCE_ARM_DISARM_MAGIC } else { 0.0 };
    cmd(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [0.0, p2, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

fn set_mode(main: u8, sub: u8) -> MavMessage {
    cmd(
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, f32::from(main), f32::from(sub), 0.0, 0.0, 0.0, 0.0],
    )
}

fn attitude_sp(thrust: f32) -> MavMessage {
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

/// The single COMMAND_ACK among the replies: (command, result, target ids).
fn ack_of(replies: &[(MavHeader, MavMessage)]) -> (MavCmd, MavResult, u8, u8) {
    let acks: Vec<_> = replies
        .iter()
        .filter_map(|(h, m)| match m {
            MavMessage::COMMAND_ACK(a) => {
                assert_eq!((h.system_id, h.component_id), (1, 1));
                Some((a.command, a.result, a.target_system, a.target_component))
            }
            _ => None,
        })
        .collect();
    assert_eq!(acks.len(), 1, "{replies:?}");
    acks[0]
}

fn result(e: &mut Px4Emulator, t: f64, m: &MavMessage) -> MavResult {
    ack_of(&e.handle(t, &APP, m)).1
}

fn ground() -> VehicleTruth {
    VehicleTruth::at_rest(Vector3::new(0.0, 0.0, -0.05), true)
}

fn airborne(z: f64) -> VehicleTruth {
    VehicleTruth::at_rest(Vector3::new(0.0, 0.0, z), false)
}

/// In the air at `z`, moving down at `vz` (negative: climbing).
fn moving(z: f64, vz: f64) -> VehicleTruth {
    VehicleTruth {
        v_ned_mps: Vector3::new(0.0, 0.0, vz),
        ..airborne(z)
    }
}

/// Climbing at 1 m/s: the land detector sees a take-off (it knows no contact, only the
/// estimate and its thrust).
fn climbing(z: f64) -> VehicleTruth {
    moving(z, -1.0)
}

/// An emulator armed in OFFBOARD from the ground (1.2 s of setpoints first), then 0.5 s of
/// climbing: in the air; returns it and the time.
fn armed_in_air() -> (Px4Emulator, f64) {
    let mut e = emu();
    e.tick(0.0, &ground());
    e.handle(0.0, &APP, &set_mode(6, 0));
    let t = stream(&mut e, 0.0, 1.2, 50.0, &ground());
    assert_eq!(
        result(&mut e, t, &arm(false)),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let t = stream(&mut e, t, t + 0.5, 50.0, &climbing(-1.0));
    assert_eq!(e.landed_state(), LandedState::InAir);
    (e, t)
}

/// Streams attitude setpoints at `hz` from `t0` to `t1`, ticking at 100 Hz.
fn stream(e: &mut Px4Emulator, t0: f64, t1: f64, hz: f64, truth: &VehicleTruth) -> f64 {
    stream_thrust(e, t0, t1, hz, truth, 0.3)
}

/// As [`stream`], with a given thrust.
fn stream_thrust(
    e: &mut Px4Emulator,
    t0: f64,
    t1: f64,
    hz: f64,
    truth: &VehicleTruth,
    thrust: f32,
) -> f64 {
    let mut t = t0;
    let mut next_sp = t0;
    while t < t1 {
        if t + 1e-9 >= next_sp {
            e.handle(t, &APP, &attitude_sp(thrust));
            next_sp += 1.0 / hz;
        }
        e.tick(t, truth);
        t += 0.01;
    }
    t
}

#[test]
fn custom_mode_encoding_round_trips() {
    for m in Px4Mode::ALL {
        let c = m.custom_mode();
        assert_eq!(c & 0xffff, 0, "{m:?}");
        assert_eq!(Px4Mode::from_custom_mode(c), Some(m), "{m:?}");
        let main = ((c >> 16) & 0xff) as u8;
        let sub = ((c >> 24) & 0xff) as u8;
        assert_eq!(Px4Mode::from_main_sub(main, sub), Some(m));
    }
    // PX4's numbers.
    assert_eq!(Px4Mode::Offboard.custom_mode(), 6 << 16);
    assert_eq!(Px4Mode::Posctl.custom_mode(), 3 << 16);
    assert_eq!(Px4Mode::AutoLoiter.custom_mode(), (4 << 16) | (3 << 24));
    assert_eq!(Px4Mode::AutoLand.custom_mode(), (4 << 16) | (6 << 24));
    assert_eq!(Px4Mode::AutoTakeoff.custom_mode(), (4 << 16) | (2 << 24));
    assert_eq!(Px4Mode::Stabilized.custom_mode(), 7 << 16);
    assert_eq!(Px4Mode::from_main_sub(9, 0), None);
    assert_eq!(
        Px4Mode::from_command_params(6.0, 0.0),
        Some(Px4Mode::Offboard)
    );
    assert_eq!(
        Px4Mode::from_command_params(4.0, 6.0),
        Some(Px4Mode::AutoLand)
    );
    assert_eq!(Px4Mode::from_command_params(f32::NAN, 0.0), None);
}

#[test]
fn heartbeat_is_a_px4_quadrotor_with_mode_and_armed_flag() {
    let mut e = emu();
    e.tick(0.0, &ground());
    let (h, m) = e.heartbeat();
    assert_eq!((h.system_id, h.component_id), (1, 1));
    let MavMessage::HEARTBEAT(hb) = m else {
        panic!("not a heartbeat")
    };
    assert_eq!(hb.mavtype as u32, 2);
    assert_eq!(hb.autopilot as u32, 12);
    assert_eq!(
        Px4Mode::from_custom_mode(hb.custom_mode),
        Some(Px4Mode::AutoLoiter)
    );
    assert_eq!(hb.base_mode.bits() & 128, 0);
    assert_eq!(hb.base_mode.bits() & 1, 1);
    assert_eq!(hb.system_status as u32, 3); // STANDBY
    assert_eq!(
        result(&mut e, 0.1, &arm(false)),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let MavMessage::HEARTBEAT(hb) = e.heartbeat().1 else {
        panic!("not a heartbeat")
    };
    assert_eq!(hb.base_mode.bits() & 128, 128);
    assert_eq!(hb.system_status as u32, 4); // ACTIVE
}

#[test]
fn offboard_selectable_disarmed_but_arming_needs_a_live_stream() {
    let mut e = emu();
    e.tick(0.0, &ground());
    // OFFBOARD with no stream while disarmed: accepted.
    assert_eq!(
        result(&mut e, 0.5, &set_mode(6, 0)),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(e.mode(), Px4Mode::Offboard);
    // Arming then: refused, temporarily.
    let replies = e.handle(0.6, &APP, &arm(false));
    let (c, r, ts, tc) = ack_of(&replies);
    assert_eq!(c, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
    assert_eq!(r, MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
    assert_eq!((ts, tc), (255, 190), "ack carries the requester's ids");
    assert!(!e.armed());
    // 0.5 s of setpoints at 50 Hz: still too early.
    let t = stream(&mut e, 1.0, 1.5, 50.0, &ground());
    assert_eq!(
        result(&mut e, t, &arm(false)),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    // About 1 s of setpoints: accepted.
    let t = stream(&mut e, t, 2.1, 50.0, &ground());
    assert!(e.offboard_available(t));
    assert_eq!(
        result(&mut e, t, &arm(false)),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert!(e.armed());
    // The setpoint is passed to the attitude loop.
    assert!((e.attitude_command().thrust_norm - 0.3).abs() < 1e-6);
}

#[test]
fn a_stream_slower_than_2_hz_never_becomes_available() {
    let mut e = emu();
    e.handle(0.0, &APP, &set_mode(6, 0));
    let t = stream(&mut e, 0.0, 3.0, 1.5, &ground());
    assert!(!e.offboard_available(t - 0.01));
    assert_eq!(
        result(&mut e, t, &arm(false)),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    // Force arming bypasses the check.
    assert_eq!(
        result(&mut e, t, &arm(true)),
        MavResult::MAV_RESULT_ACCEPTED
    );
}

#[test]
fn entering_offboard_in_flight_needs_the_stream() {
    let mut e = emu();
    e.tick(0.0, &ground());
    assert_eq!(
        result(&mut e, 0.0, &arm(false)),
        MavResult::MAV_RESULT_ACCEPTED
    );
    for i in 0..100 {
        e.tick(0.01 * f64::from(i), &climbing(-2.0));
    }
    assert_eq!(e.landed_state(), LandedState::InAir);
    assert_eq!(
        result(&mut e, 1.0, &set_mode(6, 0)),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    assert_eq!(e.mode(), Px4Mode::AutoLoiter);
    let t = stream(&mut e, 1.0, 2.2, 20.0, &airborne(-2.0));
    assert_eq!(
        result(&mut e, t, &set_mode(6, 0)),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(e.mode(), Px4Mode::Offboard);
}

#[test]
fn offboard_loss_after_1_s_switches_to_hold_or_land() {
    for (action, expected) in [
        (OffboardLossAction::Hold, Px4Mode::AutoLoiter),
        (OffboardLossAction::Land, Px4Mode::AutoLand),
    ] {
        let mut e = Px4Emulator::new(&Px4Config {
            hover_thrust_norm: 0.57,
            offboard_loss_action: action,
            ..Px4Config::default()
        })
        .unwrap();
        e.handle(0.0, &APP, &set_mode(6, 0));
        let t = stream(&mut e, 0.0, 1.2, 50.0, &ground());
        assert_eq!(
            result(&mut e, t, &arm(false)),
            MavResult::MAV_RESULT_ACCEPTED
        );
        let t = stream(&mut e, t, 3.0, 50.0, &airborne(-1.5));
        let last_sp = t - 0.01;
        assert_eq!(e.mode(), Px4Mode::Offboard);
        // Setpoints stop: still OFFBOARD just under 1 s later, hold / land after it.
        let mut now = t;
        let mut switched_at = None;
        while now < t + 2.0 {
            // Descending (as AUTO.LAND would): no blocked descent for the land detector.
            let out = e.tick(now, &moving(-1.5, 0.7));
            if switched_at.is_none() && e.mode() != Px4Mode::Offboard {
                switched_at = Some(now);
                assert!(out
                    .iter()
                    .any(|(_, m)| matches!(m, MavMessage::STATUSTEXT(_))));
            }
            now += 0.01;
        }
        let dt = switched_at.expect("failsafe did not fire") - last_sp;
        assert!(
            (1.0..1.05).contains(&dt),
            "switched {dt} s after the last setpoint"
        );
        assert_eq!(e.mode(), expected);
        assert!(e.armed());
        // The autopilot now flies itself: level-ish attitude, thrust near hover.
        let c = e.attitude_command();
        assert!(c.thrust_norm > 0.3 && c.thrust_norm < 0.9, "{c:?}");
    }
}

#[test]
fn disarm_in_flight_refused_unless_forced_or_landed() {
    let mut e = emu();
    e.tick(0.0, &ground());
    assert_eq!(
        result(&mut e, 0.0, &arm(false)),
        MavResult::MAV_RESULT_ACCEPTED
    );
    for i in 0..50 {
        e.tick(0.01 * f64::from(i), &climbing(-1.0));
    }
    assert_eq!(
        result(&mut e, 0.5, &disarm(false)),
        MavResult::MAV_RESULT_DENIED
    );
    assert!(e.armed());
    assert_eq!(
        result(&mut e, 0.5, &disarm(true)),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert!(!e.armed());

    // Landed (low thrust and no vertical movement for the three detector stages, 3 x 0.3 s):
    // plain disarm accepted; refused before the detector has said so.
    let (mut e, t) = armed_in_air();
    let t1 = stream_thrust(&mut e, t, t + 0.6, 50.0, &ground(), 0.05);
    assert_eq!(
        e.landed_state(),
        LandedState::InAir,
        "not yet: 0.6 s < 0.9 s"
    );
    assert_eq!(
        result(&mut e, t1, &disarm(false)),
        MavResult::MAV_RESULT_DENIED
    );
    let t2 = stream_thrust(&mut e, t1, t + 1.0, 50.0, &ground(), 0.05);
    assert_eq!(e.landed_state(), LandedState::OnGround);
    assert_eq!(
        result(&mut e, t2, &disarm(false)),
        MavResult::MAV_RESULT_ACCEPTED
    );
}

#[test]
fn unknown_command_is_unsupported_and_other_targets_are_ignored() {
    let mut e = emu();
    let replies = e.handle(0.0, &APP, &cmd(MavCmd::MAV_CMD_DO_SET_SERVO, [0.0; 7]));
    assert_eq!(ack_of(&replies).1, MavResult::MAV_RESULT_UNSUPPORTED);
    // Addressed to another system: no answer.
    let MavMessage::COMMAND_LONG(mut c) = arm(false) else {
        unreachable!()
    };
    c.target_system = 7;
    assert!(e.handle(0.0, &APP, &MavMessage::COMMAND_LONG(c)).is_empty());
    // Modes the emulator does not fly are denied.
    assert_eq!(
        result(&mut e, 0.0, &set_mode(1, 0)),
        MavResult::MAV_RESULT_DENIED
    );
    // DO_SET_MODE without the custom-mode flag is denied.
    let m = cmd(
        MavCmd::MAV_CMD_DO_SET_MODE,
        [0.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(result(&mut e, 0.0, &m), MavResult::MAV_RESULT_DENIED);
    // Hold, land, position: accepted.
    for (main, sub, mode) in [
        (4, 3, Px4Mode::AutoLoiter),
        (4, 6, Px4Mode::AutoLand),
        (3, 0, Px4Mode::Posctl),
    ] {
        assert_eq!(
            result(&mut e, 0.0, &set_mode(main, sub)),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(e.mode(), mode);
    }
}

#[test]
fn timesync_request_is_answered_with_our_clock() {
    let mut e = emu();
    let req = MavMessage::TIMESYNC(TIMESYNC_DATA {
        tc1: 0,
        ts1: 123_456_789,
        target_system: 0,
        target_component: 0,
    });
    let out = e.handle(2.5, &APP, &req);
    assert_eq!(out.len(), 1);
    let MavMessage::TIMESYNC(t) = &out[0].1 else {
        panic!("{out:?}")
    };
    assert_eq!(t.ts1, 123_456_789);
    assert_eq!(t.tc1, 2_500_000_000);
    assert_eq!((t.target_system, t.target_component), (255, 190));
    // A reply (tc1 != 0) is not answered.
    let rep = MavMessage::TIMESYNC(TIMESYNC_DATA {
        tc1: 5,
        ts1: 6,
        target_system: 1,
        target_component: 1,
    });
    assert!(e.handle(2.6, &APP, &rep).is_empty());
}

#[test]
fn telemetry_rates_and_timestamps() {
    let mut e = emu();
    let mut counts = std::collections::HashMap::<&'static str, usize>::new();
    let truth = VehicleTruth {
        q_ned_frd: UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3),
        ..airborne(-1.0)
    };
    let mut last_lpn_ms = 0;
    for i in 0..1000 {
        let t = f64::from(i) * 0.002; // 500 Hz for 2 s
        for (_, m) in e.tick(t, &truth) {
            let name = match &m {
                MavMessage::HEARTBEAT(_) => "HEARTBEAT",
                MavMessage::LOCAL_POSITION_NED(l) => {
                    last_lpn_ms = l.time_boot_ms;
                    "LOCAL_POSITION_NED"
                }
                MavMessage::ATTITUDE_QUATERNION(a) => {
                    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                        f64::from(a.q1),
                        f64::from(a.q2),
                        f64::from(a.q3),
                        f64::from(a.q4),
                    ));
                    assert!(q.angle_to(&truth.q_ned_frd) < 1e-6);
                    "ATTITUDE_QUATERNION"
                }
                MavMessage::EXTENDED_SYS_STATE(_) => "EXTENDED_SYS_STATE",
                MavMessage::SYS_STATUS(_) => "SYS_STATUS",
                MavMessage::ATTITUDE_TARGET(_) => "ATTITUDE_TARGET",
                MavMessage::ATTITUDE(_) => "ATTITUDE",
                _ => "other",
            };
            *counts.entry(name).or_default() += 1;
        }
    }
    // PX4's onboard-link defaults: LOCAL_POSITION_NED ~30 Hz, ATTITUDE_QUATERNION 50 Hz,
    // ATTITUDE ~145 Hz (as often as the 500 Hz tick allows), HEARTBEAT 1 Hz, no
    // EXTENDED_SYS_STATE unless requested.
    assert_eq!(counts["HEARTBEAT"], 2);
    assert_eq!(counts["SYS_STATUS"], 2);
    assert!(
        (59..=61).contains(&counts["LOCAL_POSITION_NED"]),
        "{counts:?}"
    );
    assert!(
        (99..=101).contains(&counts["ATTITUDE_QUATERNION"]),
        "{counts:?}"
    );
    assert!((240..=292).contains(&counts["ATTITUDE"]), "{counts:?}");
    assert!(!counts.contains_key("EXTENDED_SYS_STATE"), "{counts:?}");
    assert!(counts["ATTITUDE_TARGET"] >= 40);
    assert!((1960..=1998).contains(&last_lpn_ms), "{last_lpn_ms}");
    // Requested at 5 Hz: streamed.
    let req = cmd(
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [245.0, 200_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(result(&mut e, 2.0, &req), MavResult::MAV_RESULT_ACCEPTED);
    let mut ess = 0;
    for i in 1000..2000 {
        let t = f64::from(i) * 0.002;
        ess += e
            .tick(t, &truth)
            .iter()
            .filter(|(_, m)| matches!(m, MavMessage::EXTENDED_SYS_STATE(_)))
            .count();
    }
    assert!((9..=11).contains(&ess), "{ess}");
}

#[test]
fn set_message_interval_changes_a_stream() {
    let mut e = emu();
    let m = cmd(
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [32.0, 10_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(result(&mut e, 0.0, &m), MavResult::MAV_RESULT_ACCEPTED);
    assert!((e.rates().local_position_ned_hz - 100.0).abs() < 1e-9);
}

#[test]
fn hold_keeps_the_position_and_land_descends_then_disarms() {
    let mut e = emu();
    e.tick(0.0, &ground());
    e.handle(0.0, &APP, &arm(false));
    for i in 0..20 {
        e.tick(0.01 * f64::from(i), &climbing(-2.0));
    }
    // Hold at 2 m: below the target -> more than hover thrust, level.
    e.handle(0.2, &APP, &set_mode(4, 3));
    e.tick(0.21, &airborne(-2.0));
    e.tick(0.22, &airborne(-1.8));
    let c = e.attitude_command();
    assert!(c.thrust_norm > 0.57, "{c:?}");
    assert!(c.q_ned_frd.angle() < 0.05);
    // Land: descent commanded (thrust below hover at zero vertical speed).
    e.handle(0.3, &APP, &set_mode(4, 6));
    e.tick(0.31, &airborne(-1.8));
    e.tick(0.32, &airborne(-1.8));
    assert!(e.attitude_command().thrust_norm < 0.57);
    assert_eq!(e.landed_state(), LandedState::Landing);
    // Ground contact (a blocked descent): landed after the three stages, then disarmed.
    let mut t = 0.4;
    while t < 1.5 {
        e.tick(t, &ground());
        t += 0.01;
    }
    assert_eq!(e.landed_state(), LandedState::OnGround);
    assert!(!e.armed());
}

#[test]
fn attitude_target_type_mask_is_honoured() {
    let mut e = emu();
    let q = UnitQuaternion::from_euler_angles(0.0, 0.1, 0.5);
    let qq = q.quaternion();
    let mut sp = SET_ATTITUDE_TARGET_DATA {
        time_boot_ms: 0,
        q: [qq.w as f32, qq.i as f32, qq.j as f32, qq.k as f32],
        body_roll_rate: 0.0,
        body_pitch_rate: 0.0,
        body_yaw_rate: 0.2,
        thrust: 0.6,
        target_system: 1,
        target_component: 1,
        type_mask: AttitudeTargetTypemask::from_bits_truncate(3),
        thrust_body: [0.0; 3],
    };
    e.handle(0.0, &APP, &set_mode(6, 0));
    e.handle(0.0, &APP, &MavMessage::SET_ATTITUDE_TARGET(sp.clone()));
    let c = e.attitude_command();
    assert!(c.q_ned_frd.angle_to(&q) < 1e-6);
    assert_eq!(c.body_rates_frd_radps, None);
    assert!((c.yaw_rate_ff_radps.unwrap() - 0.2).abs() < 1e-6);
    // Thrust ignored: the previous thrust is kept.
    sp.type_mask = AttitudeTargetTypemask::from_bits_truncate(7 | 64);
    sp.thrust = 0.9;
    e.handle(0.02, &APP, &MavMessage::SET_ATTITUDE_TARGET(sp.clone()));
    assert!((e.attitude_command().thrust_norm - 0.6).abs() < 1e-6);
    assert_eq!(e.attitude_command().yaw_rate_ff_radps, None);
    // Attitude ignored: body rates.
    sp.type_mask = AttitudeTargetTypemask::from_bits_truncate(128);
    sp.body_roll_rate = 0.5;
    e.handle(0.04, &APP, &MavMessage::SET_ATTITUDE_TARGET(sp.clone()));
    let r = e.attitude_command().body_rates_frd_radps.unwrap();
    assert!((r - Vector3::new(0.5, 0.0, 0.2)).norm() < 1e-6);
}

#[test]
fn rover_sends_heartbeat_and_fixes_from_its_own_system() {
    let mut r = RoverEmulator::new(&RoverConfig::default());
    let out = r.tick(0.0);
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].0.system_id, 2);
    let MavMessage::HEARTBEAT(hb) = &out[0].1 else {
        panic!()
    };
    assert_eq!(hb.mavtype as u32, 10); // GROUND_ROVER
    assert!(r.tick(0.5).is_empty());
    assert_eq!(r.tick(1.0).len(), 1);
    let (h, m) = r.fix_message(&RoverFix {
        t_s: 3.25,
        lat_deg: 42.36139,
        lon_deg: -71.09056,
        alt_m: 10.4,
        relative_alt_m: 0.4,
        v_ned_mps: [1.0, -0.5, 0.0],
        heading_rad: -0.5,
    });
    assert_eq!(h.system_id, 2);
    let MavMessage::GLOBAL_POSITION_INT(g) = m else {
        panic!()
    };
    assert_eq!(g.time_boot_ms, 3250);
    assert_eq!(g.lat, 423_613_900);
    assert_eq!(g.lon, -710_905_600);
    assert_eq!(g.alt, 10_400);
    assert_eq!(g.relative_alt, 400);
    assert_eq!((g.vx, g.vy, g.vz), (100, -50, 0));
    assert_eq!(g.hdg, 33135); // -0.5 rad = 331.35 deg
}

#[test]
#[allow(deprecated)]
fn set_mode_message_is_handled_like_do_set_mode() {
    let mut e = emu();
    let m = MavMessage::SET_MODE(mavlink::dialects::common::SET_MODE_DATA {
        custom_mode: Px4Mode::AutoLand.custom_mode(),
        target_system: 1,
        base_mode: mavlink::dialects::common::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    });
    let (c, r, _, _) = ack_of(&e.handle(0.0, &APP, &m));
    assert_eq!(
        (c, r),
        (MavCmd::MAV_CMD_DO_SET_MODE, MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(e.mode(), Px4Mode::AutoLand);
}

#[test]
fn parameters_are_listed_read_and_set_with_px4_int_encoding() {
    use dynland_sitl::px4::params;
    use mavlink::dialects::common::{
        MavParamType, PARAM_REQUEST_LIST_DATA, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA,
    };
    let mut e = emu();
    let list = e.handle(
        0.0,
        &APP,
        &MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        }),
    );
    assert_eq!(list.len(), params::PARAMS.len());
    let name16 = |s: &str| {
        let mut b = [0u8; 16];
        b[..s.len()].copy_from_slice(s.as_bytes());
        b
    };
    let read = |e: &mut Px4Emulator, name: &str| {
        let out = e.handle(
            0.0,
            &APP,
            &MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: -1,
                target_system: 1,
                target_component: 1,
                param_id: name16(name).into(),
            }),
        );
        let MavMessage::PARAM_VALUE(v) = &out[0].1 else {
            panic!("{out:?}")
        };
        v.clone()
    };
    let v = read(&mut e, "MPC_THR_HOVER");
    assert!((v.param_value - 0.57).abs() < 1e-6);
    let v = read(&mut e, "COM_OBL_RC_ACT");
    assert_eq!(v.param_type, MavParamType::MAV_PARAM_TYPE_INT32);
    assert_eq!(v.param_value.to_bits() as i32, 5); // Hold
                                                   // Set COM_OBL_RC_ACT = 4 (Land), bytewise as PX4.
    let out = e.handle(
        0.0,
        &APP,
        &MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: f32::from_bits(4),
            target_system: 1,
            target_component: 1,
            param_id: name16("COM_OBL_RC_ACT").into(),
            param_type: MavParamType::MAV_PARAM_TYPE_INT32,
        }),
    );
    let MavMessage::PARAM_VALUE(v) = &out[0].1 else {
        panic!()
    };
    assert_eq!(v.param_value.to_bits() as i32, 4);
    assert_eq!(e.config().offboard_loss_action, OffboardLossAction::Land);
    // An invalid value is refused (the old value is reported).
    let out = e.handle(
        0.0,
        &APP,
        &MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: -1.0,
            target_system: 1,
            target_component: 1,
            param_id: name16("COM_OF_LOSS_T").into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }),
    );
    let MavMessage::PARAM_VALUE(v) = &out[0].1 else {
        panic!()
    };
    assert!((v.param_value - 1.0).abs() < 1e-6);
}

/// Given an armed PX4 in OFFBOARD at idle thrust on a deck (no vertical movement), when the deck
/// (and so the estimate) moves at 5 m/s, then the land detector never says landed (horizontal
/// speed over LNDMC_XY_VEL_MAX) and a plain disarm is denied; at 1 m/s it says landed after the
/// three 0.3 s stages (not before 0.85 s) and the disarm is accepted.
#[test]
fn land_detector_needs_low_horizontal_speed_and_takes_three_stages() {
    for (speed, lands) in [(5.0, false), (1.0, true)] {
        let (mut e, t) = armed_in_air();
        let deck = VehicleTruth {
            v_ned_mps: Vector3::new(speed, 0.0, 0.0),
            ..ground()
        };
        let t1 = stream_thrust(&mut e, t, t + 0.85, 50.0, &deck, 0.0);
        assert_eq!(
            e.landed_state(),
            LandedState::InAir,
            "{speed} m/s at 0.85 s"
        );
        let t2 = stream_thrust(&mut e, t1, t + 3.0, 50.0, &deck, 0.0);
        let want = if lands {
            LandedState::OnGround
        } else {
            LandedState::InAir
        };
        assert_eq!(e.landed_state(), want, "{speed} m/s");
        let r = result(&mut e, t2, &disarm(false));
        let want = if lands {
            MavResult::MAV_RESULT_ACCEPTED
        } else {
            MavResult::MAV_RESULT_DENIED
        };
        assert_eq!(r, want, "{speed} m/s");
    }
}
