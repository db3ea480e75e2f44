//! The sky and the flat ground: one ray per pixel, computed row-wise incrementally from the
//! rig (the horizon follows pitch and roll), the ground coloured from the map through the
//! [`GroundIndex`].

use geom::{Pinhole, Point};

use super::index::{GroundIndex, band_coverage, periodic_coverage};
use super::look::{BACKDROP_BINS, Look};
use super::texture::{Texture, texture};
use crate::world::{CameraRig, SurfaceKind};

/// Ground farther than this (metres) is pure haze.
const FAR: f64 = 1e5;
/// Altitude of the cloud layer (metres).
const CLOUD_ALTITUDE: f64 = 1500.0;
/// Texel sizes (metres) of the fine and the coarse ground texture.
const FINE_TEXEL: f64 = 0.05;
const COARSE_TEXEL: f64 = 0.9;

struct Shader<'a> {
    index: &'a GroundIndex,
    look: &'a Look,
    tex: &'static Texture,
    shadow_level: f32,
    /// Inverse focal length (for the sky's footprint).
    inv_f: f64,
    /// The highest backdrop (sin elevation).
    backdrop_max: f32,
    /// exp(-x) for x = k / FOG_STEPS_PER_UNIT, k in 0..FOG_TABLE.
    fog_table: Vec<f32>,
    /// Table steps per metre.
    fog_scale: f64,
}

/// The fog table covers exp(-x) for x in [0, FOG_RANGE).
const FOG_RANGE: f64 = 16.0;
const FOG_TABLE: usize = 1024;

/// Fills the pixels of `cam`'s image that the solids left uncovered (or that the ground is
/// nearer at) with ground or sky: `rgb` row-major, 3 bytes a pixel; `inv_depth` holds
/// 1 / (camera z) of what each pixel sees, 0 for nothing (sky).
pub(super) fn draw(
    rgb: &mut [u8],
    inv_depth: &mut [f32],
    cam: &Pinhole,
    rig: &CameraRig,
    look: &Look,
    index: &GroundIndex,
) {
    let (w, h) = (cam.width as usize, cam.height as usize);
    if w == 0 || h == 0 {
        return;
    }
    let r = rig.rotation();
    let shader = Shader {
        index,
        look,
        tex: texture(),
        shadow_level: look.shadow_level(),
        inv_f: 2.0 / (cam.fx + cam.fy),
        backdrop_max: look.backdrop.iter().copied().fold(0.0, f32::max),
        fog_table: (0..=FOG_TABLE)
            .map(|k| (-(k as f64) * FOG_RANGE / FOG_TABLE as f64).exp() as f32)
            .collect(),
        fog_scale: FOG_TABLE as f64 / FOG_RANGE / look.fog_distance,
    };
    // World direction of the ray through pixel (u, v): r0 * (u - cx) / fx + r1 * (v - cy) /
    // fy + r2, linear in u along a row. Its camera z component is 1, so the ground at
    // t = -height / ray_z is at camera depth t.
    let du = [r[0][0] / cam.fx, r[0][1] / cam.fx, r[0][2] / cam.fx];
    let dv = [r[1][0] / cam.fy, r[1][1] / cam.fy, r[1][2] / cam.fy];
    let eye = rig.position;
    let height = rig.height;
    let inv_height = 1.0 / height;
    for (j, (row_rgb, row_depth)) in rgb
        .chunks_exact_mut(3 * w)
        .zip(inv_depth.chunks_exact_mut(w))
        .enumerate()
    {
        let b = (j as f64 - cam.cy) / cam.fy;
        let a0 = -cam.cx / cam.fx;
        let w0 = [
            r[0][0] * a0 + r[1][0] * b + r[2][0],
            r[0][1] * a0 + r[1][1] * b + r[2][1],
            r[0][2] * a0 + r[1][2] * b + r[2][2],
        ];
        for (i, (px, d)) in row_rgb
            .chunks_exact_mut(3)
            .zip(row_depth.iter_mut())
            .enumerate()
        {
            let fi = i as f64;
            let ray_z = w0[2] + fi * du[2];
            let colour = if ray_z < 0.0 {
                let inv_t = (-ray_z * inv_height) as f32;
                if inv_t <= *d {
                    continue;
                }
                *d = inv_t;
                let ray = [w0[0] + fi * du[0], w0[1] + fi * du[1], ray_z];
                let inv = 1.0 / ray_z;
                let t = -height * inv;
                if t > FAR {
                    look.horizon
                } else {
                    let p = [eye[0] + t * ray[0], eye[1] + t * ray[1]];
                    let ku = du[2] * inv;
                    let kv = dv[2] * inv;
                    let fu = [t * (du[0] - ray[0] * ku), t * (du[1] - ray[1] * ku)];
                    let fv = [t * (dv[0] - ray[0] * kv), t * (dv[1] - ray[1] * kv)];
                    let c = shader.ground(p, fu, fv);
                    let fog = shader.fog(t);
                    let hz = look.horizon;
                    [
                        hz[0] + (c[0] - hz[0]) * fog,
                        hz[1] + (c[1] - hz[1]) * fog,
                        hz[2] + (c[2] - hz[2]) * fog,
                    ]
                }
            } else {
                if *d > 0.0 {
                    continue;
                }
                let ray = [w0[0] + fi * du[0], w0[1] + fi * du[1], ray_z];
                shader.sky(ray, [eye[0], eye[1]])
            };
            px[0] = to_u8(colour[0]);
            px[1] = to_u8(colour[1]);
            px[2] = to_u8(colour[2]);
        }
    }
}

/// A colour level as a byte, rounded to nearest: below 0 is 0, above 255 is 255, NaN 0.
/// (Adding 1.5 * 2^23 leaves the rounded integer in the low mantissa bits: cheaper than
/// the saturating float-to-int cast on baseline x86-64.)
#[inline]
pub(super) fn to_u8(v: f32) -> u8 {
    (v.clamp(0.0, 255.0) + 12_582_912.0).to_bits() as u8
}

impl Shader<'_> {
    /// exp(-t / fog distance), linearly interpolated from the table.
    #[inline]
    fn fog(&self, t: f64) -> f32 {
        let x = t * self.fog_scale;
        if x.is_nan() || x >= FOG_TABLE as f64 {
            return 0.0;
        }
        let k = x as usize;
        let f = (x - k as f64) as f32;
        self.fog_table[k] + (self.fog_table[k + 1] - self.fog_table[k]) * f
    }

    /// The colour of the ground at `p`, with `fu`, `fv` the ground vectors of one pixel step
    /// right and down (the pixel footprint).
    #[inline]
    fn ground(&self, p: Point, fu: Point, fv: Point) -> [f32; 3] {
        let nu = (fu[0] * fu[0] + fu[1] * fu[1]).sqrt();
        let nv = (fv[0] * fv[0] + fv[1] * fv[1]).sqrt();
        let footprint = (nu * nv).sqrt();
        let cell = self.index.cell_of(p);
        let kind = match cell {
            Some(c) => self.index.surface_in(c, p),
            None => self.index.background,
        };
        let q = [
            p[0] + self.look.texture_offset[0],
            p[1] + self.look.texture_offset[1],
        ];
        let fine = self.tex.sample(q[0], q[1], 1.0 / FINE_TEXEL, footprint);
        let coarse = self
            .tex
            .sample(q[1] + 311.0, -q[0], 1.0 / COARSE_TEXEL, footprint);
        let mut col = self.surface(kind, fine, coarse);
        let Some(cell) = cell else {
            return col;
        };
        // Surface boundaries: where an edge is within the footprint, mix in the surface on
        // its other side by the share of the footprint beyond it (a box filter across it).
        if let Some((d, toward)) = self.index.nearest_edge(cell, p, 0.5 * (nu + nv)) {
            let fw = (toward[0] * fu[0] + toward[1] * fu[1]).abs()
                + (toward[0] * fv[0] + toward[1] * fv[1]).abs();
            if d < 0.5 * fw {
                let step = d + 0.25 * fw + 1e-3;
                let other = self
                    .index
                    .surface([p[0] + step * toward[0], p[1] + step * toward[1]]);
                if other != kind {
                    let beyond = (0.5 - d / fw) as f32;
                    blend(&mut col, self.surface(other, fine, coarse), beyond);
                }
            }
        }
        // Paint: coverage per group of primitives (one polyline), then paint over.
        let ids = self.index.prims_in(cell);
        if !ids.is_empty() {
            let reach_pad = 0.5 * (nu + nv);
            let mut group = u32::MAX;
            let mut acc = 0.0f64;
            let mut paint = [0f32; 3];
            let mut alpha = 0f32;
            let wear = 0.85 + 0.15 * fine;
            for &id in ids {
                let g = &self.index.prim_geom[id as usize];
                let rel = [p[0] - g.a[0], p[1] - g.a[1]];
                let dist = g.dir[0] * rel[1] - g.dir[1] * rel[0];
                let tau = rel[0] * g.dir[0] + rel[1] * g.dir[1];
                let near = dist.abs() <= g.reach + reach_pad
                    && tau >= -reach_pad
                    && tau <= g.len + reach_pad;
                if g.group != group {
                    if acc > 0.0 {
                        blend(&mut col, paint, acc.min(1.0) as f32 * alpha * wear);
                    }
                    group = g.group;
                    acc = 0.0;
                }
                if !near {
                    continue;
                }
                let pr = &self.index.prims[id as usize];
                paint = pr.colour;
                alpha = pr.alpha;
                let n = [-pr.dir[1], pr.dir[0]];
                let fw_n = ((n[0] * fu[0] + n[1] * fu[1]).abs()
                    + (n[0] * fv[0] + n[1] * fv[1]).abs())
                .max(1e-4);
                let fw_t = ((pr.dir[0] * fu[0] + pr.dir[1] * fu[1]).abs()
                    + (pr.dir[0] * fv[0] + pr.dir[1] * fv[1]).abs())
                .max(1e-4);
                let mut lateral = band_coverage(dist, pr.bands[0][0], pr.bands[0][1], fw_n);
                if pr.nbands > 1 {
                    lateral += band_coverage(dist, pr.bands[1][0], pr.bands[1][1], fw_n);
                }
                if lateral <= 0.0 {
                    continue;
                }
                let mut along = band_coverage(tau, 0.0, pr.len, fw_t);
                if let Some(pat) = pr.pattern {
                    along *= periodic_coverage(pr.s0 + tau - pat.phase, pat.period, pat.duty, fw_t);
                }
                acc += lateral * along;
            }
            if acc > 0.0 {
                blend(&mut col, paint, acc.min(1.0) as f32 * alpha * wear);
            }
        }
        // Shadows: the darkest one wins.
        let ids = self.index.shadows_in(cell);
        if !ids.is_empty() {
            let mut dark = 0f32;
            for &id in ids {
                let s = &self.index.shadows[id as usize];
                dark = dark.max(s.amount(p) * s.dark);
            }
            if dark > 0.0 {
                let k = 1.0 - dark * (1.0 - self.shadow_level);
                col = [col[0] * k, col[1] * k, col[2] * k];
            }
        }
        col
    }

    /// The colour of a surface kind, from the fine and coarse texture values.
    #[inline]
    fn surface(&self, kind: SurfaceKind, fine: f32, coarse: f32) -> [f32; 3] {
        match kind {
            SurfaceKind::Asphalt => {
                let k = 1.0 + 0.13 * fine + 0.12 * coarse;
                scale(self.look.asphalt, k)
            }
            SurfaceKind::Sidewalk => {
                let k = 1.0 + 0.07 * fine + 0.07 * coarse;
                scale(self.look.sidewalk, k)
            }
            SurfaceKind::Grass => {
                let g = self.look.grass;
                let k = 1.0 + 0.3 * fine + 0.1 * coarse;
                // Coarse patches shift green towards dry yellow-brown.
                let dry = (0.5 * coarse).max(0.0);
                [(g[0] + 40.0 * dry) * k, (g[1] + 10.0 * dry) * k, g[2] * k]
            }
        }
    }

    /// The sky (and the distant backdrop) along the world direction `ray` (upwards).
    #[inline]
    fn sky(&self, ray: [f64; 3], eye: Point) -> [f32; 3] {
        let look = self.look;
        let norm = (ray[0] * ray[0] + ray[1] * ray[1] + ray[2] * ray[2]).sqrt();
        let sin_el = ray[2] / norm;
        let g = sin_el.max(0.0).sqrt() as f32;
        let (z, hz) = (look.zenith, look.horizon);
        let mut col = [
            hz[0] + (z[0] - hz[0]) * g,
            hz[1] + (z[1] - hz[1]) * g,
            hz[2] + (z[2] - hz[2]) * g,
        ];
        if look.cloud_cover > 0.0 && sin_el > 0.01 {
            let dist = CLOUD_ALTITUDE / sin_el;
            let scale_xy = dist / norm;
            let cx = eye[0] + ray[0] * scale_xy + look.cloud_offset[0];
            let cy = eye[1] + ray[1] * scale_xy + look.cloud_offset[1];
            let footprint = dist * self.inv_f / sin_el.sqrt();
            let v = self.tex.sample(cx, cy, 1.0 / 60.0, footprint);
            let v01 = 0.5 + 0.5 * v;
            let threshold = 1.0 - 0.85 * look.cloud_cover;
            let density = ((v01 - threshold) * (1.0 / 0.12) + 0.5).clamp(0.0, 1.0)
                * (sin_el as f32 * 12.0).min(1.0);
            let shade = 0.82 + 0.18 * v;
            let cl = look.cloud;
            blend(
                &mut col,
                [cl[0] * shade, cl[1] * shade, cl[2] * shade],
                density,
            );
        }
        let sin_el = sin_el as f32;
        if sin_el < self.backdrop_max + 0.01 {
            let azimuth = fast_atan2(ray[1], ray[0]);
            let bin = ((azimuth / std::f64::consts::TAU + 0.5) * BACKDROP_BINS as f64) as usize
                % BACKDROP_BINS;
            let top = look.backdrop[bin];
            let cover = ((top - sin_el) / self.inv_f as f32 + 0.5).clamp(0.0, 1.0);
            if cover > 0.0 {
                let b = look.backdrop_colour;
                let hazed = [
                    b[0] + (hz[0] - b[0]) * 0.45,
                    b[1] + (hz[1] - b[1]) * 0.45,
                    b[2] + (hz[2] - b[2]) * 0.45,
                ];
                blend(&mut col, hazed, cover);
            }
        }
        col
    }
}

#[inline]
fn scale(c: [f32; 3], k: f32) -> [f32; 3] {
    [c[0] * k, c[1] * k, c[2] * k]
}

#[inline]
fn blend(col: &mut [f32; 3], paint: [f32; 3], a: f32) {
    col[0] += (paint[0] - col[0]) * a;
    col[1] += (paint[1] - col[1]) * a;
    col[2] += (paint[2] - col[2]) * a;
}

/// atan2 to about 2e-4 rad (a polynomial on [0, 1] and octant folding).
#[inline]
fn fast_atan2(y: f64, x: f64) -> f64 {
    let (ax, ay) = (x.abs(), y.abs());
    let (mn, mx) = if ax < ay { (ax, ay) } else { (ay, ax) };
    if mx == 0.0 {
        return 0.0;
    }
    let a = mn / mx;
    let s = a * a;
    let mut r = ((-0.046_496_474_9 * s + 0.159_314_22) * s - 0.327_622_764) * s * a + a;
    if ay > ax {
        r = std::f64::consts::FRAC_PI_2 - r;
    }
    if x < 0.0 {
        r = std::f64::consts::PI - r;
    }
    if y < 0.0 { -r } else { r }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn to_u8_rounds_and_saturates() {
        for (v, b) in [
            (0.0, 0),
            (0.49, 0),
            (0.51, 1),
            (254.6, 255),
            (300.0, 255),
            (-5.0, 0),
        ] {
            assert_eq!(to_u8(v), b, "{v}");
        }
        assert_eq!(to_u8(f32::NAN), 0);
        for k in 0..=255u8 {
            assert_eq!(to_u8(f32::from(k)), k);
        }
    }

    #[test]
    fn fast_atan2_is_close() {
        for k in 0..1000 {
            let phi = -std::f64::consts::PI + 0.001 + k as f64 * 0.00628;
            let (y, x) = (phi.sin() * 3.0, phi.cos() * 3.0);
            assert!((fast_atan2(y, x) - y.atan2(x)).abs() < 3e-4, "{phi}");
        }
    }
}
