//! Photometric variation: an optional slight blur (optics), then per-channel gain
//! (brightness and colour temperature), contrast, vignetting and Gaussian sensor noise.

use std::sync::OnceLock;

use geom::Rng;

use super::look::Photometric;

/// Entries of the Gaussian noise table (a power of two).
const NOISE_TABLE: usize = 1 << 12;

fn gaussian_table() -> &'static [f32] {
    static TABLE: OnceLock<Vec<f32>> = OnceLock::new();
    TABLE.get_or_init(|| {
        let mut rng = Rng::new(0x6A05_5001);
        (0..NOISE_TABLE).map(|_| rng.normal() as f32).collect()
    })
}

/// Applies the photometric settings to an RGB buffer of `w x h` pixels in place.
pub(super) fn apply(rgb: &mut [u8], w: usize, h: usize, p: &Photometric) {
    if w == 0 || h == 0 {
        return;
    }
    if p.blur {
        blur(rgb, w, h);
    }
    // Per-channel tone curve: gain, then contrast around mid-grey.
    let mut lut = [[0f32; 256]; 3];
    for (c, table) in lut.iter_mut().enumerate() {
        for (v, out) in table.iter_mut().enumerate() {
            let x = v as f32 * p.gain[c];
            *out = (x - 128.0) * p.contrast + 128.0;
        }
    }
    // Separable vignetting: 1 - k (rx^2 + ry^2) ~ (1 - k rx^2)(1 - k ry^2).
    let vig = |n: usize, i: usize| {
        let r = (i as f32 + 0.5) / n as f32 * 2.0 - 1.0;
        1.0 - 0.5 * p.vignetting * r * r
    };
    let col_vig: Vec<f32> = (0..w).map(|i| vig(w, i)).collect();
    let table = gaussian_table();
    let sigma = p.noise_sigma;
    let mut state = p.noise_seed | 1;
    let mask = (NOISE_TABLE - 1) as u64;
    for (j, row) in rgb.chunks_exact_mut(3 * w).enumerate() {
        let rv = vig(h, j);
        for (px, &cv) in row.chunks_exact_mut(3).zip(&col_vig) {
            let k = rv * cv;
            // xorshift64: 12 bits of table index per channel.
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let bits = state;
            for c in 0..3 {
                let noise = table[((bits >> (12 * c)) & mask) as usize];
                let v = lut[c][px[c] as usize] * k + sigma * noise;
                // The cast saturates to [0, 255].
                px[c] = (v + 0.5) as u8;
            }
        }
    }
}

/// A 3 x 3 binomial blur (1 2 1 / 4 on each axis), edges clamped.
fn blur(rgb: &mut [u8], w: usize, h: usize) {
    let stride = 3 * w;
    let mut tmp = vec![0u16; rgb.len()];
    for j in 0..h {
        let row = &rgb[j * stride..(j + 1) * stride];
        let out = &mut tmp[j * stride..(j + 1) * stride];
        for i in 0..w {
            let l = i.saturating_sub(1);
            let r = (i + 1).min(w - 1);
            for c in 0..3 {
                out[3 * i + c] = u16::from(row[3 * l + c])
                    + 2 * u16::from(row[3 * i + c])
                    + u16::from(row[3 * r + c]);
            }
        }
    }
    for j in 0..h {
        let up = j.saturating_sub(1) * stride;
        let mid = j * stride;
        let down = (j + 1).min(h - 1) * stride;
        for x in 0..stride {
            let s = tmp[up + x] + 2 * tmp[mid + x] + tmp[down + x];
            rgb[mid + x] = ((s + 8) >> 4) as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn neutral() -> Photometric {
        Photometric {
            gain: [1.0; 3],
            contrast: 1.0,
            noise_sigma: 0.0,
            blur: false,
            vignetting: 0.0,
            noise_seed: 1,
        }
    }

    #[test]
    fn neutral_settings_keep_the_image() {
        let mut img: Vec<u8> = (0..5 * 4 * 3).map(|v| (v * 4) as u8).collect();
        let before = img.clone();
        apply(&mut img, 5, 4, &neutral());
        assert_eq!(img, before);
    }

    #[test]
    fn blur_keeps_flat_images_and_softens_a_dot() {
        let mut flat = vec![77u8; 6 * 5 * 3];
        blur(&mut flat, 6, 5);
        assert!(flat.iter().all(|&v| v == 77));
        let mut dot = vec![0u8; 5 * 5 * 3];
        dot[3 * (2 * 5 + 2)] = 160;
        blur(&mut dot, 5, 5);
        assert_eq!(dot[3 * (2 * 5 + 2)], 40);
        assert_eq!(dot[3 * (2 * 5 + 3)], 20);
        assert_eq!(dot[3 * (3 * 5 + 3)], 10);
    }

    #[test]
    fn noise_has_about_the_requested_spread() {
        let (w, h) = (64, 64);
        let mut img = vec![128u8; w * h * 3];
        let p = Photometric {
            noise_sigma: 4.0,
            ..neutral()
        };
        apply(&mut img, w, h, &p);
        let n = img.len() as f64;
        let mean = img.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let var = img
            .iter()
            .map(|&v| (f64::from(v) - mean).powi(2))
            .sum::<f64>()
            / n;
        assert!((mean - 128.0).abs() < 0.3, "{mean}");
        assert!((var.sqrt() - 4.0).abs() < 0.4, "{}", var.sqrt());
    }
}
