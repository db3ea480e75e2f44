//! `bevgraph import stsu`'s reader (`model::import`): the input is a PyTorch checkpoint
//! file (zip or legacy format), read without running pickled code, its `model` state dict
//! mapped onto the stsu-reference network's (and its refinement decoder's) parameters and
//! every mapped tensor read.
#![no_main]

use bevgraph_fuzz::{put, scratch};
use libfuzzer_sys::fuzz_target;
use model::import::{plan, read_state_dict, target_shape};

fuzz_target!(|data: &[u8]| {
    let path = put(scratch(), "checkpoint.pth", data);
    let Ok(state) = read_state_dict(&path) else {
        return;
    };
    let keys: Vec<&str> = state.keys().map(String::as_str).collect();
    let p = plan(&keys);
    for t in p.targets.iter().chain(&p.refine) {
        let tensor = &state[&t.source];
        if target_shape(t.transform, tensor.shape()).is_ok() {
            let _ = std::hint::black_box(tensor.read());
        }
    }
});
