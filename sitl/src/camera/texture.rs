//! Seeded, tileable, mip-mapped asphalt-like ground texture (multi-octave value noise, grain
//! and stones), built once in `Renderer::new`, plus a per-shading grey-level copy that the
//! inner loop reads with one masked load.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Ground size of a level-0 texel (m).
pub(crate) const TEXEL_M: f32 = 0.01;
/// log2 of the tile edge in texels (512 texels = 5.12 m).
pub(crate) const TEX_LOG2: u32 = 9;
/// Storage of the mip chain, padded to a power of two for mask indexing.
pub(crate) const TEX_LEN: usize = 1 << (2 * TEX_LOG2 + 1);
/// Index of the padding entry that holds the sky's grey level.
pub(crate) const SKY_INDEX: u32 = (TEX_LEN - 1) as u32;

/// Storage is blocked in 8 x 8 texel tiles (64 bytes, one cache line) so that a run of pixels
/// reads few cache lines whatever the ground direction; levels smaller than 8 x 8 take a
/// whole tile.
const BLOCK_LOG2: u32 = 3;

/// Edge (log2) of the storage of mip `level`: at least one tile.
#[inline(always)]
pub(crate) const fn storage_log2(level: u32) -> u32 {
    let s = TEX_LOG2 - level;
    if s < BLOCK_LOG2 {
        BLOCK_LOG2
    } else {
        s
    }
}

/// Offset of each mip level in the chain (level 0 = 512 x 512 ... level 9 = 1 x 1).
pub(crate) const LEVEL_OFFSETS: [u32; 16] = {
    let mut o = [0u32; 16];
    let mut acc = 0u32;
    let mut l = 0;
    while l <= TEX_LOG2 {
        o[l as usize] = acc;
        acc += 1 << (2 * storage_log2(l));
        l += 1;
    }
    o
};

/// Storage index of texel `(x, y)` (already wrapped to the level's size) of mip `level`.
#[inline(always)]
pub(crate) fn texel_index(level: u32, x: u32, y: u32) -> u32 {
    let blocks_log2 = storage_log2(level) - BLOCK_LOG2;
    let block = ((y >> BLOCK_LOG2) << blocks_log2) + (x >> BLOCK_LOG2);
    LEVEL_OFFSETS[(level & 15) as usize] + (block << 6) + ((y & 7) << 3) + (x & 7)
}

fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

/// Tileable multi-octave value noise on a `2^log2` square, normalised to about [−1, 1].
fn value_noise(rng: &mut ChaCha8Rng, log2: u32, octaves: &[(usize, f32)]) -> Vec<f32> {
    let size = 1usize << log2;
    let mut base = vec![0.0f32; size * size];
    let mut amp_sum = 0.0;
    for &(wl, amp) in octaves {
        amp_sum += amp;
        let n = size / wl;
        let lattice: Vec<f32> = (0..n * n).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        // The lattice columns and the fade of each x, once per octave (the same values, and the
        // same arithmetic per texel, as evaluating them in the loop: the texture is unchanged).
        let fade = |i: usize| smooth((i % wl) as f32 / wl as f32);
        let cols: Vec<(usize, usize, f32)> = (0..size)
            .map(|x| {
                let gx = x / wl;
                (gx % n, (gx + 1) % n, fade(x))
            })
            .collect();
        for (y, out) in base.chunks_exact_mut(size).enumerate() {
            let (gy, fy) = (y / wl, fade(y));
            let row0 = &lattice[(gy % n) * n..][..n];
            let row1 = &lattice[((gy + 1) % n) * n..][..n];
            for (v, &(i0, i1, fx)) in out.iter_mut().zip(&cols) {
                let top = row0[i0] + fx * (row0[i1] - row0[i0]);
                let bot = row1[i0] + fx * (row1[i1] - row1[i0]);
                *v += amp * (top + fy * (bot - top));
            }
        }
    }
    for v in base.iter_mut() {
        *v /= amp_sum;
    }
    base
}

/// The ground texture: normalised values in [−1, 1] and a grey-level copy.
#[derive(Debug, Clone)]
pub(crate) struct GroundTexture {
    /// Mip chain of normalised values.
    norm: Vec<f32>,
    /// Same in grey levels for `shading`, with the sky at `SKY_INDEX`; `TEX_LEN` entries.
    grey: Box<[u8; TEX_LEN]>,
    /// `(sky, mean, contrast)` the grey copy was made for.
    shading: Option<(f32, f32, f32)>,
}

impl GroundTexture {
    /// Builds the texture from a seed.
    pub(crate) fn new(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6772_6f75_6e64); // "ground"
        let octaves = [(256, 0.35), (64, 0.3), (16, 0.25), (4, 0.2), (2, 0.15)];
        let mut base = value_noise(&mut rng, TEX_LOG2, &octaves);
        for v in base.iter_mut() {
            *v += rng.random_range(-0.3f32..0.3);
            let s: f32 = rng.random();
            if s < 0.01 {
                *v += 0.9;
            } else if s < 0.02 {
                *v -= 0.9;
            }
            *v = v.clamp(-1.0, 1.0);
        }
        let mut norm = vec![0.0f32; TEX_LEN];
        let size = 1u32 << TEX_LOG2;
        for y in 0..size {
            for x in 0..size {
                norm[texel_index(0, x, y) as usize] = base[(y * size + x) as usize];
            }
        }
        for level in 1..=TEX_LOG2 {
            let half = size >> level;
            for y in 0..half {
                for x in 0..half {
                    let at = |xx: u32, yy: u32| norm[texel_index(level - 1, xx, yy) as usize];
                    norm[texel_index(level, x, y) as usize] = 0.25
                        * (at(2 * x, 2 * y)
                            + at(2 * x + 1, 2 * y)
                            + at(2 * x, 2 * y + 1)
                            + at(2 * x + 1, 2 * y + 1));
                }
            }
        }
        Self {
            norm,
            grey: Box::new([0u8; TEX_LEN]),
            shading: None,
        }
    }

    /// Makes the grey-level copy for these shading values (only when they changed).
    pub(crate) fn set_shading(&mut self, sky: f32, mean: f32, contrast: f32) {
        if self.shading == Some((sky, mean, contrast)) {
            return;
        }
        for (g, &n) in self.grey.iter_mut().zip(self.norm.iter()) {
            *g = (mean + contrast * n + 0.5) as u8;
        }
        self.grey[SKY_INDEX as usize] = (sky + 0.5) as u8;
        self.shading = Some((sky, mean, contrast));
    }

    /// The grey-level table (index it with `& (TEX_LEN - 1)`).
    #[inline(always)]
    pub(crate) fn grey(&self) -> &[u8; TEX_LEN] {
        &self.grey
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The value noise as first written: every lattice index and fade evaluated per texel.
    fn value_noise_per_texel(
        rng: &mut ChaCha8Rng,
        log2: u32,
        octaves: &[(usize, f32)],
    ) -> Vec<f32> {
        let size = 1usize << log2;
        let mut base = vec![0.0f32; size * size];
        let mut amp_sum = 0.0;
        for &(wl, amp) in octaves {
            amp_sum += amp;
            let n = size / wl;
            let lattice: Vec<f32> = (0..n * n).map(|_| rng.random_range(-1.0f32..1.0)).collect();
            let l = |i: usize, j: usize| lattice[(j % n) * n + (i % n)];
            for y in 0..size {
                let (gy, fy) = (y / wl, smooth((y % wl) as f32 / wl as f32));
                for x in 0..size {
                    let (gx, fx) = (x / wl, smooth((x % wl) as f32 / wl as f32));
                    let top = l(gx, gy) + fx * (l(gx + 1, gy) - l(gx, gy));
                    let bot = l(gx, gy + 1) + fx * (l(gx + 1, gy + 1) - l(gx, gy + 1));
                    base[y * size + x] += amp * (top + fy * (bot - top));
                }
            }
        }
        for v in base.iter_mut() {
            *v /= amp_sum;
        }
        base
    }

    #[test]
    fn given_seeds_when_the_noise_is_built_then_it_equals_the_per_texel_evaluation_bit_for_bit() {
        // Given the texture's octaves (and a one-lattice-cell octave: every index wraps)
        let octaves = [
            (256, 0.35),
            (64, 0.3),
            (16, 0.25),
            (4, 0.2),
            (2, 0.15),
            (512, 0.1),
        ];
        for seed in 0..3u64 {
            // When built both ways from the same random stream
            let fast = value_noise(&mut ChaCha8Rng::seed_from_u64(seed), TEX_LOG2, &octaves);
            let slow =
                value_noise_per_texel(&mut ChaCha8Rng::seed_from_u64(seed), TEX_LOG2, &octaves);
            // Then every texel has the same bits (the rendered frames, hence the flights, are
            // unchanged)
            assert_eq!(fast.len(), slow.len());
            let differ = fast
                .iter()
                .zip(&slow)
                .filter(|(a, b)| a.to_bits() != b.to_bits())
                .count();
            assert_eq!(differ, 0, "seed {seed}: {differ} texels differ");
        }
    }
}
