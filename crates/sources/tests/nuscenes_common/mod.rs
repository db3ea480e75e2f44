//! A tiny nuScenes data root built from the real key frame in
//! `testdata/nuscenes-frame` (read in place): its calibration, ego pose and 69
//! annotated boxes written as nuScenes tables with our record types, the real image linked
//! in, and a small map expansion with lanes along the camera's view (the frame comes
//! without a map).

#![allow(dead_code)]

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;
use serde_json::Value;
use sources::nuscenes::map::{ArclinePath, Connectivity, Lane, LaneConnector, MapExpansion};
use sources::nuscenes::tables::*;

/// The real frame's directory.
pub fn frame_dir() -> PathBuf {
    testkit::testdata("nuscenes-frame")
}

/// `frame.json`, parsed; panics naming the missing path (test data must be there).
pub fn frame() -> Value {
    let path = frame_dir().join("frame.json");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("test data missing: {}: {e}", path.display()));
    // Python wrote some unknown velocities as the non-JSON `NaN`; we do not use them.
    serde_json::from_str(&text.replace("NaN", "null")).expect("frame.json parses")
}

/// A 4 × 4 row-major matrix of the frame.
pub fn mat4(v: &Value) -> Matrix4<f64> {
    let rows: Vec<Vec<f64>> = serde_json::from_value(v.clone()).expect("4 x 4 matrix");
    Matrix4::from_fn(|r, c| rows[r][c])
}

/// A 4 × 4 rigid matrix as an isometry.
pub fn iso(m: &Matrix4<f64>) -> Isometry3<f64> {
    let r = Matrix3::from_fn(|i, j| m[(i, j)]);
    // The frame's matrices are f32-rounded rotations: re-orthonormalise.
    let rot = Rotation3::from_matrix(&r);
    Isometry3::from_parts(
        Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// `[w, x, y, z]` of a rotation.
pub fn wxyz(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}

/// The poses of the frame.
pub struct FramePoses {
    /// LIDAR_TOP -> ego (at the sweep).
    pub lidar_to_ego: Isometry3<f64>,
    /// ego (at the sweep) -> global.
    pub ego_to_global: Isometry3<f64>,
    /// CAM_FRONT -> ego.
    pub cam_to_ego: Isometry3<f64>,
    /// LIDAR_TOP -> CAM_FRONT (the frame's own, which includes both ego poses).
    pub lidar_to_cam: Isometry3<f64>,
    /// ego (at the image) -> global, from the chain above.
    pub cam_ego_to_global: Isometry3<f64>,
    /// The intrinsics.
    pub k: [[f64; 3]; 3],
}

/// The frame's poses.
pub fn poses(f: &Value) -> FramePoses {
    let lidar_to_ego = iso(&mat4(&f["lidar2ego"]));
    let ego_to_global = iso(&mat4(&f["ego2global"]));
    let cam_to_ego = iso(&mat4(&f["cam_front"]["cam2ego"]));
    let lidar_to_cam = iso(&mat4(&f["cam_front"]["lidar2cam"]));
    // global <- cam ego = global <- lidar ego <- lidar <- cam <- cam ego.
    let cam_ego_to_global =
        ego_to_global * lidar_to_ego * lidar_to_cam.inverse() * cam_to_ego.inverse();
    let k: [[f64; 3]; 3] =
        serde_json::from_value(f["cam_front"]["cam2img"].clone()).expect("3 x 3 intrinsics");
    FramePoses {
        lidar_to_ego,
        ego_to_global,
        cam_to_ego,
        lidar_to_cam,
        cam_ego_to_global,
        k,
    }
}

/// One 3D box of the frame (`instances[]`), lidar frame: centre, size, yaw.
///
/// The data README says `bbox_3d`'s z is the box bottom (mmdetection3d's convention), but
/// the frame's own 2D boxes say otherwise: with z as the bottom every projected box sits
/// exactly half its height above its 2D box, with z as the centre they agree to a pixel
/// (`projected_3d_boxes_land_on_the_frames_2d_boxes`). So z is the centre here.
#[derive(Clone, Debug)]
pub struct LidarBox {
    /// Index in `instances`.
    pub index: usize,
    /// Centre (lidar frame).
    pub centre: [f64; 3],
    /// Length, width, height.
    pub lwh: [f64; 3],
    /// Yaw about the lidar's z axis, from its x axis.
    pub yaw: f64,
    /// Class name (`categories`).
    pub class: String,
}

/// The frame's 69 boxes.
pub fn lidar_boxes(f: &Value) -> Vec<LidarBox> {
    let cats = f["categories"].as_object().expect("categories");
    let name_of = |i: u64| {
        cats.iter()
            .find(|(_, v)| v.as_u64() == Some(i))
            .map(|(k, _)| k.clone())
            .expect("label in categories")
    };
    f["instances"]
        .as_array()
        .expect("instances")
        .iter()
        .enumerate()
        .map(|(index, inst)| {
            let b: Vec<f64> = serde_json::from_value(inst["bbox_3d"].clone()).expect("bbox_3d");
            LidarBox {
                index,
                centre: [b[0], b[1], b[2]],
                lwh: [b[3], b[4], b[5]],
                yaw: b[6],
                // -1: a category without a detection class.
                class: match inst["bbox_label_3d"].as_u64() {
                    Some(i) => name_of(i),
                    None => "unlabelled".to_owned(),
                },
            }
        })
        .collect()
}

/// A detection class name's nuScenes category (one per class; the frame only has classes;
/// `unlabelled`, its label -1, becomes `animal`, a category without class).
pub fn category_of(class: &str) -> &'static str {
    match class {
        "car" => "vehicle.car",
        "truck" => "vehicle.truck",
        "trailer" => "vehicle.trailer",
        "bus" => "vehicle.bus.rigid",
        "construction_vehicle" => "vehicle.construction",
        "bicycle" => "vehicle.bicycle",
        "motorcycle" => "vehicle.motorcycle",
        "pedestrian" => "human.pedestrian.adult",
        "traffic_cone" => "movable_object.trafficcone",
        "barrier" => "movable_object.barrier",
        "unlabelled" => "animal",
        other => panic!("unknown class {other}"),
    }
}

/// A box's pose in the global frame (centre, rotation): box -> global. nuScenes boxes are
/// upright in the global frame (a yaw only); the frame kept only their yaw in the tilted
/// lidar frame, so the global yaw is the direction of the box's axis there, seen from above.
pub fn box_to_global(p: &FramePoses, b: &LidarBox) -> Isometry3<f64> {
    let lidar_to_global = p.ego_to_global * p.lidar_to_ego;
    let c = lidar_to_global * nalgebra::Point3::new(b.centre[0], b.centre[1], b.centre[2]);
    let axis = lidar_to_global.rotation * Vector3::new(b.yaw.cos(), b.yaw.sin(), 0.0);
    Isometry3::from_parts(
        Translation3::new(c.x, c.y, c.z),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), axis.y.atan2(axis.x)),
    )
}

fn write_json<T: Serialize>(path: &Path, v: &T) {
    std::fs::create_dir_all(path.parent().expect("parent")).expect("mkdir");
    std::fs::write(path, serde_json::to_string(v).expect("serialise")).expect("write");
}

/// What the builder wrote.
pub struct Root {
    /// Keeps the directory alive.
    pub dir: tempfile::TempDir,
    /// The sample token.
    pub sample: String,
    /// The lane tokens that are in view, in scene order: straight ahead, its connector
    /// successor (the map also has a too-short lane and one behind the camera).
    pub lanes: Vec<String>,
}

impl Root {
    /// The data root.
    pub fn path(&self) -> &Path {
        self.dir.path()
    }

    /// The table folder.
    pub fn tables(&self) -> PathBuf {
        self.dir.path().join("v1.0-mini")
    }
}

/// The data root of the frame (see the module docs). `image` is linked into
/// `samples/CAM_FRONT/`.
pub fn build_root(image: &Path) -> Root {
    let f = frame();
    let p = poses(&f);
    let dir = tempfile::tempdir().expect("tmp");
    let root = dir.path();
    let v = root.join("v1.0-mini");
    let sample = f["sample_token"].as_str().expect("sample token").to_owned();
    let cam_sd = f["cam_front"]["sample_data_token"]
        .as_str()
        .expect("sd token")
        .to_owned();
    let ts = (f["timestamp_us"].as_f64().expect("timestamp") * 1e6) as i64;
    let location = "singapore-onenorth";

    write_json(
        &v.join("sensor.json"),
        &vec![
            SensorRecord {
                token: "sensor-cam".into(),
                channel: "CAM_FRONT".into(),
                modality: "camera".into(),
            },
            SensorRecord {
                token: "sensor-lidar".into(),
                channel: "LIDAR_TOP".into(),
                modality: "lidar".into(),
            },
        ],
    );
    let t = |i: &Isometry3<f64>| {
        let v = i.translation.vector;
        [v.x, v.y, v.z]
    };
    write_json(
        &v.join("calibrated_sensor.json"),
        &vec![
            CalibratedSensorRecord {
                token: "cs-cam".into(),
                sensor_token: "sensor-cam".into(),
                translation: t(&p.cam_to_ego),
                rotation: wxyz(&p.cam_to_ego.rotation),
                camera_intrinsic: p.k.iter().map(|r| r.to_vec()).collect(),
            },
            CalibratedSensorRecord {
                token: "cs-lidar".into(),
                sensor_token: "sensor-lidar".into(),
                translation: t(&p.lidar_to_ego),
                rotation: wxyz(&p.lidar_to_ego.rotation),
                camera_intrinsic: vec![],
            },
        ],
    );
    write_json(
        &v.join("ego_pose.json"),
        &vec![
            EgoPoseRecord {
                token: "pose-cam".into(),
                timestamp: ts,
                rotation: wxyz(&p.cam_ego_to_global.rotation),
                translation: t(&p.cam_ego_to_global),
            },
            EgoPoseRecord {
                token: "pose-lidar".into(),
                timestamp: ts,
                rotation: wxyz(&p.ego_to_global.rotation),
                translation: t(&p.ego_to_global),
            },
        ],
    );
    let image_rel = "samples/CAM_FRONT/frame.jpg";
    let image_abs = root.join(image_rel);
    std::fs::create_dir_all(image_abs.parent().expect("parent")).expect("mkdir");
    std::os::unix::fs::symlink(image, &image_abs).expect("link image");
    write_json(
        &v.join("sample_data.json"),
        &vec![
            SampleDataRecord {
                token: cam_sd,
                sample_token: sample.clone(),
                ego_pose_token: "pose-cam".into(),
                calibrated_sensor_token: "cs-cam".into(),
                timestamp: ts,
                fileformat: "jpg".into(),
                is_key_frame: true,
                height: 900,
                width: 1600,
                filename: image_rel.into(),
                prev: String::new(),
                next: String::new(),
            },
            SampleDataRecord {
                token: "sd-lidar".into(),
                sample_token: sample.clone(),
                ego_pose_token: "pose-lidar".into(),
                calibrated_sensor_token: "cs-lidar".into(),
                timestamp: ts,
                fileformat: "pcd".into(),
                is_key_frame: true,
                height: 0,
                width: 0,
                // Not there: no occlusion mask for this frame.
                filename: "samples/LIDAR_TOP/frame.pcd.bin".into(),
                prev: String::new(),
                next: String::new(),
            },
        ],
    );
    write_json(
        &v.join("log.json"),
        &vec![LogRecord {
            token: "log".into(),
            logfile: "n015-2018-07-24-11-22-45+0800".into(),
            vehicle: "n015".into(),
            date_captured: "2018-07-24".into(),
            location: location.into(),
        }],
    );
    write_json(
        &v.join("scene.json"),
        &vec![SceneRecord {
            token: "scene".into(),
            log_token: "log".into(),
            nbr_samples: 1,
            first_sample_token: sample.clone(),
            last_sample_token: sample.clone(),
            name: "scene-0061".into(),
            description: "the nuscenes-frame test data".into(),
        }],
    );
    write_json(
        &v.join("sample.json"),
        &vec![SampleRecord {
            token: sample.clone(),
            timestamp: ts,
            prev: String::new(),
            next: String::new(),
            scene_token: "scene".into(),
        }],
    );
    write_json(
        &v.join("map.json"),
        &vec![MapRecord {
            token: "map".into(),
            log_tokens: vec!["log".into()],
            category: "semantic_prior".into(),
            filename: "maps/none.png".into(),
        }],
    );
    let boxes = lidar_boxes(&f);
    let mut categories: Vec<CategoryRecord> = Vec::new();
    let mut instances = Vec::new();
    let mut annotations = Vec::new();
    for b in &boxes {
        let cat = category_of(&b.class);
        if !categories.iter().any(|c| c.name == cat) {
            categories.push(CategoryRecord {
                token: format!("cat-{cat}"),
                name: cat.into(),
                description: String::new(),
                index: None,
            });
        }
        let g = box_to_global(&p, b);
        instances.push(InstanceRecord {
            token: format!("inst-{}", b.index),
            category_token: format!("cat-{cat}"),
            nbr_annotations: 1,
            first_annotation_token: format!("ann-{}", b.index),
            last_annotation_token: format!("ann-{}", b.index),
        });
        annotations.push(SampleAnnotationRecord {
            token: format!("ann-{}", b.index),
            sample_token: sample.clone(),
            instance_token: format!("inst-{}", b.index),
            visibility_token: "4".into(),
            attribute_tokens: vec![],
            translation: t(&g),
            size: [b.lwh[1], b.lwh[0], b.lwh[2]],
            rotation: wxyz(&g.rotation),
            prev: String::new(),
            next: String::new(),
            num_lidar_pts: 1,
            num_radar_pts: 0,
        });
    }
    write_json(&v.join("category.json"), &categories);
    write_json(&v.join("instance.json"), &instances);
    write_json(&v.join("sample_annotation.json"), &annotations);
    write_json(&v.join("attribute.json"), &Vec::<AttributeRecord>::new());
    write_json(&v.join("visibility.json"), &Vec::<VisibilityRecord>::new());

    // The map: a straight lane along the camera's optical axis from 5 m to 30 m ahead, and
    // a connector continuing it 30 m -> 45 m, turning gently left.
    let cam_to_global = p.cam_ego_to_global * p.cam_to_ego;
    let ahead = |d: f64| {
        let q = cam_to_global * nalgebra::Point3::new(0.0, 0.0, d);
        [q.x, q.y]
    };
    let (a, b) = (ahead(5.0), ahead(30.0));
    let yaw = (b[1] - a[1]).atan2(b[0] - a[0]);
    let lanes = vec!["lane-ahead".to_owned(), "connector-left".to_owned()];
    let mut map = MapExpansion {
        version: "1.3".into(),
        canvas_edge: [3000.0, 3000.0],
        ..Default::default()
    };
    map.lane.push(Lane {
        token: lanes[0].clone(),
        polygon_token: "poly".into(),
        lane_type: "CAR".into(),
        from_edge_line_token: "l0".into(),
        to_edge_line_token: "l1".into(),
        left_lane_divider_segments: vec![],
        right_lane_divider_segments: vec![],
    });
    map.lane_connector.push(LaneConnector {
        token: lanes[1].clone(),
        polygon_token: "poly2".into(),
    });
    map.arcline_path_3.insert(
        lanes[0].clone(),
        vec![ArclinePath {
            start_pose: [a[0], a[1], yaw],
            end_pose: [b[0], b[1], yaw],
            shape: "LSR".into(),
            radius: 999.999,
            segment_length: [0.0, 25.0, 0.0],
        }],
    );
    let r = 100.0;
    map.arcline_path_3.insert(
        lanes[1].clone(),
        vec![ArclinePath {
            start_pose: [b[0], b[1], yaw],
            end_pose: [b[0], b[1], yaw + 0.15],
            shape: "LSL".into(),
            radius: r,
            segment_length: [15.0, 0.0, 0.0],
        }],
    );
    map.connectivity.insert(
        lanes[0].clone(),
        Connectivity {
            incoming: vec![],
            outgoing: vec![lanes[1].clone()],
        },
    );
    map.connectivity.insert(
        lanes[1].clone(),
        Connectivity {
            incoming: vec![lanes[0].clone()],
            outgoing: vec![],
        },
    );
    // Two lanes that must not be in the scene: 1.5 m long 12 m ahead (fewer than 10 cells),
    // and 20 m behind the camera; the first claims the straight lane as its successor.
    for (token, from, to) in [("lane-short", 12.0, 13.5), ("lane-behind", -30.0, -20.0)] {
        let (s, e) = (ahead(from), ahead(to));
        map.lane.push(Lane {
            token: token.into(),
            polygon_token: "poly3".into(),
            lane_type: "CAR".into(),
            from_edge_line_token: "l2".into(),
            to_edge_line_token: "l3".into(),
            left_lane_divider_segments: vec![],
            right_lane_divider_segments: vec![],
        });
        map.arcline_path_3.insert(
            token.into(),
            vec![ArclinePath {
                start_pose: [s[0], s[1], yaw],
                end_pose: [e[0], e[1], yaw],
                shape: "RSL".into(),
                radius: 999.999,
                segment_length: [0.0, to - from, 0.0],
            }],
        );
    }
    map.connectivity.insert(
        "lane-short".into(),
        Connectivity {
            incoming: vec![],
            outgoing: vec![lanes[0].clone()],
        },
    );
    write_json(&root.join(format!("maps/expansion/{location}.json")), &map);
    Root { dir, sample, lanes }
}
