//! The dataset reader (`dataset::Dataset::open`): one input holds `dataset.json` and
//! `samples.jsonl`, separated by a NUL byte. The images and masks that the seeds name exist
//! (empty files: the reader checks that they are there, the image target fuzzes decoding);
//! the seeds are exported nuScenes samples, named by `sample_token`.
#![no_main]

use bevgraph_fuzz::{put, scratch, split};
use dataset::{Dataset, META_FILE, SAMPLES_FILE};
use sources::nuscenes::from_synthetic::sample_token;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let dir = scratch();
    if !dir.join("images").is_dir() {
        for token in (0..3).map(sample_token) {
            for ext in ["jpg", "png"] {
                put(dir, &format!("images/{token}.{ext}"), b"");
            }
            put(dir, &format!("masks/{token}.png"), b"");
        }
    }
    let parts = split(data, 2);
    put(dir, META_FILE, parts[0]);
    put(dir, SAMPLES_FILE, parts[1]);
    let _ = std::hint::black_box(Dataset::open(dir));
});
