//! The nuScenes tables reader (`sources::nuscenes::db::NuScenes::open`): one input holds the
//! ten table files that it reads, in the order of [`TABLES`], separated by NUL bytes (a
//! missing part is an empty file); the links between records are followed and checked.
#![no_main]

use bevgraph_fuzz::{put, scratch, split};
use sources::nuscenes::db::NuScenes;
use libfuzzer_sys::fuzz_target;

/// The table files of one input, in order.
const TABLES: [&str; 10] = [
    "log",
    "scene",
    "sample",
    "sample_data",
    "calibrated_sensor",
    "sensor",
    "ego_pose",
    "sample_annotation",
    "instance",
    "category",
];

/// The release folder under the scratch data root.
const VERSION: &str = "v1.0-fuzz";

fuzz_target!(|data: &[u8]| {
    let root = scratch();
    for (name, bytes) in TABLES.iter().zip(split(data, TABLES.len())) {
        put(root, &format!("{VERSION}/{name}.json"), bytes);
    }
    if let Ok(db) = NuScenes::open(root, Some(VERSION)) {
        for sample in db.sample_tokens() {
            std::hint::black_box(db.key_frames(sample));
            for a in db.annotations(sample) {
                std::hint::black_box(db.category_name(a));
            }
        }
    }
});
