//! The scene reader (`scene::read_scenes`): JSON Lines, one scene or an array of scenes,
//! as ground truth and as predictions. What it accepts must survive the writer: the
//! scenes written back (canonical JSON Lines) read back equal.
#![no_main]

use std::path::Path;

use bevgraph_fuzz::{put, scratch};
use libfuzzer_sys::fuzz_target;
use scene::{ClassList, ReadOptions, read_scenes, read_scenes_from_str, to_json_value};

fuzz_target!(|data: &[u8]| {
    let classes = ClassList::paper();
    // The layout is detected from the name too: try both a .jsonl and a .json file.
    for name in ["fuzz.jsonl", "fuzz.json"] {
        let path = put(scratch(), name, data);
        for opts in [
            ReadOptions::ground_truth(&classes),
            ReadOptions::prediction(&classes),
        ] {
            if let Ok(read) = read_scenes(&path, &opts) {
                let text: String = read
                    .scenes
                    .iter()
                    .map(|s| to_json_value(s).to_string() + "\n")
                    .collect();
                let back = read_scenes_from_str(&text, Path::new("back.jsonl"), &opts)
                    .expect("the scenes we write read back");
                assert_eq!(back.scenes, read.scenes, "written scenes read back equal");
            }
        }
    }
});
