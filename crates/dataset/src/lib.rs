//! bevgraph dataset: the ONE dataset format every source writes (docs/formats.md §2) — its
//! reader and writer, the image and mask codecs and tensor layouts ([`format`](mod@format), re-exported
//! here: `dataset::Dataset`, `dataset::SampleRecord`, ...) — the ground-truth rules every
//! source shares ([`groundtruth`]: ROI, field of view, lane clipping and Bezier fitting,
//! objects in view) and training-time augmentation through those rules ([`augment`]). It
//! reads worlds of the `synth` crate's types; sources live in the `sources` crate.

pub mod augment;
pub mod format;
pub mod groundtruth;

pub use format::*;
