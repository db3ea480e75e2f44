//! Image backbones: ResNet-18/34/50, MobileNetV2 and Xception-65, dilated to output stride
//! 16 or 8.
//!
//! Every backbone returns [`BackboneFeatures`]: the stride-4 low-level map (what a
//! DeepLab v3+ decoder or the refinement net takes as a skip connection) and the deep map
//! at the output stride, which the ASPP head ([`crate::head`]) turns into the transformer's
//! input.
//!
//! # Parameter names
//!
//! Paths follow torchvision's state-dict keys so that a torchvision checkpoint loads with
//! burn-store's `PytorchStore` and a few key remappings; what burn's naming forces to differ:
//!
//! | torchvision key | burn path |
//! |---|---|
//! | `bn1.weight`, `bn1.bias` (any batch norm) | `bn1.gamma`, `bn1.beta` (the PyTorch adapter maps them) |
//! | `layerN.i.downsample.0.` / `.1.` | `layerN.i.downsample.conv.` / `.bn.` |
//! | `features.0.0.` / `features.0.1.` | `features.0.conv.` / `features.0.bn.` |
//! | `features.1.conv.{0.0, 0.1, 1, 2}.` | `features.1.{dw.conv, dw.bn, project, bn}.` |
//! | `features.N.conv.{0.0, 0.1, 1.0, 1.1, 2, 3}.`, N = 2..=17 | `features.N.{expand.conv, expand.bn, dw.conv, dw.bn, project, bn}.` |
//! | `fc.*`, `features.18.*`, `classifier.*`, `*.num_batches_tracked` | not in the model (unused keys) |
//!
//! Enum modules ([`ResBlock`], [`MobileNetLayer`], [`Backbone`]) add their variant name to
//! burn's own paths; the PyTorch reader skips these segments by default.

mod basic_block;
mod bottleneck;
mod conv_bn;
mod downsample;
mod inverted_residual;
mod mobilenet_v2;
mod resnet;
mod xception;

pub use basic_block::{BasicBlock, BasicBlockConfig};
pub use bottleneck::{Bottleneck, BottleneckConfig};
pub use conv_bn::{Activation, ConvBnAct, ConvBnActConfig, fold_into};
pub use downsample::{Downsample, DownsampleConfig};
pub use inverted_residual::{InvertedResidual, InvertedResidualConfig};
pub use mobilenet_v2::{MobileNetLayer, MobileNetV2, MobileNetV2Config};
pub use resnet::{BlockKind, ResBlock, ResNet, ResNetConfig};
pub use xception::{
    NUM_BLOCKS as XCEPTION65_BLOCKS, SeparableConv, Shortcut, Xception65, Xception65Config,
    XceptionBlock,
};

use burn::prelude::*;

/// What a backbone returns.
#[derive(Clone, Debug)]
pub struct BackboneFeatures {
    /// The stride-4 map: `[B, low_level_channels, H / 4, W / 4]`.
    pub low_level: Tensor<4>,
    /// The deep map at the output stride: `[B, out_channels, H / os, W / os]`.
    pub out: Tensor<4>,
}

/// Which backbone, with its settings.
#[derive(Config, Debug)]
pub enum BackboneConfig {
    /// A ResNet ([`ResNetConfig::resnet18`], `resnet34`, `resnet50`, or a custom one).
    ResNet(ResNetConfig),
    /// MobileNetV2 (inverted residuals; width 1.0 is torchvision's).
    MobileNetV2(MobileNetV2Config),
    /// Xception-65 (the paper's and the reference code's backbone; its parameter names
    /// are in [`Xception65`]'s module docs).
    Xception65(Xception65Config),
}

impl BackboneConfig {
    /// Channels of [`BackboneFeatures::out`].
    pub fn out_channels(&self) -> usize {
        match self {
            BackboneConfig::ResNet(c) => c.out_channels(),
            BackboneConfig::MobileNetV2(c) => c.out_channels(),
            BackboneConfig::Xception65(c) => c.out_channels(),
        }
    }

    /// How many leading layers [`Backbone::freeze_leading`] can freeze: MobileNetV2's 18
    /// `features` (the stem and 17 blocks), ResNet's 5 stages (the stem and `layer1..4`),
    /// Xception-65's 23 (the two stem convolutions and 21 blocks).
    pub fn num_layers(&self) -> usize {
        match self {
            BackboneConfig::ResNet(_) => resnet::NUM_STAGES,
            BackboneConfig::MobileNetV2(_) => mobilenet_v2::NUM_FEATURES,
            BackboneConfig::Xception65(_) => xception::NUM_LAYERS,
        }
    }

    /// Channels of [`BackboneFeatures::low_level`].
    pub fn low_level_channels(&self) -> usize {
        match self {
            BackboneConfig::ResNet(c) => c.low_level_channels(),
            BackboneConfig::MobileNetV2(c) => c.low_level_channels(),
            BackboneConfig::Xception65(c) => c.low_level_channels(),
        }
    }

    /// The output stride of [`BackboneFeatures::out`] (8 or 16).
    pub fn output_stride(&self) -> usize {
        match self {
            BackboneConfig::ResNet(c) => c.output_stride,
            BackboneConfig::MobileNetV2(c) => c.output_stride,
            BackboneConfig::Xception65(c) => c.output_stride,
        }
    }

    /// Builds the backbone on `device`.
    ///
    /// # Panics
    /// On an invalid setting (see [`crate::StsuConfig::validate`]).
    pub fn init(&self, device: &Device) -> Backbone {
        match self {
            BackboneConfig::ResNet(c) => Backbone::ResNet(c.init(device)),
            BackboneConfig::MobileNetV2(c) => Backbone::MobileNetV2(c.init(device)),
            BackboneConfig::Xception65(c) => Backbone::Xception65(c.init(device)),
        }
    }
}

/// A backbone of either family.
// A few instances per network, built once: boxing the variants would buy nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum Backbone {
    /// ResNet-18/34/50.
    ResNet(ResNet),
    /// MobileNetV2.
    MobileNetV2(MobileNetV2),
    /// Xception-65.
    Xception65(Xception65),
}

impl Backbone {
    /// # Shapes
    /// - `x`: `[B, 3, H, W]` (normalised RGB)
    /// - returns the stride-4 and the output-stride maps (see [`BackboneFeatures`])
    pub fn forward(&self, x: Tensor<4>) -> BackboneFeatures {
        match self {
            Backbone::ResNet(n) => n.forward(x),
            Backbone::MobileNetV2(n) => n.forward(x),
            Backbone::Xception65(n) => n.forward(x),
        }
    }

    /// The backbone with its first `n` layers (see [`BackboneConfig::num_layers`]; more are
    /// all of them) frozen for fine-tuning: their parameters take no gradient, so training neither
    /// updates them nor records their backward pass, and their batch norms use their
    /// running statistics (burn's [`Module::freeze`]). The rest is unchanged.
    pub fn freeze_leading(self, n: usize) -> Self {
        match self {
            Backbone::ResNet(net) => Backbone::ResNet(net.freeze_leading(n)),
            Backbone::MobileNetV2(mut net) => {
                net.features = net
                    .features
                    .into_iter()
                    .enumerate()
                    .map(|(i, l)| if i < n { l.freeze() } else { l })
                    .collect();
                Backbone::MobileNetV2(net)
            }
            Backbone::Xception65(net) => Backbone::Xception65(net.freeze_leading(n)),
        }
    }

    /// The backbone with every batch norm folded into its convolution, for inference
    /// ([`conv_bn::fold_into`]).
    pub fn fold_batch_norm(self) -> Self {
        match self {
            Backbone::ResNet(n) => Backbone::ResNet(n.fold_batch_norm()),
            Backbone::MobileNetV2(n) => Backbone::MobileNetV2(n.fold_batch_norm()),
            Backbone::Xception65(n) => Backbone::Xception65(n.fold_batch_norm()),
        }
    }
}
