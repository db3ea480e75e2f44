//! The nuScenes map expansion reader (`sources::nuscenes::lanes::LaneMap::open`): the lane
//! and lane connector layers, their arcline paths discretised, and the connectivity.
#![no_main]

use bevgraph_fuzz::{put, scratch};
use sources::nuscenes::lanes::LaneMap;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = put(scratch(), "maps/expansion/fuzz-town.json", data);
    let _ = std::hint::black_box(LaneMap::open(&path));
});
