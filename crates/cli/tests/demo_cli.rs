//! `bevgraph demo` end to end with a tiny checkpoint: the files it writes, the headline it
//! prints (the report's numbers), and its errors.

mod common;

use common::{bevgraph, s, tiny_demo};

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
        "data-seed1001-n3/dataset.json",
    ] {
        assert!(out.join(f).is_file(), "{f} missing; stdout:\n{stdout}");
    }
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
