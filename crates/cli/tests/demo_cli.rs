//! `bevgraph demo` end to end with a tiny checkpoint: the files it writes, the headline it
//! prints (the report's numbers), and its errors.

use crate::common::{bevgraph, s, tiny_demo};

#[test]
fn demo_writes_the_report_and_prints_its_numbers() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("demo");
    let run = tiny_demo(tmp.path(), &out, 3);
    let stdout = String::from_utf8_lossy(&run.stdout);
    for f in [
        "index.html",
        "pred.jsonl",
        "metrics-stsu-v1.json",
        "metrics-openlane-v2.json",
        "timings.json",
        "data-seed1001-n3/dataset.json",
    ] {
        assert!(out.join(f).is_file(), "{f} missing; stdout:\n{stdout}");
    }
    let timings: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("timings.json")).expect("timings"))
            .expect("timings JSON");
    assert_eq!(timings["samples"], 3);
    let secs = &timings["seconds"];
    let part: f64 = ["synth", "predict", "eval", "report"]
        .iter()
        .map(|k| secs[k].as_f64().expect("seconds"))
        .sum();
    let total = secs["total"].as_f64().expect("total");
    assert!(part > 0.0 && part <= total, "{timings}");
    assert!(
        stdout.contains(&format!("report: {}", out.join("index.html").display())),
        "{stdout}"
    );
    let html = std::fs::read_to_string(out.join("index.html")).expect("index.html");
    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("metrics-stsu-v1.json")).expect("metrics"),
    )
    .expect("metrics JSON");
    // The printed M-F and C-IoU are the metrics file's, as the report shows them.
    for (name, v) in [
        ("M-F", &json["lanes"]["m_f"]),
        ("C-IoU", &json["connectivity"]["iou"]),
    ] {
        let value = format!("{:.2}", 100.0 * v.as_f64().expect("a number"));
        let line = stdout
            .lines()
            .find(|l| l.split_whitespace().next() == Some(name))
            .unwrap_or_else(|| panic!("no {name} line in\n{stdout}"));
        assert!(line.contains(&format!("{value} %")), "{line} vs {value}");
        assert!(
            html.contains(&format!("<div class=\"v\">{value}</div>")),
            "{name} {value}"
        );
    }
    // A second run reuses the validation set (same seed, same bytes).
    let again = tiny_demo(tmp.path(), &out, 3);
    assert!(String::from_utf8_lossy(&again.stdout).contains("reusing the validation set"));
}

#[test]
fn a_missing_checkpoint_is_named() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let missing = tmp.path().join("nope");
    let run = bevgraph(&[
        "demo",
        "--out",
        s(&tmp.path().join("d")),
        "--checkpoint",
        s(&missing),
        "--samples",
        "1",
    ]);
    assert_eq!(run.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains(s(&missing)), "{stderr}");
}

/// The shipped demo model (models/demo) is what `bevgraph demo` uses without
/// --checkpoint: it loads, predicts and scores clearly above an untrained network.
#[test]
fn the_shipped_demo_model_runs_and_has_learned() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("demo");
    // From the repository root, as the README says (the default is models/demo there).
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_bevgraph"))
        .current_dir(root)
        .args(["demo", "--out", s(&out), "--samples", "6"])
        .output()
        .expect("runs");
    let stdout = String::from_utf8_lossy(&run.stdout);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stdout}\n{stderr}");
    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("metrics-stsu-v1.json")).expect("metrics"),
    )
    .expect("metrics JSON");
    // An untrained network's queries sit on a few curves (detection about 0.2 in the
    // training recipe's study, 0.65 after 100 steps here); the demo model finds about
    // three quarters of the lanes (74% on 40 samples).
    let detection = json["lanes"]["detection"].as_f64().expect("detection");
    assert!(detection > 0.5, "detection {detection}\n{stdout}");
    // It ships its refinement net: every sample has a semantic map, scored beside the raw
    // boxes, and the map scores better than the boxes (8.8 vs 1.2 mIoU on its val split).
    let objects = &json["objects"];
    let refined = &objects["refined"];
    assert_eq!(refined["samples_with_map"].as_u64(), Some(6), "{objects}");
    let (raw, map) = (objects["miou"].as_f64(), refined["miou"].as_f64());
    assert!(map > raw, "refined mIoU {map:?} vs raw {raw:?}");
    let html = std::fs::read_to_string(out.join("index.html")).expect("index.html");
    assert!(
        !html.contains("has no README.md"),
        "the shipped model says how it was made"
    );
}
