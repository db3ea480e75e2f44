//! The ResNet-50 residual block.

use burn::nn::conv::Conv2d;
use burn::nn::{BatchNorm, BatchNormConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;

use super::conv_bn::{conv, fold_into, normalize};
use super::downsample::{Downsample, DownsampleConfig};

/// Configuration of a [`Bottleneck`] (1x1 reduce, 3x3, 1x1 expand by 4; the stride sits on
/// the 3x3 convolution, torchvision's "ResNet v1.5").
#[derive(Config, Debug)]
pub struct BottleneckConfig {
    /// Input channels.
    pub in_channels: usize,
    /// Width of the 3x3 convolution; the block outputs `4 * planes` channels.
    pub planes: usize,
    /// Stride of the 3x3 convolution.
    #[config(default = 1)]
    pub stride: usize,
    /// Dilation of the 3x3 convolution.
    #[config(default = 1)]
    pub dilation: usize,
}

/// `relu(bn3(conv3(relu(bn2(conv2(relu(bn1(conv1(x)))))))) + shortcut(x))`.
///
/// Parameter paths as torchvision's `Bottleneck`: `conv1..3`, `bn1..3`, and
/// `downsample.{conv, bn}` (torchvision: `downsample.{0, 1}`).
#[derive(Module, Debug)]
pub struct Bottleneck {
    /// 1x1 reduction.
    pub conv1: Conv2d,
    /// Batch norm after `conv1`.
    pub bn1: BatchNorm,
    /// 3x3 convolution (carries stride and dilation).
    pub conv2: Conv2d,
    /// Batch norm after `conv2`.
    pub bn2: BatchNorm,
    /// 1x1 expansion to `4 * planes`.
    pub conv3: Conv2d,
    /// Batch norm after `conv3`.
    pub bn3: BatchNorm,
    /// Projection shortcut when the shape changes.
    pub downsample: Option<Downsample>,
    /// Whether `bn1..3` are folded into `conv1..3` ([`Bottleneck::fold_batch_norm`]).
    #[module(skip)]
    pub folded: bool,
}

impl BottleneckConfig {
    /// The number of output channels per plane.
    pub const EXPANSION: usize = 4;

    /// Builds the block on `device`.
    pub fn init(&self, device: &Device) -> Bottleneck {
        let out = self.planes * Self::EXPANSION;
        let needs_projection = self.stride != 1 || self.in_channels != out;
        Bottleneck {
            conv1: conv([self.in_channels, self.planes], 1, 1, 1, device),
            bn1: BatchNormConfig::new(self.planes).init(device),
            conv2: conv(
                [self.planes, self.planes],
                3,
                self.stride,
                self.dilation,
                device,
            ),
            bn2: BatchNormConfig::new(self.planes).init(device),
            conv3: conv([self.planes, out], 1, 1, 1, device),
            bn3: BatchNormConfig::new(out).init(device),
            downsample: needs_projection
                .then(|| DownsampleConfig::new(self.in_channels, out, self.stride).init(device)),
            folded: false,
        }
    }
}

impl Bottleneck {
    /// # Shapes
    /// - `x`: `[B, in_channels, H, W]`
    /// - returns `[B, 4 * planes, ceil(H / stride), ceil(W / stride)]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let identity = match &self.downsample {
            Some(d) => d.forward(x.clone()),
            None => x.clone(),
        };
        let f = self.folded;
        let y = relu(normalize(&self.bn1, f, self.conv1.forward(x)));
        let y = relu(normalize(&self.bn2, f, self.conv2.forward(y)));
        let y = normalize(&self.bn3, f, self.conv3.forward(y));
        relu(y + identity)
    }

    /// The block with every batch norm folded into its convolution (inference only).
    pub fn fold_batch_norm(self) -> Self {
        if self.folded {
            return self;
        }
        Bottleneck {
            conv1: fold_into(self.conv1, &self.bn1),
            bn1: self.bn1,
            conv2: fold_into(self.conv2, &self.bn2),
            bn2: self.bn2,
            conv3: fold_into(self.conv3, &self.bn3),
            bn3: self.bn3,
            downsample: self.downsample.map(Downsample::fold_batch_norm),
            folded: true,
        }
    }
}
