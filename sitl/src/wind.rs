//! Wind: steady ambient wind + the platform's blower field (mean and standard deviation as a
//! function of the distance behind the vertical plate, from a table) + coloured turbulence +
//! optional 1-cosine gusts.
//!
//! Blower field, in the platform frame (x forward, y right, z down, origin on the deck at the
//! plate): the mean blows along -heading with speed `mean(l)`, l = -x the distance behind the
//! plate, linearly interpolated in the table, held at the first entry between the plate and the
//! first distance, smoothly tapered to zero over `far_taper_m` beyond the last one and over 5 cm in
//! front of the plate. Full strength for |y| <= `half_width_m` and a height above the deck in
//! [`height_min_above_deck_m`, `height_max_above_deck_m`], smoothstep-tapered to zero over
//! `edge_taper_m` outside. With `frame = "platform"` (blowers carried by the platform, the
//! default) the table is the air relative to the platform: the field's air moves with the
//! platform, ground-frame mean = ambient + w (v_platform - mean(l) heading) with w the product
//! of the tapers (ambient alone outside the field). With `frame = "ground"` it is the air
//! relative to the ground: ambient - w mean(l) heading.
//!
//! Turbulence (Dryden-like, first-order shaping filter on every axis, frozen turbulence): a unit
//! variance Ornstein-Uhlenbeck state eta (longitudinal, lateral, vertical) driven by the distance
//! s travelled through the air, d eta = -eta ds / L + sqrt(2 / L) dW(s), discretised exactly
//! (eta' = a eta + sqrt(1 - a^2) n, a = exp(-ds / L)) with ds = max(|v - v_mean|, v_floor) dt. Its
//! autocorrelation is exp(-s / L): it decorrelates over the length scale L. The gust velocity is
//! eta scaled by the local sigmas: sigma_u = sqrt((sigma(l) taper)^2 + sigma_ambient^2) along the
//! blower direction (-heading), `lateral_sigma_ratio` sigma_u along the platform's y and
//! `vertical_sigma_ratio` sigma_u along down.

use nalgebra::Vector3;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::platform::PlatformPose;
use crate::scenario::{BlowerFrame, WindConfig};

/// Taper length in front of the vertical plate, m.
const FRONT_TAPER_M: f64 = 0.05;

fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// 1 inside [lo, hi], smoothly down to 0 at `lo - e` and `hi + e`.
fn band(v: f64, lo: f64, hi: f64, e: f64) -> f64 {
    if v < lo {
        smoothstep(1.0 - (lo - v) / e)
    } else if v > hi {
        smoothstep(1.0 - (v - hi) / e)
    } else {
        1.0
    }
}

/// The wind field and its turbulence state.
#[derive(Debug, Clone)]
pub struct WindField {
    cfg: WindConfig,
    eta: Vector3<f64>,
    rng: ChaCha8Rng,
    last_total_ned_mps: Vector3<f64>,
}

impl WindField {
    /// A field with the turbulence state drawn from its stationary distribution.
    pub fn new(cfg: &WindConfig, mut rng: ChaCha8Rng) -> Self {
        let eta = Vector3::from_fn(|_, _| StandardNormal.sample(&mut rng));
        Self {
            cfg: cfg.clone(),
            eta,
            rng,
            last_total_ned_mps: Vector3::from(cfg.ambient_ned_mps),
        }
    }

    /// Blower profile (mean speed, sigma) at distance `l_m` behind the plate, before the lateral
    /// and height tapers, m/s.
    pub fn profile(&self, l_m: f64) -> (f64, f64) {
        let b = &self.cfg.blower;
        if !b.enabled {
            return (0.0, 0.0);
        }
        let d = &b.distance_m;
        let n = d.len();
        if n == 0 {
            return (0.0, 0.0);
        }
        if l_m < 0.0 {
            let f = self.fade(l_m);
            return (b.mean_mps[0] * f, b.sigma_mps[0] * f);
        }
        if l_m <= d[0] {
            return (b.mean_mps[0], b.sigma_mps[0]);
        }
        if l_m >= d[n - 1] {
            let f = self.fade(l_m);
            return (b.mean_mps[n - 1] * f, b.sigma_mps[n - 1] * f);
        }
        let i = d.partition_point(|&x| x <= l_m).clamp(1, n - 1);
        let u = (l_m - d[i - 1]) / (d[i] - d[i - 1]);
        (
            b.mean_mps[i - 1] + u * (b.mean_mps[i] - b.mean_mps[i - 1]),
            b.sigma_mps[i - 1] + u * (b.sigma_mps[i] - b.sigma_mps[i - 1]),
        )
    }

    /// Fraction of the field present at distance `l_m` behind the plate: 1 over the table,
    /// the front and far tapers outside it, which [`Self::profile`] applies too (0..1).
    fn fade(&self, l_m: f64) -> f64 {
        let b = &self.cfg.blower;
        let Some(&last) = b.distance_m.last() else {
            return 0.0;
        };
        if !b.enabled {
            0.0
        } else if l_m < 0.0 {
            smoothstep(1.0 + l_m / FRONT_TAPER_M)
        } else if l_m >= last {
            smoothstep(1.0 - (l_m - last) / b.far_taper_m)
        } else {
            1.0
        }
    }

    /// Lateral x height taper of the blower field at a platform-frame point (0..1).
    fn taper(&self, p_plat_m: &Vector3<f64>) -> f64 {
        let b = &self.cfg.blower;
        band(p_plat_m.y.abs(), 0.0, b.half_width_m, b.edge_taper_m)
            * band(
                -p_plat_m.z,
                b.height_min_above_deck_m,
                b.height_max_above_deck_m,
                b.edge_taper_m,
            )
    }

    /// Blower mean speed and sigma at a NED point (tapers applied), m/s.
    pub fn blower_at(&self, p_ned_m: &Vector3<f64>, plat: &PlatformPose) -> (f64, f64) {
        let (m, s, _) = self.blower_weighted_at(p_ned_m, plat);
        (m, s)
    }

    /// Blower mean speed and sigma (tapers applied, m/s) and the field's weight w (0..1) at a
    /// NED point.
    fn blower_weighted_at(&self, p_ned_m: &Vector3<f64>, plat: &PlatformPose) -> (f64, f64, f64) {
        let pp = plat.ned_to_plat(p_ned_m);
        let (m, s) = self.profile(-pp.x);
        let w = self.fade(-pp.x);
        if w == 0.0 {
            return (m, s, 0.0);
        }
        let t = self.taper(&pp);
        (m * t, s * t, w * t)
    }

    /// Sum of the 1-cosine gusts at world time `t_s`, NED m/s.
    pub fn gust_at(&self, t_s: f64) -> Vector3<f64> {
        let mut g = Vector3::zeros();
        for gu in &self.cfg.gust {
            let tau = t_s - gu.start_s;
            if tau >= 0.0 && tau <= gu.duration_s {
                let f = 0.5 * (1.0 - (2.0 * std::f64::consts::PI * tau / gu.duration_s).cos());
                g += Vector3::from(gu.amplitude_ned_mps) * f;
            }
        }
        g
    }

    /// Mean wind (ambient + blowers + gusts, no turbulence) at a NED point, m/s.
    pub fn mean_at(&self, p_ned_m: &Vector3<f64>, plat: &PlatformPose, t_s: f64) -> Vector3<f64> {
        let (m, _, w) = self.blower_weighted_at(p_ned_m, plat);
        let (s, c) = plat.heading_rad.sin_cos();
        let carried = match self.cfg.blower.frame {
            BlowerFrame::Platform => plat.v_ned_mps * w,
            BlowerFrame::Ground => Vector3::zeros(),
        };
        Vector3::from(self.cfg.ambient_ned_mps) - Vector3::new(c, s, 0.0) * m
            + carried
            + self.gust_at(t_s)
    }

    /// Turbulence standard deviations (longitudinal, lateral, vertical) at a NED point, m/s.
    pub fn sigma_at(&self, p_ned_m: &Vector3<f64>, plat: &PlatformPose) -> Vector3<f64> {
        let (_, sb) = self.blower_at(p_ned_m, plat);
        let su = sb.hypot(self.cfg.ambient_sigma_mps);
        Vector3::new(
            su,
            su * self.cfg.lateral_sigma_ratio,
            su * self.cfg.vertical_sigma_ratio,
        )
    }

    /// Advances the turbulence for a body at `p_ned_m` moving at `v_ned_mps` over `dt_s` and
    /// returns the total wind it sees (mean + turbulence), NED m/s.
    pub fn advance(
        &mut self,
        p_ned_m: &Vector3<f64>,
        v_ned_mps: &Vector3<f64>,
        plat: &PlatformPose,
        t_s: f64,
        dt_s: f64,
    ) -> Vector3<f64> {
        let mean = self.mean_at(p_ned_m, plat, t_s);
        let u_rel = (v_ned_mps - mean)
            .norm()
            .max(self.cfg.min_advection_speed_mps);
        let a = (-u_rel * dt_s / self.cfg.length_scale_m).exp();
        let b = (1.0 - a * a).max(0.0).sqrt();
        let n: Vector3<f64> = Vector3::from_fn(|_, _| StandardNormal.sample(&mut self.rng));
        self.eta = self.eta * a + n * b;
        let total = mean + self.turbulence_ned(p_ned_m, plat);
        self.last_total_ned_mps = total;
        total
    }

    /// Current turbulence velocity at a point (local sigmas times the shared state), NED m/s.
    pub fn turbulence_ned(&self, p_ned_m: &Vector3<f64>, plat: &PlatformPose) -> Vector3<f64> {
        let sig = self.sigma_at(p_ned_m, plat);
        let (s, c) = plat.heading_rad.sin_cos();
        let u_w = Vector3::new(-c, -s, 0.0);
        let lat = Vector3::new(-s, c, 0.0);
        u_w * (sig.x * self.eta.x)
            + lat * (sig.y * self.eta.y)
            + Vector3::z() * (sig.z * self.eta.z)
    }

    /// Unit-variance turbulence state (longitudinal, lateral, vertical).
    pub fn turbulence_state(&self) -> Vector3<f64> {
        self.eta
    }

    /// Total wind returned by the last `advance`, NED m/s.
    pub fn last_total_ned_mps(&self) -> Vector3<f64> {
        self.last_total_ned_mps
    }
}
