//! bevgraph data: every source of training and evaluation data, turned into ONE dataset
//! format (docs/formats.md §2): the synthetic world and its renderer (the embedded default
//! dataset), and the nuScenes and Argoverse 2 loaders.

pub mod augment;
pub mod av2;
pub mod dataset;
pub mod groundtruth;
pub mod nuscenes;
pub mod prepare;
pub mod render;
pub mod world;
pub mod worldgen;
