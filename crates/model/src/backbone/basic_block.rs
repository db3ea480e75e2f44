//! The ResNet-18/34 residual block.

use burn::nn::conv::Conv2d;
use burn::nn::{BatchNorm, BatchNormConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;

use super::conv_bn::{conv, fold_into, normalize};
use super::downsample::{Downsample, DownsampleConfig};

/// Configuration of a [`BasicBlock`] (two 3x3 convolutions, expansion 1).
#[derive(Config, Debug)]
pub struct BasicBlockConfig {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels (`planes`; the expansion is 1).
    pub planes: usize,
    /// Stride of the first convolution.
    #[config(default = 1)]
    pub stride: usize,
    /// Dilation of both 3x3 convolutions (torchvision refuses dilation in a basic block;
    /// DeepLab-style output strides need it, so we allow it).
    #[config(default = 1)]
    pub dilation: usize,
}

/// `relu(bn2(conv2(relu(bn1(conv1(x))))) + shortcut(x))`.
///
/// Parameter paths as torchvision's `BasicBlock`: `conv1`, `bn1`, `conv2`, `bn2`, and
/// `downsample.{conv, bn}` (torchvision: `downsample.{0, 1}`).
#[derive(Module, Debug)]
pub struct BasicBlock {
    /// First 3x3 convolution (carries the stride).
    pub conv1: Conv2d,
    /// Batch norm after `conv1`.
    pub bn1: BatchNorm,
    /// Second 3x3 convolution.
    pub conv2: Conv2d,
    /// Batch norm after `conv2`.
    pub bn2: BatchNorm,
    /// Projection shortcut when the shape changes.
    pub downsample: Option<Downsample>,
    /// Whether `bn1` / `bn2` are folded into `conv1` / `conv2`
    /// ([`BasicBlock::fold_batch_norm`]).
    #[module(skip)]
    pub folded: bool,
}

impl BasicBlockConfig {
    /// The number of output channels per plane.
    pub const EXPANSION: usize = 1;

    /// Builds the block on `device`.
    pub fn init(&self, device: &Device) -> BasicBlock {
        let out = self.planes * Self::EXPANSION;
        let needs_projection = self.stride != 1 || self.in_channels != out;
        BasicBlock {
            conv1: conv(
                [self.in_channels, self.planes],
                3,
                self.stride,
                self.dilation,
                device,
            ),
            bn1: BatchNormConfig::new(self.planes).init(device),
            conv2: conv([self.planes, self.planes], 3, 1, self.dilation, device),
            bn2: BatchNormConfig::new(self.planes).init(device),
            downsample: needs_projection
                .then(|| DownsampleConfig::new(self.in_channels, out, self.stride).init(device)),
            folded: false,
        }
    }
}

impl BasicBlock {
    /// # Shapes
    /// - `x`: `[B, in_channels, H, W]`
    /// - returns `[B, planes, ceil(H / stride), ceil(W / stride)]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let identity = match &self.downsample {
            Some(d) => d.forward(x.clone()),
            None => x.clone(),
        };
        let y = relu(normalize(&self.bn1, self.folded, self.conv1.forward(x)));
        let y = normalize(&self.bn2, self.folded, self.conv2.forward(y));
        relu(y + identity)
    }

    /// The block with every batch norm folded into its convolution (inference only).
    pub fn fold_batch_norm(self) -> Self {
        if self.folded {
            return self;
        }
        BasicBlock {
            conv1: fold_into(self.conv1, &self.bn1),
            bn1: self.bn1,
            conv2: fold_into(self.conv2, &self.bn2),
            bn2: self.bn2,
            downsample: self.downsample.map(Downsample::fold_batch_norm),
            folded: true,
        }
    }
}
