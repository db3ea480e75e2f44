//! The sinusoidal encoding of scalar positions (DETR's `PositionEmbeddingSine` core).

use burn::prelude::*;

/// Encodes `t` (a position already scaled to radians, `[B, H, W]`) into `num_feats`
/// channels: channel `2k` is `sin(t / T^(2k / F))`, channel `2k + 1` is
/// `cos(t / T^(2k / F))`, with `F = num_feats` and `T = temperature` (DETR's interleaving).
///
/// # Shapes
/// - `t`: `[B, H, W]`
/// - returns `[B, num_feats, H, W]`
pub(crate) fn sine_encode(t: Tensor<3>, num_feats: usize, temperature: f64) -> Tensor<4> {
    let device = t.device();
    let inv: Vec<f32> = (0..num_feats)
        .map(|i| (1.0 / temperature.powf((2 * (i / 2)) as f64 / num_feats as f64)) as f32)
        .collect();
    let odd: Vec<bool> = (0..num_feats).map(|i| i % 2 == 1).collect();
    let inv = Tensor::<4>::from_data(TensorData::new(inv, [1, num_feats, 1, 1]), &device);
    let [b, h, w] = t.dims();
    let arg = t.unsqueeze_dim::<4>(1) * inv; // [B, F, H, W]
    let odd = Tensor::<4, Bool>::from_data(TensorData::new(odd, [1, num_feats, 1, 1]), &device)
        .expand([b, num_feats, h, w]);
    arg.clone().sin().mask_where(odd, arg.cos())
}

/// One channel of the sine encoding the positional encodings use, in `f64`: channel `2k`
/// is `sin(t / T^(2k / F))`, channel `2k + 1` is `cos(t / T^(2k / F))` (`F = num_feats`,
/// `T = temperature`). The tensors are computed the same way in `f32`.
pub fn sine_channel(t: f64, channel: usize, num_feats: usize, temperature: f64) -> f64 {
    let x = t / temperature.powf((2 * (channel / 2)) as f64 / num_feats as f64);
    if channel.is_multiple_of(2) {
        x.sin()
    } else {
        x.cos()
    }
}
