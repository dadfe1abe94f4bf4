//! The networked shell of the companion node (I/O): the MAVLink links ([`transport`]: UDP or a
//! serial port), the wall clock, the camera threads and the flight log ([`fly`]). Everything it
//! drives is pure: [`crate::node::CompanionNode`].

pub mod fly;
pub mod latency;
pub mod signing;
pub mod transport;
