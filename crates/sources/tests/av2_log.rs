//! Argoverse 2 on the real log in `testdata/av2-log` (read in place; see its
//! README): the files parse with the right row counts, the lane graph in view of a real
//! pose follows the map, a temporary log directory with small JPEGs named by real pose
//! timestamps goes through `prepare`, and bad files give clear errors.

use std::path::Path;

use dataset::{Dataset, Split};
use geom::{Bezier, Point, Roi};
use nalgebra::Point3;
use sources::av2::{
    Annotations, Av2Log, Av2Map, Av2Options, Av2Source, CameraCalibration, EgoPoses, LaneType,
    category_class,
};
use sources::prepare::{PrepareOptions, PrepareSource, SampleOutcome, run_prepare};

const LOG_ID: &str = "7fab2350-7eaf-3b7e-a39d-6937a4c1bede";

fn read_log() -> Av2Log {
    Av2Log::read(&testkit::av2_log()).expect("the real log reads")
}

#[test]
fn the_real_files_parse_with_the_right_row_counts() {
    let dir = testkit::av2_log();
    let poses = EgoPoses::read(&dir.join("city_SE3_egovehicle.feather")).expect("poses");
    assert_eq!(poses.len(), 2706);
    assert!(poses.timestamps.windows(2).all(|w| w[0] < w[1]));
    let ann = Annotations::read(&dir.join("annotations.feather")).expect("annotations");
    assert_eq!(ann.cuboids.len(), 11_364);
    assert!(!ann.sweeps.is_empty());
    // Every sweep has an ego pose (objects are moved through it).
    assert!(ann.sweeps.iter().all(|&s| poses.at(s).is_some()));
    let cam = CameraCalibration::read(&dir, "ring_front_center").expect("calibration");
    assert_eq!((cam.intrinsics.width, cam.intrinsics.height), (1550, 2048));
    assert!(cam.intrinsics.fx > 1000.0 && cam.intrinsics.cx > 700.0 && cam.intrinsics.cx < 850.0);
    // The camera looks forward along the ego x axis, about level, some 1.5 m up.
    let fwd = cam.ego_from_camera.rotation * nalgebra::Vector3::z();
    assert!(fwd.x > 0.99, "{fwd:?}");
    let (pitch, roll) = cam.pitch_roll();
    assert!(
        pitch.abs() < 0.1 && roll.abs() < 0.1,
        "pitch {pitch}, roll {roll}"
    );
    assert!(
        (1.0..2.5).contains(&cam.height()),
        "height {}",
        cam.height()
    );
    let map = Av2Map::read(&Av2Map::find(&dir).expect("map found")).expect("map");
    assert_eq!(map.lanes.len(), 183);
    assert_eq!(
        map.lanes
            .iter()
            .filter(|l| l.lane_type == LaneType::Bike)
            .count(),
        20
    );
    // Every category of the log maps to a class or is knowingly left out.
    let mut cats: Vec<&str> = ann.cuboids.iter().map(|c| c.category.as_str()).collect();
    cats.sort_unstable();
    cats.dedup();
    assert!(cats.contains(&"REGULAR_VEHICLE"), "{cats:?}");
    assert_eq!(category_class("REGULAR_VEHICLE"), Some("car"));
    assert_eq!(category_class("BOLLARD"), None);
}

/// How far `p` lies outside the polygon (0 inside).
fn outside(poly: &[Point], p: Point) -> f64 {
    let mut inside = false;
    let mut best = f64::INFINITY;
    for i in 0..poly.len() {
        let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
        if (a[1] > p[1]) != (b[1] > p[1]) {
            let x = a[0] + (p[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
            if p[0] < x {
                inside = !inside;
            }
        }
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len2 = dx * dx + dy * dy;
        let t = if len2 > 0.0 {
            (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        best = best.min((p[0] - a[0] - t * dx).hypot(p[1] - a[1] - t * dy));
    }
    if inside { 0.0 } else { best }
}

#[test]
fn the_lane_graph_in_view_follows_the_map() {
    let log = read_log();
    let options = Av2Options::default();
    let roi = Roi::default();
    let mut frames_with_lanes = 0;
    let mut frames_with_edges = 0;
    let mut checked_points = 0;
    let mut off = Vec::new();
    // Every 50th pose of the log (every pose with BEVGRAPH_HEAVY_TESTS=1).
    let step = if testkit::heavy() { 1 } else { 50 };
    for &ts in log.poses.timestamps.iter().step_by(step) {
        let gt = match log.ground_truth(ts, &options) {
            Ok(gt) => gt,
            Err(reason) => {
                // Only poses outside the annotated interval may lack a sweep.
                assert_eq!(reason, sources::av2::log::skip::NO_SWEEP, "at {ts}");
                continue;
            }
        };
        let lanes = &gt.scene.lanes;
        assert_eq!(gt.lane_ids.len(), lanes.len());
        frames_with_lanes += usize::from(!lanes.is_empty());
        frames_with_edges += usize::from(!lanes.edges.is_empty());
        let cam = log.camera_from_city(ts).expect("pose");
        let bev = |p: &[f64; 3]| -> Point {
            let q = cam * Point3::new(p[0], p[1], p[2]);
            [q.x, q.z]
        };
        for (lane, &id) in lanes.lanes.iter().zip(&gt.lane_ids) {
            let seg = log.map.get(id).expect("a map lane");
            assert_ne!(seg.lane_type, LaneType::Bike);
            // The lane's area: the left boundary, then the right one backwards.
            let mut poly: Vec<Point> = seg.left.iter().map(bev).collect();
            poly.extend(seg.right.iter().rev().map(bev));
            let curve = Bezier::new(lane.points.clone()).expect("control points");
            for p in curve.sample(20) {
                checked_points += 1;
                let d = outside(&poly, p);
                // Three control points cannot follow a tight turn exactly.
                assert!(
                    d < 0.75,
                    "lane {id} at {ts}: {p:?} is {d} m outside its boundaries"
                );
                off.push(d);
                assert!(roi.contains(p), "{p:?}");
            }
            // Travel order: the curve starts nearer the lane's start than its end.
            let c = &log.centerlines[log.map.index_of(id).expect("index")];
            let (start, end) = (bev(&c[0]), bev(&c[c.len() - 1]));
            let (p0, pn) = (lane.points[0], lane.points[lane.points.len() - 1]);
            let d = |a: Point, b: Point| (a[0] - b[0]).hypot(a[1] - b[1]);
            assert!(
                d(p0, start) + d(pn, end) <= d(p0, end) + d(pn, start) + 1e-9,
                "lane {id}"
            );
        }
        // Edges: exactly the map's successor links between kept lanes.
        let mut expected = Vec::new();
        for (i, &a) in gt.lane_ids.iter().enumerate() {
            for s in &log.map.get(a).expect("lane").successors {
                if let Some(j) = gt.lane_ids.iter().position(|b| b == s)
                    && i != j
                {
                    expected.push([i, j]);
                }
            }
        }
        expected.sort_unstable();
        let mut edges = lanes.edges.clone();
        edges.sort_unstable();
        assert_eq!(edges, expected, "at {ts}");
        // Objects lie in the ROI or touch it, with a sensible size.
        for o in &gt.scene.objects {
            assert!(
                o.length >= o.width && o.width > 0.0 && o.length < 30.0,
                "{o:?}"
            );
            assert!((-30.0..=80.0).contains(&o.center[1]), "{o:?}");
        }
    }
    assert!(
        frames_with_lanes >= 20,
        "{frames_with_lanes} frames with lanes"
    );
    assert!(
        frames_with_edges >= 5,
        "{frames_with_edges} frames with edges"
    );
    assert!(checked_points > 500);
    // Nearly every point of the curves lies between the boundaries (measured on this log:
    // 61 of 11,360 points more than 0.1 m outside, the farthest 0.66 m, on a 90° turn).
    let far = off.iter().filter(|&&d| d > 0.1).count();
    assert!(
        far * 100 <= checked_points,
        "{far} of {checked_points} points > 0.1 m outside"
    );
}

#[test]
fn a_chosen_pose_sees_lanes_edges_and_cars() {
    let log = read_log();
    let options = Av2Options::default();
    // The middle pose of the log.
    let ts = log.poses.timestamps[log.poses.len() / 2];
    let gt = log.ground_truth(ts, &options).expect("a frame");
    println!(
        "pose {ts}: {} lanes, {} edges, {} objects, stats {:?}",
        gt.scene.lanes.len(),
        gt.scene.lanes.edges.len(),
        gt.scene.objects.len(),
        gt.stats
    );
    assert!(!gt.scene.lanes.is_empty());
    assert!(
        gt.sweep_ns
            .is_some_and(|s| (s - ts).abs() <= options.max_sweep_gap_ns)
    );
    assert!(gt.stats.objects() > 0, "{:?}", gt.stats);
    // Bike lanes join the graph when asked for, never leave it.
    let with_bikes = Av2Options {
        bike_lanes: true,
        ..Av2Options::default()
    };
    let more = log.ground_truth(ts, &with_bikes).expect("a frame");
    assert!(more.stats.lanes_near >= gt.stats.lanes_near);
    for id in &gt.lane_ids {
        assert!(more.lane_ids.contains(id));
    }
    // The same call gives the same result.
    assert_eq!(log.ground_truth(ts, &options).expect("a frame"), gt);
}

/// Links (or copies) the real log's files into `dst`.
fn link_log(dst: &Path) {
    let src = testkit::av2_log();
    std::fs::create_dir_all(dst).expect("mkdir");
    for name in [
        "calibration",
        "map",
        "city_SE3_egovehicle.feather",
        "annotations.feather",
    ] {
        std::os::unix::fs::symlink(src.join(name), dst.join(name)).expect("symlink");
    }
}

/// A small JPEG (half the camera's size in each direction).
fn jpeg(path: &Path) {
    let img = image::RgbImage::from_fn(775, 1024, |x, y| {
        image::Rgb([(x % 256) as u8, (y % 256) as u8, 90])
    });
    std::fs::create_dir_all(path.parent().expect("parent")).expect("mkdir");
    img.save(path).expect("jpeg");
}

#[test]
fn a_log_directory_with_images_goes_through_prepare() {
    let log = read_log();
    let tmp = tempfile::tempdir().expect("tempdir");
    let root = tmp.path().join("av2");
    let log_dir = root.join("val").join(LOG_ID);
    link_log(&log_dir);
    let cams = log_dir.join("sensors/cameras/ring_front_center");
    let n = log.poses.len();
    let frames: Vec<i64> = [n / 3, n / 2, 2 * n / 3]
        .iter()
        .map(|&i| log.poses.timestamps[i])
        .collect();
    for ts in &frames {
        jpeg(&cams.join(format!("{ts}.jpg")));
    }
    // A frame without an ego pose is skipped.
    let no_pose = log.poses.timestamps[0] - 1;
    jpeg(&cams.join(format!("{no_pose}.jpg")));

    let source = Av2Source::open(&root, Av2Options::default()).expect("open");
    assert_eq!(source.log_count(), 1);
    let keys = source.sample_keys();
    assert_eq!(keys.len(), 4);
    assert_eq!(keys[0], format!("{LOG_ID}_{no_pose}"));
    match source.prepare(&keys[0]).expect("prepare") {
        SampleOutcome::Skipped { reason, .. } => {
            assert_eq!(reason, sources::av2::log::skip::NO_POSE);
        }
        other => panic!("expected a skip, got {other:?}"),
    }
    let SampleOutcome::Ready(s) = source.prepare(&keys[2]).expect("prepare") else {
        panic!("expected a sample");
    };
    assert_eq!(s.split, Split::Val);
    assert!(!s.left_hand_traffic);
    assert_eq!((s.camera.width, s.camera.height), (775, 1024));
    assert!((s.camera.fx - log.camera.intrinsics.fx / 2.0).abs() < 1e-9);
    let gt = log
        .ground_truth(frames[1], &Av2Options::default())
        .expect("gt");
    assert_eq!(s.scene.lanes, gt.scene.lanes);
    assert_eq!(s.scene.objects, gt.scene.objects);

    let out = tmp.path().join("out");
    let summary =
        run_prepare(&source, &out, &PrepareOptions::default(), &|_, _| {}).expect("prepare run");
    assert_eq!((summary.samples, summary.skipped), (3, 1), "{summary:?}");
    let ds = Dataset::open(&out).expect("the dataset reads back");
    assert_eq!(ds.meta.source, "av2");
    assert_eq!(ds.samples.len(), 3);
    for (r, ts) in ds.samples.iter().zip(&frames) {
        assert_eq!(r.token, format!("{LOG_ID}_{ts}"));
        assert_eq!(r.split, Split::Val);
        assert!(!r.scene.lanes.is_empty());
        assert!(r.scene.visibility.is_some());
    }
    // A finished run is not redone.
    let again = run_prepare(&source, &out, &PrepareOptions::default(), &|_, _| {}).expect("again");
    assert!(again.already_done);
    // Two threads, one sample per chunk (the logs are shared between threads): the same
    // dataset, byte for byte.
    let out2 = tmp.path().join("out2");
    let parallel = PrepareOptions {
        threads: 2,
        chunk_size: 1,
        ..PrepareOptions::default()
    };
    let fresh = Av2Source::open(&root, Av2Options::default()).expect("open");
    let summary2 = run_prepare(&fresh, &out2, &parallel, &|_, _| {}).expect("parallel run");
    assert_eq!(summary2.samples, 3);
    for file in ["samples.jsonl", "dataset.json"] {
        let a = std::fs::read(out.join(file)).expect("read");
        let b = std::fs::read(out2.join(file)).expect("read");
        assert!(a == b, "{file} differs between 1 and 2 threads");
    }
}

#[test]
fn a_missing_file_is_an_error_naming_it() {
    let tmp = tempfile::tempdir().expect("tempdir");
    // No log at all.
    let e = Av2Source::open(tmp.path(), Av2Options::default())
        .expect_err("no logs")
        .to_string();
    assert!(
        e.contains("city_SE3_egovehicle.feather") && e.contains("found none"),
        "{e}"
    );
    // A val log without its annotations.
    let dir = tmp.path().join("val").join(LOG_ID);
    link_log(&dir);
    std::fs::remove_file(dir.join("annotations.feather")).expect("unlink");
    let e = Av2Log::read(&dir)
        .expect_err("unannotated val log")
        .to_string();
    assert!(
        e.contains("annotations.feather") && e.contains("a val log must have"),
        "{e}"
    );
    // The same log in test/ is fine, without objects.
    let test_dir = tmp.path().join("test").join(LOG_ID);
    std::fs::create_dir_all(test_dir.parent().expect("parent")).expect("mkdir");
    std::fs::rename(&dir, &test_dir).expect("move");
    let log = Av2Log::read(&test_dir).expect("unannotated test log");
    assert_eq!(
        (log.split, log.annotations.is_none()),
        (Split::Unassigned, true)
    );
    let ts = log.poses.timestamps[0];
    let gt = log
        .ground_truth(ts, &Av2Options::default())
        .expect("a frame");
    assert!(gt.scene.objects.is_empty() && gt.sweep_ns.is_none());
    // A log without its intrinsics, and one without its map.
    for (missing, expect) in [
        ("calibration", "egovehicle_SE3_sensor.feather"),
        ("map", "map"),
    ] {
        let dir = tmp.path().join(format!("no-{missing}")).join(LOG_ID);
        link_log(&dir);
        std::fs::remove_file(dir.join(missing)).expect("unlink");
        let e = Av2Log::read(&dir).expect_err("incomplete log").to_string();
        assert!(e.contains(expect) && e.contains(LOG_ID), "{e}");
        jpeg(&dir.join("sensors/cameras/ring_front_center/315967376959927221.jpg"));
        let source = Av2Source::open(&dir, Av2Options::default()).expect("open finds the log");
        let key = &source.sample_keys()[0];
        let e = source.prepare(key).expect_err("unreadable log").to_string();
        assert!(e.contains(expect), "{e}");
    }
}

#[test]
fn camera_images_must_be_named_by_distinct_timestamps() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("train").join(LOG_ID);
    link_log(&dir);
    let cams = dir.join("sensors/cameras/ring_front_center");
    std::fs::create_dir_all(&cams).expect("mkdir");
    // Other files are not frames.
    std::fs::write(cams.join("notes.txt"), "x").expect("write");
    let source = Av2Source::open(tmp.path(), Av2Options::default()).expect("open");
    assert_eq!(source.sample_keys().len(), 0);
    assert_eq!(source.logs().next(), Some((LOG_ID, Split::Train, 0)));
    std::fs::write(cams.join("frame.jpg"), "x").expect("write");
    let e = Av2Source::open(tmp.path(), Av2Options::default()).expect_err("bad name");
    assert!(
        e.to_string().contains("frame.jpg") && e.to_string().contains("<timestamp_ns>.jpg"),
        "{e}"
    );
    std::fs::remove_file(cams.join("frame.jpg")).expect("rm");
    std::fs::write(cams.join("42.jpg"), "x").expect("write");
    std::fs::write(cams.join("042.jpg"), "x").expect("write");
    let e = Av2Source::open(tmp.path(), Av2Options::default()).expect_err("twice");
    assert!(
        e.to_string().contains("second image of the timestamp 42"),
        "{e}"
    );
    // The image path is the file found.
    std::fs::remove_file(cams.join("042.jpg")).expect("rm");
    let source = Av2Source::open(tmp.path(), Av2Options::default()).expect("open");
    let key = format!("{LOG_ID}_42");
    assert_eq!(source.sample_keys(), vec![key.clone()]);
    assert_eq!(source.image_path(&key), Some(cams.join("42.jpg").as_path()));
}

#[test]
fn a_lidar_sweep_occludes_what_lies_behind_its_returns() {
    use arrow_array::{ArrayRef, Float32Array, RecordBatch};
    use std::sync::Arc;
    let real = read_log();
    let ts = real.poses.timestamps[real.poses.len() / 2];
    let sweep = real
        .annotations
        .as_ref()
        .expect("annotated")
        .nearest(ts)
        .expect("a sweep")
        .0;
    // A wall 20 m ahead of the camera at the frame, from x = -5 to 5 m, 2 m high,
    // written in the ego frame at the sweep.
    let camera_from_sweep =
        real.camera_from_city(ts).expect("pose") * real.poses.at(sweep).expect("pose");
    let sweep_from_camera = camera_from_sweep.inverse();
    let (mut xs, mut ys, mut zs) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..=200 {
        for j in 0..=4 {
            let p = sweep_from_camera
                * Point3::new(-5.0 + 0.05 * f64::from(i), 1.0 - 0.5 * f64::from(j), 20.0);
            xs.push(p.x as f32);
            ys.push(p.y as f32);
            zs.push(p.z as f32);
        }
    }
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join(LOG_ID);
    link_log(&dir);
    let lidar = dir.join("sensors/lidar");
    std::fs::create_dir_all(&lidar).expect("mkdir");
    let col = |v: Vec<f32>| -> ArrayRef { Arc::new(Float32Array::from(v)) };
    let batch = RecordBatch::try_from_iter([("x", col(xs)), ("y", col(ys)), ("z", col(zs))])
        .expect("batch");
    let file = std::fs::File::create(lidar.join(format!("{sweep}.feather"))).expect("create");
    let mut w = arrow_ipc::writer::FileWriter::try_new(file, &batch.schema()).expect("writer");
    w.write(&batch).expect("write");
    w.finish().expect("finish");

    let log = Av2Log::read(&dir).expect("log");
    assert_eq!(log.lidar_sweeps, vec![sweep]);
    let options = Av2Options::default();
    let v = log
        .lidar_visibility(ts, &options)
        .expect("reads")
        .expect("a sweep");
    assert_eq!(v.sweep_ns, sweep);
    let gt = log.ground_truth(ts, &options).expect("gt");
    assert_eq!(v.mask.count() + v.occluded, gt.visibility.count());
    let roi = Roi::default();
    let vis = |x: f64, z: f64| {
        let (r, c) = roi.cell_of([x, z]).expect("in the grid");
        v.mask.get(r, c)
    };
    assert!(vis(0.0, 10.0) && vis(3.0, 19.0), "in front of the wall");
    assert!(!vis(0.0, 25.0) && !vis(-3.0, 40.0), "behind the wall");
    assert!(!vis(10.0, 30.0), "no returns on that ray");
    // A frame far from the sweep gets none.
    let far = real.poses.timestamps[0];
    assert_eq!(log.lidar_visibility(far, &options).expect("reads"), None);
    // Through the source: the mask of the sample is the lidar's.
    jpeg(&dir.join(format!("sensors/cameras/ring_front_center/{ts}.jpg")));
    let source = Av2Source::open(&dir, options.clone()).expect("open");
    let key = format!("{LOG_ID}_{ts}");
    let SampleOutcome::Ready(s) = source.prepare(&key).expect("prepare") else {
        panic!("expected a sample");
    };
    assert_eq!(s.visibility, Some(v.mask));
    // A sweep file that is not a feather is an error naming it.
    std::fs::write(lidar.join(format!("{sweep}.feather")), "garbage").expect("write");
    let e = log
        .lidar_visibility(ts, &options)
        .expect_err("corrupt sweep")
        .to_string();
    assert!(
        e.contains(&format!("{sweep}.feather")) && e.contains("not a readable feather"),
        "{e}"
    );
}

#[test]
fn an_image_of_another_shape_is_skipped_and_a_full_size_one_keeps_the_camera() {
    let log = read_log();
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join(LOG_ID);
    link_log(&dir);
    let cams = dir.join("sensors/cameras/ring_front_center");
    std::fs::create_dir_all(&cams).expect("mkdir");
    let n = log.poses.len();
    let (a, b) = (log.poses.timestamps[n / 2], log.poses.timestamps[n / 2 + 1]);
    // Landscape instead of portrait.
    image::RgbImage::new(1024, 775)
        .save(cams.join(format!("{a}.jpg")))
        .expect("jpeg");
    image::RgbImage::new(1550, 2048)
        .save(cams.join(format!("{b}.jpg")))
        .expect("jpeg");
    let source = Av2Source::open(&dir, Av2Options::default()).expect("open");
    match source.prepare(&format!("{LOG_ID}_{a}")).expect("prepare") {
        SampleOutcome::Skipped { reason, .. } => {
            assert_eq!(reason, sources::av2::source::SKIP_IMAGE_ASPECT);
        }
        other => panic!("expected a skip, got {other:?}"),
    }
    let SampleOutcome::Ready(s) = source.prepare(&format!("{LOG_ID}_{b}")).expect("prepare") else {
        panic!("expected a sample");
    };
    assert_eq!(s.camera, log.camera.intrinsics);
    assert_eq!(s.split, Split::Unassigned);
    assert!((s.camera_height - log.camera.height()).abs() < 1e-12);
}

/// The sample's `global` pose takes a BEV point back to the city where the ground truth
/// took it from: every centerline point of the lanes in view (5 to 50 m ahead), moved into
/// the camera frame and kept as `(x, z)` as the ground truth does, lands within 0.05 m of
/// its city `(X, Y)` (measured: 0.016 m at worst; the BEV point is put on the ground below the camera; the road's slope
/// and the lane's height make the rest); the city is the map archive's.
#[test]
fn the_global_pose_takes_bev_points_back_to_the_city() {
    let log = read_log();
    assert_eq!(log.city, "PIT");
    let ts = log.poses.timestamps[log.poses.len() / 2];
    let m = log.bev_to_city(ts).expect("the pose exists");
    assert!(m.is_valid());
    let camera_from_city = log.camera_from_city(ts).expect("the pose exists");
    let (mut n, mut worst) = (0, 0.0f64);
    for line in &log.centerlines {
        for p in line {
            let q = camera_from_city * Point3::new(p[0], p[1], p[2]);
            if !(5.0..50.0).contains(&q.z) || q.x.abs() > 25.0 {
                continue;
            }
            let back = m.point([q.x, q.z]);
            worst = worst.max((back[0] - p[0]).hypot(back[1] - p[1]));
            n += 1;
        }
    }
    println!("{n} centerline points in view, worst {worst:.3} m");
    assert!(n > 20, "{n} points");
    assert!(worst < 0.05, "worst {worst} m");
    // No pose at a time the log does not have.
    assert!(log.bev_to_city(ts + 1).is_none());
}
