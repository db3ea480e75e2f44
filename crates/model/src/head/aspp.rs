//! Atrous spatial pyramid pooling (DeepLab v3).

use burn::nn::{Dropout, DropoutConfig};
use burn::prelude::*;

use crate::backbone::{ConvBnAct, ConvBnActConfig, SeparableConv};

/// Configuration of an [`Aspp`].
#[derive(Config, Debug)]
pub struct AsppConfig {
    /// Channels of every branch and of the output (256 in DeepLab).
    #[config(default = 256)]
    pub channels: usize,
    /// Atrous rates of the three 3x3 branches at output stride 16; doubled at output
    /// stride 8 (DeepLab v3: 6, 12, 18 and 12, 24, 36).
    #[config(default = "[6, 12, 18]")]
    pub rates: [usize; 3],
    /// Dropout after the projection (0.1 as the reference code's ASPP; torchvision 0.5).
    #[config(default = 0.1)]
    pub dropout: f64,
    /// The STSU reference code's ASPP (DeepLab v3+'s): the three atrous branches are
    /// separable convolutions (depthwise 3x3 + BN + ReLU, pointwise 1x1 + BN + ReLU) and
    /// the pooling branch comes first in the concatenation. Off: plain 3x3 branches, the
    /// pooling branch last (torchvision's order).
    #[config(default = false)]
    pub separable: bool,
}

/// Five parallel branches over the backbone map (1x1; three atrous 3x3; global average
/// pooling + 1x1, broadcast back), each conv + BN + ReLU, concatenated and projected by
/// 1x1 + BN + ReLU, then dropout. With [`AsppConfig::separable`] the atrous branches are
/// [`SeparableConv`]s (in `separable_atrous`, `atrous` empty) and the pooling branch is
/// concatenated first.
///
/// The pooling branch normalises one value per channel and sample: in training mode it
/// needs a batch of at least two (as torchvision's DeepLab).
#[derive(Module, Debug)]
pub struct Aspp {
    /// The 1x1 branch.
    pub conv1x1: ConvBnAct,
    /// The three atrous 3x3 branches (empty when separable).
    pub atrous: Vec<ConvBnAct>,
    /// The three separable atrous branches (empty unless separable).
    pub separable_atrous: Vec<SeparableConv>,
    /// The image pooling branch (1x1 after global average pooling).
    pub pooling: ConvBnAct,
    /// 1x1 projection of the concatenated branches.
    pub project: ConvBnAct,
    /// Dropout after the projection.
    pub dropout: Dropout,
}

impl AsppConfig {
    /// Builds the ASPP for a backbone map of `in_channels` at `output_stride` (8 or 16).
    pub fn init(&self, in_channels: usize, output_stride: usize, device: &Device) -> Aspp {
        let scale = if output_stride == 8 { 2 } else { 1 };
        let c = self.channels;
        let (atrous, separable_atrous) = if self.separable {
            let sep = self
                .rates
                .iter()
                .map(|&r| SeparableConv::new([in_channels, c], 1, r * scale, false, device))
                .collect();
            (Vec::new(), sep)
        } else {
            let plain = self
                .rates
                .iter()
                .map(|&r| {
                    ConvBnActConfig::new(in_channels, c, 3)
                        .with_dilation(r * scale)
                        .init(device)
                })
                .collect();
            (plain, Vec::new())
        };
        Aspp {
            conv1x1: ConvBnActConfig::new(in_channels, c, 1).init(device),
            atrous,
            separable_atrous,
            pooling: ConvBnActConfig::new(in_channels, c, 1).init(device),
            project: ConvBnActConfig::new(5 * c, c, 1).init(device),
            dropout: DropoutConfig::new(self.dropout).init(),
        }
    }
}

impl Aspp {
    /// The reference code's layout ([`AsppConfig::separable`]): separable atrous branches,
    /// and the pooling branch first in the concatenation.
    pub fn is_separable(&self) -> bool {
        !self.separable_atrous.is_empty()
    }

    /// # Shapes
    /// - `x`: `[B, in_channels, H, W]`
    /// - returns `[B, channels, H, W]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [b, _, h, w] = x.dims();
        let pooled = x.clone().mean_dim(3).mean_dim(2);
        let pooled = self.pooling.forward(pooled);
        let c = pooled.dims()[1];
        let pooled = pooled.expand([b, c, h, w]);
        let mut branches = Vec::with_capacity(5);
        if self.is_separable() {
            branches.push(pooled.clone());
        }
        branches.push(self.conv1x1.forward(x.clone()));
        branches.extend(self.atrous.iter().map(|a| a.forward(x.clone())));
        branches.extend(self.separable_atrous.iter().map(|a| a.forward(x.clone())));
        if !self.is_separable() {
            branches.push(pooled);
        }
        let y = self.project.forward(Tensor::cat(branches, 1));
        self.dropout.forward(y)
    }

    /// The ASPP with every batch norm folded into its convolution (inference only).
    pub fn fold_batch_norm(self) -> Self {
        Aspp {
            conv1x1: self.conv1x1.fold_batch_norm(),
            atrous: self
                .atrous
                .into_iter()
                .map(ConvBnAct::fold_batch_norm)
                .collect(),
            separable_atrous: self
                .separable_atrous
                .into_iter()
                .map(SeparableConv::fold_batch_norm)
                .collect(),
            pooling: self.pooling.fold_batch_norm(),
            project: self.project.fold_batch_norm(),
            dropout: self.dropout,
        }
    }
}
