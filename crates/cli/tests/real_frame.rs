//! The demo model on a real road image: the nuScenes key frame of `testdata/nuscenes-frame`
//! (its camera, poses and 69 annotated boxes; `nuscenes_common` writes them as nuScenes
//! tables) prepared by `prepare`'s rules, predicted with `models/demo` and scored with
//! `bevgraph eval`. The frame has no map, so its ground truth here has no lanes and only the
//! objects are scored. The scores must be those of `docs/bench/real-frame.json`, the file
//! the README's figures for this frame come from; `scripts/real-frame.sh` rewrites it (and
//! the pictures in `docs/demo/`) when the demo model changes. With
//! `BEVGRAPH_REAL_FRAME_OUT=DIR` the test keeps its dataset, predictions, report and JSON
//! in DIR, and `BEVGRAPH_REAL_FRAME_CHECKPOINT=DIR` scores another checkpoint (then
//! nothing is compared).

use std::path::{Path, PathBuf};

use crate::common::{bevgraph, eval_all, ok, predict_all_args, s};
use crate::nuscenes_common::{build_root, frame_dir};
use serde_json::Value;
use sources::nuscenes::{NuScenesOptions, NuScenesSource};
use sources::prepare::{PrepareOptions, run_prepare};

/// The committed scores of `models/demo` on the frame.
fn committed() -> PathBuf {
    testkit::repo_root().join("docs/bench/real-frame.json")
}

/// The prepared frame in `dir` with its lanes removed (they are the test map's, not the
/// frame's); returns the number of GT objects in the ROI.
fn prepare_frame(dir: &Path) -> usize {
    let root = build_root(&frame_dir().join("CAM_FRONT.jpg"));
    let src = NuScenesSource::open(root.path(), Some("v1.0-mini"), NuScenesOptions::default())
        .expect("the frame's tables open");
    let summary =
        run_prepare(&src, dir, &PrepareOptions::default(), &|_, _| {}).expect("prepare runs");
    assert_eq!(summary.samples, 1, "{summary:?}");
    let path = dir.join("samples.jsonl");
    let text = std::fs::read_to_string(&path).expect("samples.jsonl");
    let mut sample: Value = serde_json::from_str(text.trim()).expect("one sample");
    sample["scene"]["lanes"] = Value::Array(Vec::new());
    sample["scene"]["edges"] = Value::Array(Vec::new());
    let objects = sample["scene"]["objects"]
        .as_array()
        .expect("objects")
        .len();
    std::fs::write(&path, format!("{sample}\n")).expect("rewrite samples.jsonl");
    objects
}

/// The numbers of the report that the README shows (fractions).
fn scores(report: &Value) -> Value {
    let o = &report["objects"];
    let inst = &o["instance"];
    let per_class: Vec<Value> = inst["per_class"]
        .as_array()
        .expect("per_class")
        .iter()
        .filter(|c| c["gt_objects"].as_u64() > Some(0) || c["pred_objects"].as_u64() > Some(0))
        .map(|c| {
            serde_json::json!({
                "class": c["class"],
                "gt_objects": c["gt_objects"],
                "pred_objects": c["pred_objects"],
                "tp": c["tp"],
            })
        })
        .collect();
    serde_json::json!({
        "gt_objects": per_class.iter().map(|c| c["gt_objects"].as_u64().unwrap_or(0)).sum::<u64>(),
        "pred_objects": per_class.iter().map(|c| c["pred_objects"].as_u64().unwrap_or(0)).sum::<u64>(),
        "thresholds": inst["thresholds"],
        "recall": inst["recall"],
        "precision": inst["precision"],
        "miou": o["miou"],
        "iou": o["iou"],
        "refined_miou": o["refined"]["miou"],
        "per_class": per_class,
    })
}

#[test]
fn the_demo_model_on_the_real_nuscenes_frame() {
    let keep = std::env::var_os("BEVGRAPH_REAL_FRAME_OUT").map(PathBuf::from);
    let tmp = tempfile::tempdir().expect("tmp");
    let out = keep.clone().unwrap_or_else(|| tmp.path().to_path_buf());
    let ds = out.join("dataset");
    if ds.exists() {
        std::fs::remove_dir_all(&ds).expect("remove the old dataset");
    }
    let gt_objects = prepare_frame(&ds);
    // Of the 69 annotations, those in the ROI (50 m ahead, 25 m to each side) of the
    // scored classes and not fully occluded: the frame's scene is a busy street.
    assert!((10..69).contains(&gt_objects), "{gt_objects} GT objects");

    let other = std::env::var_os("BEVGRAPH_REAL_FRAME_CHECKPOINT").map(PathBuf::from);
    let checkpoint = other
        .clone()
        .unwrap_or_else(|| testkit::repo_root().join("models/demo"));
    let pred = out.join("pred.jsonl");
    let report_dir = out.join("report");
    ok(bevgraph(&predict_all_args(&checkpoint, &ds, &pred, &[])));
    let json = out.join("eval.json");
    ok(eval_all(
        &ds,
        &pred,
        &[
            // Without GT lanes the reference protocol skips a sample, objects and all.
            "--empty-gt",
            "count",
            "--json",
            s(&json),
            "--report",
            s(&report_dir),
        ],
    ));
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("eval json")).expect("json");
    let got = scores(&report);
    assert_eq!(got["gt_objects"].as_u64(), Some(gt_objects as u64), "{got}");
    let text = serde_json::to_string_pretty(&got).expect("json") + "\n";
    std::fs::write(out.join("real-frame.json"), &text).expect("write real-frame.json");
    for name in ["camera.jpg", "gt.png", "pred.png"] {
        assert!(
            report_dir
                .join("img")
                .join(format!("sample-00000-{name}"))
                .is_file(),
            "the report's {name}"
        );
    }
    if other.is_some() {
        return;
    }
    let want: Value = serde_json::from_str(
        &std::fs::read_to_string(committed()).expect("docs/bench/real-frame.json"),
    )
    .expect("docs/bench/real-frame.json parses");
    // The counts exactly; IoUs to 1e-9 (the same model and the same boxes: only a
    // different float summation order would move them).
    for key in ["gt_objects", "pred_objects", "per_class"] {
        assert_eq!(
            got[key], want[key],
            "{key}: scripts/real-frame.sh rewrites docs/bench/real-frame.json"
        );
    }
    for key in ["recall", "precision"] {
        let (g, w) = (got[key].as_array(), want[key].as_array());
        let close = g.zip(w).is_some_and(|(g, w)| {
            g.len() == w.len()
                && g.iter().zip(w).all(|(a, b)| {
                    (a.as_f64().unwrap_or(f64::NAN) - b.as_f64().unwrap_or(f64::NAN)).abs() < 1e-9
                })
        });
        assert!(close, "{key}: {} against {}", got[key], want[key]);
    }
    let miou = |v: &Value| v["miou"].as_f64().unwrap_or(f64::NAN);
    assert!(
        (miou(&got) - miou(&want)).abs() < 1e-9,
        "{got} against {want}"
    );
}
