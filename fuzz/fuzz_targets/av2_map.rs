//! The Argoverse 2 map archive reader (`sources::av2::map::Av2Map::from_json`) and the
//! centerline of every lane it accepts (boundaries resampled by arc length).
#![no_main]

use std::path::Path;

use sources::av2::map::Av2Map;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(map) = Av2Map::from_json(Path::new("log_map_archive_fuzz.json"), text) {
        for lane in &map.lanes {
            std::hint::black_box(lane.centerline());
        }
    }
});
