//! Inputs that crashed a reader (found with the fuzz targets of `fuzz/`, issue 10), kept
//! under `tests/fuzz/`: each must now be a clean error that says what is wrong.

use std::path::PathBuf;

use sources::nuscenes::LaneMap;

fn input(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fuzz")).join(name)
}

/// An arcline path of 1e300 m asked for `usize::MAX` poses (a capacity-overflow panic);
/// one of 1e8 m for 4e8 poses (9.6 GB). Paths longer than 10 km are refused.
#[test]
fn an_absurd_arcline_length_is_refused_not_allocated() {
    for (name, length) in [
        ("arcline-length-1e300.json", "1e300"),
        ("arcline-length-1e8.json", "100000000.0"),
    ] {
        let path = input(name);
        let e = LaneMap::open(&path).expect_err("an error").to_string();
        let want = "arcline_path_3[\"0000000f000000000000000000000000\"][0]: segment_length [0.0, ";
        assert!(e.contains(want), "{e}");
        assert!(e.contains("longer than any lane (at most 10000 m)"), "{e}");
        assert!(e.contains(&format!("adds up to {length} m")), "{e}");
        assert!(e.starts_with(&path.display().to_string()), "{e}");
    }
}
