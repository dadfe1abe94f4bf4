//! The networked companion app (I/O shell): MAVLink to the autopilot and the ground vehicle,
//! camera frames, the clock, and the flight log. The flight core it drives is pure.

pub mod autopilot;
pub mod clock;
pub mod fly;
pub mod handshake;
pub mod link;
pub mod mission;
pub mod telemetry;
