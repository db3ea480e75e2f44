//! The object branch: class (with "no object") and the 5 box parameters.

use std::f64::consts::PI;

use burn::prelude::*;
use burn::tensor::activation::sigmoid;

use super::mlp::{Mlp, MlpConfig};
use crate::output::ObjectOutput;

/// Configuration of an [`ObjectHead`]. Widths default to the reference code's.
#[derive(Config, Debug)]
pub struct ObjectHeadConfig {
    /// Hidden width of the MLPs (reference: 256).
    #[config(default = 256)]
    pub hidden: usize,
    /// Layers of each MLP (reference: 3).
    #[config(default = 3)]
    pub num_layers: usize,
}

/// The object heads over the decoder output of the object queries.
///
/// - `class_embed`: MLP to `C + 1` logits, the last one "no object" (DETR);
/// - `bbox_embed`: MLP + sigmoid to the centre `(u, v)`, the long side and the short side
///   (see [`crate::BoxParams`] for their units);
/// - `angle_embed`: MLP + sigmoid, times `pi`: the yaw in `(0, pi)`.
#[derive(Module, Debug)]
pub struct ObjectHead {
    /// Class MLP (`C + 1` logits).
    pub class_embed: Mlp,
    /// Box MLP (4 outputs before the sigmoid).
    pub bbox_embed: Mlp,
    /// Angle MLP (1 output before the sigmoid).
    pub angle_embed: Mlp,
}

impl ObjectHeadConfig {
    /// Builds the heads for `num_classes` classes (plus "no object") and decoder tokens of
    /// width `d_model`.
    pub fn init(&self, num_classes: usize, d_model: usize, device: &Device) -> ObjectHead {
        let mlp = |out| MlpConfig::new(d_model, self.hidden, out, self.num_layers).init(device);
        ObjectHead {
            class_embed: mlp(num_classes + 1),
            bbox_embed: mlp(4),
            angle_embed: mlp(1),
        }
    }
}

impl ObjectHead {
    /// # Shapes
    /// - `hs`: `[B, M, d_model]` (decoder output of the object queries)
    /// - returns logits `[B, M, C + 1]`, boxes `[B, M, 5]` = `u, v, long, short, yaw`
    pub fn forward(&self, hs: Tensor<3>) -> ObjectOutput {
        let logits = self.class_embed.forward(hs.clone());
        let bbox = sigmoid(self.bbox_embed.forward(hs.clone()));
        let angle = sigmoid(self.angle_embed.forward(hs)) * PI;
        ObjectOutput {
            logits,
            boxes: Tensor::cat(vec![bbox, angle], 2),
        }
    }
}
