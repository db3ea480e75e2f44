//! The integration tests of this crate, in one test binary (one link for all of them):
//! each file of `tests/` is a module; the shared helpers are `common`.

mod common;
mod criterion;
mod matcher;
mod refine;
mod trainer;
