//! The app's model of the blower wind behind the platform (paper II-C, Fig. 5): mean speed
//! v_w(l) and standard deviation σ(l) as functions of the distance l behind the vertical plate,
//! blowing backwards along the platform heading, from the `[wind]` table of the params.
//!
//! Geometry: with P the platform reference point and u the heading unit vector,
//! l = −(p − P)·u (distance behind the plate) and the lateral offset d = |(p − P)·u⊥|. Inside
//! the table (`distance_m[0] <= l <= distance_m[last]`) the values are interpolated linearly; for
//! `0 <= l < distance_m[0]` (over the deck) the first entry holds; beyond the last entry the wind
//! fades linearly to zero over one table spacing; in front of the plate (l < 0) or beyond
//! `half_width_m` sideways only the ambient wind remains.
//!
//! With `frame = "platform"` the blowers ride on the platform and the table is the air relative
//! to it: v_w = v_amb + w (v_p − mean(l) u), with v_p = s (cos ψ, sin ψ) the estimated platform
//! velocity and w the field's presence (1 over the table, the same linear fade beyond it, 0
//! outside). With `frame = "ground"`: v_w = v_amb − mean(l) u.

use crate::estimation::PlatformState;
use crate::params::{WindAdaptParams, WindFrame, WindParams};
use nalgebra::{Vector2, Vector3};

/// Wind model output at one point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindSample {
    /// Mean wind velocity (north, east, down), m/s, ambient included.
    pub v_w_ned_mps: Vector3<f64>,
    /// Standard deviation of the blower wind speed along its direction, m/s.
    pub sigma_mps: f64,
    /// Unit vector of the blower wind direction (zero outside the field).
    pub u_w_ned: Vector3<f64>,
    /// Distance behind the vertical plate, m (negative in front of it).
    pub distance_behind_m: f64,
    /// The table's mean speed here before the scale (the field's presence included), m/s: the
    /// mean wind grows by `u_w_ned` times this per unit of scale.
    pub mean_table_mps: f64,
}

/// Wind profile lookup. Allocation-free after `new`.
#[derive(Debug, Clone)]
pub struct WindModel {
    params: WindParams,
    scale: f64,
}

impl WindModel {
    /// Builds the model from validated params (scale 1: the table as written).
    pub fn new(params: &WindParams) -> Self {
        Self {
            params: params.clone(),
            scale: 1.0,
        }
    }

    /// Scales the table's mean and sigma by `scale` from now on ([`WindAdapter`]).
    pub fn set_scale(&mut self, scale: f64) {
        if scale.is_finite() && scale >= 0.0 {
            self.scale = scale;
        }
    }

    /// The scale in use.
    pub fn scale(&self) -> f64 {
        self.scale
    }

    /// Presence of the blower field at distance `l` behind the plate, before the lateral cut:
    /// 1 over the table, fading linearly to 0 over one table spacing beyond it, 0 in front of the
    /// plate (0..1).
    pub fn presence(&self, l: f64) -> f64 {
        let d = &self.params.distance_m;
        let n = d.len();
        if n == 0 || l < 0.0 || !l.is_finite() {
            return 0.0;
        }
        if l <= d[n - 1] || n < 2 {
            return 1.0;
        }
        (1.0 - (l - d[n - 1]) / (d[n - 1] - d[n - 2])).max(0.0)
    }

    /// (mean, sigma) of the blower wind at distance `l` behind the plate, before the lateral cut.
    pub fn profile(&self, l: f64) -> (f64, f64) {
        let w = &self.params;
        let d = &w.distance_m;
        let n = d.len();
        if n == 0 || l < 0.0 || !l.is_finite() {
            return (0.0, 0.0);
        }
        if l <= d[0] {
            return (w.mean_mps[0], w.sigma_mps[0]);
        }
        for i in 1..n {
            if l <= d[i] {
                let f = (l - d[i - 1]) / (d[i] - d[i - 1]);
                return (
                    w.mean_mps[i - 1] + f * (w.mean_mps[i] - w.mean_mps[i - 1]),
                    w.sigma_mps[i - 1] + f * (w.sigma_mps[i] - w.sigma_mps[i - 1]),
                );
            }
        }
        let fade = self.presence(l);
        (w.mean_mps[n - 1] * fade, w.sigma_mps[n - 1] * fade)
    }

    /// Wind at the UAV position `p_ned_m` given the platform estimate.
    pub fn sample(&self, p_ned_m: &Vector3<f64>, platform: &PlatformState) -> WindSample {
        let u = platform.heading_unit();
        let rel = Vector2::new(p_ned_m.x, p_ned_m.y) - platform.p_ne_m;
        let l = -rel.dot(&u);
        let lateral = (rel.x * -u.y + rel.y * u.x).abs();
        let amb = Vector3::from(self.params.ambient_ned_mps);
        let (mean, sigma, presence) = if lateral <= self.params.half_width_m {
            let (m, s) = self.profile(l);
            (m, s, self.presence(l))
        } else {
            (0.0, 0.0, 0.0)
        };
        let u_w = if mean > 0.0 || sigma > 0.0 {
            Vector3::new(-u.x, -u.y, 0.0)
        } else {
            Vector3::zeros()
        };
        let carried = match self.params.frame {
            WindFrame::Platform => Vector3::new(u.x, u.y, 0.0) * (platform.speed_mps * presence),
            WindFrame::Ground => Vector3::zeros(),
        };
        WindSample {
            v_w_ned_mps: amb + u_w * (mean * self.scale) + carried,
            sigma_mps: sigma * self.scale,
            u_w_ned: u_w,
            distance_behind_m: l,
            mean_table_mps: mean,
        }
    }
}

/// One tick of the wind adaptation's input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindAdaptInput {
    /// The autopilot's velocity, north and east, m/s.
    pub v_ne_mps: Vector2<f64>,
    /// The thrust's horizontal acceleration (measured attitude, the specific thrust flown),
    /// north and east, m/s².
    pub a_thrust_ne_mps2: Vector2<f64>,
    /// The model's drag at the scale in use, north and east, m/s².
    pub f_model_ne_mps2: Vector2<f64>,
    /// Its change per unit of scale, g = ∂f/∂s, north and east, m/s².
    pub g_ne_mps2: Vector2<f64>,
    /// Whether this sample counts (in the field by the table, low over the deck, free flight).
    pub in_field: bool,
}

/// The adaptation's state, for the log.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct WindAdaptStatus {
    /// The table's scale now.
    pub scale: f64,
    /// Time the samples counted, s.
    pub in_field_s: f64,
    /// Last filtered drag residual f_m − f(s), north and east, m/s².
    pub residual_ne_mps2: [f64; 2],
}

/// Online scale of the blower table (the paper's future work: a wind it was not told).
///
/// The table's mean is taken as off by one factor s (sigma with it: the table's turbulence
/// intensity σ/mean is kept). The measured drag is the derivative of the autopilot's velocity
/// minus the thrust's acceleration, f_m = v̇ − a_T (horizontal: the vertical is the hover
/// estimate's); the model's is f(s) = f̂(v_w(s) − v) with v_w(s) = v_amb + carried + s m(l) u_w.
/// Both pass one first-order filter of time constant τ_f (the derivative as that of the
/// filtered velocity), so the filter's lag cancels; then, while the sample counts, the
/// normalised gradient law
///
/// ṡ = (1/τ_a) gᵀ (f_m − f(s)) / (|g|² + g₀²),  g = ∂f/∂s,
///
/// bounded to [s_min, s_max]. Near s* the error is g (s* − s), so s relaxes to s* with the time
/// constant τ_a (|g|² + g₀²) / |g|². The filters start over after a gap (the first τ_f of a
/// stretch in the field does not count).
#[derive(Debug, Clone)]
pub struct WindAdapter {
    p: WindAdaptParams,
    scale: f64,
    last_t_s: Option<f64>,
    v_f: Vector2<f64>,
    a_thrust_f: Vector2<f64>,
    f_model_f: Vector2<f64>,
    g_f: Vector2<f64>,
    field_since_s: Option<f64>,
    status: WindAdaptStatus,
}

impl WindAdapter {
    /// Builds the adaptation from validated params (scale 1).
    pub fn new(params: &WindParams) -> Self {
        let mut a = Self {
            p: params.adapt.clone(),
            scale: 1.0,
            last_t_s: None,
            v_f: Vector2::zeros(),
            a_thrust_f: Vector2::zeros(),
            f_model_f: Vector2::zeros(),
            g_f: Vector2::zeros(),
            field_since_s: None,
            status: WindAdaptStatus::default(),
        };
        a.reset();
        a
    }

    /// Back to scale 1 and empty filters.
    pub fn reset(&mut self) {
        self.scale = 1.0;
        self.last_t_s = None;
        self.field_since_s = None;
        self.status = WindAdaptStatus {
            scale: 1.0,
            ..WindAdaptStatus::default()
        };
    }

    /// Whether the params enable it.
    pub fn enabled(&self) -> bool {
        self.p.enable
    }

    /// The params' bound on whether a sample may count: the table's mean here and the height
    /// above the deck (m; `None`: unknown, no sample).
    pub fn admits(&self, mean_table_mps: f64, height_above_deck_m: Option<f64>) -> bool {
        self.p.enable
            && mean_table_mps >= self.p.min_mean_mps.max(1e-6)
            && height_above_deck_m.is_some_and(|h| h <= self.p.max_height_above_deck_m)
    }

    /// One sample at `now_s`; returns the scale.
    pub fn update(&mut self, now_s: f64, input: &WindAdaptInput) -> f64 {
        if !self.p.enable {
            return self.scale;
        }
        let dt = match self.last_t_s {
            Some(t) if now_s > t && now_s - t <= 0.1 => now_s - t,
            Some(t) if now_s <= t => return self.scale,
            _ => {
                // First sample or a gap: the filters start over here.
                self.last_t_s = Some(now_s);
                self.v_f = input.v_ne_mps;
                self.a_thrust_f = input.a_thrust_ne_mps2;
                self.f_model_f = input.f_model_ne_mps2;
                self.g_f = input.g_ne_mps2;
                self.field_since_s = None;
                return self.scale;
            }
        };
        self.last_t_s = Some(now_s);
        let alpha = (dt / self.p.filter_s).min(1.0);
        // The derivative of the filtered velocity, (v − v_f) / τ_f, holds the accelerations up
        // to the last tick (the velocity now is their effect), so it is compared with the
        // filtered accelerations before this tick's step: the two recursions are then the
        // same, w_k = (1 − α) w_{k−1} + α a_{k−1}, and an exact model leaves no residual.
        let a_meas_f = (input.v_ne_mps - self.v_f) / self.p.filter_s;
        let residual = a_meas_f - self.a_thrust_f - self.f_model_f;
        let g = self.g_f;
        self.v_f += (input.v_ne_mps - self.v_f) * alpha;
        self.a_thrust_f += (input.a_thrust_ne_mps2 - self.a_thrust_f) * alpha;
        self.f_model_f += (input.f_model_ne_mps2 - self.f_model_f) * alpha;
        self.g_f += (input.g_ne_mps2 - self.g_f) * alpha;
        self.status.residual_ne_mps2 = residual.into();
        if !input.in_field {
            self.field_since_s = None;
            return self.scale;
        }
        let since = *self.field_since_s.get_or_insert(now_s);
        if now_s - since < self.p.filter_s {
            return self.scale;
        }
        let g0 = self.p.gradient_floor_mps2;
        let step = dt / self.p.time_constant_s * g.dot(&residual) / (g.norm_squared() + g0 * g0);
        if step.is_finite() {
            self.scale = (self.scale + step).clamp(self.p.scale_min, self.p.scale_max);
        }
        self.status.in_field_s += dt;
        self.status.scale = self.scale;
        self.scale
    }

    /// The scale now.
    pub fn scale(&self) -> f64 {
        self.scale
    }

    /// Status for the log.
    pub fn status(&self) -> WindAdaptStatus {
        self.status
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Params;

    /// A point mass in a jet whose true mean is `s_true` times the table's, flown with a
    /// sinusoidal thrust acceleration; linear drag c (v_w − v) on both sides. Returns the
    /// adapter after `t_end_s` of 100 Hz samples, all counted when `in_field`.
    fn fly_adapter(p: &WindParams, s_true: f64, t_end_s: f64, in_field: bool) -> WindAdapter {
        let c = 0.35; // 1/s
        let m_table = 4.0; // m/s, blowing south (-x)
        let u_w = Vector2::new(-1.0, 0.0);
        let mut adapter = WindAdapter::new(p);
        let mut v = Vector2::zeros();
        let dt = 0.01;
        let mut t = 0.0;
        while t < t_end_s {
            let s = adapter.scale();
            let a_t = Vector2::new(1.2 * (1.7 * t).sin() + 1.0, 0.8 * (1.1 * t).cos());
            let f_model = (u_w * (s * m_table) - v) * c;
            let g = u_w * (m_table * c);
            adapter.update(
                t,
                &WindAdaptInput {
                    v_ne_mps: v,
                    a_thrust_ne_mps2: a_t,
                    f_model_ne_mps2: f_model,
                    g_ne_mps2: g,
                    in_field,
                },
            );
            let f_true = (u_w * (s_true * m_table) - v) * c;
            v += (a_t + f_true) * dt;
            t += dt;
        }
        adapter
    }

    fn adapt_params(enable: bool) -> WindParams {
        let mut w = Params::defaults().unwrap().wind;
        w.adapt.enable = enable;
        w
    }

    /// Given a jet 30 % stronger or weaker than the table, when the adapter samples it in the
    /// field for 4 s (eight of its time constants), then the scale settles within 3 % of the
    /// truth (the tolerance: the filters' discretisation at 100 Hz against a sinusoidal input).
    #[test]
    fn given_a_jet_off_by_30_percent_when_flown_in_it_then_the_scale_learns_it() {
        let p = adapt_params(true);
        for s_true in [0.7, 1.3] {
            let a = fly_adapter(&p, s_true, 4.0, true);
            assert!(
                (a.scale() - s_true).abs() < 0.03,
                "truth {s_true}: scale {}",
                a.scale()
            );
            assert!(a.status().in_field_s > 3.5);
        }
        // The table exact: the scale stays at 1 (to 0.5 %: the filters start on the first
        // sample's accelerations, the velocity's derivative at zero, a transient of one τ_f).
        let a = fly_adapter(&p, 1.0, 4.0, true);
        assert!((a.scale() - 1.0).abs() < 0.005, "{}", a.scale());
    }

    /// Given a jet beyond the params' bounds, then the scale stops at the bound; given samples
    /// outside the field or the adaptation off, then the scale stays at 1; after reset, 1 again.
    #[test]
    fn given_bounds_off_or_out_of_field_then_the_scale_is_held() {
        let p = adapt_params(true);
        let mut a = fly_adapter(&p, 3.0, 4.0, true);
        assert_eq!(a.scale(), p.adapt.scale_max);
        assert_eq!(fly_adapter(&p, 0.1, 4.0, true).scale(), p.adapt.scale_min);
        assert_eq!(fly_adapter(&p, 1.5, 4.0, false).scale(), 1.0);
        assert_eq!(
            fly_adapter(&adapt_params(false), 1.5, 4.0, true).scale(),
            1.0
        );
        a.reset();
        assert_eq!(a.scale(), 1.0);
        // The band: the table's mean and the height above the deck.
        assert!(a.admits(4.0, Some(0.5)));
        assert!(!a.admits(4.0, Some(p.adapt.max_height_above_deck_m + 0.1)));
        assert!(!a.admits(4.0, None));
        assert!(!a.admits(p.adapt.min_mean_mps * 0.5, Some(0.5)));
    }

    /// Given a scale, then the sample's mean and sigma are the table's times it, and
    /// `mean_table_mps` is the table's own.
    #[test]
    fn given_a_scale_then_the_sample_scales_mean_and_sigma() {
        let w = Params::defaults().unwrap().wind;
        let platform = PlatformState {
            p_ne_m: Vector2::new(0.0, 0.0),
            speed_mps: 0.0,
            heading_rad: 0.0,
            yaw_rate_radps: 0.0,
        };
        let mut m = WindModel::new(&w);
        let p = Vector3::new(-1.5, 0.0, -0.8);
        let one = m.sample(&p, &platform);
        m.set_scale(1.3);
        let s = m.sample(&p, &platform);
        assert!((s.sigma_mps - 1.3 * one.sigma_mps).abs() < 1e-12);
        assert!((s.v_w_ned_mps - one.v_w_ned_mps * 1.3).norm() < 1e-12);
        assert_eq!(s.mean_table_mps, one.mean_table_mps);
        m.set_scale(f64::NAN);
        assert_eq!(m.scale(), 1.3);
    }

    fn model() -> WindModel {
        WindModel::new(&Params::defaults().unwrap().wind)
    }

    #[test]
    fn given_table_points_then_profile_returns_them_and_interpolates_between() {
        let m = model();
        let w = Params::defaults().unwrap().wind;
        for i in 0..w.distance_m.len() {
            let (mean, sigma) = m.profile(w.distance_m[i]);
            assert!((mean - w.mean_mps[i]).abs() < 1e-12);
            assert!((sigma - w.sigma_mps[i]).abs() < 1e-12);
        }
        let mid = 0.5 * (w.distance_m[1] + w.distance_m[2]);
        let (mean, _) = m.profile(mid);
        assert!((mean - 0.5 * (w.mean_mps[1] + w.mean_mps[2])).abs() < 1e-12);
        assert_eq!(m.profile(-0.1), (0.0, 0.0));
        assert_eq!(m.profile(100.0), (0.0, 0.0));
    }

    #[test]
    fn given_uav_behind_platform_then_wind_blows_backwards_towards_it() {
        let m = model();
        let platform = PlatformState {
            p_ne_m: Vector2::new(10.0, 5.0),
            speed_mps: 1.0,
            heading_rad: std::f64::consts::FRAC_PI_2, // heading east
            yaw_rate_radps: 0.0,
        };
        // 1.0 m behind (west of) the plate.
        let s = m.sample(&Vector3::new(10.0, 4.0, -0.8), &platform);
        assert!((s.distance_behind_m - 1.0).abs() < 1e-12);
        assert!(
            s.v_w_ned_mps.y < -3.9 && s.v_w_ned_mps.x.abs() < 1e-9,
            "{:?}",
            s
        );
        // Off to the side: only the ambient wind.
        let s = m.sample(&Vector3::new(13.0, 4.0, -0.8), &platform);
        assert_eq!(s.v_w_ned_mps, Vector3::zeros());
        // In front of the plate: none.
        let s = m.sample(&Vector3::new(10.0, 6.0, -0.8), &platform);
        assert_eq!(s.sigma_mps, 0.0);
    }

    /// Given blowers carried by a platform driving north at 5 m/s, when the wind is sampled in
    /// the field, then the air relative to the platform is the table (the jet blows relative to
    /// its nozzle) and the field's air moves with the platform, fading with the profile beyond the
    /// table; outside the field only the ambient air; with `frame = "ground"` the table is the
    /// ground-frame air.
    #[test]
    fn given_carried_blowers_when_sampled_then_the_table_is_relative_to_the_platform() {
        let mut w = Params::defaults().unwrap().wind;
        assert_eq!(w.frame, WindFrame::Platform);
        let platform = PlatformState {
            p_ne_m: Vector2::new(10.0, 5.0),
            speed_mps: 5.0,
            heading_rad: 0.0,
            yaw_rate_radps: 0.0,
        };
        let m = WindModel::new(&w);
        for (i, l) in w.distance_m.iter().enumerate() {
            let s = m.sample(&Vector3::new(10.0 - l, 5.0, -0.8), &platform);
            let rel = s.v_w_ned_mps - Vector3::new(5.0, 0.0, 0.0);
            assert!(
                (rel - Vector3::new(-w.mean_mps[i], 0.0, 0.0)).norm() < 1e-12,
                "{s:?}"
            );
        }
        let last = w.distance_m[w.distance_m.len() - 1];
        let spacing = last - w.distance_m[w.distance_m.len() - 2];
        let s = m.sample(
            &Vector3::new(10.0 - last - 0.5 * spacing, 5.0, -0.8),
            &platform,
        );
        let mean_last = w.mean_mps[w.mean_mps.len() - 1];
        assert!(
            (s.v_w_ned_mps.x - 0.5 * (5.0 - mean_last)).abs() < 1e-12,
            "{s:?}"
        );
        let s = m.sample(&Vector3::new(8.0, 8.0, -0.8), &platform);
        assert_eq!(s.v_w_ned_mps, Vector3::zeros());

        w.frame = WindFrame::Ground;
        let s = WindModel::new(&w).sample(&Vector3::new(9.0, 5.0, -0.8), &platform);
        assert!((s.v_w_ned_mps - Vector3::new(-w.mean_mps[1], 0.0, 0.0)).norm() < 1e-12);
    }
}
