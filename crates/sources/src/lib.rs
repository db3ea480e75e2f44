//! bevgraph sources: the outside data turned into the dataset format of the `dataset`
//! crate — the nuScenes reader and the exporter of synthetic worlds into nuScenes' files
//! ([`nuscenes`]), Argoverse 2 ([`av2`]) — and the driver that prepares a dataset from any
//! source, the synthetic one included, kill-safe and resumable ([`prepare`]).

pub mod av2;
pub mod nuscenes;
pub mod prepare;
