//! Control (paper II-C): the wind-profile model near the platform, the boundary-layer sliding
//! controller, and the mapping of its acceleration command to PX4's attitude + collective-thrust
//! setpoint.

pub mod attitude;
pub mod blsc;
pub mod wind;

pub use attitude::{AttitudeMapper, AttitudeSetpoint};
pub use blsc::{Adapt, Blsc, BlscInput, BlscOutput, BlscStatus, ControlError, Reference};
pub use wind::{WindAdaptInput, WindAdaptStatus, WindAdapter, WindModel, WindSample};
