//! One DETR decoder layer (post-norm).

use burn::nn::attention::{MultiHeadAttention, MultiHeadAttentionConfig};
use burn::nn::{Dropout, DropoutConfig, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;

/// Configuration of a [`TransformerDecoderLayer`].
#[derive(Config, Debug)]
pub struct TransformerDecoderLayerConfig {
    /// Token width.
    pub d_model: usize,
    /// Attention heads.
    pub n_heads: usize,
    /// Hidden width of the feed-forward network.
    pub d_ff: usize,
    /// Dropout on attention weights, attention outputs and the feed-forward network.
    #[config(default = 0.1)]
    pub dropout: f64,
}

/// DETR's decoder layer (`forward_post`):
/// `tgt = norm1(tgt + self_attn(q = k = tgt + query_pos, v = tgt))`,
/// `tgt = norm2(tgt + multihead_attn(q = tgt + query_pos, k = memory + pos, v = memory))`,
/// `tgt = norm3(tgt + linear2(relu(linear1(tgt))))`, with dropout on every residual branch.
#[derive(Module, Debug)]
pub struct TransformerDecoderLayer {
    /// Self-attention among the queries.
    pub self_attn: MultiHeadAttention,
    /// Cross-attention from the queries to the encoder memory.
    pub multihead_attn: MultiHeadAttention,
    /// First feed-forward linear (`d_model -> d_ff`).
    pub linear1: Linear,
    /// Second feed-forward linear (`d_ff -> d_model`).
    pub linear2: Linear,
    /// Norm after the self-attention.
    pub norm1: LayerNorm,
    /// Norm after the cross-attention.
    pub norm2: LayerNorm,
    /// Norm after the feed-forward network.
    pub norm3: LayerNorm,
    /// Dropout.
    pub dropout: Dropout,
    /// Attention through the backend's fused kernel when no gradient is recorded
    /// ([`super::attend`]; true when built).
    #[module(skip)]
    pub fused_attention: bool,
}

impl TransformerDecoderLayerConfig {
    /// Builds the layer on `device`.
    pub fn init(&self, device: &Device) -> TransformerDecoderLayer {
        let mha = || {
            MultiHeadAttentionConfig::new(self.d_model, self.n_heads)
                .with_dropout(self.dropout)
                .init(device)
        };
        let norm = || LayerNormConfig::new(self.d_model).init(device);
        TransformerDecoderLayer {
            self_attn: mha(),
            multihead_attn: mha(),
            linear1: LinearConfig::new(self.d_model, self.d_ff).init(device),
            linear2: LinearConfig::new(self.d_ff, self.d_model).init(device),
            norm1: norm(),
            norm2: norm(),
            norm3: norm(),
            dropout: DropoutConfig::new(self.dropout).init(),
            fused_attention: true,
        }
    }
}

impl TransformerDecoderLayer {
    /// # Shapes
    /// - `tgt`, `query_pos`: `[B, Q, d_model]`
    /// - `memory`, `pos`: `[B, L, d_model]`
    /// - returns `[B, Q, d_model]`
    pub fn forward(
        &self,
        tgt: Tensor<3>,
        query_pos: Tensor<3>,
        memory: Tensor<3>,
        pos: Tensor<3>,
    ) -> Tensor<3> {
        let q = tgt.clone() + query_pos.clone();
        let attn = super::attend(
            self.fused_attention,
            &self.self_attn,
            q.clone(),
            q,
            tgt.clone(),
        );
        let tgt = self.norm1.forward(tgt + self.dropout.forward(attn));
        let cross = super::attend(
            self.fused_attention,
            &self.multihead_attn,
            tgt.clone() + query_pos,
            memory.clone() + pos,
            memory,
        );
        let tgt = self.norm2.forward(tgt + self.dropout.forward(cross));
        let ff = self.linear2.forward(
            self.dropout
                .forward(relu(self.linear1.forward(tgt.clone()))),
        );
        self.norm3.forward(tgt + self.dropout.forward(ff))
    }
}
