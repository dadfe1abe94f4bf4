//! MAVLink 2 over UDP, as PX4 SITL's links: one loopback socket per link that sends to the
//! configured peer until someone talks to it, then answers where the packets came from.

use std::collections::HashMap;
use std::io::{self, Cursor};
use std::net::{SocketAddr, UdpSocket};

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkMessageRaw, MavHeader, MavlinkReader, Message};

use super::signing::LinkSigning;
use super::LinkError;

/// Largest UDP datagram read.
const MAX_DATAGRAM: usize = 65_536;

/// Parses every MAVLink (1 or 2) frame of one datagram; frames with a bad CRC or of unknown
/// messages are skipped.
pub fn parse_datagram(bytes: &[u8]) -> Vec<(MavHeader, MavMessage)> {
    let mut reader = MavlinkReader::new(Cursor::new(bytes));
    let mut out = Vec::new();
    // Each successful or failed read consumes at least one byte, so this terminates; the bound
    // is a belt and braces.
    for _ in 0..=bytes.len() {
        match reader.read_any_message::<MavMessage>() {
            Ok(m) => out.push(m),
            Err(mavlink::error::MessageReadError::Io(_)) => break,
            Err(_) => continue,
        }
    }
    out
}

/// Parses a datagram as [`parse_datagram`], keeping only the frames `signing` accepts.
pub fn parse_datagram_signed(
    bytes: &[u8],
    signing: &mut LinkSigning,
) -> Vec<(MavHeader, MavMessage)> {
    let mut reader = MavlinkReader::new(Cursor::new(bytes));
    let mut out = Vec::new();
    for _ in 0..=bytes.len() {
        match reader.read_any_raw_message::<MavMessage>() {
            Ok(raw) => {
                if !signing.accepts(&raw) {
                    continue;
                }
                let version = match raw {
                    MAVLinkMessageRaw::V1(_) => mavlink::MavlinkVersion::V1,
                    MAVLinkMessageRaw::V2(_) => mavlink::MavlinkVersion::V2,
                };
                if let Ok(m) = MavMessage::parse(version, raw.message_id(), raw.payload()) {
                    let h = MavHeader {
                        system_id: raw.system_id(),
                        component_id: raw.component_id(),
                        sequence: raw.sequence(),
                    };
                    out.push((h, m));
                }
            }
            Err(mavlink::error::MessageReadError::Io(_)) => break,
            Err(_) => continue,
        }
    }
    out
}

/// Serialises one message as a MAVLink 2 frame.
pub fn encode_v2(header: MavHeader, msg: &MavMessage) -> Result<Vec<u8>, LinkError> {
    let mut buf = Vec::with_capacity(280);
    mavlink::write_v2_msg(&mut buf, header, msg).map_err(|e| LinkError::Encode(e.to_string()))?;
    Ok(buf)
}

/// One UDP link.
#[derive(Debug)]
pub struct UdpLink {
    name: &'static str,
    socket: UdpSocket,
    configured_peer: Option<SocketAddr>,
    last_sender: Option<SocketAddr>,
    seq: HashMap<u32, u8>,
    buf: Vec<u8>,
    sent: u64,
    received: u64,
    signing: Option<LinkSigning>,
}

impl UdpLink {
    /// Binds `local` (port 0 = a free port) and sends to `peer` until a packet arrives (then to
    /// its sender). Non-blocking.
    pub fn bind(
        name: &'static str,
        local: SocketAddr,
        peer: Option<SocketAddr>,
    ) -> Result<Self, LinkError> {
        let socket = UdpSocket::bind(local).map_err(|source| LinkError::Bind {
            what: name,
            addr: local,
            source,
        })?;
        socket
            .set_nonblocking(true)
            .map_err(|source| LinkError::Io { what: name, source })?;
        Ok(Self {
            name,
            socket,
            configured_peer: peer,
            last_sender: None,
            seq: HashMap::new(),
            buf: vec![0; MAX_DATAGRAM],
            sent: 0,
            received: 0,
            signing: None,
        })
    }

    /// Signs everything sent and drops what PX4 with signing on drops ([`LinkSigning`]); the
    /// link answers only senders of accepted messages.
    pub fn set_signing(&mut self, signing: LinkSigning) {
        self.signing = Some(signing);
    }

    /// Messages dropped by signing: (unsigned, badly signed or replayed).
    pub fn signing_drops(&self) -> Option<(u64, u64)> {
        self.signing
            .as_ref()
            .map(|s| (s.dropped_unsigned, s.dropped_signed))
    }

    /// The link's name (for logs).
    pub fn name(&self) -> &'static str {
        self.name
    }

    /// The bound local address.
    pub fn local_addr(&self) -> Result<SocketAddr, LinkError> {
        self.socket.local_addr().map_err(|source| LinkError::Io {
            what: self.name,
            source,
        })
    }

    /// Where messages go now.
    pub fn peer(&self) -> Option<SocketAddr> {
        self.last_sender.or(self.configured_peer)
    }

    /// Frames sent and received so far.
    pub fn counters(&self) -> (u64, u64) {
        (self.sent, self.received)
    }

    /// Reads every pending datagram and appends its messages to `out`.
    pub fn recv_all(&mut self, out: &mut Vec<(MavHeader, MavMessage)>) -> Result<(), LinkError> {
        loop {
            match self.socket.recv_from(&mut self.buf) {
                Ok((n, from)) => {
                    let msgs = match self.signing.as_mut() {
                        Some(s) => parse_datagram_signed(&self.buf[..n], s),
                        None => parse_datagram(&self.buf[..n]),
                    };
                    if self.signing.is_none() || !msgs.is_empty() {
                        self.last_sender = Some(from);
                    }
                    self.received += msgs.len() as u64;
                    out.extend(msgs);
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(()),
                // An ICMP "port unreachable" from an earlier send (no one listening yet).
                Err(e) if is_transient(&e) => continue,
                Err(source) => {
                    return Err(LinkError::Io {
                        what: self.name,
                        source,
                    })
                }
            }
        }
    }

    /// Sends one message (numbering the sequence per sender system) to the peer, if any. A
    /// peer that is not listening is not an error.
    pub fn send(&mut self, header: MavHeader, msg: &MavMessage) -> Result<(), LinkError> {
        let Some(peer) = self.peer() else {
            return Ok(());
        };
        let seq = self.seq.entry(header.system_id).or_insert(0);
        let header = MavHeader {
            sequence: *seq,
            ..header
        };
        *seq = seq.wrapping_add(1);
        let bytes = match self.signing.as_ref() {
            Some(s) => {
                let mut buf = Vec::with_capacity(280);
                mavlink::write_v2_msg_signed(&mut buf, header, msg, Some(s.data()))
                    .map_err(|e| LinkError::Encode(e.to_string()))?;
                buf
            }
            None => encode_v2(header, msg)?,
        };
        match self.socket.send_to(&bytes, peer) {
            Ok(_) => {
                self.sent += 1;
                Ok(())
            }
            Err(e) if e.kind() == io::ErrorKind::WouldBlock || is_transient(&e) => Ok(()),
            Err(source) => Err(LinkError::Io {
                what: self.name,
                source,
            }),
        }
    }
}

fn is_transient(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::ConnectionRefused
            | io::ErrorKind::ConnectionReset
            | io::ErrorKind::Interrupted
    )
}
