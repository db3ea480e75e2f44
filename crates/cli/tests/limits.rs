//! Limits (issue 10): a scene of 10,000 centerlines (an association of 10^8 entries) is
//! refused by `bevgraph eval` with a message naming the file, the line and the field, while
//! it is read; a scene at the cap (`scene::MAX_LANES`) is evaluated.

use crate::common::{bevgraph, ok, s};

/// A prediction line with `n` centerlines (and no association: the edges' 0/1 matrix).
fn prediction(token: &str, n: usize) -> String {
    let lanes: Vec<String> = (0..n)
        .map(|i| {
            let x = -20.0 + 40.0 * i as f64 / n as f64;
            format!(r#"{{"points": [[{x}, 5.0], [{x}, 15.0], [{x}, 25.0]], "score": 0.9}}"#)
        })
        .collect();
    format!(r#"{{"token": "{token}", "lanes": [{}]}}"#, lanes.join(", "))
}

const GT: &str = r#"{"token": "a", "lanes": [{"points": [[0.0, 5.0], [0.0, 15.0], [0.0, 25.0]]}]}"#;

#[test]
fn ten_thousand_lanes_are_refused_and_the_cap_is_evaluated() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let gt = tmp.path().join("gt.jsonl");
    std::fs::write(&gt, format!("{GT}\n")).expect("write");
    let huge = tmp.path().join("huge.jsonl");
    std::fs::write(&huge, prediction("a", 10_000) + "\n").expect("write");
    let e = bevgraph(&["eval", "--gt", s(&gt), "--pred", s(&huge)]);
    assert_eq!(e.status.code(), Some(1));
    let err = String::from_utf8_lossy(&e.stderr);
    assert!(
        err.starts_with(&format!("error: {}:1:", huge.display())),
        "{err}"
    );
    assert!(
        err.contains(&format!(
            ": lanes: a scene holds at most {} centerlines, this one has more",
            scene::MAX_LANES
        )),
        "{err}"
    );

    let at_cap = tmp.path().join("cap.jsonl");
    std::fs::write(&at_cap, prediction("a", scene::MAX_LANES) + "\n").expect("write");
    let out = ok(bevgraph(&[
        "eval",
        "--gt",
        s(&gt),
        "--pred",
        s(&at_cap),
        "--quiet",
        "--json",
        s(&tmp.path().join("m.json")),
    ]));
    assert!(out.status.success());
    let metrics = std::fs::read_to_string(tmp.path().join("m.json")).expect("metrics");
    assert!(metrics.contains("\"samples\": 1"), "{metrics}");
}
