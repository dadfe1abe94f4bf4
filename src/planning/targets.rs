//! Final states x_f of eq. 1 for Search and Landing (paper II-B), from the platform estimate.
//!
//! Geometry: the platform reference point P is the centre of the base line of the vertical
//! (tag) plate, on the deck surface, at NED z = −deck_height. The deck extends *behind* P
//! (against the heading h); the UAV comes from behind, its front camera on the tag on the back
//! face of the plate. Predictions use [`PlatformState::predict`] (constant speed and yaw rate).

use nalgebra::{Vector2, Vector3};

use super::trajectory::KinematicState;
use crate::estimation::PlatformState;
use crate::params::PlannerParams;

/// P, the platform reference point, in NED (z = −deck height), m.
pub fn platform_point_ned_m(platform: &PlatformState, deck_height_m: f64) -> Vector3<f64> {
    Vector3::new(platform.p_ne_m.x, platform.p_ne_m.y, -deck_height_m)
}

/// A point `behind_m` behind P along −h at NED height `z_ned_m`, m.
fn behind(platform: &PlatformState, behind_m: f64, z_ned_m: f64) -> Vector3<f64> {
    let p: Vector2<f64> = platform.p_ne_m - platform.heading_unit() * behind_m;
    Vector3::new(p.x, p.y, z_ned_m)
}

/// Horizontal platform velocity as an NED vector (vertical 0), m/s.
pub fn platform_velocity_ned_mps(platform: &PlatformState) -> Vector3<f64> {
    let v = platform.v_ne_mps();
    Vector3::new(v.x, v.y, 0.0)
}

/// A point on the platform predicted `lead_time_s` ahead: `behind_m` behind P(now + lead) along
/// −h, `height_m` above the deck, moving with the platform plus `descent_mps` downward; final
/// acceleration 0. The shared form of the three targets below.
fn on_platform(
    platform_now: &PlatformState,
    lead_time_s: f64,
    behind_m: f64,
    z_ned_m: f64,
    descent_mps: f64,
) -> KinematicState {
    let pf = platform_now.predict(lead_time_s);
    KinematicState {
        p_ned_m: behind(&pf, behind_m, z_ned_m),
        v_ned_mps: platform_velocity_ned_mps(&pf) + Vector3::new(0.0, 0.0, descent_mps),
        a_ned_mps2: Vector3::zeros(),
    }
}

/// Search (rendezvous) target predicted `lead_time_s` ahead (the planner passes the compute
/// latency plus the planned duration, so the plan ends where the point will be):
/// P(now + lead) − search_offset_behind · h at NED z = −(deck + search_height_above_deck +
/// k σ_deck), the tag in view of the front camera (paper II-B: "offset by a small distance
/// backwards"); final velocity = platform velocity (horizontal, vertical 0), final
/// acceleration 0.
///
/// k σ_deck (k = `search_height_margin_sigma`, σ_deck = `deck_sigma_m`, the deck height's
/// standard deviation in the autopilot's frame) is not in the paper: its Search flies on a
/// measured relative position. Before a tag has measured the deck, its height is the params
/// file's above the take-off ground, in a frame whose vertical error is the autopilot's: PX4
/// SIH's GPS-referenced EKF2 height was 0.37 m (1 sigma) off its truth, and at 0.75 m above
/// the ground the vehicle struck it three times in 90 s of GPS-only following.
pub fn search_target(
    params: &PlannerParams,
    platform_now: &PlatformState,
    deck_height_m: f64,
    deck_sigma_m: f64,
    lead_time_s: f64,
) -> KinematicState {
    let margin_m = params.search_height_margin_sigma * deck_sigma_m.max(0.0);
    on_platform(
        platform_now,
        lead_time_s,
        params.search_offset_behind_m,
        -(deck_height_m + params.search_height_above_deck_m + margin_m),
        0.0,
    )
}

/// Hover-then-descend station predicted `lead_time_s` ahead: `landing_offset_behind_m` behind
/// P at NED z = −(deck + hover_height_above_deck), with the platform's velocity (the baseline
/// holds it with the tag in view before descending).
pub fn hover_target(
    params: &PlannerParams,
    platform_now: &PlatformState,
    deck_height_m: f64,
    lead_time_s: f64,
) -> KinematicState {
    on_platform(
        platform_now,
        lead_time_s,
        params.landing_offset_behind_m,
        -(deck_height_m + params.hover_height_above_deck_m),
        0.0,
    )
}

/// Landing (touchdown) target predicted `lead_time_s` ahead (the planner passes the compute
/// latency plus the planned duration): P(now + lead) − landing_offset_behind · h at
/// NED z = −(deck + landing_height_above_deck); final velocity = platform velocity plus
/// `landing_descent_speed_mps` downward (+z in NED); final acceleration 0.
pub fn landing_target(
    params: &PlannerParams,
    platform_now: &PlatformState,
    deck_height_m: f64,
    lead_time_s: f64,
) -> KinematicState {
    on_platform(
        platform_now,
        lead_time_s,
        params.landing_offset_behind_m,
        -(deck_height_m + params.landing_height_above_deck_m),
        params.landing_descent_speed_mps,
    )
}

/// The deck's safe box for the vehicle's centre of mass, in the platform frame (x along the
/// heading from P, y to the right): x ∈ [−(L − m), −c], |y| ≤ W/2 − m, with L, W the deck's
/// length and width, m = `planner.deck_guard_margin_m` (the gear's half footprint plus the
/// relative-position error) and c = `planner.plate_clearance_m`. Inside it, with the feet on the
/// deck, every foot is on the deck and the rotors clear the plate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeckBox {
    /// Rear limit of x (negative), m.
    pub rear_x_m: f64,
    /// Front limit of x (negative), m.
    pub front_x_m: f64,
    /// Limit of |y|, m.
    pub half_width_m: f64,
}

impl DeckBox {
    /// The box of validated params.
    pub fn new(params: &crate::params::Params) -> Self {
        let (pl, pf) = (&params.planner, &params.platform);
        Self {
            rear_x_m: -(pf.deck_length_m - pl.deck_guard_margin_m),
            front_x_m: -pl.plate_clearance_m,
            half_width_m: 0.5 * pf.deck_width_m - pl.deck_guard_margin_m,
        }
    }

    /// A horizontal NED position in the platform frame: (x along the heading from P, y right), m.
    pub fn platform_xy_m(platform: &PlatformState, p_ned_m: &Vector3<f64>) -> Vector2<f64> {
        let h = platform.heading_unit();
        let d = p_ned_m.xy() - platform.p_ne_m;
        Vector2::new(h.dot(&d), -h.y * d.x + h.x * d.y)
    }

    /// The inverse of [`Self::platform_xy_m`]: a platform-frame (x, y) as a horizontal NED
    /// offset from P (north, east), m.
    pub fn platform_xy_to_ne_m(platform: &PlatformState, xy_plat_m: &Vector2<f64>) -> Vector2<f64> {
        let h = platform.heading_unit();
        h * xy_plat_m.x + Vector2::new(-h.y, h.x) * xy_plat_m.y
    }

    /// Horizontal distance of a NED position from the box (0 inside), m.
    pub fn distance_m(&self, platform: &PlatformState, p_ned_m: &Vector3<f64>) -> f64 {
        let r = Self::platform_xy_m(platform, p_ned_m);
        let dx = (self.rear_x_m - r.x).max(r.x - self.front_x_m).max(0.0);
        let dy = (r.y.abs() - self.half_width_m).max(0.0);
        dx.hypot(dy)
    }

    /// Whether a horizontal NED position is inside the box.
    pub fn contains(&self, platform: &PlatformState, p_ned_m: &Vector3<f64>) -> bool {
        let r = Self::platform_xy_m(platform, p_ned_m);
        r.x >= self.rear_x_m && r.x <= self.front_x_m && r.y.abs() <= self.half_width_m
    }
}
