//! Helpers shared by the CLI integration tests: run the built `bevgraph` and check it.
#![allow(dead_code)] // each test crate uses a different subset

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs the built `bevgraph` with `args`.
pub fn bevgraph(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bevgraph"))
        .args(args)
        .env_remove("RUST_LOG")
        .output()
        .expect("run bevgraph")
}

/// Asserts success, showing stdout and stderr otherwise.
pub fn ok(out: Output) -> Output {
    assert!(
        out.status.success(),
        "exit {:?}\nstdout:\n{}\nstderr:\n{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A path as a command-line argument.
pub fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// The arguments of `bevgraph predict` of checkpoint `ck` on every sample of the dataset
/// `ds` into `out`, followed by `extra`.
pub fn predict_all_args<'a>(
    ck: &'a Path,
    ds: &'a Path,
    out: &'a Path,
    extra: &[&'a str],
) -> Vec<&'a str> {
    let mut args = vec![
        "predict",
        "--checkpoint",
        s(ck),
        "--dataset",
        s(ds),
        "--split",
        "all",
        "--out",
        s(out),
    ];
    args.extend_from_slice(extra);
    args
}

/// `bevgraph eval` of the predictions `pred` against every sample of the dataset `ds`,
/// followed by `extra`.
pub fn eval_all(ds: &Path, pred: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["eval", "--gt", s(ds), "--split", "all", "--pred", s(pred)];
    args.extend_from_slice(extra);
    bevgraph(&args)
}

/// A tiny-preset checkpoint (random weights, seeded) in `dir`.
pub fn tiny_checkpoint(dir: &Path) {
    tiny_checkpoint_seeded(dir, 3);
}

/// A tiny-preset checkpoint with the random weights of `seed` in `dir`.
pub fn tiny_checkpoint_seeded(dir: &Path, seed: u64) {
    use burn::prelude::*;
    let device = Device::flex();
    device.seed(seed);
    let cfg = model::StsuConfig::tiny();
    let net = cfg.init(&device);
    model::checkpoint::save(dir, &net, &cfg).expect("save the checkpoint");
}

/// Every file under `dir` (relative path -> bytes).
pub fn tree(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for entry in std::fs::read_dir(dir).expect("read dir") {
            let path = entry.expect("entry").path();
            if path.is_dir() {
                walk(root, &path, out);
            } else {
                let rel = path.strip_prefix(root).expect("inside").to_path_buf();
                out.insert(rel, std::fs::read(&path).expect("read file"));
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

/// `bevgraph demo` on `n` samples with a tiny checkpoint, into `out`; returns its output.
pub fn tiny_demo(tmp: &Path, out: &Path, n: usize) -> Output {
    let ck = tmp.join("ck");
    tiny_checkpoint(&ck);
    let n = n.to_string();
    ok(bevgraph(&[
        "demo",
        "--out",
        s(out),
        "--checkpoint",
        s(&ck),
        "--samples",
        &n,
        "--threads",
        "1",
    ]))
}
