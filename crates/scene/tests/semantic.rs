//! The `semantic` field of predictions: the refined semantic map as a PNG beside the file,
//! read back, written canonically, and every way it can be wrong named by file, line and
//! field.

use crate::common::Files;
use scene::SceneKind::{GroundTruth as Gt, Prediction as Pred};
use scene::semantic::GRID;
use scene::{SemanticMap, SemanticRef, write_scenes};

fn map(classes: &[&str]) -> SemanticMap {
    let n = GRID[0] * GRID[1];
    let probs: Vec<f32> = (0..classes.len() * n)
        .map(|i| (i % 997) as f32 / 996.0)
        .collect();
    SemanticMap::from_probabilities(classes.iter().map(|s| (*s).to_owned()).collect(), &probs)
        .expect("valid probabilities")
}

fn line(token: &str, semantic: &str) -> String {
    format!(r#"{{"token": "{token}", "semantic": {semantic}}}"#)
}

#[test]
fn a_prediction_references_its_map_and_round_trips() {
    let f = Files::new();
    let m = map(&["car", "bus"]);
    m.write(&f.path("pred.semantic/a.png"))
        .expect("write the map");
    let text = format!(
        "{}\n{}\n",
        line(
            "a",
            r#"{"path": "pred.semantic/a.png", "classes": ["car", "bus"]}"#
        ),
        r#"{"token": "b"}"#
    );
    f.write("pred.jsonl", &text);
    let read = f.read("pred.jsonl", Pred).expect("reads");
    assert!(read.warnings.is_empty(), "{:?}", read.warnings);
    let r = read.scenes[0].semantic.as_ref().expect("a semantic map");
    assert_eq!(
        r,
        &SemanticRef {
            path: "pred.semantic/a.png".into(),
            classes: vec!["car".into(), "bus".into()],
        }
    );
    // Old scenes (no field) still read.
    assert_eq!(read.scenes[1].semantic, None);
    let back = SemanticMap::read(r, &f.path("pred.jsonl")).expect("decode");
    assert_eq!(back, m);

    // The writer keeps the field; reading the written file gives the same scenes.
    write_scenes(&f.path("pred.jsonl"), &read.scenes).expect("write");
    let written = std::fs::read_to_string(f.path("pred.jsonl")).expect("read");
    assert!(written.starts_with(
        r#"{"token":"a","lanes":[],"edges":[],"objects":[],"semantic":{"path":"pred.semantic/a.png","classes":["car","bus"]}}"#
    ), "{written}");
    assert_eq!(
        f.read("pred.jsonl", Pred).expect("reads again").scenes,
        read.scenes
    );
    // `null` is no map.
    f.write("null.jsonl", line("a", "null"));
    assert_eq!(
        f.read("null.jsonl", Pred).expect("reads").scenes[0].semantic,
        None
    );
}

#[test]
fn a_bad_map_is_named_by_file_line_and_field() {
    let f = Files::new();
    map(&["car", "bus"])
        .write(&f.path("s/two.png"))
        .expect("write the map");
    let dir = format!("{}/", f.dir.path().display());
    let second = |semantic: &str| format!("{}\n{}\n", r#"{"token": "ok"}"#, line("x", semantic));
    let cases = [
        (
            r#"{"path": "s/missing.png", "classes": ["car"]}"#,
            "pred.jsonl:2: semantic.path: cannot open s/missing.png: No such file or directory (os error 2)",
        ),
        (
            r#"{"path": "s/two.png", "classes": ["car", "bus", "truck"]}"#,
            "pred.jsonl:2: semantic.path: s/two.png: expected a 16-bit grey PNG 200 x 588 (3 class plane(s) of 196 x 200 stacked vertically), found 200 x 392 (2 planes)",
        ),
        (
            r#"{"path": "s/two.png", "classes": ["car", "tram"]}"#,
            "pred.jsonl:2: semantic.classes[1]: unknown class \"tram\" (known: car, truck, bus, pedestrian, motorcycle, bicycle)",
        ),
        (
            r#"{"path": "s/two.png", "classes": ["car", "car"]}"#,
            "pred.jsonl:2: semantic.classes[1]: class \"car\" appears twice (first at semantic.classes[0])",
        ),
        (
            r#"{"path": "", "classes": ["car"]}"#,
            "pred.jsonl:2: semantic.path: expected a non-empty path of a PNG",
        ),
        (
            r#"{"path": "s/two.png", "classes": []}"#,
            "pred.jsonl:2: semantic.classes: expected at least one class (one per plane of the PNG)",
        ),
        (
            r#"{"path": "s/two.png"}"#,
            "pred.jsonl:2:48: semantic.classes: missing field (the class of each plane, in order)",
        ),
        (
            r#"{"path": 3, "classes": ["car"]}"#,
            "pred.jsonl:2:37: semantic.path: invalid type: integer `3`, expected a path to a PNG (a string)",
        ),
        (
            r#""s/two.png""#,
            "pred.jsonl:2:38: semantic: invalid type: string \"s/two.png\", expected a semantic map {\"path\": \"...png\", \"classes\": [...]} or null",
        ),
    ];
    for (semantic, expected) in cases {
        let got = f
            .error("pred.jsonl", Pred, &second(semantic))
            .replace(&dir, "");
        assert_eq!(got, expected, "{semantic}");
    }
    // Ground truth has no semantic map.
    assert_eq!(
        f.error(
            "gt.jsonl",
            Gt,
            &line("x", r#"{"path": "s/two.png", "classes": ["car"]}"#)
        ),
        "gt.jsonl:1:25: semantic: unexpected semantic map: it belongs to predictions (the refinement net's output)"
    );
    // An unknown key inside is a warning in predictions, as elsewhere.
    f.write(
        "pred.jsonl",
        line(
            "x",
            r#"{"path": "s/two.png", "classes": ["car", "bus"], "gain": 2}"#,
        ),
    );
    let read = f.read("pred.jsonl", Pred).expect("reads");
    assert_eq!(read.warnings.len(), 1, "{:?}", read.warnings);
    assert!(
        read.warnings[0].contains("semantic.gain: unknown field, ignored (known: path, classes)"),
        "{:?}",
        read.warnings
    );
}
