//! dynland: dynamic landing of a PX4 quadrotor on a moving ground vehicle in turbulent wind.
//!
//! The crate is a pure flight core plus thin I/O shells. The core modules take time as an input
//! and never touch a socket or a clock:
//! - [`params`]: the typed, validated parameter file;
//! - [`estimation`]: the platform EKF on a unicycle model (paper II-D);
//! - [`planning`]: the convex MPC trajectory planner (paper II-B, eq. 1);
//! - [`control`]: the boundary-layer sliding controller and the attitude/thrust mapping (II-C);
//! - [`fsm`]: the Stand By / Search / Landing / End state machine with failsafes (II-A);
//! - [`vision`]: AprilTag bundle detection and the platform pose from camera pixels (II-E);
//! - [`lander`]: the flight core block (EKF + FSM + planner + BLSC);
//! - [`node`]: the companion node around it (autopilot state, mission, measurement intake):
//!   MAVLink messages in, MAVLink messages and log records out.
//!
//! The one I/O shell of this crate is [`app`] (`dynland fly`: links, wall clock, camera threads,
//! log). The workstation tools (campaign, demo, benchmarks) are the `dynland-tools` crate, which
//! drives the same node against the bundled simulator; this crate does not depend on it.

pub mod app;
pub mod cli;
pub mod control;
pub mod estimation;
pub mod fsm;
pub mod geo;
pub mod lander;
pub mod log;
pub mod node;
pub mod params;
pub mod planning;
pub mod plot;
pub mod vision;

pub use params::{Params, ParamsError};
