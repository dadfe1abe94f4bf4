//! MAVLink 2 message signing (pure: bytes, keys and timestamps in, verdicts out; no clock, no
//! files). The shell loads the key file ([`SigningKey::parse`] on its text) and the persisted
//! timestamp, and gives the signer the wall clock as a signing timestamp.
//!
//! * Signing: every frame the app sends carries the 13-byte signature (link id, 48-bit
//!   timestamp in 10 µs units since 2015-01-01 GMT, the first 6 bytes of SHA-256 over key,
//!   frame and link id / timestamp), computed with the mavlink crate
//!   ([`MAVLinkV2MessageRaw::calculate_signature`]). The timestamp strictly increases.
//! * Verifying ([`SigningVerifier`]): a frame is accepted when it is signed with the key and
//!   its timestamp is newer than the last one accepted on its stream (link id, system id,
//!   component id); a new stream more than a minute older than the newest timestamp known is
//!   a replay, as in the MAVLink C library PX4 uses. Unsigned frames (MAVLink 1 included) are
//!   rejected, except the messages PX4 v1.17 accepts unsigned
//!   ([`UNSIGNED_ALLOWED_MSG_IDS`]: RADIO_STATUS, ADSB_VEHICLE, COLLISION; none of them is
//!   read by the app). PX4's later main branch accepts HEARTBEAT unsigned as well; the app does
//!   not: a heartbeat carries the mode and the armed state the app acts on.
//! * Persistence ([`start_timestamp`], [`TimestampReserve`]): the shell persists a timestamp
//!   above every one used, so that a restart (even after a crash) never reuses one.

use mavlink::MAVLinkV2MessageRaw;
use sha2::{Digest, Sha256};
use std::collections::HashMap;

/// Signing timestamp ticks per second (the unit is 10 µs).
pub const TICKS_PER_S: u64 = 100_000;
/// The signing epoch, 2015-01-01 00:00:00 GMT, in Unix seconds.
pub const SIGNING_EPOCH_UNIX_S: u64 = 1_420_070_400;
/// A new stream whose first timestamp is older than this behind the newest known is refused
/// (the C library's 6 000 000 ticks: one minute).
pub const NEW_STREAM_MAX_LAG_TICKS: u64 = 60 * TICKS_PER_S;
/// Margin above the persisted timestamp at a start, ticks (1 s).
pub const RESTART_MARGIN_TICKS: u64 = TICKS_PER_S;
/// How far ahead of the timestamp in use the persisted one is kept, ticks (60 s).
pub const RESERVE_AHEAD_TICKS: u64 = 60 * TICKS_PER_S;
/// The reserve is renewed when the timestamp in use comes this close to it, ticks (30 s).
pub const RESERVE_RENEW_TICKS: u64 = 30 * TICKS_PER_S;
/// Message ids PX4 v1.17 accepts without a signature (`mavlink_sign_control.cpp`):
/// RADIO_STATUS (109), ADSB_VEHICLE (246), COLLISION (247).
pub const UNSIGNED_ALLOWED_MSG_IDS: [u32; 3] = [109, 246, 247];
/// The 48-bit timestamp's largest value.
const TIMESTAMP_MAX: u64 = (1 << 48) - 1;

/// A 32-byte MAVLink 2 signing secret. Its `Debug` does not show it.
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey([u8; 32]);

impl std::fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SigningKey(..)")
    }
}

/// Why a key file's text is not a key.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyFormatError {
    /// Nothing in it.
    #[error("the key file is empty (expected a passphrase or 64 hex digits on one line)")]
    Empty,
    /// More than one line.
    #[error("the key file has {lines} lines (expected one: a passphrase or 64 hex digits)")]
    MultipleLines {
        /// Lines found.
        lines: usize,
    },
    /// `hex:` followed by something that is not 64 hex digits.
    #[error("after `hex:` expected 64 hex digits (32 bytes), found {found_chars} characters{}", if *not_hex { " that are not all hex digits" } else { "" })]
    BadHex {
        /// Characters after the prefix.
        found_chars: usize,
        /// Whether some are not hex digits.
        not_hex: bool,
    },
    /// `passphrase:` with nothing after it.
    #[error("`passphrase:` is followed by nothing")]
    EmptyPassphrase,
}

impl SigningKey {
    /// The key from its 32 bytes.
    pub fn from_bytes(bytes: [u8; 32]) -> Self {
        Self(bytes)
    }

    /// The key's bytes.
    pub fn as_bytes(&self) -> &[u8; 32] {
        &self.0
    }

    /// The key of a passphrase: SHA-256 of its UTF-8 bytes (MAVProxy's `signing setup
    /// PASSPHRASE`).
    pub fn from_passphrase(passphrase: &str) -> Self {
        Self(Sha256::digest(passphrase.as_bytes()).into())
    }

    /// Parses a key file's text: one line (one trailing `\n` or `\r\n` allowed), either
    /// * `hex:` and 64 hex digits, or 64 hex digits alone: the raw 32-byte key (as pymavlink's
    ///   `setup_signing(bytes.fromhex(...))`; upper or lower case);
    /// * `passphrase:` and a text, or any other text: the SHA-256 of the text's UTF-8 bytes,
    ///   as MAVProxy's `signing setup PASSPHRASE` (the text is taken as is: inner and edge
    ///   spaces count).
    pub fn parse(text: &str) -> Result<Self, KeyFormatError> {
        let line = text
            .strip_suffix("\r\n")
            .or_else(|| text.strip_suffix('\n'))
            .unwrap_or(text);
        if line.is_empty() {
            return Err(KeyFormatError::Empty);
        }
        if line.contains('\n') {
            return Err(KeyFormatError::MultipleLines {
                lines: line.split('\n').count(),
            });
        }
        if let Some(hex) = line.strip_prefix("hex:") {
            return parse_hex(hex).ok_or(KeyFormatError::BadHex {
                found_chars: hex.chars().count(),
                not_hex: !hex.chars().all(|c| c.is_ascii_hexdigit()),
            });
        }
        if let Some(p) = line.strip_prefix("passphrase:") {
            if p.is_empty() {
                return Err(KeyFormatError::EmptyPassphrase);
            }
            return Ok(Self::from_passphrase(p));
        }
        Ok(parse_hex(line).unwrap_or_else(|| Self::from_passphrase(line)))
    }
}

fn parse_hex(s: &str) -> Option<SigningKey> {
    if s.len() != 64 || !s.bytes().all(|b| b.is_ascii_hexdigit()) {
        return None;
    }
    let mut out = [0u8; 32];
    for (i, o) in out.iter_mut().enumerate() {
        *o = u8::from_str_radix(s.get(2 * i..2 * i + 2)?, 16).ok()?;
    }
    Some(SigningKey(out))
}

/// A Unix time in µs as a signing timestamp (10 µs ticks since 2015-01-01 GMT; 0 before it).
pub fn unix_us_to_ticks(unix_us: u64) -> u64 {
    unix_us.saturating_sub(SIGNING_EPOCH_UNIX_S * 1_000_000) / 10
}

/// The first timestamp after a start: the clock's, but at least the persisted one plus
/// [`RESTART_MARGIN_TICKS`] (a clock that went back, or a restart within the same tick).
pub fn start_timestamp(now_ticks: u64, persisted_ticks: Option<u64>) -> u64 {
    persisted_ticks.map_or(now_ticks, |p| {
        now_ticks.max(p.saturating_add(RESTART_MARGIN_TICKS))
    })
}

/// The timestamp persisted ahead of the ones in use: written before any timestamp beyond it
/// is used, so that a crash cannot make a restart reuse one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TimestampReserve {
    reserved_ticks: u64,
}

impl TimestampReserve {
    /// Nothing reserved yet (the first [`Self::due`] asks for a reserve).
    pub fn new() -> Self {
        Self { reserved_ticks: 0 }
    }

    /// The value to persist now, if the timestamp in use `ticks` came within
    /// [`RESERVE_RENEW_TICKS`] of the reserve: `ticks` + [`RESERVE_AHEAD_TICKS`]. The shell
    /// writes it and then calls [`Self::confirm`].
    pub fn due(&self, ticks: u64) -> Option<u64> {
        (ticks.saturating_add(RESERVE_RENEW_TICKS) >= self.reserved_ticks)
            .then(|| ticks.saturating_add(RESERVE_AHEAD_TICKS))
    }

    /// The reserve `ticks` was persisted.
    pub fn confirm(&mut self, ticks: u64) {
        self.reserved_ticks = self.reserved_ticks.max(ticks);
    }

    /// The reserve persisted, ticks.
    pub fn reserved_ticks(&self) -> u64 {
        self.reserved_ticks
    }
}

impl Default for TimestampReserve {
    fn default() -> Self {
        Self::new()
    }
}

/// Signs outgoing frames with one key and link id; its timestamps strictly increase.
#[derive(Debug, Clone)]
pub struct Signer {
    key: SigningKey,
    link_id: u8,
    next_ticks: u64,
}

impl Signer {
    /// A signer whose first timestamp is at least `start_ticks` ([`start_timestamp`]).
    pub fn new(key: SigningKey, link_id: u8, start_ticks: u64) -> Self {
        Self {
            key,
            link_id,
            next_ticks: start_ticks.min(TIMESTAMP_MAX),
        }
    }

    /// Signs `frame` (serialised for signing: the signed flag set) with the timestamp
    /// max(`now_ticks`, last + 1); returns that timestamp.
    pub fn sign(&mut self, frame: &mut MAVLinkV2MessageRaw, now_ticks: u64) -> u64 {
        let ts = self.next_ticks.max(now_ticks).min(TIMESTAMP_MAX);
        frame
            .signature_timestamp_bytes_mut()
            .copy_from_slice(&ts.to_le_bytes()[..6]);
        *frame.signature_link_id_mut() = self.link_id;
        let mut sig = [0u8; 6];
        frame.calculate_signature(self.key.as_bytes(), &mut sig);
        frame.signature_value_mut().copy_from_slice(&sig);
        self.next_ticks = ts.saturating_add(1).min(TIMESTAMP_MAX);
        ts
    }

    /// The timestamp the next frame will carry at least, ticks.
    pub fn next_ticks(&self) -> u64 {
        self.next_ticks
    }
}

/// What the verifier made of one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Signed with the key, timestamp fresh.
    Accepted,
    /// Unsigned, but one of [`UNSIGNED_ALLOWED_MSG_IDS`].
    AcceptedUnsigned,
    /// Unsigned (or MAVLink 1).
    Unsigned,
    /// Signed, but not with the key (or altered).
    BadSignature,
    /// Signed with the key, but not newer than its stream's last timestamp (or a new stream
    /// more than [`NEW_STREAM_MAX_LAG_TICKS`] old): a replay.
    Replayed,
}

impl Verdict {
    /// Whether the frame goes on to the app.
    pub fn accepted(self) -> bool {
        matches!(self, Verdict::Accepted | Verdict::AcceptedUnsigned)
    }
}

/// Verifies incoming frames with one key, keeping the last timestamp of every stream.
#[derive(Debug, Clone)]
pub struct SigningVerifier {
    key: SigningKey,
    streams: HashMap<(u8, u32, u8), u64>,
    newest_ticks: u64,
}

impl SigningVerifier {
    /// A verifier; `now_ticks` is the newest timestamp known at the start (the signer's first,
    /// [`start_timestamp`]), against which new streams are judged.
    pub fn new(key: SigningKey, now_ticks: u64) -> Self {
        Self {
            key,
            streams: HashMap::new(),
            newest_ticks: now_ticks,
        }
    }

    /// Lets the verifier know the newest timestamp of the local clock or signer.
    pub fn observe_ticks(&mut self, ticks: u64) {
        self.newest_ticks = self.newest_ticks.max(ticks);
    }

    /// Verifies an unsigned MAVLink 1 frame of message `msg_id` (never signed).
    pub fn verify_v1(&self, msg_id: u32) -> Verdict {
        unsigned_verdict(msg_id)
    }

    /// Verifies one CRC-valid MAVLink 2 frame; a fresh, well-signed frame advances its stream.
    pub fn verify(&mut self, frame: &MAVLinkV2MessageRaw) -> Verdict {
        if frame.incompatibility_flags() & mavlink::consts::v2::IFLAG_SIGNED == 0 {
            return unsigned_verdict(frame.message_id());
        }
        let mut sig = [0u8; 6];
        frame.calculate_signature(self.key.as_bytes(), &mut sig);
        if sig != frame.signature_value() {
            return Verdict::BadSignature;
        }
        let ts = frame.signature_timestamp();
        let stream = (
            frame.signature_link_id(),
            frame.system_id(),
            frame.component_id(),
        );
        let fresh = match self.streams.get(&stream) {
            Some(&last) => ts > last,
            None => ts.saturating_add(NEW_STREAM_MAX_LAG_TICKS) >= self.newest_ticks,
        };
        if !fresh {
            return Verdict::Replayed;
        }
        self.streams.insert(stream, ts);
        self.newest_ticks = self.newest_ticks.max(ts);
        Verdict::Accepted
    }
}

fn unsigned_verdict(msg_id: u32) -> Verdict {
    if UNSIGNED_ALLOWED_MSG_IDS.contains(&msg_id) {
        Verdict::AcceptedUnsigned
    } else {
        Verdict::Unsigned
    }
}

/// A frame the verifier refused: who claims to have sent it and why.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rejection {
    /// System id in the frame.
    pub system_id: u32,
    /// Component id in the frame.
    pub component_id: u8,
    /// Message id.
    pub msg_id: u32,
    /// Why (never an accepted verdict).
    pub verdict: Verdict,
}

/// How many badly signed frames with the autopilot's id, none accepted from it, make the app
/// refuse to fly (the autopilot signs with another key).
pub const WRONG_KEY_FRAMES: u64 = 10;
/// Rejections are logged at most this often, s.
pub const REJECTION_LOG_PERIOD_S: f64 = 5.0;

/// Watches the rejections: a rate-limited log line, and the wrong-key diagnosis (pure; time is
/// an input).
#[derive(Debug, Clone)]
pub struct SigningMonitor {
    autopilot_sysid: u8,
    autopilot_accepted: u64,
    autopilot_bad_signature: u64,
    autopilot_unsigned: u64,
    pending: [u64; 3],
    last: Option<Rejection>,
    next_log_s: f64,
    refused: bool,
    warned_unsigned: bool,
}

impl SigningMonitor {
    /// A monitor for the autopilot's system id.
    pub fn new(autopilot_sysid: u8) -> Self {
        Self {
            autopilot_sysid,
            autopilot_accepted: 0,
            autopilot_bad_signature: 0,
            autopilot_unsigned: 0,
            pending: [0; 3],
            last: None,
            next_log_s: f64::NEG_INFINITY,
            refused: false,
            warned_unsigned: false,
        }
    }

    /// A message from the autopilot (system id and component 1) passed the verifier.
    pub fn on_autopilot_accepted(&mut self) {
        self.autopilot_accepted += 1;
    }

    /// One rejected frame.
    pub fn on_rejection(&mut self, r: Rejection) {
        let from_autopilot = r.system_id == u32::from(self.autopilot_sysid);
        let slot = match r.verdict {
            Verdict::Unsigned => {
                if from_autopilot {
                    self.autopilot_unsigned += 1;
                }
                0
            }
            Verdict::BadSignature => {
                if from_autopilot {
                    self.autopilot_bad_signature += 1;
                }
                1
            }
            Verdict::Replayed => 2,
            Verdict::Accepted | Verdict::AcceptedUnsigned => return,
        };
        self.pending[slot] += 1;
        self.last = Some(r);
    }

    /// The log line of the rejections since the last one, at most every
    /// [`REJECTION_LOG_PERIOD_S`].
    pub fn log_line(&mut self, t_s: f64) -> Option<String> {
        if self.pending == [0; 3] || t_s < self.next_log_s {
            return None;
        }
        self.next_log_s = t_s + REJECTION_LOG_PERIOD_S;
        let [u, b, r] = std::mem::take(&mut self.pending);
        let last = self.last.map_or(String::new(), |l| {
            format!(
                " (last: system {} component {} message {} {})",
                l.system_id,
                l.component_id,
                l.msg_id,
                match l.verdict {
                    Verdict::Unsigned => "unsigned",
                    Verdict::BadSignature => "badly signed",
                    _ => "replayed",
                }
            )
        });
        Some(format!(
            "MAVLink signing: ignored {u} unsigned, {b} badly signed and {r} replayed messages{last}"
        ))
    }

    /// Once, before the handshake: why the app must not fly, when the autopilot's id sent
    /// [`WRONG_KEY_FRAMES`] badly signed frames and none passed (the autopilot signs with
    /// another key). `key_file` names the app's key for the message.
    pub fn refusal(&mut self, key_file: &str) -> Option<String> {
        if self.refused
            || self.autopilot_accepted > 0
            || self.autopilot_bad_signature < WRONG_KEY_FRAMES
        {
            return None;
        }
        self.refused = true;
        Some(format!(
            "MAVLink signing: {} messages with the autopilot's system id {} are signed with \
             another key than app.signing_key_file (`{key_file}`) and none with it: give the \
             app the key provisioned in PX4 (README: MAVLink signing)",
            self.autopilot_bad_signature, self.autopilot_sysid
        ))
    }

    /// Once: a warning when the autopilot's id sent [`WRONG_KEY_FRAMES`] unsigned frames and
    /// none passed (PX4 without a key, or an impostor; the app keeps waiting).
    pub fn unsigned_warning(&mut self) -> Option<String> {
        if self.warned_unsigned
            || self.autopilot_accepted > 0
            || self.autopilot_unsigned < WRONG_KEY_FRAMES
        {
            return None;
        }
        self.warned_unsigned = true;
        Some(format!(
            "MAVLink signing: {} unsigned messages with the autopilot's system id {} and no \
             signed one: is PX4 provisioned with the key (README: MAVLink signing)? The app \
             ignores them and waits",
            self.autopilot_unsigned, self.autopilot_sysid
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{self as c, MavMessage};
    use mavlink::MavHeader;

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(c::HEARTBEAT_DATA::default())
    }

    fn frame(sysid: u8, msg: &MavMessage, signed: bool) -> MAVLinkV2MessageRaw {
        let mut raw = MAVLinkV2MessageRaw::new();
        let h = MavHeader {
            system_id: u32::from(sysid),
            component_id: 1,
            sequence: 0,
        };
        if signed {
            raw.serialize_message_for_signing(h, msg);
        } else {
            raw.serialize_message(h, msg);
        }
        raw
    }

    fn key(b: u8) -> SigningKey {
        SigningKey::from_bytes([b; 32])
    }

    const T0: u64 = 37_800_000_000_000; // 2027, in ticks

    #[test]
    fn given_key_files_in_each_format_then_parsed_to_the_same_keys_as_mavproxy_and_pymavlink() {
        // Given 64 hex digits, bare or with `hex:`, with a trailing newline, then the raw bytes.
        let hex = "00112233445566778899aabbccddeeff00112233445566778899AABBCCDDEEFF";
        let want: [u8; 32] = std::array::from_fn(|i| (i as u8 % 16) * 0x11);
        assert_eq!(SigningKey::parse(hex).unwrap().as_bytes(), &want);
        assert_eq!(
            SigningKey::parse(&format!("hex:{hex}\n"))
                .unwrap()
                .as_bytes(),
            &want
        );
        // Given a passphrase (bare, with `passphrase:`, CRLF), then SHA-256 of it.
        let p = SigningKey::parse("dynland\r\n").unwrap();
        assert_eq!(p, SigningKey::parse("passphrase:dynland").unwrap());
        assert_eq!(p, SigningKey::from_passphrase("dynland"));
        assert_eq!(
            SigningKey::from_passphrase("abc").as_bytes()[..4],
            [0xba, 0x78, 0x16, 0xbf],
            "SHA-256(\"abc\") begins ba7816bf"
        );
        // A 63-digit hex string is a passphrase, not a key.
        assert_eq!(
            SigningKey::parse(&hex[1..]).unwrap(),
            SigningKey::from_passphrase(&hex[1..])
        );
    }

    #[test]
    fn given_bad_key_files_then_each_is_a_clear_error() {
        assert_eq!(SigningKey::parse(""), Err(KeyFormatError::Empty));
        assert_eq!(SigningKey::parse("\n"), Err(KeyFormatError::Empty));
        assert_eq!(
            SigningKey::parse("a\nb\n"),
            Err(KeyFormatError::MultipleLines { lines: 2 })
        );
        assert_eq!(
            SigningKey::parse("hex:abcd"),
            Err(KeyFormatError::BadHex {
                found_chars: 4,
                not_hex: false
            })
        );
        let e = SigningKey::parse(&format!("hex:{}", "z".repeat(64))).unwrap_err();
        assert!(e.to_string().contains("not all hex digits"), "{e}");
        assert_eq!(
            SigningKey::parse("passphrase:"),
            Err(KeyFormatError::EmptyPassphrase)
        );
        assert_eq!(format!("{:?}", key(7)), "SigningKey(..)");
    }

    #[test]
    fn given_signed_frames_when_verified_then_good_accepted_and_others_rejected_by_class() {
        // Given a signer and a verifier with the same key.
        let mut s = Signer::new(key(1), 0, T0);
        let mut v = SigningVerifier::new(key(1), T0);
        let mut f = frame(1, &heartbeat(), true);
        s.sign(&mut f, T0);
        // When verified, then accepted; the same frame again is a replay.
        assert_eq!(v.verify(&f), Verdict::Accepted);
        assert_eq!(v.verify(&f), Verdict::Replayed);
        // A frame signed with another key, or altered after signing, is badly signed.
        let mut g = frame(1, &heartbeat(), true);
        Signer::new(key(2), 0, T0).sign(&mut g, T0 + 10);
        assert_eq!(v.verify(&g), Verdict::BadSignature);
        let mut h = frame(1, &heartbeat(), true);
        s.sign(&mut h, T0);
        h.signature_value_mut()[0] ^= 1;
        assert_eq!(v.verify(&h), Verdict::BadSignature);
        // Unsigned frames are rejected, except RADIO_STATUS (PX4's exception).
        assert_eq!(v.verify(&frame(1, &heartbeat(), false)), Verdict::Unsigned);
        let radio = MavMessage::RADIO_STATUS(c::RADIO_STATUS_DATA::default());
        assert_eq!(
            v.verify(&frame(1, &radio, false)),
            Verdict::AcceptedUnsigned
        );
        assert_eq!(v.verify_v1(0), Verdict::Unsigned);
        // A fresh frame of the stream is accepted again.
        let mut k = frame(1, &heartbeat(), true);
        s.sign(&mut k, T0);
        assert_eq!(v.verify(&k), Verdict::Accepted);
    }

    #[test]
    fn given_streams_when_timestamps_go_back_then_replays_per_stream_and_old_new_streams_refused() {
        let mut v = SigningVerifier::new(key(1), T0);
        let signed = |sysid: u8, link: u8, ts: u64| {
            let mut f = frame(sysid, &heartbeat(), true);
            Signer::new(key(1), link, ts).sign(&mut f, 0);
            f
        };
        // Given stream (link 0, system 1) at T0 + 100.
        assert_eq!(v.verify(&signed(1, 0, T0 + 100)), Verdict::Accepted);
        // When an older timestamp comes on it, then a replay; on another link or system id
        // it is another stream, judged against the newest timestamp known.
        assert_eq!(v.verify(&signed(1, 0, T0 + 50)), Verdict::Replayed);
        assert_eq!(v.verify(&signed(1, 1, T0 + 50)), Verdict::Accepted);
        assert_eq!(v.verify(&signed(3, 0, T0 + 50)), Verdict::Accepted);
        // A new stream more than a minute behind is a replay; just within, accepted.
        let old = T0 + 100 - NEW_STREAM_MAX_LAG_TICKS - 1;
        assert_eq!(v.verify(&signed(4, 0, old)), Verdict::Replayed);
        assert_eq!(v.verify(&signed(5, 0, old + 2)), Verdict::Accepted);
    }

    #[test]
    fn given_a_signer_then_timestamps_strictly_increase_even_when_the_clock_stalls_or_goes_back() {
        let mut s = Signer::new(key(1), 3, T0);
        let mut f = frame(1, &heartbeat(), true);
        let a = s.sign(&mut f, T0 - 500);
        let b = s.sign(&mut f, T0 - 900);
        let c = s.sign(&mut f, T0 + 5_000);
        let d = s.sign(&mut f, T0 + 5_000);
        assert_eq!((a, b, c, d), (T0, T0 + 1, T0 + 5_000, T0 + 5_001));
        assert_eq!(f.signature_link_id(), 3);
        assert_eq!(f.signature_timestamp(), d);
    }

    #[test]
    fn given_a_persisted_timestamp_when_restarting_then_the_first_one_is_above_it_and_the_reserve_ahead(
    ) {
        // Given the clock behind the persisted reserve (a crash a few seconds after a reserve
        // was written, or the clock set back), then the start is above the reserve.
        let persisted = T0 + RESERVE_AHEAD_TICKS;
        assert_eq!(
            start_timestamp(T0 + 10, Some(persisted)),
            persisted + RESTART_MARGIN_TICKS
        );
        // The clock ahead: the clock's.
        assert_eq!(
            start_timestamp(persisted * 2, Some(persisted)),
            persisted * 2
        );
        assert_eq!(start_timestamp(T0, None), T0);
        // The reserve: due at once, then not until the timestamp comes within the renew margin.
        let mut r = TimestampReserve::new();
        let first = r.due(T0).unwrap();
        assert_eq!(first, T0 + RESERVE_AHEAD_TICKS);
        r.confirm(first);
        assert_eq!(r.due(T0 + 10 * TICKS_PER_S), None);
        let renew = first - RESERVE_RENEW_TICKS;
        assert_eq!(r.due(renew), Some(renew + RESERVE_AHEAD_TICKS));
        // Every timestamp used before a renewal is below the persisted reserve: a restart
        // after a crash starts above all of them.
        assert!(start_timestamp(0, Some(r.reserved_ticks())) > renew);
    }

    #[test]
    fn given_unix_times_then_ticks_since_2015() {
        assert_eq!(unix_us_to_ticks(SIGNING_EPOCH_UNIX_S * 1_000_000), 0);
        assert_eq!(
            unix_us_to_ticks(SIGNING_EPOCH_UNIX_S * 1_000_000 + 1_000_000),
            100_000
        );
        assert_eq!(unix_us_to_ticks(5), 0);
    }

    #[test]
    fn given_rejections_then_logged_rate_limited_and_a_wrong_key_refuses_once() {
        let mut m = SigningMonitor::new(1);
        let r = |verdict| Rejection {
            system_id: 1,
            component_id: 1,
            msg_id: 0,
            verdict,
        };
        m.on_rejection(r(Verdict::Unsigned));
        let line = m.log_line(0.0).unwrap();
        assert!(line.contains("1 unsigned, 0 badly signed"), "{line}");
        m.on_rejection(r(Verdict::Replayed));
        assert_eq!(m.log_line(1.0), None, "rate limited");
        assert!(m.log_line(5.0).unwrap().contains("1 replayed"));
        assert_eq!(m.log_line(20.0), None, "nothing new");
        for _ in 0..WRONG_KEY_FRAMES {
            m.on_rejection(r(Verdict::BadSignature));
        }
        let why = m.refusal("k.key").unwrap();
        assert!(
            why.contains("another key") && why.contains("k.key"),
            "{why}"
        );
        assert_eq!(m.refusal("k.key"), None, "once");
        // Once the autopilot was heard signed, badly signed frames are an impostor's.
        let mut m = SigningMonitor::new(1);
        m.on_autopilot_accepted();
        for _ in 0..2 * WRONG_KEY_FRAMES {
            m.on_rejection(r(Verdict::BadSignature));
            m.on_rejection(r(Verdict::Unsigned));
        }
        assert_eq!(m.refusal("k"), None);
        assert_eq!(m.unsigned_warning(), None);
    }
}
