//! The MobileNetV2 inverted residual block.

use burn::nn::conv::Conv2d;
use burn::nn::{BatchNorm, BatchNormConfig};
use burn::prelude::*;

use super::conv_bn::{Activation, ConvBnAct, ConvBnActConfig, conv, fold_into, normalize};

/// Configuration of an [`InvertedResidual`]: 1x1 expansion by `expand_ratio` (absent when
/// it is 1), 3x3 depthwise convolution, linear 1x1 projection.
#[derive(Config, Debug)]
pub struct InvertedResidualConfig {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Stride of the depthwise convolution (1 or 2).
    pub stride: usize,
    /// Expansion ratio `t` (hidden channels = `round(in_channels * t)`).
    pub expand_ratio: usize,
    /// Dilation of the depthwise convolution.
    #[config(default = 1)]
    pub dilation: usize,
}

/// `x + project(dw(expand(x)))` when stride is 1 and the channel count is kept, else
/// without the residual.
///
/// Parameter paths: `expand.{conv, bn}`, `dw.{conv, bn}`, `project`, `bn` (torchvision:
/// `conv.0.{0, 1}`, `conv.1.{0, 1}`, `conv.2`, `conv.3`, or `conv.0.{0, 1}`, `conv.1`,
/// `conv.2` when there is no expansion).
#[derive(Module, Debug)]
pub struct InvertedResidual {
    /// 1x1 expansion + BN + ReLU6 (absent for `expand_ratio == 1`).
    pub expand: Option<ConvBnAct>,
    /// 3x3 depthwise convolution + BN + ReLU6.
    pub dw: ConvBnAct,
    /// Linear 1x1 projection (no bias).
    pub project: Conv2d,
    /// Batch norm after the projection.
    pub bn: BatchNorm,
    /// Whether the input is added to the output.
    pub use_residual: bool,
    /// Whether `bn` is folded into `project` ([`InvertedResidual::fold_batch_norm`]).
    #[module(skip)]
    pub folded: bool,
}

impl InvertedResidualConfig {
    /// Builds the block on `device`.
    pub fn init(&self, device: &Device) -> InvertedResidual {
        let hidden = self.in_channels * self.expand_ratio;
        InvertedResidual {
            expand: (self.expand_ratio != 1).then(|| {
                ConvBnActConfig::new(self.in_channels, hidden, 1)
                    .with_activation(Activation::Relu6)
                    .init(device)
            }),
            dw: ConvBnActConfig::new(hidden, hidden, 3)
                .with_stride(self.stride)
                .with_dilation(self.dilation)
                .with_groups(hidden)
                .with_activation(Activation::Relu6)
                .init(device),
            project: conv([hidden, self.out_channels], 1, 1, 1, device),
            bn: BatchNormConfig::new(self.out_channels).init(device),
            use_residual: self.stride == 1 && self.in_channels == self.out_channels,
            folded: false,
        }
    }
}

impl InvertedResidual {
    /// # Shapes
    /// - `x`: `[B, in_channels, H, W]`
    /// - returns `[B, out_channels, ceil(H / stride), ceil(W / stride)]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let h = match &self.expand {
            Some(e) => e.forward(x.clone()),
            None => x.clone(),
        };
        let y = normalize(
            &self.bn,
            self.folded,
            self.project.forward(self.dw.forward(h)),
        );
        if self.use_residual { x + y } else { y }
    }

    /// The block with every batch norm folded into its convolution (inference only; see
    /// [`super::conv_bn::fold_into`]).
    pub fn fold_batch_norm(self) -> Self {
        if self.folded {
            return self;
        }
        InvertedResidual {
            expand: self.expand.map(ConvBnAct::fold_batch_norm),
            dw: self.dw.fold_batch_norm(),
            project: fold_into(self.project, &self.bn),
            bn: self.bn,
            use_residual: self.use_residual,
            folded: true,
        }
    }
}
