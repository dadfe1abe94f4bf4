//! MAVLink 2 framing for the app's links, the messages the app sends, and the sender filter
//! (pure: bytes in, messages out).

use super::signing::{Rejection, Signer, SigningVerifier, Verdict};
use crate::estimation::{MeasurementSource, PlatformMeasurement};
use crate::geo::{Geodetic, LocalFrame};
use crate::params::Params;
use mavlink::dialects::common::{self as c, MavMessage};
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader, MavlinkReader, Message};
use nalgebra::{Matrix2, Vector2};
use serde::Serialize;
use std::io::Cursor;

/// MAV_COMP_ID_ONBOARD_COMPUTER.
pub const OWN_COMPONENT_ID: u8 = 191;

/// Link counters for the log and the outcome.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LinkCounters {
    /// Datagrams received.
    pub datagrams: u64,
    /// MAVLink messages parsed.
    pub messages: u64,
    /// Datagrams with no valid MAVLink frame in them (garbage, bad CRC, truncated).
    pub garbage_datagrams: u64,
    /// Messages from a system id that is neither the autopilot nor the ground vehicle.
    pub foreign: u64,
    /// Messages with the autopilot's or the ground vehicle's system id from an address other
    /// than its pinned one ([`super::pins`]): ignored.
    pub spoofed: u64,
    /// Messages sent.
    pub sent: u64,
    /// Send errors.
    pub send_errors: u64,
    /// Signing on: unsigned messages (MAVLink 1 included) ignored.
    pub unsigned_rejected: u64,
    /// Signing on: messages signed with another key (or altered) ignored.
    pub bad_signature: u64,
    /// Signing on: well-signed messages whose timestamp was not newer than their stream's
    /// last one (or a new stream a minute old) ignored: replays.
    pub replayed: u64,
    /// Signing on: unsigned messages taken all the same (PX4's exceptions, RADIO_STATUS,
    /// ADSB_VEHICLE, COLLISION: [`super::signing::UNSIGNED_ALLOWED_MSG_IDS`]).
    pub unsigned_allowed: u64,
}

impl LinkCounters {
    /// Counts one verdict of the verifier.
    pub fn count_verdict(&mut self, v: Verdict) {
        match v {
            Verdict::Accepted => {}
            Verdict::AcceptedUnsigned => self.unsigned_allowed += 1,
            Verdict::Unsigned => self.unsigned_rejected += 1,
            Verdict::BadSignature => self.bad_signature += 1,
            Verdict::Replayed => self.replayed += 1,
        }
    }

    /// Adds another link's counters.
    pub fn add(&mut self, o: &LinkCounters) {
        self.datagrams += o.datagrams;
        self.messages += o.messages;
        self.garbage_datagrams += o.garbage_datagrams;
        self.foreign += o.foreign;
        self.spoofed += o.spoofed;
        self.sent += o.sent;
        self.send_errors += o.send_errors;
        self.unsigned_rejected += o.unsigned_rejected;
        self.bad_signature += o.bad_signature;
        self.replayed += o.replayed;
        self.unsigned_allowed += o.unsigned_allowed;
    }
}

/// The signing side of a receiving link: the verifier and the rejections it made since the
/// caller last took them.
#[derive(Debug, Clone)]
pub struct InboundSigning {
    /// The verifier.
    pub verifier: SigningVerifier,
    /// Rejections not yet taken (at most [`MAX_PENDING_REJECTIONS`] kept; the counters count
    /// all).
    pub rejections: Vec<Rejection>,
}

/// Rejections kept between two takes.
pub const MAX_PENDING_REJECTIONS: usize = 256;

impl InboundSigning {
    /// Verifying with `verifier`.
    pub fn new(verifier: SigningVerifier) -> Self {
        Self {
            verifier,
            rejections: Vec::new(),
        }
    }

    /// Judges one frame; counts it; keeps a rejection. Returns whether it goes on.
    pub fn judge(&mut self, raw: &MAVLinkMessageRaw, counters: &mut LinkCounters) -> bool {
        let v = match raw {
            MAVLinkMessageRaw::V1(m) => self.verifier.verify_v1(u32::from(m.message_id())),
            MAVLinkMessageRaw::V2(m) => self.verifier.verify(m),
        };
        counters.count_verdict(v);
        if !v.accepted() && self.rejections.len() < MAX_PENDING_REJECTIONS {
            self.rejections.push(Rejection {
                system_id: raw.system_id(),
                component_id: raw.component_id(),
                msg_id: raw.message_id(),
                verdict: v,
            });
        }
        v.accepted()
    }
}

/// Who sent a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sender {
    /// The configured autopilot (its component 1).
    Autopilot,
    /// The configured ground vehicle.
    GroundVehicle,
    /// Anyone else: ignored.
    Foreign,
}

/// Parses every frame of one datagram into `out`; counts what did not parse.
pub fn parse_datagram(
    bytes: &[u8],
    out: &mut Vec<(MavHeader, MavMessage)>,
    counters: &mut LinkCounters,
) {
    parse_datagram_signed(bytes, out, counters, None)
}

/// [`parse_datagram`] with signing: with `signing`, every CRC-valid frame is judged by its
/// verifier first and only accepted ones are parsed into `out` (refused ones are counted in
/// their class, not as garbage: a datagram of refused frames is not a garbage one).
pub fn parse_datagram_signed(
    bytes: &[u8],
    out: &mut Vec<(MavHeader, MavMessage)>,
    counters: &mut LinkCounters,
    mut signing: Option<&mut InboundSigning>,
) {
    counters.datagrams += 1;
    let before = out.len();
    let mut refused = 0usize;
    let mut reader = MavlinkReader::new(Cursor::new(bytes));
    // Every read consumes at least one byte, so the loop ends; the bound is a backstop.
    for _ in 0..=bytes.len() {
        match reader.read_any_raw_message::<MavMessage>() {
            Ok(raw) => {
                if let Some(s) = signing.as_deref_mut() {
                    if !s.judge(&raw, counters) {
                        refused += 1;
                        continue;
                    }
                }
                if let Some(m) = decode_raw(&raw) {
                    counters.messages += 1;
                    out.push(m);
                }
            }
            Err(mavlink::error::MessageReadError::Io(_)) => break,
            // The reader resynchronises on the next magic byte by itself.
            Err(_) => {}
        }
    }
    if out.len() == before && refused == 0 {
        counters.garbage_datagrams += 1;
    }
}

/// Header and message of a CRC-valid raw frame (None: a message that does not decode).
pub fn decode_raw(raw: &MAVLinkMessageRaw) -> Option<(MavHeader, MavMessage)> {
    let header = MavHeader {
        system_id: raw.system_id(),
        component_id: raw.component_id(),
        sequence: raw.sequence(),
    };
    let version = match raw {
        MAVLinkMessageRaw::V1(_) => mavlink::MavlinkVersion::V1,
        MAVLinkMessageRaw::V2(_) => mavlink::MavlinkVersion::V2,
    };
    MavMessage::parse(version, raw.message_id(), raw.payload())
        .ok()
        .map(|m| (header, m))
}

/// Classifies a sender by system id.
pub fn classify(header: &MavHeader, autopilot_sysid: u8, ground_vehicle_sysid: u8) -> Sender {
    if header.system_id == u32::from(autopilot_sysid) && header.component_id == 1 {
        Sender::Autopilot
    } else if header.system_id == u32::from(ground_vehicle_sysid) {
        Sender::GroundVehicle
    } else {
        Sender::Foreign
    }
}

/// Encodes one message as a MAVLink 2 frame into `buf` (cleared first).
pub fn encode(
    buf: &mut Vec<u8>,
    own_sysid: u8,
    sequence: u8,
    msg: &MavMessage,
) -> Result<(), mavlink::error::MessageWriteError> {
    buf.clear();
    let header = MavHeader {
        system_id: u32::from(own_sysid),
        component_id: OWN_COMPONENT_ID,
        sequence,
    };
    mavlink::write_v2_msg(buf, header, msg).map(|_| ())
}

/// Encodes the app's outgoing messages as MAVLink 2 frames with its own sequence numbers (one
/// per link direction; both shells use it).
///
/// With a [`Signer`] every frame is signed; its timestamp is the latest clock value given
/// ([`Self::set_signing_clock`], 10 µs ticks since 2015) or the last one plus one tick.
#[derive(Debug, Clone)]
pub struct MavEncoder {
    own_sysid: u8,
    seq: u8,
    buf: Vec<u8>,
    signer: Option<Signer>,
    clock_ticks: u64,
}

impl MavEncoder {
    /// An encoder for system id `own_sysid` (component [`OWN_COMPONENT_ID`]).
    pub fn new(own_sysid: u8) -> Self {
        Self {
            own_sysid,
            seq: 0,
            buf: Vec::with_capacity(300),
            signer: None,
            clock_ticks: 0,
        }
    }

    /// An encoder that signs every frame with `signer`.
    pub fn with_signer(own_sysid: u8, signer: Signer) -> Self {
        Self {
            signer: Some(signer),
            ..Self::new(own_sysid)
        }
    }

    /// The signing clock now, ticks (10 µs since 2015-01-01 GMT); ignored without a signer.
    pub fn set_signing_clock(&mut self, ticks: u64) {
        self.clock_ticks = ticks;
    }

    /// The timestamp the next signed frame will carry at least (None: not signing).
    pub fn next_signing_ticks(&self) -> Option<u64> {
        self.signer
            .as_ref()
            .map(|s| s.next_ticks().max(self.clock_ticks))
    }

    /// The next frame: `msg` with the next sequence number (valid until the next call).
    pub fn encode(&mut self, msg: &MavMessage) -> Result<&[u8], mavlink::error::MessageWriteError> {
        self.seq = self.seq.wrapping_add(1);
        match self.signer.as_mut() {
            None => encode(&mut self.buf, self.own_sysid, self.seq, msg)?,
            Some(signer) => {
                let header = MavHeader {
                    system_id: u32::from(self.own_sysid),
                    component_id: OWN_COMPONENT_ID,
                    sequence: self.seq,
                };
                let mut raw = MAVLinkV2MessageRaw::new();
                raw.serialize_message_for_signing(header, msg);
                signer.sign(&mut raw, self.clock_ticks);
                self.buf.clear();
                self.buf.extend_from_slice(raw.raw_bytes());
            }
        }
        Ok(&self.buf)
    }
}

/// Our HEARTBEAT: an onboard controller.
pub fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(c::HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: c::MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: c::MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: c::MavModeFlag::empty(),
        system_status: c::MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// SET_ATTITUDE_TARGET with attitude and thrust; body rates ignored (type_mask bits 0-2).
pub fn attitude_target(
    time_boot_ms: u32,
    target_system: u8,
    q_wxyz: [f32; 4],
    thrust_norm: f32,
) -> MavMessage {
    MavMessage::SET_ATTITUDE_TARGET(c::SET_ATTITUDE_TARGET_DATA {
        time_boot_ms,
        q: q_wxyz,
        body_roll_rate: 0.0,
        body_pitch_rate: 0.0,
        body_yaw_rate: 0.0,
        thrust: thrust_norm,
        target_system,
        target_component: 1,
        type_mask: c::AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
            | c::AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
            | c::AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
        thrust_body: [0.0; 3],
    })
}

/// COMMAND_LONG.
pub fn command_long(
    target_system: u8,
    command: c::MavCmd,
    confirmation: u8,
    params: [f32; 7],
) -> MavMessage {
    MavMessage::COMMAND_LONG(c::COMMAND_LONG_DATA {
        param1: params[0],
        param2: params[1],
        param3: params[2],
        param4: params[3],
        param5: params[4],
        param6: params[5],
        param7: params[6],
        command,
        target_system,
        target_component: 1,
        confirmation,
    })
}

/// DO_SET_MODE with a PX4 main and sub mode (custom mode enabled).
pub fn set_px4_mode(target_system: u8, main: u8, sub: u8, confirmation: u8) -> MavMessage {
    command_long(
        target_system,
        c::MavCmd::MAV_CMD_DO_SET_MODE,
        confirmation,
        [1.0, main as f32, sub as f32, 0.0, 0.0, 0.0, 0.0],
    )
}

/// COMPONENT_ARM_DISARM (`force` = 21196 in param2, as PX4 expects).
pub fn arm_disarm(target_system: u8, arm: bool, force: bool, confirmation: u8) -> MavMessage {
    command_long(
        target_system,
        c::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        confirmation,
        [
            if arm { 1.0 } else { 0.0 },
            if force { 21196.0 } else { 0.0 },
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        ],
    )
}

/// Converts a ground vehicle's GLOBAL_POSITION_INT into a GPS platform measurement in the local
/// frame (as the networked app does), dated `gps_latency_s` before its arrival.
pub fn gps_measurement(
    g: &c::GLOBAL_POSITION_INT_DATA,
    frame: &LocalFrame,
    t_arrival_s: f64,
    params: &Params,
) -> PlatformMeasurement {
    let p = frame.to_ned(&Geodetic::from_mavlink(g.lat, g.lon, g.alt));
    let e = &params.ekf;
    let heading =
        (g.hdg != u16::MAX).then(|| crate::estimation::wrap_pi((g.hdg as f64 * 0.01).to_radians()));
    PlatformMeasurement {
        t_s: t_arrival_s - params.app.gps_latency_s,
        source: MeasurementSource::Gps,
        p_ne_m: Vector2::new(p.x, p.y),
        heading_rad: heading,
        cov_p_m2: Matrix2::identity() * e.gps_sigma_pos_m.powi(2),
        var_heading_rad2: e.gps_sigma_heading_rad.powi(2),
        p_d_m: None,
        var_d_m2: 0.0,
        v_ne_mps: (e.gps_sigma_vel_mps > 0.0)
            .then(|| Vector2::new(f64::from(g.vx) * 0.01, f64::from(g.vy) * 0.01)),
        var_v_m2ps2: e.gps_sigma_vel_mps.powi(2),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn given_garbage_and_truncated_frames_then_counted_and_valid_ones_kept() {
        let mut counters = LinkCounters::default();
        let mut good = vec![];
        encode(&mut good, 1, 7, &heartbeat()).unwrap();
        let mut dgram = vec![0xFD, 0x09, 0x00, 0x13, 0x37];
        dgram.extend_from_slice(&[0xAA; 40]);
        dgram.extend_from_slice(&good);
        dgram.extend_from_slice(&good[..good.len() / 2]);
        let mut out = vec![];
        parse_datagram(&dgram, &mut out, &mut counters);
        assert_eq!(out.len(), 1);
        assert!(matches!(out[0].1, MavMessage::HEARTBEAT(_)));
        assert_eq!(out[0].0.sequence, 7);
        assert_eq!(counters.garbage_datagrams, 0);
        // A datagram of pure garbage or a lone truncated frame is counted.
        parse_datagram(&[0xAA; 64], &mut out, &mut counters);
        parse_datagram(&good[..good.len() - 3], &mut out, &mut counters);
        assert_eq!(out.len(), 1);
        assert_eq!(counters.garbage_datagrams, 2, "{counters:?}");
    }

    #[test]
    fn given_sender_ids_then_classified() {
        let h = |s, c| MavHeader {
            system_id: s,
            component_id: c,
            sequence: 0,
        };
        assert_eq!(classify(&h(1, 1), 1, 2), Sender::Autopilot);
        assert_eq!(classify(&h(1, 190), 1, 2), Sender::Foreign);
        assert_eq!(classify(&h(2, 1), 1, 2), Sender::GroundVehicle);
        assert_eq!(classify(&h(42, 1), 1, 2), Sender::Foreign);
    }

    #[test]
    fn given_attitude_target_when_encoded_then_roundtrips() {
        let mut buf = vec![];
        let m = attitude_target(1234, 1, [1.0, 0.0, 0.0, 0.0], 0.57);
        encode(&mut buf, 1, 0, &m).unwrap();
        let mut out = vec![];
        parse_datagram(&buf, &mut out, &mut LinkCounters::default());
        match &out[0].1 {
            MavMessage::SET_ATTITUDE_TARGET(d) => {
                assert_eq!(d.time_boot_ms, 1234);
                assert!((d.thrust - 0.57).abs() < 1e-6);
                assert_eq!(d.type_mask.bits(), 7);
            }
            other => panic!("{other:?}"),
        }
    }
}
