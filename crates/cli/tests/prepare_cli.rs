//! `bevgraph export-nuscenes` and `bevgraph prepare nuscenes` end to end: export, prepare,
//! a finished run is not redone, a run with other options is refused, bad input is an error.

use crate::common::{bevgraph, ok, s};

#[test]
fn export_then_prepare_then_resume() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let root = tmp.path().join("nusc");
    let out = ok(bevgraph(&[
        "export-nuscenes",
        "--out",
        s(&root),
        "--samples",
        "4",
        "--seed",
        "5",
        "--size",
        "320x180",
        "--threads",
        "2",
    ]));
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(text.contains("wrote 4 samples"), "{text}");
    assert!(root.join("export-summary.json").is_file());
    assert!(root.join("v1.0-synth/sample.json").is_file());

    let ds = tmp.path().join("ds");
    let args = [
        "prepare",
        "nuscenes",
        "--dataroot",
        s(&root),
        "--out",
        s(&ds),
        "--threads",
        "2",
    ];
    let text = String::from_utf8_lossy(&ok(bevgraph(&args)).stdout).to_string();
    assert!(
        text.contains("samples  4 (train 0, val 0, unassigned 4)"),
        "{text}"
    );
    assert!(ds.join("dataset.json").is_file() && ds.join("prepare-summary.json").is_file());
    let again = String::from_utf8_lossy(&ok(bevgraph(&args)).stdout).to_string();
    assert!(again.contains("nothing redone"), "{again}");

    let mut other = args.to_vec();
    other.extend(["--chunk-size", "3"]);
    let e = bevgraph(&other);
    assert_eq!(e.status.code(), Some(1));
    let err = String::from_utf8_lossy(&e.stderr);
    assert!(
        err.contains("holds a prepare run with a different chunk size"),
        "{err}"
    );
    other.push("--restart");
    ok(bevgraph(&other));
}

#[test]
fn a_missing_dataroot_is_an_error() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let missing = tmp.path().join("nothing");
    let e = bevgraph(&[
        "prepare",
        "nuscenes",
        "--dataroot",
        s(&missing),
        "--out",
        s(&tmp.path().join("o")),
    ]);
    assert_eq!(e.status.code(), Some(1));
    let err = String::from_utf8_lossy(&e.stderr);
    assert!(err.contains("opening nuScenes in"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}
