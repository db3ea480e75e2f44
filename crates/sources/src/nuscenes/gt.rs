//! The ground truth of one nuScenes `CAM_FRONT` key frame (docs/protocol.md §4): the pose chain,
//! the lane graph from a [`LaneMap`], the objects from the annotations, and the visibility
//! mask (field of view, and the lidar occlusion when the sweep is there).
//!
//! # The BEV transform (the reference code's)
//!
//! The map is flat (poses `x, y, yaw`), so a map point has no height. The reference code
//! takes the 4 × 4 camera → global matrix `T = ego_pose · calibrated_sensor`, keeps the
//! affine map `(x_cam, z_cam) -> (x_glob, y_glob)` (rows 0, 1 and columns 0, 2 and the
//! translation of `T`, i.e. the camera's `y = 0` plane seen from above) and inverts it:
//! a map point `(X, Y)` is at `(x, z) = A⁻¹ (X - t_x, Y - t_y)` in the BEV frame. The same
//! transform places the annotations' bottom corners. [`BevAffine`] is that map.
//!
//! # Lanes, objects, visibility
//!
//! The steps and rules are the synthetic ground truth's ([`dataset::groundtruth`], whose
//! helpers are used here): points within an L1 distance of [`NEAR_DISTANCE`] of the camera
//! (in the map frame), ROI ∩ FOV cells, the 10-cell rule, 3-control-point fits in travel
//! order, successors from the map's connectivity restricted to kept lanes, objects kept
//! when a bottom corner's cell is in the ROI ∩ FOV. Categories map to classes as the
//! devkit's `category_to_detection_name` ([`category_class`]); classes that are not in the
//! dataset's class list are left out and counted.
//!
//! The occlusion mask is the reference code's (`get_occlusion_mask`, after PON): the lidar
//! points in the camera frame are binned into rays by `x / z` (ray width `res / z_max`,
//! numpy's rounding); a grid node is occluded when no point on its ray reaches its depth.
//! The visibility mask is FOV ∧ ¬occluded; without a lidar sweep it is the FOV mask.

use geom::{BevToMap, Mask, Parametrisation, Pinhole, Point, Roi, round_half_even};
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion};
use scene::{ClassList, LaneGraph, Object, Scene};

use super::lanes::LaneMap;
use super::tables::SampleAnnotationRecord;
use dataset::groundtruth::{
    MIN_VISIBLE_CELLS, NEAR_DISTANCE, ViewGrid, fit_centerline, fov_mask, object_from_corners,
    object_in_view, successor_edges,
};

/// nuScenes categories and their detection classes (the devkit's
/// `category_to_detection_name`); every other category has no class.
pub const CATEGORY_CLASSES: &[(&str, &str)] = &[
    ("movable_object.barrier", "barrier"),
    ("vehicle.bicycle", "bicycle"),
    ("vehicle.bus.bendy", "bus"),
    ("vehicle.bus.rigid", "bus"),
    ("vehicle.car", "car"),
    ("vehicle.construction", "construction_vehicle"),
    ("vehicle.motorcycle", "motorcycle"),
    ("human.pedestrian.adult", "pedestrian"),
    ("human.pedestrian.child", "pedestrian"),
    ("human.pedestrian.construction_worker", "pedestrian"),
    ("human.pedestrian.police_officer", "pedestrian"),
    ("movable_object.trafficcone", "traffic_cone"),
    ("vehicle.trailer", "trailer"),
    ("vehicle.truck", "truck"),
];

/// The detection class of a nuScenes category ([`CATEGORY_CLASSES`]).
pub fn category_class(category: &str) -> Option<&'static str> {
    CATEGORY_CLASSES
        .iter()
        .find(|(c, _)| *c == category)
        .map(|&(_, class)| class)
}

/// A rigid transform from a nuScenes record: `translation` (metres) and `rotation`
/// (quaternion `[w, x, y, z]`, normalised here as pyquaternion does). `None` for a zero or
/// non-finite quaternion or a non-finite translation.
pub fn isometry(translation: [f64; 3], rotation: [f64; 4]) -> Option<Isometry3<f64>> {
    let [w, x, y, z] = rotation;
    let q = Quaternion::new(w, x, y, z);
    let n = q.norm();
    if !(n.is_finite() && n > 1e-12) || translation.iter().any(|v| !v.is_finite()) {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(translation[0], translation[1], translation[2]),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// The reference code's map-plane → BEV transform of a camera (see the
/// [module docs](self)).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BevAffine {
    /// The 2 × 2 block (BEV to map plane), row-major.
    fwd: [[f64; 2]; 2],
    /// Its inverse.
    inv: [[f64; 2]; 2],
    /// The camera's position in the map plane.
    origin: Point,
}

impl BevAffine {
    /// The transform of the camera with pose `camera_to_global`; `None` when the camera's
    /// x–z plane is (nearly) vertical, so that the map plane does not map onto it.
    pub fn new(camera_to_global: &Isometry3<f64>) -> Option<BevAffine> {
        let m = camera_to_global.rotation.to_rotation_matrix();
        let m = m.matrix();
        let (a, b, c, d) = (m[(0, 0)], m[(0, 2)], m[(1, 0)], m[(1, 2)]);
        let det = a * d - b * c;
        if det.is_nan() || det.abs() <= 1e-9 {
            return None;
        }
        let t = camera_to_global.translation.vector;
        Some(BevAffine {
            fwd: [[a, b], [c, d]],
            inv: [[d / det, -b / det], [-c / det, a / det]],
            origin: [t[0], t[1]],
        })
    }

    /// The camera's position in the map plane (global x, y).
    pub fn origin(&self) -> Point {
        self.origin
    }

    /// The inverse: BEV `(x, z)` onto the map plane `(X, Y)`, exactly (the sample's
    /// `global` pose).
    pub fn to_map(&self) -> BevToMap {
        let ([a, b], [c, d]) = (self.fwd[0], self.fwd[1]);
        BevToMap([[a, b, self.origin[0]], [c, d, self.origin[1]]])
    }

    /// A map-plane point `(X, Y)` in the BEV frame `(x, z)`.
    pub fn apply(&self, p: Point) -> Point {
        let (dx, dy) = (p[0] - self.origin[0], p[1] - self.origin[1]);
        [
            self.inv[0][0] * dx + self.inv[0][1] * dy,
            self.inv[1][0] * dx + self.inv[1][1] * dy,
        ]
    }
}

/// The four bottom corners of an annotation's box in the global frame, in the devkit's
/// order (`Box.bottom_corners`: front-right, front-left, rear-left, rear-right, with the
/// length along the box's x). `None` for an invalid pose.
pub fn bottom_corners(a: &SampleAnnotationRecord) -> Option<[[f64; 3]; 4]> {
    let iso = isometry(a.translation, a.rotation)?;
    let [w, l, h] = a.size;
    let local = [
        [l / 2.0, -w / 2.0, -h / 2.0],
        [l / 2.0, w / 2.0, -h / 2.0],
        [-l / 2.0, w / 2.0, -h / 2.0],
        [-l / 2.0, -w / 2.0, -h / 2.0],
    ];
    Some(local.map(|c| {
        let p = iso * Point3::new(c[0], c[1], c[2]);
        [p.x, p.y, p.z]
    }))
}

/// The camera's pitch (positive looks down) and roll relative to the vehicle's ground
/// plane, from the camera → ego rotation (ego frame: x forward, y left, z up; camera: x
/// right, y down, z forward).
pub fn pitch_roll(camera_to_ego: &UnitQuaternion<f64>) -> (f64, f64) {
    let m = camera_to_ego.to_rotation_matrix();
    let m = m.matrix();
    let forward = m.column(2);
    let pitch = (-forward[2]).atan2(forward[0].hypot(forward[1]));
    let roll = (-m[(2, 0)]).atan2(-m[(2, 1)]);
    (pitch, roll)
}

/// Reads a nuScenes lidar file (`.pcd.bin`: little-endian f32 records of 5 values x, y, z,
/// intensity, ring) and returns the points `(x, y, z)` in the sensor frame.
///
/// # Errors
/// A size that is not a whole number of records (the message says so).
pub(crate) fn parse_lidar_bin(bytes: &[u8]) -> Result<Vec<[f64; 3]>, String> {
    const RECORD: usize = 5 * 4;
    if !bytes.len().is_multiple_of(RECORD) {
        return Err(format!(
            "{} bytes is not a whole number of 20-byte points (5 little-endian f32: x, y, z, \
             intensity, ring)",
            bytes.len()
        ));
    }
    let f = |b: &[u8]| f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]]));
    Ok(bytes
        .chunks_exact(RECORD)
        .map(|r| [f(&r[0..4]), f(&r[4..8]), f(&r[8..12])])
        .collect())
}

/// The reference code's occlusion mask on the ROI grid (row 0 at the far edge): a cell is
/// occluded when no point of `points` (camera frame) on its ray lies at or beyond its depth
/// (see the [module docs](self)).
pub(crate) fn occlusion_mask(points: &[[f64; 3]], roi: &Roi) -> Mask {
    let res = roi.resolution;
    let ray_width = res / roi.z_max;
    let ray_offset = roi.x_min / ray_width;
    let max_rays = ((roi.x_max - roi.x_min) / ray_width) as usize;
    let mut max_depth = vec![0.0f64; max_rays];
    for p in points {
        let depth = p[2];
        let ray = round_half_even(p[0] / p[2] / ray_width - ray_offset);
        if ray > 0.0 && ray < max_rays as f64 && depth > 0.0 {
            let slot = &mut max_depth[ray as usize];
            *slot = slot.max(depth);
        }
    }
    let (rows, cols) = (roi.rows(), roi.cols());
    let mut occluded = Mask::new(rows, cols);
    for r in 0..rows {
        for c in 0..cols {
            let [x, z] = roi.cell_center(r, c);
            let ray = round_half_even(x / z / ray_width - ray_offset);
            let reach = if ray >= 0.0 && (ray as usize) < max_rays {
                max_depth[ray as usize]
            } else {
                0.0
            };
            if reach < z {
                occluded.set(r, c, true);
            }
        }
    }
    occluded
}

/// What [`sample_ground_truth`] found.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct NuScenesGtStats {
    /// Map centerlines with a point near the camera.
    pub lanes_near: usize,
    /// Lanes in the scene.
    pub lanes_kept: usize,
    /// Lanes with 1 to 9 visible cells (dropped).
    pub lanes_too_few_cells: usize,
    /// Edges in the scene.
    pub edges: usize,
    /// Annotations with a class in the list and a corner in view (the scene's objects).
    pub objects: usize,
    /// Annotations in view whose category has no class in the list.
    pub objects_unknown_class: usize,
    /// Annotations with an invalid pose or a degenerate footprint (left out).
    pub objects_invalid: usize,
    /// Whether a lidar sweep gave the occlusion mask.
    pub lidar: bool,
}

/// The ground truth of one view, before it becomes a dataset sample.
#[derive(Clone, Debug, PartialEq)]
pub struct SampleGroundTruth {
    /// Lanes and objects (token empty: the caller names it).
    pub scene: Scene,
    /// Visible cells (FOV ∧ ¬occluded).
    pub visibility: Mask,
    /// For each scene lane, its token in the map.
    pub lane_tokens: Vec<String>,
    /// BEV onto the map plane: where the scene lies in the log's map.
    pub bev_to_map: BevToMap,
    /// What was found.
    pub stats: NuScenesGtStats,
}

/// The inputs of [`sample_ground_truth`] for one camera view.
pub struct View<'a> {
    /// The camera's intrinsics and image size.
    pub camera: &'a Pinhole,
    /// Camera → global pose.
    pub camera_to_global: &'a Isometry3<f64>,
    /// The lidar points in the camera frame, when the sample has a sweep.
    pub lidar_in_camera: Option<&'a [[f64; 3]]>,
}

/// The ground truth of one view (see the [module docs](self)); `None` when the camera's
/// axes make the BEV transform degenerate.
pub(crate) fn sample_ground_truth<'a>(
    view: &View<'_>,
    map: &LaneMap,
    annotations: impl IntoIterator<Item = (&'a SampleAnnotationRecord, Option<&'a str>)>,
    roi: &Roi,
    classes: &ClassList,
    fit: Parametrisation,
) -> Option<SampleGroundTruth> {
    let tf = BevAffine::new(view.camera_to_global)?;
    let origin = tf.origin();
    let fov = fov_mask(roi, view.camera);
    let mut stats = NuScenesGtStats::default();

    // Lanes.
    let near = |p: &Point| (p[0] - origin[0]).abs() + (p[1] - origin[1]).abs() < NEAR_DISTANCE;
    let bbox_near = |b: &[f64; 4]| {
        let dx = (b[0] - origin[0]).max(origin[0] - b[2]).max(0.0);
        let dy = (b[1] - origin[1]).max(origin[1] - b[3]).max(0.0);
        dx + dy < NEAR_DISTANCE
    };
    let mut grid = ViewGrid::new(roi, &fov);
    let mut kept_index = vec![usize::MAX; map.lanes.len()];
    let mut kept = Vec::new();
    let mut lanes = Vec::new();
    let mut visible: Vec<Point> = Vec::new();
    for (li, lane) in map.lanes.iter().enumerate() {
        if !bbox_near(&lane.bbox) || !lane.points.iter().any(near) {
            continue;
        }
        stats.lanes_near += 1;
        let points = lane.points.iter().filter(|p| near(p)).map(|&p| tf.apply(p));
        let cells = grid.visible(points, &mut visible);
        if cells < MIN_VISIBLE_CELLS {
            if cells > 0 {
                stats.lanes_too_few_cells += 1;
            }
            continue;
        }
        let Some(centerline) = fit_centerline(&visible, roi, fit) else {
            continue;
        };
        kept_index[li] = lanes.len();
        kept.push(li);
        lanes.push(centerline);
    }
    stats.lanes_kept = lanes.len();
    let edges = successor_edges(
        kept.iter()
            .map(|&li| map.lanes[li].successors.iter().map(|&s| kept_index[s])),
    );
    stats.edges = edges.len();

    // Objects.
    let mut objects: Vec<Object> = Vec::new();
    for (a, category) in annotations {
        let Some(corners) = bottom_corners(a) else {
            stats.objects_invalid += 1;
            continue;
        };
        let bev: [Point; 4] = corners.map(|c| tf.apply([c[0], c[1]]));
        if !object_in_view(roi, &fov, &bev) {
            continue;
        }
        let class = category
            .and_then(category_class)
            .filter(|c| classes.index_of(c).is_some());
        let Some(class) = class else {
            stats.objects_unknown_class += 1;
            continue;
        };
        match object_from_corners(class, &bev) {
            Some(o) => objects.push(o),
            None => stats.objects_invalid += 1,
        }
    }
    stats.objects = objects.len();

    // Visibility.
    let mut visibility = fov;
    if let Some(points) = view.lidar_in_camera {
        stats.lidar = true;
        let occluded = occlusion_mask(points, roi);
        for r in 0..roi.rows() {
            for c in 0..roi.cols() {
                if occluded.get(r, c) {
                    visibility.set(r, c, false);
                }
            }
        }
    }

    let lane_tokens = kept.iter().map(|&li| map.lanes[li].token.clone()).collect();
    let mut scene = Scene::new("");
    scene.lanes = LaneGraph {
        lanes,
        edges,
        association: None,
    };
    scene.objects = objects;
    Some(SampleGroundTruth {
        scene,
        visibility,
        lane_tokens,
        bev_to_map: tf.to_map(),
        stats,
    })
}

/// Lidar points (sensor frame) in the camera frame, through
/// lidar → ego → global (at the sweep) and global → ego → camera (at the image).
pub(crate) fn lidar_to_camera(
    points: &[[f64; 3]],
    lidar_to_global: &Isometry3<f64>,
    camera_to_global: &Isometry3<f64>,
) -> Vec<[f64; 3]> {
    let tf = camera_to_global.inverse() * lidar_to_global;
    points
        .iter()
        .map(|p| {
            let q = tf * Point3::new(p[0], p[1], p[2]);
            [q.x, q.y, q.z]
        })
        .collect()
}

/// The unit vector of the camera's optical axis in the global frame (for tests and checks).
#[cfg(test)]
pub(crate) fn optical_axis(camera_to_global: &Isometry3<f64>) -> [f64; 3] {
    let v = camera_to_global.rotation * nalgebra::Vector3::new(0.0, 0.0, 1.0);
    [v.x, v.y, v.z]
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    /// A camera 1.5 m up, level, looking along global +x (nuScenes CAM_FRONT on an ego
    /// facing +x): camera x (right) = global -y, y (down) = -z, z (forward) = +x.
    fn camera_facing_x(x: f64, y: f64) -> Isometry3<f64> {
        let r = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
            0.0, 0.0, 1.0, //
            -1.0, 0.0, 0.0, //
            0.0, -1.0, 0.0,
        ));
        Isometry3::from_parts(
            Translation3::new(x, y, 1.5),
            UnitQuaternion::from_rotation_matrix(&r),
        )
    }

    #[test]
    fn the_affine_puts_map_points_where_the_camera_sees_them() {
        let cam = camera_facing_x(100.0, 200.0);
        let tf = BevAffine::new(&cam).expect("level camera");
        // 10 m ahead, 2 m to the left (global +y) -> x = -2, z = 10.
        let p = tf.apply([110.0, 202.0]);
        assert!(
            (p[0] + 2.0).abs() < 1e-12 && (p[1] - 10.0).abs() < 1e-12,
            "{p:?}"
        );
        let axis = optical_axis(&cam);
        assert!((axis[0] - 1.0).abs() < 1e-12);
        // The sample's pose is its exact inverse, for a pitched and rolled camera too.
        let tilted = Isometry3::from_parts(
            Translation3::new(-40.0, 7.5, 1.6),
            cam.rotation * UnitQuaternion::from_euler_angles(0.03, -0.6, 0.01),
        );
        for c in [cam, tilted] {
            let tf = BevAffine::new(&c).expect("a camera looking ahead");
            let m = tf.to_map();
            assert_eq!(m.point([0.0, 0.0]), tf.origin());
            for q in [[110.0, 202.0], [-3.0, 55.5], [0.0, 0.0]] {
                let back = m.point(tf.apply(q));
                assert!((back[0] - q[0]).abs() < 1e-9 && (back[1] - q[1]).abs() < 1e-9);
            }
        }
        // A camera looking straight down has no BEV transform.
        let down = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 10.0),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
        );
        assert!(BevAffine::new(&down).is_none());
    }

    #[test]
    fn bottom_corners_follow_the_devkit_order() {
        let a = SampleAnnotationRecord {
            token: "a".into(),
            sample_token: "s".into(),
            instance_token: "i".into(),
            visibility_token: "4".into(),
            attribute_tokens: vec![],
            translation: [10.0, 0.0, 1.0],
            size: [2.0, 4.0, 2.0],
            // Yaw 90°: the box's length runs along global +y.
            rotation: [(FRAC_PI_2 / 2.0).cos(), 0.0, 0.0, (FRAC_PI_2 / 2.0).sin()],
            prev: String::new(),
            next: String::new(),
            num_lidar_pts: 1,
            num_radar_pts: 0,
        };
        let c = bottom_corners(&a).expect("valid");
        let want = [
            [11.0, 2.0, 0.0],
            [9.0, 2.0, 0.0],
            [9.0, -2.0, 0.0],
            [11.0, -2.0, 0.0],
        ];
        for (g, w) in c.iter().zip(&want) {
            for k in 0..3 {
                assert!((g[k] - w[k]).abs() < 1e-12, "{c:?}");
            }
        }
    }

    #[test]
    fn pitch_and_roll_of_a_level_and_a_tilted_camera() {
        let level = camera_facing_x(0.0, 0.0);
        let (p, r) = pitch_roll(&level.rotation);
        assert!(p.abs() < 1e-12 && r.abs() < 1e-12, "{p} {r}");
        // Tilted 5° down: rotate about the camera's x (right) axis.
        let tilt = UnitQuaternion::from_axis_angle(&nalgebra::Vector3::x_axis(), -0.0872664626);
        let (p, r) = pitch_roll(&(level.rotation * tilt));
        assert!((p - 0.0872664626).abs() < 1e-9 && r.abs() < 1e-9, "{p} {r}");
    }

    #[test]
    fn lidar_bytes_parse_and_bad_sizes_are_errors() {
        let mut b = Vec::new();
        for v in [1.0f32, 2.0, 3.0, 0.5, 7.0] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        assert_eq!(
            parse_lidar_bin(&b).expect("one point"),
            vec![[1.0, 2.0, 3.0]]
        );
        b.pop();
        assert!(parse_lidar_bin(&b).expect_err("short").contains("19 bytes"));
    }

    #[test]
    fn cells_behind_the_farthest_return_are_occluded() {
        let roi = Roi::default();
        // One wall 20 m ahead across the whole view: one return per ray.
        let mut pts = Vec::new();
        for i in -2000..=2000 {
            pts.push([f64::from(i) * 0.01, 0.0, 20.0]);
        }
        let occ = occlusion_mask(&pts, &roi);
        // Straight ahead: visible up to 20 m, occluded beyond.
        let col = 100; // x = 0
        for r in 0..roi.rows() {
            let z = roi.cell_center(r, col)[1];
            assert_eq!(occ.get(r, col), z > 20.0, "row {r} z {z}");
        }
        // Without any return everything is occluded.
        assert_eq!(occlusion_mask(&[], &roi).count(), roi.rows() * roi.cols());
    }

    #[test]
    fn categories_map_as_the_devkit() {
        assert_eq!(category_class("vehicle.bus.bendy"), Some("bus"));
        assert_eq!(
            category_class("human.pedestrian.police_officer"),
            Some("pedestrian")
        );
        assert_eq!(category_class("animal"), None);
        assert_eq!(category_class("vehicle.emergency.ambulance"), None);
    }
}
