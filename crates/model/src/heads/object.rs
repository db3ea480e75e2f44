//! The object branch: class (with "no object") and the 5 box parameters.

use std::f64::consts::PI;

use burn::module::Param;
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
    /// Give every object query a learned anchor, a BEV point `(u, v)` in the ROI's
    /// normalised coordinates: the query predicts its box centre as an offset from its anchor,
    /// `sigmoid(delta + logit(anchor))` (Deformable DETR's reference points, kept fixed over
    /// the decoder layers), and its position in the decoder is its embedding plus the BEV
    /// encoding of the anchor's ground point ([`crate::Stsu::anchor_positions`]). The
    /// anchors start on a grid over the ROI ([`anchor_grid`]), so from the first step each
    /// query is matched to the objects near its own anchor when the matching is dominated by
    /// the centre (docs/model.md §2.7). Not in the reference code (its published weights
    /// have none).
    #[config(default = false)]
    pub anchors: bool,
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
    /// With [`ObjectHeadConfig::anchors`]: each query's anchor as `logit(u), logit(v)`,
    /// `[M, 2]`.
    pub anchor: Option<Param<Tensor<2>>>,
    /// The BEV region `[x_min, x_max, z_min, z_max]` (metres) that `(u, v)` refer to
    /// ([`crate::PostProcessConfig::roi`]).
    pub roi: [f64; 4],
}

/// `n` anchors on a grid over the ROI, as normalised `(u, v)`: `round(sqrt(n / 2))` columns
/// (at least 1) across the middle 60% of the width (where the roads of a forward view are)
/// and as many rows as needed from near to far, cell centres, filled row by row. Strictly
/// inside `(0, 1)`.
pub fn anchor_grid(n: usize) -> Vec<[f64; 2]> {
    let cols = ((n as f64 / 2.0).sqrt().round() as usize).max(1);
    let rows = n.div_ceil(cols).max(1);
    (0..n)
        .map(|i| {
            let (r, c) = (i / cols, i % cols);
            [
                0.2 + 0.6 * (c as f64 + 0.5) / cols as f64,
                (r as f64 + 0.5) / rows as f64,
            ]
        })
        .collect()
}

impl ObjectHeadConfig {
    /// Builds the heads for `num_classes` classes (plus "no object"), `num_queries` object
    /// queries and decoder tokens of width `d_model`.
    pub fn init(
        &self,
        num_classes: usize,
        num_queries: usize,
        d_model: usize,
        roi: [f64; 4],
        device: &Device,
    ) -> ObjectHead {
        let mlp = |out| MlpConfig::new(d_model, self.hidden, out, self.num_layers).init(device);
        let anchor = self.anchors.then(|| {
            let logit = |t: f64| (t / (1.0 - t)).ln() as f32;
            let values: Vec<f32> = anchor_grid(num_queries)
                .into_iter()
                .flat_map(|[u, v]| [logit(u), logit(v)])
                .collect();
            Param::from_tensor(Tensor::from_data(
                TensorData::new(values, [num_queries, 2]),
                device,
            ))
        });
        ObjectHead {
            class_embed: mlp(num_classes + 1),
            bbox_embed: mlp(4),
            angle_embed: mlp(1),
            anchor,
            roi,
        }
    }
}

impl ObjectHead {
    /// # Shapes
    /// - `hs`: `[B, M, d_model]` (decoder output of the object queries)
    /// - returns logits `[B, M, C + 1]`, boxes `[B, M, 5]` = `u, v, long, short, yaw`
    pub fn forward(&self, hs: Tensor<3>) -> ObjectOutput {
        let logits = self.class_embed.forward(hs.clone());
        let mut bbox = self.bbox_embed.forward(hs.clone());
        if let Some(offsets) = self.anchor_offsets() {
            bbox = bbox + offsets;
        }
        let bbox = sigmoid(bbox);
        let angle = sigmoid(self.angle_embed.forward(hs)) * PI;
        ObjectOutput {
            logits,
            boxes: Tensor::cat(vec![bbox, angle], 2),
        }
    }

    /// The anchors in metres, `(x [M], z [M])`, when the head has them.
    pub fn anchor_metres(&self) -> Option<(Tensor<1>, Tensor<1>)> {
        let anchor = self.anchor.as_ref()?.val();
        let [m, _] = anchor.dims();
        let uv = sigmoid(anchor);
        let [x_min, x_max, z_min, z_max] = self.roi;
        let x = uv.clone().narrow(1, 0, 1).reshape([m]) * (x_max - x_min) + x_min;
        let z = uv.narrow(1, 1, 1).reshape([m]) * (z_min - z_max) + z_max;
        Some((x, z))
    }

    /// What the anchors add to the box MLP's 4 outputs before the sigmoid, when the head
    /// has them: `[1, M, 4]`, the anchor logits for the centre, 0 for the sides.
    pub fn anchor_offsets(&self) -> Option<Tensor<3>> {
        let anchor = self.anchor.as_ref()?.val();
        let [m, _] = anchor.dims();
        let device = anchor.device();
        Some(Tensor::cat(vec![anchor, Tensor::zeros([m, 2], &device)], 1).unsqueeze_dim(0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_anchor_grid_fills_the_roi_inside_the_unit_square() {
        for n in [1, 2, 7, 50, 100] {
            let g = anchor_grid(n);
            assert_eq!(g.len(), n);
            assert!(
                g.iter().flatten().all(|&t| t > 0.0 && t < 1.0),
                "{n}: {g:?}"
            );
            let distinct: std::collections::HashSet<_> =
                g.iter().map(|p| p.map(f64::to_bits)).collect();
            assert_eq!(distinct.len(), n, "{n} anchors, each its own cell");
        }
        let g = anchor_grid(50);
        // 5 columns x 10 rows over u in [0.2, 0.8], v over the whole depth.
        assert!((g[0][0] - 0.26).abs() < 1e-12 && (g[0][1] - 0.05).abs() < 1e-12);
        assert!((g[49][0] - 0.74).abs() < 1e-12 && (g[49][1] - 0.95).abs() < 1e-12);
    }

    #[test]
    fn a_zero_offset_puts_the_centre_on_the_anchor() {
        let device = Device::default();
        let head = ObjectHeadConfig::new()
            .with_hidden(8)
            .with_anchors(true)
            .init(3, 7, 16, [-25.0, 25.0, 1.0, 50.0], &device);
        let hs = Tensor::<3>::zeros([2, 7, 16], &device);
        let raw = head.bbox_embed.forward(hs.clone());
        let out = head.forward(hs);
        let boxes = out
            .boxes
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .unwrap();
        let raw = raw
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .unwrap();
        let sig = |x: f32| 1.0 / (1.0 + (-x).exp());
        let logit = |t: f64| (t / (1.0 - t)).ln() as f32;
        for (q, [u, v]) in anchor_grid(7).into_iter().enumerate() {
            for b in 0..2 {
                let (o, r) = ((b * 7 + q) * 5, (b * 7 + q) * 4);
                assert!((boxes[o] - sig(raw[r] + logit(u))).abs() < 1e-6);
                assert!((boxes[o + 1] - sig(raw[r + 1] + logit(v))).abs() < 1e-6);
                assert!(
                    (boxes[o + 2] - sig(raw[r + 2])).abs() < 1e-6,
                    "sides unchanged"
                );
            }
        }
    }
}
