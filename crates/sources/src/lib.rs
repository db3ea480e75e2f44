//! bevgraph sources: the outside data turned into the dataset format of the `dataset`
//! crate — the nuScenes reader and the exporter of synthetic worlds into nuScenes' files
//! ([`nuscenes`]), Argoverse 2 ([`av2`]) — and the driver that prepares a dataset from any
//! source, the synthetic one included, kill-safe and resumable ([`prepare`]).

pub mod av2;
pub mod nuscenes;
pub mod prepare;

// The entry points, at the root: a source, its options, and the driver.
pub use av2::{Av2Options, Av2Source};
pub use nuscenes::from_synthetic::{ExportOptions, ExportSummary, export_synthetic};
pub use nuscenes::{NuScenes, NuScenesOptions, NuScenesSource};
pub use prepare::{
    PrepareOptions, PrepareSource, PrepareSummary, PreparedSample, SUMMARY_FILE, SampleOutcome,
    SkippedSample, run_prepare,
};
