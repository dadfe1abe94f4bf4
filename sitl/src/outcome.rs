//! How a run ended.

use nalgebra::{Vector2, Vector3};

/// Why a run counts as a crash.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CrashReason {
    /// Touched the ground after having flown.
    Ground,
    /// Hit the vertical plate (a rotor disc crossed it).
    VerticalPlate,
    /// Ran into the side of the deck from below its surface.
    DeckSide,
    /// Tilted beyond the touchdown limit at touchdown, or beyond the flight limit in the air.
    Tilt,
    /// Left the allowed region (too far from the platform or too high).
    OutOfBounds,
    /// Touched the deck faster than the limits (vertical or horizontal relative speed).
    HardTouchdown,
    /// Touched the deck with a landing-gear foot outside it.
    OffDeck,
    /// Touched down softly, then left the deck (rose more than `limits.bounce_max_height_m`
    /// above it or moved off its bounds) before it was disarmed there and the confirmation time
    /// had passed.
    BouncedOff,
    /// Resting on the deck or the ground, the motors fought the contact: saturated, with a
    /// roll or pitch moment that flips the frame over (a flight controller that did not know
    /// it was down).
    TippedOver,
}

/// Kinematics of a touchdown on the deck.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Touchdown {
    /// Touchdown time (world time), s.
    pub t_s: f64,
    /// Centre of mass minus deck centre, platform frame (x forward, y right), m.
    pub p_err_plat_m: Vector2<f64>,
    /// Quad velocity minus the deck's velocity at the quad, NED, m/s.
    pub v_rel_ned_mps: Vector3<f64>,
    /// Downward relative speed (positive = descending onto the deck), m/s.
    pub v_rel_down_mps: f64,
    /// Horizontal relative speed, m/s.
    pub v_rel_horiz_mps: f64,
    /// Tilt of the body z axis from vertical, rad.
    pub tilt_rad: f64,
    /// Time since the first tag visibility (if noted), s.
    pub since_first_tag_s: Option<f64>,
    /// Time since the ground vehicle's schedule started ("maneuver begins"), s.
    pub since_maneuver_start_s: Option<f64>,
}

/// The outcome of a run; latched once decided: at a crash, or `limits.landed_confirm_s` after
/// the quad was disarmed on the deck.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outcome {
    /// A soft first touchdown on the deck (within its bounds and the limits; its kinematics
    /// here), then on the deck when disarmed and still there `limits.landed_confirm_s` later.
    Landed(Touchdown),
    /// A crash.
    Crashed {
        /// What happened.
        reason: CrashReason,
        /// When (world time), s.
        t_s: f64,
        /// Touchdown kinematics when the crash was a touchdown on the deck.
        touchdown: Option<Touchdown>,
    },
    /// The time limit passed without landing or crashing.
    TimedOut {
        /// World time, s.
        t_s: f64,
    },
}

impl Outcome {
    /// Whether the run landed.
    pub fn is_landed(&self) -> bool {
        matches!(self, Outcome::Landed(_))
    }

    /// The crash reason, if it crashed.
    pub fn crash_reason(&self) -> Option<CrashReason> {
        match self {
            Outcome::Crashed { reason, .. } => Some(*reason),
            _ => None,
        }
    }
}
