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
use crate::params::{WindFrame, WindParams};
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
}

/// Wind profile lookup. Allocation-free after `new`.
#[derive(Debug, Clone)]
pub struct WindModel {
    params: WindParams,
}

impl WindModel {
    /// Builds the model from validated params.
    pub fn new(params: &WindParams) -> Self {
        Self {
            params: params.clone(),
        }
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
            v_w_ned_mps: amb + u_w * mean + carried,
            sigma_mps: sigma,
            u_w_ned: u_w,
            distance_behind_m: l,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Params;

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
