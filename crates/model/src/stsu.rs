//! The STSU network: backbone, DeepLab head, positional encoding, transformer and the lane
//! and object branches (docs/model.md §1).

use std::fmt;
use std::time::{Duration, Instant};

use burn::nn::conv::Conv2d;
use burn::nn::{Embedding, EmbeddingConfig};
use burn::prelude::*;

use crate::backbone::Backbone;
use crate::config::StsuConfig;
use crate::head::DeepLabHead;
use crate::heads::{LaneHead, ObjectHead};
use crate::input::StsuInput;
use crate::output::{LaneOutput, ObjectOutput, StsuOutput};
use crate::position::PositionEncoding;
use crate::transformer::Transformer;

/// A stage of [`Stsu::forward`], as [`Stsu::forward_profiled`] times them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Stage {
    /// `(x - mean) / std`.
    Normalize,
    /// The backbone.
    Backbone,
    /// The DeepLab head (ASPP) and `input_proj`.
    Head,
    /// The positional encoding, the query embeddings and the flattening to tokens.
    Position,
    /// The transformer encoder.
    Encoder,
    /// The transformer decoder (every layer, with the final norm).
    Decoder,
    /// The lane and object heads on every decoder layer returned.
    Heads,
}

impl Stage {
    /// Every stage, in the order they run.
    pub const ALL: [Stage; 7] = [
        Stage::Normalize,
        Stage::Backbone,
        Stage::Head,
        Stage::Position,
        Stage::Encoder,
        Stage::Decoder,
        Stage::Heads,
    ];

    /// A short lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Normalize => "normalize",
            Stage::Backbone => "backbone",
            Stage::Head => "aspp+proj",
            Stage::Position => "position",
            Stage::Encoder => "encoder",
            Stage::Decoder => "decoder",
            Stage::Heads => "heads",
        }
    }
}

impl fmt::Display for Stage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The image feature maps of one [`Stsu::forward_with_features`] pass.
#[derive(Clone, Debug)]
pub struct FeatureMaps {
    /// The DeepLab head's output at stride 16 (before `input_proj`).
    pub head: Tensor<4>,
    /// The backbone's stride-4 map.
    pub low_level: Tensor<4>,
}

/// The network of the paper: one image to centerline and object proposals.
///
/// `images -> normalise -> backbone -> DeepLab head (stride 16) -> input_proj (1x1 to
/// d_model) -> tokens + positional encoding -> transformer (encoder, decoder over the
/// concatenated centerline and object queries of the sample's traffic side) -> per decoder
/// layer: lane heads on the first `num_lane_queries` outputs, object heads on the rest`.
///
/// Build it with [`StsuConfig::init`]. Field names follow DETR and the reference code
/// (`input_proj`, `query_embed`, `left_query_embed`, `object_embed`, `left_object_embed`).
#[derive(Module, Debug)]
pub struct Stsu {
    /// Image backbone.
    pub backbone: Backbone,
    /// ASPP, brought to stride 16.
    pub head: DeepLabHead,
    /// 1x1 convolution (with bias) from the head's channels to `d_model`.
    pub input_proj: Conv2d,
    /// Positional encoding of the feature map.
    pub position: PositionEncoding,
    /// The DETR transformer.
    pub transformer: Transformer,
    /// Centerline queries, right-hand traffic `[N, d_model]`.
    pub query_embed: Embedding,
    /// Centerline queries, left-hand traffic.
    pub left_query_embed: Embedding,
    /// Object queries, right-hand traffic `[M, d_model]`.
    pub object_embed: Embedding,
    /// Object queries, left-hand traffic.
    pub left_object_embed: Embedding,
    /// The lane branch.
    pub lane_head: LaneHead,
    /// The object branch.
    pub object_head: ObjectHead,
    /// Per-channel mean subtracted from the `[0, 1]` RGB input.
    #[module(skip)]
    pub pixel_mean: [f64; 3],
    /// Per-channel standard deviation the input is divided by.
    #[module(skip)]
    pub pixel_std: [f64; 3],
    /// Whether the heads run on every decoder layer ([`StsuOutput::aux`]).
    pub aux_loss: bool,
}

impl Stsu {
    /// Runs the network.
    ///
    /// # Shapes
    /// - `input.images`: `[B, 3, H, W]`, RGB in `[0, 1]`; `input.intrinsics`: `[B, 4]`;
    ///   `input.camera_height`, `input.left_hand_traffic`: `[B]`
    /// - returns, with `N` centerline and `M` object queries, `R` control points, `C`
    ///   classes: `lanes.logits [B, N, 2]`, `lanes.control [B, N, R, 2]`,
    ///   `lanes.assoc_features [B, N, delta]`, `lanes.assoc_logits [B, N, N]`,
    ///   `objects.logits [B, M, C + 1]`, `objects.boxes [B, M, 5]`; `aux` likewise per
    ///   earlier decoder layer. The transformer sees `ceil(H / 16) x ceil(W / 16)` tokens
    ///   (28 x 50 for 448 x 800).
    pub fn forward(&self, input: StsuInput) -> StsuOutput {
        self.run(input, &mut |_| {}).0
    }

    /// [`Stsu::forward`] that also returns the feature maps the refinement net reads
    /// ([`crate::refine`]).
    ///
    /// # Shapes
    /// - as [`Stsu::forward`]; [`FeatureMaps::head`]: `[B, aspp channels, H / 16, W / 16]`,
    ///   [`FeatureMaps::low_level`]: `[B, low-level channels, H / 4, W / 4]`
    pub fn forward_with_features(&self, input: StsuInput) -> (StsuOutput, FeatureMaps) {
        self.run(input, &mut |_| {})
    }

    /// [`Stsu::forward`], timing each [`Stage`]: returns the outputs and the wall time of
    /// every stage, in order. The backend must be synchronous (as `flex`) for the times
    /// to be those of the stages; on an asynchronous one (CUDA) they are launch times.
    pub fn forward_profiled(&self, input: StsuInput) -> (StsuOutput, Vec<(Stage, Duration)>) {
        let mut times = Vec::with_capacity(Stage::ALL.len());
        let mut last = Instant::now();
        let (out, _) = self.run(input, &mut |stage| {
            let now = Instant::now();
            times.push((stage, now - last));
            last = now;
        });
        (out, times)
    }

    /// The forward pass; `done` is called at the end of every stage.
    fn run(&self, input: StsuInput, done: &mut dyn FnMut(Stage)) -> (StsuOutput, FeatureMaps) {
        let [b, _, h, w] = input.images.dims();
        let x = self.normalize(input.images);
        done(Stage::Normalize);
        let features = self.backbone.forward(x);
        done(Stage::Backbone);
        let head = self.head.forward(features.out);
        let maps = FeatureMaps {
            head: head.clone(),
            low_level: features.low_level,
        };
        let src = self.input_proj.forward(head);
        done(Stage::Head);
        let [_, d, hf, wf] = src.dims();
        let pos = self
            .position
            .forward([hf, wf], [h, w], input.intrinsics, input.camera_height);
        let tokens = |t: Tensor<4>| t.reshape([b, d, hf * wf]).swap_dims(1, 2);
        let query_pos = self.queries(input.left_hand_traffic);
        let (src, pos) = (tokens(src), tokens(pos));
        done(Stage::Position);
        let memory = self.transformer.encoder.forward(src, pos.clone());
        done(Stage::Encoder);
        let mut hs = self.transformer.decode(query_pos, memory, pos);
        done(Stage::Decoder);
        let n_lanes = self.query_embed.weight.dims()[0];
        let n_objects = self.object_embed.weight.dims()[0];
        let heads = |hs: Tensor<3>| -> (LaneOutput, ObjectOutput) {
            (
                self.lane_head.forward(hs.clone().narrow(1, 0, n_lanes)),
                self.object_head.forward(hs.narrow(1, n_lanes, n_objects)),
            )
        };
        let last = hs.pop().map(heads);
        let aux = if self.aux_loss {
            hs.into_iter().map(heads).collect()
        } else {
            Vec::new()
        };
        let (lanes, objects) = last.unwrap_or_else(|| unreachable!("the decoder has a layer"));
        done(Stage::Heads);
        let out = StsuOutput {
            lanes,
            objects,
            aux,
        };
        (out, maps)
    }

    /// The network with every batch norm of the backbone and the head folded into the
    /// convolution before it, for inference: the same outputs up to rounding (within 1e-4
    /// on the presets), fewer passes over the feature maps. Call it on the inference model
    /// (after `valid()`, or built on a plain device); a folded model
    /// is not for training (the batch norms no longer act) nor for saving (its
    /// convolutions carry biases that a checkpoint of its config does not have).
    pub fn fold_batch_norm(self) -> Self {
        Stsu {
            backbone: self.backbone.fold_batch_norm(),
            head: self.head.fold_batch_norm(),
            ..self
        }
    }

    /// `(x - mean) / std` per channel.
    ///
    /// # Shapes
    /// - `images`: `[B, 3, H, W]` -> `[B, 3, H, W]`
    fn normalize(&self, images: Tensor<4>) -> Tensor<4> {
        let device = images.device();
        let t = |v: [f64; 3]| {
            Tensor::<4>::from_data(
                TensorData::new(v.map(|x| x as f32).to_vec(), [1, 3, 1, 1]),
                &device,
            )
        };
        (images - t(self.pixel_mean)) / t(self.pixel_std)
    }

    /// The decoder's query embeddings: centerline queries then object queries, from the
    /// right-hand or left-hand set per sample.
    ///
    /// # Shapes
    /// - `left`: `[B]` -> `[B, N + M, d_model]`
    pub fn queries(&self, left: Tensor<1, Bool>) -> Tensor<3> {
        let [b] = left.dims();
        let right = Tensor::cat(
            vec![
                self.query_embed.weight.val(),
                self.object_embed.weight.val(),
            ],
            0,
        );
        let other = Tensor::cat(
            vec![
                self.left_query_embed.weight.val(),
                self.left_object_embed.weight.val(),
            ],
            0,
        );
        let [q, d] = right.dims();
        let mask = left.reshape([b, 1, 1]).expand([b, q, d]);
        right
            .unsqueeze::<3>()
            .expand([b, q, d])
            .mask_where(mask, other.unsqueeze::<3>().expand([b, q, d]))
    }
}

impl StsuConfig {
    /// Builds the network on `device`.
    ///
    /// # Panics
    /// On an invalid configuration: call [`StsuConfig::validate`] first to get the reason
    /// as an error instead.
    pub fn init(&self, device: &Device) -> Stsu {
        if let Err(e) = self.validate() {
            panic!("invalid model configuration: {e}");
        }
        let d = self.transformer.d_model;
        let embedding = |n| EmbeddingConfig::new(n, d).init(device);
        let head_channels = self.head.aspp.channels;
        Stsu {
            backbone: self.backbone.init(device),
            head: self.head.init(
                self.backbone.out_channels(),
                self.backbone.output_stride(),
                device,
            ),
            input_proj: burn::nn::conv::Conv2dConfig::new([head_channels, d], [1, 1]).init(device),
            position: self.position.init(d),
            transformer: self.transformer.init(device),
            query_embed: embedding(self.num_lane_queries),
            left_query_embed: embedding(self.num_lane_queries),
            object_embed: embedding(self.num_object_queries),
            left_object_embed: embedding(self.num_object_queries),
            lane_head: self.lane_head.init(d, device),
            object_head: self.object_head.init(self.classes.len(), d, device),
            pixel_mean: self.pixel_mean,
            pixel_std: self.pixel_std,
            aux_loss: self.aux_loss,
        }
    }
}
