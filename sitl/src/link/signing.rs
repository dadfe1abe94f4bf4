//! PX4's MAVLink 2 signing, as the simulator emulates it (`--signing-key FILE`): a key on a
//! link makes it sign everything it sends and ignore what is not signed with the key, as PX4
//! v1.17 with a key provisioned and `MAV_SIGN_CFG` = 2 (always) does
//! (`src/modules/mavlink/mavlink_sign_control.cpp`): unsigned messages are dropped except
//! RADIO_STATUS, ADSB_VEHICLE and COLLISION; a signed one must carry a valid signature and a
//! timestamp newer than its stream's last (the mavlink crate's [`SigningData`], the MAVLink C
//! library's rules). Unlike PX4, whose stream table is shared by all links, each link keeps
//! its own.
//!
//! The key file: one line, 64 hex digits (optionally after `hex:`) for the raw key, or a
//! passphrase (optionally after `passphrase:`) whose SHA-256 is the key, as MAVProxy's
//! `signing setup PASSPHRASE`.

use mavlink::{MAVLinkMessageRaw, SigningConfig, SigningData};
use sha2::{Digest, Sha256};
use std::path::Path;
use thiserror::Error;

/// Messages PX4 v1.17 takes unsigned: RADIO_STATUS, ADSB_VEHICLE, COLLISION.
pub const PX4_UNSIGNED_ALLOWED: [u32; 3] = [109, 246, 247];

/// A `--signing-key` file that is not a key.
#[derive(Debug, Error)]
#[error("--signing-key `{file}`: {reason}")]
pub struct KeyFileError {
    /// The file.
    pub file: String,
    /// Why.
    pub reason: String,
}

/// Reads a key file (see the module doc).
pub fn read_key_file(path: &Path) -> Result<[u8; 32], KeyFileError> {
    let err = |reason: String| KeyFileError {
        file: path.display().to_string(),
        reason,
    };
    let text = std::fs::read_to_string(path).map_err(|e| err(format!("cannot read it: {e}")))?;
    key_from_text(&text).map_err(err)
}

/// The key of a key file's text.
pub fn key_from_text(text: &str) -> Result<[u8; 32], String> {
    let mut lines = text.lines();
    let line = lines.next().unwrap_or("");
    if lines.next().is_some() {
        return Err("more than one line (expected a passphrase or 64 hex digits)".into());
    }
    if line.is_empty() {
        return Err("empty (expected a passphrase or 64 hex digits)".into());
    }
    if let Some(h) = line.strip_prefix("hex:") {
        return hex32(h)
            .ok_or_else(|| format!("`hex:` needs 64 hex digits, got {} characters", h.len()));
    }
    if let Some(p) = line.strip_prefix("passphrase:") {
        if p.is_empty() {
            return Err("`passphrase:` with nothing after it".into());
        }
        return Ok(Sha256::digest(p.as_bytes()).into());
    }
    Ok(hex32(line).unwrap_or_else(|| Sha256::digest(line.as_bytes()).into()))
}

fn hex32(s: &str) -> Option<[u8; 32]> {
    if s.len() != 64 {
        return None;
    }
    let mut k = [0u8; 32];
    for (i, b) in k.iter_mut().enumerate() {
        *b = u8::from_str_radix(s.get(2 * i..2 * i + 2)?, 16).ok()?;
    }
    Some(k)
}

/// One link's signing: what it signs with and what it lets in.
pub struct LinkSigning {
    data: SigningData,
    /// Unsigned messages dropped.
    pub dropped_unsigned: u64,
    /// Signed messages dropped (bad signature or replayed).
    pub dropped_signed: u64,
}

impl std::fmt::Debug for LinkSigning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LinkSigning")
            .field("dropped_unsigned", &self.dropped_unsigned)
            .field("dropped_signed", &self.dropped_signed)
            .finish()
    }
}

impl LinkSigning {
    /// Signing with `key` on link `link_id` (PX4: the MAVLink instance).
    pub fn new(key: [u8; 32], link_id: u8) -> Self {
        Self {
            data: SigningData::from_config(SigningConfig::new(key, link_id, true, false)),
            dropped_unsigned: 0,
            dropped_signed: 0,
        }
    }

    /// The signing data for sending.
    pub fn data(&self) -> &SigningData {
        &self.data
    }

    /// Whether PX4 would take this frame.
    pub fn accepts(&mut self, raw: &MAVLinkMessageRaw) -> bool {
        let signed = match raw {
            MAVLinkMessageRaw::V1(_) => None,
            MAVLinkMessageRaw::V2(m) => {
                (m.incompatibility_flags() & mavlink::consts::v2::IFLAG_SIGNED != 0).then_some(m)
            }
        };
        match signed {
            None => {
                let ok = PX4_UNSIGNED_ALLOWED.contains(&raw.message_id());
                if !ok {
                    self.dropped_unsigned += 1;
                }
                ok
            }
            Some(m) => {
                let ok = self.data.verify_signature(m);
                if !ok {
                    self.dropped_signed += 1;
                }
                ok
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{self as c, MavMessage};
    use mavlink::{MAVLinkV2MessageRaw, MavHeader};

    #[test]
    fn given_key_texts_then_hex_is_raw_and_anything_else_a_sha256_passphrase() {
        let hex = "ff".repeat(32);
        assert_eq!(key_from_text(&format!("{hex}\n")).unwrap(), [0xff; 32]);
        assert_eq!(key_from_text(&format!("hex:{hex}")).unwrap(), [0xff; 32]);
        // SHA-256("abc") = ba7816bf...
        assert_eq!(
            key_from_text("abc\n").unwrap()[..4],
            [0xba, 0x78, 0x16, 0xbf]
        );
        assert_eq!(
            key_from_text("passphrase:abc").unwrap(),
            key_from_text("abc").unwrap()
        );
        assert!(key_from_text("").is_err());
        assert!(key_from_text("a\nb").is_err());
        assert!(key_from_text("hex:00").is_err());
    }

    fn raw(msg: &MavMessage, sign_with: Option<&SigningData>) -> MAVLinkMessageRaw {
        let h = MavHeader {
            system_id: 1,
            component_id: 191,
            sequence: 0,
        };
        let mut r = MAVLinkV2MessageRaw::new();
        match sign_with {
            Some(d) => {
                r.serialize_message_for_signing(h, msg);
                d.sign_message(&mut r);
            }
            None => r.serialize_message(h, msg),
        }
        MAVLinkMessageRaw::V2(r)
    }

    #[test]
    fn given_signing_on_then_signed_taken_unsigned_dropped_but_px4s_exceptions() {
        let mut s = LinkSigning::new([7; 32], 1);
        let other = LinkSigning::new([8; 32], 1);
        let hb = MavMessage::HEARTBEAT(c::HEARTBEAT_DATA::default());
        let good = raw(&hb, Some(s.data()));
        assert!(s.accepts(&good));
        assert!(!s.accepts(&good), "a replay");
        assert!(!s.accepts(&raw(&hb, Some(other.data()))), "another key");
        assert!(!s.accepts(&raw(&hb, None)), "unsigned");
        let radio = MavMessage::RADIO_STATUS(c::RADIO_STATUS_DATA::default());
        assert!(s.accepts(&raw(&radio, None)), "RADIO_STATUS unsigned");
        assert_eq!((s.dropped_unsigned, s.dropped_signed), (1, 2));
    }
}
