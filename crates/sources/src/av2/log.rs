//! One Argoverse 2 sensor log: its files, read into typed values, and the ground truth of
//! one ring_front_center frame.
//!
//! ```text
//! <log_id>/
//!   city_SE3_egovehicle.feather      ego poses (timestamp_ns, qw qx qy qz, tx_m ty_m tz_m)
//!   calibration/egovehicle_SE3_sensor.feather   sensor -> ego per sensor_name
//!   calibration/intrinsics.feather   fx_px fy_px cx_px cy_px k1 k2 k3 width_px height_px
//!   annotations.feather              3D boxes in the ego frame at lidar timestamps
//!                                    (absent for the test split)
//!   map/log_map_archive_*.json       the vector map (lane segments)
//!   sensors/cameras/ring_front_center/<timestamp_ns>.jpg
//! ```

use std::path::{Path, PathBuf};

use geom::{BevToMap, Mask, Pinhole, Point};
use nalgebra::{Isometry3, Point3 as NPoint3, Quaternion, Translation3, UnitQuaternion};
use scene::{LaneGraph, Scene};

use super::feather::{Table, invalid};
use super::map::{Av2Map, LaneSegment, Point3};
use super::{Av2Options, FRONT_CAMERA, category_class};
use dataset::groundtruth::{
    GtStats, LANE_RESOLUTION, NEAR_DISTANCE, ViewGrid, count_graph, discretise, fov_mask,
    object_from_corners, object_in_view, occlude_by_lidar, successor_edges,
};
use dataset::{DataError, Split};

/// File of the ego poses, in a log directory.
pub const POSES_FILE: &str = "city_SE3_egovehicle.feather";
/// File of the sensor extrinsics, in a log directory.
pub const EXTRINSICS_FILE: &str = "calibration/egovehicle_SE3_sensor.feather";
/// File of the camera intrinsics, in a log directory.
pub const INTRINSICS_FILE: &str = "calibration/intrinsics.feather";
/// File of the 3D box annotations, in a log directory.
pub const ANNOTATIONS_FILE: &str = "annotations.feather";
/// Directory of the lidar sweeps (`<timestamp_ns>.feather`, points x y z in the ego frame
/// at the sweep), in a log directory.
pub const LIDAR_DIR: &str = "sensors/lidar";

/// A rigid transform (rotation then translation), f64.
pub type Pose = Isometry3<f64>;

/// The pose of one row: quaternion `qw qx qy qz` (normalised here; a zero quaternion is an
/// error) and translation `tx_m ty_m tz_m`.
fn pose_columns(t: &Table) -> Result<Vec<Pose>, DataError> {
    let col = |n: &str| t.f64_column(n);
    let (qw, qx, qy, qz) = (col("qw")?, col("qx")?, col("qy")?, col("qz")?);
    let (tx, ty, tz) = (col("tx_m")?, col("ty_m")?, col("tz_m")?);
    (0..t.rows())
        .map(|i| {
            let q = Quaternion::new(qw[i], qx[i], qy[i], qz[i]);
            let norm = q.norm();
            if norm <= 1e-9 {
                return Err(invalid(
                    t.path(),
                    format!("columns `qw`, `qx`, `qy`, `qz`, row {i}"),
                    "expected a rotation quaternion, found one of zero length",
                ));
            }
            Ok(Isometry3::from_parts(
                Translation3::new(tx[i], ty[i], tz[i]),
                UnitQuaternion::from_quaternion(q),
            ))
        })
        .collect()
}

/// The ego poses of a log, by increasing timestamp: `city_SE3_egovehicle.feather`.
#[derive(Clone, Debug, PartialEq)]
pub struct EgoPoses {
    /// Timestamps (ns), increasing, without repeats.
    pub timestamps: Vec<i64>,
    /// `city <- ego` at each timestamp.
    pub city_from_ego: Vec<Pose>,
}

impl EgoPoses {
    /// Reads the file.
    pub fn read(path: &Path) -> Result<EgoPoses, DataError> {
        let t = Table::read(path)?;
        let ts = t.i64_column("timestamp_ns")?;
        let poses = pose_columns(&t)?;
        let mut rows: Vec<(i64, Pose)> = ts.into_iter().zip(poses).collect();
        rows.sort_by_key(|r| r.0);
        if let Some(w) = rows.windows(2).find(|w| w[0].0 == w[1].0) {
            return Err(invalid(
                path,
                "column `timestamp_ns`",
                format!("expected one pose per timestamp, found {} twice", w[0].0),
            ));
        }
        let (timestamps, city_from_ego) = rows.into_iter().unzip();
        Ok(EgoPoses {
            timestamps,
            city_from_ego,
        })
    }

    /// Number of poses.
    pub fn len(&self) -> usize {
        self.timestamps.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.timestamps.is_empty()
    }

    /// `city <- ego` at exactly this timestamp.
    pub fn at(&self, timestamp_ns: i64) -> Option<&Pose> {
        self.timestamps
            .binary_search(&timestamp_ns)
            .ok()
            .map(|i| &self.city_from_ego[i])
    }
}

/// A camera's calibration: extrinsics (`egovehicle_SE3_sensor`) and pinhole intrinsics.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraCalibration {
    /// `ego <- camera`; the camera frame is x right, y down, z forward.
    pub ego_from_camera: Pose,
    /// Focal lengths, principal point and image size (pixels).
    pub intrinsics: Pinhole,
    /// Radial distortion `k1, k2, k3` (not applied: the ground truth uses the pinhole
    /// model, as the reference code and av2-api's own `PinholeCamera` do).
    pub distortion: [f64; 3],
}

impl CameraCalibration {
    /// The calibration of `sensor` from the two files of a log's `calibration/`.
    pub fn read(log_dir: &Path, sensor: &str) -> Result<CameraCalibration, DataError> {
        let ext_path = log_dir.join(EXTRINSICS_FILE);
        let ext = Table::read(&ext_path)?;
        let names = ext.string_column("sensor_name")?;
        let poses = pose_columns(&ext)?;
        let row = find_sensor(&ext_path, &names, sensor)?;
        let ego_from_camera = poses[row];

        let int_path = log_dir.join(INTRINSICS_FILE);
        let int = Table::read(&int_path)?;
        let names = int.string_column("sensor_name")?;
        let row = find_sensor(&int_path, &names, sensor)?;
        let f = |n: &str| int.f64_column(n).map(|c| c[row]);
        let size = |n: &str| -> Result<u32, DataError> {
            let v = int.i64_column(n)?[row];
            u32::try_from(v).ok().filter(|&v| v > 0).ok_or_else(|| {
                invalid(
                    &int_path,
                    format!("column `{n}`, row {row}"),
                    format!("expected a positive image size, found {v}"),
                )
            })
        };
        let intrinsics = Pinhole {
            fx: f("fx_px")?,
            fy: f("fy_px")?,
            cx: f("cx_px")?,
            cy: f("cy_px")?,
            width: size("width_px")?,
            height: size("height_px")?,
        };
        if !(intrinsics.fx > 0.0 && intrinsics.fy > 0.0) {
            return Err(invalid(
                &int_path,
                format!("columns `fx_px`, `fy_px`, row {row}"),
                format!(
                    "expected positive focal lengths, found {} and {}",
                    intrinsics.fx, intrinsics.fy
                ),
            ));
        }
        Ok(CameraCalibration {
            ego_from_camera,
            intrinsics,
            distortion: [f("k1")?, f("k2")?, f("k3")?],
        })
    }

    /// Height of the camera above the ego frame's ground plane `z = 0` (metres).
    pub fn height(&self) -> f64 {
        self.ego_from_camera.translation.vector.z
    }

    /// Pitch (positive looks down) and roll (positive: clockwise as seen from behind, as
    /// [`CameraRig`](synth::world::CameraRig)) of the camera relative to the ego frame's
    /// ground plane.
    pub fn pitch_roll(&self) -> (f64, f64) {
        let r = self.ego_from_camera.rotation.to_rotation_matrix();
        let m = r.matrix();
        // Columns: the camera's right, down and forward axes in the ego frame (z up).
        let (right_z, down_z) = (m[(2, 0)], m[(2, 1)]);
        let forward = m.column(2);
        let pitch = (-forward[2]).atan2(forward[0].hypot(forward[1]));
        let roll = (-right_z).atan2(-down_z);
        (pitch, roll)
    }
}

fn find_sensor(path: &Path, names: &[String], sensor: &str) -> Result<usize, DataError> {
    names.iter().position(|n| n == sensor).ok_or_else(|| {
        invalid(
            path,
            "column `sensor_name`",
            format!(
                "expected a row for {sensor}, found only {}",
                names.join(", ")
            ),
        )
    })
}

/// One annotated 3D box (`annotations.feather`), in the ego frame at its lidar timestamp.
#[derive(Clone, Debug, PartialEq)]
pub struct Cuboid {
    /// The lidar sweep's timestamp (ns).
    pub timestamp_ns: i64,
    /// The track.
    pub track_uuid: String,
    /// The Argoverse 2 category, e.g. `REGULAR_VEHICLE`.
    pub category: String,
    /// Extent along the box's x axis (metres).
    pub length: f64,
    /// Extent along its y axis.
    pub width: f64,
    /// Extent along its z axis.
    pub height: f64,
    /// `ego <- box`: the box centre (the middle of the cuboid) and orientation.
    pub ego_from_object: Pose,
}

impl Cuboid {
    /// The four bottom corners in the box frame, in order around the footprint.
    pub fn bottom_corners(&self) -> [NPoint3<f64>; 4] {
        let (l, w, h) = (self.length / 2.0, self.width / 2.0, self.height / 2.0);
        [(l, w), (l, -w), (-l, -w), (-l, w)].map(|(x, y)| NPoint3::new(x, y, -h))
    }
}

/// The annotations of a log, grouped by lidar timestamp.
#[derive(Clone, Debug, PartialEq)]
pub struct Annotations {
    /// Every box, by increasing timestamp (file order within one timestamp).
    pub cuboids: Vec<Cuboid>,
    /// The distinct timestamps, increasing.
    pub sweeps: Vec<i64>,
    /// For each sweep, the range of its boxes in `cuboids`.
    ranges: Vec<std::ops::Range<usize>>,
}

impl Annotations {
    /// Reads `annotations.feather`.
    pub fn read(path: &Path) -> Result<Annotations, DataError> {
        let t = Table::read(path)?;
        let ts = t.i64_column("timestamp_ns")?;
        let uuid = t.string_column("track_uuid")?;
        let cat = t.string_column("category")?;
        let (l, w, h) = (
            t.f64_column("length_m")?,
            t.f64_column("width_m")?,
            t.f64_column("height_m")?,
        );
        let poses = pose_columns(&t)?;
        for (name, col) in [("length_m", &l), ("width_m", &w), ("height_m", &h)] {
            if let Some(i) = col.iter().position(|&v| v < 0.0) {
                return Err(invalid(
                    path,
                    format!("column `{name}`, row {i}"),
                    format!("expected a size of 0 or more metres, found {}", col[i]),
                ));
            }
        }
        let mut cuboids: Vec<Cuboid> = (0..t.rows())
            .map(|i| Cuboid {
                timestamp_ns: ts[i],
                track_uuid: uuid[i].clone(),
                category: cat[i].clone(),
                length: l[i],
                width: w[i],
                height: h[i],
                ego_from_object: poses[i],
            })
            .collect();
        cuboids.sort_by_key(|c| c.timestamp_ns);
        let mut sweeps = Vec::new();
        let mut ranges = Vec::new();
        let mut start = 0;
        for i in 1..=cuboids.len() {
            if i == cuboids.len() || cuboids[i].timestamp_ns != cuboids[start].timestamp_ns {
                sweeps.push(cuboids[start].timestamp_ns);
                ranges.push(start..i);
                start = i;
            }
        }
        Ok(Annotations {
            cuboids,
            sweeps,
            ranges,
        })
    }

    /// The sweep nearest to `timestamp_ns` (the earlier one on a tie) and its boxes.
    pub fn nearest(&self, timestamp_ns: i64) -> Option<(i64, &[Cuboid])> {
        let i = nearest_index(&self.sweeps, timestamp_ns)?;
        let range = self.ranges.get(i)?.clone();
        Some((self.sweeps[i], &self.cuboids[range]))
    }
}

/// Why a frame yields no sample (fixed texts: the prepare summary counts skips by them).
pub mod skip {
    /// No ego pose at the image's timestamp.
    pub const NO_POSE: &str = "no ego pose at the image timestamp";
    /// The log is annotated but no sweep is close enough in time.
    pub const NO_SWEEP: &str = "no annotated lidar sweep near the image timestamp";
    /// No ego pose at the annotated sweep's timestamp (boxes cannot be moved to the image time).
    pub const NO_SWEEP_POSE: &str = "no ego pose at the annotated sweep's timestamp";
}

/// Everything of one log that the ground truth needs, read and checked.
#[derive(Clone, Debug)]
pub struct Av2Log {
    /// The log id (its directory name).
    pub id: String,
    /// Its directory.
    pub dir: PathBuf,
    /// Its split (from the parent directory's name: `train`, `val`; anything else, `test`
    /// included, is unassigned).
    pub split: Split,
    /// Its city's code (`PIT`, `MIA`, ...: from the map archive's name
    /// `log_map_archive_<log>____<CITY>_city_<id>.json`; `unknown` when the name has none):
    /// the name of the city frame the poses are in.
    pub city: String,
    /// The vector map.
    pub map: Av2Map,
    /// Centerline of each lane of `map.lanes` (same order), city frame.
    pub centerlines: Vec<Vec<Point3>>,
    /// Ego poses.
    pub poses: EgoPoses,
    /// The front camera.
    pub camera: CameraCalibration,
    /// The boxes, `None` when the log has no `annotations.feather` (allowed for the test
    /// split and logs of no split only).
    pub annotations: Option<Annotations>,
    /// Timestamps of the lidar sweeps in `sensors/lidar/`, increasing (none when the log
    /// comes without them).
    pub lidar_sweeps: Vec<i64>,
}

/// The lidar-based visibility of a frame ([`Av2Log::lidar_visibility`]).
#[derive(Clone, Debug, PartialEq)]
pub struct LidarVisibility {
    /// The FOV mask less the cells the lidar does not see.
    pub mask: Mask,
    /// The sweep used.
    pub sweep_ns: i64,
    /// FOV cells found occluded.
    pub occluded: usize,
}

/// The points `x y z` (metres, ego frame at the sweep) of a lidar sweep file.
pub fn read_lidar_points(path: &Path) -> Result<Vec<Point3>, DataError> {
    let t = Table::read(path)?;
    let (x, y, z) = (t.f64_column("x")?, t.f64_column("y")?, t.f64_column("z")?);
    Ok((0..t.rows()).map(|i| [x[i], y[i], z[i]]).collect())
}

/// The sweep timestamps of a log's `sensors/lidar/*.feather`, increasing.
fn find_sweeps(log_dir: &Path) -> Result<Vec<i64>, DataError> {
    let dir = log_dir.join(LIDAR_DIR);
    if !dir.is_dir() {
        return Ok(Vec::new());
    }
    let read_err = |error| DataError::Read {
        path: dir.clone(),
        error,
    };
    let mut out = Vec::new();
    for e in std::fs::read_dir(&dir).map_err(read_err)? {
        let p = e.map_err(read_err)?.path();
        if p.extension().and_then(|e| e.to_str()) != Some("feather") {
            continue;
        }
        let ts = p
            .file_stem()
            .and_then(|s| s.to_str())
            .and_then(|s| s.parse::<i64>().ok())
            .ok_or_else(|| invalid(&p, "", "expected a sweep named <timestamp_ns>.feather"))?;
        out.push(ts);
    }
    out.sort_unstable();
    out.dedup();
    Ok(out)
}

/// The element of the increasing `v` nearest to `t` (the earlier one on a tie).
fn nearest_index(v: &[i64], t: i64) -> Option<usize> {
    match v.binary_search(&t) {
        Ok(i) => Some(i),
        Err(0) => (!v.is_empty()).then_some(0),
        Err(i) if i == v.len() => Some(i - 1),
        Err(i) => Some(if t - v[i - 1] <= v[i] - t { i - 1 } else { i }),
    }
}

/// The ground truth of one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Av2GroundTruth {
    /// Lanes, edges and objects (metres, the camera's BEV frame); the token is empty.
    pub scene: Scene,
    /// The horizontal-FOV mask on the ROI grid (see [`Av2Log::lidar_visibility`] for the
    /// occlusion).
    pub visibility: Mask,
    /// Map id of each lane of the scene.
    pub lane_ids: Vec<i64>,
    /// The annotated sweep used for the objects, if any.
    pub sweep_ns: Option<i64>,
    /// What was found (`connectors` counts kept lanes inside intersections; occlusion
    /// and intersection groups are not computed).
    pub stats: GtStats,
}

/// The split named by a log's parent directory.
pub(crate) fn split_of(log_dir: &Path) -> Split {
    let parent = log_dir
        .parent()
        .and_then(|p| p.file_name())
        .and_then(|n| n.to_str());
    match parent {
        Some("train") => Split::Train,
        Some("val") => Split::Val,
        _ => Split::Unassigned,
    }
}

/// The city code in a map archive's name (`..____PIT_city_47896.json` -> `PIT`).
fn city_of(archive: &Path) -> String {
    archive
        .file_name()
        .and_then(|n| n.to_str())
        .and_then(|n| n.rsplit_once("____"))
        .and_then(|(_, rest)| rest.split_once("_city_"))
        .map(|(city, _)| city)
        .filter(|c| !c.is_empty() && c.chars().all(|ch| ch.is_ascii_alphanumeric()))
        .unwrap_or("unknown")
        .to_owned()
}

impl Av2Log {
    /// Reads the log in `log_dir`.
    pub fn read(log_dir: &Path) -> Result<Av2Log, DataError> {
        let id = log_dir
            .file_name()
            .and_then(|n| n.to_str())
            .filter(|n| !n.is_empty())
            .ok_or_else(|| invalid(log_dir, "", "expected a log directory named by its log id"))?
            .to_owned();
        let archive = Av2Map::find(log_dir)?;
        let city = city_of(&archive);
        let map = Av2Map::read(&archive)?;
        let centerlines = map.lanes.iter().map(LaneSegment::centerline).collect();
        let poses = EgoPoses::read(&log_dir.join(POSES_FILE))?;
        let camera = CameraCalibration::read(log_dir, FRONT_CAMERA)?;
        let ann_path = log_dir.join(ANNOTATIONS_FILE);
        let split = split_of(log_dir);
        let annotations = if ann_path.exists() {
            Some(Annotations::read(&ann_path)?)
        } else if split == Split::Unassigned {
            None
        } else {
            // Train and val logs are annotated: a missing file is a broken copy.
            return Err(DataError::Read {
                path: ann_path,
                error: std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    format!("a {} log must have its annotations", split.name()),
                ),
            });
        };
        let lidar_sweeps = find_sweeps(log_dir)?;
        Ok(Av2Log {
            lidar_sweeps,
            city,
            id,
            dir: log_dir.to_path_buf(),
            split,
            map,
            centerlines,
            poses,
            camera,
            annotations,
        })
    }

    /// The visibility of the frame at `timestamp_ns` from the lidar sweep nearest in time
    /// (within [`Av2Options::max_sweep_gap_ns`]): the FOV mask less the cells beyond the
    /// deepest return on their ray (PON's occlusion, as the reference code; the points are
    /// moved from the ego frame at the sweep to the camera at the frame). `None` without
    /// such a sweep, or without the ego poses of the frame and the sweep.
    pub fn lidar_visibility(
        &self,
        timestamp_ns: i64,
        options: &Av2Options,
    ) -> Result<Option<LidarVisibility>, DataError> {
        let Some(i) = nearest_index(&self.lidar_sweeps, timestamp_ns) else {
            return Ok(None);
        };
        let sweep = self.lidar_sweeps[i];
        let (Some(camera_from_city), Some(city_from_sweep)) =
            (self.camera_from_city(timestamp_ns), self.poses.at(sweep))
        else {
            return Ok(None);
        };
        if (sweep - timestamp_ns).abs() > options.max_sweep_gap_ns {
            return Ok(None);
        }
        let path = self.dir.join(LIDAR_DIR).join(format!("{sweep}.feather"));
        let points = read_lidar_points(&path)?;
        let to_camera = camera_from_city * city_from_sweep;
        let mut mask = fov_mask(&options.roi, &self.camera.intrinsics);
        let occluded = occlude_by_lidar(
            &mut mask,
            &options.roi,
            points.iter().map(|p| {
                let q = to_camera * NPoint3::new(p[0], p[1], p[2]);
                [q.x, q.y, q.z]
            }),
        );
        Ok(Some(LidarVisibility {
            mask,
            sweep_ns: sweep,
            occluded,
        }))
    }

    /// BEV `(x, z)` onto the city's ground plane at `timestamp_ns` (the sample's `global`
    /// pose), if the log has the ego pose then: a BEV point is taken on the ground
    /// [`CameraCalibration::height`] below the camera, so that `(X, Y)` is where the ground
    /// truth's camera-frame `(x, z)` came from up to the ground's slope.
    pub fn bev_to_city(&self, timestamp_ns: i64) -> Option<BevToMap> {
        let city_from_camera = self.camera_from_city(timestamp_ns)?.inverse();
        let r = city_from_camera.rotation.to_rotation_matrix();
        let r = r.matrix();
        let t = city_from_camera.translation.vector;
        let h = self.camera.height();
        Some(BevToMap([
            [r[(0, 0)], r[(0, 2)], t.x + h * r[(0, 1)]],
            [r[(1, 0)], r[(1, 2)], t.y + h * r[(1, 1)]],
        ]))
    }

    /// `camera <- city` at `timestamp_ns`, if the log has the ego pose then.
    pub fn camera_from_city(&self, timestamp_ns: i64) -> Option<Pose> {
        let city_from_ego = self.poses.at(timestamp_ns)?;
        Some((city_from_ego * self.camera.ego_from_camera).inverse())
    }

    /// The ground truth of the front camera at `timestamp_ns` (docs/protocol.md §4, as for
    /// nuScenes: see the [module docs](super)), or why there is none (a [`skip`] reason).
    pub fn ground_truth(
        &self,
        timestamp_ns: i64,
        options: &Av2Options,
    ) -> Result<Av2GroundTruth, &'static str> {
        let camera_from_city = self.camera_from_city(timestamp_ns).ok_or(skip::NO_POSE)?;
        let roi = &options.roi;
        let fov = fov_mask(roi, &self.camera.intrinsics);
        let mut stats = GtStats {
            fov_cells: fov.count(),
            ..GtStats::default()
        };
        let bev = |p: &Point3| -> Point {
            let q = camera_from_city * NPoint3::new(p[0], p[1], p[2]);
            [q.x, q.z]
        };
        let eye = camera_from_city.inverse().translation.vector;
        let near = |p: &Point3| (p[0] - eye.x).abs() + (p[1] - eye.y).abs() < NEAR_DISTANCE;

        // Lanes.
        let mut grid = ViewGrid::new(roi, &fov);
        let mut kept_index = vec![usize::MAX; self.map.lanes.len()];
        let mut kept = Vec::new();
        let mut lanes = Vec::new();
        for (li, (lane, center)) in self.map.lanes.iter().zip(&self.centerlines).enumerate() {
            if !options.uses(lane.lane_type) || !center.iter().any(near) {
                continue;
            }
            stats.lanes_near += 1;
            let line: Vec<Point> = center.iter().map(bev).collect();
            let points = discretise(&line, LANE_RESOLUTION);
            let Some(centerline) = grid.centerline(points, options.fit, &mut stats) else {
                continue;
            };
            kept_index[li] = lanes.len();
            kept.push(li);
            lanes.push(centerline);
        }
        let edges = successor_edges(kept.iter().map(|&li| {
            self.map.lanes[li]
                .successors
                .iter()
                .filter_map(|&id| self.map.index_of(id).map(|j| kept_index[j]))
        }));
        stats.lanes_kept = lanes.len();
        count_graph(&edges, lanes.len(), &mut stats);
        stats.connectors = kept
            .iter()
            .filter(|&&li| self.map.lanes[li].is_intersection)
            .count();

        // Objects: the nearest annotated sweep, moved to the image time through the city
        // frame (the ego moves up to 0.5 m between a sweep and a frame 25 ms away).
        let mut objects = Vec::new();
        let mut per_class = vec![0usize; options.classes.len()];
        let mut sweep_ns = None;
        if let Some(ann) = &self.annotations {
            let (sweep, boxes) = ann
                .nearest(timestamp_ns)
                .filter(|(s, _)| (s - timestamp_ns).abs() <= options.max_sweep_gap_ns)
                .ok_or(skip::NO_SWEEP)?;
            let camera_from_sweep =
                camera_from_city * self.poses.at(sweep).ok_or(skip::NO_SWEEP_POSE)?;
            sweep_ns = Some(sweep);
            for b in boxes {
                let to_camera = camera_from_sweep * b.ego_from_object;
                let corners = b.bottom_corners().map(|c| {
                    let q = to_camera * c;
                    [q.x, q.z]
                });
                if !object_in_view(roi, &fov, &corners) {
                    continue;
                }
                let class = category_class(&b.category)
                    .and_then(|name| options.classes.index_of(name).map(|k| (name, k)));
                let Some((name, k)) = class else {
                    stats.objects_unknown_class += 1;
                    continue;
                };
                if let Some(o) = object_from_corners(name, &corners) {
                    per_class[k] += 1;
                    objects.push(o);
                }
            }
        }
        stats.objects_per_class = options
            .classes
            .names()
            .iter()
            .cloned()
            .zip(per_class)
            .collect();
        Ok(Av2GroundTruth {
            scene: Scene {
                token: String::new(),
                lanes: LaneGraph {
                    lanes,
                    edges,
                    association: None,
                },
                objects,
                visibility: None,
                semantic: None,
            },
            visibility: fov,
            lane_ids: kept.iter().map(|&li| self.map.lanes[li].id).collect(),
            sweep_ns,
            stats,
        })
    }
}
