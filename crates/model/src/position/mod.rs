//! Positional encodings of the feature map: DETR's image encoding, the paper's BEV
//! encoding, and the split of the two (docs/model.md §1, paper §3.3 "BEV positional embedding").
//!
//! All three are sine encodings (see [`sine_channel`]) of positions normalised to `[0, 1]`
//! and scaled by `2 pi`; the first half of an encoding's channels encodes the vertical
//! coordinate (image row / BEV depth `z`), the second half the horizontal one (column /
//! BEV `x`), as DETR's `cat(pos_y, pos_x)`.
//!
//! - **Image** ([`PositionEncodingKind::Image`]): DETR's normalised cumulative position,
//!   `t_row = (row + 1) / (H + 1e-6)`, `t_col = (col + 1) / (W + 1e-6)` for a feature map
//!   of `H x W`.
//! - **BEV** ([`PositionEncodingKind::Bev`]): the flat-world ground point `(x, z)` of each
//!   feature pixel. The camera intrinsics, given at the resolution of the input image, are
//!   scaled to the feature map (`fx, cx` by `W_feat / W_img`, `fy, cy` by `H_feat / H_img`,
//!   as [`geom::Pinhole::scaled`]) and feature pixel `(row, col)` is the pixel
//!   `[col, row]` of that camera (the reference code's convention; it is also where a
//!   stride-`s` convolution centres its output). The ray meets the ground `y = h` at
//!   [`geom::Pinhole::ground_point`]: `b = (row - cy) / fy > 0`, `z = h / b`,
//!   `x = (col - cx) / fx * z`. Then `z` is clamped to `z_limit` (the ray is followed
//!   only that far: `x` is taken at the clamped depth) and `x` to `[-x_limit, x_limit]`,
//!   and normalised: `t_x = (x + x_limit) / (2 x_limit)`, `t_z = z / z_limit` or, with
//!   `log`, `t_z = ln(1 + z) / ln(1 + z_limit)` (more uniform in depth, the paper's final
//!   model). Pixels at or above the horizon (`b <= 0`) have no ground point and get the
//!   constant [`ABOVE_HORIZON`] for both coordinates (outside `[0, 1]`, so distinct from
//!   every ground position).
//!   Unlike the reference code we encode the ground position itself, not a normalised
//!   cumulative sum of it, so that a pixel's encoding depends on its ground point only.
//! - **Split** ([`PositionEncodingKind::Split`], the paper's model): the first half of the
//!   channels carries the image encoding, the second half the BEV encoding.
//! - **Reference split** ([`PositionEncodingKind::ReferenceSplit`]): the split encoding as
//!   the STSU reference code computes it (`split_pe` with `abs_bev`), for its published
//!   weights (docs/model.md §4.3). The image half is DETR's, as above; the BEV half encodes
//!   cumulative sums rather than ground positions. With `f = fx`, `cx`, `cy` scaled to the
//!   feature map, feature cell `(row, col)` has the depth `z = h f / (row - cy + 0.1)` and
//!   `x = z (col - cx) / f` (`fx` for both axes, as the reference). A cell with `z < 0` or
//!   `z > z_limit` is "removed". Otherwise `a = ln(2 + clamp(z, ±z_limit) / z_limit)` and
//!   `b = ln(2 + clamp(x, ±x_limit) / x_limit)`, removed cells `a = b = 0`. The depth
//!   coordinate is the sum of `a` from the row down to the bottom row over that sum from
//!   the top row (`(S + 1e-6)` as the reference divides); the lateral one the sum of `b`
//!   from the left edge to the column over the row's whole sum. Removed cells get 1 for
//!   both. Both are scaled by `2 pi` and sine-encoded.

mod sine;

pub use sine::sine_channel;

use std::f64::consts::PI;

use burn::prelude::*;

use sine::sine_encode;

/// The normalised coordinate given to pixels without a ground point.
pub const ABOVE_HORIZON: f64 = -1.0;

/// Which positional encoding the transformer gets.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum PositionEncodingKind {
    /// DETR's image sine encoding on all channels.
    Image,
    /// The BEV ground-position encoding on all channels.
    Bev,
    /// Half the channels image, half BEV (the paper's split encoding).
    Split,
    /// The split encoding as the STSU reference code computes it (see the
    /// [module docs](self)), for its published weights.
    ReferenceSplit,
}

/// Configuration of a [`PositionEncoding`].
#[derive(Config, Debug)]
pub struct PositionEncodingConfig {
    /// Which encoding (the paper's final model: split with `log`).
    #[config(default = "PositionEncodingKind::Split")]
    pub kind: PositionEncodingKind,
    /// BEV: encode `ln(1 + z)` instead of `z`.
    #[config(default = true)]
    pub log: bool,
    /// The sine temperature `T` (DETR: 10000).
    #[config(default = 10000.0)]
    pub temperature: f64,
    /// BEV: lateral positions are clamped to `[-x_limit, x_limit]` metres (reference: 40).
    #[config(default = 40.0)]
    pub x_limit: f64,
    /// BEV: depths are clamped to `(0, z_limit]` metres (reference: 50).
    #[config(default = 50.0)]
    pub z_limit: f64,
    /// BEV: use this camera height (metres) whatever the input says. The reference code
    /// assumes 1.7 m for every camera, so its weights expect the encoding of 1.7 m.
    #[config(default = "None")]
    pub fixed_camera_height: Option<f64>,
}

impl PositionEncodingConfig {
    /// Builds the encoding for `d_model` channels.
    ///
    /// # Panics
    /// If `d_model` is not a multiple of 4 (image, BEV) or 8 (split): every half of an
    /// encoding needs sine / cosine pairs. See [`crate::StsuConfig::validate`].
    pub fn init(&self, d_model: usize) -> PositionEncoding {
        let multiple = self.channel_multiple();
        assert!(
            d_model.is_multiple_of(multiple) && d_model > 0,
            "the {:?} position encoding needs d_model divisible by {multiple}, got {d_model}",
            self.kind
        );
        let (image, bev) = match self.kind {
            PositionEncodingKind::Image => (d_model, 0),
            PositionEncodingKind::Bev => (0, d_model),
            PositionEncodingKind::Split | PositionEncodingKind::ReferenceSplit => {
                (d_model / 2, d_model / 2)
            }
        };
        PositionEncoding {
            image_channels: image,
            bev_channels: bev,
            log: self.log,
            temperature: self.temperature,
            x_limit: self.x_limit,
            z_limit: self.z_limit,
            cumulative: self.kind == PositionEncodingKind::ReferenceSplit,
            fixed_camera_height: self.fixed_camera_height,
        }
    }

    /// What `d_model` must be a multiple of for this kind.
    pub fn channel_multiple(&self) -> usize {
        match self.kind {
            PositionEncodingKind::Image | PositionEncodingKind::Bev => 4,
            PositionEncodingKind::Split | PositionEncodingKind::ReferenceSplit => 8,
        }
    }
}

/// The positional encoding of a feature map (no parameters; see the [module docs](self)).
#[derive(Module, Debug)]
pub struct PositionEncoding {
    /// Channels of the image encoding (first).
    pub image_channels: usize,
    /// Channels of the BEV encoding (after the image ones).
    pub bev_channels: usize,
    /// BEV: encode `ln(1 + z)`.
    pub log: bool,
    /// Sine temperature.
    pub temperature: f64,
    /// BEV lateral clamp (metres).
    pub x_limit: f64,
    /// BEV depth clamp (metres).
    pub z_limit: f64,
    /// BEV: the reference code's cumulative encoding ([`PositionEncodingKind::ReferenceSplit`]).
    pub cumulative: bool,
    /// BEV: the camera height used for every sample, when set.
    pub fixed_camera_height: Option<f64>,
}

impl PositionEncoding {
    /// The encoding of a `feat_size` feature map computed from an `image_size` input.
    ///
    /// # Shapes
    /// - `feat_size`: `[H, W]` of the feature map; `image_size`: `[H_img, W_img]`
    /// - `intrinsics`: `[B, 4]` = `fx, fy, cx, cy` in pixels of the input image
    /// - `camera_height`: `[B]`, metres above the ground
    /// - returns `[B, image_channels + bev_channels, H, W]`
    pub fn forward(
        &self,
        feat_size: [usize; 2],
        image_size: [usize; 2],
        intrinsics: Tensor<2>,
        camera_height: Tensor<1>,
    ) -> Tensor<4> {
        let [b, _] = intrinsics.dims();
        let device = intrinsics.device();
        let mut parts = Vec::with_capacity(2);
        if self.image_channels > 0 {
            parts.push(self.image(feat_size, b, &device));
        }
        if self.bev_channels > 0 {
            parts.push(self.bev(feat_size, image_size, intrinsics, camera_height));
        }
        Tensor::cat(parts, 1)
    }

    /// DETR's image encoding.
    ///
    /// # Shapes
    /// - returns `[batch, image_channels, H, W]`
    fn image(&self, [h, w]: [usize; 2], batch: usize, device: &Device) -> Tensor<4> {
        let f = self.image_channels / 2;
        let rows = (Tensor::<1, Int>::arange(1..h as i64 + 1, device).float()
            * (2.0 * PI / (h as f64 + 1e-6)))
            .reshape([1, h, 1])
            .expand([1, h, w]);
        let cols = (Tensor::<1, Int>::arange(1..w as i64 + 1, device).float()
            * (2.0 * PI / (w as f64 + 1e-6)))
            .reshape([1, 1, w])
            .expand([1, h, w]);
        let pos = Tensor::cat(
            vec![
                sine_encode(rows, f, self.temperature),
                sine_encode(cols, f, self.temperature),
            ],
            1,
        );
        pos.expand([batch, 2 * f, h, w])
    }

    /// The BEV encoding (see the [module docs](self)).
    ///
    /// # Shapes
    /// - `intrinsics`: `[B, 4]`, `camera_height`: `[B]`
    /// - returns `[B, bev_channels, H, W]`
    fn bev(
        &self,
        [h, w]: [usize; 2],
        [img_h, img_w]: [usize; 2],
        intrinsics: Tensor<2>,
        camera_height: Tensor<1>,
    ) -> Tensor<4> {
        let f = self.bev_channels / 2;
        let [b, _] = intrinsics.dims();
        let device = intrinsics.device();
        let camera_height = match self.fixed_camera_height {
            Some(v) => Tensor::<1>::full([b], v, &device),
            None => camera_height,
        };
        let (sx, sy) = (w as f64 / img_w as f64, h as f64 / img_h as f64);
        let col = |i: usize| intrinsics.clone().narrow(1, i, 1).reshape([b, 1, 1]);
        let (fx, fy, cx, cy) = (col(0) * sx, col(1) * sy, col(2) * sx, col(3) * sy);
        let (t_z, t_x) = if self.cumulative {
            self.cumulative_bev([h, w], fx, cx, cy, camera_height)
        } else {
            self.ground_bev([h, w], fx, fy, cx, cy, camera_height)
        };
        Tensor::cat(
            vec![
                sine_encode(t_z * (2.0 * PI), f, self.temperature),
                sine_encode(t_x * (2.0 * PI), f, self.temperature),
            ],
            1,
        )
    }

    /// The normalised ground position of each feature cell (see the [module docs](self)).
    ///
    /// # Shapes
    /// - `fx`, `fy`, `cx`, `cy`: `[B, 1, 1]` at the feature map's scale; `camera_height`: `[B]`
    /// - returns the depth and the lateral coordinate, `[B, H, W]` each
    fn ground_bev(
        &self,
        [h, w]: [usize; 2],
        fx: Tensor<3>,
        fy: Tensor<3>,
        cx: Tensor<3>,
        cy: Tensor<3>,
        camera_height: Tensor<1>,
    ) -> (Tensor<3>, Tensor<3>) {
        let [b, _, _] = fx.dims();
        let (rows, cols) = cell_indices([h, w], &fx.device());
        let down = (rows - cy) / fy; // [B, H, 1]
        let across = (cols - cx) / fx; // [B, 1, W]
        let below = down.clone().greater_elem(0.0);
        let safe = down.mask_fill(below.clone().bool_not(), 1.0);
        let z = (camera_height.reshape([b, 1, 1]) / safe).clamp_max(self.z_limit); // [B, H, 1]
        let x = (across * z.clone()).clamp(-self.x_limit, self.x_limit); // [B, H, W]
        let t_z = if self.log {
            z.log1p() / (1.0 + self.z_limit).ln()
        } else {
            z / self.z_limit
        };
        let t_x = (x + self.x_limit) / (2.0 * self.x_limit);
        let above = below.bool_not().expand([b, h, w]);
        let t_z = t_z
            .expand([b, h, w])
            .mask_fill(above.clone(), ABOVE_HORIZON);
        (t_z, t_x.mask_fill(above, ABOVE_HORIZON))
    }

    /// The reference code's cumulative BEV coordinates (see the [module docs](self)).
    ///
    /// # Shapes
    /// - `fx`, `cx`, `cy`: `[B, 1, 1]` at the feature map's scale; `camera_height`: `[B]`
    /// - returns the depth and the lateral coordinate, `[B, H, W]` each
    fn cumulative_bev(
        &self,
        [h, w]: [usize; 2],
        fx: Tensor<3>,
        cx: Tensor<3>,
        cy: Tensor<3>,
        camera_height: Tensor<1>,
    ) -> (Tensor<3>, Tensor<3>) {
        let [b, _, _] = fx.dims();
        let device = fx.device();
        let (rows, cols) = cell_indices([h, w], &device);
        let z = camera_height.reshape([b, 1, 1]) * fx.clone() / (rows - cy + 0.1); // [B, H, 1]
        let x = (z.clone() * cols - cx * z.clone()) / fx; // [B, H, W]
        let removed = z
            .clone()
            .lower_elem(0.0)
            .bool_or(z.clone().greater_elem(self.z_limit))
            .expand([b, h, w]);
        let a = (z.clamp(-self.z_limit, self.z_limit) / self.z_limit + 2.0)
            .expand([b, h, w])
            .mask_fill(removed.clone(), 1.0)
            .log();
        let c = (x.clamp(-self.x_limit, self.x_limit) / self.x_limit + 2.0)
            .mask_fill(removed.clone(), 1.0)
            .log();
        let eps = 1e-6;
        let down = a.flip([1]).cumsum(1).flip([1]);
        let down = down.clone() / (down.narrow(1, 0, 1) + eps);
        let across = c.cumsum(2);
        let across = across.clone() / (across.narrow(2, w - 1, 1) + eps);
        (
            down.mask_fill(removed.clone(), 1.0),
            across.mask_fill(removed, 1.0),
        )
    }
}

/// The row indices `[1, H, 1]` and column indices `[1, 1, W]` of a feature map, as floats.
fn cell_indices([h, w]: [usize; 2], device: &Device) -> (Tensor<3>, Tensor<3>) {
    let rows = Tensor::<1, Int>::arange(0..h as i64, device)
        .float()
        .reshape([1, h, 1]);
    let cols = Tensor::<1, Int>::arange(0..w as i64, device)
        .float()
        .reshape([1, 1, w]);
    (rows, cols)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_encoding_matches_detr() {
        let dev = Device::flex();
        let pe = PositionEncodingConfig::new()
            .with_kind(PositionEncodingKind::Image)
            .init(16);
        let intr = Tensor::<2>::from_floats([[100.0, 100.0, 50.0, 30.0]], &dev);
        let out = pe.forward([3, 5], [48, 80], intr, Tensor::from_floats([1.5], &dev));
        assert_eq!(out.dims(), [1, 16, 3, 5]);
        let v = out
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .expect("f32 data");
        let at = |c: usize, r: usize, x: usize| v[(c * 3 + r) * 5 + x] as f64;
        for c in 0..8 {
            let tr = 2.0 / (3.0 + 1e-6) * 2.0 * PI;
            let tc = 4.0 / (5.0 + 1e-6) * 2.0 * PI;
            assert!((at(c, 1, 3) - sine_channel(tr, c, 8, 1e4)).abs() < 1e-5);
            assert!((at(8 + c, 1, 3) - sine_channel(tc, c, 8, 1e4)).abs() < 1e-5);
        }
    }
}
