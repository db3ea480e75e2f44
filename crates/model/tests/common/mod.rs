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
