//! The app's MAVLink links as byte transports: `udpin:IP:PORT`, `udpout:IP:PORT` and
//! `serial:DEVICE:BAUD` (e.g. `serial:/dev/ttyAMA0:921600`, a Pixhawk's TELEM2), async on tokio.
//!
//! A [`Link`] moves bytes and frames them; what the messages mean is the caller's business
//! (framing of single datagrams and the counters are in [`crate::node::link`]).
//!
//! * UDP: every datagram is parsed on its own with [`link::parse_datagram`], as before.
//! * Serial: a byte stream. A [`StreamReassembler`] keeps the bytes of an incomplete frame
//!   across reads, so a frame split over two reads is parsed once complete, and resynchronises
//!   on garbage by skipping to the next MAVLink 1 (`0xFE`) or 2 (`0xFD`) magic byte.
//!
//! [`LinkCounters`] on a serial link: `datagrams` counts reads; `messages` the frames parsed;
//! `garbage_datagrams` the reads that yielded no message and made bytes be discarded (bytes
//! before a magic byte, a rejected candidate frame, a CRC-valid frame that did not decode).
//! A read that only brings part of a frame is not garbage.

use crate::node::link::{self, InboundSigning, LinkCounters};
use mavlink::dialects::common::MavMessage;
use mavlink::{MavHeader, MavlinkVersion, Message};
use std::fmt;
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};
use std::str::FromStr;
use thiserror::Error;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::UdpSocket;
use tokio_serial::SerialStream;

/// The baud rates a `serial:` URL accepts: the standard rates from 9600 to 3 000 000 (the
/// Linux `Bxxx` rates in that span, which include every PX4 `SER_TELx_BAUD` choice from 9600
/// up). Anything else is refused as a likely typo (92160 for 921600).
pub const STANDARD_BAUD_RATES: [u32; 16] = [
    9_600, 19_200, 38_400, 57_600, 115_200, 230_400, 460_800, 500_000, 576_000, 921_600, 1_000_000,
    1_152_000, 1_500_000, 2_000_000, 2_500_000, 3_000_000,
];

/// The accepted URL forms, for error messages.
const ACCEPTED_FORMS: &str = "udpin:IP:PORT (listen on IP:PORT, answer the peer set from \
     received traffic), udpout:IP:PORT (send to IP:PORT), serial:DEVICE:BAUD (e.g. \
     serial:/dev/ttyAMA0:921600); IPv6 as [::1]:PORT";

/// Where a MAVLink link goes, parsed from its URL.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkUrl {
    /// `udpin:IP:PORT`: listen on this address (port 0: any free port); the peer to answer is
    /// set by the caller from received traffic ([`Link::set_peer`]).
    UdpIn(SocketAddr),
    /// `udpout:IP:PORT`: send to this address (a socket on any free local port of the same
    /// family); whatever arrives on that socket is received.
    UdpOut(SocketAddr),
    /// `serial:DEVICE:BAUD`: a serial device, 8N1, no flow control.
    Serial {
        /// The device path, e.g. `/dev/ttyAMA0` (may itself contain `:`; the baud is after the
        /// last one).
        device: String,
        /// The baud rate, one of [`STANDARD_BAUD_RATES`].
        baud: u32,
    },
}

/// A link URL that does not parse: which URL, what is wrong, and the accepted forms.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("link URL `{url}`: {problem}; accepted: {accepted}", accepted = ACCEPTED_FORMS)]
pub struct LinkUrlError {
    /// The URL as given.
    pub url: String,
    /// What is wrong with it.
    pub problem: String,
}

impl LinkUrl {
    /// Parses `udpin:IP:PORT`, `udpout:IP:PORT` or `serial:DEVICE:BAUD`.
    ///
    /// IP is a literal IPv4 or bracketed IPv6 address (host names are not resolved). A port is
    /// 0..=65535; `udpout` needs a port other than 0 and a specified address (not `0.0.0.0` or
    /// `[::]`). The baud must be one of [`STANDARD_BAUD_RATES`].
    pub fn parse(url: &str) -> Result<Self, LinkUrlError> {
        let err = |problem: String| LinkUrlError {
            url: url.to_string(),
            problem,
        };
        let Some((scheme, rest)) = url.split_once(':') else {
            return Err(err("no scheme (`udpin:`, `udpout:` or `serial:`)".into()));
        };
        match scheme {
            "udpin" => parse_socket_addr(rest).map(LinkUrl::UdpIn).map_err(err),
            "udpout" => {
                let addr = parse_socket_addr(rest).map_err(err)?;
                if addr.port() == 0 {
                    Err(err("udpout needs the peer's port, not 0".into()))
                } else if addr.ip().is_unspecified() {
                    Err(err(format!(
                        "udpout needs the peer's address, not the unspecified `{}`",
                        addr.ip()
                    )))
                } else {
                    Ok(LinkUrl::UdpOut(addr))
                }
            }
            "serial" => {
                let Some((device, baud)) = rest.rsplit_once(':') else {
                    return Err(err(format!("missing `:BAUD` after the device `{rest}`")));
                };
                if device.is_empty() {
                    return Err(err("missing the device (e.g. /dev/ttyAMA0)".into()));
                }
                if baud.is_empty() {
                    return Err(err(format!("missing the baud after `{device}:`")));
                }
                let baud: u32 = baud
                    .parse()
                    .ok()
                    .filter(|b| STANDARD_BAUD_RATES.contains(b))
                    .ok_or_else(|| {
                        err(format!(
                            "baud `{baud}` is not a standard rate ({})",
                            STANDARD_BAUD_RATES.map(|b| b.to_string()).join(", ")
                        ))
                    })?;
                Ok(LinkUrl::Serial {
                    device: device.to_string(),
                    baud,
                })
            }
            other => Err(err(format!("unknown scheme `{other}:`"))),
        }
    }
}

/// Parses `IP:PORT` with a literal IP (IPv6 in brackets); the message says what is wrong.
fn parse_socket_addr(s: &str) -> Result<SocketAddr, String> {
    let Some((host, port)) = s.rsplit_once(':') else {
        return Err(format!("missing `:PORT` in `{s}`"));
    };
    // `::1:14550` (IPv6 without brackets) would split inside the address.
    if host.contains(':') && !(host.starts_with('[') && host.ends_with(']')) {
        return Err(format!(
            "IPv6 address `{host}` must be in brackets: [{host}]:PORT"
        ));
    }
    let ip_text = host
        .strip_prefix('[')
        .and_then(|h| h.strip_suffix(']'))
        .unwrap_or(host);
    if ip_text.is_empty() {
        return Err(format!("missing the IP address before `:{port}`"));
    }
    let ip: IpAddr = ip_text
        .parse()
        .map_err(|_| format!("`{ip_text}` is not an IP address (host names are not resolved)"))?;
    if port.is_empty() {
        return Err(format!("missing the port after `{host}:`"));
    }
    let port: u16 = port
        .parse()
        .map_err(|_| format!("port `{port}` is not a number in 0..=65535"))?;
    Ok(SocketAddr::new(ip, port))
}

impl FromStr for LinkUrl {
    type Err = LinkUrlError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::parse(s)
    }
}

impl fmt::Display for LinkUrl {
    /// The URL form, which parses back to the same value.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LinkUrl::UdpIn(a) => write!(f, "udpin:{a}"),
            LinkUrl::UdpOut(a) => write!(f, "udpout:{a}"),
            LinkUrl::Serial { device, baud } => write!(f, "serial:{device}:{baud}"),
        }
    }
}

/// A link that could not be opened or failed.
#[derive(Debug, Error)]
pub enum LinkError {
    /// The UDP socket could not be bound.
    #[error("link `{url}`: cannot bind UDP {addr}: {source}")]
    Bind {
        /// The link's URL.
        url: String,
        /// The local address asked for.
        addr: SocketAddr,
        /// Why.
        source: std::io::Error,
    },
    /// The serial device could not be opened or configured.
    #[error("link `{url}`: cannot open serial device: {source}")]
    SerialOpen {
        /// The link's URL.
        url: String,
        /// Why.
        source: tokio_serial::Error,
    },
    /// Receiving or sending failed.
    #[error("link `{url}`: {source}")]
    Io {
        /// The link's URL.
        url: String,
        /// Why.
        source: std::io::Error,
    },
    /// The serial device reported end of file (it went away).
    #[error("link `{url}`: the serial device closed")]
    Closed {
        /// The link's URL.
        url: String,
    },
}

const STX_V1: u8 = mavlink::MAV_STX;
const STX_V2: u8 = mavlink::MAV_STX_V2;
const IFLAG_SIGNED: u8 = mavlink::consts::v2::IFLAG_SIGNED;
const IFLAG_SYSID32: u8 = mavlink::consts::v2::IFLAG_SYSID32;
const SUPPORTED_IFLAGS: u8 = mavlink::consts::v2::SUPPORTED_IFLAGS;

/// What the bytes at a magic byte are.
enum Candidate {
    /// Too few bytes yet to tell.
    Incomplete,
    /// Not a frame: skip the magic byte.
    Invalid,
    /// A CRC-valid frame of `len` bytes; its payload is at `payload` (from the magic byte).
    Frame {
        len: usize,
        version: MavlinkVersion,
        id: u32,
        header: MavHeader,
        payload: std::ops::Range<usize>,
    },
}

/// Examines the bytes from a magic byte on (`b[0]` is `0xFE` or `0xFD`), with the same checks
/// as mavlink's own reader: supported incompatibility flags, the length (32-bit system id and
/// signature included; the signature is not verified), the CRC with the dialect's CRC_EXTRA.
/// Decoding the payload is left to the caller.
fn candidate(b: &[u8]) -> Candidate {
    let version = match b.first() {
        Some(&STX_V1) => MavlinkVersion::V1,
        Some(&STX_V2) => MavlinkVersion::V2,
        _ => return Candidate::Invalid,
    };
    let prefix = match version {
        MavlinkVersion::V1 => 2,
        MavlinkVersion::V2 => 3,
    };
    if b.len() < prefix {
        return Candidate::Incomplete;
    }
    let payload_len = usize::from(b[1]);
    let (header_len, signature_len, sysid32) = match version {
        MavlinkVersion::V1 => (5, 0, false),
        MavlinkVersion::V2 => {
            let flags = b[2];
            if flags & !SUPPORTED_IFLAGS != 0 {
                return Candidate::Invalid;
            }
            let sysid32 = flags & IFLAG_SYSID32 != 0;
            let signature = if flags & IFLAG_SIGNED != 0 {
                mavlink::consts::v2::SIGNATURE_SIZE
            } else {
                0
            };
            (9 + if sysid32 { 3 } else { 0 }, signature, sysid32)
        }
    };
    let crc_at = 1 + header_len + payload_len;
    let len = crc_at + 2 + signature_len;
    if b.len() < len {
        return Candidate::Incomplete;
    }
    let (sequence, system_id, component_id, id) = match (version, sysid32) {
        (MavlinkVersion::V1, _) => (b[2], u32::from(b[3]), b[4], u32::from(b[5])),
        (MavlinkVersion::V2, false) => (
            b[4],
            u32::from(b[5]),
            b[6],
            u32::from_le_bytes([b[7], b[8], b[9], 0]),
        ),
        (MavlinkVersion::V2, true) => (
            b[4],
            u32::from_le_bytes([b[5], b[6], b[7], b[8]]),
            b[9],
            u32::from_le_bytes([b[10], b[11], b[12], 0]),
        ),
    };
    let expected = u16::from_le_bytes([b[crc_at], b[crc_at + 1]]);
    if mavlink::calculate_crc(&b[1..crc_at], MavMessage::extra_crc(id)) != expected {
        return Candidate::Invalid;
    }
    let header = MavHeader {
        system_id,
        component_id,
        sequence,
    };
    Candidate::Frame {
        len,
        version,
        id,
        header,
        payload: 1 + header_len..crc_at,
    }
}

/// Reassembles MAVLink frames from a byte stream read in arbitrary chunks (pure).
///
/// Keeps at most one incomplete frame's bytes (fewer than [`mavlink::consts::MAX_FRAME_SIZE`])
/// between pushes. A magic byte whose
/// header announces more bytes than have arrived holds the frames behind it until those bytes
/// arrive (as in any MAVLink stream parser); then a bad CRC makes it skip that one byte.
#[derive(Debug, Default, Clone)]
pub struct StreamReassembler {
    buf: Vec<u8>,
    discarded_bytes: u64,
}

impl StreamReassembler {
    /// An empty reassembler.
    pub fn new() -> Self {
        Self::default()
    }

    /// Bytes kept for an incomplete frame.
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }

    /// Bytes discarded so far (garbage, rejected candidates, frames that did not decode).
    pub fn discarded_bytes(&self) -> u64 {
        self.discarded_bytes
    }

    /// Appends one read's bytes and pushes every frame now complete onto `out`. Counts the
    /// read in `counters.datagrams`, the messages, and the read as a garbage one if it yielded
    /// no message and bytes were discarded.
    pub fn push(
        &mut self,
        bytes: &[u8],
        out: &mut Vec<(MavHeader, MavMessage)>,
        counters: &mut LinkCounters,
    ) {
        self.push_signed(bytes, out, counters, None)
    }

    /// [`Self::push`] with signing: each complete CRC-valid frame is judged by `signing`
    /// first; refused frames are counted in their class and are not garbage.
    pub fn push_signed(
        &mut self,
        bytes: &[u8],
        out: &mut Vec<(MavHeader, MavMessage)>,
        counters: &mut LinkCounters,
        mut signing: Option<&mut InboundSigning>,
    ) {
        counters.datagrams += 1;
        let mut refused = 0usize;
        self.buf.extend_from_slice(bytes);
        let mut start = 0;
        let mut discarded = 0usize;
        let mut parsed = 0usize;
        while start < self.buf.len() {
            let rest = &self.buf[start..];
            let Some(skip) = rest.iter().position(|&b| b == STX_V1 || b == STX_V2) else {
                discarded += rest.len();
                start = self.buf.len();
                break;
            };
            discarded += skip;
            start += skip;
            match candidate(&self.buf[start..]) {
                Candidate::Incomplete => break,
                Candidate::Invalid => {
                    discarded += 1;
                    start += 1;
                }
                Candidate::Frame {
                    len,
                    version,
                    id,
                    header,
                    payload,
                } => {
                    let frame = &self.buf[start..start + len];
                    if let Some(s) = signing.as_deref_mut() {
                        if !s.judge(&raw_frame(version, frame), counters) {
                            refused += 1;
                            start += len;
                            continue;
                        }
                    }
                    match MavMessage::parse(version, id, &frame[payload]) {
                        Ok(m) => {
                            out.push((header, m));
                            parsed += 1;
                        }
                        Err(_) => discarded += len,
                    }
                    start += len;
                }
            }
        }
        self.buf.drain(..start);
        counters.messages += parsed as u64;
        self.discarded_bytes += discarded as u64;
        if parsed == 0 && refused == 0 && discarded > 0 {
            counters.garbage_datagrams += 1;
        }
    }
}

/// A complete frame's bytes as the mavlink crate's raw frame (for the verifier).
fn raw_frame(version: MavlinkVersion, frame: &[u8]) -> mavlink::MAVLinkMessageRaw {
    match version {
        MavlinkVersion::V1 => {
            let mut bytes = [0u8; mavlink::consts::v1::FRAME_SIZE];
            let n = frame.len().min(bytes.len());
            bytes[..n].copy_from_slice(&frame[..n]);
            mavlink::MAVLinkMessageRaw::V1(mavlink::MAVLinkV1MessageRaw::from_bytes_unparsed(bytes))
        }
        MavlinkVersion::V2 => {
            let mut bytes = [0u8; mavlink::consts::MAX_FRAME_SIZE];
            let n = frame.len().min(bytes.len());
            bytes[..n].copy_from_slice(&frame[..n]);
            mavlink::MAVLinkMessageRaw::V2(mavlink::MAVLinkV2MessageRaw::from_bytes_unparsed(bytes))
        }
    }
}

/// Receive buffer of a UDP link: the largest datagram.
const UDP_RX_LEN: usize = 65_536;
/// Read buffer of a serial link (a read returns what the driver has, up to this).
const SERIAL_RX_LEN: usize = 4_096;

enum Transport {
    Udp {
        socket: UdpSocket,
        peer: Option<SocketAddr>,
        rx: Box<[u8]>,
    },
    Serial {
        port: SerialStream,
        rx: Box<[u8]>,
        reassembler: StreamReassembler,
    },
}

/// An open MAVLink link: UDP (in or out) or serial.
pub struct Link {
    url: LinkUrl,
    transport: Transport,
    dropped_without_peer: u64,
    signing: Option<InboundSigning>,
}

impl fmt::Debug for Link {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Link")
            .field("url", &self.url.to_string())
            .field("local_addr", &self.local_addr())
            .field("peer", &self.peer())
            .field("dropped_without_peer", &self.dropped_without_peer)
            .finish()
    }
}

impl Link {
    /// Opens the link: binds the UDP socket (`udpin`: on the given address; `udpout`: on any
    /// free port of the peer's family), or opens the serial device at the baud, 8N1, no flow
    /// control, raw, exclusive (a second opener of the device is refused). Needs a tokio
    /// runtime with I/O enabled.
    pub async fn open(url: &LinkUrl) -> Result<Link, LinkError> {
        let transport = match url {
            LinkUrl::UdpIn(addr) => Transport::Udp {
                socket: bind(url, *addr).await?,
                peer: None,
                rx: vec![0; UDP_RX_LEN].into_boxed_slice(),
            },
            LinkUrl::UdpOut(peer) => {
                let any = match peer {
                    SocketAddr::V4(_) => SocketAddr::new(Ipv4Addr::UNSPECIFIED.into(), 0),
                    SocketAddr::V6(_) => SocketAddr::new(Ipv6Addr::UNSPECIFIED.into(), 0),
                };
                Transport::Udp {
                    socket: bind(url, any).await?,
                    peer: Some(*peer),
                    rx: vec![0; UDP_RX_LEN].into_boxed_slice(),
                }
            }
            LinkUrl::Serial { device, baud } => {
                let builder = tokio_serial::new(device, *baud)
                    .data_bits(tokio_serial::DataBits::Eight)
                    .parity(tokio_serial::Parity::None)
                    .stop_bits(tokio_serial::StopBits::One)
                    .flow_control(tokio_serial::FlowControl::None);
                let port =
                    SerialStream::open(&builder).map_err(|source| LinkError::SerialOpen {
                        url: url.to_string(),
                        source,
                    })?;
                Transport::Serial {
                    port,
                    rx: vec![0; SERIAL_RX_LEN].into_boxed_slice(),
                    reassembler: StreamReassembler::new(),
                }
            }
        };
        Ok(Link {
            url: url.clone(),
            transport,
            dropped_without_peer: 0,
            signing: None,
        })
    }

    /// Verifies every received frame with `signing` from now on (MAVLink 2 signing: only
    /// accepted frames reach [`Self::recv`]'s `out`).
    pub fn set_signing(&mut self, signing: InboundSigning) {
        self.signing = Some(signing);
    }

    /// The signing state, if signing is on (its pending rejections to take).
    pub fn signing_mut(&mut self) -> Option<&mut InboundSigning> {
        self.signing.as_mut()
    }

    /// The URL the link was opened with.
    pub fn url(&self) -> &LinkUrl {
        &self.url
    }

    /// Waits for the next datagram (UDP) or the next chunk of bytes (serial) and appends every
    /// complete MAVLink frame in it to `out` (which is not cleared); returns the sender (UDP)
    /// or `None` (serial). A datagram or chunk may yield no message (garbage, or a serial frame
    /// not complete yet: its bytes are kept for the next call). Counts into `counters` (see the
    /// module doc for serial).
    ///
    /// Cancel safe: when dropped before it completes (e.g. another `tokio::select!` branch won),
    /// no data has been taken from the socket or device.
    pub async fn recv(
        &mut self,
        out: &mut Vec<(MavHeader, MavMessage)>,
        counters: &mut LinkCounters,
    ) -> Result<Option<SocketAddr>, LinkError> {
        let url = &self.url;
        let signing = self.signing.as_mut();
        match &mut self.transport {
            Transport::Udp { socket, rx, .. } => {
                let (n, from) = socket
                    .recv_from(rx)
                    .await
                    .map_err(|source| io_error(url, source))?;
                link::parse_datagram_signed(&rx[..n], out, counters, signing);
                Ok(Some(from))
            }
            Transport::Serial {
                port,
                rx,
                reassembler,
            } => {
                let n = port
                    .read(rx)
                    .await
                    .map_err(|source| io_error(url, source))?;
                if n == 0 {
                    return Err(LinkError::Closed {
                        url: url.to_string(),
                    });
                }
                reassembler.push_signed(&rx[..n], out, counters, signing);
                Ok(None)
            }
        }
    }

    /// Sends bytes (typically one frame from [`link::encode`]): UDP to the peer as one
    /// datagram; serial, all of them. A UDP link without a peer yet (`udpin` before
    /// [`Self::set_peer`]) drops them and returns `Ok` (counted in
    /// [`Self::dropped_without_peer`]).
    ///
    /// Not cancel safe on serial (a cancelled write may have written part of the bytes):
    /// await it in a branch's body, not as a `tokio::select!` branch.
    pub async fn send(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        let url = &self.url;
        match &mut self.transport {
            Transport::Udp { socket, peer, .. } => {
                let Some(peer) = *peer else {
                    self.dropped_without_peer += 1;
                    return Ok(());
                };
                socket
                    .send_to(bytes, peer)
                    .await
                    .map(|_| ())
                    .map_err(|source| io_error(url, source))
            }
            Transport::Serial { port, .. } => port
                .write_all(bytes)
                .await
                .map_err(|source| io_error(url, source)),
        }
    }

    /// Sets the UDP peer to send to (`udpin`: typically the sender of the first autopilot
    /// message; the link does not learn it by itself, since other senders may share the port).
    /// No-op on serial.
    pub fn set_peer(&mut self, addr: SocketAddr) {
        if let Transport::Udp { peer, .. } = &mut self.transport {
            *peer = Some(addr);
        }
    }

    /// The UDP peer sends go to, if set; `None` on serial (which has no address).
    pub fn peer(&self) -> Option<SocketAddr> {
        match &self.transport {
            Transport::Udp { peer, .. } => *peer,
            Transport::Serial { .. } => None,
        }
    }

    /// Whether sends go anywhere: a UDP peer is set, or the link is serial (always true).
    pub fn has_peer(&self) -> bool {
        match &self.transport {
            Transport::Udp { peer, .. } => peer.is_some(),
            Transport::Serial { .. } => true,
        }
    }

    /// The local UDP address (with the port actually bound); `None` on serial.
    pub fn local_addr(&self) -> Option<SocketAddr> {
        match &self.transport {
            Transport::Udp { socket, .. } => socket.local_addr().ok(),
            Transport::Serial { .. } => None,
        }
    }

    /// Sends dropped because a UDP link had no peer yet.
    pub fn dropped_without_peer(&self) -> u64 {
        self.dropped_without_peer
    }

    /// Bytes a serial link discarded so far (garbage, rejected candidates, frames that did not
    /// decode); 0 on UDP, where [`LinkCounters::garbage_datagrams`] counts whole datagrams.
    pub fn discarded_bytes(&self) -> u64 {
        match &self.transport {
            Transport::Udp { .. } => 0,
            Transport::Serial { reassembler, .. } => reassembler.discarded_bytes(),
        }
    }
}

async fn bind(url: &LinkUrl, addr: SocketAddr) -> Result<UdpSocket, LinkError> {
    UdpSocket::bind(addr)
        .await
        .map_err(|source| LinkError::Bind {
            url: url.to_string(),
            addr,
            source,
        })
}

fn io_error(url: &LinkUrl, source: std::io::Error) -> LinkError {
    LinkError::Io {
        url: url.to_string(),
        source,
    }
}
