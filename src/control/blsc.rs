//! Boundary-layer sliding controller (paper II-C).
//!
//! Per axis i of local NED, with the tracking error x̃ = x − x_d:
//!
//! - sliding surface (paper: s = dx̃/dt + λ x̃):  sᵢ = ṽᵢ + λᵢ p̃ᵢ;
//! - control law (paper eq. u):  aᵢ = ẍ_d,ᵢ − λᵢ ṽᵢ − f̂ᵢ − Kᵢ sat(sᵢ / Φᵢ);
//! - drag model:  f̂ = ĉ ‖V‖ V + k̂ V_xy, with V the air velocity relative to the UAV (the
//!   second term, the rotors' linear H-force on the horizontal air velocity, is not in the
//!   paper: a real vehicle has it, and without it the feed-forward falls short in a headwind). The paper writes
//!   V = v + v_w; here V = v_w − v in NED (wind minus ground velocity), the same quantity with the
//!   signs of our frame, so f̂ is the drag acceleration itself (it pushes along V);
//! - gain:  Kᵢ = F̄ᵢ + ηᵢ (β ≈ 1), F̄ᵢ = max over ± of
//!   |f_{ĉ+c̃, k̂+k̃}(V ± 2σ u_w)ᵢ − f̂ᵢ|, the bound on |f − f̂| for the 2σ turbulence along the
//!   wind direction u_w and the coefficient errors c̃, k̃; capped at
//!   `k_max_mps2`.
//!
//! Variant `turbulent` uses the wind model (v_w(l), σ(l) from [`super::wind`]); variant `standard`
//! (the paper's baseline) uses V = −v and σ = 0: drag from the UAV's own ground velocity only.
//!
//! The resulting acceleration a (what the paper's b u + f would produce, gravity excluded) becomes
//! the specific force f_thrust = a − g e_z, mapped to attitude and thrust by
//! [`super::attitude::AttitudeMapper`].

use super::attitude::{AttitudeMapper, AttitudeSetpoint};
use super::wind::{WindAdaptInput, WindAdaptStatus, WindAdapter, WindModel, WindSample};
use crate::estimation::PlatformState;
use crate::params::{ControlParams, ControllerVariant, Params, GRAVITY_MPS2};
use nalgebra::{UnitQuaternion, Vector3};
use serde::Serialize;

/// Desired state from the planner's trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    /// Desired position, NED, m.
    pub p_ned_m: Vector3<f64>,
    /// Desired velocity, NED, m/s.
    pub v_ned_mps: Vector3<f64>,
    /// Desired acceleration (feed-forward), NED, m/s².
    pub a_ned_mps2: Vector3<f64>,
}

/// Controller input for one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlscInput {
    /// UAV position, NED, m.
    pub p_ned_m: Vector3<f64>,
    /// UAV velocity, NED, m/s.
    pub v_ned_mps: Vector3<f64>,
    /// Desired state.
    pub reference: Reference,
    /// Platform estimate at this time (for the wind field); `None` means no wind model.
    pub platform: Option<PlatformState>,
    /// Heading setpoint, rad (from north towards east).
    pub yaw_sp_rad: f64,
    /// A tilt limit tighter than the vehicle's for this tick (touchdown), rad.
    pub max_tilt_rad: Option<f64>,
    /// How the vertical disturbance estimate may adapt this tick.
    pub adapt: Adapt,
    /// The measured attitude (FRD → NED), for the attitude-lag prediction; `None`: the law
    /// runs on the measured state.
    pub q_ned_frd: Option<UnitQuaternion<f64>>,
    /// Weight w of the attitude-lag prediction this tick, 0..1 (τ_eff = w τ; 0: the law on the
    /// measured state).
    pub lead_weight: f64,
    /// Height above the deck (its estimate), m, for the wind adaptation's band; `None`: not
    /// known (no wind sample counts).
    pub height_above_deck_m: Option<f64>,
}

/// When the vertical disturbance estimate d̂ adapts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Adapt {
    /// Frozen (on the ground before the take-off, End, failsafe).
    Off,
    /// Both ways (in free flight).
    Full,
    /// Only towards more thrust (taking off: a vehicle held on the ground by too little thrust
    /// lifts off; one with too much leaves the ground anyway and adapts in the air).
    MoreThrustOnly,
}

/// Controller output for one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlscOutput {
    /// The setpoint for the autopilot.
    pub setpoint: AttitudeSetpoint,
    /// Commanded acceleration (gravity excluded), NED, m/s².
    pub a_cmd_ned_mps2: Vector3<f64>,
    /// Sliding variable per axis, m/s.
    pub s_ned_mps: Vector3<f64>,
    /// Switching gain per axis, m/s².
    pub k_ned_mps2: Vector3<f64>,
    /// Estimated drag acceleration, NED, m/s².
    pub f_hat_ned_mps2: Vector3<f64>,
    /// Wind model at the UAV (zero for the standard variant).
    pub wind: WindSample,
}

/// Per-tick figures for the flight log.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct BlscStatus {
    /// Variant in use.
    pub turbulent: bool,
    /// Ticks run.
    pub ticks: u64,
    /// The vertical disturbance estimate d̂ (NED, + down), m/s².
    pub d_hat_z_mps2: f64,
    /// Horizontal disturbance estimate d̂_xy (north, east), m/s².
    pub d_hat_xy_mps2: [f64; 2],
    /// The hover thrust the controller flies with, b̂'s plus d̂: h (1 + d̂ / g).
    pub hover_thrust_est_norm: f64,
    /// Ticks with |s| outside the boundary layer on some axis.
    pub outside_layer_ticks: u64,
    /// Ticks where the tilt or thrust limits cut the command.
    pub saturated_ticks: u64,
    /// Last sliding variable, NED, m/s.
    pub s_ned_mps: [f64; 3],
    /// Last switching gain, NED, m/s².
    pub k_ned_mps2: [f64; 3],
    /// Last boundary-layer thickness (the params value, widened by the balance condition), NED, m/s.
    pub phi_ned_mps: [f64; 3],
    /// The wind table's online scale.
    pub wind_adapt: WindAdaptStatus,
}

/// Errors building the controller.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    /// A parameter the controller needs is unusable.
    #[error("control parameter `{key}` = {value} is unusable: {reason}")]
    BadParam {
        /// Dotted key.
        key: &'static str,
        /// Value.
        value: f64,
        /// Why.
        reason: &'static str,
    },
}

/// The boundary-layer sliding controller. Stateless apart from its status counters.
#[derive(Debug, Clone)]
pub struct Blsc {
    variant: ControllerVariant,
    lambda: Vector3<f64>,
    phi: Vector3<f64>,
    layer_gain_max: Vector3<f64>,
    eta: Vector3<f64>,
    k_max: f64,
    c_hat: f64,
    c_tilde: f64,
    k_rd_hat: f64,
    k_rd_tilde: f64,
    wind: WindModel,
    wind_adapter: WindAdapter,
    mapper: AttitudeMapper,
    adapt_gain: f64,
    adapt_max: f64,
    d_hat_z: f64,
    adapt_gain_xy: f64,
    adapt_max_xy: f64,
    d_hat_xy: nalgebra::Vector2<f64>,
    attitude_lag_s: f64,
    last_thrust_mps2: Option<f64>,
    last_now_s: Option<f64>,
    status: BlscStatus,
}

fn drag(c: f64, k: f64, v: &Vector3<f64>) -> Vector3<f64> {
    v * (c * v.norm()) + Vector3::new(k * v.x, k * v.y, 0.0)
}

impl Blsc {
    /// Builds the controller from validated params.
    pub fn new(params: &Params) -> Result<Self, ControlError> {
        Self::with_variant(params, params.control.variant)
    }

    /// Builds the controller with an explicit variant (for baselines on the same params).
    pub fn with_variant(params: &Params, variant: ControllerVariant) -> Result<Self, ControlError> {
        // The ranges are checked by `Params::validate`, the one place for them.
        let c: &ControlParams = &params.control;
        Ok(Self {
            variant,
            lambda: Vector3::new(c.lambda_xy_per_s, c.lambda_xy_per_s, c.lambda_z_per_s),
            phi: Vector3::new(c.phi_xy_mps, c.phi_xy_mps, c.phi_z_mps),
            layer_gain_max: Vector3::new(
                c.layer_gain_max_xy_per_s,
                c.layer_gain_max_xy_per_s,
                c.layer_gain_max_z_per_s,
            ),
            eta: Vector3::new(c.eta_xy_mps2, c.eta_xy_mps2, c.eta_z_mps2),
            k_max: c.k_max_mps2,
            c_hat: params.vehicle.drag_coeff_hat_per_m,
            c_tilde: params.vehicle.drag_coeff_err_bound_per_m,
            k_rd_hat: params.vehicle.rotor_drag_hat_per_s,
            k_rd_tilde: params.vehicle.rotor_drag_err_bound_per_s,
            wind: WindModel::new(&params.wind),
            wind_adapter: WindAdapter::new(&params.wind),
            mapper: AttitudeMapper::new(&params.vehicle),
            adapt_gain: c.hover_adapt_gain_per_s,
            adapt_max: c.hover_adapt_max_mps2,
            d_hat_z: 0.0,
            adapt_gain_xy: c.disturbance_adapt_gain_xy_per_s,
            adapt_max_xy: c.disturbance_adapt_max_xy_mps2,
            d_hat_xy: nalgebra::Vector2::zeros(),
            attitude_lag_s: c.attitude_lag_s,
            last_thrust_mps2: None,
            last_now_s: None,
            status: BlscStatus {
                turbulent: variant == ControllerVariant::Turbulent,
                ..BlscStatus::default()
            },
        })
    }

    /// The variant in use.
    pub fn variant(&self) -> ControllerVariant {
        self.variant
    }

    /// Boundary-layer thickness Φ per axis, m/s.
    pub fn phi_ned_mps(&self) -> Vector3<f64> {
        self.phi
    }

    /// Sliding-surface slope λ per axis, 1/s.
    pub fn lambda_ned_per_s(&self) -> Vector3<f64> {
        self.lambda
    }

    /// The attitude mapper (b̂ and limits).
    pub fn mapper(&self) -> &AttitudeMapper {
        &self.mapper
    }

    /// Whether the wind table's scale adapts (`wind.adapt.enable`).
    pub fn wind_adapt_enabled(&self) -> bool {
        self.wind_adapter.enabled()
    }

    /// Status counters for the log.
    pub fn status(&self) -> BlscStatus {
        self.status
    }

    /// Takes a measured hover thrust (PX4's MPC_THR_HOVER) for b̂.
    pub fn set_hover_thrust(&mut self, hover_thrust_norm: f64) {
        self.mapper.set_hover_thrust(hover_thrust_norm);
    }

    /// The hover thrust the controller flies with now (b̂ corrected by d̂), normalised.
    pub fn hover_thrust_est_norm(&self) -> f64 {
        self.mapper.hover_thrust_norm() * (1.0 + self.d_hat_z / GRAVITY_MPS2)
    }

    /// Clears the counters and the vertical estimate.
    pub fn reset(&mut self) {
        self.wind_adapter.reset();
        self.wind.set_scale(self.wind_adapter.scale());
        self.d_hat_z = 0.0;
        self.d_hat_xy = nalgebra::Vector2::zeros();
        self.last_thrust_mps2 = None;
        self.last_now_s = None;
        self.status = BlscStatus {
            turbulent: self.variant == ControllerVariant::Turbulent,
            ..BlscStatus::default()
        };
    }

    /// Drag estimate f̂ and the bound F̄ on |f − f̂| per axis for air velocity `v_air` (V) and
    /// turbulence σ along `u_w` (paper II-C).
    pub fn drag_and_bound(
        &self,
        v_air: &Vector3<f64>,
        sigma_mps: f64,
        u_w: &Vector3<f64>,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let f_hat = drag(self.c_hat, self.k_rd_hat, v_air);
        let c_up = self.c_hat + self.c_tilde;
        let k_up = self.k_rd_hat + self.k_rd_tilde;
        let plus = (drag(c_up, k_up, &(v_air + u_w * (2.0 * sigma_mps))) - f_hat).abs();
        let minus = (drag(c_up, k_up, &(v_air - u_w * (2.0 * sigma_mps))) - f_hat).abs();
        (f_hat, plus.sup(&minus))
    }

    /// One sample of the wind adaptation ([`WindAdapter`]): the thrust's horizontal
    /// acceleration is the measured attitude's at the specific thrust flown last tick, T g /
    /// (g + d̂_z) (the commanded thrust over the vertical estimate's share); the model's drag
    /// f̂ and its change per unit of scale are those of the sample at the scale in use. The new
    /// scale applies from the next tick.
    fn adapt_wind(
        &mut self,
        now_s: f64,
        input: &BlscInput,
        wind: &WindSample,
        v_air: &Vector3<f64>,
        f_hat: &Vector3<f64>,
    ) {
        let (Some(q), Some(thrust)) = (input.q_ned_frd, self.last_thrust_mps2) else {
            return;
        };
        let turbulent = self.variant == ControllerVariant::Turbulent && input.platform.is_some();
        let t_flown = thrust * GRAVITY_MPS2 / (GRAVITY_MPS2 + self.d_hat_z).max(1.0);
        let a_thrust = q * Vector3::new(0.0, 0.0, -t_flown);
        // ∂f̂/∂s by central difference (the drag is smooth away from zero air speed).
        const DS: f64 = 0.05;
        let dv = wind.u_w_ned * (wind.mean_table_mps * DS);
        let g = (drag(self.c_hat, self.k_rd_hat, &(v_air + dv))
            - drag(self.c_hat, self.k_rd_hat, &(v_air - dv)))
            / (2.0 * DS);
        let in_field = turbulent
            && input.adapt == Adapt::Full
            && self
                .wind_adapter
                .admits(wind.mean_table_mps, input.height_above_deck_m);
        let scale = self.wind_adapter.update(
            now_s,
            &WindAdaptInput {
                v_ne_mps: input.v_ned_mps.xy(),
                a_thrust_ne_mps2: a_thrust.xy(),
                f_model_ne_mps2: f_hat.xy(),
                g_ne_mps2: g.xy(),
                in_field,
            },
        );
        self.wind.set_scale(scale);
    }

    /// One control tick at `now_s`. The law is static but for the vertical estimate d̂:
    /// a_z gets −d̂, and while `input.adapt`, ḋ̂ = γ s_z (the adaptive sliding law: with
    /// V = ½ s² + ½ γ⁻¹ (Δ − d̂)², V̇ = −K s sat(s/Φ) ≤ 0 for a constant Δ), bounded to ±d̂_max.
    ///
    /// Attitude lag (`control.attitude_lag_s` = τ > 0, with a measured attitude): the autopilot
    /// tilts the thrust with a first-order lag, ȧ_T = (a_T,cmd − a_T) / τ, which the law's
    /// double-integrator model lacks (at 6 1/s it costs the loop some 40° of phase margin and
    /// it limit-cycles by the deck). The horizontal errors are taken on the state τ ahead,
    /// ê_p = e_p + τ e_v and ê_v = e_v + τ (â − a_ref), with â = q (0, 0, −T) + f̂ + g the
    /// acceleration of the measured attitude at the last commanded specific thrust T. Then
    /// d(ê_v)/dt = a_T,cmd + f − a_ref (+ τ ḟ): the lead state is the undelayed double
    /// integrator the law is designed for.
    pub fn update(&mut self, now_s: f64, input: &BlscInput) -> BlscOutput {
        let r = &input.reference;
        let mut e_p = input.p_ned_m - r.p_ned_m;
        let mut e_v = input.v_ned_mps - r.v_ned_mps;
        let (wind, v_air) = match (self.variant, input.platform) {
            (ControllerVariant::Turbulent, Some(pf)) => {
                let w = self.wind.sample(&input.p_ned_m, &pf);
                (w, w.v_w_ned_mps - input.v_ned_mps)
            }
            _ => (
                WindSample {
                    v_w_ned_mps: Vector3::zeros(),
                    sigma_mps: 0.0,
                    u_w_ned: Vector3::zeros(),
                    distance_behind_m: f64::NAN,
                    mean_table_mps: 0.0,
                },
                -input.v_ned_mps,
            ),
        };
        let (f_hat, f_bar) = self.drag_and_bound(&v_air, wind.sigma_mps, &wind.u_w_ned);
        if self.wind_adapter.enabled() {
            self.adapt_wind(now_s, input, &wind, &v_air, &f_hat);
        }
        let dt = self.last_now_s.map_or(0.0, |t| (now_s - t).clamp(0.0, 0.1));
        self.last_now_s = Some(now_s);
        let tau = self.attitude_lag_s * input.lead_weight.clamp(0.0, 1.0);
        if let (true, Some(q), Some(thrust)) = (tau > 0.0, input.q_ned_frd, self.last_thrust_mps2) {
            let a_hat = q * Vector3::new(0.0, 0.0, -thrust) + f_hat;
            for i in 0..2 {
                e_p[i] += tau * e_v[i];
                e_v[i] += tau * (a_hat[i] - r.a_ned_mps2[i]);
            }
        }
        let s = e_v + self.lambda.component_mul(&e_p);
        let k = (f_bar + self.eta).map(|x| x.min(self.k_max));
        // Balance condition: Φ ≥ K / β, so that K sat(s/Φ) never has a slope above β.
        let phi = self.phi.sup(&k.component_div(&self.layer_gain_max));
        let sat = s.component_div(&phi).map(|x| x.clamp(-1.0, 1.0));
        let adapt = match input.adapt {
            Adapt::Off => false,
            Adapt::Full => true,
            // s_z > 0: below the reference, d̂ grows, the thrust with it.
            Adapt::MoreThrustOnly => s.z > 0.0,
        };
        if adapt && self.adapt_gain > 0.0 {
            self.d_hat_z =
                (self.d_hat_z + self.adapt_gain * s.z * dt).clamp(-self.adapt_max, self.adapt_max);
        }
        let mut a_cmd =
            r.a_ned_mps2 - self.lambda.component_mul(&e_v) - f_hat - k.component_mul(&sat);
        a_cmd.z -= self.d_hat_z;
        if input.adapt == Adapt::Full && self.adapt_gain_xy > 0.0 {
            let m = self.adapt_max_xy;
            for i in 0..2 {
                self.d_hat_xy[i] = (self.d_hat_xy[i] + self.adapt_gain_xy * s[i] * dt).clamp(-m, m);
            }
        }
        a_cmd.x -= self.d_hat_xy.x;
        a_cmd.y -= self.d_hat_xy.y;
        let f_thrust = a_cmd - Vector3::new(0.0, 0.0, GRAVITY_MPS2);
        let setpoint = self
            .mapper
            .map_with_tilt(&f_thrust, input.yaw_sp_rad, input.max_tilt_rad);
        self.last_thrust_mps2 = Some(setpoint.f_ned_mps2.norm());
        self.status.ticks += 1;
        if (0..3).any(|i| s[i].abs() > phi[i]) {
            self.status.outside_layer_ticks += 1;
        }
        if setpoint.tilt_limited || setpoint.thrust_saturated {
            self.status.saturated_ticks += 1;
        }
        self.status.s_ned_mps = s.into();
        self.status.d_hat_z_mps2 = self.d_hat_z;
        self.status.d_hat_xy_mps2 = self.d_hat_xy.into();
        self.status.hover_thrust_est_norm = self.hover_thrust_est_norm();
        self.status.k_ned_mps2 = k.into();
        self.status.phi_ned_mps = phi.into();
        self.status.wind_adapt = self.wind_adapter.status();
        BlscOutput {
            setpoint,
            a_cmd_ned_mps2: a_cmd,
            s_ned_mps: s,
            k_ned_mps2: k,
            f_hat_ned_mps2: f_hat,
            wind,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    fn params() -> Params {
        Params::defaults().unwrap()
    }

    fn hold(p: Vector3<f64>) -> Reference {
        Reference {
            p_ned_m: p,
            v_ned_mps: Vector3::zeros(),
            a_ned_mps2: Vector3::zeros(),
        }
    }

    #[test]
    fn given_zero_error_and_no_wind_then_hover_setpoint() {
        let p = params();
        let mut c = Blsc::with_variant(&p, ControllerVariant::Standard).unwrap();
        let out = c.update(0.0, &at_rest_north_of_hold(0.0));
        assert!((out.setpoint.thrust_norm - p.vehicle.hover_thrust_norm).abs() < 1e-12);
        assert!(out.setpoint.q_ned_frd.angle() < 1e-12);
        assert_eq!(out.s_ned_mps, Vector3::zeros());
    }

    /// At rest `e` north of a hold at 1 m, no wind model, no tilt limit, no adaptation.
    fn at_rest_north_of_hold(e: f64) -> BlscInput {
        BlscInput {
            p_ned_m: Vector3::new(e, 0.0, -1.0),
            v_ned_mps: Vector3::zeros(),
            reference: hold(Vector3::new(0.0, 0.0, -1.0)),
            platform: None,
            max_tilt_rad: None,
            adapt: Adapt::Off,
            yaw_sp_rad: 0.0,
            q_ned_frd: None,
            lead_weight: 0.0,
            height_above_deck_m: None,
        }
    }

    #[test]
    fn given_error_then_command_opposes_it_with_gain_k_over_phi_inside_layer() {
        let p = params();
        let mut c = Blsc::with_variant(&p, ControllerVariant::Standard).unwrap();
        let e = 0.01; // inside the layer: s = λ e = 0.02 < Φ
        let out = c.update(0.0, &at_rest_north_of_hold(e));
        let k = p.control.eta_xy_mps2; // no speed: F̄ = 0
        let want = -k * p.control.lambda_xy_per_s * e / p.control.phi_xy_mps;
        assert!(
            (out.a_cmd_ned_mps2.x - want).abs() < 1e-12,
            "{}",
            out.a_cmd_ned_mps2
        );
    }

    #[test]
    fn given_a_gain_above_the_layer_slope_cap_then_the_layer_widens_to_k_over_the_cap() {
        // Given a large switching gain (η = 3 m/s², the standard variant at rest: K = η) and a
        // 0.3 m/s layer, with the slope K / Φ capped at 4 1/s
        let mut p = params();
        p.control.eta_xy_mps2 = 3.0;
        p.control.layer_gain_max_xy_per_s = 4.0;
        let mut c = Blsc::with_variant(&p, ControllerVariant::Standard).unwrap();
        // When the vehicle is e north of its reference (s = λ e = 0.02 m/s, inside either layer)
        let e = 0.01;
        let out = c.update(0.0, &at_rest_north_of_hold(e));
        // Then Φ = K / 4 = 0.75 m/s (not 0.3) and the command is −β s: a slope of 4, not 10
        let s_x = p.control.lambda_xy_per_s * e;
        assert!((c.status().phi_ned_mps[0] - 0.75).abs() < 1e-12);
        assert!(
            (out.a_cmd_ned_mps2.x + 4.0 * s_x).abs() < 1e-12,
            "{}",
            out.a_cmd_ned_mps2.x
        );
        // And the vertical axis, below its cap, keeps its own Φ
        assert!((c.status().phi_ned_mps[2] - p.control.phi_z_mps).abs() < 1e-12);
    }

    #[test]
    fn given_turbulent_variant_behind_platform_then_drag_and_gain_include_the_wind() {
        let p = params();
        let mut turb = Blsc::with_variant(&p, ControllerVariant::Turbulent).unwrap();
        let mut std_ = Blsc::with_variant(&p, ControllerVariant::Standard).unwrap();
        let pf = PlatformState {
            p_ne_m: Vector2::new(0.0, 0.0),
            speed_mps: 0.0,
            heading_rad: 0.0,
            yaw_rate_radps: 0.0,
        };
        let input = BlscInput {
            p_ned_m: Vector3::new(-1.0, 0.0, -0.8),
            v_ned_mps: Vector3::new(0.5, 0.0, 0.0),
            reference: Reference {
                v_ned_mps: Vector3::new(0.5, 0.0, 0.0),
                ..hold(Vector3::new(-1.0, 0.0, -0.8))
            },
            platform: Some(pf),
            yaw_sp_rad: 0.0,
            max_tilt_rad: None,
            adapt: Adapt::Off,
            q_ned_frd: None,
            lead_weight: 0.0,
            height_above_deck_m: None,
        };
        let a = turb.update(0.0, &input);
        let b = std_.update(0.0, &input);
        // Wind blows towards −north (backwards); the drag estimate pushes south, so the
        // turbulence-aware command leans north to cancel it.
        assert!(a.f_hat_ned_mps2.x < -0.3, "{}", a.f_hat_ned_mps2);
        assert!(a.a_cmd_ned_mps2.x > 0.3);
        assert!(a.k_ned_mps2.x > b.k_ned_mps2.x + 0.5);
        // F̄ matches the formula evaluated by hand (the paper's quadratic drag plus the linear
        // rotor drag k V), for both signs.
        let (mean, sigma) = turb.wind.profile(1.0);
        let v_air = -mean - 0.5;
        let c_up = p.vehicle.drag_coeff_hat_per_m + p.vehicle.drag_coeff_err_bound_per_m;
        let c_hat = p.vehicle.drag_coeff_hat_per_m;
        let k_up = p.vehicle.rotor_drag_hat_per_s + p.vehicle.rotor_drag_err_bound_per_s;
        let k_hat = p.vehicle.rotor_drag_hat_per_s;
        let f = |c: f64, k: f64, v: f64| c * v.abs() * v + k * v;
        let plus = (f(c_up, k_up, v_air + 2.0 * sigma) - f(c_hat, k_hat, v_air)).abs();
        let minus = (f(c_up, k_up, v_air - 2.0 * sigma) - f(c_hat, k_hat, v_air)).abs();
        let want = (plus.max(minus) + p.control.eta_xy_mps2).min(p.control.k_max_mps2);
        assert!((a.k_ned_mps2.x - want).abs() < 1e-12);
    }

    /// Point-mass plant with quadratic drag in the platform's turbulent blower wind; the true drag
    /// coefficient differs from ĉ (inside ĉ ± c̃) and the turbulence is a first-order
    /// Gauss-Markov process (correlation time 0.15 s) with the profile's σ(l) along the wind.
    /// Returns (fraction of ticks with |s_north| <= Φ after 1 s, max |north error|).
    fn fly(variant: ControllerVariant, seed: u64) -> (f64, f64) {
        let p = params();
        let mut ctl = Blsc::with_variant(&p, variant).unwrap();
        let wind = WindModel::new(&p.wind);
        let c_true = 0.038;
        // Rotor drag 0.45 1/s where the controller assumes 0.3 +- 0.2.
        let k_true = 0.45;
        let tau = 0.15;
        let pf = PlatformState {
            p_ne_m: Vector2::zeros(),
            speed_mps: 0.0,
            heading_rad: 0.0,
            yaw_rate_radps: 0.0,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n01 = Normal::new(0.0, 1.0).unwrap();
        // Approach from 3.2 m behind the plate to 0.6 m at 0.65 m/s, then hold (4 s + 2 s).
        let start = Vector3::new(-3.2, 0.0, -0.8);
        let speed = 0.65;
        let t_move = 4.0;
        let reference = |t: f64| {
            let tt = t.min(t_move);
            Reference {
                p_ned_m: start + Vector3::new(speed * tt, 0.0, 0.0),
                v_ned_mps: if t < t_move {
                    Vector3::new(speed, 0.0, 0.0)
                } else {
                    Vector3::zeros()
                },
                a_ned_mps2: Vector3::zeros(),
            }
        };
        let mut pos = start;
        let mut vel = Vector3::new(speed, 0.0, 0.0);
        let mut gust = 0.0; // turbulence along u_w, unit variance
        let dt_ctl = 0.01;
        let sub = 10;
        let dt = dt_ctl / sub as f64;
        let (mut inside, mut total, mut max_err) = (0usize, 0usize, 0.0f64);
        let mut t = 0.0;
        while t < 6.0 {
            let out = ctl.update(
                t,
                &BlscInput {
                    p_ned_m: pos,
                    v_ned_mps: vel,
                    reference: reference(t),
                    platform: Some(pf),
                    max_tilt_rad: None,
                    adapt: Adapt::Off,
                    yaw_sp_rad: 0.0,
                    q_ned_frd: None,
                    lead_weight: 0.0,
                    height_above_deck_m: None,
                },
            );
            if t > 1.0 {
                total += 1;
                if out.s_ned_mps.x.abs() <= ctl.status().phi_ned_mps[0] {
                    inside += 1;
                }
                max_err = max_err.max((pos - reference(t).p_ned_m).x.abs());
            }
            let f_thrust = out.setpoint.q_ned_frd
                * Vector3::new(
                    0.0,
                    0.0,
                    -out.setpoint.thrust_norm * ctl.mapper.b_hat_mps2(),
                );
            for _ in 0..sub {
                gust += -gust * dt / tau + (2.0 * dt / tau).sqrt() * n01.sample(&mut rng);
                let w = wind.sample(&pos, &pf);
                let v_air = w.v_w_ned_mps + w.u_w_ned * (w.sigma_mps * gust) - vel;
                let acc =
                    f_thrust + Vector3::new(0.0, 0.0, GRAVITY_MPS2) + drag(c_true, k_true, &v_air);
                vel += acc * dt;
                pos += vel * dt;
            }
            t += dt_ctl;
        }
        (inside as f64 / total as f64, max_err)
    }

    #[test]
    fn given_turbulent_wind_then_turbulence_aware_blsc_stays_in_boundary_layer_and_standard_does_not(
    ) {
        let mut rows = vec![];
        for seed in 0..10 {
            let (in_t, err_t) = fly(ControllerVariant::Turbulent, seed);
            let (in_s, err_s) = fly(ControllerVariant::Standard, seed);
            rows.push((in_t, err_t, in_s, err_s));
        }
        let n = rows.len() as f64;
        let mean = |f: fn(&(f64, f64, f64, f64)) -> f64| rows.iter().map(f).sum::<f64>() / n;
        let (in_t, err_t, in_s, err_s) =
            (mean(|r| r.0), mean(|r| r.1), mean(|r| r.2), mean(|r| r.3));
        eprintln!(
            "turbulent: inside layer {:.1} %, max |e_N| {:.3} m; standard: inside {:.1} %, max |e_N| {:.3} m",
            in_t * 100.0,
            err_t,
            in_s * 100.0,
            err_s
        );
        // The bound F̄ covers 2σ gusts and the c error, so the aware controller leaves the layer (as
        // widened by the balance condition: the test counts against the Φ of each tick)
        // only in the rarer >2σ excursions; the standard one, blind to a 3-4 m/s mean wind,
        // leaves it much more often and tracks several times worse.
        assert!(in_t > 0.95, "turbulent inside fraction {in_t}");
        assert!(in_s < 0.8, "standard inside fraction {in_s}");
        assert!(
            err_s > 2.0 * err_t,
            "errors: standard {err_s}, turbulent {err_t}"
        );
    }

    /// Vertical point mass at 100 Hz: the true thrust gives `scale(t) * g / h_params` per unit of
    /// normalised thrust (scale > 1: the vehicle hovers on less thrust than the params say).
    /// Returns the largest |height error| over the last 5 of `t_end_s` seconds and d̂ at the end.
    fn hold_with_thrust_error(
        adapt: Adapt,
        scale: impl Fn(f64) -> f64,
        t_end_s: f64,
    ) -> (f64, f64) {
        let p = params();
        let mut c = Blsc::with_variant(&p, ControllerVariant::Standard).unwrap();
        let b_params = GRAVITY_MPS2 / p.vehicle.hover_thrust_norm;
        let (mut z, mut vz, dt) = (-1.0f64, 0.0f64, 0.01);
        let mut worst: f64 = 0.0;
        let n = (t_end_s / dt) as usize;
        for k in 0..n {
            let t = k as f64 * dt;
            let out = c.update(
                t,
                &BlscInput {
                    p_ned_m: Vector3::new(0.0, 0.0, z),
                    v_ned_mps: Vector3::new(0.0, 0.0, vz),
                    reference: hold(Vector3::new(0.0, 0.0, -1.0)),
                    platform: None,
                    yaw_sp_rad: 0.0,
                    max_tilt_rad: None,
                    adapt,
                    q_ned_frd: None,
                    lead_weight: 0.0,
                    height_above_deck_m: None,
                },
            );
            let az = GRAVITY_MPS2 - out.setpoint.thrust_norm * b_params * scale(t);
            vz += az * dt;
            z += vz * dt;
            if t > t_end_s - 5.0 {
                worst = worst.max((z + 1.0).abs());
            }
        }
        (worst, c.status().d_hat_z_mps2)
    }

    #[test]
    fn given_a_hover_thrust_25_percent_off_when_holding_then_the_vertical_estimate_removes_the_error(
    ) {
        for scale in [1.0 / 0.75, 1.0 / 1.25, 0.571 / 0.493] {
            // Given a vehicle whose true hover thrust is 0.75x, 1.25x or (as PX4 SIH) 0.86x the
            // params file's, without adaptation the sliding law alone leaves a height error
            let (frozen, _) = hold_with_thrust_error(Adapt::Off, |_| scale, 20.0);
            // When the vertical estimate adapts
            let (adapted, d_hat) = hold_with_thrust_error(Adapt::Full, |_| scale, 20.0);
            // Then after 15 s the height error is under 2 cm and several times smaller
            assert!(
                adapted < 0.02,
                "scale {scale}: {adapted} m (frozen {frozen} m)"
            );
            assert!(
                frozen > 4.0 * adapted,
                "scale {scale}: {frozen} vs {adapted}"
            );
            // and d̂ is what holds it: the thrust (g + d̂)/b̂ hovers when g = (g + d̂) scale,
            // d̂ = g (1/scale − 1), within 10 %
            let want = GRAVITY_MPS2 * (1.0 / scale - 1.0);
            assert!(
                (d_hat - want).abs() < 0.1 * want.abs(),
                "scale {scale}: {d_hat} vs {want}"
            );
        }
    }

    #[test]
    fn given_battery_sag_when_holding_then_the_estimate_follows_it() {
        // Thrust per unit command falling by 15 % over 60 s (a sagging battery)
        let sag = |t: f64| 1.0 - 0.15 * (t / 60.0).min(1.0);
        let (adapted, _) = hold_with_thrust_error(Adapt::Full, sag, 60.0);
        let (frozen, _) = hold_with_thrust_error(Adapt::Off, sag, 60.0);
        assert!(adapted < 0.03, "{adapted} m (frozen {frozen} m)");
        assert!(frozen > 3.0 * adapted, "{frozen} vs {adapted}");
    }

    #[test]
    fn given_too_little_thrust_on_the_ground_then_only_more_thrust_is_learned() {
        let p = params();
        let mut c = Blsc::with_variant(&p, ControllerVariant::Standard).unwrap();
        let input = |z_ref: f64| BlscInput {
            p_ned_m: Vector3::zeros(),
            v_ned_mps: Vector3::zeros(),
            reference: hold(Vector3::new(0.0, 0.0, z_ref)),
            platform: None,
            yaw_sp_rad: 0.0,
            max_tilt_rad: None,
            adapt: Adapt::MoreThrustOnly,
            q_ned_frd: None,
            lead_weight: 0.0,
            height_above_deck_m: None,
        };
        // The reference above the vehicle (it cannot follow): d̂ grows (more thrust)
        for k in 0..100 {
            c.update(f64::from(k) * 0.01, &input(-0.5));
        }
        let grown = c.status().d_hat_z_mps2;
        assert!(grown > 0.1, "{grown}");
        // The reference below it: d̂ does not shrink
        for k in 100..200 {
            c.update(f64::from(k) * 0.01, &input(0.5));
        }
        assert_eq!(c.status().d_hat_z_mps2, grown);
    }

    /// Closed loop on the north axis: the autopilot tilts the thrust with a first-order lag of
    /// 0.2 s (PX4's default MC_PITCH_P 6.5 and its rate loop), the telemetry arrives 50 ms late;
    /// the vehicle starts 0.4 m south of a hold. Returns (overshoot past the hold, m; RMS error
    /// after 2 s, m).
    fn lagged_step(attitude_lag_s: f64) -> (f64, f64) {
        lagged_step_with(attitude_lag_s, 0.2)
    }

    /// [`lagged_step`] with the autopilot's true tilt lag `tau_true` s.
    fn lagged_step_with(attitude_lag_s: f64, tau_true: f64) -> (f64, f64) {
        let mut p = params();
        p.control.attitude_lag_s = attitude_lag_s;
        p.control.eta_xy_mps2 = 3.0; // K / Φ at the 6 1/s cap, as by the deck
        let mut c = Blsc::with_variant(&p, ControllerVariant::Standard).unwrap();
        let (dt, delay_ticks) = (0.01, 5);
        let (mut x, mut v, mut a_t) = (-0.4, 0.0, 0.0);
        let mut seen = std::collections::VecDeque::from(vec![(x, v, a_t); delay_ticks]);
        let (mut overshoot, mut sq, mut n) = (0.0_f64, 0.0, 0);
        for k in 0..400 {
            let (xm, vm, am) = seen[0];
            // The attitude that tilts the thrust to a_t north while holding height.
            let f = Vector3::new(am, 0.0, -GRAVITY_MPS2);
            let q = UnitQuaternion::rotation_between(&-Vector3::z(), &f.normalize());
            let out = c.update(
                f64::from(k) * dt,
                &BlscInput {
                    p_ned_m: Vector3::new(xm, 0.0, -1.0),
                    v_ned_mps: Vector3::new(vm, 0.0, 0.0),
                    reference: hold(Vector3::new(0.0, 0.0, -1.0)),
                    platform: None,
                    yaw_sp_rad: 0.0,
                    max_tilt_rad: None,
                    adapt: Adapt::Off,
                    q_ned_frd: q,
                    lead_weight: 1.0,
                    height_above_deck_m: None,
                },
            );
            a_t += (out.setpoint.f_ned_mps2.x - a_t) * dt / tau_true;
            v += a_t * dt;
            x += v * dt;
            seen.pop_front();
            seen.push_back((x, v, a_t));
            overshoot = overshoot.max(x);
            if k >= 200 {
                sq += x * x;
                n += 1;
            }
        }
        (overshoot, (sq / f64::from(n)).sqrt())
    }

    #[test]
    fn given_the_autopilots_attitude_lag_then_the_lead_state_law_damps_the_step() {
        // Given the autopilot's 0.2 s tilt lag and 50 ms of telemetry delay, at the 6 1/s
        // layer slope used by the deck
        // When the law runs on the measured state (attitude_lag_s = 0, the paper's) and on the
        // state 0.2 s ahead
        let (over_plain, rms_plain) = lagged_step(0.0);
        let (over_lead, rms_lead) = lagged_step(0.2);
        // Then the plain law overshoots (9 mm) and rings (8 mm RMS after 2 s, from its
        // switching term); the lead-state law settles without overshoot, at a fraction of it
        assert!(over_plain > 0.005, "plain: overshoot {over_plain} m");
        assert!(
            over_lead < 0.1 * over_plain,
            "overshoot {over_lead} vs {over_plain} m"
        );
        assert!(
            rms_lead < 0.5 * rms_plain,
            "rms {rms_lead} vs {rms_plain} m"
        );
        // And an autopilot four times faster than the 0.2 s assumed still settles
        let (over_fast, rms_fast) = lagged_step_with(0.2, 0.05);
        // (1 mm overshoot, 2 mm RMS after 2 s measured)
        assert!(
            over_fast < 0.02 && rms_fast < 0.01,
            "{over_fast} m, {rms_fast} m"
        );
    }
}
