//! The integration tests of this crate, in one test binary (one link for all of them):
//! each file of `tests/` is a module; the shared helpers are `common`.

mod av2_prepare_cli;
mod common;
// `predict --device wgpu`: `cargo test -p bevgraph --features wgpu` (scripts/cubecl-tests.sh).
#[cfg(feature = "wgpu")]
mod cubecl_cli;
mod demo_cli;
mod determinism;
mod eval_cli;
mod export_cli;
mod export_map_cli;
mod kill;
mod limits;
mod malformed;
// The real nuScenes frame as a data root: the sources crate's test helper, shared as a file.
#[path = "../../sources/tests/nuscenes_common/mod.rs"]
mod nuscenes_common;
mod pinned_bytes;
mod predict_cli;
mod prepare_cli;
mod python_pkg;
mod real_frame;
mod report_browser;
mod stsu_reference;
mod synth_cli;
mod train_cli;
mod viz_cli;
