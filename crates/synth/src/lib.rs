//! bevgraph synth: the synthetic world. Its types ([`world`]: the roads, lanes with their
//! successors, markings, surfaces and objects every source's ground truth is computed
//! from, real maps included), its generator ([`worldgen`]) and its renderer ([`render`]:
//! the camera image of a world). No dataset format, no ground-truth rules: those are the
//! `dataset` crate's.

pub mod render;
pub mod world;
pub mod worldgen;

// The entry points, at the root: a world from a seed, and its image.
pub use render::{RenderConfig, RenderError, Rendered, encode_jpeg, render};
pub use world::{CameraRig, World};
pub use worldgen::{GENERATOR_VERSION, RigPreset, WorldConfig, generate_world, sample_rng};
