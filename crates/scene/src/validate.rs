//! The rules a scene must follow, checked on the typed scene (after parsing, before
//! writing, or on request through [`validate`]).

use std::f64::consts::PI;

use crate::error::{Violation, num};
use crate::read::{ReadOptions, SceneKind};
use crate::semantic::SemanticRef;
use crate::types::{ClassList, Scene};

/// Which rules apply: the kind-specific ones only with a kind, the class check only with a
/// class list. With neither, only the structural rules (what every readable file obeys).
#[derive(Clone, Copy)]
pub(crate) struct Rules<'a> {
    pub kind: Option<SceneKind>,
    pub classes: Option<&'a ClassList>,
}

/// What a warning is about, so that a reader can count them per file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) enum NoteKind {
    DuplicateEdge,
    VisibilityInPrediction,
}

/// A warning: accepted, but worth telling.
#[derive(Clone, Debug)]
pub(crate) struct Note {
    pub kind: NoteKind,
    pub field: String,
    pub message: String,
}

/// Checks `scene` against the rules of `opts` (kind and class list) and returns its
/// warnings as `field: message` strings.
///
/// The rules: a non-empty token; every lane has at least 2 control points and all lanes
/// the same number; all numbers finite; scores in [0, 1] (predictions only); edges name
/// existing lanes, no self-edges, no duplicates (a warning in predictions); the
/// association (predictions only) is N × N with entries in [0, 1]; classes known; object
/// length and width > 0 (a width above the length is fine and kept); yaw in [0, pi);
/// `visibility` non-empty (ground truth; ignored with a warning in predictions);
/// `semantic` (predictions only) with a non-empty path and known, distinct classes (its PNG
/// is checked by the reader, which knows the file's directory).
/// Token uniqueness is a property of a file and is checked by [`crate::read_scenes`].
pub fn validate(scene: &Scene, opts: &ReadOptions<'_>) -> Result<Vec<String>, Violation> {
    let mut notes = Vec::new();
    check(
        scene,
        Rules {
            kind: Some(opts.kind),
            classes: Some(opts.classes),
        },
        &mut notes,
    )?;
    Ok(notes
        .into_iter()
        .map(|n| Violation::new(n.field, n.message).to_string())
        .collect())
}

fn finite(x: f64, field: impl FnOnce() -> String) -> Result<(), Violation> {
    if x.is_finite() {
        Ok(())
    } else {
        Err(Violation::new(
            field(),
            format!("expected a finite number, found {}", num(x)),
        ))
    }
}

fn score(
    s: Option<f64>,
    kind: Option<SceneKind>,
    field: impl Fn() -> String,
) -> Result<(), Violation> {
    let Some(s) = s else { return Ok(()) };
    if kind == Some(SceneKind::GroundTruth) {
        return Err(Violation::new(
            field(),
            "unexpected score: ground truth has no scores",
        ));
    }
    finite(s, &field)?;
    if !(0.0..=1.0).contains(&s) {
        return Err(Violation::new(
            field(),
            format!("expected a score in [0, 1], found {}", num(s)),
        ));
    }
    Ok(())
}

pub(crate) fn check(
    scene: &Scene,
    rules: Rules<'_>,
    notes: &mut Vec<Note>,
) -> Result<(), Violation> {
    if scene.token.is_empty() {
        return Err(Violation::new("token", "expected a non-empty token"));
    }
    let graph = &scene.lanes;
    let n = graph.lanes.len();
    let degree = graph.lanes.first().map(|l| l.points.len());
    for (i, lane) in graph.lanes.iter().enumerate() {
        let np = lane.points.len();
        if np < 2 {
            return Err(Violation::new(
                format!("lanes[{i}].points"),
                format!("expected at least 2 control points, found {np}"),
            ));
        }
        if let Some(d) = degree
            && np != d
        {
            return Err(Violation::new(
                format!("lanes[{i}].points"),
                format!(
                    "expected {d} control points like lanes[0] (all lanes of a scene have the same number), found {np}"
                ),
            ));
        }
        for (k, p) in lane.points.iter().enumerate() {
            for (c, &x) in p.iter().enumerate() {
                finite(x, || format!("lanes[{i}].points[{k}][{c}]"))?;
            }
        }
        score(lane.score, rules.kind, || format!("lanes[{i}].score"))?;
    }

    for (e, &[a, b]) in graph.edges.iter().enumerate() {
        for idx in [a, b] {
            if idx >= n {
                let lanes = if n == 1 { "lane" } else { "lanes" };
                return Err(Violation::new(
                    format!("edges[{e}]"),
                    format!("lane index {idx} out of range (the scene has {n} {lanes})"),
                ));
            }
        }
        // A predicted self-edge is the lane's association with itself, which protocol
        // stsu-v1 scores (as the reference code does); ground truth never has one.
        if a == b && rules.kind != Some(SceneKind::Prediction) {
            return Err(Violation::new(
                format!("edges[{e}]"),
                format!("self-edge [{a}, {a}] (a lane cannot follow itself)"),
            ));
        }
    }
    check_duplicate_edges(&graph.edges, rules.kind, notes)?;

    if let Some(assoc) = &graph.association {
        if rules.kind == Some(SceneKind::GroundTruth) {
            return Err(Violation::new(
                "association",
                "unexpected association: ground truth has no association probabilities (use edges)",
            ));
        }
        if assoc.len() != n * n {
            return Err(Violation::new(
                "association",
                format!(
                    "expected {n} x {n} = {} probabilities (one row per lane), found {}",
                    n * n,
                    assoc.len()
                ),
            ));
        }
        for (k, &p) in assoc.iter().enumerate() {
            let field = || format!("association[{}][{}]", k / n, k % n);
            finite(p, field)?;
            if !(0.0..=1.0).contains(&p) {
                return Err(Violation::new(
                    field(),
                    format!("expected a probability in [0, 1], found {}", num(p)),
                ));
            }
        }
    }

    for (i, o) in scene.objects.iter().enumerate() {
        if let Some(classes) = rules.classes
            && classes.index_of(&o.class).is_none()
        {
            return Err(Violation::new(
                format!("objects[{i}].class"),
                unknown_class(classes, &o.class),
            ));
        }
        for (c, &x) in o.center.iter().enumerate() {
            finite(x, || format!("objects[{i}].center[{c}]"))?;
        }
        for (name, x) in [("length", o.length), ("width", o.width)] {
            finite(x, || format!("objects[{i}].{name}"))?;
            if x <= 0.0 {
                return Err(Violation::new(
                    format!("objects[{i}].{name}"),
                    format!("expected a {name} > 0 (metres), found {}", num(x)),
                ));
            }
        }
        finite(o.yaw, || format!("objects[{i}].yaw"))?;
        if !(0.0..PI).contains(&o.yaw) {
            return Err(Violation::new(
                format!("objects[{i}].yaw"),
                format!("expected radians in [0, pi), found {}", num(o.yaw)),
            ));
        }
        score(o.score, rules.kind, || format!("objects[{i}].score"))?;
    }

    if let Some(v) = &scene.visibility {
        if rules.kind == Some(SceneKind::Prediction) {
            notes.push(Note {
                kind: NoteKind::VisibilityInPrediction,
                field: "visibility".to_owned(),
                message: "visibility masks belong to the ground truth; ignored".to_owned(),
            });
        } else if v.is_empty() {
            return Err(Violation::new(
                "visibility",
                "expected a non-empty path of a PNG mask",
            ));
        }
    }
    if let Some(m) = &scene.semantic {
        check_semantic(m, rules)?;
    }
    Ok(())
}

/// `unknown class "tram" (known: car, bus)`.
fn unknown_class(classes: &ClassList, name: &str) -> String {
    let known = if classes.is_empty() {
        "the class list is empty".to_owned()
    } else {
        format!("known: {}", classes.names().join(", "))
    };
    format!("unknown class {name:?} ({known})")
}

/// The semantic map reference: predictions only, a non-empty path, at least one class,
/// known classes (with a class list), none twice.
fn check_semantic(m: &SemanticRef, rules: Rules<'_>) -> Result<(), Violation> {
    if rules.kind == Some(SceneKind::GroundTruth) {
        return Err(Violation::new(
            "semantic",
            "unexpected semantic map: it belongs to predictions (the refinement net's output)",
        ));
    }
    if m.path.is_empty() {
        return Err(Violation::new(
            "semantic.path",
            "expected a non-empty path of a PNG",
        ));
    }
    if m.classes.is_empty() {
        return Err(Violation::new(
            "semantic.classes",
            "expected at least one class (one per plane of the PNG)",
        ));
    }
    for (i, name) in m.classes.iter().enumerate() {
        if let Some(list) = rules.classes
            && list.index_of(name).is_none()
        {
            return Err(Violation::new(
                format!("semantic.classes[{i}]"),
                unknown_class(list, name),
            ));
        }
        if let Some(first) = m.classes[..i].iter().position(|n| n == name) {
            return Err(Violation::new(
                format!("semantic.classes[{i}]"),
                format!("class {name:?} appears twice (first at semantic.classes[{first}])"),
            ));
        }
    }
    Ok(())
}

/// Duplicate edges: an error in ground truth (and when no kind is given), a warning per
/// repetition in predictions.
fn check_duplicate_edges(
    edges: &[[usize; 2]],
    kind: Option<SceneKind>,
    notes: &mut Vec<Note>,
) -> Result<(), Violation> {
    if edges.len() < 2 {
        return Ok(());
    }
    let mut sorted: Vec<([usize; 2], usize)> = edges.iter().copied().zip(0..).collect();
    sorted.sort_unstable();
    // (repetition index, first index), in file order.
    let mut dups: Vec<(usize, usize)> = Vec::new();
    let mut g = 0;
    while g < sorted.len() {
        let mut h = g + 1;
        while h < sorted.len() && sorted[h].0 == sorted[g].0 {
            dups.push((sorted[h].1, sorted[g].1));
            h += 1;
        }
        g = h;
    }
    if dups.is_empty() {
        return Ok(());
    }
    dups.sort_unstable();
    if kind != Some(SceneKind::Prediction) {
        let (e, first) = dups[0];
        let [a, b] = edges[e];
        return Err(Violation::new(
            format!("edges[{e}]"),
            format!("duplicate edge [{a}, {b}] (first at edges[{first}])"),
        ));
    }
    for (e, first) in dups {
        let [a, b] = edges[e];
        notes.push(Note {
            kind: NoteKind::DuplicateEdge,
            field: format!("edges[{e}]"),
            message: format!("duplicate edge [{a}, {b}] (first at edges[{first}]), dropped"),
        });
    }
    Ok(())
}

/// Removes repeated edges, keeping the first of each.
pub(crate) fn dedup_edges(edges: &mut Vec<[usize; 2]>) {
    let mut seen = std::collections::HashSet::with_capacity(edges.len());
    edges.retain(|e| seen.insert(*e));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::{Centerline, LaneGraph, Object};

    fn lane(points: &[[f64; 2]], score: Option<f64>) -> Centerline {
        Centerline {
            points: points.to_vec(),
            score,
        }
    }

    fn base() -> Scene {
        Scene {
            token: "t".into(),
            lanes: LaneGraph {
                lanes: vec![
                    lane(&[[0.0, 1.0], [0.0, 10.0], [0.0, 20.0]], None),
                    lane(&[[0.0, 20.0], [1.0, 30.0], [2.0, 40.0]], None),
                ],
                edges: vec![[0, 1]],
                association: None,
            },
            objects: vec![Object {
                class: "car".into(),
                center: [1.0, 10.0],
                length: 4.5,
                width: 1.8,
                yaw: 1.5,
                score: None,
            }],
            visibility: Some("m.png".into()),
            semantic: None,
        }
    }

    fn gt(scene: &Scene) -> Result<Vec<String>, String> {
        let classes = ClassList::paper();
        validate(scene, &ReadOptions::ground_truth(&classes)).map_err(|v| v.to_string())
    }

    fn pred(scene: &Scene) -> Result<Vec<String>, String> {
        let classes = ClassList::paper();
        validate(scene, &ReadOptions::prediction(&classes)).map_err(|v| v.to_string())
    }

    #[test]
    fn a_valid_scene_passes() {
        assert_eq!(gt(&base()), Ok(vec![]));
        let mut p = base();
        p.visibility = None;
        p.lanes.association = Some(vec![0.0, 1.0, 0.5, 0.0]);
        p.lanes.lanes[0].score = Some(1.0);
        p.objects[0].score = Some(0.0);
        assert_eq!(pred(&p), Ok(vec![]));
    }

    #[test]
    fn width_above_length_is_kept() {
        let mut s = base();
        s.objects[0].width = 9.0;
        assert_eq!(gt(&s), Ok(vec![]));
    }

    #[test]
    fn each_rule_names_its_field() {
        type Edit = Box<dyn Fn(&mut Scene)>;
        let cases: Vec<(Edit, &str)> = vec![
            (
                Box::new(|s| s.token.clear()),
                "token: expected a non-empty token",
            ),
            (
                Box::new(|s| s.lanes.lanes[1].points.truncate(1)),
                "lanes[1].points: expected at least 2 control points, found 1",
            ),
            (
                Box::new(|s| s.lanes.lanes[1].points.push([0.0, 0.0])),
                "lanes[1].points: expected 3 control points like lanes[0] (all lanes of a scene have the same number), found 4",
            ),
            (
                Box::new(|s| s.lanes.lanes[1].points[2][1] = f64::NAN),
                "lanes[1].points[2][1]: expected a finite number, found NaN",
            ),
            (
                Box::new(|s| s.lanes.edges.push([1, 5])),
                "edges[1]: lane index 5 out of range (the scene has 2 lanes)",
            ),
            (
                Box::new(|s| s.lanes.edges.push([1, 1])),
                "edges[1]: self-edge [1, 1] (a lane cannot follow itself)",
            ),
            (
                Box::new(|s| s.lanes.edges.extend([[1, 0], [0, 1]])),
                "edges[2]: duplicate edge [0, 1] (first at edges[0])",
            ),
            (
                Box::new(|s| s.lanes.lanes[0].score = Some(0.5)),
                "lanes[0].score: unexpected score: ground truth has no scores",
            ),
            (
                Box::new(|s| s.lanes.association = Some(vec![0.0; 4])),
                "association: unexpected association: ground truth has no association probabilities (use edges)",
            ),
            (
                Box::new(|s| s.objects[0].class = "tram".into()),
                "objects[0].class: unknown class \"tram\" (known: car, truck, bus, pedestrian, motorcycle, bicycle)",
            ),
            (
                Box::new(|s| s.objects[0].center[0] = f64::INFINITY),
                "objects[0].center[0]: expected a finite number, found Infinity",
            ),
            (
                Box::new(|s| s.objects[0].length = 0.0),
                "objects[0].length: expected a length > 0 (metres), found 0.0",
            ),
            (
                Box::new(|s| s.objects[0].width = -1.0),
                "objects[0].width: expected a width > 0 (metres), found -1.0",
            ),
            (
                Box::new(|s| s.objects[0].yaw = PI),
                "objects[0].yaw: expected radians in [0, pi), found 3.141592653589793",
            ),
            (
                Box::new(|s| s.objects[0].yaw = -0.1),
                "objects[0].yaw: expected radians in [0, pi), found -0.1",
            ),
            (
                Box::new(|s| s.objects[0].score = Some(0.5)),
                "objects[0].score: unexpected score: ground truth has no scores",
            ),
            (
                Box::new(|s| s.visibility = Some(String::new())),
                "visibility: expected a non-empty path of a PNG mask",
            ),
        ];
        for (edit, expected) in cases {
            let mut s = base();
            edit(&mut s);
            assert_eq!(gt(&s), Err(expected.to_owned()));
        }
    }

    #[test]
    fn prediction_rules() {
        let mut p = base();
        p.visibility = None;
        p.lanes.lanes[0].score = Some(1.5);
        assert_eq!(
            pred(&p),
            Err("lanes[0].score: expected a score in [0, 1], found 1.5".to_owned())
        );
        p.lanes.lanes[0].score = None;
        p.lanes.association = Some(vec![0.0; 3]);
        assert_eq!(
            pred(&p),
            Err(
                "association: expected 2 x 2 = 4 probabilities (one row per lane), found 3"
                    .to_owned()
            )
        );
        p.lanes.association = Some(vec![0.0, 0.0, 1.2, 0.0]);
        assert_eq!(
            pred(&p),
            Err("association[1][0]: expected a probability in [0, 1], found 1.2".to_owned())
        );
        p.lanes.association = None;
        p.lanes.edges = vec![[0, 1], [1, 0], [0, 1], [0, 1]];
        p.visibility = Some("m.png".into());
        assert_eq!(
            pred(&p),
            Ok(vec![
                "edges[2]: duplicate edge [0, 1] (first at edges[0]), dropped".to_owned(),
                "edges[3]: duplicate edge [0, 1] (first at edges[0]), dropped".to_owned(),
                "visibility: visibility masks belong to the ground truth; ignored".to_owned(),
            ])
        );
        let mut e = p.lanes.edges.clone();
        dedup_edges(&mut e);
        assert_eq!(e, vec![[0, 1], [1, 0]]);
    }

    #[test]
    fn empty_class_list_is_named() {
        let classes = ClassList::new(vec![]).unwrap_or_else(|_| ClassList::paper());
        let r = validate(&base(), &ReadOptions::ground_truth(&classes));
        assert_eq!(
            r.map_err(|v| v.message),
            Err("unknown class \"car\" (the class list is empty)".to_owned())
        );
    }
}
