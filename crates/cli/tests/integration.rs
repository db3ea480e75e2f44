//! The integration tests of this crate, in one test binary (one link for all of them):
//! each file of `tests/` is a module; the shared helpers are `common`.

mod av2_prepare_cli;
mod common;
mod demo_cli;
mod determinism;
mod eval_cli;
mod export_cli;
mod kill;
mod limits;
mod malformed;
mod predict_cli;
mod prepare_cli;
mod report_browser;
mod stsu_reference;
mod synth_cli;
mod train_cli;
mod viz_cli;
