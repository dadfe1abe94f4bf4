//! Platform state estimation (paper II-D).
//!
//! The platform reference point `P` is the centre of the base line of the vertical plate (where
//! the plate carrying the tag bundle meets the horizontal deck). The deck extends *behind* `P`,
//! against the heading. The EKF estimates `P` in local NED (north, east) and the ground vehicle's
//! heading, speed and yaw rate; its height is [`deck::DeckHeight`]: the `platform.deck_height_m`
//! parameter as the prior, measured by the tag pose in flight (flat roads).

pub mod deck;
pub mod ekf;
pub mod unicycle;

pub use deck::{DeckHeight, DeckStatus, DeckUpdate};
pub use ekf::{
    EkfError, EkfStatus, MeasurementSource, PlatformEkf, PlatformEstimate, PlatformMeasurement,
    UpdateOutcome,
};
pub use unicycle::{wrap_pi, PlatformState};
