//! The appearance of one sample: light, sky, palette and photometric settings, drawn from
//! the rng within the ranges of [`RenderConfig`]. Every draw happens here, in a fixed order,
//! so that a render is a pure function of (world, rig, config, rng state).

use geom::Rng;

use super::RenderConfig;

/// The backdrop (distant tree line, hills or skyline) as sin(elevation) per azimuth bin.
pub(super) const BACKDROP_BINS: usize = 2048;

/// Photometric settings of one sample.
#[derive(Clone, Debug)]
pub(super) struct Photometric {
    /// Per-channel gain (brightness times colour temperature).
    pub gain: [f32; 3],
    /// Contrast around mid-grey.
    pub contrast: f32,
    /// Sensor noise standard deviation (8-bit levels).
    pub noise_sigma: f32,
    /// Whether to blur slightly.
    pub blur: bool,
    /// Vignetting strength.
    pub vignetting: f32,
    /// Seed of the per-pixel noise.
    pub noise_seed: u64,
}

/// Everything drawn per sample.
#[derive(Clone, Debug)]
pub(super) struct Look {
    /// Unit vector towards the sun (world frame).
    pub sun: [f64; 3],
    /// Ambient light weight.
    pub ambient: f64,
    /// Direct sunlight weight.
    pub diffuse: f64,
    /// Whether objects and buildings cast (sun-directed) shadows.
    pub cast_shadows: bool,
    /// Sky colour at the zenith.
    pub zenith: [f32; 3],
    /// Sky colour at the horizon; also the haze colour of far ground.
    pub horizon: [f32; 3],
    /// Cloud cover in [0, 1].
    pub cloud_cover: f32,
    /// Cloud colour.
    pub cloud: [f32; 3],
    /// Offset of the cloud texture (metres).
    pub cloud_offset: [f64; 2],
    /// Haze distance (metres): ground colour weight exp(-d / fog).
    pub fog_distance: f64,
    /// Surface colours (lit, sRGB levels).
    pub asphalt: [f32; 3],
    /// Sidewalk concrete.
    pub sidewalk: [f32; 3],
    /// Grass.
    pub grass: [f32; 3],
    /// Curb top (light concrete).
    pub curb_top: [f32; 3],
    /// Curb face and gutter (darker).
    pub curb_face: [f32; 3],
    /// White paint.
    pub white: [f32; 3],
    /// Yellow paint.
    pub yellow: [f32; 3],
    /// Paint opacity.
    pub paint_alpha: f32,
    /// Gap between dashes (metres).
    pub dash_gap: f64,
    /// Dash length (metres).
    pub dash_length: f64,
    /// Seed for per-marking dash phases.
    pub dash_seed: u64,
    /// Offset of the ground texture (metres), so that the tile is placed differently in
    /// every sample.
    pub texture_offset: [f64; 2],
    /// Backdrop height per azimuth bin (sin of the elevation).
    pub backdrop: Vec<f32>,
    /// Backdrop colour (before haze).
    pub backdrop_colour: [f32; 3],
    /// Photometric settings.
    pub photometric: Photometric,
}

fn pick(rng: &mut Rng, r: [f64; 2]) -> f64 {
    let (lo, hi) = if r[0] <= r[1] {
        (r[0], r[1])
    } else {
        (r[1], r[0])
    };
    if lo == hi { lo } else { rng.range(lo, hi) }
}

fn grey(v: f64, tint: [f64; 3]) -> [f32; 3] {
    [
        (v + tint[0]) as f32,
        (v + tint[1]) as f32,
        (v + tint[2]) as f32,
    ]
}

impl Look {
    pub(super) fn draw(cfg: &RenderConfig, rng: &mut Rng) -> Look {
        let overcast = rng.uniform() < cfg.overcast_probability;
        let elevation = pick(rng, cfg.sun_elevation_deg).to_radians();
        let azimuth = rng.range(0.0, std::f64::consts::TAU);
        let (se, ce) = elevation.sin_cos();
        let (sa, ca) = azimuth.sin_cos();
        let sun = [ce * ca, ce * sa, se];
        let mut ambient = pick(rng, cfg.ambient);
        if overcast {
            ambient = ambient.max(0.8);
        }
        let diffuse = 1.0 - ambient;
        let cloud_cover = if overcast {
            1.0
        } else {
            pick(rng, cfg.cloud_cover)
        } as f32;
        let (zenith, horizon, cloud) = if overcast {
            let g = rng.range(150.0, 200.0);
            let z = grey(g, [0.0, 2.0, 6.0]);
            let h = grey(g + rng.range(5.0, 25.0), [0.0, 1.0, 3.0]);
            (z, h, grey(g + 10.0, [0.0, 0.0, 0.0]))
        } else {
            let z = [
                rng.range(60.0, 115.0) as f32,
                rng.range(115.0, 160.0) as f32,
                rng.range(185.0, 235.0) as f32,
            ];
            let g = rng.range(185.0, 220.0);
            let h = grey(g, [-6.0, 0.0, rng.range(6.0, 18.0)]);
            (z, h, grey(rng.range(225.0, 245.0), [0.0, 0.0, 2.0]))
        };
        let cloud_offset = [rng.range(0.0, 1e4), rng.range(0.0, 1e4)];
        let fog_distance = pick(rng, cfg.fog_distance).max(1.0);

        let a = rng.range(82.0, 118.0);
        let at = rng.range(-3.0, 3.0);
        let asphalt = grey(a, [at, 0.0, -at + 2.0]);
        let s = rng.range(145.0, 185.0);
        let sidewalk = grey(s, [4.0, 1.0, -5.0]);
        let grass = [
            rng.range(55.0, 90.0) as f32,
            rng.range(88.0, 120.0) as f32,
            rng.range(30.0, 58.0) as f32,
        ];
        let curb_top = grey(s * 1.12, [3.0, 1.0, -3.0]);
        let curb_face = grey(s * 0.62, [0.0, 0.0, 0.0]);
        let w = rng.range(212.0, 238.0);
        let white = grey(w, [0.0, 0.0, -2.0]);
        let yellow = [
            rng.range(200.0, 228.0) as f32,
            rng.range(155.0, 185.0) as f32,
            rng.range(35.0, 70.0) as f32,
        ];
        let paint_alpha = rng.range(0.72, 0.95) as f32;
        let dash_gap = pick(rng, cfg.dash_gap).max(0.1);
        let dash_length = cfg.dash_length.max(0.1);
        let dash_seed = rng.next_u64();
        let texture_offset = [rng.range(0.0, 1e3), rng.range(0.0, 1e3)];

        let (backdrop, backdrop_colour) = draw_backdrop(rng, overcast);

        let brightness = pick(rng, cfg.brightness);
        let temperature = pick(rng, cfg.color_temperature);
        let gain = [
            (brightness * (1.0 + temperature)) as f32,
            brightness as f32,
            (brightness * (1.0 - temperature)) as f32,
        ];
        let photometric = Photometric {
            gain,
            contrast: pick(rng, cfg.contrast) as f32,
            noise_sigma: pick(rng, cfg.noise_sigma).max(0.0) as f32,
            blur: rng.uniform() < cfg.blur_probability,
            vignetting: pick(rng, cfg.vignetting).max(0.0) as f32,
            noise_seed: rng.next_u64(),
        };
        Look {
            sun,
            ambient,
            diffuse,
            cast_shadows: cfg.shadows && !overcast,
            zenith,
            horizon,
            cloud_cover,
            cloud,
            cloud_offset,
            fog_distance,
            asphalt,
            sidewalk,
            grass,
            curb_top,
            curb_face,
            white,
            yellow,
            paint_alpha,
            dash_gap,
            dash_length,
            dash_seed,
            texture_offset,
            backdrop,
            backdrop_colour,
            photometric,
        }
    }

    /// The brightness of a surface with world normal `n`, relative to the lit ground (1).
    pub(super) fn light(&self, n: [f64; 3]) -> f32 {
        let lit = n[0] * self.sun[0] + n[1] * self.sun[1] + n[2] * self.sun[2];
        let ground = self.ambient + self.diffuse * self.sun[2].max(0.0);
        // Vertical faces see half the sky.
        let sky = 0.5 + 0.5 * n[2].clamp(-1.0, 1.0);
        ((self.ambient * (0.55 + 0.45 * sky) + self.diffuse * lit.max(0.0)) / ground) as f32
    }

    /// The ground's brightness in full shadow, relative to lit ground.
    pub(super) fn shadow_level(&self) -> f32 {
        (self.ambient / (self.ambient + self.diffuse * self.sun[2].max(0.0))) as f32
    }
}

/// A distant horizon: a tree line, rolling hills or a city skyline.
fn draw_backdrop(rng: &mut Rng, overcast: bool) -> (Vec<f32>, [f32; 3]) {
    let kind = rng.int(0, 2);
    let mut out = vec![0f32; BACKDROP_BINS];
    // Smooth part: a few sines of random phase.
    let waves: Vec<(f64, f64, f64)> = (0..5)
        .map(|k| {
            let freq = [2.0, 5.0, 11.0, 23.0, 47.0][k];
            (freq, rng.range(0.0, std::f64::consts::TAU), rng.uniform())
        })
        .collect();
    let base = rng.range(0.008, 0.03);
    let mut block_h = 0.0;
    let mut block_left = 0usize;
    for (i, v) in out.iter_mut().enumerate() {
        let phi = i as f64 / BACKDROP_BINS as f64 * std::f64::consts::TAU;
        let smooth: f64 = waves
            .iter()
            .map(|&(f, ph, a)| a * (f * phi + ph).sin() / f.sqrt())
            .sum();
        let h = match kind {
            // Tree line: bumpy.
            0 => base + 0.008 * smooth + 0.006 * rng.uniform(),
            // Hills: smooth and higher.
            1 => 1.5 * base + 0.02 * smooth,
            // Skyline: flat-topped blocks.
            _ => {
                if block_left == 0 {
                    block_left = rng.int(4, 30);
                    block_h = if rng.uniform() < 0.25 {
                        0.004
                    } else {
                        base + rng.range(0.0, 0.05)
                    };
                }
                block_left -= 1;
                block_h
            }
        };
        *v = h.max(0.0) as f32;
    }
    let colour = match kind {
        0 => [
            rng.range(45.0, 70.0) as f32,
            rng.range(62.0, 85.0) as f32,
            rng.range(45.0, 60.0) as f32,
        ],
        1 => [
            rng.range(80.0, 110.0) as f32,
            rng.range(95.0, 120.0) as f32,
            rng.range(85.0, 110.0) as f32,
        ],
        _ => {
            let g = rng.range(100.0, 150.0) as f32;
            [g, g + 3.0, g + 8.0]
        }
    };
    let colour = if overcast {
        colour.map(|c| c * 0.9 + 15.0)
    } else {
        colour
    };
    (out, colour)
}
