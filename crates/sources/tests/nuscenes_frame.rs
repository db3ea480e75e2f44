//! The real nuScenes key frame (`testdata/nuscenes-frame`, read in place) through our
//! readers and ground truth: the 3D boxes projected with our pose chain land on the frame's
//! own 2D boxes, the BEV boxes of the visible objects are where the frame's independent
//! lidar → camera matrix puts them, and lanes of a map along the view come out as the
//! geometry says.

use crate::nuscenes_common::*;
use dataset::{Dataset, Split};
use geom::{BevBox, Pinhole, Point, Roi};
use nalgebra::{Isometry3, Point3, Vector3};
use scene::ClassList;
use sources::nuscenes::gt::{bottom_corners, isometry};
use sources::nuscenes::{NuScenes, NuScenesOptions, NuScenesSource};
use sources::prepare::{PrepareOptions, PrepareSource, SampleOutcome, run_prepare};

/// Camera -> global of the frame's CAM_FRONT as our readers build it from the tables.
fn camera_to_global(db: &NuScenes) -> (Isometry3<f64>, Pinhole) {
    let cs = db
        .calibrated_sensor
        .get("cs-cam")
        .expect("camera calibration");
    let pose = db.ego_pose.get("pose-cam").expect("camera ego pose");
    let ego_from_cam = isometry(cs.translation, cs.rotation).expect("valid");
    let global_from_ego = isometry(pose.translation, pose.rotation).expect("valid");
    let k = &cs.camera_intrinsic;
    let cam = Pinhole {
        fx: k[0][0],
        fy: k[1][1],
        cx: k[0][2],
        cy: k[1][2],
        width: 1600,
        height: 900,
    };
    (global_from_ego * ego_from_cam, cam)
}

#[test]
fn projected_3d_boxes_land_on_the_frames_2d_boxes() {
    let root = build_root(&frame_dir().join("CAM_FRONT.jpg"));
    let db = NuScenes::open(root.path(), None).expect("tables");
    let (cam_to_global, cam) = camera_to_global(&db);
    let global_to_cam = cam_to_global.inverse();
    let f = frame();
    // Every annotation's 8 corners in the camera frame, from the tables alone.
    let boxes: Vec<(String, Vec<[f64; 3]>, [f64; 3])> = db
        .annotations(&root.sample)
        .map(|a| {
            let bottom = bottom_corners(a).expect("valid box");
            let up = isometry(a.translation, a.rotation).expect("valid").rotation
                * Vector3::new(0.0, 0.0, a.size[2]);
            let mut corners = Vec::new();
            for c in bottom {
                for lift in [0.0, 1.0] {
                    let g = Point3::new(c[0], c[1], c[2]) + up * lift;
                    let q = global_to_cam * g;
                    corners.push([q.x, q.y, q.z]);
                }
            }
            let m =
                global_to_cam * Point3::new(a.translation[0], a.translation[1], a.translation[2]);
            (a.token.clone(), corners, [m.x, m.y, m.z])
        })
        .collect();
    assert_eq!(boxes.len(), 69);

    let cam_instances = f["cam_front_instances"].as_array().expect("instances");
    assert_eq!(cam_instances.len(), 47);
    let (mut inside_checked, mut worst_px, mut worst_m) = (0, 0.0f64, 0.0f64);
    for inst in cam_instances {
        let b3: Vec<f64> = serde_json::from_value(inst["bbox_3d"].clone()).expect("bbox_3d");
        let b2: Vec<f64> = serde_json::from_value(inst["bbox"].clone()).expect("bbox");
        // The frame's camera boxes: [x, y, z] is the box centre (see `LidarBox`).
        let (token, corners, _) = boxes
            .iter()
            .min_by(|a, b| {
                let d = |m: &[f64; 3]| {
                    (m[0] - b3[0]).powi(2) + (m[1] - b3[1]).powi(2) + (m[2] - b3[2]).powi(2)
                };
                d(&a.2).total_cmp(&d(&b.2))
            })
            .expect("boxes");
        let (_, _, mid) = boxes.iter().find(|b| &b.0 == token).expect("found");
        let dist =
            ((mid[0] - b3[0]).powi(2) + (mid[1] - b3[1]).powi(2) + (mid[2] - b3[2]).powi(2)).sqrt();
        worst_m = worst_m.max(dist);
        assert!(dist < 0.1, "{token}: centre {mid:?} vs the frame's {b3:?}");
        let px: Vec<Point> = corners
            .iter()
            .map(|c| cam.project(*c).expect("in front of the camera"))
            .collect();
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in &px {
            lo = [lo[0].min(p[0]), lo[1].min(p[1])];
            hi = [hi[0].max(p[0]), hi[1].max(p[1])];
        }
        let fully_inside = lo[0] > 0.0 && lo[1] > 0.0 && hi[0] < 1600.0 && hi[1] < 900.0;
        if fully_inside {
            let ours = [lo[0], lo[1], hi[0], hi[1]];
            for k in 0..4 {
                worst_px = worst_px.max((ours[k] - b2[k]).abs());
                assert!(
                    (ours[k] - b2[k]).abs() < 1.0,
                    "{token}: projected box {ours:?} vs the frame's 2D box {b2:?}"
                );
            }
            inside_checked += 1;
        } else {
            // Cut by the image border: the clipped box covers the frame's box.
            let clip = [
                lo[0].max(0.0),
                lo[1].max(0.0),
                hi[0].min(1600.0),
                hi[1].min(900.0),
            ];
            let inter = (clip[2].min(b2[2]) - clip[0].max(b2[0])).max(0.0)
                * (clip[3].min(b2[3]) - clip[1].max(b2[1])).max(0.0);
            let area = |b: &[f64]| (b[2] - b[0]) * (b[3] - b[1]);
            let iou = inter / (area(&clip) + area(&b2) - inter);
            assert!(iou > 0.8, "{token}: clipped {clip:?} vs {b2:?}: IoU {iou}");
        }
    }
    assert!(
        inside_checked >= 20,
        "only {inside_checked} boxes fully inside"
    );
    eprintln!(
        "{inside_checked} boxes fully inside the image: worst corner error {worst_px:.3} px; \
         worst 3D centre error {worst_m:.4} m"
    );
}

#[test]
fn bev_boxes_and_lanes_are_where_the_projection_chain_says() {
    let root = build_root(&frame_dir().join("CAM_FRONT.jpg"));
    let src =
        NuScenesSource::open(root.path(), None, NuScenesOptions::default()).expect("source opens");
    assert_eq!(src.sample_keys(), vec![root.sample.clone()]);
    let SampleOutcome::Ready(s) = src.prepare(&root.sample).expect("prepares") else {
        panic!("skipped");
    };
    assert_eq!(s.token, root.sample);
    assert_eq!(s.split, Split::Train, "scene-0061 is a PON training scene");
    assert!(s.left_hand_traffic, "Singapore keeps left");
    assert!((s.camera_height - 1.5109575986862183).abs() < 1e-9);
    assert!(
        s.pitch.abs() < 0.02 && s.roll.abs() < 0.02,
        "{} {}",
        s.pitch,
        s.roll
    );
    assert!(s.image.is_file());
    assert_eq!((s.camera.width, s.camera.height), (1600, 900));
    // No lidar sweep file: the visibility is the field of view.
    let roi = Roi::default();
    let fov = dataset::groundtruth::fov_mask(&roi, &s.camera);
    assert_eq!(s.visibility.as_ref().expect("mask"), &fov);

    // Expected BEV boxes through the frame's own lidar -> camera matrix (independent of
    // our quaternions and tables).
    let f = frame();
    let p = poses(&f);
    let classes = ClassList::paper();
    let in_view = |c: &Point, margin: f64| {
        c[0] >= roi.x_min - margin
            && c[0] <= roi.x_max + margin
            && c[1] >= roi.z_min - margin
            && c[1] <= roi.z_max + margin
            && (s.camera.in_horizontal_fov(c[0] + margin, c[1])
                || s.camera.in_horizontal_fov(c[0] - margin, c[1]))
    };
    let strictly_in_view = |c: &Point, margin: f64| {
        roi.contains([c[0] - margin, c[1] - margin])
            && roi.contains([c[0] + margin, c[1] + margin])
            && s.camera.in_horizontal_fov(c[0] + margin, c[1])
            && s.camera.in_horizontal_fov(c[0] - margin, c[1])
    };
    let mut expected: Vec<(BevBox, String, bool, bool)> = Vec::new();
    for b in lidar_boxes(&f) {
        if classes.index_of(&b.class).is_none() {
            continue;
        }
        let (sy, cy) = b.yaw.sin_cos();
        let (l, w) = (b.lwh[0] / 2.0, b.lwh[1] / 2.0);
        let corners: [Point; 4] = [[l, -w], [l, w], [-l, w], [-l, -w]].map(|[dx, dy]| {
            let q = p.lidar_to_cam
                * Point3::new(
                    b.centre[0] + cy * dx - sy * dy,
                    b.centre[1] + sy * dx + cy * dy,
                    b.centre[2] - b.lwh[2] / 2.0,
                );
            [q.x, q.z]
        });
        let bev = BevBox::from_corners(&corners).expect("box");
        let maybe = corners.iter().any(|c| in_view(c, 0.3));
        let surely = corners.iter().any(|c| strictly_in_view(c, 0.3));
        expected.push((bev, b.class, maybe, surely));
    }
    let mut worst = 0.0f64;
    let mut matched = vec![false; expected.len()];
    for o in &s.scene.objects {
        let (i, e) = expected
            .iter()
            .enumerate()
            .filter(|(_, e)| e.1 == o.class)
            .min_by(|a, b| {
                let d = |e: &BevBox| (e.center[0] - o.center[0]).hypot(e.center[1] - o.center[1]);
                d(&a.1.0).total_cmp(&d(&b.1.0))
            })
            .expect("a box of the class");
        let d = (e.0.center[0] - o.center[0]).hypot(e.0.center[1] - o.center[1]);
        worst = worst.max(d);
        assert!(
            d < 0.1,
            "{} at {:?}: expected {:?} ({d} m)",
            o.class,
            o.center,
            e.0.center
        );
        assert!((e.0.length - o.length).abs() < 0.01 && (e.0.width - o.width).abs() < 0.01);
        let dy = (e.0.yaw - o.yaw).rem_euclid(std::f64::consts::PI);
        assert!(
            dy.min(std::f64::consts::PI - dy) < 0.01,
            "yaw {} vs {}",
            o.yaw,
            e.0.yaw
        );
        assert!(e.2, "{} at {:?} is not in view", o.class, o.center);
        matched[i] = true;
    }
    for (e, m) in expected.iter().zip(&matched) {
        assert!(
            !e.3 || *m,
            "{} at {:?} is in view but not in the scene",
            e.1,
            e.0.center
        );
    }
    assert!(
        s.scene.objects.len() >= 10,
        "{} objects",
        s.scene.objects.len()
    );
    eprintln!(
        "{} objects in view, worst BEV centre error {worst:.4} m",
        s.scene.objects.len()
    );

    // Lanes: the straight lane 5 -> 30 m ahead and its successor curving left.
    let lanes = &s.scene.lanes;
    assert_eq!(lanes.lanes.len(), 2, "{lanes:?}");
    assert_eq!(lanes.edges, vec![[0, 1]]);
    let straight = &lanes.lanes[0].points;
    for q in straight {
        assert!(q[0].abs() < 0.3, "straight lane off the axis: {straight:?}");
    }
    assert!((straight[0][1] - 5.0).abs() < 0.5 && (straight[2][1] - 30.0).abs() < 0.5);
    let curve = &lanes.lanes[1].points;
    assert!((curve[0][1] - 30.0).abs() < 0.5, "{curve:?}");
    assert!(
        curve[2][0] < -0.5,
        "the connector turns left (negative x): {curve:?}"
    );
}

#[test]
fn the_prepare_driver_writes_the_frame_as_a_dataset() {
    let root = build_root(&frame_dir().join("CAM_FRONT.jpg"));
    let src = NuScenesSource::open(root.path(), Some("v1.0-mini"), NuScenesOptions::default())
        .expect("source opens");
    let out = tempfile::tempdir().expect("tmp");
    let summary =
        run_prepare(&src, out.path(), &PrepareOptions::default(), &|_, _| {}).expect("runs");
    assert_eq!(summary.samples, 1, "{summary:?}");
    assert_eq!(summary.skipped, 0);
    assert_eq!(summary.lanes, 2);
    let ds = Dataset::open(out.path()).expect("reads back");
    assert_eq!(ds.samples.len(), 1);
    assert_eq!(ds.samples[0].token, root.sample);
}
