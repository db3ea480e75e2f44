//! `bevgraph prepare av2` on a temporary Argoverse 2 log: the real files of
//! `testdata/av2-log` (linked, read in place) plus small JPEGs named by real pose
//! timestamps (the test data has no images).

use std::path::Path;

use crate::common::{bevgraph, ok, s};
use dataset::{Dataset, Split};
use sources::av2::EgoPoses;

const LOG_ID: &str = "7fab2350-7eaf-3b7e-a39d-6937a4c1bede";

/// `root/val/<log>/` with the real files linked and a JPEG (half the camera's size) per
/// timestamp.
fn make_log(root: &Path, stamps: &[i64]) {
    let src = testkit::av2_log();
    let dir = root.join("val").join(LOG_ID);
    std::fs::create_dir_all(&dir).expect("mkdir");
    for name in [
        "calibration",
        "map",
        "city_SE3_egovehicle.feather",
        "annotations.feather",
    ] {
        std::os::unix::fs::symlink(src.join(name), dir.join(name)).expect("symlink");
    }
    let cams = dir.join("sensors/cameras/ring_front_center");
    std::fs::create_dir_all(&cams).expect("mkdir");
    let img = image::RgbImage::from_fn(775, 1024, |x, y| {
        image::Rgb([(x % 251) as u8, (y % 241) as u8, 80])
    });
    for ts in stamps {
        img.save(cams.join(format!("{ts}.jpg"))).expect("jpeg");
    }
}

#[test]
fn prepare_av2_writes_the_dataset_and_its_summary() {
    let poses =
        EgoPoses::read(&testkit::av2_log().join("city_SE3_egovehicle.feather")).expect("poses");
    let n = poses.len();
    let stamps: Vec<i64> = [n / 4, n / 2, 3 * n / 4]
        .iter()
        .map(|&i| poses.timestamps[i])
        .collect();
    let tmp = tempfile::tempdir().expect("tempdir");
    let root = tmp.path().join("av2");
    make_log(&root, &stamps);
    let out = tmp.path().join("out");
    let run = ok(bevgraph(&[
        "prepare",
        "av2",
        "--dataroot",
        s(&root),
        "--out",
        s(&out),
    ]));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        text.contains("val 3") && text.contains("skipped  0"),
        "{text}"
    );
    let ds = Dataset::open(&out).expect("the dataset reads");
    assert_eq!(ds.meta.source, "av2");
    assert_eq!(ds.samples.len(), 3);
    for (r, ts) in ds.samples.iter().zip(&stamps) {
        assert_eq!(r.token, format!("{LOG_ID}_{ts}"));
        assert_eq!(r.split, Split::Val);
        assert_eq!((r.camera.width, r.camera.height), (775, 1024));
        assert!(!r.scene.lanes.is_empty());
    }
    // The saved summary counts what the dataset holds.
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("prepare-summary.json")).expect("summary"))
            .expect("summary JSON");
    let lanes: usize = ds.samples.iter().map(|r| r.scene.lanes.len()).sum();
    let objects: usize = ds.samples.iter().map(|r| r.scene.objects.len()).sum();
    assert_eq!(summary["lanes"].as_u64(), Some(lanes as u64), "{summary}");
    assert!(lanes > 0 && objects > 0);
    // Run again: nothing to do, success.
    ok(bevgraph(&[
        "prepare",
        "av2",
        "--dataroot",
        s(&root),
        "--out",
        s(&out),
    ]));
}

#[test]
fn prepare_av2_names_what_is_missing() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("out");
    let run = bevgraph(&[
        "prepare",
        "av2",
        "--dataroot",
        s(tmp.path()),
        "--out",
        s(&out),
    ]);
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("city_SE3_egovehicle.feather"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}
