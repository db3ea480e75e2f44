//! Every validation rule, read from a real file: each message names the file, the line
//! (and column where the parser knows it), the field and what was expected.

use crate::common::{CAR, Files, lane};
use scene::SceneKind::{GroundTruth as Gt, Prediction as Pred};

/// A JSON Lines file whose line 2 is `bad` (line 1 is a valid scene).
fn second_line(bad: &str) -> String {
    format!("{{\"token\": \"ok\", \"lanes\": [{}]}}\n{bad}\n", lane(3))
}

#[test]
fn non_finite_numbers() {
    let f = Files::new();
    let l = lane(3);
    let bad = format!(
        r#"{{"token": "a", "lanes": [{l}, {l}, {{"points": [[0, 1], [NaN, 3], [0, 4]]}}]}}"#
    );
    assert_eq!(
        f.error("gt.jsonl", Gt, &second_line(&bad)),
        "gt.jsonl:2:139: lanes[2].points[1][0]: expected a finite number, found NaN (NaN and Infinity are not valid JSON; write finite numbers)"
    );
    assert_eq!(
        f.error("gt.jsonl", Gt, r#"{"token": "a", "objects": [{"class": "car", "center": [0, 1], "length": Infinity, "width": 2, "yaw": 0}]}"#),
        "gt.jsonl:1:73: objects[0].length: expected a finite number, found Infinity (NaN and Infinity are not valid JSON; write finite numbers)"
    );
    assert_eq!(
        f.error(
            "gt.jsonl",
            Gt,
            r#"{"token": "a", "lanes": [{"points": [[0, 1], [-Infinity, 3]]}]}"#
        ),
        "gt.jsonl:1:48: lanes[0].points[1][0]: expected a finite number, found -Infinity (NaN and Infinity are not valid JSON; write finite numbers)"
    );
    assert_eq!(
        f.error(
            "gt.jsonl",
            Gt,
            r#"{"token": "a", "lanes": [{"points": [[0, 1], [1e999, 3]]}]}"#
        ),
        "gt.jsonl:1:51: lanes[0].points[1][0]: expected a finite number, found 1e999 (beyond the range of a 64-bit float)"
    );
}

#[test]
fn wrong_types_name_the_field() {
    let f = Files::new();
    let cases = [
        (
            r#"{"token": "a", "lanes": [{"points": [[0, 1], ["x", 3]]}]}"#,
            r#"gt.jsonl:2:49: lanes[0].points[1][0]: invalid type: string "x", expected a number"#,
        ),
        (
            r#"{"token": "a", "lanes": [{"points": [[0, 1], [2, 3, 4]]}]}"#,
            "gt.jsonl:2:54: lanes[0].points[1]: expected a point [x, z] (2 numbers), found 3 numbers",
        ),
        (
            r#"{"token": "a", "lanes": [{"points": [[0, 1], [2]]}]}"#,
            "gt.jsonl:2:48: lanes[0].points[1]: expected a point [x, z] (2 numbers), found 1 number",
        ),
        (
            r#"{"token": 5}"#,
            "gt.jsonl:2:11: token: invalid type: integer `5`, expected a token (a string)",
        ),
        (
            r#"{"token": "a", "lanes": {}}"#,
            "gt.jsonl:2:24: lanes: invalid type: map, expected a list of lanes",
        ),
        (
            r#"{"token": "a", "edges": [[0, -1]]}"#,
            "gt.jsonl:2:31: edges[0][1]: expected a lane index (a non-negative integer), found -1",
        ),
        (
            r#"{"token": "a", "edges": [[0, 1.5]]}"#,
            "gt.jsonl:2:32: edges[0][1]: expected a lane index (a non-negative integer), found 1.5",
        ),
        (
            r#"{"token": "a", "edges": [[0]]}"#,
            "gt.jsonl:2:28: edges[0]: expected an edge [i, j] (2 lane indices), found 1 number",
        ),
        (
            r#"{"token": "a", "objects": [{"class": 3}]}"#,
            "gt.jsonl:2:38: objects[0].class: invalid type: integer `3`, expected a class name (a string)",
        ),
        (
            "[1, 2]",
            "gt.jsonl:2:1: invalid type: sequence, expected a scene object {\"token\": ..., \"lanes\": [...], \"edges\": [...], \"objects\": [...]}",
        ),
    ];
    for (bad, expected) in cases {
        assert_eq!(
            f.error("gt.jsonl", Gt, &second_line(bad)),
            expected,
            "{bad}"
        );
    }
}

#[test]
fn missing_and_duplicate_fields() {
    let f = Files::new();
    let cases = [
        (
            r#"{"lanes": []}"#,
            "gt.jsonl:2:13: token: missing field (every scene needs a token)",
        ),
        (
            r#"{"token": "a", "lanes": [{}]}"#,
            "gt.jsonl:2:27: lanes[0].points: missing field (a lane needs its control points [[x, z], ...])",
        ),
        (
            r#"{"token": "a", "objects": [{"class": "car", "center": [0, 1], "length": 4, "width": 2}]}"#,
            "gt.jsonl:2:86: objects[0].yaw: missing field (the heading in radians, [0, pi))",
        ),
        (
            r#"{"token": "a", "token": "b"}"#,
            "gt.jsonl:2:22: token: duplicate field (each field appears once)",
        ),
    ];
    for (bad, expected) in cases {
        assert_eq!(
            f.error("gt.jsonl", Gt, &second_line(bad)),
            expected,
            "{bad}"
        );
    }
}

#[test]
fn lane_rules() {
    let f = Files::new();
    let one_point = format!(r#"{{"token": "a", "lanes": [{}, {}]}}"#, lane(3), lane(1));
    assert_eq!(
        f.error("gt.jsonl", Gt, &second_line(&one_point)),
        "gt.jsonl:2: lanes[1].points: expected at least 2 control points, found 1"
    );
    let mixed = format!(
        r#"{{"token": "a", "lanes": [{}, {}, {}]}}"#,
        lane(3),
        lane(3),
        lane(4)
    );
    assert_eq!(
        f.error("gt.jsonl", Gt, &second_line(&mixed)),
        "gt.jsonl:2: lanes[2].points: expected 3 control points like lanes[0] (all lanes of a scene have the same number), found 4"
    );
    let scored = r#"{"token": "a", "lanes": [{"points": [[0, 1], [0, 2]], "score": 1.5}]}"#;
    assert_eq!(
        f.error("pred.jsonl", Pred, &second_line(scored)),
        "pred.jsonl:2: lanes[0].score: expected a score in [0, 1], found 1.5"
    );
}

#[test]
fn edge_rules() {
    let f = Files::new();
    let lanes = [lane(3), lane(3), lane(3), lane(3), lane(3)].join(", ");
    let with = |edges: &str| format!(r#"{{"token": "a", "lanes": [{lanes}], "edges": {edges}}}"#);
    assert_eq!(
        f.error(
            "pred.jsonl",
            Pred,
            &second_line(&with("[[0, 1], [1, 2], [2, 3], [3, 4], [4, 7]]"))
        ),
        "pred.jsonl:2: edges[4]: lane index 7 out of range (the scene has 5 lanes)"
    );
    assert_eq!(
        f.error("gt.jsonl", Gt, &second_line(&with("[[0, 1], [2, 2]]"))),
        "gt.jsonl:2: edges[1]: self-edge [2, 2] (a lane cannot follow itself)"
    );
    assert_eq!(
        f.error(
            "gt.jsonl",
            Gt,
            &second_line(&with("[[0, 1], [1, 2], [0, 1]]"))
        ),
        "gt.jsonl:2: edges[2]: duplicate edge [0, 1] (first at edges[0])"
    );
    // In predictions a duplicate edge is a warning and is dropped.
    let o = f.ok(
        "pred.jsonl",
        Pred,
        &second_line(&with("[[0, 1], [1, 2], [0, 1]]")),
    );
    assert_eq!(o.scenes[1].lanes.edges, vec![[0, 1], [1, 2]]);
    assert_eq!(
        o.warnings,
        vec!["pred.jsonl:2: edges[2]: duplicate edge [0, 1] (first at edges[0]), dropped"]
    );
}

#[test]
fn association_rules() {
    let f = Files::new();
    let lanes = [lane(3), lane(3), lane(3), lane(3), lane(3)].join(", ");
    let with = |a: &str| format!(r#"{{"token": "a", "lanes": [{lanes}], "association": {a}}}"#);
    let row = "[0, 0, 0, 0, 0]";
    let rows = |k: usize| format!("[{}]", vec![row; k].join(", "));
    assert_eq!(
        f.error("pred.jsonl", Pred, &second_line(&with(&rows(4)))),
        "pred.jsonl:2: association: expected 5 x 5 (one row per lane), found 4 rows"
    );
    let short = format!("[{row}, {row}, [0, 0, 0, 0], {row}, {row}]");
    assert_eq!(
        f.error("pred.jsonl", Pred, &second_line(&with(&short))),
        "pred.jsonl:2: association[2]: expected 5 entries (one per lane), found 4"
    );
    let high = format!("[{row}, {row}, {row}, [0, 0, 0, 1.2, 0], {row}]");
    assert_eq!(
        f.error("pred.jsonl", Pred, &second_line(&with(&high))),
        "pred.jsonl:2: association[3][3]: expected a probability in [0, 1], found 1.2"
    );
    assert_eq!(
        f.error("pred.jsonl", Pred, &second_line(&with("[[0, \"p\"]]"))),
        "pred.jsonl:2:279: association[0][1]: invalid type: string \"p\", expected a number"
    );
    // null means absent.
    let o = f.ok("pred.jsonl", Pred, &second_line(&with("null")));
    assert_eq!(o.scenes[1].lanes.association, None);
    // Ground truth has none.
    assert_eq!(
        f.error("gt.jsonl", Gt, &second_line(&with(&rows(5)))),
        "gt.jsonl:2:269: association: unexpected association: ground truth has no association probabilities (use edges)"
    );
}

#[test]
fn object_rules() {
    let f = Files::new();
    let obj = |fields: &str| format!(r#"{{"token": "a", "objects": [{CAR}, {{{fields}}}]}}"#);
    let cases = [
        (
            r#""class": "tram", "center": [0, 1], "length": 4, "width": 2, "yaw": 0"#,
            r#"gt.jsonl:2: objects[1].class: unknown class "tram" (known: car, truck, bus, pedestrian, motorcycle, bicycle)"#,
        ),
        (
            r#""class": "car", "center": [0, 1], "length": 0, "width": 2, "yaw": 0"#,
            "gt.jsonl:2: objects[1].length: expected a length > 0 (metres), found 0.0",
        ),
        (
            r#""class": "car", "center": [0, 1], "length": 4, "width": -2, "yaw": 0"#,
            "gt.jsonl:2: objects[1].width: expected a width > 0 (metres), found -2.0",
        ),
        (
            r#""class": "car", "center": [0, 1], "length": 4, "width": 2, "yaw": 3.5"#,
            "gt.jsonl:2: objects[1].yaw: expected radians in [0, pi), found 3.5",
        ),
        (
            r#""class": "car", "center": [0, 1], "length": 4, "width": 2, "yaw": 3.141592653589793"#,
            "gt.jsonl:2: objects[1].yaw: expected radians in [0, pi), found 3.141592653589793",
        ),
        (
            r#""class": "car", "center": [0, 1], "length": 4, "width": 2, "yaw": -0.25"#,
            "gt.jsonl:2: objects[1].yaw: expected radians in [0, pi), found -0.25",
        ),
        (
            r#""class": "car", "center": [0], "length": 4, "width": 2, "yaw": 0"#,
            "gt.jsonl:2:140: objects[1].center: expected a point [x, z] (2 numbers), found 1 number",
        ),
        (
            r#""class": "car", "center": [0, 1], "length": 4, "width": 2, "yaw": 0, "score": 0.5"#,
            "gt.jsonl:2:187: objects[1].score: unexpected score: ground truth has no scores",
        ),
    ];
    for (fields, expected) in cases {
        assert_eq!(
            f.error("gt.jsonl", Gt, &second_line(&obj(fields))),
            expected,
            "{fields}"
        );
    }
    // A width above the length is kept as given.
    let wide = obj(r#""class": "bus", "center": [0, 1], "length": 2, "width": 3, "yaw": 0"#);
    let o = f.ok("gt.jsonl", Gt, &second_line(&wide));
    assert_eq!(
        (o.scenes[1].objects[1].length, o.scenes[1].objects[1].width),
        (2.0, 3.0)
    );
    let scored = obj(
        r#""class": "car", "center": [0, 1], "length": 4, "width": 2, "yaw": 0, "score": 1.01"#,
    );
    assert_eq!(
        f.error("pred.jsonl", Pred, &second_line(&scored)),
        "pred.jsonl:2: objects[1].score: expected a score in [0, 1], found 1.01"
    );
}

#[test]
fn token_rules() {
    let f = Files::new();
    assert_eq!(
        f.error("gt.jsonl", Gt, &second_line(r#"{"token": ""}"#)),
        "gt.jsonl:2: token: expected a non-empty token"
    );
    let text = "{\"token\": \"abc\"}\n{\"token\": \"abc\"}\n";
    let text = format!("\n{text}"); // lines 2 and 3
    assert_eq!(
        f.error("gt.jsonl", Gt, &text),
        r#"gt.jsonl:3: token: duplicate token "abc" (first on line 2)"#
    );
    let arr = "[{\"token\": \"abc\"},\n {\"token\": \"x\"},\n {\"token\": \"abc\"}]";
    assert_eq!(
        f.error("gt.json", Gt, arr),
        r#"gt.json:3: [2].token: duplicate token "abc" (first at [0], line 1)"#
    );
}

#[test]
fn ground_truth_has_no_scores() {
    let f = Files::new();
    let scored = r#"{"token": "a", "lanes": [{"points": [[0, 1], [0, 2]], "score": 0.5}]}"#;
    assert_eq!(
        f.error("gt.jsonl", Gt, &second_line(scored)),
        "gt.jsonl:2:61: lanes[0].score: unexpected score: ground truth has no scores"
    );
}

#[test]
fn visibility_rules() {
    let f = Files::new();
    assert_eq!(
        f.error(
            "gt.jsonl",
            Gt,
            &second_line(r#"{"token": "a", "visibility": ""}"#)
        ),
        "gt.jsonl:2: visibility: expected a non-empty path of a PNG mask"
    );
    assert_eq!(
        f.error(
            "gt.jsonl",
            Gt,
            &second_line(r#"{"token": "a", "visibility": 3}"#)
        ),
        "gt.jsonl:2:30: visibility: invalid type: integer `3`, expected a path to a PNG mask (a string)"
    );
    let o = f.ok(
        "gt.jsonl",
        Gt,
        &second_line(r#"{"token": "a", "visibility": "masks/a.png"}"#),
    );
    assert_eq!(o.scenes[1].visibility.as_deref(), Some("masks/a.png"));
    assert_eq!(
        o.scenes[1].visibility_path(&f.path("gt.jsonl")),
        Some(f.path("masks/a.png"))
    );
    let o = f.ok(
        "pred.jsonl",
        Pred,
        &second_line(r#"{"token": "a", "visibility": "m.png"}"#),
    );
    assert_eq!(o.scenes[1].visibility, None);
    assert_eq!(
        o.warnings,
        vec!["pred.jsonl:2: visibility: visibility masks belong to the ground truth; ignored"]
    );
}

#[test]
fn unknown_fields_error_in_ground_truth() {
    let f = Files::new();
    assert_eq!(
        f.error(
            "gt.jsonl",
            Gt,
            &second_line(r#"{"token": "a", "weather": "rain"}"#)
        ),
        "gt.jsonl:2:24: weather: unknown field in ground truth (expected one of: token, lanes, edges, objects, visibility)"
    );
    assert_eq!(
        f.error(
            "gt.jsonl",
            Gt,
            &second_line(r#"{"token": "a", "lanes": [{"points": [[0, 1], [1, 2]], "conf": 1}]}"#)
        ),
        "gt.jsonl:2:60: lanes[0].conf: unknown field in ground truth (expected one of: points)"
    );
    assert_eq!(
        f.error(
            "gt.jsonl",
            Gt,
            &second_line(r#"{"token": "a", "objects": [{"kind": "car"}]}"#)
        ),
        "gt.jsonl:2:34: objects[0].kind: unknown field in ground truth (expected one of: class, center, length, width, yaw)"
    );
}

#[test]
fn unknown_fields_warn_in_predictions_once_per_field() {
    let f = Files::new();
    let text = [
        r#"{"token": "a", "conf": 3, "lanes": [{"points": [[0, 1], [1, 2]], "c": {"deep": [1, 2]}}]}"#,
        r#"{"token": "b", "conf": 2, "lanes": [{"points": [[0, 1], [1, 2]]}, {"points": [[0, 1], [1, 2]], "c": 1}]}"#,
        r#"{"token": "c", "objects": [{"class": "car", "center": [0, 1], "length": 4, "width": 2, "yaw": 0, "id": 7}]}"#,
    ]
    .join("\n");
    let o = f.ok("pred.jsonl", Pred, &text);
    assert_eq!(o.scenes.len(), 3);
    assert_eq!(
        o.warnings,
        vec![
            "pred.jsonl:1: conf: unknown field, ignored (known: token, lanes, edges, association, objects, semantic); 2 occurrences in this file",
            "pred.jsonl:1: lanes[0].c: unknown field, ignored (known: points, score); 2 occurrences in this file",
            "pred.jsonl:3: objects[0].id: unknown field, ignored (known: class, center, length, width, yaw, score)",
        ]
    );
}

#[test]
fn malformed_json() {
    let f = Files::new();
    assert_eq!(
        f.error("gt.jsonl", Gt, &second_line(r#"{"token": "a", "lanes": ["#)),
        "gt.jsonl:2:25: lanes[0]: EOF while parsing a list (the scene ends early: in JSON Lines each scene is one whole line)"
    );
    assert_eq!(
        f.error(
            "gt.jsonl",
            Gt,
            &second_line(r#"{"token": "a"} {"token": "b"}"#)
        ),
        "gt.jsonl:2:16: trailing characters after the scene (JSON Lines hold one scene per line)"
    );
    assert_eq!(
        f.error("gt.jsonl", Gt, &second_line(r#"{"token": "a",}"#)),
        "gt.jsonl:2:15: trailing comma"
    );
    assert_eq!(
        f.error("gt.jsonl", Gt, &second_line(r#"{token: "a"}"#)),
        "gt.jsonl:2:2: key must be a string"
    );
}

/// Regression: a parser error just after a multi-byte character put the position inside
/// that character, and looking for a NaN token there sliced a `str` off a char boundary.
#[test]
fn error_position_inside_a_multibyte_character_does_not_panic() {
    let f = Files::new();
    assert_eq!(
        f.error("gt.jsonl", Gt, "{\"token\": \"é"),
        "gt.jsonl:1:13: token: EOF while parsing a string (the scene ends early: in JSON Lines each scene is one whole line)"
    );
    assert_eq!(
        f.error("gt.jsonl", Gt, "{\"token\": \"a\", \"lanes\": [é]}"),
        "gt.jsonl:1:26: lanes[0]: expected value"
    );
}

#[test]
fn io_and_encoding_errors() {
    let f = Files::new();
    let missing = f
        .read("nope.jsonl", Gt)
        .map_err(|e| f.strip(&e.to_string()));
    assert!(
        missing
            .as_ref()
            .is_err_and(|m| m.starts_with("nope.jsonl: cannot read: ")),
        "{missing:?}"
    );
    let mut bytes = second_line(r#"{"token": "caf"#).into_bytes();
    bytes.truncate(bytes.len() - 1);
    bytes.extend_from_slice(b"\xe9\"}\n");
    f.write("latin1.jsonl", &bytes);
    let e = f
        .read("latin1.jsonl", Gt)
        .map_err(|e| f.strip(&e.to_string()));
    assert_eq!(
        e.map(|o| o.scenes.len()),
        Err("latin1.jsonl:2:15: invalid UTF-8 (scene files are UTF-8 text)".to_owned())
    );
    let dir = f.read("", Gt).map_err(|e| e.to_string());
    assert!(dir.is_err_and(|m| m.contains("cannot read")));
}
