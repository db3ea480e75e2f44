//! `bevgraph viz` end to end: pictures of the example scenes, with a dataset's camera
//! images, and errors that name the file.

use crate::common::{bevgraph, ok};
use std::path::Path;

const GT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/eval/gt.jsonl");
const PRED: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../examples/eval/pred.jsonl"
);

fn size(path: &Path) -> (u32, u32) {
    let img = image::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    (img.width(), img.height())
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

#[test]
fn predictions_beside_ground_truth() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("viz");
    let run = ok(bevgraph(&[
        "viz",
        "--scenes",
        PRED,
        "--gt",
        GT,
        "--out",
        s(&out),
    ]));
    assert!(String::from_utf8_lossy(&run.stdout).contains("wrote 5 pictures"));
    for token in ["straight", "curve", "fork", "intersection", "parking-lot"] {
        // Two 400 x 400 BEV panels.
        assert_eq!(
            size(&out.join(format!("{token}.png"))),
            (800 + viz::GAP, 400),
            "{token}"
        );
    }
    // --limit, and no ground truth: one panel each.
    let alone = tmp.path().join("alone");
    ok(bevgraph(&[
        "viz",
        "--scenes",
        PRED,
        "--out",
        s(&alone),
        "--limit",
        "2",
    ]));
    let names = std::fs::read_dir(&alone).expect("read dir").count();
    assert_eq!(names, 2);
    assert_eq!(size(&alone.join("straight.png")), (400, 400));
}

#[test]
fn with_a_dataset_the_camera_image_comes_first() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let ds = tmp.path().join("ds");
    ok(bevgraph(&[
        "synth",
        "--out",
        s(&ds),
        "--samples",
        "2",
        "--seed",
        "9",
        "--size",
        "200x112",
        "--threads",
        "1",
    ]));
    // The dataset's own ground truth as "predictions" (without the visibility field).
    let samples = std::fs::read_to_string(ds.join("samples.jsonl")).expect("samples");
    let mut scenes = String::new();
    for line in samples.lines() {
        let v: serde_json::Value = serde_json::from_str(line).expect("json");
        let mut scene = v["scene"].clone();
        scene.as_object_mut().expect("object").remove("visibility");
        scenes.push_str(&scene.to_string());
        scenes.push('\n');
    }
    let file = tmp.path().join("scenes.jsonl");
    std::fs::write(&file, scenes).expect("write");
    let out = tmp.path().join("viz");
    ok(bevgraph(&[
        "viz",
        "--scenes",
        s(&file),
        "--dataset",
        s(&ds),
        "--out",
        s(&out),
    ]));
    // Camera (200 x 112 scaled to 400 rows: 714), the scene's BEV, the dataset's GT BEV.
    let picture = out.join("synth-00000009-000000.png");
    assert_eq!(size(&picture), (714 + 400 + 400 + 2 * viz::GAP, 400));
}

#[test]
fn errors_name_the_file() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("viz");
    let missing = tmp.path().join("nope.jsonl");
    let run = bevgraph(&["viz", "--scenes", s(&missing), "--out", s(&out)]);
    assert_eq!(run.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains(s(&missing)), "{stderr}");

    let bad = tmp.path().join("bad.jsonl");
    std::fs::write(&bad, "{\"token\": \"a\", \"edges\": [[0, 1]]}\n").expect("write");
    let run = bevgraph(&["viz", "--scenes", PRED, "--gt", s(&bad), "--out", s(&out)]);
    assert_eq!(run.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        stderr.contains("bad.jsonl:1: edges[0]: lane index 0 out of range"),
        "{stderr}"
    );

    let help = ok(bevgraph(&["viz", "--help"]));
    let help = String::from_utf8_lossy(&help.stdout);
    assert!(
        help.contains("Examples:") && help.contains("--scenes"),
        "{help}"
    );
}
