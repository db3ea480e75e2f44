//! A tileable multi-scale noise texture with a mip pyramid, built once per process.
//!
//! The ground (asphalt grain, stains, grass patches) and the clouds sample this one texture
//! at different scales. Far pixels read coarser mip levels, chosen from the pixel's
//! footprint, so distant ground does not sparkle.

use std::sync::OnceLock;

use geom::Rng;

/// log2 of the size of level 0.
const SIZE_LOG2: u32 = 8;
/// Side of level 0, texels.
const SIZE: usize = 1 << SIZE_LOG2;

/// The noise texture: level `l` is `(SIZE >> l)²` values in `[-127, 127]` (standing for
/// `[-1, 1]`), row-major, stored from `offsets[l]` in one array; one byte a texel keeps
/// level 0 (64 KiB) in the L2 cache.
pub(super) struct Texture {
    texels: Vec<i8>,
    offsets: [usize; SIZE_LOG2 as usize + 1],
}

/// The process-wide texture (built on first use, about a millisecond, the same in every
/// build: it is seeded with a constant).
pub(super) fn texture() -> &'static Texture {
    static TEXTURE: OnceLock<Texture> = OnceLock::new();
    TEXTURE.get_or_init(Texture::build)
}

impl Texture {
    fn build() -> Texture {
        let mut rng = Rng::new(0x5EED_7E47_u64);
        let mut acc = vec![0f32; SIZE * SIZE];
        // Value noise octaves whose lattice periods divide the tile, so it wraps seamlessly.
        for (period, amp) in [
            (64usize, 1.0f32),
            (32, 0.75),
            (16, 0.55),
            (8, 0.45),
            (4, 0.4),
            (2, 0.35),
            (1, 0.3),
        ] {
            let n = SIZE / period;
            let lattice: Vec<f32> = (0..n * n).map(|_| rng.range(-1.0, 1.0) as f32).collect();
            for y in 0..SIZE {
                let (y0, fy) = (y / period, smooth((y % period) as f32 / period as f32));
                let y1 = (y0 + 1) % n;
                for x in 0..SIZE {
                    let (x0, fx) = (x / period, smooth((x % period) as f32 / period as f32));
                    let x1 = (x0 + 1) % n;
                    let top = lerp(lattice[y0 * n + x0], lattice[y0 * n + x1], fx);
                    let bottom = lerp(lattice[y1 * n + x0], lattice[y1 * n + x1], fx);
                    acc[y * SIZE + x] += amp * lerp(top, bottom, fy);
                }
            }
        }
        let mean = acc.iter().sum::<f32>() / acc.len() as f32;
        let max = acc.iter().map(|v| (v - mean).abs()).fold(1e-6, f32::max);
        for v in &mut acc {
            *v = (*v - mean) / max;
        }
        let mut levels: Vec<Vec<f32>> = vec![acc];
        let mut size = SIZE;
        while size > 1 {
            let prev = &levels[levels.len() - 1];
            let half = size / 2;
            let mut next = vec![0f32; half * half];
            for y in 0..half {
                for x in 0..half {
                    let at = |dx: usize, dy: usize| prev[(2 * y + dy) * size + 2 * x + dx];
                    next[y * half + x] = 0.25 * (at(0, 0) + at(1, 0) + at(0, 1) + at(1, 1));
                }
            }
            levels.push(next);
            size = half;
        }
        let mut texels = Vec::with_capacity(SIZE * SIZE * 4 / 3 + 1);
        let mut offsets = [0; SIZE_LOG2 as usize + 1];
        for (l, level) in levels.iter().enumerate() {
            offsets[l] = texels.len();
            texels.extend(level.iter().map(|v| (v * 127.0).round() as i8));
        }
        Texture { texels, offsets }
    }

    /// The texture at world point `(x, y)` for a texel of `1 / inv_texel` metres, filtered
    /// for a pixel footprint of `footprint` metres (nearest texel of the mip level whose
    /// texels are about the footprint). In `[-1, 1]`; 0 on average.
    #[inline]
    pub(super) fn sample(&self, x: f64, y: f64, inv_texel: f64, footprint: f64) -> f32 {
        let ratio = footprint * inv_texel;
        let level = if ratio < 2.0 {
            0
        } else {
            ((ratio as u32).ilog2()).min(SIZE_LOG2)
        };
        // Texel of level 0, then of the level (an arithmetic shift floors negatives too).
        let mask = (SIZE as i64 >> level) - 1;
        let ix = (floor_i64(x * inv_texel) >> level) & mask;
        let iy = (floor_i64(y * inv_texel) >> level) & mask;
        let at = self.offsets[level as usize] + ((iy << (SIZE_LOG2 - level)) + ix) as usize;
        f32::from(self.texels[at]) * (1.0 / 127.0)
    }

    /// Level `l` (for tests).
    #[cfg(test)]
    fn level(&self, l: usize) -> &[i8] {
        let end = self
            .offsets
            .get(l + 1)
            .copied()
            .unwrap_or(self.texels.len());
        &self.texels[self.offsets[l]..end]
    }
}

/// `floor` as an integer for |x| < 2^50, without the libm call or the saturating cast
/// (baseline x86-64 has no rounding instruction): adding 1.5 * 2^52 rounds x to the nearest
/// integer and leaves it in the low mantissa bits; one step down where that rounded up.
/// Garbage (but no panic) for larger or non-finite x.
#[inline]
pub(super) fn floor_i64(x: f64) -> i64 {
    const MAGIC: f64 = 6_755_399_441_055_744.0;
    let r = ((x + MAGIC).to_bits() as i64).wrapping_sub(MAGIC.to_bits() as i64);
    if (r as f64) > x { r - 1 } else { r }
}

fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

fn lerp(a: f32, b: f32, t: f32) -> f32 {
    a + (b - a) * t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn texture_is_centred_bounded_and_its_coarsest_level_is_the_mean() {
        let t = texture();
        assert_eq!(t.level(0).len(), SIZE * SIZE);
        assert_eq!(t.level(SIZE_LOG2 as usize).len(), 1);
        assert!(t.level(0).iter().all(|&v| v > -128));
        assert!(t.level(0).iter().any(|&v| v > 60) && t.level(0).iter().any(|&v| v < -60));
        assert_eq!(t.level(SIZE_LOG2 as usize)[0], 0);
        // Coarser levels are the averages of finer ones.
        let (l1, l2) = (t.level(1), t.level(2));
        let avg =
            (i32::from(l1[0]) + i32::from(l1[1]) + i32::from(l1[128]) + i32::from(l1[129])) / 4;
        assert!((avg - i32::from(l2[0])).abs() <= 2);
        // Wraps: one tile apart is the same texel.
        let a = t.sample(0.35, 0.75, 10.0, 0.0);
        let b = t.sample(0.35 + 25.6, 0.75 - 25.6, 10.0, 0.0);
        assert_eq!(a, b);
        // A huge footprint reads the mean.
        assert_eq!(t.sample(3.0, 4.0, 10.0, 1e6), 0.0);
    }

    #[test]
    fn floor_i64_is_floor() {
        for x in [
            -2.5,
            -2.0,
            -1.5,
            -0.5,
            -0.1,
            0.0,
            0.1,
            0.5,
            1.5,
            2.0,
            2.9,
            -1e12 - 0.5,
            3e14 + 0.5,
        ] {
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
        }
    }
}
