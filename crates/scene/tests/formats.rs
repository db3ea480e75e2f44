//! File layouts: JSON Lines, one scene, an array of scenes, detected by content.

use crate::common::{Files, lane};
use scene::SceneKind::{GroundTruth as Gt, Prediction as Pred};
use scene::{ClassList, ReadOptions, Source, parse_scene};

fn tokens(o: &scene::ReadOutcome) -> Vec<&str> {
    o.scenes.iter().map(|s| s.token.as_str()).collect()
}

#[test]
fn empty_files_hold_no_scenes() {
    let f = Files::new();
    for (name, text) in [
        ("a.jsonl", ""),
        ("b.jsonl", "\n \n\t\n"),
        ("c.json", "  "),
        ("d.json", "[]"),
        ("e.json", " [ ]\n"),
    ] {
        let o = f.ok(name, Gt, text);
        assert!(o.scenes.is_empty() && o.warnings.is_empty(), "{name}");
    }
}

#[test]
fn json_lines_skip_blank_lines_and_keep_line_numbers() {
    let f = Files::new();
    let text = "\n{\"token\": \"a\"}\r\n   \r\n{\"token\": \"b\"}\n\n{\"token\": \"c\", \"edges\": [[0, 1]]}\n";
    assert_eq!(
        f.error("gt.jsonl", Gt, text),
        "gt.jsonl:6: edges[0]: lane index 0 out of range (the scene has 0 lanes)"
    );
    let o = f.ok("gt.jsonl", Gt, &text.replace(", \"edges\": [[0, 1]]", ""));
    assert_eq!(tokens(&o), vec!["a", "b", "c"]);
}

#[test]
fn a_json_file_may_hold_one_pretty_printed_scene() {
    let f = Files::new();
    let text = format!(
        "{{\n  \"token\": \"a\",\n  \"lanes\": [\n    {},\n    {}\n  ],\n  \"edges\": [[0, 1]]\n}}\n",
        lane(3),
        lane(3)
    );
    let o = f.ok("one.json", Gt, &text);
    assert_eq!(tokens(&o), vec!["a"]);
    assert_eq!(o.scenes[0].lanes.edges, vec![[0, 1]]);
    // Errors give the line inside the pretty-printed scene.
    let bad = text.replace("[0.5, 11]", "[0.5, \"x\"]");
    assert_eq!(
        f.error("one.json", Gt, &bad),
        "one.json:4:35: lanes[0].points[1][1]: invalid type: string \"x\", expected a number"
    );
    // Rules checked after parsing name the scene's first line.
    let bad = format!("\n\n{}", text.replace("[[0, 1]]", "[[0, 2]]"));
    assert_eq!(
        f.error("one.json", Gt, &bad),
        "one.json:3: edges[0]: lane index 2 out of range (the scene has 2 lanes)"
    );
    // A second scene after the first is not JSON.
    let two = format!("{text}{{\"token\": \"b\"}}\n");
    assert_eq!(
        f.error("one.json", Gt, &two),
        "one.json:9:1: trailing characters (a .json file holds one scene or an array of scenes; for one scene per line use JSON Lines, .jsonl)"
    );
}

#[test]
fn arrays_of_scenes_name_element_and_line() {
    let f = Files::new();
    let text = format!(
        "[\n  {{\"token\": \"a\"}},\n  {{\"token\": \"b\",\n   \"lanes\": [{}]}},\n  {{\"token\": \"c\"}}\n]\n",
        lane(2)
    );
    let o = f.ok("all.json", Gt, &text);
    assert_eq!(tokens(&o), vec!["a", "b", "c"]);
    let bad = text.replace("[0.5, 11]", "[0.5, NaN]");
    assert_eq!(
        f.error("all.json", Gt, &bad),
        "all.json:4:42: [1].lanes[0].points[1][1]: expected a finite number, found NaN (NaN and Infinity are not valid JSON; write finite numbers)"
    );
    let bad = text.replace(
        "{\"token\": \"c\"}",
        "{\"token\": \"c\", \"edges\": [[0, 0]]}",
    );
    assert_eq!(
        f.error("all.json", Gt, &bad),
        "all.json:5: [2].edges[0]: lane index 0 out of range (the scene has 0 lanes)"
    );
    assert_eq!(
        f.error(
            "all.json",
            Gt,
            "[{\"token\": \"a\"},\n {\"token\": \"b\"},]"
        ),
        "all.json:2:17: trailing comma"
    );
    assert_eq!(
        f.error("all.json", Gt, "[{\"token\": \"a\"},\n {\"token\": \"b\"}"),
        "all.json:2:15: EOF while parsing a list"
    );
    assert_eq!(
        f.error("all.json", Gt, "[{\"token\": \"a\"}] x"),
        "all.json:1:18: trailing characters"
    );
    assert_eq!(
        f.error("all.json", Gt, "[{\"token\": \"a\"}, 3]"),
        "all.json:1:18: [1]: invalid type: integer `3`, expected a scene object {\"token\": ..., \"lanes\": [...], \"edges\": [...], \"objects\": [...]}"
    );
    // Unknown fields in an array of predictions are named with the element.
    let o = f.ok(
        "pred.json",
        Pred,
        "[{\"token\": \"a\"}, {\"token\": \"b\", \"x\": 1}]",
    );
    assert_eq!(
        o.warnings,
        vec![
            "pred.json:1: [1].x: unknown field, ignored (known: token, lanes, edges, association, objects, semantic)"
        ]
    );
}

#[test]
fn layout_is_detected_by_content_not_extension() {
    let f = Files::new();
    // JSON Lines in a .json file, an array in a .jsonl file, and no extension at all.
    let lines = "{\"token\": \"a\"}\n{\"token\": \"b\"}\n";
    assert_eq!(tokens(&f.ok("lines.json", Gt, lines)), vec!["a", "b"]);
    assert_eq!(tokens(&f.ok("noext", Gt, lines)), vec!["a", "b"]);
    let array = "[{\"token\": \"a\"}, {\"token\": \"b\"}]";
    assert_eq!(tokens(&f.ok("array.jsonl", Gt, array)), vec!["a", "b"]);
    let pretty = "{\n \"token\": \"p\"\n}\n";
    assert_eq!(tokens(&f.ok("pretty.txt", Gt, pretty)), vec!["p"]);
    // A .jsonl file is read line by line even when its first line is incomplete, so the
    // error is on that line.
    assert_eq!(
        f.error("cut.jsonl", Gt, "{\"token\": \"a\",\n{\"token\": \"b\"}\n"),
        "cut.jsonl:1:14: EOF while parsing a value (the scene ends early: in JSON Lines each scene is one whole line)"
    );
}

#[test]
fn byte_order_mark_is_tolerated() {
    let f = Files::new();
    let o = f.ok("bom.jsonl", Gt, "\u{feff}{\"token\": \"a\"}\n");
    assert_eq!(tokens(&o), vec!["a"]);
    assert_eq!(
        f.error("bom.jsonl", Gt, "\u{feff}{\"token\": 1}\n"),
        "bom.jsonl:1:14: token: invalid type: integer `1`, expected a token (a string)"
    );
}

#[test]
fn parse_scene_uses_its_source() {
    let classes = ClassList::paper();
    let opts = ReadOptions::prediction(&classes);
    let (scene, warnings) = parse_scene(
        r#"{"token": "t", "lanes": [{"points": [[0, 1], [0, 2]], "score": 0.5, "extra": 1}]}"#,
        &Source::new("pred.jsonl", 12),
        &opts,
    )
    .map_err(|e| e.to_string())
    .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(scene.lanes.lanes[0].score, Some(0.5));
    assert_eq!(
        warnings,
        vec!["pred.jsonl:12: lanes[0].extra: unknown field, ignored (known: points, score)"]
    );
    let mut source = Source::new("pred.json", 3);
    source.column = 5;
    source.element = Some(7);
    let e = parse_scene(r#"{"token": 1}"#, &source, &opts).map(|_| ());
    assert_eq!(
        e.map_err(|e| e.to_string()),
        Err(
            "pred.json:3:15: [7].token: invalid type: integer `1`, expected a token (a string)"
                .to_owned()
        )
    );
}

/// Large files are parsed on several threads; the error reported is still the first in
/// file order, whether it is found while parsing or while checking tokens.
#[test]
fn large_files_report_the_first_error_in_file_order() {
    let f = Files::new();
    let n = 3000;
    let mut lines: Vec<String> = (0..n)
        .map(|k| format!("{{\"token\": \"s{k}\", \"lanes\": [{}]}}", lane(3)))
        .collect();
    let o = f.ok("big.jsonl", Gt, &lines.join("\n"));
    assert_eq!(o.scenes.len(), n);
    assert!(
        o.scenes
            .iter()
            .enumerate()
            .all(|(k, s)| s.token == format!("s{k}"))
    );

    lines[2500] = "{\"token\": 1}".to_owned();
    lines[2900] = "{\"token\": 2}".to_owned();
    assert_eq!(
        f.error("big.jsonl", Gt, &lines.join("\n")),
        "big.jsonl:2501:11: token: invalid type: integer `1`, expected a token (a string)"
    );
    lines[1200] = "{\"token\": \"s3\"}".to_owned();
    assert_eq!(
        f.error("big.jsonl", Gt, &lines.join("\n")),
        "big.jsonl:1201: token: duplicate token \"s3\" (first on line 4)"
    );
    lines[100] = "{\"token\": 3}".to_owned();
    assert_eq!(
        f.error("big.jsonl", Gt, &lines.join("\n")),
        "big.jsonl:101:11: token: invalid type: integer `3`, expected a token (a string)"
    );
}

mod robustness {
    use proptest::prelude::*;
    use scene::{ClassList, ReadOptions, SceneKind, read_scenes_from_str};
    use std::path::Path;

    const VALID: &str = "[{\"token\": \"é1\", \"lanes\": [{\"points\": [[0.5, 1], [0.5, 11]], \"score\": 0.5}, {\"points\": [[1, 2], [3, 4]]}],\n \"edges\": [[0, 1]], \"association\": [[0, 1], [0.5, 0]],\n \"objects\": [{\"class\": \"car\", \"center\": [3.5, 14.0], \"length\": 4.6, \"width\": 1.9, \"yaw\": 1.52, \"x\": \"✓\"}]},\n{\"token\": \"b\", \"visibility\": \"m.png\"}]\n";

    fn read_all_ways(text: &str) {
        let classes = ClassList::paper();
        for kind in [SceneKind::GroundTruth, SceneKind::Prediction] {
            for name in ["f.jsonl", "f.json"] {
                let _ = read_scenes_from_str(
                    text,
                    Path::new(name),
                    &ReadOptions {
                        kind,
                        classes: &classes,
                    },
                );
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]

        #[test]
        fn arbitrary_text_never_panics(text in "\\PC{0,80}") {
            read_all_ways(&text);
        }

        #[test]
        fn damaged_files_never_panic(cut in 0..VALID.len(), insert in "[\\[\\]{}\",:0-9eNa é✓\n-]{0,3}", keep_tail in any::<bool>()) {
            let mut at = cut;
            while !VALID.is_char_boundary(at) {
                at -= 1;
            }
            let tail = if keep_tail { &VALID[at..] } else { "" };
            let text = format!("{}{insert}{tail}", &VALID[..at]);
            read_all_ways(&text);
            read_all_ways(&text.replacen('[', "", 1));
        }
    }
}
