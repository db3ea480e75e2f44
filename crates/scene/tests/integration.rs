//! The integration tests of this crate, in one test binary (one link for all of them):
//! each file of `tests/` is a module; the shared helpers are `common`.

mod common;
mod formats;
mod read_errors;
mod semantic;
mod snapshots;
mod write;
