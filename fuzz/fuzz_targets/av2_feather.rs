//! The Argoverse 2 feather (Arrow IPC) readers: `sources::av2::feather::Table` with every
//! column through each typed accessor, and the log tables built on it (ego poses,
//! annotations, calibration, lidar sweeps), each reading the fuzzer's bytes from its file.
#![no_main]

use std::path::Path;

use bevgraph_fuzz::{put, scratch};
use sources::av2::feather::Table;
use sources::av2::log::{
    ANNOTATIONS_FILE, Annotations, CameraCalibration, EXTRINSICS_FILE, EgoPoses, INTRINSICS_FILE,
    POSES_FILE, read_lidar_points,
};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(table) = Table::from_bytes(Path::new("fuzz.feather"), data.to_vec()) {
        for name in table.column_names() {
            let _ = std::hint::black_box(table.f64_column(name));
            let _ = std::hint::black_box(table.i64_column(name));
            let _ = std::hint::black_box(table.string_column(name));
        }
    }
    let log = scratch();
    let _ = std::hint::black_box(EgoPoses::read(&put(log, POSES_FILE, data)));
    let _ = std::hint::black_box(Annotations::read(&put(log, ANNOTATIONS_FILE, data)));
    let _ = std::hint::black_box(read_lidar_points(&put(log, "sweep.feather", data)));
    put(log, EXTRINSICS_FILE, data);
    put(log, INTRINSICS_FILE, data);
    let _ = std::hint::black_box(CameraCalibration::read(log, "ring_front_center"));
});
