//! Platform EKF (paper II-D): state x = [px, py, v, θ, θ̇] on the unicycle model of
//! [`super::unicycle`], measurements z = [px, py, θ] (θ optional) from the ground vehicle's GPS and
//! from the tag bundle, each with its own covariance.
//!
//! - The estimate lives in the autopilot's local frame, the frame the vision measurements and the
//!   vehicle's own position share. The ground vehicle's GPS fixes its position in the true
//!   geodetic frame, and the two frames disagree by the autopilot's own position error (EKF2's
//!   slowly varying offset, tens of centimetres on a real aircraft): a GPS fix measures
//!   p + b, with b = [bx, by] an offset state (first-order Gauss-Markov, `gps_offset_sigma_m`,
//!   `gps_offset_tau_s`). While the tags are in view, vision pins p and the fixes learn b; when
//!   the camera loses the tags by the deck, the fixes then keep the estimate where vision left
//!   it instead of pulling it by the offset (which put the feet off the deck's rear edge).
//!   `gps_offset_sigma_m = 0` (and no heading bias state, below) is the paper's 5-state
//!   filter. Before the first vision measurement the offset is unobservable and the fixes
//!   measure p alone (following on GPS is the paper's filter: with the offset taking a share of
//!   every innovation, real PX4 SIH's GPS-only follow lagged, standoff p95 3.1 m against 0.45 m).
//! - The tag heading's bias: the camera measures the tag's heading through the autopilot's own
//!   heading estimate, whose error (a degree or more on a real aircraft, 11-13° after a long
//!   circling follow on PX4 SIH) the tag bundle's pose cannot see; the unicycle then carries the
//!   platform along that biased heading while the tags are out of view by the deck (2.5° at
//!   5 m/s: 0.2 m sideways in one blind second). A vision heading measures θ + δ, δ a state
//!   (first-order Gauss-Markov, `vision_heading_bias_sigma_deg`, `vision_heading_bias_tau_s`);
//!   the track of the positions (the course) and the GPS heading measure θ itself, so a moving
//!   platform's δ is learned while the tags are in view. Full state
//!   x = [px, py, v, θ, θ̇, bx, by, δ]; `vision_heading_bias_sigma_deg = 0` leaves the heading
//!   as the tags measure it.
//! - Hold: a GPS fix dated 0.2 s to `gps_hold_after_vision_s` after the newest vision
//!   measurement is not fused (the prediction from the vision-anchored state is better for a
//!   short gap than a fix 0.3 m off, which the process noise turns into a velocity error); it
//!   still counts as received for the staleness failsafe.
//! - Prediction uses the exact constant-turn-rate arc (closed form) and its analytic Jacobian.
//!   Process noise: white longitudinal acceleration (σa) and white yaw acceleration (σα), the
//!   discrete blocks of a constant-velocity model along the heading and a constant-rate model in
//!   yaw.
//! - Update: innovation with θ wrapped to (-π, π], Joseph-form covariance update.
//! - Gate: the squared Mahalanobis distance d² = yᵀ S⁻¹ y is compared with the χ² quantile of the
//!   measurement's degrees of freedom at `gate_probability`; rejected measurements are counted per
//!   source and reported. After `gate_reinit_count` consecutive rejections from one source the
//!   filter re-initialises on that source (a persistent offset is a real jump, not an outlier).
//! - GPS velocity: a fix's ground velocity (GLOBAL_POSITION_INT vx, vy) measures
//!   v (cos θ, sin θ), fused after the position (independent noise, its own gate).
//! - Manoeuvres: the nominal white acceleration (`sigma_accel_mps2`, 0.2 m/s²) cannot follow a
//!   truck pulling away at 2 m/s²; its 2 Hz fixes were gated out for 3 s until the filter
//!   re-initialised. Each measurement is also tried on the prediction under
//!   `maneuver_sigma_accel_mps2`, and that hypothesis is taken when its innovation is the
//!   likelier by the prior odds (d² + ln det S + 2 ln 7 smaller), within 1 s of the last fused
//!   measurement (a longer gap re-initialises instead). Counted in [`EkfStatus::manoeuvres`].
//! - Out-of-order measurements (vision arrives late): the filter keeps the measurements of the last
//!   `history_s` seconds with the posterior after each. A measurement older than the newest one is
//!   inserted at its time and every later measurement is re-applied, so the result equals in-order
//!   processing. A measurement older than the history window is rejected as too old (counted).

use super::unicycle::{sinc, sinc_deriv, wrap_pi, PlatformState};
use crate::params::EkfParams;
use nalgebra::{Matrix2, Matrix3, Matrix5, SMatrix, SVector, Vector2, Vector3};

/// Filter state [px, py, v, θ, θ̇, bx, by, δ] (b: the GPS frame's offset, δ: the tag heading's
/// bias, see the module docs).
type StateVec = SVector<f64, 8>;
/// Its covariance.
type StateCov = SMatrix<f64, 8, 8>;

/// Index of the vision heading's bias δ in the state (see the module docs).
const BIAS_H: usize = 7;
use serde::Serialize;
use std::collections::VecDeque;

/// Vision older than this at a GPS fix has lapsed (several frames missed), s: the hold after
/// it (`gps_hold_after_vision_s`) starts; fresher, the fix is fused (it teaches the offset).
const VISION_LAPSE_S: f64 = 0.2;

/// The manoeuvre hypothesis is tried only this soon after the last fused measurement, s (two
/// 2 Hz fixes): a manoeuvre shows at once, while a persistent jump (a GPS offset change) would,
/// over a longer gap, pass as one and kick the speed; it re-initialises the filter instead.
const MANOEUVRE_MAX_GAP_S: f64 = 1.0;

/// The manoeuvre hypothesis's prior penalty in −2 ln L: 2 ln 7, prior odds of 7 to 1 for the
/// nominal motion (without it, GPS noise on a steady platform passed as a manoeuvre every few
/// fixes and shook the speed by 0.5-1 m/s; the unit test of a truck's launch).
const MANOEUVRE_PENALTY: f64 = 3.9;

/// −2 ln L charged to a hypothesis whose velocity measurement its gate rejected (the gate's
/// d² at 2 degrees of freedom and probability 0.999, 13.8, plus a unit ln det S): without it a
/// hypothesis could win by leaving its velocity out.
const VELOCITY_REJECTED_M2LL: f64 = 13.8;

/// Most measurements kept for re-application (GPS 2 Hz + vision 30 Hz over a few seconds).
const HISTORY_CAPACITY: usize = 512;

/// Where a platform measurement comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum MeasurementSource {
    /// The ground vehicle's GPS (coarse, 2 Hz).
    Gps,
    /// The AprilTag bundle seen by the camera (accurate, near).
    Vision,
}

/// One measurement of the platform reference point and heading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlatformMeasurement {
    /// Time of validity (GPS fix time, camera exposure time), s of autopilot time.
    pub t_s: f64,
    /// Source of the measurement.
    pub source: MeasurementSource,
    /// Measured reference point (north, east), m.
    pub p_ne_m: Vector2<f64>,
    /// Measured heading, rad; `None` when the source has no heading.
    pub heading_rad: Option<f64>,
    /// Position covariance, m².
    pub cov_p_m2: Matrix2<f64>,
    /// Heading variance, rad² (ignored without a heading).
    pub var_heading_rad2: f64,
    /// Measured NED down coordinate of the reference point (the deck's height, from the tag
    /// pose), m; `None` when the source does not measure it (GPS).
    pub p_d_m: Option<f64>,
    /// Variance of `p_d_m`, m² (ignored without it).
    pub var_d_m2: f64,
    /// Measured velocity of the reference point over the ground (north, east), m/s; `None`
    /// when the source does not measure it (vision). A GPS fix's (GLOBAL_POSITION_INT vx, vy)
    /// measures v (cos θ, sin θ).
    pub v_ne_mps: Option<Vector2<f64>>,
    /// Variance of each component of `v_ne_mps`, m²/s² (ignored without it).
    pub var_v_m2ps2: f64,
}

/// What the filter did with a measurement.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum UpdateOutcome {
    /// The first measurement with a heading initialised the filter.
    Initialized,
    /// Fused; `nis` is the normalised innovation squared d².
    Accepted {
        /// Normalised innovation squared.
        nis: f64,
    },
    /// Gated out under the nominal process noise, fused under the manoeuvre's
    /// (`ekf.maneuver_sigma_accel_mps2`); `nis` is d² under the latter.
    Manoeuvre {
        /// Normalised innovation squared.
        nis: f64,
    },
    /// Rejected by the Mahalanobis gate.
    Rejected {
        /// Normalised innovation squared.
        nis: f64,
        /// Gate threshold it exceeded.
        gate: f64,
    },
    /// Rejected repeatedly, so the filter re-initialised on this source.
    Reinitialized {
        /// Normalised innovation squared of the last rejected measurement.
        nis: f64,
    },
    /// Older than the history window: not fused.
    TooOld,
    /// Not fused: not finite, or a position-only fix before initialisation.
    Ignored,
    /// A GPS fix in the hold after the tags were lost (`gps_hold_after_vision_s`): not fused,
    /// the prediction from the vision-anchored state is the better estimate.
    Held,
}

impl UpdateOutcome {
    /// Whether the measurement was fused (under the nominal or the manoeuvre's process noise).
    pub fn fused(&self) -> bool {
        matches!(
            self,
            UpdateOutcome::Accepted { .. } | UpdateOutcome::Manoeuvre { .. }
        )
    }
}

/// Platform estimate at one time, with its covariance (for the planner and the logs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlatformEstimate {
    /// Time of the estimate, s.
    pub t_s: f64,
    /// Mean state.
    pub state: PlatformState,
    /// Covariance of [px, py, v, θ, θ̇].
    pub cov: Matrix5<f64>,
    /// The GPS frame's offset from the autopilot's local frame (a fix measures the reference
    /// point plus this), north and east, m.
    pub gps_offset_ne_m: Vector2<f64>,
}

impl PlatformEstimate {
    /// Position covariance (north, east), m².
    pub fn cov_p_m2(&self) -> Matrix2<f64> {
        self.cov.fixed_view::<2, 2>(0, 0).into_owned()
    }

    /// 1-sigma of the position along its worst direction, m.
    pub fn sigma_pos_max_m(&self) -> f64 {
        let c = self.cov_p_m2();
        let tr = c.trace();
        let det = c.determinant();
        let disc = (tr * tr / 4.0 - det).max(0.0).sqrt();
        (tr / 2.0 + disc).max(0.0).sqrt()
    }
}

/// Counters and flags for the flight log.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct EkfStatus {
    /// The filter has a state.
    pub initialized: bool,
    /// Time of the newest fused measurement, s.
    pub t_last_s: f64,
    /// Time of the newest accepted measurement per source (GPS), s; NaN if none.
    pub t_last_gps_s: f64,
    /// Time of the newest accepted vision measurement, s; NaN if none.
    pub t_last_vision_s: f64,
    /// Accepted GPS measurements.
    pub accepted_gps: u64,
    /// Accepted vision measurements.
    pub accepted_vision: u64,
    /// GPS measurements rejected by the gate.
    pub rejected_gps: u64,
    /// Vision measurements rejected by the gate.
    pub rejected_vision: u64,
    /// Measurements older than the history window.
    pub too_old: u64,
    /// GPS fixes not fused in the hold after the tags were lost.
    pub held_gps: u64,
    /// Late measurements inserted into the history and replayed.
    pub replayed: u64,
    /// Re-initialisations after repeated rejections.
    pub reinitialized: u64,
    /// Measurements fused under the manoeuvre's process noise (gated out under the nominal).
    pub manoeuvres: u64,
    /// Last normalised innovation squared.
    pub last_nis: f64,
    /// The covariance is above the divergence threshold or not finite.
    pub diverged: bool,
}

#[derive(Debug, Clone, Copy)]
struct Entry {
    meas: PlatformMeasurement,
    x: StateVec,
    p: StateCov,
}

/// The platform EKF. See the module documentation.
#[derive(Debug, Clone)]
pub struct PlatformEkf {
    params: EkfParams,
    /// The params with the manoeuvre's process noise (`None`: no manoeuvre hypothesis).
    maneuver_params: Option<EkfParams>,
    gate_2dof: f64,
    gate_3dof: f64,
    /// Posterior at `t_s`, after the newest measurement.
    x: StateVec,
    p: StateCov,
    t_s: f64,
    initialized: bool,
    /// State before the oldest entry of `history`.
    base: Option<(f64, StateVec, StateCov)>,
    history: VecDeque<Entry>,
    consecutive_rejects: [u32; 2],
    status: EkfStatus,
    /// Time of the oldest accepted vision measurement (infinite before one): GPS fixes from then
    /// on measure the reference point plus the offset; before it the offset is unobservable and
    /// the fixes measure the point (the paper's filter: following on GPS alone is unchanged).
    first_vision_s: f64,
}

/// Errors building the filter. None at present: its parameters' ranges (`ekf.gate_probability`
/// in (0.5, 1) among them) are checked in one place,
/// [`Params::validate`](crate::params::Params::validate), before any constructor sees them.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EkfError {}

/// Chi-square CDF with 2 or 3 degrees of freedom.
fn chi2_cdf(x: f64, dof: u32) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    match dof {
        2 => 1.0 - (-x / 2.0).exp(),
        _ => {
            let s = (x / 2.0).sqrt();
            erf(s) - (2.0 * x / std::f64::consts::PI).sqrt() * (-x / 2.0).exp()
        }
    }
}

/// Error function (Abramowitz-Stegun 7.1.26 refined by one Newton step is not needed: the
/// gate only needs ~1e-7 absolute accuracy, which this series/continued-fraction pair gives).
fn erf(x: f64) -> f64 {
    // Series for small x, complementary continued fraction for large x.
    if x < 2.5 {
        let mut sum = x;
        let mut term = x;
        let x2 = x * x;
        for n in 1..200 {
            term *= -x2 / n as f64;
            let add = term / (2 * n + 1) as f64;
            sum += add;
            if add.abs() < 1e-17 {
                break;
            }
        }
        sum * 2.0 / std::f64::consts::PI.sqrt()
    } else {
        // erfc(x) = exp(-x²)/√π · 1/(x + 1/2/(x + 1/(x + 3/2/(x + ...))))
        let mut f = x;
        for k in (1..60).rev() {
            f = x + (k as f64 / 2.0) / f;
        }
        1.0 - (-x * x).exp() / (std::f64::consts::PI.sqrt() * f)
    }
}

/// Chi-square quantile by bisection on the CDF.
fn chi2_quantile(p: f64, dof: u32) -> f64 {
    let (mut lo, mut hi) = (0.0, 200.0);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if chi2_cdf(mid, dof) < p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

fn to_state(x: &StateVec) -> PlatformState {
    PlatformState {
        p_ne_m: Vector2::new(x[0], x[1]),
        speed_mps: x[2],
        heading_rad: x[3],
        yaw_rate_radps: x[4],
    }
}

/// The platform part of `x` replaced by `s` (the offset kept).
fn with_state(x: &StateVec, s: &PlatformState) -> StateVec {
    let mut x1 = *x;
    x1[0] = s.p_ne_m.x;
    x1[1] = s.p_ne_m.y;
    x1[2] = s.speed_mps;
    x1[3] = s.heading_rad;
    x1[4] = s.yaw_rate_radps;
    x1
}

/// The estimate of `(x, p)` at `t_s`, as the rest of the app sees it.
fn estimate(t_s: f64, x: &StateVec, p: &StateCov) -> PlatformEstimate {
    PlatformEstimate {
        t_s,
        state: to_state(x),
        cov: p.fixed_view::<5, 5>(0, 0).into_owned(),
        gps_offset_ne_m: Vector2::new(x[5], x[6]),
    }
}

/// Mean and covariance propagated `dt_s` ahead (dt may be 0).
fn propagate(params: &EkfParams, x: &StateVec, p: &StateCov, dt_s: f64) -> (StateVec, StateCov) {
    if dt_s <= 0.0 {
        return (*x, *p);
    }
    let s = to_state(x);
    let mut x1 = with_state(x, &s.predict(dt_s));
    // The GPS offset: first-order Gauss-Markov, b' = e^(-dt/τ) b, stationary sigma σb.
    let (sb, tau) = (params.gps_offset_sigma_m, params.gps_offset_tau_s);
    let phi_b = (-dt_s / tau).exp();
    x1[5] *= phi_b;
    x1[6] *= phi_b;
    // The tag heading's bias: first-order Gauss-Markov too.
    let (sd, tau_d) = (
        params.vision_heading_bias_sigma_rad,
        params.vision_heading_bias_tau_s,
    );
    let phi_d = (-dt_s / tau_d).exp();
    x1[BIAS_H] *= phi_d;
    let (v, th, w, dt) = (x[2], x[3], x[4], dt_s);
    // Jacobian of the chord form of `PlatformState::predict`: with h = ω dt/2, m = θ + h,
    // S = sinc(h): px' = px + v dt S cos m, py' = py + v dt S sin m.
    let h = 0.5 * w * dt;
    let (sm, cm) = (th + h).sin_cos();
    let (sc, dsc) = (sinc(h), sinc_deriv(h));
    let mut f = StateCov::identity();
    f[(5, 5)] = phi_b;
    f[(6, 6)] = phi_b;
    f[(BIAS_H, BIAS_H)] = phi_d;
    f[(0, 2)] = dt * sc * cm;
    f[(1, 2)] = dt * sc * sm;
    f[(0, 3)] = -v * dt * sc * sm;
    f[(1, 3)] = v * dt * sc * cm;
    f[(0, 4)] = v * dt * (dt / 2.0) * (dsc * cm - sc * sm);
    f[(1, 4)] = v * dt * (dt / 2.0) * (dsc * sm + sc * cm);
    f[(3, 4)] = dt;
    // Process noise, discretised on the heading at the middle of the step.
    let thm = th + 0.5 * w * dt;
    let u = Vector2::new(thm.cos(), thm.sin());
    let qa = params.sigma_accel_mps2.powi(2);
    let qy = params.sigma_yaw_accel_radps2.powi(2);
    let (dt2, dt3) = (dt * dt, dt * dt * dt);
    let mut q = StateCov::zeros();
    q[(5, 5)] = sb * sb * (1.0 - phi_b * phi_b);
    q[(6, 6)] = q[(5, 5)];
    q[(BIAS_H, BIAS_H)] = sd * sd * (1.0 - phi_d * phi_d);
    let upp = u * u.transpose() * (qa * dt3 / 3.0);
    q.fixed_view_mut::<2, 2>(0, 0).copy_from(&upp);
    q[(0, 2)] = qa * dt2 / 2.0 * u.x;
    q[(1, 2)] = qa * dt2 / 2.0 * u.y;
    q[(2, 0)] = q[(0, 2)];
    q[(2, 1)] = q[(1, 2)];
    q[(2, 2)] = qa * dt;
    q[(3, 3)] = qy * dt3 / 3.0;
    q[(3, 4)] = qy * dt2 / 2.0;
    q[(4, 3)] = q[(3, 4)];
    q[(4, 4)] = qy * dt;
    let p1 = f * p * f.transpose() + q;
    (x1, 0.5 * (p1 + p1.transpose()))
}

/// The Joseph-form update of `(x, p)` by a measurement of `M` rows: gain K = P Hᵀ S⁻¹,
/// x + K y with θ wrapped, (I − K H) P (I − K H)ᵀ + K R Kᵀ symmetrised.
fn joseph_update<const M: usize>(
    x: &StateVec,
    p: &StateCov,
    hm: &SMatrix<f64, M, 8>,
    r: &SMatrix<f64, M, M>,
    s_inv: &SMatrix<f64, M, M>,
    y: &SVector<f64, M>,
) -> (StateVec, StateCov) {
    let k = p * hm.transpose() * s_inv;
    let mut x1 = x + k * y;
    x1[3] = wrap_pi(x1[3]);
    let ikh = StateCov::identity() - k * hm;
    let p1 = ikh * p * ikh.transpose() + k * r * k.transpose();
    (x1, 0.5 * (p1 + p1.transpose()))
}

impl PlatformEkf {
    /// Builds an uninitialised filter from validated params
    /// ([`Params::validate`](crate::params::Params::validate)); the first measurement with a
    /// heading initialises it.
    pub fn new(params: &EkfParams) -> Result<Self, EkfError> {
        Ok(Self {
            params: params.clone(),
            maneuver_params: (params.maneuver_sigma_accel_mps2 > params.sigma_accel_mps2).then(
                || EkfParams {
                    sigma_accel_mps2: params.maneuver_sigma_accel_mps2,
                    ..params.clone()
                },
            ),
            gate_2dof: chi2_quantile(params.gate_probability, 2),
            gate_3dof: chi2_quantile(params.gate_probability, 3),
            x: StateVec::zeros(),
            p: StateCov::identity(),
            t_s: f64::NAN,
            initialized: false,
            base: None,
            history: VecDeque::with_capacity(HISTORY_CAPACITY),
            consecutive_rejects: [0; 2],
            status: Self::fresh_status(),
            first_vision_s: f64::INFINITY,
        })
    }

    fn fresh_status() -> EkfStatus {
        EkfStatus {
            t_last_s: f64::NAN,
            t_last_gps_s: f64::NAN,
            t_last_vision_s: f64::NAN,
            last_nis: f64::NAN,
            ..EkfStatus::default()
        }
    }

    /// Forgets everything: back to the uninitialised filter.
    pub fn reset(&mut self) {
        self.x = StateVec::zeros();
        self.p = StateCov::identity();
        self.t_s = f64::NAN;
        self.initialized = false;
        self.base = None;
        self.history.clear();
        self.consecutive_rejects = [0; 2];
        self.status = Self::fresh_status();
        self.first_vision_s = f64::INFINITY;
    }

    /// Gate thresholds (χ² quantiles) for 2 and 3 degrees of freedom.
    pub fn gates(&self) -> (f64, f64) {
        (self.gate_2dof, self.gate_3dof)
    }

    /// Counters and flags for the log.
    pub fn status(&self) -> EkfStatus {
        self.status
    }

    /// Whether the filter has a state.
    pub fn is_initialized(&self) -> bool {
        self.initialized
    }

    /// Posterior after the newest measurement, or `None` before initialisation.
    pub fn posterior(&self) -> Option<PlatformEstimate> {
        self.initialized
            .then(|| estimate(self.t_s, &self.x, &self.p))
    }

    /// Estimate predicted to `t_s` (forward from the newest measurement; not stored), for the
    /// planner and the controller. Before the newest measurement it returns the posterior.
    pub fn estimate_at(&self, t_s: f64) -> Option<PlatformEstimate> {
        if !self.initialized {
            return None;
        }
        let (x, p) = propagate(&self.params, &self.x, &self.p, t_s - self.t_s);
        Some(estimate(t_s.max(self.t_s), &x, &p))
    }

    /// (Re-)initialises on one measurement. The offset starts at 0 with its prior σb²: a GPS
    /// fix z = p + b then gives p = z - b, so p's covariance is R + σb² I, correlated with b
    /// (cov(p, b) = -σb² I); a vision one gives p = z, independent of b.
    fn init_from(&mut self, m: &PlatformMeasurement, heading: f64) {
        let mut x = StateVec::zeros();
        x[0] = m.p_ne_m.x;
        x[1] = m.p_ne_m.y;
        x[3] = wrap_pi(heading);
        self.x = x;
        let mut p = StateCov::zeros();
        p.fixed_view_mut::<2, 2>(0, 0).copy_from(&m.cov_p_m2);
        let vb = self.params.gps_offset_sigma_m.powi(2);
        for i in 0..2 {
            p[(5 + i, 5 + i)] = vb;
            if m.source == MeasurementSource::Gps && self.first_vision_s <= m.t_s {
                p[(i, i)] += vb;
                p[(i, 5 + i)] = -vb;
                p[(5 + i, i)] = -vb;
            }
        }
        p[(2, 2)] = self.params.init_sigma_speed_mps.powi(2);
        p[(3, 3)] = m.var_heading_rad2;
        // A vision heading is θ + δ with δ at 0 ± σδ: θ = h − δ carries δ's variance and is
        // correlated with it; a GPS heading measures θ, independent of δ.
        let vd = self.params.vision_heading_bias_sigma_rad.powi(2);
        p[(BIAS_H, BIAS_H)] = vd;
        if m.source == MeasurementSource::Vision && m.heading_rad.is_some() {
            p[(3, 3)] += vd;
            p[(3, BIAS_H)] = -vd;
            p[(BIAS_H, 3)] = -vd;
        }
        p[(4, 4)] = self.params.init_sigma_yaw_rate_radps.powi(2);
        self.p = p;
        self.t_s = m.t_s;
        self.initialized = true;
        self.history.clear();
        self.base = Some((m.t_s, self.x, self.p));
    }

    /// Fuses one measurement into `(x, p)` at `t_prev`; returns the outcome without touching
    /// counters. Pure with respect to `self` apart from reading params and gates.
    fn fuse(
        &self,
        t_prev: f64,
        x: &StateVec,
        p: &StateCov,
        m: &PlatformMeasurement,
    ) -> (StateVec, StateCov, UpdateOutcome) {
        let dt_s = m.t_s - t_prev;
        let (xp, pp) = propagate(&self.params, x, p, dt_s);
        let (xn, pn, on, m2ll_n) = self.fuse_predicted(xp, pp, m);
        // The manoeuvre hypothesis (a platform pulling away or braking, far outside the nominal
        // white acceleration over a 0.5 s GPS interval): the same measurement on the prediction
        // under the manoeuvre's process noise; it is taken when its innovation is the likelier,
        // −2 ln L = d² + ln det S smaller (a broader S pays with its determinant, so a small
        // innovation keeps the nominal; the prior odds add a penalty), and fused even where the
        // nominal gate rejects. A glitch stays out of both gates.
        if let Some(mp) = &self.maneuver_params {
            if dt_s > 0.0
                && dt_s <= MANOEUVRE_MAX_GAP_S
                && matches!(
                    on,
                    UpdateOutcome::Accepted { .. } | UpdateOutcome::Rejected { .. }
                )
            {
                let (xm, pm) = propagate(mp, x, p, dt_s);
                let (x1, p1, om, m2ll_m) = self.fuse_predicted(xm, pm, m);
                if let UpdateOutcome::Accepted { nis } = om {
                    if !(m2ll_n <= m2ll_m + MANOEUVRE_PENALTY) {
                        return (x1, p1, UpdateOutcome::Manoeuvre { nis });
                    }
                }
            }
        }
        (xn, pn, on)
    }

    /// Fuses one measurement into the prediction `(xp, pp)` at its time.
    /// Returns also −2 ln of the innovation's likelihood less its constant, d² + ln det S
    /// (NaN when it was not formed). The position (and heading) first; then, sequentially
    /// (its noise is independent), a measured velocity: z = v (cos θ, sin θ), gated on its
    /// own (a velocity outside its gate leaves the position's update alone).
    fn fuse_predicted(
        &self,
        xp: StateVec,
        pp: StateCov,
        m: &PlatformMeasurement,
    ) -> (StateVec, StateCov, UpdateOutcome, f64) {
        let (x1, p1, o, m2ll) = self.fuse_position(xp, pp, m);
        let (UpdateOutcome::Accepted { nis }, Some(vm)) = (o, m.v_ne_mps) else {
            return (x1, p1, o, m2ll);
        };
        if !(m.var_v_m2ps2 > 0.0) || !vm.iter().all(|v| v.is_finite()) {
            return (x1, p1, o, m2ll);
        }
        let (v, th) = (x1[2], x1[3]);
        let (sn, cs) = th.sin_cos();
        let mut hm = SMatrix::<f64, 2, 8>::zeros();
        hm[(0, 2)] = cs;
        hm[(1, 2)] = sn;
        hm[(0, 3)] = -v * sn;
        hm[(1, 3)] = v * cs;
        let r = Matrix2::identity() * m.var_v_m2ps2;
        let y = vm - Vector2::new(v * cs, v * sn);
        let s = hm * p1 * hm.transpose() + r;
        let Some(s_inv) = s.try_inverse() else {
            return (x1, p1, o, m2ll);
        };
        let nis_v = (y.transpose() * s_inv * y)[(0, 0)];
        if !(nis_v <= self.gate_2dof) {
            return (
                x1,
                p1,
                UpdateOutcome::Accepted { nis },
                m2ll + VELOCITY_REJECTED_M2LL,
            );
        }
        let (x2, p2) = joseph_update(&x1, &p1, &hm, &r, &s_inv, &y);
        (
            x2,
            p2,
            UpdateOutcome::Accepted { nis: nis + nis_v },
            m2ll + nis_v + s.determinant().ln(),
        )
    }

    /// The position (and heading) part of [`Self::fuse_predicted`].
    fn fuse_position(
        &self,
        xp: StateVec,
        pp: StateCov,
        m: &PlatformMeasurement,
    ) -> (StateVec, StateCov, UpdateOutcome, f64) {
        // A GPS fix measures the reference point plus the GPS frame's offset (once vision has
        // anchored the autopilot's frame); vision the point.
        let b = if m.source == MeasurementSource::Gps && self.first_vision_s <= m.t_s {
            1.0
        } else {
            0.0
        };
        let z_pred = Vector2::new(xp[0] + b * xp[5], xp[1] + b * xp[6]);
        // A vision heading measures θ + δ (the tag heading's bias), a GPS one θ.
        let d = if m.source == MeasurementSource::Vision {
            1.0
        } else {
            0.0
        };
        match m.heading_rad {
            Some(h) => {
                let hm = SMatrix::<f64, 3, 8>::from_row_slice(&[
                    1.0, 0.0, 0.0, 0.0, 0.0, b, 0.0, 0.0, //
                    0.0, 1.0, 0.0, 0.0, 0.0, 0.0, b, 0.0, //
                    0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, d,
                ]);
                let mut r = Matrix3::zeros();
                r.fixed_view_mut::<2, 2>(0, 0).copy_from(&m.cov_p_m2);
                r[(2, 2)] = m.var_heading_rad2;
                let y = Vector3::new(
                    m.p_ne_m.x - z_pred.x,
                    m.p_ne_m.y - z_pred.y,
                    wrap_pi(h - xp[3] - d * xp[BIAS_H]),
                );
                let s = hm * pp * hm.transpose() + r;
                let Some(s_inv) = s.try_inverse() else {
                    return (xp, pp, UpdateOutcome::Ignored, f64::NAN);
                };
                let nis = (y.transpose() * s_inv * y)[(0, 0)];
                let m2ll = nis + s.determinant().ln();
                if !(nis <= self.gate_3dof) {
                    return (
                        xp,
                        pp,
                        UpdateOutcome::Rejected {
                            nis,
                            gate: self.gate_3dof,
                        },
                        m2ll,
                    );
                }
                let (x1, p1) = joseph_update(&xp, &pp, &hm, &r, &s_inv, &y);
                (x1, p1, UpdateOutcome::Accepted { nis }, m2ll)
            }
            None => {
                let hm = SMatrix::<f64, 2, 8>::from_row_slice(&[
                    1.0, 0.0, 0.0, 0.0, 0.0, b, 0.0, 0.0, //
                    0.0, 1.0, 0.0, 0.0, 0.0, 0.0, b, 0.0,
                ]);
                let y = m.p_ne_m - z_pred;
                let s = hm * pp * hm.transpose() + m.cov_p_m2;
                let Some(s_inv) = s.try_inverse() else {
                    return (xp, pp, UpdateOutcome::Ignored, f64::NAN);
                };
                let nis = (y.transpose() * s_inv * y)[(0, 0)];
                let m2ll = nis + s.determinant().ln();
                if !(nis <= self.gate_2dof) {
                    return (
                        xp,
                        pp,
                        UpdateOutcome::Rejected {
                            nis,
                            gate: self.gate_2dof,
                        },
                        m2ll,
                    );
                }
                let (x1, p1) = joseph_update(&xp, &pp, &hm, &m.cov_p_m2, &s_inv, &y);
                (x1, p1, UpdateOutcome::Accepted { nis }, m2ll)
            }
        }
    }

    fn finite(m: &PlatformMeasurement) -> bool {
        m.t_s.is_finite()
            && m.p_ne_m.iter().all(|v| v.is_finite())
            && m.cov_p_m2.iter().all(|v| v.is_finite())
            && m.heading_rad.is_none_or(f64::is_finite)
            && (m.heading_rad.is_none()
                || (m.var_heading_rad2.is_finite() && m.var_heading_rad2 > 0.0))
            && m.cov_p_m2.determinant() > 0.0
    }

    /// Fuses one measurement (`now_s` is the current time, used to prune the history).
    pub fn update(&mut self, now_s: f64, m: &PlatformMeasurement) -> UpdateOutcome {
        if !Self::finite(m) {
            return UpdateOutcome::Ignored;
        }
        let src = match m.source {
            MeasurementSource::Gps => 0,
            MeasurementSource::Vision => 1,
        };
        if !self.initialized {
            return match m.heading_rad {
                Some(h) => {
                    if m.source == MeasurementSource::Vision {
                        self.first_vision_s = m.t_s;
                    }
                    self.init_from(m, h);
                    self.after_accept(m, f64::NAN);
                    self.history.push_back(Entry {
                        meas: *m,
                        x: self.x,
                        p: self.p,
                    });
                    self.check_divergence();
                    UpdateOutcome::Initialized
                }
                None => UpdateOutcome::Ignored,
            };
        }
        // The tags just lost (the camera blind by the deck): for a few seconds the motion model
        // carried from the vision-anchored state beats a 2 Hz fix, whose error the process noise
        // would turn into a velocity error (10-20 cm after 1 s with 0.3 m fixes).
        let since_vision_s = m.t_s - self.status.t_last_vision_s;
        if m.source == MeasurementSource::Gps
            && (VISION_LAPSE_S..=self.params.gps_hold_after_vision_s).contains(&since_vision_s)
        {
            self.status.held_gps += 1;
            return UpdateOutcome::Held;
        }
        // The tags measure the platform in the autopilot's frame, whose drift (the autopilot's
        // own velocity error, centimetres per second) the GPS velocity does not share: while
        // the tags are in view or were lately, the GPS velocity would pull the speed by it
        // (static tuning seeds 0..100 landed 92 against 97 without it). It is fused on GPS
        // alone: in the Search and after the hold.
        let gps_velocity_ok =
            !(since_vision_s <= self.params.gps_hold_after_vision_s.max(VISION_LAPSE_S));
        let stripped;
        let m = if m.source == MeasurementSource::Gps && m.v_ne_mps.is_some() && !gps_velocity_ok {
            stripped = PlatformMeasurement {
                v_ne_mps: None,
                ..*m
            };
            &stripped
        } else {
            m
        };
        let first_vision_before = self.first_vision_s;
        if m.source == MeasurementSource::Vision {
            self.first_vision_s = self.first_vision_s.min(m.t_s);
        }
        let outcome = if m.t_s >= self.t_s {
            let (x, p, o) = self.fuse(self.t_s, &self.x, &self.p, m);
            if o.fused() {
                self.x = x;
                self.p = p;
                self.t_s = m.t_s;
                self.push_history(Entry { meas: *m, x, p });
            }
            o
        } else {
            self.insert_late(m)
        };
        if !(outcome.fused() || matches!(outcome, UpdateOutcome::Rejected { .. })) {
            // Not fused (too old, not invertible): the anchoring did not happen. A rejection
            // is settled below (a re-initialisation on it anchors).
            self.first_vision_s = first_vision_before;
        }
        let outcome = match outcome {
            UpdateOutcome::Accepted { nis } | UpdateOutcome::Manoeuvre { nis } => {
                if matches!(outcome, UpdateOutcome::Manoeuvre { .. }) {
                    self.status.manoeuvres += 1;
                }
                self.consecutive_rejects[src] = 0;
                self.after_accept(m, nis);
                outcome
            }
            UpdateOutcome::Rejected { nis, .. } => {
                self.status.last_nis = nis;
                match m.source {
                    MeasurementSource::Gps => self.status.rejected_gps += 1,
                    MeasurementSource::Vision => self.status.rejected_vision += 1,
                }
                self.consecutive_rejects[src] += 1;
                if self.consecutive_rejects[src] >= self.params.gate_reinit_count
                    && m.t_s >= self.t_s
                {
                    if let Some(h) = m.heading_rad.or(Some(self.x[3])) {
                        let mut m2 = *m;
                        if m.heading_rad.is_none() {
                            m2.var_heading_rad2 = self.p[(3, 3)];
                        }
                        // The motion is kept: the speed and yaw rate predicted to the
                        // measurement's time (their uncertainty back to the initial one). A
                        // platform does not stop because its position jumped; a speed of 0
                        // would make a moving deck look static to the landing.
                        let (xp, _) = propagate(&self.params, &self.x, &self.p, m.t_s - self.t_s);
                        self.init_from(&m2, h);
                        self.x[2] = xp[2];
                        self.x[4] = xp[4];
                        self.history.push_back(Entry {
                            meas: m2,
                            x: self.x,
                            p: self.p,
                        });
                    }
                    self.consecutive_rejects = [0; 2];
                    self.status.reinitialized += 1;
                    self.after_accept(m, nis);
                    UpdateOutcome::Reinitialized { nis }
                } else {
                    self.first_vision_s = first_vision_before;
                    outcome
                }
            }
            UpdateOutcome::TooOld => {
                self.status.too_old += 1;
                outcome
            }
            other => other,
        };
        self.prune(now_s);
        self.check_divergence();
        outcome
    }

    fn after_accept(&mut self, m: &PlatformMeasurement, nis: f64) {
        self.status.initialized = true;
        self.status.last_nis = nis;
        self.status.t_last_s = self.t_s;
        match m.source {
            MeasurementSource::Gps => {
                self.status.accepted_gps += 1;
                self.status.t_last_gps_s = self.status.t_last_gps_s.max(m.t_s);
                if self.status.t_last_gps_s.is_nan() {
                    self.status.t_last_gps_s = m.t_s;
                }
            }
            MeasurementSource::Vision => {
                self.status.accepted_vision += 1;
                self.status.t_last_vision_s = self.status.t_last_vision_s.max(m.t_s);
                if self.status.t_last_vision_s.is_nan() {
                    self.status.t_last_vision_s = m.t_s;
                }
            }
        }
    }

    fn push_history(&mut self, e: Entry) {
        if self.history.len() == HISTORY_CAPACITY {
            if let Some(old) = self.history.pop_front() {
                self.base = Some((old.meas.t_s, old.x, old.p));
            }
        }
        self.history.push_back(e);
    }

    fn prune(&mut self, now_s: f64) {
        let horizon = now_s - self.params.history_s;
        // Keep at least one entry so that the base stays consistent.
        while self.history.len() > 1 {
            match self.history.front() {
                Some(e) if e.meas.t_s < horizon => {
                    let e = *e;
                    self.history.pop_front();
                    self.base = Some((e.meas.t_s, e.x, e.p));
                }
                _ => break,
            }
        }
    }

    /// Inserts a late measurement at its time and re-applies every later one.
    fn insert_late(&mut self, m: &PlatformMeasurement) -> UpdateOutcome {
        let Some((t_base, x_base, p_base)) = self.base else {
            return UpdateOutcome::TooOld;
        };
        // The base is the posterior after a measurement at t_base: strictly older is too old.
        if m.t_s < t_base {
            return UpdateOutcome::TooOld;
        }
        let idx = self.history.partition_point(|e| e.meas.t_s <= m.t_s);
        let (t0, x0, p0) = if idx == 0 {
            (t_base, x_base, p_base)
        } else {
            let e = &self.history[idx - 1];
            (e.meas.t_s, e.x, e.p)
        };
        let (x, p, o) = self.fuse(t0, &x0, &p0, m);
        if !o.fused() {
            return o;
        }
        self.history.insert(idx, Entry { meas: *m, x, p });
        let (mut t, mut xc, mut pc) = (m.t_s, x, p);
        for i in (idx + 1)..self.history.len() {
            let later = self.history[i].meas;
            // A later measurement that the better state now gates out contributes only its
            // prediction step (fuse returns the prediction when it rejects).
            let (x1, p1, _) = self.fuse(t, &xc, &pc, &later);
            xc = x1;
            pc = p1;
            t = later.t_s;
            self.history[i].x = xc;
            self.history[i].p = pc;
        }
        self.x = xc;
        self.p = pc;
        self.t_s = t;
        self.status.replayed += 1;
        o
    }

    fn check_divergence(&mut self) {
        let finite = self.x.iter().chain(self.p.iter()).all(|v| v.is_finite());
        let sigma = estimate(self.t_s, &self.x, &self.p).sigma_pos_max_m();
        self.status.diverged =
            self.initialized && (!finite || sigma > self.params.diverged_sigma_pos_m);
    }

    /// Whether the estimate predicted to `now_s` has diverged (position sigma above the threshold
    /// or not finite): a failsafe input for the FSM.
    pub fn diverged_at(&self, now_s: f64) -> bool {
        match self.estimate_at(now_s) {
            None => false,
            Some(e) => {
                let s = e.sigma_pos_max_m();
                !s.is_finite() || s > self.params.diverged_sigma_pos_m || self.status.diverged
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Params;
    use nalgebra::Vector5;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    fn params() -> EkfParams {
        Params::defaults().unwrap().ekf
    }

    /// The default params without the GPS offset state and the hold (the paper's filter).
    fn paper_params() -> EkfParams {
        let mut p = params();
        p.gps_offset_sigma_m = 0.0;
        p.gps_hold_after_vision_s = 0.0;
        p.vision_heading_bias_sigma_rad = 0.0;
        p.maneuver_sigma_accel_mps2 = 0.0;
        p
    }

    /// The platform part of a state as a 5-vector [px, py, v, θ, θ̇].
    fn from_state(s: &PlatformState) -> Vector5<f64> {
        Vector5::new(
            s.p_ne_m.x,
            s.p_ne_m.y,
            s.speed_mps,
            s.heading_rad,
            s.yaw_rate_radps,
        )
    }

    /// The filter's mean motion over `dt` (the unicycle, the offset decaying).
    fn step(p: &EkfParams, x: &StateVec, dt: f64) -> StateVec {
        let mut y = with_state(x, &to_state(x).predict(dt));
        let phi = (-dt / p.gps_offset_tau_s).exp();
        y[5] *= phi;
        y[6] *= phi;
        y[BIAS_H] *= (-dt / p.vision_heading_bias_tau_s).exp();
        y
    }

    fn gps(
        t: f64,
        truth: &PlatformState,
        rng: &mut ChaCha8Rng,
        p: &EkfParams,
    ) -> PlatformMeasurement {
        let n = Normal::new(0.0, 1.0).unwrap();
        PlatformMeasurement {
            t_s: t,
            source: MeasurementSource::Gps,
            p_ne_m: truth.p_ne_m + Vector2::new(n.sample(rng), n.sample(rng)) * p.gps_sigma_pos_m,
            heading_rad: Some(wrap_pi(
                truth.heading_rad + n.sample(rng) * p.gps_sigma_heading_rad,
            )),
            cov_p_m2: Matrix2::identity() * p.gps_sigma_pos_m.powi(2),
            var_heading_rad2: p.gps_sigma_heading_rad.powi(2),
            p_d_m: None,
            var_d_m2: 0.0,
            v_ne_mps: None,
            var_v_m2ps2: 0.0,
        }
    }

    /// Runs a unicycle with constant speed/yaw rate, GPS at 2 Hz; returns, for every fix after
    /// the first 10 s, the NEES, the position error (m) and the heading error (rad).
    fn run(seed: u64, speed: f64, yaw_rate_dps: f64, secs: f64) -> Vec<(f64, f64, f64)> {
        let p = paper_params();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut ekf = PlatformEkf::new(&p).unwrap();
        let mut truth = PlatformState {
            p_ne_m: Vector2::new(-3.9, -0.1),
            speed_mps: speed,
            heading_rad: 0.4,
            yaw_rate_radps: yaw_rate_dps.to_radians(),
        };
        let mut out = vec![];
        let dt = 0.5;
        let mut t = 0.0;
        while t < secs {
            let m = gps(t, &truth, &mut rng, &p);
            ekf.update(t, &m);
            if t > 10.0 {
                let e = ekf.posterior().unwrap();
                let mut err = from_state(&truth) - from_state(&e.state);
                err[3] = wrap_pi(err[3]);
                let inv = e.cov.try_inverse().unwrap();
                let nees = (err.transpose() * inv * err)[(0, 0)];
                out.push((nees, err.fixed_rows::<2>(0).norm(), err[3]));
            }
            truth = truth.predict(dt);
            t += dt;
        }
        out
    }

    #[test]
    fn given_straight_and_turning_unicycle_when_filtered_then_converges_with_consistent_nees() {
        // The paper's 5-state filter (GPS only: the offset state would be unobservable, its
        // prior only widening the covariance; its own test is below).
        let p = paper_params();
        for (speed, yaw) in [(1.0, 0.0), (1.0, -4.0), (5.0, 2.0)] {
            let all: Vec<_> = (0..40)
                .flat_map(|seed| run(seed, speed, yaw, 40.0))
                .collect();
            let n = all.len() as f64;
            let mean_nees = all.iter().map(|s| s.0).sum::<f64>() / n;
            let rms_pos = (all.iter().map(|s| s.1 * s.1).sum::<f64>() / n).sqrt();
            let rms_hdg = (all.iter().map(|s| s.2 * s.2).sum::<f64>() / n).sqrt();
            // 5-dof NEES has mean 5 for a consistent filter. Over ~2400 correlated samples the
            // mean stays inside [2, 6.5]; the process noise is conservative (the truth has
            // none), so the mean may sit below 5 but never far above it.
            assert!(
                (2.0..6.5).contains(&mean_nees),
                "speed {speed} yaw {yaw}: NEES {mean_nees}"
            );
            eprintln!(
                "speed {speed} m/s, yaw rate {yaw} deg/s: mean NEES {mean_nees:.2}, \
                 pos RMS {rms_pos:.3} m, heading RMS {:.2} deg",
                rms_hdg.to_degrees()
            );
            // Filtering must beat the raw fixes (raw 2-D RMS is sqrt(2)·σ_gps): 0.85 leaves
            // room for the fast platform, whose position the filter must follow more tightly.
            let raw_pos = std::f64::consts::SQRT_2 * p.gps_sigma_pos_m;
            assert!(
                rms_pos < 0.85 * raw_pos,
                "speed {speed} yaw {yaw}: pos RMS {rms_pos}"
            );
            assert!(
                rms_hdg < 0.85 * p.gps_sigma_heading_rad,
                "speed {speed} yaw {yaw}: heading RMS {rms_hdg}"
            );
        }
    }

    #[test]
    fn given_converged_filter_when_gps_jumps_5m_then_rejected_and_reported() {
        let p = params();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut ekf = PlatformEkf::new(&p).unwrap();
        let mut truth = PlatformState {
            p_ne_m: Vector2::zeros(),
            speed_mps: 1.0,
            heading_rad: 0.0,
            yaw_rate_radps: 0.0,
        };
        let mut t = 0.0;
        for _ in 0..40 {
            ekf.update(t, &gps(t, &truth, &mut rng, &p));
            truth = truth.predict(0.5);
            t += 0.5;
        }
        let before = ekf.posterior().unwrap();
        let mut m = gps(t, &truth, &mut rng, &p);
        m.p_ne_m += Vector2::new(5.0, 0.0);
        let o = ekf.update(t, &m);
        assert!(
            matches!(o, UpdateOutcome::Rejected { nis, gate } if nis > gate),
            "{o:?}"
        );
        assert_eq!(ekf.status().rejected_gps, 1);
        // The state is untouched by the outlier.
        assert_eq!(ekf.posterior().unwrap().state, before.state);
        // A good fix afterwards is accepted again.
        let o = ekf.update(t + 0.5, &gps(t + 0.5, &truth.predict(0.5), &mut rng, &p));
        assert!(matches!(o, UpdateOutcome::Accepted { .. }), "{o:?}");
    }

    /// A platform standing 10 s, then pulling away north at 2 m/s² to 5 m/s (the truck
    /// scenario's launch), GPS at 2 Hz (with its velocity when `with_velocity`); returns the
    /// filter's largest speed error after the ramp's first second and its status.
    fn launch(p: &EkfParams, seed: u64, with_velocity: bool) -> (f64, EkfStatus) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut ekf = PlatformEkf::new(p).unwrap();
        let mut truth = PlatformState {
            p_ne_m: Vector2::new(-15.0, 0.0),
            speed_mps: 0.0,
            heading_rad: 0.0,
            yaw_rate_radps: 0.0,
        };
        let (dt, mut t, mut worst) = (0.01, 0.0, 0.0_f64);
        let mut next_fix = 0.0;
        while t < 20.0 {
            if t + 1e-9 >= next_fix {
                let mut m = gps(t, &truth, &mut rng, p);
                if with_velocity {
                    let n = Normal::new(0.0, p.gps_sigma_vel_mps).unwrap();
                    let v = Vector2::new(truth.speed_mps, 0.0);
                    m.v_ne_mps = Some(v + Vector2::new(n.sample(&mut rng), n.sample(&mut rng)));
                    m.var_v_m2ps2 = p.gps_sigma_vel_mps.powi(2);
                }
                ekf.update(t, &m);
                next_fix += 0.5;
                if t > 11.0 {
                    let e = ekf.estimate_at(t).unwrap();
                    worst = worst.max((e.state.speed_mps - truth.speed_mps).abs());
                }
            }
            let a = if t >= 10.0 && truth.speed_mps < 5.0 {
                2.0
            } else {
                0.0
            };
            truth.p_ne_m.x += (truth.speed_mps + 0.5 * a * dt) * dt;
            truth.speed_mps = (truth.speed_mps + a * dt).min(5.0);
            t += dt;
        }
        (worst, ekf.status())
    }

    /// Given a platform pulling away at 2 m/s² and GPS alone (position, heading, velocity), when
    /// the manoeuvre hypothesis is on, then its fixes are fused as they come (no
    /// re-initialisation) and the speed is known within 0.4 m/s from the ramp's first second on
    /// (seeds 0..5 gave 0.13-0.27; one fix interval of the ramp is 1 m/s); with it off, the fixes
    /// are gated out until the filter re-initialises, the speed seconds stale.
    #[test]
    fn given_a_platform_pulling_away_when_the_manoeuvre_hypothesis_is_on_then_its_fixes_are_fused()
    {
        let p = params();
        assert!(p.maneuver_sigma_accel_mps2 > p.sigma_accel_mps2);
        let mut off = p.clone();
        off.maneuver_sigma_accel_mps2 = 0.0;
        for seed in 0..5 {
            let (worst, st) = launch(&p, seed, true);
            assert_eq!(st.reinitialized, 0, "seed {seed}: {st:?}");
            assert!(st.manoeuvres >= 1, "seed {seed}: {st:?}");
            assert!(worst < 0.4, "seed {seed}: speed error {worst} m/s");
            // Positions alone: fused too (no re-initialisation), the speed learnt later.
            let (_, st) = launch(&p, seed, false);
            assert_eq!(st.reinitialized, 0, "seed {seed}, positions only: {st:?}");
            // Without the hypothesis the fixes are gated out, velocity and all.
            let (worst, st) = launch(&off, seed, true);
            assert!(st.reinitialized >= 1 && st.manoeuvres == 0, "{st:?}");
            assert!(
                worst > 2.0,
                "seed {seed}: without it the speed lags: {worst} m/s"
            );
        }
    }

    #[test]
    fn given_persistent_offset_when_repeatedly_rejected_then_reinitialises() {
        let p = params();
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let mut ekf = PlatformEkf::new(&p).unwrap();
        let truth = PlatformState {
            p_ne_m: Vector2::zeros(),
            speed_mps: 0.0,
            heading_rad: 0.0,
            yaw_rate_radps: 0.0,
        };
        let mut t = 0.0;
        for _ in 0..20 {
            ekf.update(t, &gps(t, &truth, &mut rng, &p));
            t += 0.5;
        }
        let moved = PlatformState {
            p_ne_m: Vector2::new(20.0, 0.0),
            ..truth
        };
        let mut outcomes = vec![];
        for _ in 0..p.gate_reinit_count {
            outcomes.push(ekf.update(t, &gps(t, &moved, &mut rng, &p)));
            t += 0.5;
        }
        assert!(
            matches!(outcomes.last(), Some(UpdateOutcome::Reinitialized { .. })),
            "{outcomes:?}"
        );
        assert!((ekf.posterior().unwrap().state.p_ne_m - moved.p_ne_m).norm() < 1.5);
        assert_eq!(ekf.status().reinitialized, 1);
    }

    #[test]
    fn given_a_moving_platform_when_its_position_jumps_and_reinitialises_then_the_speed_is_kept() {
        let p = params();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut ekf = PlatformEkf::new(&p).unwrap();
        let mut truth = PlatformState {
            p_ne_m: Vector2::zeros(),
            speed_mps: 1.0,
            heading_rad: 0.3,
            yaw_rate_radps: 0.0,
        };
        let mut t = 0.0;
        // Given 20 s of 2 Hz fixes of a platform at 1 m/s: the speed is learned.
        for _ in 0..40 {
            ekf.update(t, &gps(t, &truth, &mut rng, &p));
            t += 0.5;
            truth = truth.predict(0.5);
        }
        let learned = ekf.posterior().unwrap().state.speed_mps;
        assert!((learned - 1.0).abs() < 0.2, "{learned}");
        // When its fixes jump 20 m sideways until the filter re-initialises,
        let mut outcomes = vec![];
        for _ in 0..p.gate_reinit_count {
            let mut jumped = truth;
            jumped.p_ne_m += Vector2::new(0.0, 20.0);
            outcomes.push(ekf.update(t, &gps(t, &jumped, &mut rng, &p)));
            t += 0.5;
            truth = truth.predict(0.5);
        }
        assert!(
            matches!(outcomes.last(), Some(UpdateOutcome::Reinitialized { .. })),
            "{outcomes:?}"
        );
        // Then the speed is the one predicted, not 0 (a moving deck does not look static).
        let after = ekf.posterior().unwrap().state.speed_mps;
        assert!((after - learned).abs() < 0.3, "{after} vs {learned}");
    }

    #[test]
    fn given_late_vision_measurement_when_inserted_then_equals_in_order_processing() {
        // Without the GPS hold: it judges a fix by the vision in hand, so it depends on the
        // arrival order by design (here vision comes 0.2 s late, past VISION_LAPSE_S).
        let mut p = params();
        p.gps_hold_after_vision_s = 0.0;
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut truth = PlatformState {
            p_ne_m: Vector2::new(1.0, 1.0),
            speed_mps: 1.0,
            heading_rad: 0.5,
            yaw_rate_radps: -0.07,
        };
        let mut ms = vec![];
        let mut t = 0.0;
        for i in 0..30 {
            let mut m = gps(t, &truth, &mut rng, &p);
            if i % 3 == 2 {
                m.source = MeasurementSource::Vision;
                m.cov_p_m2 = Matrix2::identity() * 0.02f64.powi(2);
                m.var_heading_rad2 = 1f64.to_radians().powi(2);
                m.p_ne_m = truth.p_ne_m + Vector2::new(0.01, -0.01);
                m.heading_rad = Some(truth.heading_rad);
            }
            ms.push(m);
            truth = truth.predict(0.1);
            t += 0.1;
        }
        let mut in_order = PlatformEkf::new(&p).unwrap();
        for m in &ms {
            in_order.update(m.t_s, m);
        }
        // Deliver every vision measurement 0.25 s late (after the next two GPS fixes).
        let mut late = PlatformEkf::new(&p).unwrap();
        let mut pending: Vec<PlatformMeasurement> = vec![];
        for m in &ms {
            let now = m.t_s;
            if m.source == MeasurementSource::Vision {
                pending.push(*m);
            } else {
                late.update(now, m);
            }
            pending.retain(|v| {
                if now - v.t_s >= 0.2 - 1e-9 {
                    late.update(now, v);
                    false
                } else {
                    true
                }
            });
        }
        for v in pending {
            late.update(v.t_s + 0.3, &v);
        }
        let a = in_order.posterior().unwrap();
        let b = late.posterior().unwrap();
        assert!(late.status().replayed > 0);
        assert!((from_state(&a.state) - from_state(&b.state)).norm() < 1e-9);
        assert!((a.cov - b.cov).norm() < 1e-9);
    }

    #[test]
    fn given_measurement_older_than_history_when_received_then_too_old_and_state_unchanged() {
        let p = params();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let truth = PlatformState {
            p_ne_m: Vector2::zeros(),
            speed_mps: 0.0,
            heading_rad: 0.0,
            yaw_rate_radps: 0.0,
        };
        let mut ekf = PlatformEkf::new(&p).unwrap();
        for i in 0..20 {
            let t = i as f64 * 0.5;
            ekf.update(t, &gps(t, &truth, &mut rng, &p));
        }
        let before = ekf.posterior().unwrap();
        let old = gps(1.0, &truth, &mut rng, &p);
        assert_eq!(ekf.update(9.5, &old), UpdateOutcome::TooOld);
        assert_eq!(ekf.status().too_old, 1);
        assert_eq!(ekf.posterior().unwrap(), before);
    }

    #[test]
    fn given_heading_across_pi_when_filtered_then_no_wrap_glitch() {
        let p = params();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut ekf = PlatformEkf::new(&p).unwrap();
        let mut truth = PlatformState {
            p_ne_m: Vector2::zeros(),
            speed_mps: 1.0,
            heading_rad: std::f64::consts::PI - 0.2,
            yaw_rate_radps: 0.1,
        };
        let mut t = 0.0;
        let mut max_z: f64 = 0.0;
        for _ in 0..60 {
            ekf.update(t, &gps(t, &truth, &mut rng, &p));
            let e = ekf.posterior().unwrap();
            // Heading error in units of the filter's own sigma: a wrap glitch would be ~2π/σ.
            let z = wrap_pi(e.state.heading_rad - truth.heading_rad).abs() / e.cov[(3, 3)].sqrt();
            max_z = max_z.max(z);
            assert!(e.state.heading_rad.abs() <= std::f64::consts::PI + 1e-12);
            truth = truth.predict(0.5);
            t += 0.5;
        }
        assert!(max_z < 4.0, "heading error {max_z} sigma");
        assert_eq!(ekf.status().rejected_gps, 0);
    }

    #[test]
    fn given_estimate_when_predicted_then_mean_follows_unicycle_and_covariance_grows() {
        let p = params();
        let mut ekf = PlatformEkf::new(&p).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let truth = PlatformState {
            p_ne_m: Vector2::zeros(),
            speed_mps: 2.0,
            heading_rad: 0.3,
            yaw_rate_radps: 0.05,
        };
        ekf.update(0.0, &gps(0.0, &truth, &mut rng, &p));
        let e0 = ekf.posterior().unwrap();
        let e1 = ekf.estimate_at(2.0).unwrap();
        assert_eq!(e1.state, e0.state.predict(2.0));
        assert!(e1.cov.trace() > e0.cov.trace());
        assert!(!ekf.diverged_at(2.0));
        assert!(
            ekf.diverged_at(60.0),
            "a minute without fixes must count as diverged"
        );
    }

    /// The tag headings of [`blind_run`]: constant error, per-frame noise (1 sigma) and the
    /// variance the filter is told, rad / rad².
    struct TagHeading {
        bias_rad: f64,
        noise_rad: f64,
        var_rad2: f64,
    }

    /// `truth` seen by vision in the autopilot's frame (offset from the GPS frame by `offset`)
    /// at 30 Hz with GPS at 2 Hz for 6 s, then by GPS alone for 1 s (the camera blind by the
    /// deck): the error of the estimate against the truth in the autopilot's frame at the end
    /// (north, east), m.
    fn blind_run(
        p: &EkfParams,
        seed: u64,
        mut truth: PlatformState,
        offset: Vector2<f64>,
        h: &TagHeading,
    ) -> Vector2<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = Normal::new(0.0, 1.0).unwrap();
        let mut ekf = PlatformEkf::new(p).unwrap();
        let (dt, sigma_v) = (1.0 / 30.0, 0.02);
        for k in 0..210 {
            let t = k as f64 * dt;
            if k % 15 == 0 {
                ekf.update(t, &gps(t, &truth, &mut rng, p));
            }
            if k < 180 {
                let noise = Vector2::new(n.sample(&mut rng), n.sample(&mut rng)) * sigma_v;
                let m = PlatformMeasurement {
                    t_s: t,
                    source: MeasurementSource::Vision,
                    p_ne_m: truth.p_ne_m + offset + noise,
                    heading_rad: Some(
                        truth.heading_rad + h.bias_rad + n.sample(&mut rng) * h.noise_rad,
                    ),
                    cov_p_m2: Matrix2::identity() * sigma_v.powi(2),
                    var_heading_rad2: h.var_rad2,
                    p_d_m: None,
                    var_d_m2: 0.0,
                    v_ne_mps: None,
                    var_v_m2ps2: 0.0,
                };
                ekf.update(t, &m);
            }
            truth = truth.predict(dt);
        }
        let e = ekf.estimate_at(210.0 * dt).unwrap();
        e.state.p_ne_m - (truth.p_ne_m + offset)
    }

    /// [`blind_run`] of a platform turning at 4 deg/s with unbiased tag headings.
    fn blind_by_the_deck(p: &EkfParams, seed: u64, offset: Vector2<f64>) -> Vector2<f64> {
        let truth = PlatformState {
            p_ne_m: Vector2::new(-3.9, -0.1),
            speed_mps: 1.0,
            heading_rad: 0.0,
            yaw_rate_radps: 4f64.to_radians(),
        };
        let h = TagHeading {
            bias_rad: 0.0,
            noise_rad: 0.01,
            var_rad2: 1e-4,
        };
        blind_run(p, seed, truth, offset, &h)
    }

    /// [`blind_run`] of a truck at 5 m/s, straight north, whose tag headings are
    /// `heading_bias_rad` off (the autopilot's yaw error, which turns the tag's measured heading
    /// but not the track of its positions): the cross-track error at the end, m.
    fn blind_truck(p: &EkfParams, seed: u64, heading_bias_rad: f64, sigma_h_rad: f64) -> f64 {
        let truth = PlatformState {
            p_ne_m: Vector2::new(-10.0, 0.0),
            speed_mps: 5.0,
            heading_rad: 0.0,
            yaw_rate_radps: 0.0,
        };
        let h = TagHeading {
            bias_rad: heading_bias_rad,
            noise_rad: 0.005,
            var_rad2: sigma_h_rad.powi(2),
        };
        blind_run(p, seed, truth, Vector2::zeros(), &h).y
    }

    #[test]
    fn given_a_yaw_biased_tag_heading_when_its_sigma_covers_the_bias_then_the_track_sets_the_course(
    ) {
        // Given a 1.5 deg error of the autopilot's yaw in every tag heading, on a 5 m/s truck,
        // and a filter without the bias state (vision_heading_bias_sigma_deg = 0)
        let mut p = params();
        p.vision_heading_bias_sigma_rad = 0.0;
        let bias = 1.5f64.to_radians();
        let mean_abs = |sigma_deg: f64| {
            (0..50)
                .map(|s| blind_truck(&p, s, bias, sigma_deg.to_radians()).abs())
                .sum::<f64>()
                / 50.0
        };
        // When the filter takes the headings as 0.5 deg noise (independent per frame) or as
        // 3 deg
        let (tight, wide) = (mean_abs(0.5), mean_abs(3.0));
        eprintln!("cross-track error after 1 s blind: {tight:.3} m (0.5 deg), {wide:.3} m (3 deg)");
        // Then the tight filter drives along the biased heading (5 m/s x sin 1.5 deg: 0.13 m
        // after 1 s blind, more with the yaw rate the bias's changes spin up; measured 0.26 m),
        // the wide one mostly along the positions' track (measured 0.085 m: the per-frame
        // headings still pull the course by about a degree)
        assert!(tight > 0.13, "tight: {tight} m");
        assert!(wide < 0.12, "wide: {wide} m");
        assert!(wide < 0.5 * tight, "{wide} vs {tight} m");
    }

    #[test]
    fn given_a_yaw_biased_tag_heading_when_the_bias_is_a_state_then_the_blind_track_follows_the_course(
    ) {
        // Given tag headings 1.5 or 3 deg off (the autopilot's yaw error) on a 5 m/s truck,
        // told as 0.5 deg noise, and the filter with and without the bias state
        let with = params();
        assert!(with.vision_heading_bias_sigma_rad > 0.0);
        let mut without = with.clone();
        without.vision_heading_bias_sigma_rad = 0.0;
        for bias_deg in [1.5f64, 3.0] {
            let mean_abs = |p: &EkfParams| {
                (0..50)
                    .map(|s| blind_truck(p, s, bias_deg.to_radians(), 0.5f64.to_radians()).abs())
                    .sum::<f64>()
                    / 50.0
            };
            // When the camera is blind for 1 s after 6 s of tags
            let (a, b) = (mean_abs(&with), mean_abs(&without));
            eprintln!("bias {bias_deg} deg: cross-track {a:.3} m with the state, {b:.3} m without");
            // Then with the state the course comes from the track (the bias learned in 6 s at
            // 5 m/s; measured 0.036 and 0.037 m), without it the platform is carried along the
            // biased heading (at least 5 m/s x sin(bias) x 1 s; measured 0.26 and 0.31 m)
            let drift = 5.0 * bias_deg.to_radians().sin();
            assert!(b > drift, "without: {b} m");
            assert!(a < 0.3 * b, "with: {a} m vs {b} m");
            assert!(a < 0.05, "with: {a} m");
        }
    }

    #[test]
    fn given_gps_alone_then_the_offset_state_leaves_the_papers_filter_unchanged() {
        // Given fixes of a turning platform and no vision (following on GPS, `--camera none`)
        let (with, paper) = (params(), paper_params());
        assert!(with.gps_offset_sigma_m > 0.0);
        let (mut a, mut b) = (
            PlatformEkf::new(&with).unwrap(),
            PlatformEkf::new(&paper).unwrap(),
        );
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut truth = PlatformState {
            p_ne_m: Vector2::zeros(),
            speed_mps: 1.0,
            heading_rad: 0.2,
            yaw_rate_radps: 0.1,
        };
        for k in 0..120 {
            let t = 0.5 * f64::from(k);
            let m = gps(t, &truth, &mut rng, &with);
            // When both filters take them
            a.update(t, &m);
            b.update(t, &m);
            truth = truth.predict(0.5);
        }
        // Then the estimates are the same (the offset is unobservable without vision: it
        // stays at 0 and takes no share of the innovations)
        let (ea, eb) = (a.posterior().unwrap(), b.posterior().unwrap());
        assert!((from_state(&ea.state) - from_state(&eb.state)).norm() < 1e-9);
        assert!((ea.cov - eb.cov).norm() < 1e-9);
        assert_eq!(ea.gps_offset_ne_m, Vector2::zeros());
    }

    #[test]
    fn given_the_gps_frame_offset_when_vision_is_lost_then_the_fixes_do_not_pull_the_estimate() {
        // Given the autopilot's frame 0.5 m off the GPS frame (EKF2's own position error)
        let offset = Vector2::new(0.4, -0.3);
        let toward_gps = -offset.normalize();
        let with = params();
        assert!(with.gps_offset_sigma_m > 0.0 && with.gps_hold_after_vision_s >= 1.0);
        let mut without = with.clone();
        without.gps_offset_sigma_m = 0.0;
        without.gps_hold_after_vision_s = 0.0;
        // When the camera loses the tags and GPS alone comes for 1 s: the mean error over 200
        // runs along the offset (the pull towards the GPS frame) and its spread
        let stats = |p: &EkfParams| {
            let e: Vec<Vector2<f64>> = (0..200).map(|s| blind_by_the_deck(p, s, offset)).collect();
            let pull = e.iter().map(|v| v.dot(&toward_gps)).sum::<f64>() / 200.0;
            let rms = (e.iter().map(|v| v.norm_squared()).sum::<f64>() / 200.0).sqrt();
            (pull, rms)
        };
        let ((pull_with, rms_with), (pull_without, rms_without)) = (stats(&with), stats(&without));
        eprintln!(
            "after 1 s blind: pull {pull_with:.3} m, rms {rms_with:.3} m with the offset state \
             and the hold; pull {pull_without:.3} m, rms {rms_without:.3} m without"
        );
        // Then the paper's filter is pulled towards the GPS frame (each fix's innovation holds
        // the offset; measured 4.8 cm) and its spread is wider (the fixes' error turned into
        // speed: measured 0.18 vs 0.11 m); with the offset state and the hold the mean pull is
        // within the mean's noise (200 runs of a ~0.1 m spread: its sigma is ~7 mm)
        assert!(pull_without > 0.012, "without: pull {pull_without} m");
        assert!(pull_with.abs() < 0.012, "with: pull {pull_with} m");
        assert!(
            rms_with < 0.9 * rms_without,
            "rms {rms_with} vs {rms_without} m"
        );
    }

    #[test]
    fn given_analytic_jacobian_then_matches_finite_differences() {
        let p = params();
        for w in [0.0, 1e-7, 0.3, -0.7] {
            let x = StateVec::from_column_slice(&[1.0, -2.0, 1.5, 0.7, w, 0.3, -0.2, 0.04]);
            let dt = 0.5;
            let (_, p1) = propagate(&p, &x, &StateCov::zeros(), dt);
            // With P = 0, P1 = Q; use P = e_i e_iᵀ to extract F columns: F e_i e_iᵀ Fᵀ.
            let mut fd = StateCov::zeros();
            for i in 0..8 {
                let h = 1e-6;
                let mut a = x;
                let mut b = x;
                a[i] += h;
                b[i] -= h;
                let fa = step(&p, &a, dt);
                let fb = step(&p, &b, dt);
                let mut col = (fa - fb) / (2.0 * h);
                col[3] = wrap_pi(fa[3] - fb[3]) / (2.0 * h);
                fd.set_column(i, &col);
            }
            for i in 0..8 {
                let mut e = StateCov::zeros();
                e[(i, i)] = 1.0;
                let (_, pi) = propagate(&p, &x, &e, dt);
                let got = pi - p1;
                let want = fd.column(i) * fd.column(i).transpose();
                assert!((got - want).norm() < 1e-5, "w {w} col {i}: {got} vs {want}");
            }
        }
    }

    #[test]
    fn chi2_quantiles_match_tables() {
        // Table values: χ²(0.99, 2) = 9.2103, χ²(0.99, 3) = 11.3449, χ²(0.999, 3) = 16.2662.
        assert!((chi2_quantile(0.99, 2) - 9.2103).abs() < 1e-3);
        assert!((chi2_quantile(0.99, 3) - 11.3449).abs() < 1e-3);
        assert!((chi2_quantile(0.999, 3) - 16.2662).abs() < 1e-3);
    }

    #[test]
    fn position_only_fix_cannot_initialise_but_updates_later() {
        let p = params();
        let mut ekf = PlatformEkf::new(&p).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let truth = PlatformState {
            p_ne_m: Vector2::zeros(),
            speed_mps: 0.0,
            heading_rad: 0.0,
            yaw_rate_radps: 0.0,
        };
        let mut m = gps(0.0, &truth, &mut rng, &p);
        m.heading_rad = None;
        assert_eq!(ekf.update(0.0, &m), UpdateOutcome::Ignored);
        assert_eq!(
            ekf.update(0.5, &gps(0.5, &truth, &mut rng, &p)),
            UpdateOutcome::Initialized
        );
        let mut m = gps(1.0, &truth, &mut rng, &p);
        m.heading_rad = None;
        assert!(matches!(
            ekf.update(1.0, &m),
            UpdateOutcome::Accepted { .. }
        ));
        let _ = rng.random::<f64>();
    }
}
