//! The integration tests of this crate, in one test binary (one link for all of them):
//! each file of `tests/` is a module; the shared helpers are `common`.

mod common;
mod criterion;
// burn's wgpu backend against flex: `cargo test -p train --features wgpu` (scripts/cubecl-tests.sh).
#[cfg(feature = "wgpu")]
mod cubecl;
mod matcher;
mod refine;
mod trainer;
