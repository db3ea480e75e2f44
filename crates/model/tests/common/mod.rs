//! Shared test inputs.

#![allow(dead_code)]

use burn::prelude::*;
use burn::tensor::Distribution;
use model::{SampleCamera, StsuConfig, StsuInput};

/// A nuScenes-like CAM_FRONT camera at full resolution.
pub fn camera(left_hand_traffic: bool) -> SampleCamera {
    SampleCamera {
        camera: geom::Pinhole {
            fx: 1266.4,
            fy: 1266.4,
            cx: 816.3,
            cy: 491.5,
            width: 1600,
            height: 900,
        },
        height: 1.51,
        left_hand_traffic,
    }
}

/// A seeded random batch at the config's input size; sample `i` is left-hand iff `left[i]`.
pub fn input(cfg: &StsuConfig, left: &[bool], device: &Device, seed: u64) -> StsuInput {
    device.seed(seed);
    let [h, w] = cfg.input_size;
    let images = Tensor::<4>::random(
        [left.len(), 3, h, w],
        Distribution::Uniform(0.0, 1.0),
        device,
    );
    let cams: Vec<SampleCamera> = left.iter().map(|&l| camera(l)).collect();
    StsuInput::new(images, &cams)
}

/// The largest absolute difference of two tensors.
pub fn max_diff<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> f32 {
    (a - b).abs().max().into_scalar::<f32>()
}

/// The `stsu-reference` preset's layout (Xception-65, the separable ASPP, the reference
/// split encoding at a fixed 1.7 m, 3 lane logits, the endpoint head, the reference's box
/// convention) narrowed for tests: channels / 16, `d_model` 32, 1 + 1 layers, 8 + 8
/// queries, a 64 x 112 input.
pub fn tiny_reference() -> StsuConfig {
    use model::backbone::{BackboneConfig, Xception65Config};
    let mut cfg = StsuConfig::stsu_reference();
    cfg.backbone = BackboneConfig::Xception65(Xception65Config::new().with_width_divisor(16));
    cfg.head.aspp.channels = 32;
    cfg.transformer = cfg
        .transformer
        .with_d_model(32)
        .with_d_ff(64)
        .with_num_encoder_layers(1)
        .with_num_decoder_layers(1);
    cfg.num_lane_queries = 8;
    cfg.num_object_queries = 8;
    cfg.lane_head = cfg
        .lane_head
        .with_hidden(32)
        .with_assoc_dim(16)
        .with_assoc_hidden(32)
        .with_classifier_hidden(32);
    cfg.object_head = cfg.object_head.with_hidden(32);
    cfg.input_size = [64, 112];
    cfg
}
