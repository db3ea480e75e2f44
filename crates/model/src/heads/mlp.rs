//! DETR's `MLP`: linear layers with ReLU between them.

use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;

/// Configuration of an [`Mlp`].
#[derive(Config, Debug)]
pub struct MlpConfig {
    /// Input width.
    pub input: usize,
    /// Width of the hidden layers.
    pub hidden: usize,
    /// Output width.
    pub output: usize,
    /// Number of linear layers (at least 1; 1 means a single `input -> output` linear).
    pub num_layers: usize,
}

/// `layers[n-1](relu(... relu(layers[0](x))))`, no activation after the last layer.
///
/// Parameter paths `layers.{i}.{weight, bias}` as DETR's `MLP`.
#[derive(Module, Debug)]
pub struct Mlp {
    /// The linear layers.
    pub layers: Vec<Linear>,
}

impl MlpConfig {
    /// Builds the MLP on `device`.
    ///
    /// # Panics
    /// If `num_layers` is 0 (see [`crate::StsuConfig::validate`]).
    pub fn init(&self, device: &Device) -> Mlp {
        assert!(self.num_layers > 0, "an MLP needs at least one layer");
        let mut dims = vec![self.input];
        dims.extend(std::iter::repeat_n(self.hidden, self.num_layers - 1));
        dims.push(self.output);
        Mlp {
            layers: dims
                .windows(2)
                .map(|w| LinearConfig::new(w[0], w[1]).init(device))
                .collect(),
        }
    }
}

impl Mlp {
    /// # Shapes
    /// - `x`: `[..., input]` -> `[..., output]`
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        self.forward_from(0, x)
    }

    /// Runs layers `start..` on `x` (the input of layer `start`, before its linear).
    pub(crate) fn forward_from<const D: usize>(&self, start: usize, x: Tensor<D>) -> Tensor<D> {
        let last = self.layers.len().saturating_sub(1);
        let mut x = x;
        for (i, layer) in self.layers.iter().enumerate().skip(start) {
            x = layer.forward(x);
            if i < last {
                x = relu(x);
            }
        }
        x
    }
}
