//! The lane branch: detection, control points, association features and the pairwise
//! association classifier (paper §3.3, "Lane branch").

use burn::prelude::*;
use burn::tensor::activation::{relu, sigmoid};

use super::mlp::{Mlp, MlpConfig};
use crate::output::LaneOutput;

/// Configuration of a [`LaneHead`]. Widths default to the reference code's.
#[derive(Config, Debug)]
pub struct LaneHeadConfig {
    /// Bezier control points per centerline, `R` (3 in the paper).
    #[config(default = 3)]
    pub num_control_points: usize,
    /// Hidden width of the detection and control MLPs (reference: 128).
    #[config(default = 128)]
    pub hidden: usize,
    /// Layers of the detection and control MLPs (reference: 2).
    #[config(default = 2)]
    pub num_layers: usize,
    /// Width `delta` of the association features (reference: 64; `delta < d_model`).
    #[config(default = 64)]
    pub assoc_dim: usize,
    /// Hidden width of the association head (reference: 128).
    #[config(default = 128)]
    pub assoc_hidden: usize,
    /// Layers of the association head (reference: 2).
    #[config(default = 2)]
    pub assoc_layers: usize,
    /// Hidden width of the association classifier (reference: 64).
    #[config(default = 64)]
    pub classifier_hidden: usize,
    /// Layers of the association classifier (reference: 2).
    #[config(default = 2)]
    pub classifier_layers: usize,
    /// Detection logits per query: 2 (ours: "no lane", "lane") or 3 (the reference code's
    /// DETR layout for one class: an unused class 0, "lane" 1, "no object" 2). Either way
    /// the lane probability is the softmax's entry 1.
    #[config(default = 2)]
    pub num_logits: usize,
    /// The reference code's endpoint head: an MLP (as the detection MLP) + sigmoid to the
    /// two end points `(u, v)` of each centerline. Off in our presets (no loss uses it).
    #[config(default = false)]
    pub endpoints: bool,
}

/// The four lane heads over the decoder output of the centerline queries.
///
/// - `class_embed`: MLP to 2 logits (index 0 "no lane", 1 "lane"; softmax gives the
///   existence probability);
/// - `control_embed`: MLP + sigmoid to `2 R` values, the control points `(u, v)` in
///   normalised BEV coordinates, start first;
/// - `assoc_embed`: MLP to `delta` association features `F`;
/// - `assoc_classifier`: MLP on `concat(F_i, F_j)` for every ordered pair, one logit
///   (sigmoid: probability that lane `j` follows lane `i`).
///
/// The classifier is evaluated for all `N x N` pairs at once without building the
/// `[N, N, 2 delta]` input: its first linear layer splits into the halves acting on `F_i`
/// and `F_j`, `W [F_i; F_j] + b = W_a F_i + W_b F_j + b`, computed once per lane and summed
/// per pair (the same numbers, `N` times fewer multiplications).
#[derive(Module, Debug)]
pub struct LaneHead {
    /// Detection MLP (2 logits).
    pub class_embed: Mlp,
    /// Control point MLP (`2 R` outputs before the sigmoid).
    pub control_embed: Mlp,
    /// Association feature MLP (`delta` outputs).
    pub assoc_embed: Mlp,
    /// Pairwise association classifier (`2 delta -> 1`).
    pub assoc_classifier: Mlp,
    /// End point MLP (4 outputs before the sigmoid), when configured.
    pub endpoint_embed: Option<Mlp>,
    /// `R`.
    pub num_control_points: usize,
}

impl LaneHeadConfig {
    /// Builds the heads for decoder tokens of width `d_model`.
    pub fn init(&self, d_model: usize, device: &Device) -> LaneHead {
        LaneHead {
            class_embed: MlpConfig::new(d_model, self.hidden, self.num_logits, self.num_layers)
                .init(device),
            control_embed: MlpConfig::new(
                d_model,
                self.hidden,
                2 * self.num_control_points,
                self.num_layers,
            )
            .init(device),
            assoc_embed: MlpConfig::new(
                d_model,
                self.assoc_hidden,
                self.assoc_dim,
                self.assoc_layers,
            )
            .init(device),
            assoc_classifier: MlpConfig::new(
                2 * self.assoc_dim,
                self.classifier_hidden,
                1,
                self.classifier_layers,
            )
            .init(device),
            endpoint_embed: self
                .endpoints
                .then(|| MlpConfig::new(d_model, self.hidden, 4, self.num_layers).init(device)),
            num_control_points: self.num_control_points,
        }
    }
}

impl LaneHead {
    /// # Shapes
    /// - `hs`: `[B, N, d_model]` (decoder output of the centerline queries)
    /// - returns logits `[B, N, num_logits]`, control `[B, N, R, 2]`, endpoints
    ///   `[B, N, 2, 2]` (when configured), assoc_features `[B, N, delta]`, assoc_logits
    ///   `[B, N, N]`
    pub fn forward(&self, hs: Tensor<3>) -> LaneOutput {
        let [b, n, _] = hs.dims();
        let logits = self.class_embed.forward(hs.clone());
        let control = sigmoid(self.control_embed.forward(hs.clone())).reshape([
            b,
            n,
            self.num_control_points,
            2,
        ]);
        let endpoints = self
            .endpoint_embed
            .as_ref()
            .map(|m| sigmoid(m.forward(hs.clone())).reshape([b, n, 2, 2]));
        let assoc_features = self.assoc_embed.forward(hs);
        let assoc_logits = self.associate(assoc_features.clone());
        LaneOutput {
            logits,
            control,
            endpoints,
            assoc_features,
            assoc_logits,
        }
    }

    /// The association logit of every ordered pair: entry `[b, i, j]` is the classifier on
    /// `concat(F_i, F_j)` (before the sigmoid).
    ///
    /// # Shapes
    /// - `features`: `[B, N, delta]` -> `[B, N, N]`
    pub fn associate(&self, features: Tensor<3>) -> Tensor<3> {
        let [b, n, delta] = features.dims();
        let first = &self.assoc_classifier.layers[0];
        let w = first.weight.val(); // [2 delta, hidden]
        let from = features
            .clone()
            .matmul(w.clone().narrow(0, 0, delta).unsqueeze());
        let to = features.matmul(w.narrow(0, delta, delta).unsqueeze());
        let hidden = from.dims()[2];
        let mut pre = from.unsqueeze_dim::<4>(2) + to.unsqueeze_dim::<4>(1); // [B, N, N, h]
        if let Some(bias) = &first.bias {
            pre = pre + bias.val().reshape([1, 1, 1, hidden]);
        }
        let out = if self.assoc_classifier.layers.len() > 1 {
            self.assoc_classifier.forward_from(1, relu(pre))
        } else {
            pre
        };
        out.reshape([b, n, n])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    #[test]
    fn pairwise_classifier_equals_concatenation() {
        let dev = Device::flex();
        dev.seed(11);
        for layers in [1, 2, 3] {
            let head = LaneHeadConfig::new()
                .with_assoc_dim(6)
                .with_classifier_hidden(5)
                .with_classifier_layers(layers)
                .init(16, &dev);
            let f = Tensor::<3>::random([2, 4, 6], Distribution::Normal(0.0, 1.0), &dev);
            let fast = head.associate(f.clone());
            let fi = f.clone().unsqueeze_dim::<4>(2).expand([2, 4, 4, 6]);
            let fj = f.unsqueeze_dim::<4>(1).expand([2, 4, 4, 6]);
            let slow = head
                .assoc_classifier
                .forward(Tensor::cat(vec![fi, fj], 3))
                .reshape([2, 4, 4]);
            let diff = (fast - slow).abs().max().into_scalar::<f32>();
            assert!(diff < 1e-5, "{layers} layers: {diff}");
        }
    }
}
