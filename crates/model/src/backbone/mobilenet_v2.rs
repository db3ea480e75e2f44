//! MobileNetV2 as a dilated feature extractor (output stride 16 or 8).

use burn::prelude::*;

use super::BackboneFeatures;
use super::conv_bn::{Activation, ConvBnAct, ConvBnActConfig};
use super::inverted_residual::{InvertedResidual, InvertedResidualConfig};

/// The inverted residual settings of MobileNetV2 (`t`, `c`, `n`, `s`): expansion, output
/// channels, repeats, stride of the first repeat.
const SETTINGS: [[usize; 4]; 7] = [
    [1, 16, 1, 1],
    [6, 24, 2, 2],
    [6, 32, 3, 2],
    [6, 64, 4, 2],
    [6, 96, 3, 1],
    [6, 160, 3, 2],
    [6, 320, 1, 1],
];

/// The layers of [`MobileNetV2::features`]: the stem and one per inverted residual block.
pub const NUM_FEATURES: usize = 1 + {
    let mut n = 0;
    let mut i = 0;
    while i < SETTINGS.len() {
        n += SETTINGS[i][2];
        i += 1;
    }
    n
};

/// Index in `features` of the block whose output is the stride-4 low-level feature map.
const LOW_LEVEL_INDEX: usize = 3;

/// torchvision's `_make_divisible(v, 8)`: the nearest multiple of 8, never more than 10%
/// below `v`.
fn make_divisible(v: f64) -> usize {
    let divisor = 8.0;
    let mut new_v = ((v + divisor / 2.0) / divisor).floor() * divisor;
    new_v = new_v.max(divisor);
    if new_v < 0.9 * v {
        new_v += divisor;
    }
    new_v as usize
}

/// Configuration of a [`MobileNetV2`] feature extractor.
///
/// At the requested output stride the remaining strides become dilations, as in DeepLab's
/// MobileNetV2: the block that would exceed it keeps the previous rate with stride 1, the
/// following blocks use the rate multiplied by the skipped stride.
#[derive(Config, Debug)]
pub struct MobileNetV2Config {
    /// Width multiplier (1.0 is the standard network and the torchvision checkpoint).
    #[config(default = 1.0)]
    pub width_mult: f64,
    /// Output stride of [`BackboneFeatures::out`]: 16 or 8.
    #[config(default = 16)]
    pub output_stride: usize,
}

impl MobileNetV2Config {
    /// Channels of [`BackboneFeatures::out`] (320 at width 1.0: the last inverted residual;
    /// torchvision's final 1x1 convolution to 1280, `features.18`, is left out).
    pub fn out_channels(&self) -> usize {
        make_divisible(320.0 * self.width_mult)
    }

    /// Channels of [`BackboneFeatures::low_level`] (24 at width 1.0, stride 4).
    pub fn low_level_channels(&self) -> usize {
        make_divisible(24.0 * self.width_mult)
    }

    /// Builds the network on `device`.
    ///
    /// # Panics
    /// If `output_stride` is not 8 or 16 or `width_mult` is not positive (see
    /// [`crate::StsuConfig::validate`]).
    pub fn init(&self, device: &Device) -> MobileNetV2 {
        assert!(
            matches!(self.output_stride, 8 | 16),
            "MobileNetV2 output stride must be 8 or 16, got {}",
            self.output_stride
        );
        assert!(self.width_mult > 0.0, "MobileNetV2 width must be positive");
        let stem = make_divisible(32.0 * self.width_mult);
        let mut features = vec![MobileNetLayer::Conv(
            ConvBnActConfig::new(3, stem, 3)
                .with_stride(2)
                .with_activation(Activation::Relu6)
                .init(device),
        )];
        let (mut current_stride, mut rate, mut in_channels) = (2, 1, stem);
        for [t, c, n, s] in SETTINGS {
            let out = make_divisible(c as f64 * self.width_mult);
            for i in 0..n {
                let stride = if i == 0 { s } else { 1 };
                let (block_stride, block_rate) = if current_stride == self.output_stride {
                    let r = rate;
                    rate *= stride;
                    (1, r)
                } else {
                    current_stride *= stride;
                    (stride, 1)
                };
                features.push(MobileNetLayer::InvertedResidual(
                    InvertedResidualConfig::new(in_channels, out, block_stride, t)
                        .with_dilation(block_rate)
                        .init(device),
                ));
                in_channels = out;
            }
        }
        MobileNetV2 { features }
    }
}

/// One entry of [`MobileNetV2::features`].
///
/// The enum variant is a segment of burn's parameter paths that burn-store's PyTorch reader
/// skips by default, so `features.N` lines up with torchvision's indices.
// A few instances per network, built once: boxing the variants would buy nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum MobileNetLayer {
    /// The stem, 3x3 stride-2 convolution + BN + ReLU6 (`features.0`).
    Conv(ConvBnAct),
    /// An inverted residual block (`features.1..=17`).
    InvertedResidual(InvertedResidual),
}

impl MobileNetLayer {
    /// # Shapes
    /// - `x`: `[B, C_in, H, W]` -> `[B, C_out, H / stride, W / stride]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        match self {
            MobileNetLayer::Conv(c) => c.forward(x),
            MobileNetLayer::InvertedResidual(b) => b.forward(x),
        }
    }

    /// The layer with its batch norms folded into its convolutions (inference only).
    pub fn fold_batch_norm(self) -> Self {
        match self {
            MobileNetLayer::Conv(c) => MobileNetLayer::Conv(c.fold_batch_norm()),
            MobileNetLayer::InvertedResidual(b) => {
                MobileNetLayer::InvertedResidual(b.fold_batch_norm())
            }
        }
    }
}

/// torchvision's MobileNetV2 `features.0..=17` (without `features.18` and the classifier).
///
/// Parameter paths: `features.0.{conv, bn}` (torchvision `features.0.{0, 1}`) and, for
/// `N >= 1`, `features.N.{expand.{conv, bn}, dw.{conv, bn}, project, bn}` (torchvision
/// `features.N.conv.{0.0, 0.1, 1.0, 1.1, 2, 3}`; `features.1` has no expansion and maps
/// `conv.{0.0, 0.1, 1, 2}` onto `dw.conv, dw.bn, project, bn`).
#[derive(Module, Debug)]
pub struct MobileNetV2 {
    /// The stem and the 17 inverted residual blocks.
    pub features: Vec<MobileNetLayer>,
}

impl MobileNetV2 {
    /// # Shapes
    /// - `x`: `[B, 3, H, W]` (normalised RGB)
    /// - returns `low_level: [B, 24 w, H / 4, W / 4]` (after `features.3`) and
    ///   `out: [B, 320 w, H / os, W / os]` (sizes rounded up at every stride)
    pub fn forward(&self, x: Tensor<4>) -> BackboneFeatures {
        let mut x = x;
        let mut low_level = None;
        for (i, layer) in self.features.iter().enumerate() {
            x = layer.forward(x);
            if i == LOW_LEVEL_INDEX {
                low_level = Some(x.clone());
            }
        }
        let low_level = low_level.unwrap_or_else(|| x.clone());
        BackboneFeatures { low_level, out: x }
    }

    /// The network with every batch norm folded into its convolution, for inference (see
    /// [`super::conv_bn::fold_into`]).
    pub fn fold_batch_norm(self) -> Self {
        MobileNetV2 {
            features: self
                .features
                .into_iter()
                .map(MobileNetLayer::fold_batch_norm)
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::num_trainable_params;

    #[test]
    fn make_divisible_matches_torchvision() {
        assert_eq!(make_divisible(32.0), 32);
        assert_eq!(make_divisible(320.0 * 0.5), 160);
        assert_eq!(make_divisible(16.0 * 0.25), 8);
        assert_eq!(make_divisible(24.0 * 0.35), 8);
        assert_eq!(make_divisible(96.0 * 0.75), 72);
    }

    #[test]
    fn output_strides() {
        let dev = Device::flex();
        dev.seed(5);
        let x = Tensor::<4>::random(
            [2, 3, 64, 96],
            burn::tensor::Distribution::Normal(0.0, 1.0),
            &dev,
        );
        for os in [16, 8] {
            let cfg = MobileNetV2Config::new()
                .with_width_mult(0.25)
                .with_output_stride(os);
            let f = cfg.init(&dev).forward(x.clone());
            assert_eq!(f.low_level.dims(), [2, cfg.low_level_channels(), 16, 24]);
            assert_eq!(f.out.dims(), [2, cfg.out_channels(), 64 / os, 96 / os]);
        }
    }

    #[test]
    fn torchvision_layout() {
        // torchvision's mobilenet_v2 has 3_504_872 parameters; features.18 (320 -> 1280
        // conv + BN) has 409_600 + 2_560 and the classifier 1_281_000.
        let dev = Device::flex();
        let net = MobileNetV2Config::new().init(&dev);
        assert_eq!(net.features.len(), 18);
        assert_eq!(
            num_trainable_params(&net),
            3_504_872 - 409_600 - 2_560 - 1_281_000
        );
    }
}
