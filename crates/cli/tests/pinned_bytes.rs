//! The bytes `synth`, `export-nuscenes` and `prepare` write for fixed inputs, pinned as
//! SHA-256 digests of the output trees: a refactor of the data code (issue 21) must not
//! change them. When a change of the bytes is intended (a new renderer, a new ground-truth
//! rule), say so in the commit, bump the version the format or generator carries, and
//! replace the digest here with the one the failure prints.

use std::path::Path;

use crate::common::{bevgraph, ok, s, tree};
use sha2::{Digest, Sha256};

/// The digest of every file under `dir` (the run summaries too: they hold no timings): its
/// relative path, its length and its bytes, in path order.
fn digest(dir: &Path) -> String {
    let mut h = Sha256::new();
    for (path, bytes) in tree(dir) {
        let name = path.to_string_lossy().replace('\\', "/");
        h.update(name.as_bytes());
        h.update([0]);
        h.update((bytes.len() as u64).to_le_bytes());
        h.update(&bytes);
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

#[test]
fn synth_export_and_prepare_write_the_pinned_bytes() {
    let tmp = tempfile::tempdir().expect("tmp");
    let synth = tmp.path().join("synth");
    ok(bevgraph(&[
        "synth",
        "--out",
        s(&synth),
        "--samples",
        "6",
        "--seed",
        "3",
        "--size",
        "200x112",
        "--split",
        "val=0.34",
        "--threads",
        "2",
    ]));
    let root = tmp.path().join("nusc");
    ok(bevgraph(&[
        "export-nuscenes",
        "--out",
        s(&root),
        "--samples",
        "3",
        "--seed",
        "5",
        "--size",
        "320x180",
        "--threads",
        "2",
    ]));
    let prepared = tmp.path().join("prepared");
    ok(bevgraph(&[
        "prepare",
        "nuscenes",
        "--dataroot",
        s(&root),
        "--out",
        s(&prepared),
        "--threads",
        "2",
    ]));
    let got = [
        ("synth", digest(&synth)),
        ("export-nuscenes", digest(&root)),
        ("prepare", digest(&prepared)),
    ];
    let want = [
        (
            "synth",
            "448680079f61fa3cf9355e68bd2ab272ed08837cbd8070bb52f258a3f8420fc0",
        ),
        (
            "export-nuscenes",
            "44915d73586ce357569ea5d4a94f0ac54073dc34ee486934ee2dc3ee656f935a",
        ),
        (
            "prepare",
            "d242a1d9a3eef669f76fda2024b03f1fbf581135e074a0db1c89cd5c3d8823bf",
        ),
    ];
    for ((name, g), (_, w)) in got.iter().zip(want) {
        assert_eq!(g, w, "the bytes of `{name}` changed (see the module doc)");
    }
}
