//! ResNet-18 / 34 / 50 as a dilated feature extractor (output stride 16 or 8).

use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2d;
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;

use super::BackboneFeatures;
use super::basic_block::{BasicBlock, BasicBlockConfig};
use super::bottleneck::{Bottleneck, BottleneckConfig};
use super::conv_bn::{conv, fold_into, normalize};

/// The stages of a [`ResNet`] that [`ResNet::freeze_leading`] counts: the stem, `layer1..4`.
pub const NUM_STAGES: usize = 5;

/// The residual block type of a [`ResNet`].
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum BlockKind {
    /// Two 3x3 convolutions, expansion 1 (ResNet-18, ResNet-34).
    Basic,
    /// 1x1, 3x3, 1x1 with expansion 4 (ResNet-50).
    Bottleneck,
}

/// Configuration of a [`ResNet`] feature extractor.
///
/// Output stride 16 dilates `layer4` (its stride 2 becomes dilation 2), output stride 8
/// dilates `layer3` (2) and `layer4` (4), as torchvision's `replace_stride_with_dilation`:
/// the first block of a dilated stage keeps the previous dilation, the others use the new.
#[derive(Config, Debug)]
pub struct ResNetConfig {
    /// Basic (ResNet-18/34) or bottleneck (ResNet-50) blocks.
    pub block: BlockKind,
    /// Number of blocks in `layer1..layer4` (`[2, 2, 2, 2]` for ResNet-18).
    pub layers: [usize; 4],
    /// Planes of the stem and of `layer1`; `layer{i+1}` has `width * 2^i` planes
    /// (64 in torchvision; smaller values make test-sized networks).
    #[config(default = 64)]
    pub width: usize,
    /// Output stride of [`BackboneFeatures::out`]: 16 or 8.
    #[config(default = 16)]
    pub output_stride: usize,
}

impl ResNetConfig {
    /// ResNet-18: basic blocks `[2, 2, 2, 2]`.
    pub fn resnet18() -> Self {
        Self::new(BlockKind::Basic, [2, 2, 2, 2])
    }

    /// ResNet-34: basic blocks `[3, 4, 6, 3]`.
    pub fn resnet34() -> Self {
        Self::new(BlockKind::Basic, [3, 4, 6, 3])
    }

    /// ResNet-50: bottleneck blocks `[3, 4, 6, 3]`.
    pub fn resnet50() -> Self {
        Self::new(BlockKind::Bottleneck, [3, 4, 6, 3])
    }

    fn expansion(&self) -> usize {
        match self.block {
            BlockKind::Basic => BasicBlockConfig::EXPANSION,
            BlockKind::Bottleneck => BottleneckConfig::EXPANSION,
        }
    }

    /// Channels of [`BackboneFeatures::out`] (512 for ResNet-18/34, 2048 for ResNet-50).
    pub fn out_channels(&self) -> usize {
        self.width * 8 * self.expansion()
    }

    /// Channels of [`BackboneFeatures::low_level`] (the output of `layer1`, stride 4).
    pub fn low_level_channels(&self) -> usize {
        self.width * self.expansion()
    }

    /// Builds the network on `device`.
    ///
    /// # Panics
    /// If `output_stride` is not 8 or 16, or a stage has no block (see
    /// [`crate::StsuConfig::validate`]).
    pub fn init(&self, device: &Device) -> ResNet {
        assert!(
            matches!(self.output_stride, 8 | 16),
            "ResNet output stride must be 8 or 16, got {}",
            self.output_stride
        );
        assert!(
            self.layers.iter().all(|&n| n > 0),
            "every ResNet stage needs a block"
        );
        let dilate = [false, false, self.output_stride == 8, true];
        let mut in_channels = self.width;
        let mut dilation = 1;
        let mut stages = Vec::with_capacity(4);
        for (i, &blocks) in self.layers.iter().enumerate() {
            let planes = self.width << i;
            let mut stride = if i == 0 { 1 } else { 2 };
            let previous = dilation;
            if dilate[i] {
                dilation *= stride;
                stride = 1;
            }
            let mut stage = Vec::with_capacity(blocks);
            for b in 0..blocks {
                let (s, d) = if b == 0 {
                    (stride, previous)
                } else {
                    (1, dilation)
                };
                stage.push(match self.block {
                    BlockKind::Basic => ResBlock::Basic(
                        BasicBlockConfig::new(in_channels, planes)
                            .with_stride(s)
                            .with_dilation(d)
                            .init(device),
                    ),
                    BlockKind::Bottleneck => ResBlock::Bottleneck(
                        BottleneckConfig::new(in_channels, planes)
                            .with_stride(s)
                            .with_dilation(d)
                            .init(device),
                    ),
                });
                in_channels = planes * self.expansion();
            }
            stages.push(stage);
        }
        let mut stages = stages.into_iter();
        let mut next = || stages.next().unwrap_or_default();
        ResNet {
            conv1: conv([3, self.width], 7, 2, 1, device),
            bn1: BatchNormConfig::new(self.width).init(device),
            maxpool: MaxPool2dConfig::new([3, 3])
                .with_strides([2, 2])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(),
            layer1: next(),
            layer2: next(),
            layer3: next(),
            layer4: next(),
            folded: false,
        }
    }
}

/// One residual block of either kind.
///
/// An enum module adds its variant name to burn's parameter paths, but burn-store's
/// PyTorch reader skips enum variants by default, so torchvision's `layer1.0.conv1`
/// still finds `layer1.<Basic>.0.conv1`.
// A few instances per network, built once: boxing the variants would buy nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum ResBlock {
    /// A ResNet-18/34 block.
    Basic(BasicBlock),
    /// A ResNet-50 block.
    Bottleneck(Bottleneck),
}

impl ResBlock {
    /// # Shapes
    /// - `x`: `[B, C_in, H, W]` -> `[B, C_out, H / stride, W / stride]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        match self {
            ResBlock::Basic(b) => b.forward(x),
            ResBlock::Bottleneck(b) => b.forward(x),
        }
    }

    /// The block with its batch norms folded into its convolutions (inference only).
    pub fn fold_batch_norm(self) -> Self {
        match self {
            ResBlock::Basic(b) => ResBlock::Basic(b.fold_batch_norm()),
            ResBlock::Bottleneck(b) => ResBlock::Bottleneck(b.fold_batch_norm()),
        }
    }
}

/// A torchvision-layout ResNet without its classifier (`avgpool`, `fc`).
///
/// Parameter paths are torchvision's state-dict keys: `conv1`, `bn1`,
/// `layer{1..4}.{i}.{conv1, bn1, conv2, bn2[, conv3, bn3]}`, except that the shortcut is
/// `downsample.{conv, bn}` where torchvision has `downsample.{0, 1}`, and batch norms name
/// their affine parameters `gamma` / `beta` (burn-store's PyTorch adapter maps `weight` /
/// `bias` onto them).
#[derive(Module, Debug)]
pub struct ResNet {
    /// 7x7 stride-2 stem convolution.
    pub conv1: Conv2d,
    /// Stem batch norm.
    pub bn1: BatchNorm,
    /// 3x3 stride-2 max pooling.
    pub maxpool: MaxPool2d,
    /// Stage 1 (stride 4).
    pub layer1: Vec<ResBlock>,
    /// Stage 2 (stride 8).
    pub layer2: Vec<ResBlock>,
    /// Stage 3 (stride 16, or dilated at output stride 8).
    pub layer3: Vec<ResBlock>,
    /// Stage 4 (dilated).
    pub layer4: Vec<ResBlock>,
    /// Whether `bn1` is folded into `conv1` ([`ResNet::fold_batch_norm`]).
    #[module(skip)]
    pub folded: bool,
}

impl ResNet {
    /// # Shapes
    /// - `x`: `[B, 3, H, W]` (normalised RGB)
    /// - returns `low_level: [B, width * e, H / 4, W / 4]` and
    ///   `out: [B, 8 * width * e, H / os, W / os]` (`e` the block expansion, `os` the output
    ///   stride; sizes rounded up at every stride)
    pub fn forward(&self, x: Tensor<4>) -> BackboneFeatures {
        let x = relu(normalize(&self.bn1, self.folded, self.conv1.forward(x)));
        let x = self.maxpool.forward(x);
        let run = |x: Tensor<4>, stage: &[ResBlock]| stage.iter().fold(x, |x, b| b.forward(x));
        let low_level = run(x, &self.layer1);
        let x = run(low_level.clone(), &self.layer2);
        let x = run(x, &self.layer3);
        let out = run(x, &self.layer4);
        BackboneFeatures { low_level, out }
    }

    /// The network with its first `n` of [`NUM_STAGES`] stages (the stem `conv1` + `bn1`,
    /// then `layer1..4`) frozen: see [`super::Backbone::freeze_leading`].
    pub fn freeze_leading(mut self, n: usize) -> Self {
        let freeze = |v: Vec<ResBlock>| v.into_iter().map(Module::freeze).collect();
        if n >= 1 {
            self.conv1 = self.conv1.freeze();
            self.bn1 = self.bn1.freeze();
        }
        for (i, stage) in [
            &mut self.layer1,
            &mut self.layer2,
            &mut self.layer3,
            &mut self.layer4,
        ]
        .into_iter()
        .enumerate()
        {
            if i + 2 <= n {
                *stage = freeze(std::mem::take(stage));
            }
        }
        self
    }

    /// The network with every batch norm folded into its convolution, for inference (see
    /// [`super::conv_bn::fold_into`]).
    pub fn fold_batch_norm(self) -> Self {
        if self.folded {
            return self;
        }
        let fold = |v: Vec<ResBlock>| v.into_iter().map(ResBlock::fold_batch_norm).collect();
        ResNet {
            conv1: fold_into(self.conv1, &self.bn1),
            bn1: self.bn1,
            maxpool: self.maxpool,
            layer1: fold(self.layer1),
            layer2: fold(self.layer2),
            layer3: fold(self.layer3),
            layer4: fold(self.layer4),
            folded: true,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::num_trainable_params;

    fn input(dev: &Device) -> Tensor<4> {
        Tensor::random(
            [1, 3, 64, 96],
            burn::tensor::Distribution::Normal(0.0, 1.0),
            dev,
        )
    }

    #[test]
    fn output_strides() {
        let dev = Device::flex();
        dev.seed(3);
        for (block, os) in [(BlockKind::Basic, 16), (BlockKind::Bottleneck, 8)] {
            let cfg = ResNetConfig::new(block, [1, 2, 1, 1])
                .with_width(4)
                .with_output_stride(os);
            let f = cfg.init(&dev).forward(input(&dev));
            assert_eq!(f.low_level.dims(), [1, cfg.low_level_channels(), 16, 24]);
            assert_eq!(f.out.dims(), [1, cfg.out_channels(), 64 / os, 96 / os]);
        }
    }

    #[test]
    fn torchvision_parameter_counts() {
        // torchvision's resnet18 / resnet50 have 11_689_512 / 25_557_032 parameters,
        // of which fc has 513_000 / 2_049_000.
        let dev = Device::flex();
        assert_eq!(
            num_trainable_params(&ResNetConfig::resnet18().init(&dev)),
            11_689_512 - 513_000
        );
        assert_eq!(
            num_trainable_params(&ResNetConfig::resnet50().init(&dev)),
            25_557_032 - 2_049_000
        );
    }
}
