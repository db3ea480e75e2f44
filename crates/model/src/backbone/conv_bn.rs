//! Convolution + batch norm + activation, the unit every backbone is made of.

use burn::module::Param;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation::{relu, relu6};

/// The activation after the batch norm of a [`ConvBnAct`].
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum Activation {
    /// `max(x, 0)` (ResNet, ASPP).
    Relu,
    /// `min(max(x, 0), 6)` (MobileNetV2).
    Relu6,
    /// No activation (the projection convolutions of MobileNetV2).
    Identity,
}

/// Configuration of a [`ConvBnAct`]: a bias-free `k x k` convolution with "same"-style
/// padding `dilation * (k - 1) / 2`, a batch norm and an activation.
#[derive(Config, Debug)]
pub struct ConvBnActConfig {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Square kernel size (odd).
    pub kernel_size: usize,
    /// Stride of the convolution.
    #[config(default = 1)]
    pub stride: usize,
    /// Dilation (atrous rate) of the convolution.
    #[config(default = 1)]
    pub dilation: usize,
    /// Convolution groups (`in_channels` for a depthwise convolution).
    #[config(default = 1)]
    pub groups: usize,
    /// The activation after the batch norm.
    #[config(default = "Activation::Relu")]
    pub activation: Activation,
}

/// A bias-free convolution, a batch norm and an activation.
///
/// Parameter paths: `conv.weight`, `bn.{gamma, beta, running_mean, running_var}`
/// (torchvision's `Conv2dNormActivation` calls them `0.weight` and `1.*`).
#[derive(Module, Debug)]
pub struct ConvBnAct {
    /// The convolution (no bias).
    pub conv: Conv2d,
    /// The batch norm.
    pub bn: BatchNorm,
    /// The activation after the batch norm (a constant, not a parameter).
    #[module(skip)]
    pub activation: Activation,
    /// Whether the batch norm is folded into `conv` ([`ConvBnAct::fold_batch_norm`]).
    #[module(skip)]
    pub folded: bool,
}

impl ConvBnActConfig {
    /// Builds the block on `device`.
    pub fn init(&self, device: &Device) -> ConvBnAct {
        let pad = self.dilation * (self.kernel_size - 1) / 2;
        ConvBnAct {
            conv: Conv2dConfig::new(
                [self.in_channels, self.out_channels],
                [self.kernel_size, self.kernel_size],
            )
            .with_stride([self.stride, self.stride])
            .with_dilation([self.dilation, self.dilation])
            .with_groups(self.groups)
            .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
            .with_bias(false)
            .init(device),
            bn: BatchNormConfig::new(self.out_channels).init(device),
            activation: self.activation,
            folded: false,
        }
    }
}

impl ConvBnAct {
    /// # Shapes
    /// - `x`: `[B, in_channels, H, W]`
    /// - returns `[B, out_channels, ceil(H / stride), ceil(W / stride)]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let y = normalize(&self.bn, self.folded, self.conv.forward(x));
        match self.activation {
            Activation::Relu => relu(y),
            Activation::Relu6 => relu6_trainable(y),
            Activation::Identity => y,
        }
    }
}

/// ReLU6. On a tensor the autodiff graph tracks, burn 0.22 records `clamp` as two
/// comparisons and two mask fills, forward and backward (about a tenth of a MobileNetV2
/// training step on `flex`); `relu(x) - relu(x - 6)` is the same function with burn's own
/// relu kernels (exact for |x| < 2^24: `x - 6` and `x - (x - 6)` are exact there) and the
/// same gradient (1 on (0, 6), 0 outside). Untracked tensors (inference) keep the one-pass
/// `clamp`.
fn relu6_trainable(x: Tensor<4>) -> Tensor<4> {
    if x.is_tracked() {
        relu(x.clone()) - relu(x - 6.0)
    } else {
        relu6(x)
    }
}

impl ConvBnAct {
    /// The block with its batch norm folded into the convolution, for inference (see
    /// [`fold_into`]); the batch norm is kept, unused.
    pub fn fold_batch_norm(self) -> Self {
        if self.folded {
            return self;
        }
        ConvBnAct {
            conv: fold_into(self.conv, &self.bn),
            bn: self.bn,
            activation: self.activation,
            folded: true,
        }
    }
}

/// `bn(y)`, or `y` when the batch norm is folded into the convolution that made `y`.
pub(crate) fn normalize(bn: &BatchNorm, folded: bool, y: Tensor<4>) -> Tensor<4> {
    if folded { y } else { bn.forward(y) }
}

/// `conv` with the inference-mode batch norm `bn` after it folded in: with
/// `s = gamma / sqrt(running_var + eps)` per output channel, `bn(conv(x))` is the
/// convolution with weights `s W` and bias `s b + beta - s running_mean` (`b` the
/// convolution's own bias, 0 when it has none). The same numbers up to rounding, one pass
/// over the feature map fewer. Only for inference: training would update the batch norm,
/// not the folded weights.
pub fn fold_into(conv: Conv2d, bn: &BatchNorm) -> Conv2d {
    let scale = bn.gamma.val() / (bn.running_var.value() + bn.epsilon).sqrt();
    let [cout] = scale.dims();
    let shift = bn.beta.val() - bn.running_mean.value() * scale.clone();
    let bias = match &conv.bias {
        Some(b) => b.val() * scale.clone() + shift,
        None => shift,
    };
    let weight = conv.weight.map(|w| w * scale.reshape([cout, 1, 1, 1]));
    Conv2d {
        weight,
        bias: Some(Param::from_tensor(bias)),
        ..conv
    }
}

/// A bias-free `k x k` convolution with padding `dilation * (k - 1) / 2`.
pub(crate) fn conv(
    [cin, cout]: [usize; 2],
    kernel: usize,
    stride: usize,
    dilation: usize,
    device: &Device,
) -> Conv2d {
    let pad = dilation * (kernel - 1) / 2;
    Conv2dConfig::new([cin, cout], [kernel, kernel])
        .with_stride([stride, stride])
        .with_dilation([dilation, dilation])
        .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
        .with_bias(false)
        .init(device)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trainable_relu6_is_relu6_with_its_gradient() {
        let ad = Device::flex().autodiff();
        let values = [
            -1e6f32, -3.0, -1e-7, 0.0, 1e-7, 0.5, 3.0, 5.999, 6.0, 6.001, 7.25, 12.5, 1e6,
        ];
        let x = Tensor::<1>::from_floats(values.as_slice(), &ad).reshape([1, 1, 1, values.len()]);
        let x = x.require_grad();
        let y = relu6_trainable(x.clone());
        assert!(y.is_tracked());
        let got = y
            .clone()
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .expect("f32 data");
        let want: Vec<f32> = values.iter().map(|v| v.clamp(0.0, 6.0)).collect();
        assert_eq!(got, want, "the same values, bit for bit");
        let grads = y.sum().backward();
        let g = x.grad(&grads).expect("a gradient");
        let g = g
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .expect("f32 data");
        for (v, d) in values.iter().zip(&g) {
            let expected = if *v > 0.0 && *v < 6.0 { 1.0 } else { 0.0 };
            if *v != 6.0 {
                assert_eq!(*d, expected, "d relu6 / dx at {v}");
            }
        }
        // Untracked (inference): the one-pass clamp.
        let plain = Tensor::<1>::from_floats(values.as_slice(), &Device::flex()).reshape([
            1,
            1,
            1,
            values.len(),
        ]);
        assert!(!plain.is_tracked());
        let p = relu6_trainable(plain)
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .expect("f32 data");
        assert_eq!(p, want);
    }

    #[test]
    fn shapes_and_activations() {
        let dev = Device::flex();
        dev.seed(1);
        let x = Tensor::<4>::random(
            [2, 4, 9, 10],
            burn::tensor::Distribution::Normal(0.0, 3.0),
            &dev,
        );
        let down = ConvBnActConfig::new(4, 6, 3).with_stride(2).init(&dev);
        assert_eq!(down.forward(x.clone()).dims(), [2, 6, 5, 5]);
        let atrous = ConvBnActConfig::new(4, 6, 3).with_dilation(4).init(&dev);
        assert_eq!(atrous.forward(x.clone()).dims(), [2, 6, 9, 10]);
        let r6 = ConvBnActConfig::new(4, 4, 3)
            .with_groups(4)
            .with_activation(Activation::Relu6)
            .init(&dev);
        let y = r6.forward(x.clone() * 100.0);
        let max = y.clone().max().into_scalar::<f32>();
        let min = y.min().into_scalar::<f32>();
        assert!(max <= 6.0 && min >= 0.0, "relu6 range: {min}..{max}");
        let id = ConvBnActConfig::new(4, 4, 1)
            .with_activation(Activation::Identity)
            .init(&dev);
        assert!(id.forward(x).min().into_scalar::<f32>() < 0.0);
    }
}
