//! Bad nuScenes input gets a clear error or a counted skip, never a panic: a missing table,
//! a record pointing to a missing token, an old map, a lane without arcline path, a corrupt
//! image, a corrupt lidar sweep. Also: a present lidar sweep makes the occlusion mask.

use std::path::Path;

use crate::nuscenes_common::*;
use serde_json::Value;
use sources::nuscenes::source::SKIP_LIDAR_CORRUPT;
use sources::nuscenes::{NuScenesOptions, NuScenesSource};
use sources::prepare::{
    PrepareOptions, PrepareSource, SKIP_IMAGE_CORRUPT, SampleOutcome, run_prepare,
};

fn open(root: &Path) -> Result<NuScenesSource, String> {
    NuScenesSource::open(root, None, NuScenesOptions::default()).map_err(|e| e.to_string())
}

fn edit_json(path: &Path, edit: impl FnOnce(&mut Value)) {
    let mut v: Value =
        serde_json::from_str(&std::fs::read_to_string(path).expect("read")).expect("json");
    edit(&mut v);
    std::fs::write(path, serde_json::to_string(&v).expect("write")).expect("write");
}

fn real_image() -> std::path::PathBuf {
    frame_dir().join("CAM_FRONT.jpg")
}

#[test]
fn a_missing_table_names_its_file() {
    let root = build_root(&real_image());
    std::fs::remove_file(root.tables().join("instance.json")).expect("rm");
    let e = open(root.path()).expect_err("missing table");
    assert!(
        e.contains("instance.json") && e.contains("cannot read"),
        "{e}"
    );
}

#[test]
fn a_missing_token_names_the_file_the_record_and_the_field() {
    let root = build_root(&real_image());
    let cam_sd = frame()["cam_front"]["sample_data_token"]
        .as_str()
        .expect("token")
        .to_owned();
    edit_json(&root.tables().join("sample_data.json"), |v| {
        v[0]["ego_pose_token"] = Value::from("no-such-pose");
    });
    let e = open(root.path()).expect_err("dangling token");
    assert!(e.contains("sample_data.json"), "{e}");
    assert!(e.contains("ego_pose_token"), "{e}");
    assert!(e.contains(&cam_sd), "{e}");
    assert!(
        e.contains("no-such-pose") && e.contains("ego_pose.json"),
        "{e}"
    );

    let root = build_root(&real_image());
    edit_json(&root.tables().join("sample_annotation.json"), |v| {
        v[3]["instance_token"] = Value::from("ghost");
    });
    let e = open(root.path()).expect_err("dangling instance");
    assert!(
        e.contains("sample_annotation.json") && e.contains("instance_token") && e.contains("ann-3"),
        "{e}"
    );
}

#[test]
fn a_json_error_names_the_line_and_column() {
    let root = build_root(&real_image());
    std::fs::write(root.tables().join("scene.json"), "[\n{\"token\": 5}]").expect("write");
    let e = open(root.path()).expect_err("bad json");
    assert!(e.contains("scene.json:2:"), "{e}");
}

#[test]
fn an_old_or_missing_map_is_an_error() {
    let root = build_root(&real_image());
    let map = root.path().join("maps/expansion/singapore-onenorth.json");
    edit_json(&map, |v| v["version"] = Value::from("1.2"));
    let e = open(root.path()).expect_err("old map");
    assert!(
        e.contains("singapore-onenorth.json") && e.contains("older than 1.3"),
        "{e}"
    );
    std::fs::remove_file(&map).expect("rm");
    let e = open(root.path()).expect_err("no map");
    assert!(
        e.contains("singapore-onenorth.json") && e.contains("missing"),
        "{e}"
    );
}

#[test]
fn a_lane_without_arcline_path_is_counted_and_left_out() {
    let root = build_root(&real_image());
    edit_json(
        &root.path().join("maps/expansion/singapore-onenorth.json"),
        |v| {
            v["arcline_path_3"]
                .as_object_mut()
                .expect("object")
                .remove("connector-left");
        },
    );
    let src = open(root.path()).expect("opens");
    let issues = src.map_issues();
    assert_eq!(issues.len(), 1);
    assert_eq!(
        issues[0].1.lanes_without_path,
        vec!["connector-left".to_owned()]
    );
    let SampleOutcome::Ready(s) = src.prepare(&root.sample).expect("prepares") else {
        panic!("skipped");
    };
    assert_eq!(s.scene.lanes.lanes.len(), 1);
    assert!(s.scene.lanes.edges.is_empty());
}

#[test]
fn a_bad_arcline_path_names_the_lane_and_the_path() {
    let root = build_root(&real_image());
    edit_json(
        &root.path().join("maps/expansion/singapore-onenorth.json"),
        |v| v["arcline_path_3"]["lane-ahead"][0]["radius"] = Value::from(-1.0),
    );
    let e = open(root.path()).expect_err("bad path");
    assert!(
        e.contains("arcline_path_3[\"lane-ahead\"][0]") && e.contains("radius"),
        "{e}"
    );
}

#[test]
fn a_corrupt_image_is_a_counted_skip() {
    let tmp = tempfile::tempdir().expect("tmp");
    let bad = tmp.path().join("bad.jpg");
    std::fs::write(&bad, b"\xff\xd8\xff\xe0 this is not a JPEG").expect("write");
    let root = build_root(&bad);
    let src = open(root.path()).expect("opens");
    let out = tempfile::tempdir().expect("tmp");
    let summary =
        run_prepare(&src, out.path(), &PrepareOptions::default(), &|_, _| {}).expect("runs");
    assert_eq!(summary.samples, 0);
    assert_eq!(summary.skipped, 1);
    assert_eq!(
        summary.skipped_by_reason.get(SKIP_IMAGE_CORRUPT),
        Some(&1),
        "{summary:?}"
    );
}

fn write_lidar(root: &Path, points: &[[f32; 3]]) {
    let mut bytes = Vec::new();
    for p in points {
        for v in [p[0], p[1], p[2], 0.0, 0.0] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    let path = root.join("samples/LIDAR_TOP/frame.pcd.bin");
    std::fs::create_dir_all(path.parent().expect("parent")).expect("mkdir");
    std::fs::write(path, bytes).expect("write");
}

#[test]
fn a_corrupt_lidar_sweep_is_a_skip_and_a_good_one_occludes() {
    let root = build_root(&real_image());
    let path = root.path().join("samples/LIDAR_TOP/frame.pcd.bin");
    std::fs::create_dir_all(path.parent().expect("parent")).expect("mkdir");
    std::fs::write(&path, [0u8; 19]).expect("write");
    let src = open(root.path()).expect("opens");
    match src.prepare(&root.sample).expect("no error") {
        SampleOutcome::Skipped { reason, .. } => assert_eq!(reason, SKIP_LIDAR_CORRUPT),
        SampleOutcome::Ready(_) => panic!("a corrupt sweep must be a skip"),
    }

    // A ring of returns 15 m around the lidar (its frame: x forward, y left, z up), a bit
    // below the sensor: ground up to 15 m is visible, everything beyond is occluded.
    let mut ring = Vec::new();
    for i in 0..3600 {
        let a = f64::from(i) * std::f64::consts::TAU / 3600.0;
        ring.push([(15.0 * a.cos()) as f32, (15.0 * a.sin()) as f32, -1.0]);
    }
    write_lidar(root.path(), &ring);
    let src = open(root.path()).expect("opens");
    let SampleOutcome::Ready(s) = src.prepare(&root.sample).expect("prepares") else {
        panic!("skipped");
    };
    let vis = s.visibility.expect("mask");
    let fov = dataset::groundtruth::fov_mask(&geom::Roi::default(), &s.camera);
    assert!(
        vis.count() < fov.count() / 2,
        "{} of {}",
        vis.count(),
        fov.count()
    );
    let roi = geom::Roi::default();
    // Straight ahead (x = 0): visible at 10 m, occluded at 30 m.
    let near = roi.cell_of([0.0, 10.0]).expect("cell");
    let far = roi.cell_of([0.0, 30.0]).expect("cell");
    assert!(vis.get(near.0, near.1) && !vis.get(far.0, far.1));
    // Without the option the mask is the field of view.
    let options = NuScenesOptions {
        lidar_occlusion: false,
        ..NuScenesOptions::default()
    };
    let src = NuScenesSource::open(root.path(), None, options).expect("opens");
    let SampleOutcome::Ready(s) = src.prepare(&root.sample).expect("prepares") else {
        panic!("skipped");
    };
    assert_eq!(s.visibility.expect("mask"), fov);
}

#[test]
fn an_unknown_key_is_an_error() {
    let root = build_root(&real_image());
    let src = open(root.path()).expect("opens");
    let e = src.prepare("nope").expect_err("unknown");
    assert!(
        e.to_string().contains("no sample with the token \"nope\""),
        "{e}"
    );
}
