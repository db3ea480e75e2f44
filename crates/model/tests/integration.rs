//! The integration tests of this crate, in one test binary (one link for all of them):
//! each file of `tests/` is a module; the shared helpers are `common`.

mod checkpoint;
mod common;
mod fold;
mod network;
mod position;
mod postprocess;
mod presets;
mod pretrained;
mod refine;
mod torch_parity;
