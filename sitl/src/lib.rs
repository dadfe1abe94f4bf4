//! dynland-sitl: the independent simulator that dynland is tested against.
//!
//! A pure, steppable world (no clock, no I/O besides loading a scenario file): a 6-DOF quadrotor
//! with motor lag, quadratic drag against the air and a PX4-like attitude loop; a ground vehicle
//! (unicycle) towing the landing platform with the tag bundle; the platform's blower wind with
//! coloured turbulence; the ground vehicle's noisy GPS; the outcome of the landing. Every random
//! number comes from a seeded ChaCha8 stream.
//!
//! Frames: world = local NED (north, east, down), metres; body = FRD; platform = x along the
//! heading, y right, z down, origin on the deck surface at the base of the vertical plate.
//! Gravity 9.80665 m/s^2.
//!
//! Model summary (see each module for details):
//! - Quad: the paper's vehicle by default (0.564 kg, thrust-to-weight 1.75, 36 cm long x 29 cm
//!   wide with 5" props: rotor centres at (+-0.1165, +-0.0815) m), assumed inertia
//!   (3e-3, 3e-3, 5e-3) kg m^2, PX4 X layout, first-order motor lag (30 ms), per-motor thrust
//!   0..T_max/4; normalised collective thrust maps linearly to 0..T_max (hover = 1/1.75).
//!   Quadratic drag a = -c |v - v_wind| (v - v_wind) with the true c from the scenario
//!   (default 0.035 1/m), small linear rotational damping; rotor drag (the linear H-force,
//!   body-frame horizontal -k v_air, optionally times thrust / weight) and Cheeseman-Bennett
//!   ground effect per rotor over the deck or the ground (both from the scenario; off by
//!   default). RK4 with equal substeps
//!   <= `sim.max_substep_s` (1 ms); motor commands and wind held over a substep.
//! - Attitude loop: PX4's AttitudeControl (reduced attitude: tilt first, yaw mixed with
//!   MC_YAW_WEIGHT, P gains, rate limits, yaw-rate feed-forward) -> rate PID (output angular
//!   acceleration, times inertia plus gyroscopic term = torque) -> mixer (roll/pitch priority,
//!   yaw with the remaining headroom). The controller runs at every substep.
//! - Contact: flat ground at z = 0 and the deck; while resting the quad is held level (friction
//!   holds it, no sinking), on the deck it rides along rigidly; it lifts off when the total
//!   thrust exceeds the weight. Plate collision: 21 points on the rotor discs crossing the plate.
//! - Battery ([`battery`]): a seeded initial state of charge, drained with the flight; the
//!   thrust at a given command scales with the square of the loaded voltage.
//! - Outcome: a crash is latched at once (and disarms the motors); a soft first touchdown on
//!   the deck becomes Landed only when the quad is disarmed on the deck and still there
//!   `limits.landed_confirm_s` later (leaving the deck before that: BouncedOff).

pub mod battery;
pub mod camera;
pub mod clock;
pub mod error;
pub mod geo;
pub mod gps;
pub mod link;
pub mod outcome;
pub mod platform;
pub mod px4;
pub mod px4sim;
pub mod quad;
pub mod scenario;
pub mod stepper;
pub mod view;
pub mod wind;
pub mod world;

pub use error::{InvalidValue, ScenarioError, SitlError};
pub use geo::{Geodetic, GeodeticOrigin};
pub use gps::GpsFix;
pub use outcome::{CrashReason, Outcome, Touchdown};
pub use platform::{PlatformGeometry, PlatformPose, TagPlacement};
pub use quad::{AttitudeSetpoint, GRAVITY_MPS2};
pub use scenario::Scenario;
pub use stepper::{FrameDue, StepOutput, StepperConfig, StepperError, WorldStepper};
pub use world::{ContactState, MotorState, QuadInit, QuadState, World};
