//! `bevgraph eval` end to end on the example files of `examples/eval/`: the tables, the JSON,
//! the options, and the error messages (exit code 1 for bad input, 2 for a bad command line).

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

const EXAMPLES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/eval");
const GT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/eval/gt.jsonl");
const PRED: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../examples/eval/pred.jsonl"
);
const MASK: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../examples/eval/masks/intersection.png"
);

/// What one run of the binary did.
struct Run {
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

impl Run {
    fn ok(self) -> Run {
        assert_eq!(self.code, Some(0), "stderr:\n{}", self.stderr);
        self
    }

    /// Asserts exit code 1 and returns stderr.
    fn fails(self) -> String {
        assert_eq!(
            self.code,
            Some(1),
            "stdout:\n{}\nstderr:\n{}",
            self.stdout,
            self.stderr
        );
        assert!(self.stdout.is_empty(), "{}", self.stdout);
        self.stderr
    }
}

fn bevgraph(dir: &Path, args: &[&str]) -> Run {
    let out = Command::new(env!("CARGO_BIN_EXE_bevgraph"))
        .args(args)
        .current_dir(dir)
        .env_remove("RUST_LOG")
        .output()
        .expect("run bevgraph");
    Run {
        code: out.status.code(),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

/// A temp directory holding copies of the example files (`gt.jsonl`, `pred.jsonl`,
/// `masks/intersection.png`) that a test may edit; commands run inside it, so messages
/// name the files as `gt.jsonl`, `pred.jsonl`.
struct Dir {
    tmp: tempfile::TempDir,
}

impl Dir {
    fn new() -> Dir {
        let tmp = tempfile::tempdir().expect("temp dir");
        std::fs::create_dir(tmp.path().join("masks")).expect("masks dir");
        for (from, to) in [
            (GT, "gt.jsonl"),
            (PRED, "pred.jsonl"),
            (MASK, "masks/intersection.png"),
        ] {
            std::fs::copy(from, tmp.path().join(to)).expect("copy example");
        }
        Dir { tmp }
    }

    fn root(&self) -> &Path {
        self.tmp.path()
    }

    fn path(&self, name: &str) -> PathBuf {
        self.tmp.path().join(name)
    }

    fn read(&self, name: &str) -> String {
        std::fs::read_to_string(self.path(name)).expect("read")
    }

    fn write(&self, name: &str, text: &str) {
        std::fs::write(self.path(name), text).expect("write");
    }

    /// Replaces the one occurrence of `from` on line `line` (1-based) of `name` by `to`.
    fn edit(&self, name: &str, line: usize, from: &str, to: &str) {
        let text = self.read(name);
        let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
        let l = &mut lines[line - 1];
        assert_eq!(l.matches(from).count(), 1, "{from:?} on {name}:{line}");
        *l = l.replacen(from, to, 1);
        self.write(name, &(lines.join("\n") + "\n"));
    }

    /// Removes line `line` (1-based) of `name`.
    fn remove_line(&self, name: &str, line: usize) {
        let text = self.read(name);
        let mut lines: Vec<&str> = text.lines().collect();
        lines.remove(line - 1);
        self.write(name, &(lines.join("\n") + "\n"));
    }

    /// `bevgraph eval --gt gt.jsonl --pred pred.jsonl ARGS...` in this directory.
    fn eval(&self, args: &[&str]) -> Run {
        let mut all = vec!["eval", "--gt", "gt.jsonl", "--pred", "pred.jsonl"];
        all.extend_from_slice(args);
        bevgraph(self.root(), &all)
    }

    /// Runs `eval ARGS... --json metrics.json` and returns the metrics.
    fn metrics(&self, args: &[&str]) -> Value {
        let mut all = args.to_vec();
        all.extend_from_slice(&["--json", "metrics.json", "--quiet"]);
        let run = self.eval(&all).ok();
        assert!(
            run.stdout.is_empty(),
            "--quiet prints nothing: {}",
            run.stdout
        );
        serde_json::from_str(&self.read("metrics.json")).expect("metrics JSON")
    }
}

/// The keys of a JSON object, sorted.
fn keys(v: &Value) -> Vec<&str> {
    let mut k: Vec<&str> = v
        .as_object()
        .expect("a JSON object")
        .keys()
        .map(String::as_str)
        .collect();
    k.sort_unstable();
    k
}

/// Sorted, for comparing with [`keys`].
fn sorted(mut k: Vec<&str>) -> Vec<&str> {
    k.sort_unstable();
    k
}

fn u64s(v: &Value) -> Vec<u64> {
    v.as_array()
        .expect("an array")
        .iter()
        .map(|x| x.as_u64().expect("a count"))
        .collect()
}

fn f64_at(v: &Value, pointer: &str) -> f64 {
    v.pointer(pointer)
        .and_then(Value::as_f64)
        .unwrap_or_else(|| panic!("no number at {pointer}"))
}

fn u64_at(v: &Value, pointer: &str) -> u64 {
    v.pointer(pointer)
        .and_then(Value::as_u64)
        .unwrap_or_else(|| panic!("no count at {pointer}"))
}

/// Every number under a key that names a fraction, anywhere in the report.
fn fractions<'a>(v: &'a Value, under_fraction: bool, out: &mut Vec<(String, &'a Value)>) {
    const FRACTIONS: &[&str] = &[
        "m_precision",
        "m_recall",
        "m_f",
        "detection",
        "precision",
        "recall",
        "iou",
        "f",
        "miou",
    ];
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                let frac = under_fraction || FRACTIONS.contains(&k.as_str());
                fractions(x, frac, out);
                if frac && x.is_number() {
                    out.push((k.clone(), x));
                }
            }
        }
        Value::Array(a) => {
            for x in a {
                if under_fraction && x.is_number() {
                    out.push(("[]".into(), x));
                }
                fractions(x, under_fraction, out);
            }
        }
        _ => {}
    }
}

#[test]
fn the_examples_print_the_tables_and_write_the_metrics_json() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let out = tmp.path().join("metrics.json");
    let out_str = out.to_str().expect("UTF-8 temp path");
    let run = bevgraph(
        tmp.path(),
        &["eval", "--gt", GT, "--pred", PRED, "--json", out_str],
    )
    .ok();
    assert!(run.stderr.is_empty(), "{}", run.stderr);
    insta::assert_snapshot!("stsu_v1_table", run.stdout.replace(out_str, "[OUT]"));

    let m: Value = serde_json::from_str(&std::fs::read_to_string(&out).expect("json written"))
        .expect("valid JSON");
    assert_eq!(
        keys(&m),
        sorted(vec![
            "protocol",
            "samples",
            "skipped_no_gt",
            "lanes",
            "connectivity",
            "objects"
        ])
    );
    assert_eq!(m["protocol"], "stsu-v1");
    // Five GT samples; parking-lot has no centerline and is skipped, objects included.
    assert_eq!(
        (m["samples"].as_u64(), m["skipped_no_gt"].as_u64()),
        (Some(4), Some(1))
    );

    let lanes = &m["lanes"];
    for k in ["m_precision", "m_recall", "m_f", "detection"] {
        assert!(lanes[k].is_f64(), "lanes.{k}");
    }
    let thresholds: Vec<f64> = lanes["thresholds"]
        .as_array()
        .expect("thresholds")
        .iter()
        .filter_map(Value::as_f64)
        .collect();
    assert_eq!(
        thresholds,
        [0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07, 0.08, 0.09, 0.1]
    );
    for k in ["precision", "recall", "tp", "fp", "fn"] {
        assert_eq!(lanes[k].as_array().map(Vec::len), Some(10), "lanes.{k}");
    }
    // 25 GT lanes in the four scored samples; the intersection's left-turn connector and
    // the straight road's outer oncoming lane (its estimate scores exactly 0.3) are missed.
    assert_eq!(
        (
            u64_at(&m, "/lanes/matched_gt"),
            u64_at(&m, "/lanes/unmatched_gt")
        ),
        (23, 2)
    );
    assert!((f64_at(&m, "/lanes/detection") - 23.0 / (25.0 + 1e-3)).abs() < 1e-12);

    // Connectivity, counted by hand in examples/eval/README.md.
    let c = &m["connectivity"];
    for k in ["precision", "recall", "iou", "f"] {
        assert!(c[k].is_f64(), "connectivity.{k}");
    }
    assert_eq!(
        (c["tp"].as_u64(), c["fp"].as_u64(), c["fn"].as_u64()),
        (Some(17), Some(3), Some(3))
    );
    assert_eq!(
        (
            u64_at(c, "/tp_breakdown/edges"),
            u64_at(c, "/tp_breakdown/self_pairs"),
            u64_at(c, "/tp_breakdown/same_lane")
        ),
        (10, 7, 0)
    );
    assert_eq!(u64_at(c, "/strict/tp"), 10);
    assert!((f64_at(c, "/iou") - 17.0 / (23.0 + 1e-4)).abs() < 1e-12);

    let o = &m["objects"];
    for k in ["iou", "miou", "instance"] {
        assert!(o.get(k).is_some(), "objects.{k}");
    }
    assert_eq!(
        keys(&o["iou"]),
        sorted(vec![
            "car",
            "truck",
            "bus",
            "pedestrian",
            "motorcycle",
            "bicycle"
        ])
    );
    // Both bicycles are missed (one scores 0.25, one is taken for a pedestrian).
    assert_eq!(f64_at(o, "/iou/bicycle"), 0.0);
    let inst = &o["instance"];
    assert_eq!(u64s(&inst["tp"])[0], 13);
    assert_eq!(u64s(&inst["fp"])[0], 1); // the truck that is not there
    assert_eq!(u64s(&inst["fn"])[0], 2); // the two bicycles
    // At IoU 0.5 a matched pair below the threshold is one FP and one FN. Besides those, the
    // FPs hold the truck and, at this last threshold only (the reference code's rule), the
    // 2 surplus estimates (a third car at the intersection, a second pedestrian in the
    // curve); the FNs hold the two bicycles.
    let (fp, fn_) = (u64s(&inst["fp"]), u64s(&inst["fn"]));
    assert_eq!(fp[2] - fn_[2], 2 + 1 - 2);

    let mut found = Vec::new();
    fractions(&m, false, &mut found);
    assert!(found.len() > 60, "{}", found.len());
    for (k, v) in found {
        let x = v.as_f64().expect("a number");
        assert!((0.0..=1.0).contains(&x), "{k} = {x}");
    }
}

#[test]
fn openlane_v2_prints_det_l_and_top_ll() {
    let d = Dir::new();
    let run = d.eval(&["--protocol", "openlane-v2"]).ok();
    assert!(run.stdout.contains("DET_l") && run.stdout.contains("TOP_ll"));
    insta::assert_snapshot!("openlane_v2_table", run.stdout);
    let m = d.metrics(&["--protocol", "openlane-v2"]);
    assert_eq!(m["protocol"], "openlane-v2");
    assert_eq!(m["samples"], 5);
    assert!(m.get("lanes").is_none() && m.get("objects").is_none());
    for p in ["/openlane/det_l", "/openlane/top_ll"] {
        let x = f64_at(&m, p);
        assert!(x > 0.0 && x < 1.0, "{p} = {x}");
    }
    assert_eq!(
        m["openlane"]["det_l_per_threshold"]
            .as_array()
            .map(Vec::len),
        Some(3)
    );
}

#[test]
fn the_visibility_mask_is_the_camera_fov_wedge() {
    let img = image::open(MASK).expect("decode the mask").into_luma8();
    assert_eq!((img.width(), img.height()), (200, 196));
    // nuScenes CAM_FRONT (as examples/eval/README.md says).
    let cam = geom::Pinhole {
        fx: 1266.417203046554,
        fy: 1266.417203046554,
        cx: 816.2670197447984,
        cy: 491.50706579294757,
        width: 1600,
        height: 900,
    };
    let roi = geom::Roi::default();
    let mut visible = 0;
    for (col, row, px) in img.enumerate_pixels() {
        let [x, z] = roi.cell_center(row as usize, col as usize);
        let expected = if cam.in_horizontal_fov(x, z) { 255 } else { 0 };
        assert_eq!(px.0[0], expected, "row {row} col {col}");
        visible += usize::from(px.0[0] != 0);
    }
    assert_eq!(visible, 24058);
}

#[test]
fn the_visibility_mask_restricts_only_the_object_cells() {
    let with_mask = Dir::new().metrics(&[]);
    let d = Dir::new();
    d.edit(
        "gt.jsonl",
        2,
        r#", "visibility": "masks/intersection.png""#,
        "",
    );
    let without = d.metrics(&[]);
    for k in ["lanes", "connectivity"] {
        assert_eq!(with_mask[k], without[k], "{k}");
    }
    // Instance matching sees whole boxes, masked or not.
    assert_eq!(
        with_mask["objects"]["instance"],
        without["objects"]["instance"]
    );
    // The bus and the car on the far left stick out of the field of view.
    for class in ["car", "bus"] {
        for kind in ["tp", "fp", "fn"] {
            let p = format!("/objects/cells/{kind}/{class}");
            assert!(u64_at(&with_mask, &p) <= u64_at(&without, &p), "{p}");
        }
        let p = format!("/objects/cells/tp/{class}");
        assert!(u64_at(&with_mask, &p) < u64_at(&without, &p), "{p}");
    }
}

#[test]
fn match_l1_matches_the_ambiguous_ramp_estimate_to_the_straight_lane() {
    let d = Dir::new();
    let squared = d.metrics(&[]);
    let l1 = d.metrics(&["--match", "l1"]);
    let explicit = d.metrics(&["--match", "mean-squared"]);
    assert_eq!(squared, explicit);
    // The fork's ramp estimate leaves the straight lane late: by squared distance it is
    // closest to the ramp, by L1 to the straight right lane. The ramp is then unmatched
    // and its edge from the right lane is missed.
    assert_eq!(u64_at(&squared, "/lanes/matched_gt"), 23);
    assert_eq!(u64_at(&l1, "/lanes/matched_gt"), 22);
    assert_eq!(u64_at(&l1, "/lanes/unmatched_gt"), 3);
    assert_eq!(u64_at(&squared, "/connectivity/fn"), 3);
    assert_eq!(u64_at(&l1, "/connectivity/fn"), 4);
    assert_eq!(u64_at(&l1, "/connectivity/tp"), 17);
    assert_eq!(squared["objects"], l1["objects"]);
}

#[test]
fn empty_gt_count_scores_the_sample_without_centerlines() {
    let d = Dir::new();
    let skip = d.metrics(&[]);
    let count = d.metrics(&["--empty-gt", "count"]);
    assert_eq!(d.metrics(&["--empty-gt", "skip"]), skip);
    assert_eq!(
        (u64_at(&count, "/samples"), u64_at(&count, "/skipped_no_gt")),
        (5, 0)
    );
    // parking-lot: its one lane above 0.3 adds 100 FP points at every threshold, its
    // association with itself (0.7) a connectivity FP.
    let plus_100: Vec<u64> = u64s(&skip["lanes"]["fp"]).iter().map(|x| x + 100).collect();
    assert_eq!(u64s(&count["lanes"]["fp"]), plus_100);
    assert_eq!(count["lanes"]["tp"], skip["lanes"]["tp"]);
    assert_eq!(count["lanes"]["fn"], skip["lanes"]["fn"]);
    assert_eq!(
        u64_at(&count, "/connectivity/fp"),
        u64_at(&skip, "/connectivity/fp") + 1
    );
    // Its three parked cars (two found) are scored too.
    let car = |m: &Value, k: &str| u64_at(m, &format!("/objects/instance/per_class/0/{k}"));
    assert_eq!(car(&count, "gt_objects"), car(&skip, "gt_objects") + 3);
    assert_eq!(car(&count, "pred_objects"), car(&skip, "pred_objects") + 2);
}

#[test]
fn the_number_of_threads_does_not_change_the_numbers() {
    let d = Dir::new();
    assert_eq!(
        d.metrics(&["--threads", "1"]),
        d.metrics(&["--threads", "3"])
    );
}

#[test]
fn a_missing_prediction_fails_unless_allowed() {
    let d = Dir::new();
    d.remove_line("pred.jsonl", 3); // fork
    let err = d.eval(&[]).fails();
    assert!(
        err.contains("pred.jsonl") && err.contains("gt.jsonl"),
        "{err}"
    );
    assert!(err.contains(r#"token "fork""#), "{err}");
    assert!(err.contains("--allow-missing"), "{err}");

    let run = d.eval(&["--allow-missing"]).ok();
    assert!(
        run.stdout
            .contains("1 without prediction (counted as empty)"),
        "{}",
        run.stdout
    );
    let m = d.metrics(&["--allow-missing"]);
    assert_eq!(u64_at(&m, "/missing_predictions"), 1);
    assert_eq!(u64_at(&m, "/samples"), 4);
    // The fork's 5 GT lanes count as 100 missed points each.
    let full = Dir::new().metrics(&[]);
    assert_eq!(
        u64_at(&m, "/lanes/unmatched_gt"),
        u64_at(&full, "/lanes/unmatched_gt") + 5
    );
}

#[test]
fn an_unknown_prediction_token_fails() {
    let d = Dir::new();
    d.edit(
        "pred.jsonl",
        4,
        r#""token": "curve""#,
        r#""token": "curve-2""#,
    );
    let err = d.eval(&["--allow-missing"]).fails();
    assert!(err.contains("pred.jsonl"), "{err}");
    assert!(err.contains("pred.jsonl:4: token:"), "{err}");
    assert!(
        err.contains(r#""curve-2" is not in the ground truth"#),
        "{err}"
    );
}

#[test]
fn a_duplicate_prediction_token_fails() {
    let d = Dir::new();
    d.edit("pred.jsonl", 4, r#""token": "curve""#, r#""token": "fork""#);
    let err = d.eval(&[]).fails();
    assert!(
        err.contains(r#"pred.jsonl:4: token: duplicate token "fork" (first on line 3)"#),
        "{err}"
    );
}

#[test]
fn malformed_json_names_the_file_the_line_and_the_field() {
    let d = Dir::new();
    d.edit(
        "gt.jsonl",
        2,
        "[0.0, 2.0], [0.0, 10.0]",
        "[0.0, 2.0] [0.0, 10.0]",
    );
    let err = d.eval(&[]).fails();
    assert!(err.contains("gt.jsonl:2:"), "{err}");
    assert!(err.contains("lanes[0].points"), "{err}");

    // A scene cut short: JSON Lines hold one scene per line.
    let d = Dir::new();
    d.edit(
        "pred.jsonl",
        3,
        r#"], "association""#,
        "]\n, \"association\"",
    );
    let err = d.eval(&[]).fails();
    assert!(err.contains("pred.jsonl:3:"), "{err}");
    assert!(err.contains("one whole line"), "{err}");
}

#[test]
fn nan_names_the_file_the_line_and_the_field() {
    let d = Dir::new();
    d.edit("pred.jsonl", 3, "[0.1, 10.0]", "[NaN, 10.0]");
    let err = d.eval(&[]).fails();
    assert!(err.contains("pred.jsonl:3:"), "{err}");
    assert!(err.contains("lanes[0].points[1][0]"), "{err}");
    assert!(err.contains("expected a finite number, found NaN"), "{err}");
}

#[test]
fn the_association_must_be_n_by_n() {
    let d = Dir::new();
    d.edit("pred.jsonl", 5, ", [0.2, 0.05]]", "]");
    let err = d.eval(&[]).fails();
    assert!(err.contains("pred.jsonl:5"), "{err}");
    assert!(
        err.contains("association: expected 2 x 2 (one row per lane), found 1 row"),
        "{err}"
    );

    let d = Dir::new();
    d.edit("pred.jsonl", 5, "[0.2, 0.05]", "[0.2]");
    let err = d.eval(&[]).fails();
    assert!(
        err.contains("pred.jsonl:5: association[1]: expected 2 entries (one per lane), found 1"),
        "{err}"
    );
}

#[test]
fn an_unknown_class_names_the_known_ones() {
    let d = Dir::new();
    d.edit("gt.jsonl", 1, r#""class": "trailer""#, r#""class": "tram""#);
    let err = d.eval(&[]).fails();
    assert!(
        err.contains(r#"gt.jsonl:1: objects[2].class: unknown class "tram""#),
        "{err}"
    );
    // The protocol's ignored classes may appear in files.
    assert!(err.contains("trailer, construction_vehicle"), "{err}");
}

#[test]
fn missing_files_are_named() {
    let d = Dir::new();
    let err = bevgraph(
        d.root(),
        &["eval", "--gt", "nothing.jsonl", "--pred", "pred.jsonl"],
    )
    .fails();
    assert!(err.contains("nothing.jsonl: cannot read"), "{err}");

    let err = bevgraph(
        d.root(),
        &["eval", "--gt", "gt.jsonl", "--pred", "nothing.jsonl"],
    )
    .fails();
    assert!(err.contains("nothing.jsonl: cannot read"), "{err}");

    // The mask is looked up next to the GT file.
    std::fs::remove_file(d.path("masks/intersection.png")).expect("remove");
    let err = d.eval(&[]).fails();
    assert!(err.contains("masks/intersection.png"), "{err}");
    assert!(err.contains("visibility mask"), "{err}");
}

#[test]
fn an_unknown_protocol_lists_the_builtin_ones() {
    let err = Dir::new().eval(&["--protocol", "stsu-v9"]).fails();
    assert!(err.contains(r#"unknown protocol "stsu-v9""#), "{err}");
    assert!(
        err.contains("stsu-v1") && err.contains("openlane-v2"),
        "{err}"
    );
}

#[test]
fn usage_errors_exit_with_2() {
    let d = Dir::new();
    for args in [
        &["--match", "l2"][..],
        &["--empty-gt", "maybe"],
        &["--threads", "many"],
        &["--no-such-option"],
    ] {
        let run = d.eval(args);
        assert_eq!(run.code, Some(2), "{args:?}: {}", run.stderr);
        assert!(run.stderr.contains("error:"), "{}", run.stderr);
    }
    let run = bevgraph(d.root(), &["eval", "--gt", "gt.jsonl"]);
    assert_eq!(run.code, Some(2));
    assert!(run.stderr.contains("--pred"), "{}", run.stderr);
}

#[test]
fn unknown_prediction_fields_are_warnings() {
    let d = Dir::new();
    d.edit(
        "pred.jsonl",
        1,
        r#""score": 0.92}"#,
        r#""score": 0.92, "logit": 2.4}"#,
    );
    let run = d.eval(&["--quiet"]).ok();
    assert!(
        run.stderr
            .contains("pred.jsonl:1: lanes[0].logit: unknown field, ignored"),
        "{}",
        run.stderr
    );
}

#[test]
fn error_messages() {
    let cases: [(&str, usize, &str, &str); 4] = [
        ("pred.jsonl", 3, "[0.1, 10.0]", "[NaN, 10.0]"),
        ("pred.jsonl", 5, ", [0.2, 0.05]]", "]"),
        ("gt.jsonl", 1, r#""class": "trailer""#, r#""class": "tram""#),
        (
            "gt.jsonl",
            4,
            r#"{"class": "car", "center": [-1.5, 30.0], "#,
            r#"{"class": "car", "#,
        ),
    ];
    let mut messages = Vec::new();
    for (file, line, from, to) in cases {
        let d = Dir::new();
        d.edit(file, line, from, to);
        messages.push(d.eval(&[]).fails());
    }
    let d = Dir::new();
    d.remove_line("pred.jsonl", 3);
    messages.push(d.eval(&[]).fails());
    messages.push(d.eval(&["--protocol", "stsu-v9"]).fails());
    insta::assert_snapshot!("error_messages", messages.join(""));
}

/// The examples directory is where the tests expect it.
#[test]
fn the_example_files_exist() {
    for f in [
        "gt.jsonl",
        "pred.jsonl",
        "README.md",
        "masks/intersection.png",
    ] {
        assert!(Path::new(EXAMPLES).join(f).is_file(), "{f}");
    }
}

#[test]
fn a_refined_semantic_map_is_scored_beside_the_raw_boxes() {
    let d = Dir::new();
    let lane = r#"{"points": [[0, 5], [0, 20], [0, 40]]"#;
    let car = r#"{"class": "car", "center": [0, 25.5], "length": 4, "width": 2, "yaw": 0"#;
    d.write(
        "gt.jsonl",
        &format!("{{\"token\": \"a\", \"lanes\": [{lane}}}], \"objects\": [{car}}}]}}\n"),
    );
    // The car plane: 1.0 on the GT box's own cells (as the evaluation rasterises it), 0.9
    // on as many cells elsewhere; the other planes 0.
    let mut gt = scene::Scene::new("a");
    gt.objects = vec![scene::Object {
        class: "car".into(),
        center: [0.0, 25.5],
        length: 4.0,
        width: 2.0,
        yaw: 0.0,
        score: None,
    }];
    let protocol = eval::Protocol::stsu_v1();
    let objects = protocol.objects.as_ref().expect("objects");
    let roi = geom::Roi::default();
    let cells = &eval::input::object_sample(&roi, objects, &gt, None, None).gt[0].cells;
    let n = cells.area();
    assert_eq!(n, 17 * 9);
    let plane = 196 * 200;
    let classes: Vec<String> = objects.classes.clone();
    let mut probs = vec![0.0f32; classes.len() * plane];
    for (row, c0, c1) in cells.iter() {
        for c in c0..=c1 {
            probs[row as usize * 200 + c as usize] = 1.0;
        }
    }
    for i in 0..n {
        probs[10 * 200 + i] = 0.9; // rows 10.., far from the box (rows 94..=102)
    }
    scene::SemanticMap::from_probabilities(classes.clone(), &probs)
        .expect("valid map")
        .write(&d.path("pred.semantic/a.png"))
        .expect("write the map");
    let names = classes
        .iter()
        .map(|c| format!("\"{c}\""))
        .collect::<Vec<_>>()
        .join(", ");
    d.write(
        "pred.jsonl",
        &format!(
            "{{\"token\": \"a\", \"lanes\": [{lane}, \"score\": 0.9}}], \"objects\": [{car}, \"score\": 0.9}}], \"semantic\": {{\"path\": \"pred.semantic/a.png\", \"classes\": [{names}]}}}}\n"
        ),
    );
    let m = d.metrics(&[]);
    let eps = 1e-4;
    assert_eq!(f64_at(&m, "/objects/iou/car"), n as f64 / (n as f64 + eps));
    let refined = n as f64 / (2.0 * n as f64 + eps);
    assert_eq!(f64_at(&m, "/objects/refined/iou/car"), refined);
    assert_eq!(f64_at(&m, "/objects/refined/iou/bus"), 0.0);
    assert_eq!(f64_at(&m, "/objects/refined/miou"), refined / 6.0);
    assert_eq!(f64_at(&m, "/objects/refined/thresholds/bus"), 0.4);
    assert_eq!(u64_at(&m, "/objects/refined/samples_with_map"), 1);
    assert_eq!(u64_at(&m, "/objects/refined/cells/fp/car"), n as u64);
    let table = d.eval(&[]).ok().stdout;
    assert!(
        table.contains(&format!("\nrefined           {:.2}", 100.0 * refined)),
        "{table}"
    );
    assert!(table.contains("1 samples with a map"), "{table}");

    // Without maps, no refined numbers.
    d.edit(
        "pred.jsonl",
        1,
        ", \"semantic\": {\"path\": \"pred.semantic/a.png\"",
        ", \"x\": {\"path\": \"pred.semantic/a.png\"",
    );
    assert!(d.metrics(&[]).pointer("/objects/refined").is_none());

    // A missing map names the file, the line and the field.
    d.edit("pred.jsonl", 1, ", \"x\": {", ", \"semantic\": {");
    std::fs::remove_file(d.path("pred.semantic/a.png")).expect("remove");
    let err = d.eval(&[]).fails();
    assert!(
        err.contains("pred.jsonl:1: semantic.path: cannot open ")
            && err.contains("pred.semantic/a.png: No such file"),
        "{err}"
    );
}
