//! The DeepLab v3+ style head: ASPP, brought to stride 16.

use burn::prelude::*;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};

use super::aspp::{Aspp, AsppConfig};

/// Configuration of a [`DeepLabHead`].
#[derive(Config, Debug)]
pub struct DeepLabHeadConfig {
    /// The ASPP.
    #[config(default = "AsppConfig::new()")]
    pub aspp: AsppConfig,
}

/// ASPP over the backbone's deep map; at output stride 8 the result is then resized to half
/// its size (bilinear, `align_corners = false`, as the reference code halves its OS-8
/// DeepLab output), so that the transformer always sees a stride-16 map (28 x 50 tokens
/// for a 448 x 800 image).
#[derive(Module, Debug)]
pub struct DeepLabHead {
    /// The ASPP.
    pub aspp: Aspp,
    /// The backbone's output stride (8 or 16).
    pub output_stride: usize,
}

impl DeepLabHeadConfig {
    /// Builds the head for a backbone map of `in_channels` at `output_stride` (8 or 16).
    pub fn init(&self, in_channels: usize, output_stride: usize, device: &Device) -> DeepLabHead {
        DeepLabHead {
            aspp: self.aspp.init(in_channels, output_stride, device),
            output_stride,
        }
    }
}

impl DeepLabHead {
    /// The head with every batch norm folded into its convolution (inference only).
    pub fn fold_batch_norm(self) -> Self {
        DeepLabHead {
            aspp: self.aspp.fold_batch_norm(),
            output_stride: self.output_stride,
        }
    }

    /// # Shapes
    /// - `x`: `[B, in_channels, H / os, W / os]`
    /// - returns `[B, channels, H / 16, W / 16]` (at OS 8: `floor` of half the input size)
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let y = self.aspp.forward(x);
        if self.output_stride == 8 {
            let [_, _, h, w] = y.dims();
            interpolate(
                y,
                InterpolateOptions::new(InterpolateMode::Bilinear)
                    .with_align_corners(false)
                    .with_output_size([(h / 2).max(1), (w / 2).max(1)]),
            )
        } else {
            y
        }
    }
}
