//! The integration tests of this crate, in one test binary (one link for all of them):
//! each file of `tests/` is a module.

mod reference_numbers;
mod streaming;
