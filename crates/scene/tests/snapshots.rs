//! Snapshots of the messages users see most: one per kind of problem.

use crate::common::{Files, lane};
use scene::SceneKind::{GroundTruth as Gt, Prediction as Pred};

#[test]
fn error_messages() {
    let f = Files::new();
    let five = [lane(3), lane(3), lane(3), lane(3), lane(3)].join(", ");
    let row = "[0.1, 0.1, 0.1, 0.1, 0.1]";
    let cases = [
        (
            "gt.jsonl",
            Gt,
            format!("{{\"token\": \"a\", \"lanes\": [{}, {{\"points\": [[1, 2], [NaN, 3], [0, 4]]}}]}}", lane(3)),
        ),
        (
            "pred.jsonl",
            Pred,
            format!("{{\"token\": \"a\", \"lanes\": [{five}], \"edges\": [[0, 1], [1, 2], [2, 3], [3, 4], [4, 7]]}}"),
        ),
        (
            "pred.jsonl",
            Pred,
            format!("{{\"token\": \"a\", \"lanes\": [{five}], \"association\": [{row}, {row}, {row}, {row}]}}"),
        ),
        (
            "gt.jsonl",
            Gt,
            r#"{"token": "a", "objects": [{"class": "tram", "center": [0, 9], "length": 20, "width": 2.6, "yaw": 0}]}"#.to_owned(),
        ),
        (
            "gt.jsonl",
            Gt,
            r#"{"token": "a", "objects": [{"class": "car", "center": [0, 9], "length": 4, "width": 2, "yaw": 3.5}]}"#.to_owned(),
        ),
        ("gt.jsonl", Gt, "{\"token\": \"abc\"}\n{\"token\": \"abc\"}".to_owned()),
        ("gt.jsonl", Gt, r#"{"token": "a", "lanes": [{"points": [[0, 1], [0, 2]], "conf": 0.2}]}"#.to_owned()),
        ("gt.jsonl", Gt, r#"{"token": "a", "lanes": [{"points": [[0, 1], [0, 2]]}], "edges": [[0, 1]"#.to_owned()),
        ("scenes.json", Gt, "[\n  {\"token\": \"a\"},\n  {\"token\": \"b\", \"objects\": [{\"class\": \"car\"}]}\n]".to_owned()),
    ];
    let messages: Vec<String> = cases
        .iter()
        .map(|(name, kind, text)| f.error(name, *kind, text))
        .collect();
    insta::assert_snapshot!(messages.join("\n"));
}

#[test]
fn warnings() {
    let f = Files::new();
    let text = [
        r#"{"token": "a", "model": "stsu", "lanes": [{"points": [[0, 1], [0, 2]], "score": 0.9, "logit": 2.1}], "edges": []}"#,
        r#"{"token": "b", "model": "stsu", "lanes": [{"points": [[0, 1], [0, 2]], "logit": 2.1}, {"points": [[0, 1], [0, 2]]}], "edges": [[0, 1], [0, 1]], "visibility": "m.png"}"#,
    ]
    .join("\n");
    let o = f.ok("pred.jsonl", Pred, &text);
    insta::assert_snapshot!(o.warnings.join("\n"));
}
