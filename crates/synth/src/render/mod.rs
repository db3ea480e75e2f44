//! The renderer of the synthetic world: one front-camera image and its depth buffer.
//!
//! [`render`] draws a [`World`] as seen by a [`CameraRig`]:
//!
//! 1. **Look.** The sample's appearance is drawn from the rng within the ranges of
//!    [`RenderConfig`]: sun direction, ambient light, sky and haze colours, clouds, the
//!    distant backdrop (tree line, hills or skyline), the surface palette, the dash gap, the
//!    photometric settings. The render is a pure function of (world, rig, config, rng state).
//! 2. **Ground index.** A uniform grid of cells of about 4 m over the world lists, per cell,
//!    the surface-polygon edges, the paint primitives (markings, and curbs found where
//!    sidewalk meets asphalt) and the soft shadows that touch it.
//! 3. **Sky and ground.** One ray per pixel, computed row-wise incrementally from the rig,
//!    so the horizon follows pitch and roll. A ray that meets the ground (`z = 0`) is
//!    coloured from the map at that world point: the topmost surface polygon (asphalt,
//!    sidewalk, grass or the background), textured at the mip level of the pixel's
//!    footprint; then the paint, anti-aliased by box-filtering the paint bands over the
//!    pixel's footprint on the ground (thin far lines fade instead of aliasing); then
//!    shadows and haze.
//! 4. **Solids.** Buildings and traffic objects (a few shaded boxes per object, Lambert
//!    shading from the sun, windows) are clipped to the near plane, projected and filled
//!    as convex polygons with a z-buffer shared with the ground.
//! 5. **Photometric variation.** Optional slight blur, brightness, contrast, colour
//!    temperature, vignetting and Gaussian noise.
//!
//! # Pixel convention
//! Pixel `(col, row)` samples the ray through the pixel coordinate `[col, row]` of
//! [`geom::Pinhole::project`] (pixel centres at integer coordinates): a world point `p`
//! lands in the pixel nearest to `rig.intrinsics.project(rig.world_to_camera(p))`, the
//! projection the ground truth uses.
//!
//! # Example
//! ```
//! use synth::render::{RenderConfig, encode_jpeg, fixtures, render};
//! use geom::Rng;
//!
//! let world = fixtures::straight_road();
//! let rig = fixtures::rig(200, 112);
//! let out = render(&world, &rig, &RenderConfig::default(), &mut Rng::new(7));
//! assert_eq!(out.image.dimensions(), (200, 112));
//! assert_eq!(out.depth.len(), 200 * 112);
//! // The top row sees the sky, the bottom row the road a few metres ahead.
//! assert!(out.depth[0].is_infinite());
//! assert!(out.depth[200 * 111] < 10.0);
//! let jpeg = encode_jpeg(&out.image, 90)?;
//! assert_eq!(&jpeg[..2], &[0xFF, 0xD8]);
//! # Ok::<(), synth::render::RenderError>(())
//! ```

mod ground;
mod index;
mod look;
mod paint;
mod post;
mod solids;
mod texture;

#[cfg(any(test, feature = "fixtures"))]
pub mod fixtures;

#[cfg(test)]
mod tests;

use geom::Rng;
use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::world::{CameraRig, World};

/// Cell size of the ground index (metres).
const INDEX_CELL: f64 = 4.0;

/// What can go wrong in the renderer's API.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// A config value is out of its range.
    #[error("render config: {0}")]
    Config(String),
    /// JPEG encoding failed (for example for an empty image).
    #[error("JPEG encoding failed: {0}")]
    Jpeg(#[from] image::ImageError),
}

/// The renderer's knobs. Ranges are `[lo, hi]`, drawn uniformly per sample from the rng;
/// `[x, x]` fixes a value. Serialised as a table of these fields (missing fields take their
/// defaults, unknown ones are an error). [`RenderConfig::default`] is the training distribution;
/// [`RenderConfig::plain`] switches every photometric variation off (for tests and for
/// looking at geometry).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderConfig {
    /// Supersampling per image axis: 1 (the default) traces one ray per pixel, `n` traces
    /// `n x n` and averages them (about `n²` times slower). The depth of a pixel is then the
    /// nearest of its sub-samples.
    pub supersample: u32,
    /// Sun elevation above the horizon (degrees). Default `[25, 70]`.
    pub sun_elevation_deg: [f64; 2],
    /// Ambient (sky) light weight in `[0, 1]`; the sun gets the rest. Lower values give
    /// harder contrast between lit and shadowed faces. Default `[0.35, 0.6]`.
    pub ambient: [f64; 2],
    /// Probability of an overcast sky: grey, soft light, only faint contact shadows.
    /// Default 0.2.
    pub overcast_probability: f64,
    /// Cloud cover of a clear sky in `[0, 1]`. Default `[0.0, 0.6]`.
    pub cloud_cover: [f64; 2],
    /// Haze distance (metres): the ground keeps `exp(-d / fog)` of its colour at distance
    /// `d`. Default `[250, 700]`.
    pub fog_distance: [f64; 2],
    /// Whether objects and buildings cast soft sun shadows on the ground. Default true.
    pub shadows: bool,
    /// Gap between the dashes of a dashed line (metres). Default `[6, 9]`.
    pub dash_gap: [f64; 2],
    /// Painted length of a dash (metres). Default 3.
    pub dash_length: f64,
    /// Brightness: a gain on every channel. Default `[0.8, 1.2]`.
    pub brightness: [f64; 2],
    /// Contrast around mid-grey. Default `[0.85, 1.15]`.
    pub contrast: [f64; 2],
    /// Colour temperature: red gain `1 + t`, blue gain `1 - t` (positive is warmer).
    /// Default `[-0.08, 0.08]`.
    pub color_temperature: [f64; 2],
    /// Standard deviation of the Gaussian sensor noise (8-bit levels). Default `[1, 5]`.
    pub noise_sigma: [f64; 2],
    /// Probability of a slight blur (a 3 x 3 binomial kernel). Default 0.3.
    pub blur_probability: f64,
    /// Vignetting: brightness falls by about half this at the corners. Default `[0, 0.3]`.
    pub vignetting: [f64; 2],
}

impl Default for RenderConfig {
    fn default() -> Self {
        RenderConfig {
            supersample: 1,
            sun_elevation_deg: [25.0, 70.0],
            ambient: [0.35, 0.6],
            overcast_probability: 0.2,
            cloud_cover: [0.0, 0.6],
            fog_distance: [250.0, 700.0],
            shadows: true,
            dash_gap: [6.0, 9.0],
            dash_length: 3.0,
            brightness: [0.8, 1.2],
            contrast: [0.85, 1.15],
            color_temperature: [-0.08, 0.08],
            noise_sigma: [1.0, 5.0],
            blur_probability: 0.3,
            vignetting: [0.0, 0.3],
        }
    }
}

impl RenderConfig {
    /// The default scene variation (sun, sky, palette) without photometric variation: no
    /// noise, no blur, no vignetting, neutral brightness, contrast and colour.
    pub fn plain() -> Self {
        RenderConfig {
            brightness: [1.0, 1.0],
            contrast: [1.0, 1.0],
            color_temperature: [0.0, 0.0],
            noise_sigma: [0.0, 0.0],
            blur_probability: 0.0,
            vignetting: [0.0, 0.0],
            ..RenderConfig::default()
        }
    }

    /// Checks every value against its documented range.
    pub fn validate(&self) -> Result<(), RenderError> {
        let bad = |what: &str| Err(RenderError::Config(what.to_string()));
        let range = |r: [f64; 2], lo: f64, hi: f64| {
            r[0].is_finite() && r[1].is_finite() && r[0] <= r[1] && r[0] >= lo && r[1] <= hi
        };
        let prob = |p: f64| (0.0..=1.0).contains(&p);
        if !(1..=8).contains(&self.supersample) {
            return bad("supersample must be 1 to 8");
        }
        if !range(self.sun_elevation_deg, 1.0, 90.0) {
            return bad("sun_elevation_deg must be an increasing range in [1, 90]");
        }
        if !range(self.ambient, 0.0, 1.0) {
            return bad("ambient must be an increasing range in [0, 1]");
        }
        if !prob(self.overcast_probability) || !prob(self.blur_probability) {
            return bad("probabilities must be in [0, 1]");
        }
        if !range(self.cloud_cover, 0.0, 1.0) {
            return bad("cloud_cover must be an increasing range in [0, 1]");
        }
        if !range(self.fog_distance, 1.0, 1e7) {
            return bad("fog_distance must be an increasing range in [1, 1e7] metres");
        }
        if !range(self.dash_gap, 0.1, 100.0) || !(0.1..=100.0).contains(&self.dash_length) {
            return bad("dash_gap and dash_length must be in [0.1, 100] metres");
        }
        if !range(self.brightness, 0.0, 4.0) || !range(self.contrast, 0.0, 4.0) {
            return bad("brightness and contrast must be increasing ranges in [0, 4]");
        }
        if !range(self.color_temperature, -0.5, 0.5) {
            return bad("color_temperature must be an increasing range in [-0.5, 0.5]");
        }
        if !range(self.noise_sigma, 0.0, 100.0) {
            return bad("noise_sigma must be an increasing range in [0, 100]");
        }
        if !range(self.vignetting, 0.0, 1.0) {
            return bad("vignetting must be an increasing range in [0, 1]");
        }
        Ok(())
    }
}

/// A rendered sample.
#[derive(Clone, Debug)]
pub struct Rendered {
    /// The image, `rig.intrinsics.width x height`.
    pub image: RgbImage,
    /// Depth per pixel, row-major: metres along the camera z axis of the nearest surface
    /// (ground, building or object); `f32::INFINITY` where the ray meets nothing (sky and
    /// the distant backdrop).
    pub depth: Vec<f32>,
}

/// Renders `world` from `rig` (image size from `rig.intrinsics`). Deterministic: the same
/// world, rig, config and rng state give the same bytes; the rng advances by a fixed
/// number of draws. Values outside [`RenderConfig::validate`]'s ranges are clamped where
/// that makes sense (supersampling to 1–8).
pub fn render(world: &World, rig: &CameraRig, cfg: &RenderConfig, rng: &mut Rng) -> Rendered {
    let look = look::Look::draw(cfg, rng);
    let (w, h) = (rig.intrinsics.width, rig.intrinsics.height);
    let ss = cfg.supersample.clamp(1, 8);

    let shadows = solids::shadows(world, &look);
    let extra: Vec<geom::Point> = shadows
        .iter()
        .flat_map(|s| s.polygon.iter().copied())
        .collect();
    let mut index = index::GroundIndex::new(world, &extra, INDEX_CELL);
    let mut prims = paint::marking_prims(world, &look);
    let curbs = paint::curb_prims(world, &index, &look, world.markings.len() as u32);
    prims.extend(curbs);
    index.set_prims(prims);
    index.set_shadows(shadows);

    // Render at the supersampled size: sub-pixel k of pixel i sits at i + (k + 0.5) / ss -
    // 0.5 in the output's pixel coordinates.
    let mut hi_rig = *rig;
    if ss > 1 {
        let s = f64::from(ss);
        let c = rig.intrinsics;
        hi_rig.intrinsics = geom::Pinhole {
            fx: c.fx * s,
            fy: c.fy * s,
            cx: (c.cx + 0.5) * s - 0.5,
            cy: (c.cy + 0.5) * s - 0.5,
            width: c.width.saturating_mul(ss),
            height: c.height.saturating_mul(ss),
        };
    }
    let cam = hi_rig.intrinsics;
    let (hw, hh) = (cam.width as usize, cam.height as usize);
    let mut rgb = vec![0u8; hw * hh * 3];
    // 1 / camera z: 0 is nothing (sky); solids first, so the ground shades only what shows.
    let mut inv_depth = vec![0f32; hw * hh];
    solids::draw(&mut rgb, &mut inv_depth, &cam, &hi_rig, world, &look);
    ground::draw(&mut rgb, &mut inv_depth, &cam, &hi_rig, &look, &index);
    let depth: Vec<f32> = inv_depth.iter().map(|&w| 1.0 / w).collect();

    let (mut rgb, depth) = if ss > 1 {
        downsample(&rgb, &depth, w as usize, h as usize, ss as usize)
    } else {
        (rgb, depth)
    };
    post::apply(&mut rgb, w as usize, h as usize, &look.photometric);
    let image = RgbImage::from_raw(w, h, rgb).unwrap_or_else(|| RgbImage::new(w, h));
    Rendered { image, depth }
}

/// Averages `ss x ss` blocks of colour; the depth of a block is its nearest sub-sample.
fn downsample(rgb: &[u8], depth: &[f32], w: usize, h: usize, ss: usize) -> (Vec<u8>, Vec<f32>) {
    let hw = w * ss;
    let mut out = vec![0u8; w * h * 3];
    let mut out_depth = vec![f32::INFINITY; w * h];
    let n = (ss * ss) as u32;
    for j in 0..h {
        for i in 0..w {
            let mut acc = [0u32; 3];
            let mut d = f32::INFINITY;
            for dy in 0..ss {
                for dx in 0..ss {
                    let k = (j * ss + dy) * hw + i * ss + dx;
                    for c in 0..3 {
                        acc[c] += u32::from(rgb[3 * k + c]);
                    }
                    d = d.min(depth[k]);
                }
            }
            for c in 0..3 {
                out[3 * (j * w + i) + c] = ((acc[c] + n / 2) / n) as u8;
            }
            out_depth[j * w + i] = d;
        }
    }
    (out, out_depth)
}

/// Encodes an image as baseline JPEG (`quality` 1–100, clamped).
pub fn encode_jpeg(img: &RgbImage, quality: u8) -> Result<Vec<u8>, RenderError> {
    let mut buf = Vec::new();
    let mut enc =
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, quality.clamp(1, 100));
    enc.encode_image(img)?;
    Ok(buf)
}
