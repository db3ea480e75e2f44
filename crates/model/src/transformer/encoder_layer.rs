//! One DETR encoder layer (post-norm).

use burn::nn::attention::{MultiHeadAttention, MultiHeadAttentionConfig};
use burn::nn::{Dropout, DropoutConfig, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;

/// Configuration of a [`TransformerEncoderLayer`].
#[derive(Config, Debug)]
pub struct TransformerEncoderLayerConfig {
    /// Token width.
    pub d_model: usize,
    /// Attention heads.
    pub n_heads: usize,
    /// Hidden width of the feed-forward network.
    pub d_ff: usize,
    /// Dropout on attention weights, attention output and the feed-forward network.
    #[config(default = 0.1)]
    pub dropout: f64,
}

/// `src = norm1(src + self_attn(q = k = src + pos, v = src))`,
/// `src = norm2(src + linear2(relu(linear1(src))))`, with dropout after the attention, the
/// ReLU and the second linear (DETR's `forward_post`).
#[derive(Module, Debug)]
pub struct TransformerEncoderLayer {
    /// Self-attention over the tokens.
    pub self_attn: MultiHeadAttention,
    /// First feed-forward linear (`d_model -> d_ff`).
    pub linear1: Linear,
    /// Second feed-forward linear (`d_ff -> d_model`).
    pub linear2: Linear,
    /// Norm after the attention.
    pub norm1: LayerNorm,
    /// Norm after the feed-forward network.
    pub norm2: LayerNorm,
    /// Dropout.
    pub dropout: Dropout,
    /// Attention through the backend's fused kernel when no gradient is recorded
    /// ([`super::attend`]; true when built).
    #[module(skip)]
    pub fused_attention: bool,
}

impl TransformerEncoderLayerConfig {
    /// Builds the layer on `device`.
    pub fn init(&self, device: &Device) -> TransformerEncoderLayer {
        TransformerEncoderLayer {
            self_attn: MultiHeadAttentionConfig::new(self.d_model, self.n_heads)
                .with_dropout(self.dropout)
                .init(device),
            linear1: LinearConfig::new(self.d_model, self.d_ff).init(device),
            linear2: LinearConfig::new(self.d_ff, self.d_model).init(device),
            norm1: LayerNormConfig::new(self.d_model).init(device),
            norm2: LayerNormConfig::new(self.d_model).init(device),
            dropout: DropoutConfig::new(self.dropout).init(),
            fused_attention: true,
        }
    }
}

impl TransformerEncoderLayer {
    /// # Shapes
    /// - `src`, `pos`: `[B, L, d_model]`
    /// - returns `[B, L, d_model]`
    pub fn forward(&self, src: Tensor<3>, pos: Tensor<3>) -> Tensor<3> {
        let qk = src.clone() + pos;
        let attn = super::attend(
            self.fused_attention,
            &self.self_attn,
            qk.clone(),
            qk,
            src.clone(),
        );
        let src = self.norm1.forward(src + self.dropout.forward(attn));
        let ff = self.linear2.forward(
            self.dropout
                .forward(relu(self.linear1.forward(src.clone()))),
        );
        self.norm2.forward(src + self.dropout.forward(ff))
    }
}
