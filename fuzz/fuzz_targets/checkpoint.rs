//! The checkpoint loader (`model::checkpoint::load`): one input holds `config.json` and
//! `model.bpk`, separated by the first NUL byte (a config is JSON text, which holds none;
//! the weights are binary and keep theirs), written to a checkpoint directory and loaded
//! onto the CPU device.
#![no_main]

use bevgraph_fuzz::{put, scratch, split};
use burn::prelude::Device;
use libfuzzer_sys::fuzz_target;
use model::checkpoint::{CONFIG_FILE, WEIGHTS_FILE, load};

fuzz_target!(|data: &[u8]| {
    let dir = scratch();
    let parts = split(data, 2);
    put(dir, CONFIG_FILE, parts[0]);
    put(dir, WEIGHTS_FILE, parts[1]);
    let _ = std::hint::black_box(load(dir, &Device::flex()));
});
