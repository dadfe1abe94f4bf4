//! The deck's height in the autopilot's local frame, measured from the tag pose.
//!
//! The touchdown reference is a height above the deck, in PX4's local NED frame. That frame's
//! vertical origin is PX4's (baro and EKF2: an offset of decimetres at power-up and a slow
//! drift are normal), so `platform.deck_height_m` from the params file is only a prior. Each
//! tag-bundle pose gives the deck's NED down coordinate in the same frame as the vehicle's
//! telemetry, `z_P = z_vehicle + (R t)_z`: an offset of the autopilot's vertical origin moves
//! both, and the height above the deck that the landing flies is measured, not assumed.
//!
//! A scalar Kalman filter on h = −z_P (flat road: the deck's height is constant up to the
//! frame's drift):
//! - predict: σ² ← σ² + q² Δt, q = `platform.deck_height_drift_m_per_sqrt_s`;
//! - update with a measurement h_m of variance r: innovation ν = h_m − h, S = σ² + r; rejected
//!   when ν² > g² S (g = `platform.deck_height_gate_sigma`), else K = σ²/S, h ← h + K ν,
//!   σ² ← (1 − K) σ².
//!
//! Prior: h = `platform.deck_height_m`, σ = `platform.deck_height_prior_sigma_m`.

use crate::params::PlatformParams;

/// What [`DeckHeight::update`] did with a measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DeckUpdate {
    /// Fused.
    Accepted {
        /// Innovation, m.
        innovation_m: f64,
    },
    /// Outside the gate: not fused.
    Rejected {
        /// Innovation, m.
        innovation_m: f64,
    },
    /// Older than the newest fused one, or not finite: ignored.
    Ignored,
}

/// The deck-height filter (module documentation).
#[derive(Debug, Clone, PartialEq)]
pub struct DeckHeight {
    params_m: f64,
    prior_m: f64,
    prior_var_m2: f64,
    drift_m2_per_s: f64,
    gate2: f64,
    height_m: f64,
    var_m2: f64,
    t_s: Option<f64>,
    measurements: u32,
}

/// Status of the filter, for the log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeckStatus {
    /// Deck height above the local origin, m.
    pub height_m: f64,
    /// Its standard deviation, m.
    pub sigma_m: f64,
    /// Its shift from the params file's `deck_height_m`, m.
    pub offset_from_params_m: f64,
    /// Measurements fused.
    pub measurements: u32,
}

impl DeckHeight {
    /// The prior of `p` (validated params).
    pub fn new(p: &PlatformParams) -> Self {
        let prior_var_m2 = p.deck_height_prior_sigma_m * p.deck_height_prior_sigma_m;
        Self {
            params_m: p.deck_height_m,
            prior_m: p.deck_height_m,
            prior_var_m2,
            drift_m2_per_s: p.deck_height_drift_m_per_sqrt_s * p.deck_height_drift_m_per_sqrt_s,
            gate2: p.deck_height_gate_sigma * p.deck_height_gate_sigma,
            height_m: p.deck_height_m,
            var_m2: prior_var_m2,
            t_s: None,
            measurements: 0,
        }
    }

    /// Back to the prior.
    pub fn reset(&mut self) {
        self.prior_m = self.params_m;
        self.height_m = self.prior_m;
        self.var_m2 = self.prior_var_m2;
        self.t_s = None;
        self.measurements = 0;
    }

    /// The ground the vehicle took off from is at NED down `ground_z_ned_m` in the autopilot's
    /// frame: the prior becomes `platform.deck_height_m` above it, h₀ = deck_height_m − z_g
    /// (PX4's EKF2 puts its origin where it initialised and may re-base its height after that:
    /// SIH here had the ground at z = −0.54 m by the time it was ready to arm). Until a tag
    /// measures the deck, the height follows; a measured height is kept.
    pub fn set_ground(&mut self, ground_z_ned_m: f64) {
        if !ground_z_ned_m.is_finite() {
            return;
        }
        self.prior_m = self.params_m - ground_z_ned_m;
        if self.measurements == 0 {
            self.height_m = self.prior_m;
        }
    }

    /// Deck height above the local origin, m (NED z of the deck = −this).
    pub fn height_m(&self) -> f64 {
        self.height_m
    }

    /// Its standard deviation at `now_s`, m: the prior's before a tag measured it, then the
    /// filter's, grown by the frame's drift since the newest measurement (σ² + q² (t − t_k)).
    pub fn sigma_at(&self, now_s: f64) -> f64 {
        let since_s = self.t_s.map_or(0.0, |t| (now_s - t).max(0.0));
        (self.var_m2 + self.drift_m2_per_s * since_s).sqrt()
    }

    /// Whether a tag pose has measured it (else it is the params file's value).
    pub fn measured(&self) -> bool {
        self.measurements > 0
    }

    /// Status for the log.
    pub fn status(&self) -> DeckStatus {
        DeckStatus {
            height_m: self.height_m,
            sigma_m: self.var_m2.sqrt(),
            offset_from_params_m: self.height_m - self.params_m,
            measurements: self.measurements,
        }
    }

    /// A tag-pose measurement of the deck's NED down coordinate `p_d_m` with variance
    /// `var_m2`, valid at `t_s`.
    pub fn update(&mut self, t_s: f64, p_d_m: f64, var_m2: f64) -> DeckUpdate {
        if !(p_d_m.is_finite() && var_m2.is_finite() && var_m2 > 0.0)
            || self.t_s.is_some_and(|t| t_s < t)
        {
            return DeckUpdate::Ignored;
        }
        if let Some(t) = self.t_s {
            self.var_m2 += self.drift_m2_per_s * (t_s - t);
        }
        let innovation_m = -p_d_m - self.height_m;
        let s = self.var_m2 + var_m2;
        if innovation_m * innovation_m > self.gate2 * s {
            return DeckUpdate::Rejected { innovation_m };
        }
        let k = self.var_m2 / s;
        self.height_m += k * innovation_m;
        self.var_m2 *= 1.0 - k;
        self.t_s = Some(t_s);
        self.measurements += 1;
        DeckUpdate::Accepted { innovation_m }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> PlatformParams {
        PlatformParams {
            deck_height_m: 0.4,
            deck_length_m: 0.6,
            deck_width_m: 0.6,
            deck_height_prior_sigma_m: 0.5,
            deck_height_drift_m_per_sqrt_s: 0.02,
            deck_height_gate_sigma: 4.0,
        }
    }

    #[test]
    fn given_a_measured_deck_when_the_tags_are_lost_then_its_sigma_grows_with_the_drift() {
        // Given the prior (0.5 m) and then a 1 cm tag pose at t = 10 s
        let p = params();
        let mut d = DeckHeight::new(&p);
        assert!(
            (d.sigma_at(10.0) - 0.5).abs() < 1e-12,
            "the prior's sigma before a tag"
        );
        d.update(10.0, -0.4, 1e-4);
        let s0 = d.sigma_at(10.0);
        assert!(s0 < 0.011, "measured: {s0}");
        // When 100 s pass without a tag
        let s = d.sigma_at(110.0);
        // Then sigma^2 grew by q^2 * 100 s (q = 0.02 m/sqrt(s): +0.04 m^2)
        assert!((s * s - (s0 * s0 + 0.04)).abs() < 1e-12, "{s}");
    }

    #[test]
    fn given_the_ground_above_the_origin_when_set_then_the_prior_follows_until_a_tag_measures() {
        // Given the params' 0.4 m deck and PX4's origin 0.54 m below the take-off ground
        let p = params();
        let mut d = DeckHeight::new(&p);
        // When the ground is set at z = -0.54 m
        d.set_ground(-0.54);
        // Then the deck is 0.94 m above the origin, 0.54 m off the params value, unmeasured
        assert!((d.height_m() - 0.94).abs() < 1e-12);
        assert!((d.status().offset_from_params_m - 0.54).abs() < 1e-12);
        assert!(!d.measured());
        // And once a tag measured the deck, a new ground does not move it
        assert!(matches!(
            d.update(1.0, -0.95, 1e-4),
            DeckUpdate::Accepted { .. }
        ));
        let h = d.height_m();
        d.set_ground(0.0);
        assert_eq!(d.height_m(), h);
        // And a reset goes back to the params file's value
        d.reset();
        assert!((d.height_m() - p.deck_height_m).abs() < 1e-12);
    }

    #[test]
    fn given_a_baro_offset_then_the_tag_heights_move_the_deck_within_a_second() {
        // Given the autopilot's origin 0.5 m off: the deck is at 0.9 m in its frame, and tag
        // poses at 30 Hz with 3 cm noise (a seeded sequence)
        let mut d = DeckHeight::new(&params());
        assert!(!d.measured());
        let mut x = 12345u64;
        let mut noise = || {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((x >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.06 * 3f64.sqrt()
        };
        for i in 0..30 {
            let t = f64::from(i) / 30.0;
            let out = d.update(t, -0.9 + noise(), 0.03 * 0.03);
            assert!(matches!(out, DeckUpdate::Accepted { .. }), "{i}: {out:?}");
        }
        // Then the estimate is within 2 cm of it, and its sigma has shrunk from 0.5 m to about
        // its steady state with the drift, (q^2 dt r)^(1/4) = 1.05 cm (q = 0.02 m/sqrt(s),
        // dt = 1/30 s, r = (3 cm)^2): below 1.5 cm
        let s = d.status();
        assert!((s.height_m - 0.9).abs() < 0.02, "{s:?}");
        assert!(s.sigma_m < 0.015 && (s.offset_from_params_m - 0.5).abs() < 0.02);
        assert_eq!(s.measurements, 30);
    }

    #[test]
    fn given_a_converged_deck_then_a_wrong_pose_is_rejected_and_old_ones_ignored() {
        let mut d = DeckHeight::new(&params());
        for i in 0..20 {
            d.update(f64::from(i) * 0.05, -0.4, 0.02 * 0.02);
        }
        let h = d.height_m();
        // A pose 0.5 m off (a flipped solution) is far outside 4 sigma: not fused
        assert!(matches!(
            d.update(1.0, -0.9, 0.02 * 0.02),
            DeckUpdate::Rejected { .. }
        ));
        assert_eq!(d.height_m(), h);
        // An older measurement, or a NaN, is ignored
        assert_eq!(d.update(0.5, -0.4, 0.0004), DeckUpdate::Ignored);
        assert_eq!(d.update(1.1, f64::NAN, 0.0004), DeckUpdate::Ignored);
        // Reset: back to the prior
        d.reset();
        assert_eq!((d.height_m(), d.measured()), (0.4, false));
    }
}
