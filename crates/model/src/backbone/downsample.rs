//! The projection shortcut of a ResNet block.

use burn::nn::conv::Conv2d;
use burn::nn::{BatchNorm, BatchNormConfig};
use burn::prelude::*;

use super::conv_bn::{conv, fold_into, normalize};

/// Configuration of a [`Downsample`]: a strided 1x1 convolution and a batch norm.
#[derive(Config, Debug)]
pub struct DownsampleConfig {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Stride of the 1x1 convolution.
    pub stride: usize,
}

/// The shortcut `bn(conv1x1(x))` used when a block changes the shape.
///
/// Parameter paths `conv`, `bn` (torchvision's `downsample.0`, `downsample.1`).
#[derive(Module, Debug)]
pub struct Downsample {
    /// The strided 1x1 convolution (no bias).
    pub conv: Conv2d,
    /// The batch norm.
    pub bn: BatchNorm,
    /// Whether `bn` is folded into `conv` ([`Downsample::fold_batch_norm`]).
    #[module(skip)]
    pub folded: bool,
}

impl DownsampleConfig {
    /// Builds the shortcut on `device`.
    pub fn init(&self, device: &Device) -> Downsample {
        Downsample {
            conv: conv(
                [self.in_channels, self.out_channels],
                1,
                self.stride,
                1,
                device,
            ),
            bn: BatchNormConfig::new(self.out_channels).init(device),
            folded: false,
        }
    }
}

impl Downsample {
    /// # Shapes
    /// - `x`: `[B, in_channels, H, W]`
    /// - returns `[B, out_channels, ceil(H / stride), ceil(W / stride)]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        normalize(&self.bn, self.folded, self.conv.forward(x))
    }

    /// The shortcut with its batch norm folded into the convolution (inference only).
    pub fn fold_batch_norm(self) -> Self {
        if self.folded {
            return self;
        }
        Downsample {
            conv: fold_into(self.conv, &self.bn),
            bn: self.bn,
            folded: true,
        }
    }
}
