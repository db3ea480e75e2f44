//! Xception-65 (DeepLab v3+'s encoder, the paper's backbone) as a dilated feature extractor
//! (output stride 8 or 16), laid out as the STSU reference code's `Xception65`
//! (docs/model.md §4.2).
//!
//! - Entry flow: two 3x3 convolutions (32 and 64 channels, the first of stride 2), then
//!   blocks 1-3 (128, 256, 728 channels, stride 2 each; block 3 has stride 1 at output
//!   stride 8).
//! - Middle flow: blocks 4-19, 728 channels, identity shortcuts (dilation 2 at output
//!   stride 8).
//! - Exit flow: block 20 (728, 1024, 1024; dilation 1 or 2) and block 21 (1536, 1536, 2048;
//!   no shortcut, activations after the batch norms; dilation 2 or 4).
//!
//! A block is three separable convolutions (depthwise 3x3 + batch norm, pointwise 1x1 +
//! batch norm); in every block but the last each starts with a ReLU ("ReLU first"), in the
//! last each batch norm is followed by one. The shortcut is a strided 1x1 convolution with a
//! batch norm (entry flow, block 20), the input itself (middle flow) or absent (block 21).
//! The stride of a block is on its third separable convolution.
//!
//! The low-level (stride-4) map is the output of block 2's second separable convolution,
//! before the ReLU that starts the third (256 channels): what the reference code returns.
//!
//! # Parameter names
//! `conv1`, `conv2` (the stem: `conv` + `bn`), `blocks.{0..20}` for the reference code's
//! `block1..block21`, each with `shortcut` (`conv` + `bn`, when it has one) and
//! `sep.{0,1,2}` for `sep_conv1..3`, each `depthwise` and `pointwise` (`conv` + `bn`).

use burn::prelude::*;
use burn::tensor::activation::relu;

use super::BackboneFeatures;
use super::conv_bn::{Activation, ConvBnAct, ConvBnActConfig};

/// Blocks of Xception-65: 3 entry, 16 middle, 2 exit.
pub const NUM_BLOCKS: usize = 21;

/// Layers [`crate::backbone::Backbone::freeze_leading`] counts: the two stem convolutions
/// and the 21 blocks.
pub const NUM_LAYERS: usize = 2 + NUM_BLOCKS;

/// Index in `blocks` of the block whose second separable convolution is the low-level map.
const LOW_LEVEL_BLOCK: usize = 1;

/// What a block adds to its residual branch.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum Shortcut {
    /// A strided 1x1 convolution and a batch norm.
    Conv,
    /// The input itself.
    Identity,
    /// Nothing.
    None,
}

/// Configuration of an [`Xception65`].
#[derive(Config, Debug)]
pub struct Xception65Config {
    /// Output stride of [`BackboneFeatures::out`]: 8 (the reference code's) or 16.
    #[config(default = 8)]
    pub output_stride: usize,
    /// Every channel count is divided by this (1 is the real network; tests use narrower
    /// ones). Must divide 32.
    #[config(default = 1)]
    pub width_divisor: usize,
}

/// The settings of one block: channels `[in, sep1, sep2, sep3]`, stride, dilation,
/// shortcut, whether ReLUs come first.
struct BlockSpec {
    channels: [usize; 4],
    stride: usize,
    dilation: usize,
    shortcut: Shortcut,
    relu_first: bool,
}

impl Xception65Config {
    /// Channels of [`BackboneFeatures::out`] (2048 at full width).
    pub fn out_channels(&self) -> usize {
        2048 / self.width_divisor.max(1)
    }

    /// Channels of [`BackboneFeatures::low_level`] (256 at full width, stride 4).
    pub fn low_level_channels(&self) -> usize {
        256 / self.width_divisor.max(1)
    }

    /// The 21 blocks at this output stride.
    fn blocks(&self) -> Vec<BlockSpec> {
        let (entry3_stride, middle_dilation, exit) = if self.output_stride == 16 {
            (2, 1, [1, 2])
        } else {
            (1, 2, [2, 4])
        };
        let d = self.width_divisor.max(1);
        let c = |v: [usize; 4]| v.map(|x| x / d);
        let block = |channels, stride, dilation, shortcut, relu_first| BlockSpec {
            channels: c(channels),
            stride,
            dilation,
            shortcut,
            relu_first,
        };
        let mut specs = vec![
            block([64, 128, 128, 128], 2, 1, Shortcut::Conv, true),
            block([128, 256, 256, 256], 2, 1, Shortcut::Conv, true),
            block([256, 728, 728, 728], entry3_stride, 1, Shortcut::Conv, true),
        ];
        for _ in 0..16 {
            specs.push(block(
                [728; 4],
                1,
                middle_dilation,
                Shortcut::Identity,
                true,
            ));
        }
        specs.push(block(
            [728, 728, 1024, 1024],
            1,
            exit[0],
            Shortcut::Conv,
            true,
        ));
        specs.push(block(
            [1024, 1536, 1536, 2048],
            1,
            exit[1],
            Shortcut::None,
            false,
        ));
        specs
    }

    /// Builds the network on `device`.
    ///
    /// # Panics
    /// If `output_stride` is not 8 or 16 or `width_divisor` does not divide 32 (see
    /// [`crate::StsuConfig::validate`]).
    pub fn init(&self, device: &Device) -> Xception65 {
        assert!(
            matches!(self.output_stride, 8 | 16),
            "Xception-65 output stride must be 8 or 16, got {}",
            self.output_stride
        );
        assert!(
            self.width_divisor > 0 && 32 % self.width_divisor == 0,
            "Xception-65 width_divisor must divide 32, got {}",
            self.width_divisor
        );
        let d = self.width_divisor;
        Xception65 {
            conv1: ConvBnActConfig::new(3, 32 / d, 3)
                .with_stride(2)
                .init(device),
            conv2: ConvBnActConfig::new(32 / d, 64 / d, 3).init(device),
            blocks: self
                .blocks()
                .iter()
                .map(|s| XceptionBlock::new(s, device))
                .collect(),
            output_stride: self.output_stride,
        }
    }
}

/// A depthwise 3x3 convolution and a pointwise 1x1 convolution, each with a batch norm
/// (the reference code's `SeparableConv2d`).
#[derive(Module, Debug)]
pub struct SeparableConv {
    /// Depthwise 3x3 (`groups = in`), padding = dilation; carries the block's stride.
    pub depthwise: ConvBnAct,
    /// Pointwise 1x1.
    pub pointwise: ConvBnAct,
    /// ReLU before the depthwise convolution (and none after the batch norms); else a
    /// ReLU after each batch norm.
    pub relu_first: bool,
}

impl SeparableConv {
    /// A separable convolution `cin -> cout`.
    pub fn new(
        [cin, cout]: [usize; 2],
        stride: usize,
        dilation: usize,
        relu_first: bool,
        device: &Device,
    ) -> Self {
        let act = if relu_first {
            Activation::Identity
        } else {
            Activation::Relu
        };
        SeparableConv {
            depthwise: ConvBnActConfig::new(cin, cin, 3)
                .with_stride(stride)
                .with_dilation(dilation)
                .with_groups(cin)
                .with_activation(act)
                .init(device),
            pointwise: ConvBnActConfig::new(cin, cout, 1)
                .with_activation(act)
                .init(device),
            relu_first,
        }
    }

    /// # Shapes
    /// - `x`: `[B, in, H, W]` -> `[B, out, ceil(H / stride), ceil(W / stride)]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let x = if self.relu_first { relu(x) } else { x };
        self.pointwise.forward(self.depthwise.forward(x))
    }

    /// The convolution with both batch norms folded (inference only).
    pub fn fold_batch_norm(self) -> Self {
        SeparableConv {
            depthwise: self.depthwise.fold_batch_norm(),
            pointwise: self.pointwise.fold_batch_norm(),
            relu_first: self.relu_first,
        }
    }
}

/// One Xception block: three separable convolutions and a shortcut.
#[derive(Module, Debug)]
pub struct XceptionBlock {
    /// The strided 1x1 convolution + batch norm of a [`Shortcut::Conv`] block.
    pub shortcut: Option<ConvBnAct>,
    /// The three separable convolutions.
    pub sep: Vec<SeparableConv>,
    /// Whether the input is added to the residual branch ([`Shortcut::Identity`]).
    pub identity: bool,
}

impl XceptionBlock {
    fn new(s: &BlockSpec, device: &Device) -> Self {
        let [c0, c1, c2, c3] = s.channels;
        XceptionBlock {
            shortcut: (s.shortcut == Shortcut::Conv).then(|| {
                ConvBnActConfig::new(c0, c3, 1)
                    .with_stride(s.stride)
                    .with_activation(Activation::Identity)
                    .init(device)
            }),
            sep: vec![
                SeparableConv::new([c0, c1], 1, s.dilation, s.relu_first, device),
                SeparableConv::new([c1, c2], 1, s.dilation, s.relu_first, device),
                SeparableConv::new([c2, c3], s.stride, s.dilation, s.relu_first, device),
            ],
            identity: s.shortcut == Shortcut::Identity,
        }
    }

    /// The block's output and the output of its second separable convolution.
    ///
    /// # Shapes
    /// - `x`: `[B, in, H, W]` -> `[B, out, H / stride, W / stride]`, `[B, sep2, H, W]`
    pub fn forward(&self, x: Tensor<4>) -> (Tensor<4>, Tensor<4>) {
        let s1 = self.sep[0].forward(x.clone());
        let s2 = self.sep[1].forward(s1);
        let residual = self.sep[2].forward(s2.clone());
        let out = match (&self.shortcut, self.identity) {
            (Some(conv), _) => residual + conv.forward(x),
            (None, true) => residual + x,
            (None, false) => residual,
        };
        (out, s2)
    }

    fn fold_batch_norm(self) -> Self {
        XceptionBlock {
            shortcut: self.shortcut.map(ConvBnAct::fold_batch_norm),
            sep: self
                .sep
                .into_iter()
                .map(SeparableConv::fold_batch_norm)
                .collect(),
            identity: self.identity,
        }
    }
}

/// Xception-65 (see the [module docs](self)).
#[derive(Module, Debug)]
pub struct Xception65 {
    /// Stem: 3x3, 32 channels, stride 2, batch norm, ReLU.
    pub conv1: ConvBnAct,
    /// Stem: 3x3, 64 channels, batch norm, ReLU.
    pub conv2: ConvBnAct,
    /// The 21 blocks.
    pub blocks: Vec<XceptionBlock>,
    /// 8 or 16.
    pub output_stride: usize,
}

impl Xception65 {
    /// # Shapes
    /// - `x`: `[B, 3, H, W]` (normalised RGB)
    /// - returns `low_level [B, 256, H / 4, W / 4]` and `out [B, 2048, H / os, W / os]`
    ///   (sizes rounded up at every stride-2 layer)
    pub fn forward(&self, x: Tensor<4>) -> BackboneFeatures {
        let mut x = self.conv2.forward(self.conv1.forward(x));
        let mut low_level = None;
        for (i, block) in self.blocks.iter().enumerate() {
            let (out, s2) = block.forward(x);
            if i == LOW_LEVEL_BLOCK {
                low_level = Some(s2);
            }
            x = out;
        }
        BackboneFeatures {
            low_level: low_level.unwrap_or_else(|| unreachable!("Xception-65 has 21 blocks")),
            out: x,
        }
    }

    /// The network with its first `n` layers (the two stem convolutions, then the blocks)
    /// frozen.
    pub fn freeze_leading(self, n: usize) -> Self {
        let freeze = |i: usize, c: ConvBnAct| if i < n { c.freeze() } else { c };
        Xception65 {
            conv1: freeze(0, self.conv1),
            conv2: freeze(1, self.conv2),
            blocks: self
                .blocks
                .into_iter()
                .enumerate()
                .map(|(i, b)| if i + 2 < n { b.freeze() } else { b })
                .collect(),
            output_stride: self.output_stride,
        }
    }

    /// The network with every batch norm folded into its convolution (inference only).
    pub fn fold_batch_norm(self) -> Self {
        Xception65 {
            conv1: self.conv1.fold_batch_norm(),
            conv2: self.conv2.fold_batch_norm(),
            blocks: self
                .blocks
                .into_iter()
                .map(XceptionBlock::fold_batch_norm)
                .collect(),
            output_stride: self.output_stride,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::num_trainable_params;

    #[test]
    fn full_width_has_the_reference_parameter_count() {
        // 37.9 M parameters of the reference code's Xception-65 (docs/model.md §4): the
        // convolutions and the batch norms' weights and biases, running statistics not
        // counted.
        let dev = Device::flex();
        let net = Xception65Config::new().init(&dev);
        assert_eq!(net.blocks.len(), NUM_BLOCKS);
        let n = num_trainable_params(&net);
        assert!((37_800_000..38_000_000).contains(&n), "{n}");
    }

    #[test]
    fn strides_and_low_level_map() {
        let dev = Device::flex();
        dev.seed(3);
        for (os, out_hw) in [(8, [8, 14]), (16, [4, 7])] {
            let net = Xception65Config::new()
                .with_output_stride(os)
                .with_width_divisor(16)
                .init(&dev);
            let x = Tensor::<4>::random([1, 3, 64, 112], burn::tensor::Distribution::Default, &dev);
            let f = net.forward(x);
            assert_eq!(f.out.dims(), [1, 128, out_hw[0], out_hw[1]], "os {os}");
            assert_eq!(f.low_level.dims(), [1, 16, 16, 28], "os {os}");
        }
    }
}
