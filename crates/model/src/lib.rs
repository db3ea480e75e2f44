//! The STSU network (Can et al., ICCV 2021; docs/model.md §1) in burn: one front-camera image to
//! a BEV lane graph and objects.
//!
//! ```text
//! images [B,3,H,W] ─ backbone ─ DeepLab head (ASPP, stride 16) ─ input_proj ─┐
//! intrinsics, camera height ─ positional encoding (image | BEV | split) ─────┤
//!                                                                    transformer
//! traffic side ─ query set (100 centerline + 100 object queries) ─────────────┘
//!         ├─ lane branch: detection, control points, association features, N x N classifier
//!         └─ object branch: class (+ no object), 5 box parameters
//! StsuOutput ─ PostProcess ─ scene::Scene per sample
//! ```
//!
//! - [`backbone`]: ResNet-18/34/50 and MobileNetV2 with torchvision's parameter names,
//!   Xception-65 laid out as the STSU reference code's; output stride 16 or 8;
//! - [`head`]: ASPP and the DeepLab head;
//! - [`position`]: the image, BEV and split positional encodings;
//! - [`transformer`]: DETR's post-norm encoder / decoder, positions added in every layer;
//! - [`heads`]: the lane and object MLPs;
//! - [`Stsu`], [`StsuConfig`] (presets `tiny`, `small`, `large`, `stsu-reference`), [`StsuInput`],
//!   the typed outputs [`LaneOutput`], [`ObjectOutput`], [`StsuOutput`];
//! - [`PostProcess`]: outputs to scenes, with [`BoxParams`] the box convention.
//! - [`refine`]: the optional refinement net (box renderer, BEV warp, decoder to a
//!   semantic BEV map), trained separately on [`Stsu::forward_with_features`]'s maps.
//!
//! This crate holds burn modules, the post-processing, and the readers of weights:
//! [`checkpoint`] (our checkpoints: weights + resolved config, written atomically),
//! [`pretrained`] (torchvision ImageNet checkpoints for the backbones) and [`import`] (the
//! STSU reference code's checkpoints, `bevgraph import stsu`); [`torch_reference`] writes
//! the weights for the PyTorch port. No losses (crate `train`).
//!
//! # Example
//!
//! ```
//! use burn::prelude::*;
//! use model::{SampleCamera, StsuConfig, StsuInput};
//!
//! let device = Device::flex();
//! device.seed(0);
//! let cfg = StsuConfig::tiny();
//! let net = cfg.init(&device);
//! let [h, w] = cfg.input_size;
//! let images = Tensor::<4>::ones([1, 3, h, w], &device) * 0.5;
//! let camera = geom::Pinhole { fx: 1266.0, fy: 1266.0, cx: 816.0, cy: 491.0, width: 1600, height: 900 };
//! let input = StsuInput::new(images, &[SampleCamera { camera, height: 1.5, left_hand_traffic: false }]);
//! let out = net.forward(input);
//! assert_eq!(out.lanes.assoc_logits.dims(), [1, 8, 8]);
//!
//! let scenes = cfg.postprocess()?.forward(&out, &["sample-0"]);
//! let classes = cfg.class_list()?;
//! scene::validate(&scenes[0], &scene::ReadOptions::prediction(&classes))?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod backbone;
mod boxes;
pub mod checkpoint;
mod config;
pub mod device;
pub mod head;
pub mod heads;
pub mod import;
mod input;
mod output;
mod params;
pub mod position;
mod postprocess;
pub mod pretrained;
pub mod refine;
mod stsu;
pub mod torch_reference;
pub mod transformer;

pub use boxes::BoxParams;
pub use config::{CONFIG_ADDITIONS, ConfigError, InputResize, PRESETS, StsuConfig};
pub use device::{DeviceError, DeviceSpec};
pub use input::{SampleCamera, StsuInput};
pub use output::{LaneOutput, ObjectOutput, OutputDifference, StsuOutput};
pub use params::num_trainable_params;
pub use postprocess::{MIN_BOX_SIDE, PostProcess, PostProcessConfig, reference_box};
pub use stsu::{FeatureMaps, Stage, Stsu};
