//! Determinism (issue 10): `bevgraph eval --json` writes the same bytes on every run, with
//! any `--threads` and any `RAYON_NUM_THREADS`; `bevgraph predict` writes the same scenes
//! on every run and with `RAYON_NUM_THREADS` 1 and 2; `bevgraph synth` the same dataset
//! whatever `RAYON_NUM_THREADS` says; `bevgraph export-nuscenes` the same files every run.
//!
//! Also covered elsewhere: `synth` across runs and `--threads` (synth_cli.rs), eval's
//! numbers across `--threads` 1 and 3 (eval_cli.rs), a seeded training run on one thread
//! (crates/train/tests/trainer.rs).

use crate::common::{ok, predict_all_args, s, tiny_checkpoint, tree};
use std::path::Path;
use std::process::{Command, Output};

const GT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/eval/gt.jsonl");
const PRED: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../examples/eval/pred.jsonl"
);

/// Runs `bevgraph args` with `RAYON_NUM_THREADS=rayon`.
fn bevgraph(rayon: usize, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bevgraph"))
        .args(args)
        .env_remove("RUST_LOG")
        .env("RAYON_NUM_THREADS", rayon.to_string())
        .output()
        .expect("run bevgraph")
}

/// The `--json` bytes and the printed table of one `eval` of the examples.
fn eval(dir: &Path, name: &str, threads: usize, rayon: usize) -> (Vec<u8>, Vec<u8>) {
    let json = dir.join(name);
    let out = ok(bevgraph(
        rayon,
        &[
            "eval",
            "--gt",
            GT,
            "--pred",
            PRED,
            "--json",
            s(&json),
            "--threads",
            &threads.to_string(),
        ],
    ));
    let bytes = std::fs::read(&json).expect("the --json file");
    // The table names the --json file: take it out.
    let table = String::from_utf8_lossy(&out.stdout).replace(s(&json), "[JSON]");
    (bytes, table.into_bytes())
}

#[test]
fn eval_json_is_bit_identical_across_runs_and_thread_counts() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let first = eval(tmp.path(), "a.json", 1, 1);
    assert!(first.0.len() > 1000, "a metrics file");
    for (k, (threads, rayon)) in [(1, 1), (2, 2), (2, 1), (1, 2), (2, 2)]
        .into_iter()
        .enumerate()
    {
        let again = eval(tmp.path(), &format!("b{k}.json"), threads, rayon);
        assert!(
            again.0 == first.0,
            "--json differs with --threads {threads}, RAYON_NUM_THREADS={rayon}"
        );
        assert!(
            again.1 == first.1,
            "the table differs with --threads {threads}, RAYON_NUM_THREADS={rayon}"
        );
    }
}

fn synth(out: &Path, rayon: usize) {
    ok(bevgraph(
        rayon,
        &[
            "synth",
            "--out",
            s(out),
            "--samples",
            "2",
            "--seed",
            "11",
            "--size",
            "160x90",
            "--threads",
            "2",
        ],
    ));
}

#[test]
fn synth_bytes_do_not_depend_on_rayon_threads() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (one, two) = (tmp.path().join("one"), tmp.path().join("two"));
    synth(&one, 1);
    synth(&two, 2);
    let (t1, t2) = (tree(&one), tree(&two));
    assert_eq!(t1.keys().collect::<Vec<_>>(), t2.keys().collect::<Vec<_>>());
    assert!(
        t1.len() >= 6,
        "dataset.json, samples.jsonl, 2 images, 2 masks"
    );
    for (path, bytes) in &t1 {
        assert!(
            bytes == &t2[path],
            "{} differs between RAYON_NUM_THREADS=1 and 2",
            path.display()
        );
    }
}

fn predict(ck: &Path, ds: &Path, out: &Path, rayon: usize) -> Vec<u8> {
    ok(bevgraph(
        rayon,
        &predict_all_args(ck, ds, out, &["--batch", "2"]),
    ));
    std::fs::read(out).expect("predictions")
}

#[test]
fn predict_is_bit_identical_across_runs_and_rayon_threads() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (ck, ds) = (tmp.path().join("ck"), tmp.path().join("ds"));
    tiny_checkpoint(&ck);
    synth(&ds, 1);
    let mut per_count = Vec::new();
    for rayon in [1, 2] {
        let a = predict(&ck, &ds, &tmp.path().join("a.jsonl"), rayon);
        let b = predict(&ck, &ds, &tmp.path().join("b.jsonl"), rayon);
        assert!(a.len() > 100, "two scenes");
        assert!(
            a == b,
            "two runs with RAYON_NUM_THREADS={rayon} predict different scenes"
        );
        per_count.push(a);
    }
    // burn's flex backend splits its kernels over the rayon pool; with 1 and 2 threads the
    // tiny network gives the same bits (measured here, not promised for every count).
    assert!(
        per_count[0] == per_count[1],
        "RAYON_NUM_THREADS=1 and 2 predict different scenes"
    );
}

fn export_nuscenes(out: &Path, threads: usize) {
    ok(bevgraph(
        1,
        &[
            "export-nuscenes",
            "--out",
            s(out),
            "--samples",
            "2",
            "--seed",
            "3",
            "--threads",
            &threads.to_string(),
        ],
    ));
}

/// Regression: the map expansion's `arcline_path_3` and `connectivity` were written from
/// hash maps, in a different order on every run.
#[test]
fn export_nuscenes_writes_the_same_bytes_every_run() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    export_nuscenes(&a, 1);
    export_nuscenes(&b, 2);
    let (ta, tb) = (tree(&a), tree(&b));
    assert_eq!(ta.keys().collect::<Vec<_>>(), tb.keys().collect::<Vec<_>>());
    assert!(
        ta.keys().any(|p| p.starts_with("maps/expansion")),
        "a map expansion file"
    );
    for (path, bytes) in &ta {
        assert!(
            bytes == &tb[path],
            "{} differs between runs",
            path.display()
        );
    }
}
