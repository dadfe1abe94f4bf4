//! The simulator's I/O: MAVLink over UDP ([`udp`]) and the camera frame stream over TCP
//! ([`frames`]). Loopback only. The pure emulation lives in [`crate::px4`].

pub mod frames;
pub mod signing;
pub mod tcp;
pub mod udp;

use std::net::SocketAddr;

use thiserror::Error;

pub use frames::{
    FrameError, FrameHeader, FrameServer, PixelFormat, FRAME_HEADER_LEN, FRAME_MAGIC,
};
pub use udp::{encode_v2, parse_datagram, UdpLink};

/// An I/O failure of a link.
#[derive(Debug, Error)]
pub enum LinkError {
    /// A socket could not be bound.
    #[error("{what}: cannot bind {addr}: {source}")]
    Bind {
        /// Which link.
        what: &'static str,
        /// The address.
        addr: SocketAddr,
        /// The OS error.
        source: std::io::Error,
    },
    /// A socket operation failed.
    #[error("{what}: {source}")]
    Io {
        /// Which link.
        what: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// A message could not be serialised.
    #[error("cannot encode a MAVLink message: {0}")]
    Encode(String),
}
