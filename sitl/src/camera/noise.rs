//! Cheap seeded Gaussian sensor noise: a counter-based 32-bit hash (Wellons' lowbias32) of
//! (frame seed, pixel index) picks one of 4096 equiprobable Gaussian quantiles.
//!
//! The table holds the midpoint quantiles Φ⁻¹((k + 0.5) / 4096), rescaled to unit variance, so
//! the per-pixel noise has exactly the configured sigma, zero mean, and tails cut at ±3.7σ.

/// log2 of the quantile table length.
const LOG2: u32 = 12;
const LEN: usize = 1 << LOG2;

/// Gaussian quantile table.
#[derive(Debug, Clone)]
pub(crate) struct GaussTable {
    table: Box<[f32; LEN]>,
}

/// erf(x) for x >= 0, Abramowitz & Stegun 7.1.26 (|error| < 1.5e-7).
fn erf_pos(x: f64) -> f64 {
    let t = 1.0 / (1.0 + 0.327_591_1 * x);
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    1.0 - poly * (-x * x).exp()
}

/// Standard normal CDF.
fn phi(x: f64) -> f64 {
    let e = erf_pos(x.abs() / std::f64::consts::SQRT_2);
    if x >= 0.0 {
        0.5 * (1.0 + e)
    } else {
        0.5 * (1.0 - e)
    }
}

impl GaussTable {
    /// The table (deterministic, no seed), built once per process: 4096 quantiles by
    /// bisection cost a few milliseconds, a noticeable share of a short campaign run.
    pub(crate) fn new() -> Self {
        static TABLE: std::sync::OnceLock<GaussTable> = std::sync::OnceLock::new();
        TABLE.get_or_init(Self::build).clone()
    }

    fn build() -> Self {
        let mut table = Box::new([0.0f32; LEN]);
        let mut vals = [0.0f64; LEN];
        for (k, v) in vals.iter_mut().enumerate() {
            let p = (k as f64 + 0.5) / LEN as f64;
            let (mut lo, mut hi) = (-8.0f64, 8.0f64);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if phi(mid) < p {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            *v = 0.5 * (lo + hi);
        }
        // Symmetrise (zero mean) and rescale to unit variance.
        for k in 0..LEN / 2 {
            let m = 0.5 * (vals[LEN - 1 - k] - vals[k]);
            vals[k] = -m;
            vals[LEN - 1 - k] = m;
        }
        let var = vals.iter().map(|v| v * v).sum::<f64>() / LEN as f64;
        let scale = 1.0 / var.sqrt();
        for (t, v) in table.iter_mut().zip(vals.iter()) {
            *t = (v * scale) as f32;
        }
        Self { table }
    }

    /// Table index for pixel `index` of the frame with seed `frame_seed` (vectorisable).
    #[inline(always)]
    pub(crate) fn index(frame_seed: u32, index: u32) -> u32 {
        let mut x = index.wrapping_mul(0x9e37_79b9) ^ frame_seed;
        x ^= x >> 16;
        x = x.wrapping_mul(0x7feb_352d);
        x ^= x >> 15;
        x = x.wrapping_mul(0x846c_a68b);
        x ^= x >> 16;
        x >> (32 - LOG2)
    }

    /// Standard-normal sample of table index `i` (from [`Self::index`]).
    #[inline(always)]
    pub(crate) fn at(&self, i: u32) -> f32 {
        self.table[i as usize & (LEN - 1)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_is_unit_normal() {
        let t = GaussTable::new();
        let n = 1_000_000u32;
        let (mut s, mut s2) = (0.0f64, 0.0f64);
        for i in 0..n {
            let v = f64::from(t.at(GaussTable::index(12345, i)));
            s += v;
            s2 += v * v;
        }
        let mean = s / f64::from(n);
        let var = s2 / f64::from(n) - mean * mean;
        assert!(mean.abs() < 0.005, "mean {mean}");
        assert!((var - 1.0).abs() < 0.01, "var {var}");
        let tail = f64::from(t.table[LEN - 1]);
        assert!((3.6..3.75).contains(&tail), "tail {tail}");
    }
}
