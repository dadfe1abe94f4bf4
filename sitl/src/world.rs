//! The steppable world: quadrotor + ground vehicle with its platform + wind + GPS + outcome.

use nalgebra::{UnitQuaternion, Vector2, Vector3, Vector4};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::battery::{Battery, BatteryReading};
use crate::error::{ScenarioError, SitlError};
use crate::geo::GeodeticOrigin;
use crate::gps::{GpsFix, GpsSim};
use crate::outcome::{CrashReason, Outcome, Touchdown};
use crate::platform::{GroundVehicle, PlatformGeometry, PlatformPose, TagPlacement};
use crate::quad::{
    rk4_step, AttitudeController, AttitudeSetpoint, QuadModel, RigidState, GRAVITY_MPS2,
};
use crate::scenario::Scenario;
use crate::wind::WindField;

/// Height of the feet above the ground after which a ground contact counts as a crash, m.
const FLOWN_CLEARANCE_M: f64 = 0.2;
/// Penetration below a surface that counts as contact, m.
const CONTACT_EPS_M: f64 = 1e-9;
/// Tip-over test: how long the flipping moment must last, s.
pub const TIP_OVER_S: f64 = 0.3;
/// Tip-over test: the roll or pitch angular acceleration the motors' moment would give, rad/s^2.
pub const TIP_ALPHA_RADPS2: f64 = 40.0;
/// Tip-over test: a lift-off this short before still counts as resting (a wound-up controller
/// hops the frame off and back onto its feet), s.
pub const TIP_RECONTACT_S: f64 = 0.05;
/// Distance from P within which the plate collision is checked, m.
const PLATE_CHECK_RADIUS_M: f64 = 1.5;

/// Contact state of the quad.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ContactState {
    /// In the air.
    Airborne,
    /// Resting on the flat ground (z = 0).
    OnGround,
    /// Resting on the deck, riding along with the platform.
    OnDeck,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Contact {
    Airborne,
    Ground {
        p_ne_m: Vector2<f64>,
        yaw_rad: f64,
    },
    Deck {
        r_plat_m: Vector2<f64>,
        yaw_rel_rad: f64,
    },
}

/// Truth state of the quad.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuadState {
    /// World time, s.
    pub t_s: f64,
    /// Position of the centre of mass, NED, m.
    pub p_ned_m: Vector3<f64>,
    /// Velocity, NED, m/s.
    pub v_ned_mps: Vector3<f64>,
    /// Acceleration over the last substep, NED, m/s^2.
    pub a_ned_mps2: Vector3<f64>,
    /// Attitude, body FRD -> NED.
    pub q_ned_frd: UnitQuaternion<f64>,
    /// Body rates, FRD, rad/s.
    pub omega_frd_radps: Vector3<f64>,
    /// Specific force (what an accelerometer measures), FRD, m/s^2.
    pub specific_force_frd_mps2: Vector3<f64>,
    /// Contact state.
    pub contact: ContactState,
    /// Whether the motors are armed.
    pub armed: bool,
}

/// Motor state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorState {
    /// Thrust of each motor (PX4 order: front-right, rear-left, front-left, rear-right), N.
    pub thrust_n: [f64; 4],
    /// Commanded thrust of each motor, N.
    pub command_n: [f64; 4],
    /// Maximum thrust of one motor, N.
    pub motor_max_n: f64,
    /// Total thrust over the maximum total thrust, 0..1.
    pub collective_norm: f64,
}

/// A state to put the quad in (tests, scripted starts). Motors are set to `thrust_norm`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuadInit {
    /// Position, NED, m.
    pub p_ned_m: Vector3<f64>,
    /// Velocity, NED, m/s.
    pub v_ned_mps: Vector3<f64>,
    /// Attitude, FRD -> NED.
    pub q_ned_frd: UnitQuaternion<f64>,
    /// Body rates, FRD, rad/s.
    pub omega_frd_radps: Vector3<f64>,
    /// Normalised collective thrust the motors start at (equal split), 0..1.
    pub thrust_norm: f64,
}

/// The simulated world.
#[derive(Debug, Clone)]
pub struct World {
    scn: Scenario,
    model: QuadModel,
    ctrl: AttitudeController,
    geometry: PlatformGeometry,
    tags: Vec<TagPlacement>,
    origin: GeodeticOrigin,
    gv: GroundVehicle,
    wind: WindField,
    gps: GpsSim,
    battery: Option<Battery>,
    t_s: f64,
    /// Kahan compensation of the world-time sum.
    t_comp_s: f64,
    x: RigidState,
    a_ned_mps2: Vector3<f64>,
    motor_cmd_n: Vector4<f64>,
    /// Per-motor commands of an external autopilot (0..1, PX4 quad-X order); `None`: the
    /// built-in attitude loop flies the setpoint.
    motor_override: Option<Vector4<f64>>,
    contact: Contact,
    armed: bool,
    setpoint: AttitudeSetpoint,
    first_liftoff_s: Option<f64>,
    has_flown: bool,
    first_tag_visible_s: Option<f64>,
    /// The first soft deck contact, waiting for the disarm on the deck.
    touchdown: Option<Touchdown>,
    /// Since when the quad is disarmed on the deck after `touchdown`, s.
    disarmed_on_deck_s: Option<f64>,
    /// How long the motors have been saturated against a surface contact with a flipping
    /// moment (the tip-over test), s.
    tipping_s: f64,
    /// The last time the quad was resting on a surface, s.
    last_contact_s: Option<f64>,
    outcome: Option<Outcome>,
}

fn yaw_of(q: &UnitQuaternion<f64>) -> f64 {
    let x = q * Vector3::x();
    x.y.atan2(x.x)
}

fn tilt_of(q: &UnitQuaternion<f64>) -> f64 {
    let z = q * Vector3::z();
    z.z.clamp(-1.0, 1.0).acos()
}

/// `u * spread` with u uniform in [-1, 1] (always one draw, so that the stream does not depend
/// on the spread).
pub(crate) fn seeded_spread(rng: &mut ChaCha8Rng, spread: f64) -> f64 {
    let u: f64 = rng.random_range(-1.0..=1.0);
    u * spread
}

impl World {
    /// A world at t = 0: the quad disarmed on the ground at its start point, the ground vehicle at
    /// rest at its start pose. `seed` drives every random number (turbulence, GPS noise).
    pub fn new(scenario: &Scenario, seed: u64) -> Result<World, SitlError> {
        scenario.validate().map_err(|source| {
            SitlError::Scenario(ScenarioError::Invalid {
                file: scenario.name.clone(),
                source,
            })
        })?;
        // The vehicle as built: its thrust-to-weight drawn around the nominal (stream 3).
        let mut rng_vehicle = ChaCha8Rng::seed_from_u64(seed);
        rng_vehicle.set_stream(3);
        let mut quad_cfg = scenario.quad.clone();
        quad_cfg.thrust_to_weight *=
            1.0 + seeded_spread(&mut rng_vehicle, quad_cfg.thrust_to_weight_spread);
        let model = QuadModel::new(&quad_cfg)?;
        let battery = scenario.battery.as_ref().map(|b| {
            let u: f64 = rng_vehicle.random_range(0.0..=1.0);
            Battery::new(
                b,
                b.initial_soc_min + (b.initial_soc_max - b.initial_soc_min) * u,
            )
        });
        let mut rng_wind = ChaCha8Rng::seed_from_u64(seed);
        rng_wind.set_stream(1);
        let mut rng_gps = ChaCha8Rng::seed_from_u64(seed);
        rng_gps.set_stream(2);
        let q0 = UnitQuaternion::from_euler_angles(0.0, 0.0, scenario.quad.start_yaw_rad);
        let p_ne = Vector2::from(scenario.quad.start_ne_m);
        let x = RigidState {
            p_ned_m: Vector3::new(p_ne.x, p_ne.y, -model.gear_height_m),
            v_ned_mps: Vector3::zeros(),
            q_ned_frd: q0.into_inner(),
            omega_frd_radps: Vector3::zeros(),
            motor_n: Vector4::zeros(),
        };
        let gv = GroundVehicle::new(&scenario.ground_vehicle, scenario.platform.deck_height_m);
        let mut gps = GpsSim::new(&scenario.gps, rng_gps);
        gps.sample_if_due(0.0, &gv.pose());
        Ok(World {
            ctrl: AttitudeController::new(&scenario.attitude),
            geometry: PlatformGeometry::from_config(&scenario.platform),
            tags: scenario
                .tags
                .iter()
                .map(TagPlacement::from_config)
                .collect(),
            origin: GeodeticOrigin::from_config(&scenario.origin),
            gv,
            wind: WindField::new(&scenario.wind, rng_wind),
            gps,
            battery,
            t_s: 0.0,
            t_comp_s: 0.0,
            x,
            a_ned_mps2: Vector3::zeros(),
            motor_cmd_n: Vector4::zeros(),
            motor_override: None,
            contact: Contact::Ground {
                p_ne_m: p_ne,
                yaw_rad: scenario.quad.start_yaw_rad,
            },
            armed: false,
            setpoint: AttitudeSetpoint::level(scenario.quad.start_yaw_rad, 0.0),
            first_liftoff_s: None,
            has_flown: false,
            first_tag_visible_s: None,
            touchdown: None,
            disarmed_on_deck_s: None,
            tipping_s: 0.0,
            last_contact_s: None,
            outcome: None,
            model,
            scn: scenario.clone(),
        })
    }

    /// The scenario this world runs.
    pub fn scenario(&self) -> &Scenario {
        &self.scn
    }

    /// The derived quadrotor model.
    pub fn quad_model(&self) -> &QuadModel {
        &self.model
    }

    /// The vehicle's thrust-to-weight ratio as drawn for this seed (full battery, no load).
    pub fn thrust_to_weight(&self) -> f64 {
        self.model.thrust_max_n / (self.model.mass_kg * GRAVITY_MPS2)
    }

    /// Normalised collective thrust that balances the weight now: 1 / thrust_to_weight, over the
    /// battery's thrust scale at hover load and its present charge.
    pub fn hover_thrust_norm(&self) -> f64 {
        let k = self
            .battery
            .as_ref()
            .map_or(1.0, Battery::thrust_scale_at_hover);
        self.model.mass_kg * GRAVITY_MPS2 / (self.model.thrust_max_n * k)
    }

    /// The battery's voltage, current and charge (`None`: the scenario has an ideal battery).
    pub fn battery(&self) -> Option<BatteryReading> {
        self.battery.as_ref().map(Battery::reading)
    }

    /// The battery's thrust scale now (1: ideal battery): motor thrust per command.
    pub fn thrust_scale(&self) -> f64 {
        self.battery.as_ref().map_or(1.0, Battery::thrust_scale)
    }

    /// World time, s.
    pub fn time_s(&self) -> f64 {
        self.t_s
    }

    /// Arms (motors follow the controller) or disarms (motor commands zero).
    pub fn set_armed(&mut self, armed: bool) {
        if armed && !self.armed {
            self.ctrl.reset();
        }
        self.armed = armed;
    }

    /// Whether armed.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// Sets the attitude / thrust setpoint (held until replaced). The thrust is clamped to 0..1.
    pub fn set_setpoint(&mut self, sp: AttitudeSetpoint) -> Result<(), SitlError> {
        if !sp.is_finite() {
            return Err(SitlError::NonFinite {
                what: "attitude setpoint",
            });
        }
        self.setpoint = AttitudeSetpoint {
            thrust_norm: sp.thrust_norm.clamp(0.0, 1.0),
            ..sp
        };
        Ok(())
    }

    /// Hands the motors to an external autopilot (a real PX4 through its simulator interface):
    /// from now on, while armed, motor i's thrust command is `u[i]` (0..1, clamped) times the
    /// motor's maximum thrust (linear, as PX4's THR_MDL_FAC = 0 assumes), times the battery's
    /// thrust scale; the built-in attitude loop and the setpoint are no longer used. Order: PX4's
    /// quad X (front-right, rear-left, front-left, rear-right).
    pub fn set_motor_commands(&mut self, u: [f64; 4]) -> Result<(), SitlError> {
        if !u.iter().all(|v| v.is_finite()) {
            return Err(SitlError::NonFinite {
                what: "motor commands",
            });
        }
        self.motor_override = Some(Vector4::from(u).map(|v| v.clamp(0.0, 1.0)));
        Ok(())
    }

    /// Whether an external autopilot drives the motors ([`Self::set_motor_commands`]).
    pub fn motors_external(&self) -> bool {
        self.motor_override.is_some()
    }

    /// The current setpoint.
    pub fn setpoint(&self) -> AttitudeSetpoint {
        self.setpoint
    }

    /// The attitude loop's last body-rate setpoint, FRD rad/s.
    pub fn rate_setpoint_frd_radps(&self) -> Vector3<f64> {
        self.ctrl.last_rate_setpoint()
    }

    /// Puts the quad in the air in a given state (counts as having left the ground and flown).
    pub fn place_quad(&mut self, init: QuadInit) -> Result<(), SitlError> {
        let finite = init.p_ned_m.iter().all(|v| v.is_finite())
            && init.v_ned_mps.iter().all(|v| v.is_finite())
            && init.omega_frd_radps.iter().all(|v| v.is_finite())
            && init.q_ned_frd.coords.iter().all(|v| v.is_finite())
            && init.thrust_norm.is_finite();
        if !finite {
            return Err(SitlError::NonFinite { what: "quad init" });
        }
        let f = init.thrust_norm.clamp(0.0, 1.0) * self.model.motor_max_n;
        self.x = RigidState {
            p_ned_m: init.p_ned_m,
            v_ned_mps: init.v_ned_mps,
            q_ned_frd: init.q_ned_frd.into_inner(),
            omega_frd_radps: init.omega_frd_radps,
            motor_n: Vector4::repeat(f),
        };
        self.motor_cmd_n = Vector4::repeat(f);
        self.a_ned_mps2 = Vector3::zeros();
        self.contact = Contact::Airborne;
        self.ctrl.reset();
        self.has_flown = true;
        self.mark_liftoff();
        Ok(())
    }

    fn mark_liftoff(&mut self) {
        if self.first_liftoff_s.is_none() {
            self.first_liftoff_s = Some(self.t_s);
            self.gv
                .trigger_start(self.t_s + self.scn.ground_vehicle.start_delay_s);
        }
    }

    /// Notes that the camera first saw a tag at `t_s` (first call wins).
    pub fn note_first_tag_visible(&mut self, t_s: f64) {
        if self.first_tag_visible_s.is_none() {
            self.first_tag_visible_s = Some(t_s);
        }
    }

    /// Time of the first tag visibility, if noted, s.
    pub fn first_tag_visible_s(&self) -> Option<f64> {
        self.first_tag_visible_s
    }

    /// Time the quad first left the ground, s.
    pub fn first_liftoff_s(&self) -> Option<f64> {
        self.first_liftoff_s
    }

    /// Time the ground vehicle's schedule starts (the paper's t = 0, "maneuver begins"), s.
    pub fn maneuver_start_s(&self) -> Option<f64> {
        self.gv.start_time_s()
    }

    /// Truth state of the quad.
    pub fn quad_state(&self) -> QuadState {
        let q = UnitQuaternion::new_normalize(self.x.q_ned_frd);
        let f_ned = self.a_ned_mps2 - Vector3::new(0.0, 0.0, GRAVITY_MPS2);
        QuadState {
            t_s: self.t_s,
            p_ned_m: self.x.p_ned_m,
            v_ned_mps: self.x.v_ned_mps,
            a_ned_mps2: self.a_ned_mps2,
            q_ned_frd: q,
            omega_frd_radps: self.x.omega_frd_radps,
            specific_force_frd_mps2: q.inverse() * f_ned,
            contact: match self.contact {
                Contact::Airborne => ContactState::Airborne,
                Contact::Ground { .. } => ContactState::OnGround,
                Contact::Deck { .. } => ContactState::OnDeck,
            },
            armed: self.armed,
        }
    }

    /// Motor state.
    pub fn motor_state(&self) -> MotorState {
        MotorState {
            thrust_n: self.x.motor_n.into(),
            command_n: self.motor_cmd_n.into(),
            motor_max_n: self.model.motor_max_n,
            collective_norm: self.x.motor_n.sum() / self.model.thrust_max_n,
        }
    }

    /// Pose and motion of the platform reference point P.
    pub fn platform_pose(&self) -> PlatformPose {
        self.gv.pose()
    }

    /// Platform geometry.
    pub fn platform_geometry(&self) -> PlatformGeometry {
        self.geometry
    }

    /// Tags on the vertical plate (platform frame).
    pub fn tag_layout(&self) -> &[TagPlacement] {
        &self.tags
    }

    /// Geodetic origin of the local NED frame (flat-earth conversions).
    pub fn geodetic_origin(&self) -> GeodeticOrigin {
        self.origin
    }

    /// The next ground-vehicle GPS fix that is due, oldest first.
    pub fn poll_gps(&mut self) -> Option<GpsFix> {
        self.gps.poll(self.t_s)
    }

    /// Mean wind (ambient + blowers + gusts at the current time, no turbulence) at a NED point, m/s.
    pub fn wind_at(&self, p_ned_m: &Vector3<f64>) -> Vector3<f64> {
        self.wind.mean_at(p_ned_m, &self.gv.pose(), self.t_s)
    }

    /// Turbulence sigmas (longitudinal, lateral, vertical) at a NED point, m/s.
    pub fn wind_sigma_at(&self, p_ned_m: &Vector3<f64>) -> Vector3<f64> {
        self.wind.sigma_at(p_ned_m, &self.gv.pose())
    }

    /// Total wind (with turbulence) the quad saw during the last substep, NED m/s.
    pub fn wind_at_quad(&self) -> Vector3<f64> {
        self.wind.last_total_ned_mps()
    }

    /// The outcome, once decided (latched).
    pub fn outcome(&self) -> Option<Outcome> {
        self.outcome
    }

    /// The first soft touchdown while its outcome is not decided yet (the quad must be disarmed
    /// on the deck and stay there `limits.landed_confirm_s`).
    pub fn pending_touchdown(&self) -> Option<Touchdown> {
        self.touchdown.filter(|_| self.outcome.is_none())
    }

    /// Advances the world by `dt_s` in equal internal substeps no longer than
    /// `sim.max_substep_s`.
    pub fn step(&mut self, dt_s: f64) -> Result<(), SitlError> {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(SitlError::InvalidStep { dt_s });
        }
        let n = (dt_s / self.scn.sim.max_substep_s - 1e-9).ceil().max(1.0) as u64;
        let h = dt_s / n as f64;
        for _ in 0..n {
            self.substep(h);
        }
        Ok(())
    }

    fn substep(&mut self, h: f64) {
        let plat0 = self.gv.pose();
        let airborne = matches!(self.contact, Contact::Airborne);
        let q = UnitQuaternion::new_normalize(self.x.q_ned_frd);
        self.motor_cmd_n = if let (true, Some(u)) = (self.armed, self.motor_override) {
            u * self.model.motor_max_n * self.thrust_scale()
        } else if self.armed {
            let tau = self.ctrl.update(
                &self.model,
                &q,
                &self.x.omega_frd_radps,
                &self.setpoint,
                h,
                airborne,
            );
            // The commands are the full-battery thrusts; the battery delivers a share of them.
            self.model
                .mix(self.setpoint.thrust_norm * self.model.thrust_max_n, &tau)
                * self.thrust_scale()
        } else {
            Vector4::zeros()
        };
        let wind = self
            .wind
            .advance(&self.x.p_ned_m, &self.x.v_ned_mps, &plat0, self.t_s, h);
        self.gv.advance(self.t_s, h);
        let plat1 = self.gv.pose();
        let t1 = {
            // Compensated sum: world time stays exact to ~1e-15 relative over long runs.
            let y = h - self.t_comp_s;
            let t = self.t_s + y;
            self.t_comp_s = (t - self.t_s) - y;
            t
        };
        if airborne {
            let prev = self.x;
            let gain = self.ground_effect(&plat0);
            self.x = rk4_step(&self.model, &prev, &self.motor_cmd_n, &wind, &gain, h);
            self.a_ned_mps2 = (self.x.v_ned_mps - prev.v_ned_mps) / h;
            if -self.x.p_ned_m.z - self.model.gear_height_m > FLOWN_CLEARANCE_M {
                self.has_flown = true;
            }
            self.t_s = t1;
            self.check_events(&prev, &plat0, &plat1);
        } else {
            let a = 1.0 - (-h / self.model.motor_tau_s).exp();
            self.x.motor_n += (self.motor_cmd_n - self.x.motor_n) * a;
            self.t_s = t1;
            self.hold_on_surface(&plat1);
            let gain = self.ground_effect(&plat1);
            if self.x.motor_n.component_mul(&gain).sum() > self.model.mass_kg * GRAVITY_MPS2 {
                self.contact = Contact::Airborne;
                self.mark_liftoff();
            }
        }
        self.check_tip_over(h);
        if let Some(b) = self.battery.as_mut() {
            let load = if self.armed {
                self.x.motor_n.sum() / (self.model.mass_kg * GRAVITY_MPS2)
            } else {
                0.0
            };
            b.advance(load, h);
        }
        self.confirm_landing(&plat1);
        self.gps.sample_if_due(self.t_s, &plat1);
        if self.outcome.is_none() && self.t_s >= self.scn.limits.time_limit_s {
            self.outcome = Some(Outcome::TimedOut { t_s: self.t_s });
        }
    }

    /// Per-rotor ground-effect gains: each rotor's height above the deck when the deck is under
    /// it, else above the ground.
    fn ground_effect(&self, plat: &PlatformPose) -> Vector4<f64> {
        if self.model.ground_effect_max_gain <= 1.0 {
            return Vector4::repeat(1.0);
        }
        let q = UnitQuaternion::new_normalize(self.x.q_ned_frd);
        Vector4::from_fn(|i, _| {
            let w = self.x.p_ned_m + q * self.model.rotors_frd_m[i];
            let r = plat.ned_to_plat(&w);
            let height = if self.geometry.over_deck(r.x, r.y) && r.z <= 0.0 {
                -r.z
            } else {
                -w.z
            };
            self.model.ground_effect_gain(Some(height))
        })
    }

    /// Tip-over: the world holds a resting quad level (its feet on the surface), which a flight
    /// controller that does not know it is down can fight without end (real PX4 SITL's rate
    /// integrators wind up, two motors go to full and two to zero: a real frame flips over).
    /// When the quad rests on a surface (or left it less than [`TIP_RECONTACT_S`] ago) with a
    /// motor saturated and a roll or pitch moment that beats the restoring moment of the weight
    /// left on the feet ((m g - T) times their half spread) and would spin it at more than
    /// [`TIP_ALPHA_RADPS2`], for [`TIP_OVER_S`], it is a crash (`TippedOver`).
    fn check_tip_over(&mut self, h: f64) {
        if !matches!(self.contact, Contact::Airborne) {
            self.last_contact_s = Some(self.t_s);
        }
        let near = self
            .last_contact_s
            .is_some_and(|t| self.t_s - t <= TIP_RECONTACT_S);
        if !(self.armed && self.has_flown && near && self.outcome.is_none()) {
            self.tipping_s = 0.0;
            return;
        }
        let fmax = self.model.motor_max_n * self.thrust_scale();
        let saturated = self
            .motor_cmd_n
            .iter()
            .any(|f| *f >= 0.98 * fmax || *f <= 0.02 * fmax);
        let tau = self.model.motor_torque(&self.motor_cmd_n);
        let alpha = (tau.x / self.model.inertia_kgm2.x)
            .abs()
            .max((tau.y / self.model.inertia_kgm2.y).abs());
        // The frame pivots on a line of feet when the moment beats what the weight the thrust
        // leaves on them holds back: (m g - T) times the feet's half spread.
        let rest_n = (self.model.mass_kg * GRAVITY_MPS2 - self.motor_cmd_n.sum()).max(0.0);
        let half = self.model.feet_frd_m[0];
        let pivots = tau.x.abs() > rest_n * half.y.abs() || tau.y.abs() > rest_n * half.x.abs();
        if saturated && pivots && alpha > TIP_ALPHA_RADPS2 {
            self.tipping_s += h;
            if self.tipping_s >= TIP_OVER_S - 1e-9 {
                let td = self.touchdown;
                self.crash(CrashReason::TippedOver, td);
            }
        } else {
            self.tipping_s = 0.0;
        }
    }

    /// After a soft first touchdown: Landed once disarmed on the deck for `landed_confirm_s`;
    /// BouncedOff when the quad rises off the deck or leaves its bounds first.
    fn confirm_landing(&mut self, plat: &PlatformPose) {
        let Some(td) = self.touchdown else {
            return;
        };
        if self.outcome.is_some() {
            return;
        }
        let lim = &self.scn.limits;
        match self.contact {
            Contact::Deck { .. } => {
                if self.armed {
                    self.disarmed_on_deck_s = None;
                } else {
                    let since = *self.disarmed_on_deck_s.get_or_insert(self.t_s);
                    if self.t_s - since >= lim.landed_confirm_s - 1e-9 {
                        self.outcome = Some(Outcome::Landed(td));
                    }
                }
            }
            Contact::Airborne => {
                self.disarmed_on_deck_s = None;
                let r = plat.ned_to_plat(&self.x.p_ned_m);
                let height = -r.z - self.model.gear_height_m;
                if height > lim.bounce_max_height_m || !self.geometry.over_deck(r.x, r.y) {
                    self.crash(CrashReason::BouncedOff, Some(td));
                }
            }
            Contact::Ground { .. } => self.crash(CrashReason::BouncedOff, Some(td)),
        }
    }

    /// Sets the pose and motion of a quad resting on the ground or the deck.
    fn hold_on_surface(&mut self, plat: &PlatformPose) {
        let hg = self.model.gear_height_m;
        match self.contact {
            Contact::Airborne => {}
            Contact::Ground { p_ne_m, yaw_rad } => {
                self.x.p_ned_m = Vector3::new(p_ne_m.x, p_ne_m.y, -hg);
                self.x.v_ned_mps = Vector3::zeros();
                self.a_ned_mps2 = Vector3::zeros();
                self.x.q_ned_frd =
                    UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad).into_inner();
                self.x.omega_frd_radps = Vector3::zeros();
            }
            Contact::Deck {
                r_plat_m,
                yaw_rel_rad,
            } => {
                let p = plat.plat_to_ned(&Vector3::new(r_plat_m.x, r_plat_m.y, -hg));
                self.x.p_ned_m = p;
                self.x.v_ned_mps = plat.point_velocity_ned(&p);
                self.a_ned_mps2 = plat.point_accel_ned(&p);
                self.x.q_ned_frd =
                    UnitQuaternion::from_euler_angles(0.0, 0.0, plat.heading_rad + yaw_rel_rad)
                        .into_inner();
                self.x.omega_frd_radps = Vector3::new(0.0, 0.0, plat.yaw_rate_radps);
            }
        }
    }

    fn crash(&mut self, reason: CrashReason, touchdown: Option<Touchdown>) {
        if self.outcome.is_none() {
            self.outcome = Some(Outcome::Crashed {
                reason,
                t_s: self.t_s,
                touchdown,
            });
        }
        self.armed = false;
    }

    fn touchdown(&self, plat: &PlatformPose, q: &UnitQuaternion<f64>) -> Touchdown {
        let p = self.x.p_ned_m;
        let v_rel = self.x.v_ned_mps - plat.point_velocity_ned(&p);
        let pp = plat.ned_to_plat(&p);
        let c = self.geometry.deck_centre_plat_m();
        Touchdown {
            t_s: self.t_s,
            p_err_plat_m: Vector2::new(pp.x - c.x, pp.y - c.y),
            v_rel_ned_mps: v_rel,
            v_rel_down_mps: v_rel.z,
            v_rel_horiz_mps: v_rel.xy().norm(),
            tilt_rad: tilt_of(q),
            since_first_tag_s: self.first_tag_visible_s.map(|t| self.t_s - t),
            since_maneuver_start_s: self.gv.start_time_s().map(|t| self.t_s - t),
        }
    }

    fn check_events(&mut self, prev: &RigidState, plat0: &PlatformPose, plat1: &PlatformPose) {
        let q = UnitQuaternion::new_normalize(self.x.q_ned_frd);
        let q_prev = UnitQuaternion::new_normalize(prev.q_ned_frd);
        let geo = self.geometry;

        // Vertical plate: a rotor-disc sample point crossing the plane x = 0 within the plate.
        let near = plat1.ned_to_plat(&self.x.p_ned_m).xy().norm() < PLATE_CHECK_RADIUS_M;
        if near {
            let mut hit = false;
            for b in &self.model.hull_frd_m {
                let a0 = plat0.ned_to_plat(&(prev.p_ned_m + q_prev * b));
                let a1 = plat1.ned_to_plat(&(self.x.p_ned_m + q * b));
                if (a0.x < 0.0) != (a1.x < 0.0) {
                    let u = a0.x / (a0.x - a1.x);
                    let c = a0 + (a1 - a0) * u;
                    if c.y.abs() <= geo.plate_width_m / 2.0
                        && c.z <= 0.0
                        && c.z >= -geo.plate_height_m
                    {
                        hit = true;
                        break;
                    }
                }
            }
            if hit {
                self.crash(CrashReason::VerticalPlate, None);
                // Stop against the plate: back to the previous platform-relative position,
                // moving with the platform.
                let r_prev = plat0.ned_to_plat(&prev.p_ned_m);
                self.x.p_ned_m = plat1.plat_to_ned(&r_prev);
                self.x.v_ned_mps = plat1.point_velocity_ned(&self.x.p_ned_m);
                self.x.omega_frd_radps = Vector3::zeros();
                return;
            }
        }

        // Feet against the deck and the ground.
        let mut deck_contact = false;
        let mut deck_from_side = false;
        let mut ground_contact = false;
        let mut all_over_deck = true;
        for f in &self.model.feet_frd_m {
            let w1 = self.x.p_ned_m + q * f;
            let r1 = plat1.ned_to_plat(&w1);
            let over = geo.over_deck(r1.x, r1.y);
            all_over_deck &= over;
            if over && r1.z > CONTACT_EPS_M {
                deck_contact = true;
                let r0 = plat0.ned_to_plat(&(prev.p_ned_m + q_prev * f));
                if r0.z > CONTACT_EPS_M && !geo.over_deck(r0.x, r0.y) {
                    deck_from_side = true;
                }
            } else if !over && w1.z > CONTACT_EPS_M {
                ground_contact = true;
            }
        }
        let yaw = yaw_of(&q);
        if deck_contact {
            let td = self.touchdown(plat1, &q);
            let lim = &self.scn.limits;
            if deck_from_side {
                self.crash(CrashReason::DeckSide, Some(td));
            } else if !all_over_deck {
                self.crash(CrashReason::OffDeck, Some(td));
            } else if td.tilt_rad > lim.touchdown_max_tilt_rad {
                self.crash(CrashReason::Tilt, Some(td));
            } else if td.v_rel_down_mps > lim.touchdown_max_down_speed_mps
                || td.v_rel_horiz_mps > lim.touchdown_max_horiz_speed_mps
            {
                self.crash(CrashReason::HardTouchdown, Some(td));
            } else if self.touchdown.is_none() {
                // Not landed yet: on the deck when disarmed, and still there a moment later.
                self.touchdown = Some(td);
            }
            let r = plat1.ned_to_plat(&self.x.p_ned_m);
            self.contact = Contact::Deck {
                r_plat_m: r.xy(),
                yaw_rel_rad: yaw - plat1.heading_rad,
            };
            self.ctrl.reset();
            self.hold_on_surface(plat1);
            return;
        }
        if ground_contact {
            if self.has_flown {
                self.crash(CrashReason::Ground, None);
            }
            self.contact = Contact::Ground {
                p_ne_m: self.x.p_ned_m.xy(),
                yaw_rad: yaw,
            };
            self.ctrl.reset();
            self.hold_on_surface(plat1);
            return;
        }

        if tilt_of(&q) > self.scn.limits.flight_max_tilt_rad {
            self.crash(CrashReason::Tilt, None);
        }
        let d = (self.x.p_ned_m - plat1.p_ned_m).xy().norm();
        if d > self.scn.limits.max_distance_from_platform_m
            || -self.x.p_ned_m.z > self.scn.limits.max_height_m
        {
            self.crash(CrashReason::OutOfBounds, None);
        }
    }
}
