//! Writing: canonical JSON Lines, exact round trips, atomic replacement.

use std::f64::consts::PI;

use crate::common::Files;
use proptest::prelude::*;
use scene::SceneKind::{GroundTruth as Gt, Prediction as Pred};
use scene::{
    Centerline, ClassList, LaneGraph, Object, ReadOptions, Scene, SceneError, read_scenes,
    write_scenes,
};

fn example(scored: bool) -> Scene {
    let s = |x: f64| scored.then_some(x);
    Scene {
        token: "tok \"quoted\" \\ é ✓".into(),
        lanes: LaneGraph {
            lanes: vec![
                Centerline {
                    points: vec![[-1.8, 2.0], [-1.7, 20.0], [-1.5, 41.0]],
                    score: s(0.91),
                },
                Centerline {
                    points: vec![[-1.5, 41.0], [0.1, 45.0], [3.0, 49.9]],
                    score: s(0.3),
                },
            ],
            edges: vec![[0, 1]],
            association: scored.then(|| vec![0.02, 0.88, 0.01, 0.03]),
        },
        objects: vec![Object {
            class: "bicycle".into(),
            center: [3.5, 14.0],
            length: 1.9,
            width: 0.6,
            yaw: 0.1 + 0.2,
            score: s(0.8),
        }],
        visibility: (!scored).then(|| "masks/abc.png".to_owned()),
        semantic: None,
    }
}

#[test]
fn round_trip_ground_truth_and_predictions() {
    let f = Files::new();
    let classes = ClassList::paper();
    for (kind, scored) in [(Gt, false), (Pred, true)] {
        let mut second = example(scored);
        second.token = "second".into();
        second.lanes = LaneGraph::default();
        let scenes = vec![example(scored), second, Scene::new("empty")];
        let p = f.path("out.jsonl");
        write_scenes(&p, &scenes)
            .map_err(|e| e.to_string())
            .unwrap_or_else(|e| panic!("{e}"));
        let back = read_scenes(
            &p,
            &ReadOptions {
                kind,
                classes: &classes,
            },
        );
        let back = back
            .map_err(|e| e.to_string())
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back.scenes, scenes);
        assert!(back.warnings.is_empty());
        let text = std::fs::read_to_string(&p).unwrap_or_default();
        assert_eq!(text.lines().count(), 3);
        assert!(text.ends_with("}\n"));
    }
    assert_eq!(f.listing(), vec!["out.jsonl"]);
}

#[test]
fn the_writer_refuses_scenes_the_reader_would_refuse() {
    let f = Files::new();
    let p = f.path("out.jsonl");
    write_scenes(&p, &[example(true)])
        .map_err(|e| e.to_string())
        .unwrap_or_else(|e| panic!("{e}"));
    let before = std::fs::read(&p).unwrap_or_default();

    let mut nan = example(true);
    nan.lanes.lanes[1].points[2][0] = f64::NAN;
    let mut dup = vec![example(true), example(true)];
    dup[1].objects[0].yaw = 0.0;
    let mut yaw = example(true);
    yaw.objects[0].yaw = PI;
    let cases = [
        (
            vec![example(true), nan],
            "out.jsonl: scene 1 (token \"tok \\\"quoted\\\" \\\\ é ✓\"): lanes[1].points[2][0]: expected a finite number, found NaN; nothing written",
        ),
        (
            dup,
            "out.jsonl: scene 1 (token \"tok \\\"quoted\\\" \\\\ é ✓\"): token: duplicate token \"tok \\\"quoted\\\" \\\\ é ✓\" (first in scene 0); nothing written",
        ),
        (
            vec![yaw],
            "out.jsonl: scene 0 (token \"tok \\\"quoted\\\" \\\\ é ✓\"): objects[0].yaw: expected radians in [0, pi), found 3.141592653589793; nothing written",
        ),
    ];
    for (scenes, expected) in cases {
        let e = write_scenes(&p, &scenes);
        assert!(matches!(e, Err(SceneError::Unwritable { .. })));
        assert_eq!(
            e.map_err(|e| f.strip(&e.to_string())),
            Err(expected.to_owned())
        );
        assert_eq!(
            std::fs::read(&p).unwrap_or_default(),
            before,
            "the old file is intact"
        );
    }
    assert_eq!(f.listing(), vec!["out.jsonl"], "no temporary file is left");
}

#[test]
fn a_failed_rename_leaves_no_temporary_file() {
    let f = Files::new();
    // The target is a non-empty directory: the rename fails after the data were written.
    let target = f.path("taken");
    std::fs::create_dir(&target).unwrap_or_default();
    std::fs::write(target.join("keep"), "x").unwrap_or_default();
    let e = write_scenes(&target, &[example(true)]);
    assert!(matches!(e, Err(SceneError::Write { .. })), "{e:?}");
    let msg = e
        .map_err(|e| f.strip(&e.to_string()))
        .err()
        .unwrap_or_default();
    assert!(msg.starts_with("taken: cannot write: "), "{msg}");
    assert_eq!(f.listing(), vec!["taken"]);
    assert_eq!(
        std::fs::read_to_string(target.join("keep")).unwrap_or_default(),
        "x"
    );
}

#[test]
fn a_missing_directory_is_named() {
    let f = Files::new();
    let e = write_scenes(&f.path("no/such/dir/out.jsonl"), &[]);
    let msg = e
        .map_err(|e| f.strip(&e.to_string()))
        .err()
        .unwrap_or_default();
    assert!(
        msg.starts_with("no/such/dir/out.jsonl: cannot write: "),
        "{msg}"
    );
}

#[test]
fn writing_nothing_makes_an_empty_file() {
    let f = Files::new();
    let p = f.path("empty.jsonl");
    write_scenes(&p, &[])
        .map_err(|e| e.to_string())
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(std::fs::read(&p).unwrap_or_default(), b"");
    let o = f.read("empty.jsonl", Gt).map_err(|e| e.to_string());
    assert_eq!(o.map(|o| o.scenes.len()), Ok(0));
}

#[cfg(unix)]
#[test]
fn written_files_get_ordinary_permissions() {
    use std::os::unix::fs::PermissionsExt;
    let f = Files::new();
    let plain = f.write("plain", "x");
    let p = f.path("out.jsonl");
    write_scenes(&p, &[example(true)])
        .map_err(|e| e.to_string())
        .unwrap_or_else(|e| panic!("{e}"));
    let mode = |p: &std::path::Path| {
        std::fs::metadata(p)
            .map(|m| m.permissions().mode() & 0o777)
            .unwrap_or(0)
    };
    assert_eq!(mode(&p), mode(&plain));
}

// ---------------------------------------------------------------------------------------
// Property: whatever valid scenes are written, reading gives them back exactly.

fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![
        -60.0..60.0f64,
        prop::num::f64::NORMAL | prop::num::f64::SUBNORMAL | prop::num::f64::ZERO,
    ]
}

fn arb_scene(scored: bool) -> impl Strategy<Value = Scene> {
    (0usize..6, 2usize..5).prop_flat_map(move |(n, degree)| {
        let lanes = prop::collection::vec(
            (
                prop::collection::vec([finite(), finite()], degree),
                0.0..=1.0f64,
            ),
            n,
        );
        let edges = prop::collection::vec((0..n.max(1), 0..n.max(1)), 0..8);
        let association = prop::option::of(prop::collection::vec(0.0..=1.0f64, n * n));
        let objects = prop::collection::vec(
            (
                0usize..6,
                [finite(), finite()],
                1e-6..200.0f64,
                1e-6..200.0f64,
                0.0..PI,
                0.0..=1.0f64,
            ),
            0..4,
        );
        let token = "\\PC{1,12}";
        (lanes, edges, association, objects, token).prop_map(
            move |(lanes, edges, association, objects, token)| {
                let classes = ClassList::paper();
                let mut seen = std::collections::HashSet::new();
                Scene {
                    token,
                    lanes: LaneGraph {
                        lanes: lanes
                            .into_iter()
                            .map(|(points, s)| Centerline {
                                points,
                                score: scored.then_some(s),
                            })
                            .collect(),
                        edges: edges
                            .into_iter()
                            .filter(|(i, j)| i != j && *i < n && *j < n)
                            .map(|(i, j)| [i, j])
                            .filter(|e| seen.insert(*e))
                            .collect(),
                        association: if scored { association } else { None },
                    },
                    objects: objects
                        .into_iter()
                        .map(|(c, center, length, width, yaw, s)| Object {
                            class: classes.names()[c].clone(),
                            center,
                            length,
                            width,
                            yaw,
                            score: scored.then_some(s),
                        })
                        .collect(),
                    visibility: None,
                    semantic: None,
                }
            },
        )
    })
}

fn arb_file(scored: bool) -> impl Strategy<Value = Vec<Scene>> {
    prop::collection::vec(arb_scene(scored), 0..5).prop_map(|mut scenes| {
        for (k, s) in scenes.iter_mut().enumerate() {
            s.token = format!("{k}:{}", s.token);
        }
        scenes
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn write_then_read_is_the_identity(pred in arb_file(true), gt in arb_file(false)) {
        let f = Files::new();
        let classes = ClassList::paper();
        for (kind, scenes) in [(Pred, &pred), (Gt, &gt)] {
            let p = f.path("s.jsonl");
            let written = write_scenes(&p, scenes).map_err(|e| e.to_string());
            prop_assert_eq!(written, Ok(()));
            let back = read_scenes(&p, &ReadOptions { kind, classes: &classes }).map_err(|e| e.to_string());
            prop_assert_eq!(back.map(|o| (o.scenes, o.warnings)), Ok((scenes.clone(), vec![])));
        }
    }

    #[test]
    fn canonical_value_reads_back(scene in arb_scene(true)) {
        let classes = ClassList::paper();
        let text = scene::to_json_value(&scene).to_string();
        let back = scene::parse_scene(&text, &scene::Source::new("v.json", 1), &ReadOptions::prediction(&classes))
            .map_err(|e| e.to_string());
        prop_assert_eq!(back.map(|(s, w)| (s, w.len())), Ok((scene, 0)));
    }
}
