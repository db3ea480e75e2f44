//! The DETR transformer: post-norm encoder and decoder, positional encodings added to the
//! queries and keys of every attention in every layer, the decoder returning every layer.

mod decoder_layer;
mod encoder_layer;

pub use decoder_layer::{TransformerDecoderLayer, TransformerDecoderLayerConfig};
pub use encoder_layer::{TransformerEncoderLayer, TransformerEncoderLayerConfig};

use burn::nn::attention::{MhaInput, MultiHeadAttention};
use burn::nn::{LayerNorm, LayerNormConfig};
use burn::prelude::*;
use burn::tensor::module::attention;
use burn::tensor::ops::AttentionModuleOptions;

/// `mha(q, k, v).context`, computed with the backend's fused attention kernel when `fused`
/// and no gradient is recorded (inference: dropout is off there, so the numbers are the
/// same up to rounding), else with burn's `MultiHeadAttention::forward` (which applies the
/// attention dropout in training).
///
/// # Shapes
/// - `q`: `[B, Lq, d_model]`; `k`, `v`: `[B, Lk, d_model]` -> `[B, Lq, d_model]`
pub fn attend(
    fused: bool,
    mha: &MultiHeadAttention,
    q: Tensor<3>,
    k: Tensor<3>,
    v: Tensor<3>,
) -> Tensor<3> {
    if !fused || q.is_autodiff() {
        return mha.forward(MhaInput::new(q, k, v)).context;
    }
    let [b, lq, d] = q.dims();
    let heads = |x: Tensor<3>, linear: &burn::nn::Linear| {
        let [_, l, _] = x.dims();
        linear
            .forward(x)
            .reshape([b, l, mha.n_heads, mha.d_k])
            .swap_dims(1, 2)
    };
    let context = attention(
        heads(q, &mha.query),
        heads(k, &mha.key),
        heads(v, &mha.value),
        None,
        None,
        AttentionModuleOptions::default(),
    );
    mha.output
        .forward(context.swap_dims(1, 2).reshape([b, lq, d]))
}

/// Configuration of a [`Transformer`].
#[derive(Config, Debug)]
pub struct TransformerConfig {
    /// Token width (256 in the paper).
    #[config(default = 256)]
    pub d_model: usize,
    /// Attention heads (4 in the paper).
    #[config(default = 4)]
    pub n_heads: usize,
    /// Hidden width of the feed-forward networks (512 in the paper).
    #[config(default = 512)]
    pub d_ff: usize,
    /// Dropout (0.1).
    #[config(default = 0.1)]
    pub dropout: f64,
    /// Encoder layers (small: 2, large: 4).
    #[config(default = 2)]
    pub num_encoder_layers: usize,
    /// Decoder layers (small: 3, large: 4).
    #[config(default = 3)]
    pub num_decoder_layers: usize,
    /// Start the decoder from the learned query embeddings instead of zeros (they are still
    /// added to queries and keys in every layer). Off = DETR and the paper. On is what makes
    /// short CPU runs learn: with zero targets every query starts identical and, in a
    /// 700-step synth-small run, all 50 collapsed onto one mean curve (detection 0.07 at step
    /// 100, falling to 0.015), while starting from the embeddings gave detection 0.64 at step 100.
    #[config(default = false)]
    pub query_as_target: bool,
}

impl TransformerConfig {
    /// The paper's small transformer: 2 encoder, 3 decoder layers.
    pub fn small() -> Self {
        Self::new()
    }

    /// The paper's large transformer (its final model): 4 encoder, 4 decoder layers.
    pub fn large() -> Self {
        Self::new()
            .with_num_encoder_layers(4)
            .with_num_decoder_layers(4)
    }

    /// Builds the transformer on `device`.
    ///
    /// # Panics
    /// If `d_model` is not divisible by `n_heads` or there is no decoder layer (see
    /// [`crate::StsuConfig::validate`]).
    pub fn init(&self, device: &Device) -> Transformer {
        assert!(
            self.n_heads > 0 && self.d_model.is_multiple_of(self.n_heads),
            "d_model ({}) must be divisible by n_heads ({})",
            self.d_model,
            self.n_heads
        );
        assert!(
            self.num_decoder_layers > 0,
            "the transformer needs a decoder layer"
        );
        let enc = TransformerEncoderLayerConfig::new(self.d_model, self.n_heads, self.d_ff)
            .with_dropout(self.dropout);
        let dec = TransformerDecoderLayerConfig::new(self.d_model, self.n_heads, self.d_ff)
            .with_dropout(self.dropout);
        Transformer {
            encoder: TransformerEncoder {
                layers: (0..self.num_encoder_layers)
                    .map(|_| enc.init(device))
                    .collect(),
            },
            decoder: TransformerDecoder {
                layers: (0..self.num_decoder_layers)
                    .map(|_| dec.init(device))
                    .collect(),
                norm: LayerNormConfig::new(self.d_model).init(device),
            },
            query_as_target: self.query_as_target,
        }
    }
}

/// The encoder: a stack of [`TransformerEncoderLayer`]s (no final norm, as DETR post-norm).
#[derive(Module, Debug)]
pub struct TransformerEncoder {
    /// The layers.
    pub layers: Vec<TransformerEncoderLayer>,
}

impl TransformerEncoder {
    /// # Shapes
    /// - `src`, `pos`: `[B, L, d_model]` -> `[B, L, d_model]`
    pub fn forward(&self, src: Tensor<3>, pos: Tensor<3>) -> Tensor<3> {
        self.layers
            .iter()
            .fold(src, |x, l| l.forward(x, pos.clone()))
    }
}

/// The decoder: a stack of [`TransformerDecoderLayer`]s and the shared final norm, applied
/// to every layer's output (DETR's `return_intermediate`).
#[derive(Module, Debug)]
pub struct TransformerDecoder {
    /// The layers.
    pub layers: Vec<TransformerDecoderLayer>,
    /// The norm applied to each layer's output.
    pub norm: LayerNorm,
}

impl TransformerDecoder {
    /// # Shapes
    /// - `tgt`, `query_pos`: `[B, Q, d_model]`; `memory`, `pos`: `[B, L, d_model]`
    /// - returns one `[B, Q, d_model]` per layer, first layer first
    pub fn forward(
        &self,
        tgt: Tensor<3>,
        query_pos: Tensor<3>,
        memory: Tensor<3>,
        pos: Tensor<3>,
    ) -> Vec<Tensor<3>> {
        let mut out = tgt;
        let mut hs = Vec::with_capacity(self.layers.len());
        for layer in &self.layers {
            out = layer.forward(out, query_pos.clone(), memory.clone(), pos.clone());
            hs.push(self.norm.forward(out.clone()));
        }
        hs
    }
}

/// What the transformer returns.
#[derive(Clone, Debug)]
pub struct TransformerOutput {
    /// The decoder output of every layer (after the final norm), first layer first:
    /// each `[B, Q, d_model]`.
    pub hs: Vec<Tensor<3>>,
    /// The encoder output `[B, L, d_model]`.
    pub memory: Tensor<3>,
}

impl Transformer {
    /// The transformer with the fused attention kernel on or off in every layer (it is on
    /// when built; off: burn's `MultiHeadAttention::forward`, as in training).
    pub fn with_fused_attention(mut self, on: bool) -> Self {
        for l in &mut self.encoder.layers {
            l.fused_attention = on;
        }
        for l in &mut self.decoder.layers {
            l.fused_attention = on;
        }
        self
    }
}

/// DETR's transformer: the decoder queries start at zero (or, with
/// [`TransformerConfig::query_as_target`], at their learned embedding) and carry their
/// learned embedding as `query_pos`.
#[derive(Module, Debug)]
pub struct Transformer {
    /// The encoder.
    pub encoder: TransformerEncoder,
    /// The decoder.
    pub decoder: TransformerDecoder,
    /// The decoder starts from `query_pos` instead of zeros.
    #[module(skip)]
    pub query_as_target: bool,
}

impl Transformer {
    /// # Shapes
    /// - `src`, `pos`: `[B, L, d_model]` (flattened feature map and its encoding)
    /// - `query_pos`: `[B, Q, d_model]` (the learned query embeddings)
    /// - returns `hs`: per decoder layer `[B, Q, d_model]`; `memory`: `[B, L, d_model]`
    pub fn forward(
        &self,
        src: Tensor<3>,
        pos: Tensor<3>,
        query_pos: Tensor<3>,
    ) -> TransformerOutput {
        let memory = self.encoder.forward(src, pos.clone());
        let hs = self.decode(query_pos, memory.clone(), pos);
        TransformerOutput { hs, memory }
    }

    /// The decoder part of [`Transformer::forward`]: queries starting at zero, with
    /// `query_pos` as their positions, attending to `memory`.
    ///
    /// # Shapes
    /// - `query_pos`: `[B, Q, d_model]`; `memory`, `pos`: `[B, L, d_model]`
    /// - returns per decoder layer `[B, Q, d_model]`
    pub fn decode(
        &self,
        query_pos: Tensor<3>,
        memory: Tensor<3>,
        pos: Tensor<3>,
    ) -> Vec<Tensor<3>> {
        let tgt = if self.query_as_target {
            query_pos.clone()
        } else {
            query_pos.zeros_like()
        };
        self.decoder.forward(tgt, query_pos, memory, pos)
    }
}
