//! dynland-tools: the workstation side of dynland, kept out of the flight binary. It drives the
//! flight crate's [`dynland::node::CompanionNode`] against the bundled simulator
//! ([`dynland_sitl::WorldStepper`]):
//! - [`campaign`]: the in-process lockstep Monte Carlo (`dynland campaign`) and its report;
//! - [`demo`]: the networked demo (`dynland demo`: `dynland-sitl` + `dynland fly` over loopback);
//! - [`bench`]: the planner benchmark (`dynland bench planner`);
//! - [`vision_bench`]: the vision benchmark and tools on rendered frames (`dynland bench vision`,
//!   `dynland vision ...`).

pub mod bench;
pub mod campaign;
pub mod demo;
pub mod latency_bench;
pub mod px4;
pub mod vision_bench;
