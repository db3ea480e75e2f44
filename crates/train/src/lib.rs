//! Training the STSU network (docs/model.md §2): DETR's roles with typed values.
//!
//! - [`SampleTargets`]: one sample's ground truth (a [`scene::Scene`] in metres) in the
//!   network's normalised units;
//! - [`HungarianMatcher`]: per sample, the cost matrices of docs/model.md §2 batched on the device
//!   and the exact assignment on the CPU (`lsap`);
//! - [`SetCriterion`]: the loss terms ([`LossTerms`], weighted by [`LossWeights`]) of the
//!   matched queries, with DETR's auxiliary decoder-layer losses; [`matched_control_error`]
//!   for the log.
//! - [`refine`]: the refine stage, the refinement net trained on the frozen network.
//!
//! Note on the agreed API: [`LossTerms`] and [`LossValues`] carry one more field,
//! `aux_total` (the weighted sum of the auxiliary layers' terms); the seven named terms are
//! the last decoder layer's, unweighted, and `total = sum weight * term + aux_total`.
//!
//! # Example
//!
//! ```
//! use burn::prelude::*;
//! use train::{HungarianMatcher, LossWeights, MatcherConfig, SampleTargets, SetCriterion};
//!
//! let device = Device::flex().autodiff();
//! let cfg = model::StsuConfig::tiny();
//! let net = cfg.init(&device);
//! let [h, w] = cfg.input_size;
//! let camera = geom::Pinhole { fx: 100.0, fy: 100.0, cx: 56.0, cy: 32.0, width: 112, height: 64 };
//! let cams = [model::SampleCamera { camera, height: 1.5, left_hand_traffic: false }];
//! let out = net.forward(model::StsuInput::new(Tensor::ones([1, 3, h, w], &device) * 0.5, &cams));
//!
//! let mut gt = scene::Scene::new("s0");
//! gt.lanes.lanes.push(scene::Centerline { points: vec![[0.0, 2.0], [0.0, 10.0], [0.5, 20.0]], score: None });
//! let roi = geom::Roi::default();
//! let targets = [SampleTargets::from_scene(&gt, &roi, &cfg.class_list()?, 3)?];
//!
//! let matcher = HungarianMatcher::new(MatcherConfig::new());
//! let criterion = SetCriterion::new(matcher, LossWeights::new(), true);
//! let (terms, matches) = criterion.forward(&out, &targets);
//! assert_eq!(matches[0].lanes.len(), 1);
//! assert!(matches[0].objects.is_empty());
//! let values = terms.values();
//! assert!(values.is_finite() && values.total > 0.0);
//! let _grads = terms.total.backward();
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod config;
mod criterion;
pub mod loader;
mod matcher;
pub mod refine;
pub mod run;
pub mod schedule;
mod targets;
pub mod trainer;

pub use criterion::{
    LossTerms, LossValues, LossWeights, Normalizers, SetCriterion, matched_control_error,
};
pub use matcher::{CostMatrix, HungarianMatcher, MatcherConfig, SampleCosts, SampleMatch};
pub use targets::{SampleTargets, TargetError};
