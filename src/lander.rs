//! The flight core in one block: EKF + FSM + MPC planner + BLSC, wired as in the paper's Fig. 2.
//!
//! Pure: every input carries its time, and [`Lander::update`] is a function of those inputs and
//! the block's own state. The networked app and the in-process campaign both drive this same
//! block; only where the inputs come from differs.
//!
//! Per tick:
//! 1. fuse the new platform measurements (GPS, vision) into the EKF;
//! 2. run the FSM on the vehicle state, the estimate, the last detection and the planner health;
//! 3. Stand By: a vertical climb reference to the take-off height above the home point;
//!    Search / Landing: replan (paper: "every time a new estimate … is obtained") when a
//!    measurement was accepted, the mode changed or there is no plan, starting from the current
//!    plan's state at `now` when the vehicle tracks it (continuity), else from the measured state;
//! 4. sample the plan at `now` and run the BLSC, which gives the attitude + thrust setpoint;
//! 5. End: motors off; Failsafe: hand the vehicle back to the autopilot.

use crate::control::{
    Adapt, AttitudeSetpoint, Blsc, BlscInput, BlscOutput, ControlError, Reference,
};
use crate::estimation::{
    DeckHeight, EkfError, MeasurementSource, PlatformEkf, PlatformEstimate, PlatformMeasurement,
    UpdateOutcome,
};
use crate::fsm::{
    FlightState, Fsm, FsmError, FsmInput, PlatformSnapshot, Transition, VehicleSnapshot,
};
use crate::params::{ControllerVariant, LandingStrategy, Params};
use crate::planning::{
    DeckBox, KinematicState, PlanError, PlanInput, PlanMode, Planner, PlannerStatus,
};
use nalgebra::{UnitQuaternion, Vector3};

/// Below this horizontal distance to P the yaw setpoint is the platform heading, m.
const YAW_NEAR_M: f64 = 1.0;
/// Most measurements kept per tick for the log.
const OUTCOMES_CAPACITY: usize = 64;
/// A replan takes the guards' change of the reference only if it is at most this old, s (a few
/// ticks of the 50 Hz loop; older, the plan itself).
const GUARD_OFFSET_MAX_AGE_S: f64 = 0.1;

/// The vehicle state from the autopilot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleState {
    /// Time of the autopilot's measurement, s (its staleness is judged on it; the shell may
    /// propagate the position to the tick).
    pub t_s: f64,
    /// Position, NED, m.
    pub p_ned_m: Vector3<f64>,
    /// Velocity, NED, m/s.
    pub v_ned_mps: Vector3<f64>,
    /// Attitude, FRD → NED.
    pub q_ned_frd: UnitQuaternion<f64>,
}

/// Inputs of one tick.
#[derive(Debug, Clone, Copy)]
pub struct LanderInput<'a> {
    /// Newest vehicle state, if one has arrived.
    pub vehicle: Option<VehicleState>,
    /// Platform measurements received since the previous tick (any order).
    pub measurements: &'a [PlatformMeasurement],
    /// The autopilot's land detector reports the vehicle on a surface.
    pub autopilot_landed: bool,
    /// The camera frames processed since the previous tick (any order): which of them the view
    /// gate skipped because the tags could not be in view.
    pub frames: &'a [FrameView],
}

/// One processed camera frame, as the lost-detection test needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameView {
    /// Exposure time, autopilot clock, s.
    pub t_exposure_s: f64,
    /// The view gate skipped it: with the estimate's uncertainty, no tag can be in the image
    /// (the camera tilted away in a hard acceleration, say). Such a frame is no evidence that the
    /// estimate is wrong.
    pub out_of_view: bool,
}

/// Most camera frames taken per tick (30 Hz frames, 50 Hz ticks: one or two; the shells queue
/// no more than this).
pub const FRAMES_CAPACITY: usize = 64;

/// Longest frame interval a skipped frame excuses, s (three frames at 30 Hz: a camera that
/// stalls is not excused by the frame that ends the stall).
const OUT_OF_VIEW_MAX_INTERVAL_S: f64 = 0.1;

/// Time since the last detection during which the view gate put the tags out of the camera's
/// view: `Σ (t_k − t_{k−1})` over the skipped frames k after the detection, each interval capped
/// at [`OUT_OF_VIEW_MAX_INTERVAL_S`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct OutOfView {
    /// Exposure time of the newest frame taken in, s.
    last_frame_s: Option<f64>,
    /// The detection the sum counts from, s.
    since_s: Option<f64>,
    /// The sum, s.
    excused_s: f64,
}

impl OutOfView {
    /// A newer detection at `t_s` starts the sum again.
    fn detected(&mut self, t_s: f64) {
        if self.since_s.is_none_or(|s| t_s > s) {
            self.since_s = Some(t_s);
            self.excused_s = 0.0;
        }
    }

    /// Takes the frames of one tick, oldest first.
    fn frames(&mut self, frames: &[FrameView]) {
        for f in frames.iter().filter(|f| f.t_exposure_s.is_finite()) {
            let prev = self.last_frame_s.unwrap_or(f.t_exposure_s);
            if f.t_exposure_s < prev {
                continue;
            }
            self.last_frame_s = Some(f.t_exposure_s);
            let Some(since) = self.since_s else {
                continue;
            };
            if f.out_of_view && f.t_exposure_s > since {
                let from = prev.max(since);
                self.excused_s += (f.t_exposure_s - from).min(OUT_OF_VIEW_MAX_INTERVAL_S);
            }
        }
    }
}

/// What the shell must do this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LanderCommand {
    /// Nothing to send yet (no vehicle state).
    Idle,
    /// Stream this attitude + thrust setpoint.
    Setpoint(AttitudeSetpoint),
    /// End: thrust to zero, then disarm once landed.
    MotorsOff,
    /// Failsafe: leave OFFBOARD for the autopilot's hold or land.
    HandBack,
}

/// A replan and its outcome.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplanEvent {
    /// Mode asked for.
    pub mode: PlanMode,
    /// A new plan was accepted.
    pub accepted: bool,
    /// Target final state.
    pub target: KinematicState,
}

/// Output of one tick.
#[derive(Debug, Clone, Copy)]
pub struct LanderOutput {
    /// What to send.
    pub command: LanderCommand,
    /// FSM state after the tick.
    pub state: FlightState,
    /// The transition of this tick.
    pub transition: Option<Transition>,
    /// The reference tracked this tick.
    pub reference: Option<Reference>,
    /// Controller internals.
    pub control: Option<BlscOutput>,
    /// The replan of this tick.
    pub replan: Option<ReplanEvent>,
    /// Platform estimate at `now`.
    pub platform: Option<PlatformEstimate>,
}

/// Errors building the lander.
#[derive(Debug, thiserror::Error)]
pub enum LanderError {
    /// EKF setup.
    #[error(transparent)]
    Ekf(#[from] EkfError),
    /// Planner setup.
    #[error(transparent)]
    Plan(#[from] PlanError),
    /// Controller setup.
    #[error(transparent)]
    Control(#[from] ControlError),
    /// FSM setup.
    #[error(transparent)]
    Fsm(#[from] FsmError),
}

/// Height above the start point from which the vertical estimate adapts, m.
pub const ADAPT_MIN_HEIGHT_M: f64 = 0.3;

/// The flight core block.
pub struct Lander {
    params: Params,
    ekf: PlatformEkf,
    fsm: Fsm,
    planner: Planner,
    blsc: Blsc,
    home_ned_m: Option<Vector3<f64>>,
    home_yaw_rad: f64,
    standby_start_s: Option<f64>,
    vehicle: Option<VehicleState>,
    last_detection_s: Option<f64>,
    /// Since the last detection: the time the tags were out of the camera's view.
    out_of_view: OutOfView,
    plan_failing_since_s: Option<f64>,
    plan_mode: Option<PlanMode>,
    outcomes: Vec<(PlatformMeasurement, UpdateOutcome)>,
    first_detection_s: Option<f64>,
    /// Hover-then-descend: since when the station is held.
    hover_since_s: Option<f64>,
    /// Hover-then-descend: the station was held long enough; descending.
    descending: bool,
    /// The deck's height in the local frame, measured by the tag poses.
    deck: DeckHeight,
    /// Validity time of the newest platform measurement received (fused or gated out), s: the
    /// platform's data are stale when nothing arrives; gated-out data grow the estimate's
    /// uncertainty instead, which the divergence failsafe watches.
    last_received_s: Option<f64>,
    /// The deck's safe box (the descent below the guard height waits for it).
    deck_box: DeckBox,
    /// End: when it began, and the vehicle's platform-frame position then (x, y, m) and NED
    /// height (z, m), held while the controller sinks onto the deck (`fsm.end_track_s`).
    end_anchor: Option<EndAnchor>,
    /// Search and Landing: what the plate and deck guards changed of the plan's reference at the
    /// last tick (flown − planned), and its time, s: a replan starts from the reference flown.
    guard_offset: Option<(f64, Reference)>,
}

/// Where End began: the touchdown the controller holds while it sinks onto the deck.
#[derive(Debug, Clone, Copy, PartialEq)]
struct EndAnchor {
    t_s: f64,
    xy_plat_m: nalgebra::Vector2<f64>,
    z_ned_m: f64,
}

impl Lander {
    /// Builds every block from validated params, with the controller variant of the params.
    pub fn new(params: &Params) -> Result<Self, LanderError> {
        Self::with_variant(params, params.control.variant)
    }

    /// Builds with an explicit controller variant (baselines on the same params).
    pub fn with_variant(params: &Params, variant: ControllerVariant) -> Result<Self, LanderError> {
        Ok(Self {
            params: params.clone(),
            ekf: PlatformEkf::new(&params.ekf)?,
            fsm: Fsm::new(params)?,
            planner: Planner::new(&params.planner)?,
            blsc: Blsc::with_variant(params, variant)?,
            home_ned_m: None,
            home_yaw_rad: 0.0,
            standby_start_s: None,
            vehicle: None,
            last_detection_s: None,
            out_of_view: OutOfView::default(),
            plan_failing_since_s: None,
            plan_mode: None,
            outcomes: Vec::with_capacity(OUTCOMES_CAPACITY),
            first_detection_s: None,
            hover_since_s: None,
            descending: false,
            deck: DeckHeight::new(&params.platform),
            last_received_s: None,
            deck_box: DeckBox::new(params),
            end_anchor: None,
            guard_offset: None,
        })
    }

    /// Back to the initial state (Stand By, nothing known).
    pub fn reset(&mut self) {
        self.ekf.reset();
        self.deck.reset();
        self.last_received_s = None;
        self.fsm.reset();
        self.planner.reset();
        self.blsc.reset();
        self.home_ned_m = None;
        self.standby_start_s = None;
        self.vehicle = None;
        self.last_detection_s = None;
        self.out_of_view = OutOfView::default();
        self.plan_failing_since_s = None;
        self.plan_mode = None;
        self.outcomes.clear();
        self.first_detection_s = None;
        self.hover_since_s = None;
        self.descending = false;
        self.end_anchor = None;
        self.guard_offset = None;
    }

    /// The EKF (for status and logs).
    pub fn ekf(&self) -> &PlatformEkf {
        &self.ekf
    }

    /// The planner (for its trajectory and status).
    pub fn planner(&self) -> &Planner {
        &self.planner
    }

    /// The planner status.
    pub fn planner_status(&self) -> &PlannerStatus {
        self.planner.status()
    }

    /// The FSM.
    pub fn fsm(&self) -> &Fsm {
        &self.fsm
    }

    /// The controller.
    pub fn blsc(&self) -> &Blsc {
        &self.blsc
    }

    /// The deck-height filter (the tag-measured height of the deck in the local frame).
    pub fn deck(&self) -> &DeckHeight {
        &self.deck
    }

    /// The measurements of the last tick and what the EKF did with them.
    pub fn last_outcomes(&self) -> &[(PlatformMeasurement, UpdateOutcome)] {
        &self.outcomes
    }

    /// Exposure time of the first accepted vision measurement, s.
    pub fn first_detection_s(&self) -> Option<f64> {
        self.first_detection_s
    }

    /// Takes the autopilot's hover thrust (PX4's MPC_THR_HOVER) for the controller's b̂.
    pub fn set_hover_thrust(&mut self, hover_thrust_norm: f64) {
        self.blsc.set_hover_thrust(hover_thrust_norm);
    }

    /// The hover thrust the controller flies with now (b̂ and the vertical estimate), normalised.
    pub fn hover_thrust_est_norm(&self) -> f64 {
        self.blsc.hover_thrust_est_norm()
    }

    /// The home (take-off) point, once known.
    pub fn home_ned_m(&self) -> Option<Vector3<f64>> {
        self.home_ned_m
    }

    fn yaw_setpoint(&self, p_ned_m: &Vector3<f64>, platform: Option<&PlatformEstimate>) -> f64 {
        match platform {
            Some(e) => {
                let d = e.state.p_ne_m - p_ned_m.xy();
                if d.norm() > YAW_NEAR_M {
                    d.y.atan2(d.x)
                } else {
                    e.state.heading_rad
                }
            }
            None => self.home_yaw_rad,
        }
    }

    /// Before the flight (the shells' OFFBOARD handshake): fuses the ground vehicle's GPS fixes
    /// among `measurements` (oldest first) so that the platform estimate is ready at take-off
    /// (and the vision's view gate has a prior), and removes them; vision measurements stay
    /// queued for the flight's first [`Self::update`]. The outcomes are in
    /// [`Self::last_outcomes`] (up to 64 of them).
    pub fn observe_gps(&mut self, now_s: f64, measurements: &mut Vec<PlatformMeasurement>) {
        self.outcomes.clear();
        measurements.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        for m in measurements
            .iter()
            .filter(|m| m.source == MeasurementSource::Gps)
        {
            let out = self.ekf.update(now_s, m);
            if self.outcomes.len() < OUTCOMES_CAPACITY {
                self.outcomes.push((*m, out));
            }
        }
        measurements.retain(|m| m.source != MeasurementSource::Gps);
    }

    /// One tick at `now_s`.
    pub fn update(&mut self, now_s: f64, input: &LanderInput<'_>) -> LanderOutput {
        if let Some(v) = input.vehicle {
            if self.home_ned_m.is_none() {
                self.home_ned_m = Some(v.p_ned_m);
                // On the ground at the start (PX4's land detector says so): the deck stands
                // `platform.deck_height_m` above this ground, wherever PX4's origin is.
                if input.autopilot_landed {
                    self.deck.set_ground(v.p_ned_m.z);
                }
                let x_b = v.q_ned_frd * Vector3::x();
                self.home_yaw_rad = x_b.y.atan2(x_b.x);
            }
            self.vehicle = Some(v);
        }
        // 1. Fuse, oldest first (the EKF also handles late ones).
        self.outcomes.clear();
        let mut accepted_any = false;
        let mut order: [usize; OUTCOMES_CAPACITY] = [0; OUTCOMES_CAPACITY];
        let n = input.measurements.len().min(OUTCOMES_CAPACITY);
        for (i, o) in order.iter_mut().enumerate().take(n) {
            *o = i;
        }
        order[..n].sort_by(|a, b| {
            input.measurements[*a]
                .t_s
                .total_cmp(&input.measurements[*b].t_s)
        });
        for &i in &order[..n] {
            let m = &input.measurements[i];
            let out = self.ekf.update(now_s, m);
            if !matches!(out, UpdateOutcome::TooOld | UpdateOutcome::Ignored) {
                self.last_received_s = Some(self.last_received_s.map_or(m.t_s, |t| t.max(m.t_s)));
            }
            let ok = matches!(
                out,
                UpdateOutcome::Accepted { .. }
                    | UpdateOutcome::Manoeuvre { .. }
                    | UpdateOutcome::Initialized
                    | UpdateOutcome::Reinitialized { .. }
            );
            if ok {
                accepted_any = true;
                if let (MeasurementSource::Vision, Some(p_d_m)) = (m.source, m.p_d_m) {
                    self.deck.update(m.t_s, p_d_m, m.var_d_m2);
                }
                if m.source == MeasurementSource::Vision {
                    self.last_detection_s =
                        Some(self.last_detection_s.map_or(m.t_s, |t| t.max(m.t_s)));
                    self.first_detection_s.get_or_insert(m.t_s);
                }
            }
            self.outcomes.push((*m, out));
        }
        if let Some(t) = self.last_detection_s {
            self.out_of_view.detected(t);
        }
        let mut frames: [FrameView; FRAMES_CAPACITY] = [FrameView {
            t_exposure_s: 0.0,
            out_of_view: false,
        }; FRAMES_CAPACITY];
        let n_frames = input.frames.len().min(FRAMES_CAPACITY);
        frames[..n_frames].copy_from_slice(&input.frames[..n_frames]);
        frames[..n_frames].sort_by(|a, b| a.t_exposure_s.total_cmp(&b.t_exposure_s));
        self.out_of_view.frames(&frames[..n_frames]);
        let platform = self.ekf.estimate_at(now_s);
        if self.vehicle.is_none() {
            // Nothing to fly yet: the shell waits for the autopilot's first state.
            return LanderOutput {
                command: LanderCommand::Idle,
                state: self.fsm.state(),
                transition: None,
                reference: None,
                control: None,
                replan: None,
                platform,
            };
        }
        // 2. FSM.
        self.fsm.set_deck_height(self.deck.height_m());
        self.fsm.set_deck_sigma(self.deck.sigma_at(now_s));
        let fsm_in = FsmInput {
            vehicle: self.vehicle.map(|v| VehicleSnapshot {
                t_s: v.t_s,
                p_ned_m: v.p_ned_m,
                v_ned_mps: v.v_ned_mps,
                tilt_rad: (v.q_ned_frd * Vector3::z()).angle(&Vector3::z()),
            }),
            home_ned_m: self.home_ned_m.unwrap_or_else(Vector3::zeros),
            platform: platform.map(|e| PlatformSnapshot {
                state: e.state,
                t_last_measurement_s: self
                    .last_received_s
                    .map_or(self.ekf.status().t_last_s, |t| {
                        t.max(self.ekf.status().t_last_s)
                    }),
                sigma_pos_m: e.sigma_pos_max_m(),
                diverged: self.ekf.diverged_at(now_s),
            }),
            last_detection_s: self.last_detection_s,
            out_of_view_s: self.out_of_view.excused_s,
            autopilot_landed: input.autopilot_landed,
            plan_failing_since_s: self.plan_failing_since_s,
        };
        let fsm_out = self.fsm.update(now_s, &fsm_in);
        let mut out = LanderOutput {
            command: LanderCommand::Idle,
            state: fsm_out.state,
            transition: fsm_out.transition,
            reference: None,
            control: None,
            replan: None,
            platform,
        };
        let Some(v) = self.vehicle else {
            return out;
        };
        // Landing: the deck guard, and whether the descent to the deck is clear (once a tick).
        let guard = self.deck_guard();
        let deck_clear = match (fsm_out.state, platform.as_ref()) {
            (FlightState::Landing, Some(pf)) => Some(guard.clear(&v, &pf.state)),
            _ => None,
        };
        let reference = match fsm_out.state {
            FlightState::End => {
                match platform
                    .as_ref()
                    .and_then(|pf| self.end_track(now_s, &v, pf))
                {
                    Some(r) => Some(r),
                    None => {
                        out.command = LanderCommand::MotorsOff;
                        return out;
                    }
                }
            }
            FlightState::Failsafe => {
                out.command = LanderCommand::HandBack;
                return out;
            }
            FlightState::StandBy => Some(self.standby_reference(now_s)),
            FlightState::Search | FlightState::Landing => {
                let mode = match (fsm_out.state, platform.as_ref()) {
                    (FlightState::Landing, Some(pf)) => self.landing_mode(now_s, &v, pf),
                    (FlightState::Landing, None) => PlanMode::Landing,
                    _ => {
                        self.hover_since_s = None;
                        self.descending = false;
                        PlanMode::Search
                    }
                };
                if let Some(pf) = platform {
                    let need = accepted_any
                        || self.plan_mode != Some(mode)
                        || self.planner.trajectory().is_none();
                    if need {
                        out.replan = Some(self.replan(now_s, mode, &v, &pf));
                    }
                }
                let clearance_m = self.params.planner.plate_clearance_m;
                let brake_mps2 = self.params.planner.a_max_mps2;
                let lag_s = self.params.control.attitude_lag_s;
                let raw = self
                    .planner
                    .trajectory()
                    .and_then(|t| t.sample(now_s))
                    .map(|s| Reference {
                        p_ned_m: s.p_ned_m,
                        v_ned_mps: s.v_ned_mps,
                        a_ned_mps2: s.a_ned_mps2,
                    });
                let flown = raw.map(|r| match (fsm_out.state, platform.as_ref()) {
                    (FlightState::Landing, Some(pf)) => {
                        let r =
                            plate_guard(r, &v.p_ned_m, &pf.state, clearance_m, brake_mps2, lag_s);
                        if deck_clear == Some(true) {
                            r
                        } else {
                            guard.hold(r, &v, &pf.state)
                        }
                    }
                    _ => r,
                });
                self.guard_offset = raw.zip(flown).map(|(r, f)| {
                    (
                        now_s,
                        Reference {
                            p_ned_m: f.p_ned_m - r.p_ned_m,
                            v_ned_mps: f.v_ned_mps - r.v_ned_mps,
                            a_ned_mps2: f.a_ned_mps2 - r.a_ned_mps2,
                        },
                    )
                });
                flown.or_else(|| Some(Self::hold(&v)))
            }
        };
        let Some(reference) = reference else {
            return out;
        };
        if !matches!(fsm_out.state, FlightState::Search | FlightState::Landing) {
            self.guard_offset = None;
        }
        // Clear of the start point (the same height as the vertical estimate's): turning to face
        // the platform while the feet are on the ground asks the autopilot for a yaw the ground
        // holds back; real PX4 then winds its yaw rate integrator up and its allocator trades
        // collective thrust for that yaw (two motors at full, two near idle: the take-off
        // stalls). Until then the heading at the start is held.
        let clear = self
            .home_ned_m
            .is_some_and(|h| h.z - v.p_ned_m.z > ADAPT_MIN_HEIGHT_M);
        let yaw = if fsm_out.state == FlightState::StandBy && !clear {
            self.home_yaw_rad
        } else {
            self.yaw_setpoint(&v.p_ned_m, platform.as_ref())
        };
        let max_tilt_rad = match (fsm_out.state, platform.as_ref()) {
            // Only where the feet may meet the deck: a guarded vehicle is held above it and
            // needs its full tilt against the wind.
            (FlightState::Landing, Some(pf)) if deck_clear == Some(true) => {
                self.touchdown_tilt_limit(now_s, &v, pf)
            }
            (FlightState::End, Some(pf)) => Some(
                self.touchdown_tilt_limit(now_s, &v, pf)
                    .unwrap_or(self.params.control.touchdown_max_tilt_rad),
            ),
            _ => None,
        };
        // The vertical estimate adapts both ways in free flight, clear of the start point; below
        // that, in Stand By, only towards more thrust (a vehicle that cannot lift off). On the
        // deck, at End and in a failsafe it is frozen.
        let adapt = match fsm_out.state {
            FlightState::StandBy | FlightState::Search | FlightState::Landing if clear => {
                Adapt::Full
            }
            FlightState::StandBy => Adapt::MoreThrustOnly,
            _ => Adapt::Off,
        };
        let control = self.blsc.update(
            now_s,
            &BlscInput {
                p_ned_m: v.p_ned_m,
                v_ned_mps: v.v_ned_mps,
                reference,
                platform: platform.map(|e| e.state),
                yaw_sp_rad: yaw,
                max_tilt_rad,
                adapt,
                q_ned_frd: Some(v.q_ned_frd),
                lead_weight: self.lead_weight(fsm_out.state, &v, platform.as_ref()),
                height_above_deck_m: Some(-v.p_ned_m.z - self.deck.height_m()),
            },
        );
        out.command = LanderCommand::Setpoint(control.setpoint);
        out.reference = Some(reference);
        out.control = Some(control);
        out
    }

    /// The plan mode in Landing: the paper's direct landing, or the hover-then-descend
    /// baseline (Hover until the vehicle has stayed within `planner.hover_settle_radius_m` of the
    /// station for `planner.hover_settle_s`, then Descend).
    fn landing_mode(&mut self, now_s: f64, v: &VehicleState, pf: &PlatformEstimate) -> PlanMode {
        let p = &self.params.planner;
        if p.strategy == LandingStrategy::Direct {
            return PlanMode::Landing;
        }
        if self.descending {
            return PlanMode::Descend;
        }
        let station = crate::planning::hover_target(p, &pf.state, self.deck.height_m(), 0.0);
        if (station.p_ned_m - v.p_ned_m).norm() <= p.hover_settle_radius_m {
            let since = *self.hover_since_s.get_or_insert(now_s);
            if now_s - since >= p.hover_settle_s {
                self.descending = true;
                return PlanMode::Descend;
            }
        } else {
            self.hover_since_s = None;
        }
        PlanMode::Hover
    }

    /// The deck guard of the current deck height.
    fn deck_guard(&self) -> DeckGuard {
        let pl = &self.params.planner;
        DeckGuard {
            deck_box: self.deck_box,
            deck_height_m: self.deck.height_m(),
            guard_height_m: pl.deck_guard_height_m,
            slope: pl.deck_guard_slope,
            max_height_m: pl.search_height_above_deck_m.max(pl.deck_guard_height_m),
            max_rel_speed_mps: pl.deck_guard_rel_speed_mps,
        }
    }

    /// The touchdown tilt limit when the vehicle is in the touchdown zone: centre of mass less
    /// than `control.touchdown_zone_height_m` (h_z) above the deck and within
    /// `control.touchdown_zone_radius_m` (horizontally) of the touchdown point. At height h it is
    /// θ_td + (θ_max − θ_td) clamp((h − h_f) / (h_z − h_f), 0, 1), h_f =
    /// `control.touchdown_full_limit_height_m`: the vehicle still leans into the wind at the top
    /// of the zone and is level enough by the time its feet can reach the deck.
    /// Weight of the controller's attitude-lag prediction: 1 in Landing and End within
    /// `control.attitude_lag_full_within_m` of the touchdown point (horizontally), falling
    /// linearly to 0 at `control.attitude_lag_off_beyond_m`; 0 elsewhere. By the deck the loop
    /// runs at its fastest (K / Φ at its cap) and the autopilot's tilt lag matters; away from
    /// it the prediction would carry the wind model's error (against PX4 SIH, which has no
    /// blower where the table has 4 m/s, it turned the Search follow into a 1 Hz surge: p95
    /// 2.5 m from the standoff against 0.5 m without it).
    fn lead_weight(
        &self,
        state: FlightState,
        v: &VehicleState,
        pf: Option<&PlatformEstimate>,
    ) -> f64 {
        let (FlightState::Landing | FlightState::End, Some(pf)) = (state, pf) else {
            return 0.0;
        };
        let c = &self.params.control;
        let d_m = self.touchdown_distance_m(v, pf);
        let span_m = c.attitude_lag_off_beyond_m - c.attitude_lag_full_within_m;
        if span_m <= 0.0 {
            return f64::from(u8::from(d_m <= c.attitude_lag_full_within_m));
        }
        (1.0 - (d_m - c.attitude_lag_full_within_m) / span_m).clamp(0.0, 1.0)
    }

    /// Horizontal distance of the vehicle from the touchdown point, m.
    fn touchdown_distance_m(&self, v: &VehicleState, pf: &PlatformEstimate) -> f64 {
        let touchdown = crate::planning::landing_target(
            &self.params.planner,
            &pf.state,
            self.deck.height_m(),
            0.0,
        );
        (touchdown.p_ned_m.xy() - v.p_ned_m.xy()).norm()
    }

    /// The touchdown zone's tilt limit at `now_s`, on the height above the deck as low as the
    /// deck height's uncertainty allows (`control.touchdown_zone_margin_sigma` of its sigma).
    fn touchdown_tilt_limit(
        &self,
        now_s: f64,
        v: &VehicleState,
        pf: &PlatformEstimate,
    ) -> Option<f64> {
        let height_m = -v.p_ned_m.z - self.deck.height_m();
        let d_m = self.touchdown_distance_m(v, pf);
        touchdown_zone_tilt_limit(
            &self.params.control,
            self.params.vehicle.max_tilt_rad,
            height_m,
            self.deck.sigma_at(now_s),
            d_m,
        )
    }

    /// End, while `fsm.end_track_s` has not run out: the reference that holds the vehicle's
    /// platform-frame position of the End transition r = (x, y), moving with the platform
    /// (v = v_P + ω × r), and sinks from the height of that moment at `fsm.end_track_sink_mps`.
    /// `None` once the time is up (then the motors are cut).
    fn end_track(
        &mut self,
        now_s: f64,
        v: &VehicleState,
        pf: &PlatformEstimate,
    ) -> Option<Reference> {
        let f = &self.params.fsm;
        let a = *self.end_anchor.get_or_insert(EndAnchor {
            t_s: now_s,
            xy_plat_m: DeckBox::platform_xy_m(&pf.state, &v.p_ned_m),
            z_ned_m: v.p_ned_m.z,
        });
        let dt_s = now_s - a.t_s;
        if dt_s >= f.end_track_s {
            return None;
        }
        let r_ne = DeckBox::platform_xy_to_ne_m(&pf.state, &a.xy_plat_m);
        let p_ne = pf.state.p_ne_m + r_ne;
        let w = pf.state.yaw_rate_radps;
        let v_ne = pf.state.v_ne_mps() + nalgebra::Vector2::new(-w * r_ne.y, w * r_ne.x);
        Some(Reference {
            p_ned_m: Vector3::new(p_ne.x, p_ne.y, a.z_ned_m + f.end_track_sink_mps * dt_s),
            v_ned_mps: Vector3::new(v_ne.x, v_ne.y, f.end_track_sink_mps),
            a_ned_mps2: Vector3::zeros(),
        })
    }

    fn hold(v: &VehicleState) -> Reference {
        Reference {
            p_ned_m: v.p_ned_m,
            v_ned_mps: Vector3::zeros(),
            a_ned_mps2: Vector3::zeros(),
        }
    }

    /// Stand By: climb straight up from home at the take-off speed to the take-off height.
    fn standby_reference(&mut self, now_s: f64) -> Reference {
        let home = self.home_ned_m.unwrap_or_else(Vector3::zeros);
        let t0 = *self.standby_start_s.get_or_insert(now_s);
        let f = &self.params.fsm;
        let climbed = f.takeoff_climb_speed_mps * (now_s - t0);
        let climbing = climbed < f.takeoff_height_m;
        let h = climbed.min(f.takeoff_height_m);
        Reference {
            p_ned_m: home - Vector3::new(0.0, 0.0, h),
            v_ned_mps: if climbing {
                Vector3::new(0.0, 0.0, -f.takeoff_climb_speed_mps)
            } else {
                Vector3::zeros()
            },
            a_ned_mps2: Vector3::zeros(),
        }
    }

    fn replan(
        &mut self,
        now_s: f64,
        mode: PlanMode,
        v: &VehicleState,
        pf: &PlatformEstimate,
    ) -> ReplanEvent {
        // x0: the reference flown when the vehicle tracks it (continuous reference), else the
        // measured state with zero acceleration. The reference flown is the plan's with the
        // plate and deck guards' change of the last tick: the plan of a guarded descent is
        // already at the deck while the vehicle is held above it, and a plan begun there (a
        // Search after the tags were lost by the deck) would take it down to the deck wherever
        // it is.
        let (pos_m, vel_mps) = (
            self.params.planner.replan_continuity_pos_m,
            self.params.planner.replan_continuity_vel_mps,
        );
        let offset = self
            .guard_offset
            .filter(|(t_s, _)| (0.0..=GUARD_OFFSET_MAX_AGE_S).contains(&(now_s - t_s)))
            .map(|(_, d)| d);
        let from_plan = self
            .planner
            .trajectory()
            .and_then(|t| t.sample(now_s))
            .map(|mut s| {
                if let Some(d) = offset {
                    s.p_ned_m += d.p_ned_m;
                    s.v_ned_mps += d.v_ned_mps;
                    s.a_ned_mps2 += d.a_ned_mps2;
                }
                s
            })
            .filter(|s| {
                (s.p_ned_m - v.p_ned_m).norm() < pos_m
                    && (s.v_ned_mps - v.v_ned_mps).norm() < vel_mps
            });
        let x0 = match from_plan {
            Some(s) => KinematicState {
                p_ned_m: s.p_ned_m,
                v_ned_mps: s.v_ned_mps,
                a_ned_mps2: s.a_ned_mps2,
            },
            None => KinematicState {
                p_ned_m: v.p_ned_m,
                v_ned_mps: v.v_ned_mps,
                a_ned_mps2: Vector3::zeros(),
            },
        };
        let res = self.planner.update(
            now_s,
            &PlanInput {
                mode,
                uav: x0,
                platform: pf.state,
                deck_height_m: self.deck.height_m(),
                deck_height_sigma_m: self.deck.sigma_at(now_s),
            },
        );
        let accepted = res.replanned;
        let target = res.target;
        if accepted {
            self.plan_failing_since_s = None;
            self.plan_mode = Some(mode);
        } else {
            self.plan_failing_since_s.get_or_insert(now_s);
        }
        ReplanEvent {
            mode,
            accepted,
            target,
        }
    }
}

/// Landing: keeps the reference `clearance_m` behind the vertical plate while the vehicle is
/// behind it. With P the plate's base point, h the heading unit and v_P the platform velocity,
/// the reference's x = h · (p_ref − P) is clamped to −clearance and its forward velocity
/// relative to the platform, u = h · (v_ref − v_P), to u_cap = a_b (√(τ² + 2 g / a_b) − τ) with
/// g = −clearance − x the gap left, a_b = `brake_mps2` and τ = `lag_s` (the speed from which
/// u τ + u² / (2 a_b) = g: a stop at the line at that deceleration, begun after the autopilot's
/// tilt lag; τ = 0 gives √(2 a_b g)); where u is capped the
/// forward acceleration h · a_ref is cut to at most zero. A plan that cannot stop at the
/// touchdown point (started too fast after a lag in the wind: a jerk-limited overshoot) would
/// otherwise lead the vehicle into the plate. A vehicle ahead of the plate (x ≥ 0) is left
/// alone: its way back is around the plate, not through it.
pub fn plate_guard(
    r: Reference,
    vehicle_p_ned_m: &Vector3<f64>,
    platform: &crate::estimation::PlatformState,
    clearance_m: f64,
    brake_mps2: f64,
    lag_s: f64,
) -> Reference {
    let h2 = platform.heading_unit();
    let h = Vector3::new(h2.x, h2.y, 0.0);
    let p_plate = Vector3::new(platform.p_ne_m.x, platform.p_ne_m.y, 0.0);
    let x_of = |p: &Vector3<f64>| h.dot(&(p - p_plate));
    if x_of(vehicle_p_ned_m) >= 0.0 {
        return r;
    }
    let excess_m = (x_of(&r.p_ned_m) + clearance_m).max(0.0);
    let gap_m = (-clearance_m - x_of(&r.p_ned_m)).max(0.0);
    let v_p = platform.v_ne_mps();
    let u = h.dot(&(r.v_ned_mps - Vector3::new(v_p.x, v_p.y, 0.0)));
    let a_b = brake_mps2.max(0.0);
    let tau = lag_s.max(0.0);
    let u_cap = if a_b > 0.0 {
        a_b * ((tau * tau + 2.0 * gap_m / a_b).sqrt() - tau)
    } else {
        0.0
    };
    if excess_m <= 0.0 && u <= u_cap {
        return r;
    }
    let a_fwd = h.dot(&r.a_ned_mps2);
    Reference {
        p_ned_m: r.p_ned_m - h * excess_m,
        v_ned_mps: r.v_ned_mps - h * (u - u_cap).max(0.0),
        a_ned_mps2: r.a_ned_mps2 - h * a_fwd.max(0.0),
    }
}

/// Landing: the descent to the deck waits for the deck's safe box. While the vehicle is outside
/// [`DeckBox`] or moves faster than `max_rel_speed_mps` horizontally relative to the platform, the
/// reference is kept at least h_g = min(`guard_height_m` + `slope` · d, `max_height_m`) (centre
/// of mass) above the deck, d the vehicle's horizontal distance from the box (a glide slope down
/// to the box's edge, capped at the Search height):
/// with z_g = −(deck height + h_g), p_ref,z = min(p_ref,z, z_g), and where so clamped v_ref,z and
/// a_ref,z are cut to at most zero (no downward motion). The minimum-time plan ends at the
/// touchdown point just above the deck and knows nothing of the deck's edges; a vehicle lagging
/// it in a gust, or pushed back off the touchdown point, would otherwise meet the deck with a
/// foot beyond the rear edge or come in from the side below the deck's level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeckGuard {
    /// The deck's safe box.
    pub deck_box: DeckBox,
    /// Deck height above the local origin (NED z of the deck = −this), m.
    pub deck_height_m: f64,
    /// Lowest reference height above the deck while guarded, at the box's edge, m.
    pub guard_height_m: f64,
    /// Height added per metre of horizontal distance from the box, m/m.
    pub slope: f64,
    /// Cap of the guard height, m (the Search height: the guard never lifts the vehicle above
    /// its approach).
    pub max_height_m: f64,
    /// Relative horizontal speed above which the vehicle is guarded, m/s.
    pub max_rel_speed_mps: f64,
}

impl DeckGuard {
    /// Whether the descent below the guard height is allowed for this vehicle state.
    pub fn clear(
        &self,
        vehicle: &VehicleState,
        platform: &crate::estimation::PlatformState,
    ) -> bool {
        let rel_mps = (vehicle.v_ned_mps.xy() - platform.v_ne_mps()).norm();
        self.deck_box.contains(platform, &vehicle.p_ned_m) && rel_mps <= self.max_rel_speed_mps
    }

    /// The guarded reference.
    pub fn apply(
        &self,
        r: Reference,
        vehicle: &VehicleState,
        platform: &crate::estimation::PlatformState,
    ) -> Reference {
        if self.clear(vehicle, platform) {
            r
        } else {
            self.hold(r, vehicle, platform)
        }
    }

    /// The reference held on the glide slope (the guard engaged, whether or not it is clear).
    pub fn hold(
        &self,
        r: Reference,
        vehicle: &VehicleState,
        platform: &crate::estimation::PlatformState,
    ) -> Reference {
        let d_m = self.deck_box.distance_m(platform, &vehicle.p_ned_m);
        let h_g = (self.guard_height_m + self.slope * d_m).min(self.max_height_m);
        let floor_z = -(self.deck_height_m + h_g);
        if r.p_ned_m.z <= floor_z {
            return r;
        }
        let mut g = r;
        g.p_ned_m.z = floor_z;
        g.v_ned_mps.z = g.v_ned_mps.z.min(0.0);
        g.a_ned_mps2.z = g.a_ned_mps2.z.min(0.0);
        g
    }
}

/// The touchdown zone's tilt limit at `height_m` of the centre of mass above the deck (the
/// estimate, whose deck height has standard deviation `deck_sigma_m`) and `d_m` horizontally
/// from the touchdown point (see `Lander::touchdown_tilt_limit`); `None` outside. The zone's
/// heights are tested on h − k σ, k = `control.touchdown_zone_margin_sigma`: as low as the
/// frame may be.
fn touchdown_zone_tilt_limit(
    c: &crate::params::ControlParams,
    max_tilt_rad: f64,
    height_m: f64,
    deck_sigma_m: f64,
    d_m: f64,
) -> Option<f64> {
    let height_m = height_m - c.touchdown_zone_margin_sigma * deck_sigma_m.max(0.0);
    let span_m = c.touchdown_zone_height_m - c.touchdown_full_limit_height_m;
    let frac = if span_m > 0.0 {
        ((height_m - c.touchdown_full_limit_height_m) / span_m).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let limit_rad =
        c.touchdown_max_tilt_rad + (max_tilt_rad - c.touchdown_max_tilt_rad).max(0.0) * frac;
    (height_m < c.touchdown_zone_height_m && d_m < c.touchdown_zone_radius_m).then_some(limit_rad)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(t_exposure_s: f64, out_of_view: bool) -> FrameView {
        FrameView {
            t_exposure_s,
            out_of_view,
        }
    }

    #[test]
    fn given_a_detection_when_frames_are_skipped_as_out_of_view_then_their_intervals_are_excused() {
        // Given a detection at 1.0 s
        let mut v = OutOfView::default();
        v.frames(&[frame(0.9, false)]);
        v.detected(1.0);
        // When two skipped frames and a searched one follow
        v.frames(&[frame(1.0, false), frame(1.04, true), frame(1.08, true)]);
        v.frames(&[frame(1.12, false)]);
        // Then the two skipped frames' intervals are excused, the searched one's is not
        assert!((v.excused_s - 0.08).abs() < 1e-12, "{}", v.excused_s);
        // When a skipped frame ends a 0.5 s gap (a stalled camera): only 0.1 s of it is excused
        v.frames(&[frame(1.62, true)]);
        assert!((v.excused_s - 0.18).abs() < 1e-12, "{}", v.excused_s);
        // A frame older than the newest, or without a time, is ignored
        v.frames(&[frame(1.5, true), frame(f64::NAN, true)]);
        assert!((v.excused_s - 0.18).abs() < 1e-12);
        // A newer detection starts again; an older one does not
        v.detected(1.6);
        assert_eq!(v.excused_s, 0.0);
        v.frames(&[frame(1.66, true)]);
        v.detected(1.2);
        assert!((v.excused_s - 0.04).abs() < 1e-12, "{}", v.excused_s);
    }

    #[test]
    fn given_no_detection_yet_then_no_frame_is_excused() {
        let mut v = OutOfView::default();
        v.frames(&[frame(0.1, true), frame(0.2, true)]);
        assert_eq!(v.excused_s, 0.0);
    }
    use crate::estimation::PlatformState;
    use crate::params::GRAVITY_MPS2;
    use nalgebra::{Matrix2, Vector2};

    #[test]
    fn given_a_reference_past_the_clearance_when_guarded_then_it_stops_behind_the_plate() {
        // Given a platform at (10, 0) driving east at 5 m/s, and a reference 5 cm behind the
        // plate moving 1 m/s faster than it and still accelerating forward
        let pf = PlatformState {
            p_ne_m: Vector2::new(10.0, 0.0),
            speed_mps: 5.0,
            heading_rad: std::f64::consts::FRAC_PI_2,
            yaw_rate_radps: 0.0,
        };
        let r = Reference {
            p_ned_m: Vector3::new(10.02, -0.05, -0.5),
            v_ned_mps: Vector3::new(0.1, 6.0, 0.2),
            a_ned_mps2: Vector3::new(0.0, 2.0, 0.0),
        };
        let behind = Vector3::new(10.0, -0.6, -0.5);
        // When guarded with a 0.22 m clearance, the vehicle behind the plate
        let g = plate_guard(r, &behind, &pf, 0.22, 4.0, 0.0);
        // Then 0.22 m behind, at the platform's speed forward, no forward acceleration, the
        // other components kept
        assert!((g.p_ned_m - Vector3::new(10.02, -0.22, -0.5)).norm() < 1e-12);
        assert!((g.v_ned_mps - Vector3::new(0.1, 5.0, 0.2)).norm() < 1e-12);
        assert!((g.a_ned_mps2 - Vector3::zeros()).norm() < 1e-12);
        // 0.5 m behind the line at 3 m/s relative: slowed to sqrt(2 x 4 x 0.5) = 2 m/s, no
        // forward acceleration, the position kept
        let fast = Reference {
            p_ned_m: Vector3::new(10.0, -0.72, -0.5),
            v_ned_mps: Vector3::new(0.0, 8.0, 0.0),
            ..r
        };
        let g = plate_guard(fast, &behind, &pf, 0.22, 4.0, 0.0);
        assert!((g.v_ned_mps.y - 7.0).abs() < 1e-9, "{}", g.v_ned_mps.y);
        assert_eq!(g.p_ned_m, fast.p_ned_m);
        assert_eq!(g.a_ned_mps2.y, 0.0);
        // Slow enough behind the line, or a vehicle ahead of the plate: unchanged
        let back = Reference {
            p_ned_m: Vector3::new(10.0, -0.72, -0.5),
            v_ned_mps: Vector3::new(0.0, 6.5, 0.0),
            ..r
        };
        assert_eq!(plate_guard(back, &behind, &pf, 0.22, 4.0, 0.0), back);
        assert_eq!(
            plate_guard(r, &Vector3::new(10.0, 0.5, -0.5), &pf, 0.22, 4.0, 0.0),
            r
        );
        // With the autopilot's 0.15 s tilt lag, 0.5 m behind the line: the stop begins 0.15 s
        // late, u = 4 (sqrt(0.15^2 + 2 x 0.5 / 4) - 0.15) = 1.488 m/s, and u 0.15 + u^2 / 8 is
        // the gap
        let g = plate_guard(fast, &behind, &pf, 0.22, 4.0, 0.15);
        let u = g.v_ned_mps.y - 5.0;
        assert!((u - 1.4881).abs() < 1e-3, "{u}");
        assert!((u * 0.15 + u * u / 8.0 - 0.5).abs() < 1e-9);
    }

    #[test]
    fn given_a_ramp_when_descending_through_the_zone_then_the_limit_falls_to_the_touchdown_tilt() {
        // Given the truck's zone: 0.2 m high, full limit 18 deg below 0.13 m, vehicle 45 deg
        let mut p = Params::defaults().unwrap();
        let c = &mut p.control;
        c.touchdown_zone_height_m = 0.2;
        c.touchdown_full_limit_height_m = 0.13;
        c.touchdown_max_tilt_rad = 18f64.to_radians();
        let max = 45f64.to_radians();
        let deg = |h: f64, d: f64| {
            touchdown_zone_tilt_limit(&p.control, max, h, 0.0, d).map(f64::to_degrees)
        };
        // Then: no limit above the zone or outside its radius, the vehicle's at its top, halfway
        // in the middle of the ramp, the touchdown tilt below the ramp
        assert_eq!(deg(0.25, 0.0), None);
        assert_eq!(deg(0.1, 0.5), None);
        assert!((deg(0.2 - 1e-9, 0.0).unwrap() - 45.0).abs() < 1e-4);
        assert!((deg(0.165, 0.1).unwrap() - 31.5).abs() < 1e-9);
        assert!((deg(0.1, 0.1).unwrap() - 18.0).abs() < 1e-9);
        // And the default (full limit up to the zone's top): a step to the touchdown tilt
        let d = Params::defaults().unwrap();
        let step = touchdown_zone_tilt_limit(&d.control, d.vehicle.max_tilt_rad, 0.19, 0.0, 0.0);
        assert_eq!(step, Some(d.control.touchdown_max_tilt_rad));
    }

    #[test]
    fn given_a_drifted_deck_height_when_the_estimate_is_above_the_zone_then_the_limit_holds() {
        // Given the default zone (18 deg below 0.2 m, 2 sigma of the deck height's margin) and a
        // frame whose estimate puts it 0.22 m above the deck, on the touchdown point
        let d = Params::defaults().unwrap();
        let limit = |sigma_m: f64| {
            touchdown_zone_tilt_limit(&d.control, d.vehicle.max_tilt_rad, 0.22, sigma_m, 0.0)
        };
        // When the deck height is known to 5 mm (tags in view): above the zone, no limit
        assert_eq!(limit(0.005), None);
        // When it drifted to 5 cm (half a second without tags at 0.1 m/sqrt(s)): the frame may
        // be 0.12 m up: the touchdown tilt holds
        assert_eq!(limit(0.05), Some(d.control.touchdown_max_tilt_rad));
    }

    /// Point-mass "autopilot": applies the setpoint's specific force exactly.
    /// One Euler step of a point mass under the setpoint's thrust, gravity and `drag_mps2`.
    fn step(
        p: &mut Vector3<f64>,
        v: &mut Vector3<f64>,
        sp: &AttitudeSetpoint,
        b: f64,
        dt: f64,
        drag_mps2: Vector3<f64>,
    ) {
        let f = sp.q_ned_frd * Vector3::new(0.0, 0.0, -sp.thrust_norm * b);
        let mut a = f + Vector3::new(0.0, 0.0, GRAVITY_MPS2) + drag_mps2;
        if p.z >= 0.0 && a.z > 0.0 {
            a.z = 0.0;
            v.z = v.z.min(0.0);
        }
        *v += a * dt;
        *p += *v * dt;
        if p.z > 0.0 {
            p.z = 0.0;
        }
    }

    /// What a closed-loop point-mass mission against a static platform went through.
    struct Mission {
        lander: Lander,
        platform: PlatformState,
        p: Vector3<f64>,
        t: f64,
        states: Vec<FlightState>,
        modes: Vec<PlanMode>,
        /// Time and position of the End transition.
        end: Option<(f64, Vector3<f64>)>,
    }

    /// A measurement of a platform at (4, 1) m heading north, 0.3 m and 0.1 rad 1 sigma.
    fn fix_4_1(t_s: f64, source: MeasurementSource) -> PlatformMeasurement {
        PlatformMeasurement {
            t_s,
            source,
            p_ne_m: Vector2::new(4.0, 1.0),
            heading_rad: Some(0.0),
            cov_p_m2: Matrix2::identity() * 0.09,
            var_heading_rad2: 0.01,
            p_d_m: None,
            var_d_m2: 0.0,
            v_ne_mps: None,
            var_v_m2ps2: 0.0,
        }
    }

    #[test]
    fn given_fixes_before_the_flight_when_observed_then_gps_is_fused_and_vision_waits() {
        // Given a GPS fix and a vision measurement queued during the handshake
        let params = Params::from_toml_str(Params::default_file_text(), "default.toml").unwrap();
        let mut lander = Lander::new(&params).unwrap();
        let mut pending = vec![
            fix_4_1(0.6, MeasurementSource::Vision),
            fix_4_1(0.5, MeasurementSource::Gps),
        ];
        // When the lander observes them before the flight
        lander.observe_gps(0.7, &mut pending);
        // Then the estimate exists (from the GPS), the vision measurement is still queued, and
        // no detection is counted yet
        assert!(lander.ekf().estimate_at(0.7).is_some());
        assert_eq!(pending.len(), 1);
        assert_eq!(pending[0].source, MeasurementSource::Vision);
        assert_eq!(lander.first_detection_s(), None);
        assert_eq!(lander.last_outcomes().len(), 1);
        assert!(matches!(
            lander.last_outcomes()[0].1,
            UpdateOutcome::Initialized
        ));
    }

    /// Flies `params` on a point mass with GPS-like (2 Hz) and vision-like (30 Hz, within
    /// 3.5 m behind the plate) measurements of a static platform, in the drag of the app's own
    /// wind model, its thrust tilted with an attitude lag, until the motors stop or 40 s;
    /// records the FSM states and the accepted plan modes.
    fn fly_static_mission(params: &Params) -> Mission {
        let mut modes: Vec<PlanMode> = vec![];
        let mut lander = Lander::new(params).unwrap();
        let b = lander.blsc().mapper().b_hat_mps2();
        let platform = PlatformState {
            p_ne_m: Vector2::new(4.0, 1.0),
            speed_mps: 0.0,
            heading_rad: 0.0,
            yaw_rate_radps: 0.0,
        };
        let (mut p, mut v) = (Vector3::new(-1.0, 1.0, 0.0), Vector3::zeros());
        // The "autopilot" tilts the thrust with PX4's first-order lag (MC_ROLL_P 6.5): the
        // point mass flies the lagged specific force, and its attitude is the measured one.
        let mut q = UnitQuaternion::identity();
        let mut f_lag: Option<Vector3<f64>> = None;
        let tau_att_s = 1.0 / 6.5;
        let dt = 0.01;
        let mut t: f64 = 0.0;
        let mut states = vec![FlightState::StandBy];
        let mut end = None;
        while t < 40.0 {
            let mut meas = vec![];
            if (t / 0.5).fract() < dt / 0.5 {
                meas.push(PlatformMeasurement {
                    t_s: t,
                    source: MeasurementSource::Gps,
                    p_ne_m: platform.p_ne_m,
                    heading_rad: Some(0.0),
                    cov_p_m2: Matrix2::identity() * 0.09,
                    var_heading_rad2: 0.01,
                    p_d_m: None,
                    var_d_m2: 0.0,
                    v_ne_mps: None,
                    var_v_m2ps2: 0.0,
                });
            }
            // Vision within 3.5 m behind the plate.
            let rel = platform.p_ne_m - p.xy();
            if rel.x > 0.0 && rel.norm() < 3.5 && (t / 0.033).fract() < dt / 0.033 {
                meas.push(PlatformMeasurement {
                    t_s: t,
                    source: MeasurementSource::Vision,
                    p_ne_m: platform.p_ne_m,
                    heading_rad: Some(0.0),
                    cov_p_m2: Matrix2::identity() * 1e-4,
                    var_heading_rad2: 1e-4,
                    p_d_m: None,
                    var_d_m2: 0.0,
                    v_ne_mps: None,
                    var_v_m2ps2: 0.0,
                });
            }
            let out = lander.update(
                t,
                &LanderInput {
                    vehicle: Some(VehicleState {
                        t_s: t,
                        p_ned_m: p,
                        v_ned_mps: v,
                        q_ned_frd: q,
                    }),
                    measurements: &meas,
                    autopilot_landed: false,
                    frames: &[],
                },
            );
            if let Some(tr) = out.transition {
                states.push(tr.to);
                if tr.to == FlightState::End {
                    end = Some((t, p));
                }
            }

            if let Some(r) = out.replan.filter(|r| r.accepted) {
                if modes.last() != Some(&r.mode) {
                    modes.push(r.mode);
                }
            }
            match out.command {
                // The air drags the point mass as the controller's model says (the wind model
                // exact: the mission's logic is under test here, not the model's error).
                LanderCommand::Setpoint(sp) => {
                    let drag = out.control.map_or(Vector3::zeros(), |c| c.f_hat_ned_mps2);
                    let f_cmd = sp.q_ned_frd * Vector3::new(0.0, 0.0, -sp.thrust_norm * b);
                    let f = f_lag.map_or(f_cmd, |f| f + (f_cmd - f) * (dt / tau_att_s));
                    f_lag = Some(f);
                    q = UnitQuaternion::rotation_between(&-Vector3::z(), &f)
                        .unwrap_or_else(UnitQuaternion::identity);
                    let lagged = AttitudeSetpoint {
                        q_ned_frd: q,
                        thrust_norm: f.norm() / b,
                        ..sp
                    };
                    step(&mut p, &mut v, &lagged, b, dt, drag);
                }
                LanderCommand::MotorsOff => break,
                LanderCommand::HandBack => panic!("failsafe: {:?}", out.transition),
                LanderCommand::Idle => {}
            }
            t += dt;
        }
        Mission {
            lander,
            platform,
            p,
            t,
            states,
            modes,
            end,
        }
    }

    fn guard_fixture() -> (DeckGuard, crate::estimation::PlatformState, Reference) {
        // The geometry below is written for a 0.12 m margin (safe box |y| <= 0.18, rear edge
        // at x = -0.48), whatever the shipped one.
        let mut params = Params::defaults().unwrap();
        params.planner.deck_guard_margin_m = 0.12;
        let guard = DeckGuard {
            deck_box: DeckBox::new(&params),
            deck_height_m: 0.4,
            guard_height_m: 0.12,
            slope: 0.5,
            max_height_m: 0.35,
            max_rel_speed_mps: 1.0,
        };
        let pf = crate::estimation::PlatformState {
            p_ne_m: nalgebra::Vector2::new(0.0, 0.0),
            speed_mps: 1.0,
            heading_rad: 0.0,
            yaw_rate_radps: 0.0,
        };
        // A reference at the touchdown point, just above the deck, still descending.
        let r = Reference {
            p_ned_m: Vector3::new(-0.38, 0.0, -0.46),
            v_ned_mps: Vector3::new(1.0, 0.0, 0.15),
            a_ned_mps2: Vector3::new(0.0, 0.0, 0.5),
        };
        (guard, pf, r)
    }

    fn vehicle_at(p: Vector3<f64>, v: Vector3<f64>) -> VehicleState {
        VehicleState {
            t_s: 0.0,
            p_ned_m: p,
            v_ned_mps: v,
            q_ned_frd: UnitQuaternion::identity(),
        }
    }

    #[test]
    fn given_the_touchdown_distance_then_the_attitude_lag_prediction_fades_in_by_the_deck() {
        // Given the default params (in full within 0.8 m of the touchdown point, none beyond
        // 1.4 m) and a platform at rest at the origin heading north (touchdown point 0.38 m
        // behind its plate)
        let params = Params::defaults().unwrap();
        let c = &params.control;
        assert!((c.attitude_lag_full_within_m, c.attitude_lag_off_beyond_m) == (0.8, 1.4));
        let lander = Lander::new(&params).unwrap();
        let pf = PlatformEstimate {
            t_s: 0.0,
            state: PlatformState {
                p_ne_m: Vector2::zeros(),
                speed_mps: 0.0,
                heading_rad: 0.0,
                yaw_rate_radps: 0.0,
            },
            cov: nalgebra::Matrix5::identity() * 0.01,
            gps_offset_ne_m: Vector2::zeros(),
        };
        let x0 = -params.planner.landing_offset_behind_m;
        let w = |state: FlightState, behind_m: f64| {
            let v = vehicle_at(Vector3::new(x0 - behind_m, 0.0, -0.6), Vector3::zeros());
            lander.lead_weight(state, &v, Some(&pf))
        };
        // Then: in full by the deck, halfway at 1.1 m, none at 2 m (the Search standoff), in
        // End as in Landing, and never in Search or without a platform estimate
        assert_eq!(w(FlightState::Landing, 0.5), 1.0);
        assert!((w(FlightState::Landing, 1.1) - 0.5).abs() < 1e-9);
        assert_eq!(w(FlightState::Landing, 2.0), 0.0);
        assert_eq!(w(FlightState::End, 0.1), 1.0);
        assert_eq!(w(FlightState::Search, 0.1), 0.0);
        let v = vehicle_at(Vector3::new(x0, 0.0, -0.6), Vector3::zeros());
        assert_eq!(lander.lead_weight(FlightState::Landing, &v, None), 0.0);
    }

    #[test]
    fn given_vehicle_behind_the_deck_when_guarded_then_reference_held_on_the_glide_slope() {
        let (guard, pf, r) = guard_fixture();
        // Given the vehicle 0.3 m behind the box's rear edge (x = -0.48), level with the deck.
        let v = vehicle_at(Vector3::new(-0.78, 0.0, -0.45), Vector3::new(1.0, 0.0, 0.0));
        let g = guard.apply(r, &v, &pf);
        // Then the reference is 0.12 + 0.5 * 0.3 = 0.27 m above the deck, not descending; the
        // horizontal part is untouched.
        assert!((g.p_ned_m.z + 0.4 + 0.27).abs() < 1e-9, "{}", g.p_ned_m.z);
        assert_eq!(g.v_ned_mps.z, 0.0);
        assert_eq!(g.a_ned_mps2.z, 0.0);
        assert_eq!(g.p_ned_m.xy(), r.p_ned_m.xy());
        assert_eq!(g.v_ned_mps.xy(), r.v_ned_mps.xy());
        // A reference already above the floor is left alone.
        let mut high = r;
        high.p_ned_m.z = -1.0;
        assert_eq!(guard.apply(high, &v, &pf), high);
    }

    #[test]
    fn given_vehicle_over_the_box_when_guarded_then_reference_unchanged_unless_too_fast() {
        let (guard, pf, r) = guard_fixture();
        let slow = vehicle_at(Vector3::new(-0.40, 0.05, -0.5), Vector3::new(1.2, 0.0, 0.1));
        assert_eq!(guard.apply(r, &slow, &pf), r);
        // Over the box but 1.5 m/s faster than the platform: held at the box's edge height.
        let fast = vehicle_at(Vector3::new(-0.40, 0.05, -0.5), Vector3::new(2.5, 0.0, 0.1));
        let g = guard.apply(r, &fast, &pf);
        assert!((g.p_ned_m.z + 0.4 + 0.12).abs() < 1e-9, "{}", g.p_ned_m.z);
        // Beside the box (|y| > 0.18): guarded, by the lateral distance.
        let beside = vehicle_at(Vector3::new(-0.40, 0.38, -0.5), Vector3::new(1.0, 0.0, 0.0));
        let g = guard.apply(r, &beside, &pf);
        assert!(
            (g.p_ned_m.z + 0.4 + 0.12 + 0.5 * 0.2).abs() < 1e-9,
            "{}",
            g.p_ned_m.z
        );
    }

    /// At End the vehicle is over the deck's safe box, at most `fsm.end_max_height_m` above the
    /// deck.
    fn assert_over_deck_box(params: &Params, m: &Mission) {
        let deck_box = DeckBox::new(params);
        assert!(
            deck_box.contains(&m.platform, &m.p),
            "{} outside {deck_box:?} of {:?}",
            m.p,
            m.platform
        );
        let height_m = -m.p.z - params.platform.deck_height_m;
        assert!(
            height_m <= params.fsm.end_max_height_m + 1e-9,
            "{height_m} m above the deck"
        );
    }

    /// Closed loop on a point mass with perfect GPS-like and vision-like measurements of a
    /// static platform: Stand By → Search → Landing → End, with every stage's reason.
    #[test]
    fn given_point_mass_and_static_platform_then_full_mission_reaches_end() {
        let params = Params::defaults().unwrap();
        let m = fly_static_mission(&params);
        assert_eq!(
            m.states,
            vec![
                FlightState::StandBy,
                FlightState::Search,
                FlightState::Landing,
                FlightState::End
            ],
            "t = {}",
            m.t
        );
        assert_over_deck_box(&params, &m);
        assert!(m.lander.first_detection_s().is_some());
    }

    #[test]
    fn given_end_when_tracking_then_the_position_on_the_deck_is_held_while_sinking_until_the_cut() {
        // Given the default params (End tracks for fsm.end_track_s) on the point-mass mission
        let params = Params::defaults().unwrap();
        assert!(params.fsm.end_track_s > 0.0);
        // When it flies to End and on until the lander cuts the motors
        let m = fly_static_mission(&params);
        let (t_end, p_end) = m.end.expect("End reached");
        // Then the cut comes end_track_s after End (one 10 ms tick of slack)
        let tracked_s = m.t - t_end;
        assert!(
            (tracked_s - params.fsm.end_track_s).abs() <= 0.011,
            "tracked {tracked_s} s"
        );
        // And meanwhile the vehicle kept its place over the static deck and sank
        let moved_m = (m.p.xy() - p_end.xy()).norm();
        assert!(moved_m < 0.03, "moved {moved_m} m horizontally");
        assert!(m.p.z - p_end.z > 0.05, "sank {} m", m.p.z - p_end.z);
        // And with end_track_s = 0 the motors are cut at the End transition itself
        let mut at_once = params.clone();
        at_once.fsm.end_track_s = 0.0;
        let m = fly_static_mission(&at_once);
        assert_eq!(m.end.map(|(t, _)| t), Some(m.t));
    }

    #[test]
    fn given_hover_then_descend_strategy_then_it_holds_station_then_descends_to_end() {
        let mut params = Params::defaults().unwrap();
        params.planner.strategy = LandingStrategy::HoverThenDescend;
        let m = fly_static_mission(&params);
        assert_eq!(
            m.states,
            vec![
                FlightState::StandBy,
                FlightState::Search,
                FlightState::Landing,
                FlightState::End
            ],
            "t = {}, p = {}, modes {:?}",
            m.t,
            m.p,
            m.modes
        );
        // Given the baseline, then Landing first holds the station, then descends.
        let hover = m.modes.iter().position(|x| *x == PlanMode::Hover);
        let descend = m.modes.iter().position(|x| *x == PlanMode::Descend);
        assert!(
            matches!((hover, descend), (Some(h), Some(d)) if h < d),
            "modes {:?}",
            m.modes
        );
        assert!(!m.modes.contains(&PlanMode::Landing), "modes {:?}", m.modes);
        assert_over_deck_box(&params, &m);
        assert!(m.lander.first_detection_s().is_some());
    }

    #[test]
    fn given_the_platform_behind_when_on_the_ground_then_the_start_heading_is_held_until_clear() {
        // Given the vehicle on the ground facing north and the platform's GPS fix south-west
        // of it (a 135 deg turn to face it)
        let params = Params::defaults().unwrap();
        let mut lander = Lander::new(&params).unwrap();
        let mut fixes = vec![PlatformMeasurement {
            t_s: 0.0,
            source: MeasurementSource::Gps,
            p_ne_m: Vector2::new(-3.0, -3.0),
            heading_rad: Some(0.0),
            cov_p_m2: Matrix2::identity() * 0.09,
            var_heading_rad2: 0.01,
            p_d_m: None,
            var_d_m2: 0.0,
            v_ne_mps: None,
            var_v_m2ps2: 0.0,
        }];
        lander.observe_gps(0.0, &mut fixes);
        let yaw_at = |lander: &mut Lander, t_s: f64, up_m: f64| {
            let out = lander.update(
                t_s,
                &LanderInput {
                    vehicle: Some(VehicleState {
                        t_s,
                        ..vehicle_at(Vector3::new(0.0, 0.0, -up_m), Vector3::zeros())
                    }),
                    measurements: &[],
                    autopilot_landed: up_m == 0.0,
                    frames: &[],
                },
            );
            match out.command {
                LanderCommand::Setpoint(sp) => {
                    let x = sp.q_ned_frd * Vector3::x();
                    (out.state, x.y.atan2(x.x))
                }
                other => panic!("no setpoint: {other:?}"),
            }
        };
        // When it spins up on the ground, then the setpoint keeps the start heading (north):
        // the ground holds the yaw back, and real PX4 would trade thrust for it
        let (state, yaw) = yaw_at(&mut lander, 0.02, 0.0);
        assert_eq!(state, FlightState::StandBy);
        assert!(yaw.abs() < 1e-6, "yaw {yaw}");
        let (_, yaw) = yaw_at(&mut lander, 0.04, ADAPT_MIN_HEIGHT_M - 0.05);
        assert!(yaw.abs() < 1e-6, "yaw {yaw}");
        // When it is clear of the start point, then it turns to face the platform
        let (state, yaw) = yaw_at(&mut lander, 0.06, ADAPT_MIN_HEIGHT_M + 0.05);
        assert_eq!(state, FlightState::StandBy);
        assert!(
            (yaw.to_degrees() + 135.0).abs() < 1.0,
            "yaw {}",
            yaw.to_degrees()
        );
    }

    #[test]
    fn given_a_guarded_reference_when_replanned_then_the_plan_starts_from_the_reference_flown() {
        // Given a lander with a Landing plan towards a static platform, sampled at 0.1 s
        let params = Params::defaults().unwrap();
        let vehicle = vehicle_at(Vector3::new(2.0, 1.0, -1.0), Vector3::zeros());
        let landing = || {
            let mut lander = Lander::new(&params).unwrap();
            let gps = fix_4_1(0.0, MeasurementSource::Gps);
            let input = LanderInput {
                vehicle: Some(vehicle),
                measurements: &[gps],
                autopilot_landed: false,
                frames: &[],
            };
            lander.update(0.0, &input);
            let pf = lander
                .ekf()
                .estimate_at(0.0)
                .expect("initialised by the fix");
            assert!(
                lander
                    .replan(0.0, PlanMode::Landing, &vehicle, &pf)
                    .accepted
            );
            (lander, pf)
        };
        let t_s = 0.1;
        let (mut lander, pf) = landing();
        let planned = lander.planner.trajectory().unwrap().sample(t_s).unwrap();
        // ... and the deck guard's change of the last tick: the reference 0.1 m above the plan,
        // not descending (a descent held above the deck)
        let lift = Vector3::new(0.0, 0.0, -0.1);
        let offset = Reference {
            p_ned_m: lift,
            v_ned_mps: Vector3::new(0.0, 0.0, -planned.v_ned_mps.z),
            a_ned_mps2: Vector3::new(0.0, 0.0, -planned.a_ned_mps2.z),
        };
        let at = vehicle_at(planned.p_ned_m + lift, planned.v_ned_mps);
        let search_start = |lander: &mut Lander| {
            assert!(lander.replan(t_s, PlanMode::Search, &at, &pf).accepted);
            lander.planner.trajectory().unwrap().sample(t_s).unwrap()
        };
        // When a Search is planned from there (the tags lost by the deck)
        lander.guard_offset = Some((t_s - 0.02, offset));
        let flown = search_start(&mut lander);
        // Then it starts where the reference was flown: lifted, not descending
        assert!((flown.p_ned_m - at.p_ned_m).norm() < 1e-9, "{flown:?}");
        assert!(flown.v_ned_mps.z.abs() < 1e-9 && flown.a_ned_mps2.z.abs() < 1e-9);
        // And with the guards' change too old (or none), from the plan itself
        let (mut lander, _) = landing();
        lander.guard_offset = Some((t_s - 1.0, offset));
        let raw = search_start(&mut lander);
        assert!((raw.p_ned_m - planned.p_ned_m).norm() < 1e-9, "{raw:?}");
        assert!((raw.v_ned_mps - planned.v_ned_mps).norm() < 1e-9);
    }

    #[test]
    fn given_no_vehicle_state_then_idle_and_no_setpoint() {
        let params = Params::defaults().unwrap();
        let mut lander = Lander::new(&params).unwrap();
        let out = lander.update(
            0.0,
            &LanderInput {
                vehicle: None,
                measurements: &[],
                autopilot_landed: false,
                frames: &[],
            },
        );
        // Before the autopilot's first state the lander waits in Stand By.
        assert_eq!(out.state, FlightState::StandBy);
        assert!(matches!(out.command, LanderCommand::Idle));
    }
}
