//! `bevgraph export-map` end to end: a predicted lane graph with a fork and a merge, and a
//! synthetic dataset's ground truth, written as Lanelet2, OpenDRIVE and GeoJSON; the
//! Lanelet2 file read back by the `lanelet2` package itself (`scripts/lanelet2_check.py`): no
//! loader error, every successor edge in its routing graph, every lanelet's centerline within
//! 0.1 m of ours; the OpenDRIVE file checked by ASAM's quality checker (no issue) and read
//! back by pyxodr (`scripts/opendrive_check.py`): reference lines within 1 cm, links exactly
//! the edges; bad input named.

use std::path::{Path, PathBuf};

use crate::common::{bevgraph, ok, s};
use serde_json::Value;

/// Lane 0 forks into 1 and 2; lane 3 merges into 1 (so 3 and 0 end in one junction); lane
/// 4 scores below the threshold; a car.
const SCENE: &str = r#"{"token": "fork/merge", "lanes": [{"points": [[0.0, 2.0], [0.0, 11.0], [0.0, 20.0]], "score": 0.9}, {"points": [[0.1, 20.2], [0.1, 30.0], [0.2, 40.0]], "score": 0.8}, {"points": [[-0.1, 20.1], [2.0, 26.0], [10.0, 28.0]], "score": 0.7}, {"points": [[-3.0, 4.0], [-2.0, 12.0], [-0.5, 19.5]], "score": 0.6}, {"points": [[6.0, 2.0], [6.0, 9.0], [6.0, 16.0]], "score": 0.2}], "edges": [[0, 1], [0, 2], [3, 1], [4, 1]], "objects": [{"class": "car", "center": [3.5, 12.0], "length": 4.5, "width": 1.9, "yaw": 1.4, "score": 0.6}]}"#;

const ORIGIN: [&str; 2] = ["48.137", "11.575"];

fn export(scenes: &Path, format: &str, out: &Path, extra: &[&str]) -> std::process::Output {
    let origin = format!("{},{}", ORIGIN[0], ORIGIN[1]);
    let mut args = vec![
        "export-map",
        "--scenes",
        s(scenes),
        "--format",
        format,
        "--out",
        s(out),
        "--origin",
        &origin,
    ];
    args.extend_from_slice(extra);
    bevgraph(&args)
}

/// [`SCENE`] exported as `format` (files `.ext`) and as GeoJSON into `tmp/maps`; returns
/// the two files.
fn export_scene(tmp: &Path, format: &str, ext: &str) -> (PathBuf, PathBuf) {
    let scenes = tmp.join("pred.jsonl");
    std::fs::write(&scenes, format!("{SCENE}\n")).expect("write");
    let out = tmp.join("maps");
    let text = String::from_utf8_lossy(&ok(export(&scenes, format, &out, &[])).stdout).into_owned();
    assert!(text.contains(&format!("wrote 1 {ext} map")), "{text}");
    ok(export(&scenes, "geojson", &out, &[]));
    // The token's slash is not a directory.
    (
        out.join(format!("fork_merge.{ext}")),
        out.join("fork_merge.geojson"),
    )
}

/// The JSON a check script prints, run by `python` with `args`.
fn check(python: &Path, script: &str, args: &[&str]) -> Value {
    let script = testkit::repo_root().join("scripts").join(script);
    let run = std::process::Command::new(python)
        .arg(&script)
        .args(args)
        .output()
        .expect("run python");
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    serde_json::from_slice(&run.stdout).expect("the check's JSON")
}

#[test]
fn lanelet2_and_geojson_of_a_predicted_graph() {
    let tmp = tempfile::tempdir().expect("tmp");
    let (osm, geojson) = export_scene(tmp.path(), "lanelet2", "osm");
    let g: Value = serde_json::from_str(&std::fs::read_to_string(&geojson).expect("geojson"))
        .expect("valid JSON");
    let features = g["features"].as_array().expect("features");
    let lanes: Vec<&Value> = features
        .iter()
        .filter(|f| f["properties"]["kind"] == "lane")
        .collect();
    assert_eq!(lanes.len(), 4, "lane 4 scores 0.2");
    assert_eq!(
        lanes[0]["properties"]["successors"],
        serde_json::json!([1, 2])
    );
    assert_eq!(lanes[3]["properties"]["successors"], serde_json::json!([1]));
    assert_eq!(features.len(), 5);

    let Some(python) = testkit::python(
        "export_map_cli::lanelet2_and_geojson_of_a_predicted_graph",
        testkit::Tool::Lanelet2,
    ) else {
        return;
    };
    let r = check(
        &python,
        "lanelet2_check.py",
        &[s(&osm), s(&geojson), ORIGIN[0], ORIGIN[1]],
    );
    assert_eq!(r["errors"], serde_json::json!([]), "{r}");
    assert_eq!(r["lanelets"], serde_json::json!([0, 1, 2, 3]), "{r}");
    assert_eq!(r["edges_missing"], serde_json::json!([]), "{r}");
    assert_eq!(
        r["edges_found"],
        serde_json::json!([[0, 1], [0, 2], [3, 1]]),
        "{r}"
    );
    // One junction joins every lane that ends there to every lane that starts there: 3
    // also reaches 2 (the pictures merge it the same way).
    assert_eq!(r["extra_routing_edges"], serde_json::json!([[3, 2]]), "{r}");
    assert_eq!(r["routing_graph_messages"], serde_json::json!([]), "{r}");
    assert_eq!(r["can_pass"], true, "{r}");
    for (lane, d) in r["centerline_deviation_m"].as_object().expect("deviations") {
        assert!(d.as_f64().is_some_and(|d| d < 0.1), "lane {lane}: {d} m");
    }
}

#[test]
fn opendrive_of_a_predicted_graph_passes_asams_checker_and_reads_back() {
    let tmp = tempfile::tempdir().expect("tmp");
    let (xodr, geojson) = export_scene(tmp.path(), "opendrive", "xodr");
    let xml = std::fs::read_to_string(&xodr).expect("xodr");
    assert!(
        xml.contains("type=\"direct\"") && xml.contains("paramPoly3"),
        "{xml}"
    );

    let Some(python) = testkit::python(
        "export_map_cli::opendrive_of_a_predicted_graph_passes_asams_checker_and_reads_back",
        testkit::Tool::OpenDrive,
    ) else {
        return;
    };
    let r = check(&python, "opendrive_check.py", &[s(&xodr), s(&geojson)]);
    // ASAM's checker: no issue at all, and its schema and linkage checks ran.
    assert_eq!(r["issues"], serde_json::json!([]), "{r}");
    for checker in [
        "check_asam_xodr_xml_valid_schema",
        "check_asam_xodr_road_linkage_is_junction_needed",
        "check_asam_xodr_road_geometry_parampoly3_length_match",
    ] {
        assert_eq!(r["checker_status"][checker], "StatusType.COMPLETED", "{r}");
    }
    // pyxodr: the roads, their reference lines within 1 cm of our curves, the links exactly
    // the scene's edges (direct junctions carry only those).
    assert_eq!(r["roads"], serde_json::json!([0, 1, 2, 3]), "{r}");
    assert_eq!(r["links"], r["geojson_edges"], "{r}");
    assert_eq!(
        r["links"],
        serde_json::json!([[0, 1], [0, 2], [3, 1]]),
        "{r}"
    );
    for (lane, d) in r["reference_line_deviation_m"]
        .as_object()
        .expect("deviations")
    {
        assert!(d.as_f64().is_some_and(|d| d < 0.01), "lane {lane}: {d} m");
    }
}

#[test]
fn a_datasets_ground_truth_and_bad_input() {
    let tmp = tempfile::tempdir().expect("tmp");
    let data = tmp.path().join("data");
    ok(bevgraph(&[
        "synth",
        "--out",
        s(&data),
        "--samples",
        "3",
        "--seed",
        "5",
        "--size",
        "200x112",
        "--split",
        "val=0.34",
        "--threads",
        "1",
    ]));
    let out = tmp.path().join("gt");
    let text =
        String::from_utf8_lossy(&ok(export(&data, "geojson", &out, &["--split", "val"])).stdout)
            .into_owned();
    assert!(text.contains("wrote 1 geojson map"), "{text}");
    let files: Vec<_> = std::fs::read_dir(&out).expect("out").collect();
    assert_eq!(files.len(), 1);

    let bad = |extra: &[&str], want: &str| {
        let o = export(&data, "lanelet2", &tmp.path().join("bad"), extra);
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(err.contains(want), "{want:?} not in {err}");
    };
    bad(&["--token", "nope"], "no scene has the token \"nope\"");
    bad(&["--lane-width", "0"], "--lane-width must be a positive");
    let o = bevgraph(&[
        "export-map",
        "--scenes",
        s(&data),
        "--format",
        "geojson",
        "--out",
        s(&out),
        "--origin",
        "91,0",
    ]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("latitude"));
    // A scene without lanes: an empty map, said so.
    let empty = tmp.path().join("empty.jsonl");
    std::fs::write(
        &empty,
        "{\"token\": \"e\", \"lanes\": [], \"edges\": [], \"objects\": []}\n",
    )
    .expect("write");
    let o = ok(export(&empty, "lanelet2", &out, &[]));
    assert!(String::from_utf8_lossy(&o.stderr).contains("1 of 1 scenes have no lane"));
    let xml = std::fs::read_to_string(out.join("e.osm")).expect("e.osm");
    assert!(xml.contains("<osm") && !xml.contains("<relation"), "{xml}");
}

/// `--global` on the real nuScenes frame (`testdata/nuscenes-frame` as nuScenes tables,
/// prepared by `prepare`'s rules): every object of the exported GeoJSON, read back from
/// latitude and longitude at the map's origin (the devkit's for `singapore-onenorth`, the
/// default), has its centre where the frame's `sample_annotation` puts the box in the global
/// frame; a synthetic dataset (no poses) and a scene file without `--poses` are refused.
#[test]
fn global_maps_put_the_real_frames_boxes_where_nuscenes_has_them() {
    use crate::nuscenes_common::{build_root, frame_dir};
    use sources::{NuScenesOptions, NuScenesSource, PrepareOptions, run_prepare};

    let tmp = tempfile::tempdir().expect("tmp");
    let root = build_root(&frame_dir().join("CAM_FRONT.jpg"));
    let src = NuScenesSource::open(root.path(), Some("v1.0-mini"), NuScenesOptions::default())
        .expect("the frame's tables open");
    let data = tmp.path().join("frame");
    run_prepare(&src, &data, &PrepareOptions::default(), &|_, _| {}).expect("prepare runs");
    let ds = dataset::Dataset::open(&data).expect("opens");
    let sample = &ds.samples[0];
    let pose = sample
        .global
        .as_ref()
        .expect("a nuScenes sample has its pose");
    assert_eq!(pose.map, "singapore-onenorth");
    assert!(!sample.scene.objects.is_empty());

    let out = tmp.path().join("city");
    let o = ok(bevgraph(&[
        "export-map",
        "--scenes",
        s(&data),
        "--global",
        "--format",
        "geojson",
        "--out",
        s(&out),
    ]));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("(the dataset's global frame)"),
        "{o:?}"
    );
    let file = out.join(format!("{}.geojson", sample.token));
    let geo: Value =
        serde_json::from_str(&std::fs::read_to_string(&file).expect("geojson")).expect("JSON");
    let frame = maps::LocalFrame::new([1.2882100868743724, 103.78475189208984]);
    let annotations: Value = serde_json::from_str(
        &std::fs::read_to_string(root.path().join("v1.0-mini/sample_annotation.json"))
            .expect("annotations"),
    )
    .expect("JSON");
    let centres: Vec<[f64; 2]> = annotations
        .as_array()
        .expect("a table")
        .iter()
        .map(|a| {
            let t = &a["translation"];
            [t[0].as_f64().expect("x"), t[1].as_f64().expect("y")]
        })
        .collect();
    let mut objects = 0;
    for f in geo["features"].as_array().expect("features") {
        if f["properties"]["kind"] != "object" {
            continue;
        }
        objects += 1;
        let ring = f["geometry"]["coordinates"][0].as_array().expect("a ring");
        // The ring is closed: its first four corners.
        let corners: Vec<[f64; 2]> = ring[..4]
            .iter()
            .map(|c| {
                let (lon, lat) = (c[0].as_f64().expect("lon"), c[1].as_f64().expect("lat"));
                frame.local([lat, lon])
            })
            .collect();
        let c = [
            corners.iter().map(|p| p[0]).sum::<f64>() / 4.0,
            corners.iter().map(|p| p[1]).sum::<f64>() / 4.0,
        ];
        let nearest = centres
            .iter()
            .map(|a| (a[0] - c[0]).hypot(a[1] - c[1]))
            .fold(f64::INFINITY, f64::min);
        assert!(
            nearest < 1e-3,
            "object at {c:?}: the nearest annotation is {nearest} m away"
        );
    }
    assert_eq!(objects, sample.scene.objects.len());

    // Without poses: said why.
    let refused = |args: &[&str], want: &str| {
        let o = bevgraph(args);
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(err.contains(want), "{want:?} not in {err}");
    };
    let synth = tmp.path().join("synth");
    ok(bevgraph(&[
        "synth",
        "--out",
        s(&synth),
        "--samples",
        "1",
        "--seed",
        "5",
        "--size",
        "200x112",
        "--threads",
        "1",
    ]));
    let bad_out = tmp.path().join("bad");
    refused(
        &[
            "export-map",
            "--scenes",
            s(&synth),
            "--global",
            "--format",
            "geojson",
            "--out",
            s(&bad_out),
        ],
        "has no global pose",
    );
    let scenes = tmp.path().join("one.jsonl");
    std::fs::write(&scenes, format!("{}\n", SCENE)).expect("write");
    refused(
        &[
            "export-map",
            "--scenes",
            s(&scenes),
            "--global",
            "--format",
            "geojson",
            "--out",
            s(&bad_out),
        ],
        "--poses DATASET_DIR",
    );
    refused(
        &[
            "export-map",
            "--scenes",
            s(&scenes),
            "--global",
            "--poses",
            s(&data),
            "--format",
            "geojson",
            "--out",
            s(&bad_out),
        ],
        "no sample has the token \"fork/merge\"",
    );
}
