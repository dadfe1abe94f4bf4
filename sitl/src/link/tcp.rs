//! MAVLink over one TCP connection: the simulator side of PX4's simulator interface
//! ([`crate::px4sim`]). PX4 connects as the client (`simulator_mavlink start -c PORT`); the
//! simulator listens on loopback. Frames are re-assembled from the byte stream (a frame split
//! across reads is kept until it is whole).

use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::time::{Duration, Instant};

use mavlink::dialects::common::MavMessage;
use mavlink::MavHeader;

use super::udp::{encode_v2, parse_datagram};
use super::LinkError;

/// MAVLink 1 start byte.
const STX_V1: u8 = 0xFE;
/// MAVLink 2 start byte.
const STX_V2: u8 = 0xFD;

/// The listening socket.
#[derive(Debug)]
pub struct SimListener {
    listener: TcpListener,
}

impl SimListener {
    /// Listens on `addr` (port 0: a free one).
    pub fn bind(addr: SocketAddr) -> Result<Self, LinkError> {
        let listener = TcpListener::bind(addr).map_err(|source| LinkError::Bind {
            what: "px4-sim",
            addr,
            source,
        })?;
        listener.set_nonblocking(true).map_err(io_err)?;
        Ok(Self { listener })
    }

    /// The bound address.
    pub fn local_addr(&self) -> Result<SocketAddr, LinkError> {
        self.listener.local_addr().map_err(io_err)
    }

    /// Waits up to `wait` for PX4 to connect; `Ok(None)` when nobody did.
    pub fn accept(&self, wait: Duration) -> Result<Option<SimConnection>, LinkError> {
        let t0 = Instant::now();
        loop {
            match self.listener.accept() {
                Ok((stream, peer)) => return SimConnection::new(stream, peer).map(Some),
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                    if t0.elapsed() >= wait {
                        return Ok(None);
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
                Err(e) => return Err(io_err(e)),
            }
        }
    }
}

fn io_err(source: io::Error) -> LinkError {
    LinkError::Io {
        what: "px4-sim",
        source,
    }
}

/// One connection (PX4's).
#[derive(Debug)]
pub struct SimConnection {
    stream: TcpStream,
    peer: SocketAddr,
    rx: Vec<u8>,
    tx: Vec<u8>,
    closed: bool,
}

impl SimConnection {
    fn new(stream: TcpStream, peer: SocketAddr) -> Result<Self, LinkError> {
        stream.set_nodelay(true).map_err(io_err)?;
        stream.set_nonblocking(false).map_err(io_err)?;
        Ok(Self {
            stream,
            peer,
            rx: Vec::with_capacity(4096),
            tx: Vec::with_capacity(4096),
            closed: false,
        })
    }

    /// The peer's address.
    pub fn peer(&self) -> SocketAddr {
        self.peer
    }

    /// Whether the peer closed the connection.
    pub fn closed(&self) -> bool {
        self.closed
    }

    /// Queues one message (sent by [`Self::flush`]).
    pub fn queue(&mut self, header: MavHeader, msg: &MavMessage) -> Result<(), LinkError> {
        let frame = encode_v2(header, msg)?;
        self.tx.extend_from_slice(&frame);
        Ok(())
    }

    /// Sends everything queued, in one write.
    pub fn flush(&mut self) -> Result<(), LinkError> {
        if self.tx.is_empty() {
            return Ok(());
        }
        let r = self.stream.write_all(&self.tx);
        self.tx.clear();
        match r {
            Ok(()) => Ok(()),
            Err(e) if is_disconnect(&e) => {
                self.closed = true;
                Ok(())
            }
            Err(e) => Err(io_err(e)),
        }
    }

    /// Reads what arrives within `wait` (zero: only what is there now) and appends every whole
    /// frame to `out`; returns at the first read that brought data.
    pub fn recv(
        &mut self,
        wait: Duration,
        out: &mut Vec<(MavHeader, MavMessage)>,
    ) -> Result<(), LinkError> {
        let timeout = if wait.is_zero() {
            Duration::from_micros(1)
        } else {
            wait
        };
        self.stream
            .set_read_timeout(Some(timeout))
            .map_err(io_err)?;
        let mut buf = [0u8; 8192];
        match self.stream.read(&mut buf) {
            Ok(0) => self.closed = true,
            Ok(n) => {
                self.rx.extend_from_slice(&buf[..n]);
                // Drain what else is already there without waiting.
                self.stream.set_nonblocking(true).map_err(io_err)?;
                loop {
                    match self.stream.read(&mut buf) {
                        Ok(0) => {
                            self.closed = true;
                            break;
                        }
                        Ok(n) => self.rx.extend_from_slice(&buf[..n]),
                        Err(_) => break,
                    }
                }
                self.stream.set_nonblocking(false).map_err(io_err)?;
            }
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock
                        | io::ErrorKind::TimedOut
                        | io::ErrorKind::Interrupted
                ) => {}
            Err(e) if is_disconnect(&e) => self.closed = true,
            Err(e) => return Err(io_err(e)),
        }
        take_frames(&mut self.rx, out);
        Ok(())
    }
}

fn is_disconnect(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::ConnectionReset
            | io::ErrorKind::BrokenPipe
            | io::ErrorKind::ConnectionAborted
            | io::ErrorKind::UnexpectedEof
    )
}

/// Length of the frame that starts at `buf[0]` (a start byte), if its header is there.
fn frame_len(buf: &[u8]) -> Option<usize> {
    match *buf.first()? {
        STX_V1 => Some(8 + usize::from(*buf.get(1)?)),
        STX_V2 => {
            let len = usize::from(*buf.get(1)?);
            let signed = buf.get(2)? & 0x01 != 0;
            Some(12 + len + if signed { 13 } else { 0 })
        }
        _ => None,
    }
}

/// Moves every whole frame at the front of `rx` into `out` (garbage before a start byte is
/// skipped; a partial frame at the end stays).
pub fn take_frames(rx: &mut Vec<u8>, out: &mut Vec<(MavHeader, MavMessage)>) {
    let mut i = 0;
    while i < rx.len() {
        if rx[i] != STX_V1 && rx[i] != STX_V2 {
            i += 1;
            continue;
        }
        let Some(n) = frame_len(&rx[i..]) else {
            break;
        };
        if i + n > rx.len() {
            break;
        }
        let parsed = parse_datagram(&rx[i..i + n]);
        if parsed.is_empty() {
            // A start byte inside garbage, or a bad CRC: resynchronise on the next byte.
            i += 1;
        } else {
            out.extend(parsed);
            i += n;
        }
    }
    rx.drain(..i);
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::HEARTBEAT_DATA;

    #[test]
    fn frames_split_across_reads_are_reassembled() {
        // Given two frames with garbage before them, when they arrive one byte at a time, then
        // both are parsed once each and nothing is left over. (A stray start byte in garbage
        // makes the reader wait for the length it claims, then resynchronise: TCP does not
        // corrupt, so that costs a delay, never a frame.)
        let h = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 7,
        };
        let mut bytes = vec![0x00, 0x12, 0x34];
        bytes.extend(encode_v2(h, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())).unwrap());
        bytes.extend(encode_v2(h, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())).unwrap());
        let mut rx = Vec::new();
        let mut out = Vec::new();
        for b in bytes {
            rx.push(b);
            take_frames(&mut rx, &mut out);
        }
        assert_eq!(out.len(), 2);
        assert!(rx.is_empty(), "{rx:?}");
    }
}
