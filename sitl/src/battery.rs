//! The flight battery: thrust at a given command falls as the battery drains and under load.
//!
//! Model (per world, seeded initial state of charge):
//! - open-circuit voltage linear in the state of charge s (0..1):
//!   `V_oc = cells (V_empty + (V_full - V_empty) s)`;
//! - current from the total thrust T: `I = I_hover (T / W)^1.5` while armed (W the weight; the
//!   momentum-theory power of a rotor grows as T^1.5), 0 disarmed;
//! - terminal voltage `V = V_oc - R I` (the load-dependent dip);
//! - drain `ds/dt = -d_hover I / I_hover` (d_hover: state of charge per second at hover);
//! - thrust at a given motor command scales with the square of the voltage (rotor speed is
//!   proportional to the voltage at a given PWM, thrust to its square):
//!   `k = (V / (cells V_full))^2`; k = 1 at a full battery without load.
//!
//! With the shipped values (3 cells, 4.2 / 3.5 V, d_hover 0.0036 /s, R 0.015 ohm, 8 A at hover)
//! k falls from about 0.98 to 0.91 over 60 s of hover from a full battery (the open-circuit part
//! 1.0 -> 0.93, the dip at hover load about 2 %, at full thrust about 6 %).

use crate::scenario::BatteryConfig;

/// What the battery reports (SYS_STATUS).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatteryReading {
    /// Terminal voltage, V.
    pub voltage_v: f64,
    /// Current drawn, A.
    pub current_a: f64,
    /// State of charge, 0..1.
    pub remaining_frac: f64,
}

/// The battery's state (module docs).
#[derive(Debug, Clone)]
pub struct Battery {
    cfg: BatteryConfig,
    soc: f64,
    current_a: f64,
}

impl Battery {
    /// A battery at state of charge `soc0` (clamped to 0..1), no load.
    pub fn new(cfg: &BatteryConfig, soc0: f64) -> Self {
        Self {
            cfg: cfg.clone(),
            soc: soc0.clamp(0.0, 1.0),
            current_a: 0.0,
        }
    }

    fn open_circuit_v(&self) -> f64 {
        let c = &self.cfg;
        f64::from(c.cells) * (c.cell_empty_v + (c.cell_full_v - c.cell_empty_v) * self.soc)
    }

    fn full_v(&self) -> f64 {
        f64::from(self.cfg.cells) * self.cfg.cell_full_v
    }

    /// The current at a thrust / weight ratio, A.
    pub fn current_at(&self, thrust_over_weight: f64) -> f64 {
        self.cfg.hover_current_a * thrust_over_weight.max(0.0).powf(1.5)
    }

    /// Thrust scale at the present current (module docs).
    pub fn thrust_scale(&self) -> f64 {
        self.scale_with_current(self.current_a)
    }

    /// Thrust scale at the present state of charge if the vehicle hovered (for the hover thrust).
    pub fn thrust_scale_at_hover(&self) -> f64 {
        self.scale_with_current(self.cfg.hover_current_a)
    }

    fn scale_with_current(&self, current_a: f64) -> f64 {
        let v = (self.open_circuit_v() - self.cfg.internal_resistance_ohm * current_a).max(0.0);
        (v / self.full_v()).powi(2)
    }

    /// Advances by `dt_s` with the total thrust / weight `load` (0 when disarmed).
    pub fn advance(&mut self, load: f64, dt_s: f64) {
        self.current_a = self.current_at(load);
        let drain = self.cfg.hover_drain_per_s * self.current_a / self.cfg.hover_current_a;
        self.soc = (self.soc - drain * dt_s).max(0.0);
    }

    /// Voltage, current and state of charge now.
    pub fn reading(&self) -> BatteryReading {
        BatteryReading {
            voltage_v: self.open_circuit_v() - self.cfg.internal_resistance_ohm * self.current_a,
            current_a: self.current_a,
            remaining_frac: self.soc,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> BatteryConfig {
        BatteryConfig {
            cells: 3,
            cell_full_v: 4.2,
            cell_empty_v: 3.5,
            initial_soc_min: 1.0,
            initial_soc_max: 1.0,
            hover_drain_per_s: 0.0036,
            hover_current_a: 8.0,
            internal_resistance_ohm: 0.015,
        }
    }

    /// Given a full battery, when the vehicle hovers for 60 s (1 ms steps), then the thrust
    /// scale falls from about 0.98 to about 0.91 (the open-circuit part from 1.0 to about 0.93),
    /// the voltage falls, and the remaining charge is about 1 - 60 x 0.0036.
    #[test]
    fn sixty_seconds_of_hover_sag_the_thrust_by_about_seven_percent() {
        let mut b = Battery::new(&cfg(), 1.0);
        b.advance(1.0, 1e-3);
        let (k0, v0) = (b.thrust_scale(), b.reading().voltage_v);
        assert!((k0 - 0.981).abs() < 0.005, "{k0}");
        for _ in 0..60_000 {
            b.advance(1.0, 1e-3);
        }
        let (k1, r) = (b.thrust_scale(), b.reading());
        assert!((k1 - 0.91).abs() < 0.01, "{k1}");
        assert!(r.voltage_v < v0 - 0.4, "{} vs {v0}", r.voltage_v);
        assert!((r.remaining_frac - (1.0 - 0.216)).abs() < 1e-3, "{r:?}");
        // No load: the open-circuit part alone.
        b.advance(0.0, 1e-3);
        assert!(
            (b.thrust_scale() - 0.93).abs() < 0.01,
            "{}",
            b.thrust_scale()
        );
    }

    /// Given a battery, when the load rises from hover to full thrust (1.9 x weight), then the
    /// voltage dips and the thrust scale drops (by a few per cent); disarmed, nothing drains.
    #[test]
    fn the_dip_grows_with_the_load_and_a_disarmed_vehicle_does_not_drain() {
        let mut b = Battery::new(&cfg(), 0.9);
        b.advance(1.0, 1e-3);
        let k_hover = b.thrust_scale();
        b.advance(1.9, 1e-3);
        let k_full = b.thrust_scale();
        assert!(k_full < k_hover - 0.02, "{k_full} vs {k_hover}");
        let soc = b.reading().remaining_frac;
        for _ in 0..10_000 {
            b.advance(0.0, 1e-3);
        }
        assert_eq!(b.reading().remaining_frac, soc);
        assert_eq!(b.reading().current_a, 0.0);
    }
}
