//! The integration tests of this crate, in one test binary (one link for all of them):
//! each file of `tests/` is a module; the shared helpers are `nuscenes_common`.

mod av2_feather;
mod av2_log;
mod consistency;
mod fuzz_regressions;
mod nuscenes_arcline;
mod nuscenes_bad_input;
mod nuscenes_common;
mod nuscenes_frame;
mod nuscenes_roundtrip;
mod nuscenes_speed;
