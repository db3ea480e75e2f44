//! The synthetic world written in the nuScenes format, so that the nuScenes path (tables,
//! map expansion, arcline paths, the projection chain) is exercised end to end on data whose
//! ground truth we know: `synthetic world -> nuScenes files -> NuScenesSource -> prepare`
//! gives the ground truth that [`ground_truth`](dataset::groundtruth::ground_truth) gives
//! directly, within the rasterisation tolerance.
//!
//! # What is written
//!
//! ```text
//! DATAROOT/
//!   v1.0-<name>/*.json                 the 13 tables the devkit's NuScenes loads
//!   samples/CAM_FRONT/<log>__CAM_FRONT__<timestamp>.jpg
//!   maps/expansion/<location>.json     map expansion version 1.3 per location
//!   maps/<map token>.png               a tiny placeholder semantic-prior mask (the
//!                                      devkit checks that it exists)
//! ```
//!
//! - Sample `i` is world `i` of the seed ([`sample_rng`]`(seed, i)`, then rendered with
//!   the same stream, as `bevgraph synth` does): one scene with one key frame, one
//!   CAM_FRONT image, its ego pose and calibration, and a `sample_annotation` (with its
//!   `instance`) per object of the world.
//! - Right-hand-traffic worlds go to the location `boston-seaport`, left-hand ones to
//!   `singapore-onenorth` (the devkit's `NuScenesMap` accepts only the four real location
//!   names; nuScenes' readers derive the traffic side from the location). All the worlds of
//!   a location share its one map: world `k` of the location is translated to the `k`-th
//!   cell of a square grid whose cells are so far apart that no lane of another world comes
//!   within the ground truth's [`NEAR_DISTANCE`] of a camera: each sample sees exactly its
//!   own world. [`ExportOptions::map_worlds`] adds worlds without samples (map only), to
//!   make a real-size map (1,000+ lanes) for the speed target.
//! - Frames: the ego pose is the rig's ground position and heading (`z = 0`, a yaw
//!   quaternion); the camera sits `height` above the ego origin, rotated by the rig's pitch
//!   and roll (`calibrated_sensor`, camera -> ego); `camera_intrinsic` is the rig's pinhole.
//!   world -> ego -> camera is then the rig's own world -> camera transform.
//! - Lanes: every [`MapLane`] becomes a `lane` (road lanes) or a `lane_connector`
//!   (intersection connectors) with a polygon (the centerline offset by half the lane width
//!   each side, for the devkit's shortcuts and drawings), entry and exit edge lines, and its
//!   centerline as `arcline_path_3` entries fitted by [`fit_arclines`]; `connectivity` holds
//!   the successor links (outgoing) and their reverse (incoming).
//! - Objects: the box centre is at half its height above the ground, `size` is
//!   `[width, length, height]`, the rotation a yaw quaternion. Classes map to the nuScenes
//!   categories of [`category_of`]. Annotations carry no lidar or radar points
//!   (`num_lidar_pts = 0`: there is no lidar) and visibility bin `4`.
//! - Scene names are `synth-<seed>-<index>`: they are in neither PON split, so the
//!   prepared samples are `unassigned`.
//!
//! # Arcline tolerance
//!
//! The worldgen lanes are polylines (straight pieces, arcs, tapers and connector curves
//! sampled every 0.5 m at most). [`fit_arclines`] covers a polyline greedily by primitives
//! of constant curvature (straight: shape `LSL` with lengths `[0, L, 0]`; left arc `LSL`
//! `[L, 0, 0]`; right arc `RSR` `[L, 0, 0]`), each starting at the end pose of the previous
//! one (so the arcline chain is continuous in position and heading), each ending on a
//! polyline point, and each as long as every polyline point it covers stays within
//! [`DEFAULT_TOLERANCE`] (2 cm) of it. That is an eighth of a 0.25 m grid cell: a lane
//! point moves to another cell only when it lay within 2 cm of a cell border.

use std::collections::{BTreeMap, HashMap};
use std::io::{self, Write};
use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use geom::{Point, Rng};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion};
use serde::Serialize;

use super::map::{
    ArclinePath, Connectivity, Lane, LaneConnector, Line, MapExpansion, Node, Polygon,
};
use super::tables::{
    AttributeRecord, CalibratedSensorRecord, CategoryRecord, EgoPoseRecord, InstanceRecord,
    LogRecord, MapRecord, Record, SampleAnnotationRecord, SampleDataRecord, SampleRecord,
    SceneRecord, SensorRecord, VisibilityRecord, table_file,
};
use dataset::DataError;
use dataset::groundtruth::NEAR_DISTANCE;
use synth::render::{RenderConfig, encode_jpeg, render};
use synth::world::{CameraRig, LaneKind, MapLane, World, WorldObject};
use synth::worldgen::{WorldConfig, generate_world, sample_rng};

/// The default arcline fit tolerance, metres (see the module doc).
pub const DEFAULT_TOLERANCE: f64 = 0.02;
/// The location of right-hand-traffic worlds.
pub const RIGHT_HAND_LOCATION: &str = "boston-seaport";
/// The location of left-hand-traffic worlds.
pub const LEFT_HAND_LOCATION: &str = "singapore-onenorth";
/// The camera channel written.
pub const CHANNEL: &str = "CAM_FRONT";
/// Timestamp of sample 0 (microseconds since the epoch); sample `i` is 20 s later per `i`.
const FIRST_TIMESTAMP: i64 = 1_600_000_000_000_000;
/// The radius written for straight primitives (the devkit needs a positive one).
const STRAIGHT_RADIUS: f64 = 999.999;
/// Curvatures below this (1/m) are written as straight primitives.
const STRAIGHT_CURVATURE: f64 = 1e-6;
/// A primitive turns by at most this much (radians): keeps the distance test meaningful.
const MAX_TURN: f64 = std::f64::consts::FRAC_PI_2;
/// Polygon and edge-line vertices are taken about this far apart (metres).
const POLYGON_STEP: f64 = 2.0;

/// What to export.
#[derive(Clone, Debug, PartialEq)]
pub struct ExportOptions {
    /// The table folder's suffix: tables go to `v1.0-<name>`.
    pub name: String,
    /// Samples (one scene each).
    pub samples: usize,
    /// The world seed (sample `i` is [`sample_rng`]`(seed, i)`).
    pub seed: u64,
    /// World generator settings (image size included).
    pub world: WorldConfig,
    /// Renderer settings.
    pub render: RenderConfig,
    /// JPEG quality (1-100).
    pub quality: u8,
    /// Extra worlds put into the maps without a sample (indices `samples..`), to make the
    /// maps bigger.
    pub map_worlds: usize,
    /// Arcline fit tolerance, metres.
    pub tolerance: f64,
    /// Worker threads (at least 1).
    pub threads: usize,
}

impl Default for ExportOptions {
    fn default() -> Self {
        ExportOptions {
            name: "synth".into(),
            samples: 10,
            seed: 0,
            world: WorldConfig::default(),
            render: RenderConfig::default(),
            quality: 92,
            map_worlds: 0,
            tolerance: DEFAULT_TOLERANCE,
            threads: 1,
        }
    }
}

/// One location's map.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct LocationSummary {
    /// The location (map name).
    pub location: String,
    /// Worlds placed in its map (with or without a sample).
    pub worlds: usize,
    /// Samples on it.
    pub samples: usize,
    /// `lane` records.
    pub lanes: usize,
    /// `lane_connector` records.
    pub lane_connectors: usize,
    /// `arcline_path_3` paths over all its lanes and connectors.
    pub arcline_paths: usize,
}

/// What [`export_synthetic`] wrote.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ExportSummary {
    /// The tables' folder name, `v1.0-<name>`.
    pub version: String,
    /// Samples (= scenes).
    pub samples: usize,
    /// `sample_annotation` records.
    pub annotations: usize,
    /// Per location, in name order.
    pub locations: Vec<LocationSummary>,
    /// The largest distance of a worldgen polyline point from its fitted arclines (metres).
    pub max_fit_error: f64,
}

/// The nuScenes category written for one of our classes (`None` for a class nuScenes
/// does not have).
pub fn category_of(class: &str) -> Option<&'static str> {
    Some(match class {
        "car" => "vehicle.car",
        "truck" => "vehicle.truck",
        "bus" => "vehicle.bus.rigid",
        "trailer" => "vehicle.trailer",
        "construction_vehicle" => "vehicle.construction",
        "pedestrian" => "human.pedestrian.adult",
        "motorcycle" => "vehicle.motorcycle",
        "bicycle" => "vehicle.bicycle",
        _ => return None,
    })
}

/// A token in the nuScenes style (32 hex digits), unique per table and index.
fn token(table: u32, index: usize) -> String {
    format!("{table:08x}{index:024x}")
}

/// The `sample` token of exported sample `i` (world `i` of the seed).
pub fn sample_token(i: usize) -> String {
    token(T_SAMPLE, i)
}

// Table ids of `token`.
const T_SCENE: u32 = 1;
const T_SAMPLE: u32 = 2;
const T_SAMPLE_DATA: u32 = 3;
const T_CALIBRATED: u32 = 4;
const T_EGO_POSE: u32 = 5;
const T_ANNOTATION: u32 = 6;
const T_INSTANCE: u32 = 7;
const T_LOG: u32 = 8;
const T_MAP: u32 = 9;
const T_SENSOR: u32 = 10;
const T_CATEGORY: u32 = 11;
const T_NODE: u32 = 12;
const T_POLYGON: u32 = 13;
const T_LINE: u32 = 14;
const T_LANE: u32 = 15;

fn angle_of(v: Point) -> f64 {
    v[1].atan2(v[0])
}

fn wrap(a: f64) -> f64 {
    super::arcline::principal_value(a)
}

/// The heading of a polyline at its first point, to second order: the first chord's
/// direction corrected by half the turn to the second chord.
fn start_heading(points: &[Point]) -> f64 {
    let d = |a: Point, b: Point| [b[0] - a[0], b[1] - a[1]];
    let h0 = angle_of(d(points[0], points[1]));
    if points.len() < 3 {
        return h0;
    }
    let h1 = angle_of(d(points[1], points[2]));
    h0 - wrap(h1 - h0) / 2.0
}

/// A primitive of constant curvature from `start` (x, y, yaw) through the point `to`.
#[derive(Clone, Copy, Debug)]
struct Primitive {
    start: [f64; 3],
    kappa: f64,
    length: f64,
}

impl Primitive {
    /// The arc (or line) leaving `start` tangentially that passes through `to`; `None` if
    /// `to` lies behind, or the turn would exceed [`MAX_TURN`].
    fn through(start: [f64; 3], to: Point) -> Option<Primitive> {
        let v = [to[0] - start[0], to[1] - start[1]];
        let d = v[0].hypot(v[1]);
        if d <= 1e-9 {
            return None;
        }
        let alpha = wrap(angle_of(v) - start[2]);
        if alpha.abs() * 2.0 > MAX_TURN {
            return None;
        }
        let kappa = 2.0 * alpha.sin() / d;
        let length = if kappa.abs() < STRAIGHT_CURVATURE {
            d
        } else {
            2.0 * alpha / kappa
        };
        Some(Primitive {
            start,
            kappa,
            length,
        })
    }

    fn straight(&self) -> bool {
        self.kappa.abs() < STRAIGHT_CURVATURE
    }

    /// The distance of `q` from the primitive's circle (or line).
    fn distance(&self, q: Point) -> f64 {
        let [x, y, h] = self.start;
        let (s, c) = h.sin_cos();
        if self.straight() {
            ((q[0] - x) * -s + (q[1] - y) * c).abs()
        } else {
            let r = 1.0 / self.kappa;
            let centre = [x - r * s, y + r * c];
            ((q[0] - centre[0]).hypot(q[1] - centre[1]) - r.abs()).abs()
        }
    }

    /// The pose at the end.
    fn end(&self) -> [f64; 3] {
        let [x, y, h] = self.start;
        if self.straight() {
            let (s, c) = h.sin_cos();
            [x + self.length * c, y + self.length * s, h]
        } else {
            let r = 1.0 / self.kappa;
            let h1 = h + self.kappa * self.length;
            [
                x + r * (h1.sin() - h.sin()),
                y - r * (h1.cos() - h.cos()),
                h1,
            ]
        }
    }

    fn to_arcline(self) -> ArclinePath {
        let end = self.end();
        let (shape, radius, lengths) = if self.straight() {
            ("LSL", STRAIGHT_RADIUS, [0.0, self.length, 0.0])
        } else if self.kappa > 0.0 {
            ("LSL", 1.0 / self.kappa, [self.length, 0.0, 0.0])
        } else {
            ("RSR", -1.0 / self.kappa, [self.length, 0.0, 0.0])
        };
        ArclinePath {
            start_pose: [self.start[0], self.start[1], wrap(self.start[2])],
            end_pose: [end[0], end[1], wrap(end[2])],
            shape: shape.into(),
            radius,
            segment_length: lengths,
        }
    }
}

/// Arcline paths that follow `points` (a polyline in travel order, at least 2 distinct
/// points) within `tolerance` metres; also returns the largest distance of a polyline
/// point from its primitive. See the module doc for the method.
///
/// # Errors
/// A message for fewer than two points, repeated points that leave no direction, or a
/// polyline that turns too sharply to follow within the tolerance.
pub(crate) fn fit_arclines(
    points: &[Point],
    tolerance: f64,
) -> Result<(Vec<ArclinePath>, f64), String> {
    // Drop repeated points: they carry no direction.
    let mut pts: Vec<Point> = Vec::with_capacity(points.len());
    for &p in points {
        if pts
            .last()
            .is_none_or(|q: &Point| (p[0] - q[0]).hypot(p[1] - q[1]) > 1e-9)
        {
            pts.push(p);
        }
    }
    if pts.len() < 2 {
        return Err(format!(
            "a centerline needs two distinct points, found {}",
            pts.len()
        ));
    }
    let mut pose = [pts[0][0], pts[0][1], start_heading(&pts)];
    let mut i = 0;
    let mut out = Vec::new();
    let mut worst: f64 = 0.0;
    while i + 1 < pts.len() {
        // The longest primitive from `pose` ending on a point j > i that keeps every
        // point in i+1..=j within the tolerance.
        let mut best: Option<(usize, Primitive, f64)> = None;
        for j in i + 1..pts.len() {
            let Some(p) = Primitive::through(pose, pts[j]) else {
                break;
            };
            let err = pts[i + 1..=j]
                .iter()
                .map(|&q| p.distance(q))
                .fold(0.0, f64::max);
            if err > tolerance {
                break;
            }
            best = Some((j, p, err));
        }
        let Some((j, p, err)) = best else {
            return Err(format!(
                "cannot follow the centerline within {tolerance} m after point {i} of {} (it turns too sharply)",
                pts.len()
            ));
        };
        worst = worst.max(err);
        out.push(p.to_arcline());
        pose = p.end();
        i = j;
    }
    Ok((out, worst))
}

/// A world's samples-to-be, generated in parallel.
struct Generated {
    world: World,
    rig: CameraRig,
    /// The encoded camera image, for worlds with a sample.
    jpeg: Option<Vec<u8>>,
}

/// Where everything of one location goes.
#[derive(Default)]
struct LocationMap {
    map: MapExpansion,
    summary: LocationSummary,
}

impl LocationMap {
    fn node(&mut self, p: Point) -> String {
        let t = token(T_NODE, self.map.node.len());
        self.map.node.push(Node {
            token: t.clone(),
            x: p[0],
            y: p[1],
        });
        t
    }

    fn line(&mut self, a: Point, b: Point) -> String {
        let nodes = vec![self.node(a), self.node(b)];
        let t = token(T_LINE, self.map.line.len());
        self.map.line.push(Line {
            token: t.clone(),
            node_tokens: nodes,
        });
        t
    }

    /// Adds the lanes of `world` translated by `offset`; returns the largest fit error.
    fn add_world(&mut self, world: &World, offset: Point, tolerance: f64) -> Result<f64, String> {
        let base = self.map.lane.len() + self.map.lane_connector.len();
        let lane_token = |id: usize| token(T_LANE, base + id);
        let mut incoming: HashMap<usize, Vec<String>> = HashMap::new();
        for l in &world.lanes {
            for &s in &l.successors {
                incoming.entry(s).or_default().push(lane_token(l.id));
            }
        }
        let mut worst: f64 = 0.0;
        for l in &world.lanes {
            let pts: Vec<Point> = l
                .centerline
                .iter()
                .map(|p| [p[0] + offset[0], p[1] + offset[1]])
                .collect();
            let (paths, err) =
                fit_arclines(&pts, tolerance).map_err(|e| format!("map lane {}: {e}", l.id))?;
            worst = worst.max(err);
            let t = lane_token(l.id);
            let (polygon, from_edge, to_edge) = self.lane_outline(l, &pts);
            self.summary.arcline_paths += paths.len();
            self.map.arcline_path_3.insert(t.clone(), paths);
            self.map.connectivity.insert(
                t.clone(),
                Connectivity {
                    incoming: incoming.remove(&l.id).unwrap_or_default(),
                    outgoing: l.successors.iter().map(|&s| lane_token(s)).collect(),
                },
            );
            match l.kind {
                LaneKind::Road => {
                    self.summary.lanes += 1;
                    self.map.lane.push(Lane {
                        token: t,
                        polygon_token: polygon,
                        lane_type: "CAR".into(),
                        from_edge_line_token: from_edge,
                        to_edge_line_token: to_edge,
                        left_lane_divider_segments: Vec::new(),
                        right_lane_divider_segments: Vec::new(),
                    });
                }
                LaneKind::Connector(_) => {
                    self.summary.lane_connectors += 1;
                    self.map.lane_connector.push(LaneConnector {
                        token: t,
                        polygon_token: polygon,
                    });
                }
            }
        }
        // Lane tokens were assigned by world index: the two layers together hold every
        // index from `base`.
        debug_assert_eq!(
            self.map.lane.len() + self.map.lane_connector.len(),
            base + world.lanes.len()
        );
        self.summary.worlds += 1;
        Ok(worst)
    }

    /// The lane's polygon (its centerline `pts` offset by half its width each side) and its
    /// entry and exit edge lines; returns their tokens.
    fn lane_outline(&mut self, l: &MapLane, pts: &[Point]) -> (String, String, String) {
        let n = pts.len();
        let stride = (POLYGON_STEP / 0.5).max(1.0) as usize;
        let mut picks: Vec<usize> = (0..n).step_by(stride).collect();
        if picks.last() != Some(&(n - 1)) {
            picks.push(n - 1);
        }
        let half = l.width / 2.0;
        let side = |k: usize, sign: f64| -> Point {
            let (a, b) = if k + 1 < n { (k, k + 1) } else { (k - 1, k) };
            let d = [pts[b][0] - pts[a][0], pts[b][1] - pts[a][1]];
            let len = d[0].hypot(d[1]).max(1e-12);
            // Left normal of the travel direction.
            let nrm = [-d[1] / len, d[0] / len];
            [
                pts[k][0] + sign * half * nrm[0],
                pts[k][1] + sign * half * nrm[1],
            ]
        };
        let left: Vec<Point> = picks.iter().map(|&k| side(k, 1.0)).collect();
        let right: Vec<Point> = picks.iter().map(|&k| side(k, -1.0)).collect();
        let from = self.line(left[0], right[0]);
        let to = self.line(left[left.len() - 1], right[right.len() - 1]);
        let mut ring: Vec<String> = Vec::with_capacity(2 * picks.len());
        for &p in right.iter().chain(left.iter().rev()) {
            ring.push(self.node(p));
        }
        let t = token(T_POLYGON, self.map.polygon.len());
        self.map.polygon.push(Polygon {
            token: t.clone(),
            exterior_node_tokens: ring,
            holes: Vec::new(),
        });
        (t, from, to)
    }
}

/// The largest distance of anything of `world` (lanes, objects, the camera) from its
/// origin along either axis.
fn world_extent(g: &Generated) -> f64 {
    let lanes = g.world.lanes.iter().flat_map(|l| l.centerline.iter());
    let objects = g.world.objects.iter().flat_map(|o| o.footprint());
    lanes
        .copied()
        .chain(objects)
        .chain(std::iter::once(g.rig.position))
        .map(|p| p[0].abs().max(p[1].abs()))
        .fold(0.0, f64::max)
}

/// A yaw rotation as a quaternion `[w, x, y, z]`.
fn yaw_quaternion(yaw: f64) -> [f64; 4] {
    let (s, c) = (yaw / 2.0).sin_cos();
    [c, 0.0, 0.0, s]
}

/// The camera -> ego rotation of a rig as a quaternion `[w, x, y, z]`.
fn camera_to_ego(rig: &CameraRig) -> [f64; 4] {
    let level = CameraRig {
        heading: 0.0,
        position: [0.0, 0.0],
        ..*rig
    };
    // Rows: the camera axes in ego coordinates (ego -> camera); its transpose maps camera
    // coordinates to the ego frame.
    let r = level.rotation();
    let m = Matrix3::new(
        r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
    )
    .transpose();
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
    [q.w, q.i, q.j, q.k]
}

fn write_table<T: Serialize>(dir: &Path, name: &str, rows: &[T]) -> Result<(), DataError> {
    write_json(&dir.join(table_file(name)), rows)
}

fn write_json<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<(), DataError> {
    scene::write_atomic(path, |w| {
        serde_json::to_writer_pretty(&mut *w, value).map_err(io::Error::other)?;
        w.write_all(b"\n")
    })?;
    Ok(())
}

fn mkdir(p: &Path) -> Result<(), DataError> {
    std::fs::create_dir_all(p).map_err(|error| DataError::Write {
        path: p.to_path_buf(),
        error,
    })
}

/// Writes `opts.samples` synthetic worlds (plus `opts.map_worlds` map-only worlds) into
/// `dataroot` in the nuScenes format (see the module doc). `progress(done, total)` counts
/// generated worlds.
///
/// # Errors
/// [`DataError::Write`] / [`DataError::Scene`] for files that cannot be written,
/// [`DataError::Image`] for an image that cannot be encoded, [`DataError::BadSample`] for a
/// world whose lane cannot be fitted or whose object class has no nuScenes category.
pub fn export_synthetic(
    dataroot: &Path,
    opts: &ExportOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<ExportSummary, DataError> {
    let version = format!("v1.0-{}", opts.name);
    let table_dir = dataroot.join(&version);
    let image_dir = dataroot.join("samples").join(CHANNEL);
    let map_dir = dataroot.join("maps");
    for d in [&table_dir, &image_dir, &map_dir.join("expansion")] {
        mkdir(d)?;
    }
    let worlds = generate_all(opts, progress)?;
    let layout = Layout::new(&worlds, opts)?;
    let tables = Tables::new(&worlds, &layout, opts)?;
    for (g, data) in worlds.iter().zip(&tables.sample_data) {
        if let Some(jpeg) = &g.jpeg {
            scene::write_bytes_atomic(&dataroot.join(&data.filename), jpeg)?;
        }
    }
    tables.write(&table_dir)?;
    let mask = placeholder_mask()?;
    for r in &tables.map_records {
        scene::write_bytes_atomic(&dataroot.join(&r.filename), &mask)?;
    }
    let max_fit_error = layout.max_fit_error;
    Ok(ExportSummary {
        version,
        samples: opts.samples,
        annotations: tables.annotations.len(),
        locations: layout.write_maps(&map_dir.join("expansion"))?,
        max_fit_error,
    })
}

/// Generates (and renders) the `samples + map_worlds` worlds on `opts.threads` threads, in
/// index order; after a world fails, no new one starts and its error is returned.
fn generate_all(
    opts: &ExportOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Vec<Generated>, DataError> {
    let total = opts.samples + opts.map_worlds;
    let slots: Vec<Mutex<Option<Result<Generated, DataError>>>> =
        (0..total).map(|_| Mutex::new(None)).collect();
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let work = || {
        loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i >= total {
                return;
            }
            let r = generate(opts, i);
            let failed = r.is_err();
            if let Ok(mut s) = slots[i].lock() {
                *s = Some(r);
            }
            progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
            if failed {
                next.store(total, Ordering::Relaxed);
                return;
            }
        }
    };
    std::thread::scope(|s| {
        for _ in 1..opts.threads.clamp(1, total.max(1)) {
            s.spawn(work);
        }
        work();
    });
    let mut worlds = Vec::with_capacity(total);
    for (i, slot) in slots.into_iter().enumerate() {
        let g = slot
            .into_inner()
            .unwrap_or_else(|p| p.into_inner())
            .ok_or_else(|| DataError::BadSample {
                token: format!("world {i}"),
                message: "not generated (an earlier world failed)".into(),
            })??;
        worlds.push(g);
    }
    Ok(worlds)
}

/// The location a world's map goes to (by its traffic side).
fn location_of(g: &Generated) -> &'static str {
    if g.world.left_hand_traffic {
        LEFT_HAND_LOCATION
    } else {
        RIGHT_HAND_LOCATION
    }
}

/// The worlds laid out on their locations' maps: world `k` of a location in the `k`-th cell
/// of a square grid of cells `cell` metres wide.
struct Layout {
    /// Per location, in name order.
    maps: BTreeMap<&'static str, LocationMap>,
    /// Per world, its translation on its location's map.
    offsets: Vec<Point>,
    /// The grid's cell size (metres).
    cell: f64,
    /// The largest arcline fit error of all lanes (metres).
    max_fit_error: f64,
}

impl Layout {
    /// Places every world and adds its lanes to its location's map.
    fn new(worlds: &[Generated], opts: &ExportOptions) -> Result<Layout, DataError> {
        let extent = worlds.iter().map(world_extent).fold(0.0, f64::max);
        let cell = 2.0 * extent + 2.0 * NEAR_DISTANCE + 10.0;
        let mut per_location: BTreeMap<&'static str, usize> = BTreeMap::new();
        for g in worlds {
            *per_location.entry(location_of(g)).or_insert(0) += 1;
        }
        let mut layout = Layout {
            maps: BTreeMap::new(),
            offsets: Vec::with_capacity(worlds.len()),
            cell,
            max_fit_error: 0.0,
        };
        let mut placed: BTreeMap<&'static str, usize> = BTreeMap::new();
        for (i, g) in worlds.iter().enumerate() {
            let loc = location_of(g);
            let k = placed.entry(loc).or_insert(0);
            let cols = (per_location[loc] as f64).sqrt().ceil().max(1.0) as usize;
            let offset = [
                cell / 2.0 + (*k % cols) as f64 * cell,
                cell / 2.0 + (*k / cols) as f64 * cell,
            ];
            *k += 1;
            layout.offsets.push(offset);
            let m = layout.maps.entry(loc).or_default();
            let err = m
                .add_world(&g.world, offset, opts.tolerance)
                .map_err(|message| DataError::BadSample {
                    token: format!("world {i}"),
                    message,
                })?;
            layout.max_fit_error = layout.max_fit_error.max(err);
            if i < opts.samples {
                m.summary.samples += 1;
            }
        }
        Ok(layout)
    }

    /// Writes `<location>.json` (map expansion 1.3) per location into `dir`; returns their
    /// summaries in name order.
    fn write_maps(self, dir: &Path) -> Result<Vec<LocationSummary>, DataError> {
        let mut summaries = Vec::with_capacity(self.maps.len());
        for (loc, mut m) in self.maps {
            m.map.version = "1.3".into();
            let (mx, my) = m
                .map
                .node
                .iter()
                .fold((0.0f64, 0.0f64), |(x, y), n| (x.max(n.x), y.max(n.y)));
            m.map.canvas_edge = [mx + self.cell / 2.0, my + self.cell / 2.0];
            write_json(&dir.join(format!("{loc}.json")), &m.map)?;
            m.summary.location = loc.into();
            summaries.push(m.summary);
        }
        Ok(summaries)
    }
}

/// The 13 nuScenes tables of an export.
struct Tables {
    categories: Vec<CategoryRecord>,
    logs: Vec<LogRecord>,
    map_records: Vec<MapRecord>,
    sensors: Vec<SensorRecord>,
    visibility: Vec<VisibilityRecord>,
    scenes: Vec<SceneRecord>,
    samples: Vec<SampleRecord>,
    /// One per sample, in sample order (its `filename` is where the image goes).
    sample_data: Vec<SampleDataRecord>,
    calibrated: Vec<CalibratedSensorRecord>,
    ego_poses: Vec<EgoPoseRecord>,
    annotations: Vec<SampleAnnotationRecord>,
    instances: Vec<InstanceRecord>,
}

impl Tables {
    /// The fixed tables (categories, one log and map per location, the camera, the
    /// visibility bins), then the records of the first `opts.samples` worlds.
    fn new(
        worlds: &[Generated],
        layout: &Layout,
        opts: &ExportOptions,
    ) -> Result<Tables, DataError> {
        let classes = scene::ClassList::nuscenes_reference();
        let categories: Vec<CategoryRecord> = classes
            .names()
            .iter()
            .enumerate()
            .filter_map(|(k, c)| {
                category_of(c).map(|name| CategoryRecord {
                    token: token(T_CATEGORY, k),
                    name: name.into(),
                    description: format!("bevgraph synthetic {c}"),
                    index: None,
                })
            })
            .collect();
        let locations: Vec<&'static str> = layout.maps.keys().copied().collect();
        let logs: Vec<LogRecord> = locations
            .iter()
            .enumerate()
            .map(|(k, loc)| LogRecord {
                token: token(T_LOG, k),
                logfile: format!("synth-{}-{loc}", opts.seed),
                vehicle: "bevgraph".into(),
                date_captured: "2020-09-13".into(),
                location: (*loc).into(),
            })
            .collect();
        let map_records: Vec<MapRecord> = logs
            .iter()
            .enumerate()
            .map(|(k, log)| MapRecord {
                token: token(T_MAP, k),
                log_tokens: vec![log.token.clone()],
                category: "semantic_prior".into(),
                filename: format!("maps/{}.png", token(T_MAP, k)),
            })
            .collect();
        let sensors = vec![SensorRecord {
            token: token(T_SENSOR, 0),
            channel: CHANNEL.into(),
            modality: "camera".into(),
        }];
        let visibility: Vec<VisibilityRecord> = ["v0-40", "v40-60", "v60-80", "v80-100"]
            .iter()
            .enumerate()
            .map(|(k, level)| VisibilityRecord {
                token: format!("{}", k + 1),
                level: (*level).into(),
                description: format!("visibility of the whole object is {level} percent"),
            })
            .collect();
        let mut tables = Tables {
            categories,
            logs,
            map_records,
            sensors,
            visibility,
            scenes: Vec::new(),
            samples: Vec::new(),
            sample_data: Vec::new(),
            calibrated: Vec::new(),
            ego_poses: Vec::new(),
            annotations: Vec::new(),
            instances: Vec::new(),
        };
        for (i, g) in worlds.iter().enumerate().take(opts.samples) {
            let log = locations
                .iter()
                .position(|l| *l == location_of(g))
                .unwrap_or(0);
            tables.push_sample(i, g, layout.offsets[i], log, opts.seed)?;
        }
        Ok(tables)
    }

    /// The records of sample `i` (world `g`, translated by `offset`, on log `log`): its
    /// scene, sample, camera data, calibration, ego pose, and an annotation and an instance
    /// per object.
    fn push_sample(
        &mut self,
        i: usize,
        g: &Generated,
        offset: Point,
        log: usize,
        seed: u64,
    ) -> Result<(), DataError> {
        let timestamp = FIRST_TIMESTAMP + i as i64 * 20_000_000;
        let sample_token = self::sample_token(i);
        let log = &self.logs[log];
        let file = format!(
            "samples/{CHANNEL}/{}__{CHANNEL}__{timestamp}.jpg",
            log.logfile
        );
        self.scenes.push(SceneRecord {
            token: token(T_SCENE, i),
            log_token: log.token.clone(),
            nbr_samples: 1,
            first_sample_token: sample_token.clone(),
            last_sample_token: sample_token.clone(),
            name: format!("synth-{seed}-{i:06}"),
            description: format!("bevgraph synthetic world {i} of seed {seed}"),
        });
        self.samples.push(SampleRecord {
            token: sample_token.clone(),
            timestamp,
            prev: String::new(),
            next: String::new(),
            scene_token: token(T_SCENE, i),
        });
        let cam = g.rig.intrinsics;
        self.calibrated.push(CalibratedSensorRecord {
            token: token(T_CALIBRATED, i),
            sensor_token: token(T_SENSOR, 0),
            translation: [0.0, 0.0, g.rig.height],
            rotation: camera_to_ego(&g.rig),
            camera_intrinsic: vec![
                vec![cam.fx, 0.0, cam.cx],
                vec![0.0, cam.fy, cam.cy],
                vec![0.0, 0.0, 1.0],
            ],
        });
        self.ego_poses.push(EgoPoseRecord {
            token: token(T_EGO_POSE, i),
            timestamp,
            rotation: yaw_quaternion(g.rig.heading),
            translation: [
                g.rig.position[0] + offset[0],
                g.rig.position[1] + offset[1],
                0.0,
            ],
        });
        self.sample_data.push(SampleDataRecord {
            token: token(T_SAMPLE_DATA, i),
            sample_token: sample_token.clone(),
            ego_pose_token: token(T_EGO_POSE, i),
            calibrated_sensor_token: token(T_CALIBRATED, i),
            timestamp,
            fileformat: "jpg".into(),
            is_key_frame: true,
            height: cam.height,
            width: cam.width,
            filename: file,
            prev: String::new(),
            next: String::new(),
        });
        for o in &g.world.objects {
            let k = self.annotations.len();
            let category = self
                .category_token(&o.class)
                .ok_or_else(|| DataError::BadSample {
                    token: format!("world {i}"),
                    message: format!("object class {:?} has no nuScenes category", o.class),
                })?;
            self.instances.push(InstanceRecord {
                token: token(T_INSTANCE, k),
                category_token: category,
                nbr_annotations: 1,
                first_annotation_token: token(T_ANNOTATION, k),
                last_annotation_token: token(T_ANNOTATION, k),
            });
            self.annotations
                .push(annotation(o, offset, &sample_token, k));
        }
        Ok(())
    }

    /// The `category` token of one of our classes.
    fn category_token(&self, class: &str) -> Option<String> {
        let name = category_of(class)?;
        self.categories
            .iter()
            .find(|c| c.name == name)
            .map(|c| c.token.clone())
    }

    /// Writes every table into `dir` (`<table>.json`).
    fn write(&self, dir: &Path) -> Result<(), DataError> {
        let attributes: Vec<AttributeRecord> = Vec::new();
        write_table(dir, CategoryRecord::TABLE, &self.categories)?;
        write_table(dir, AttributeRecord::TABLE, &attributes)?;
        write_table(dir, VisibilityRecord::TABLE, &self.visibility)?;
        write_table(dir, InstanceRecord::TABLE, &self.instances)?;
        write_table(dir, SensorRecord::TABLE, &self.sensors)?;
        write_table(dir, CalibratedSensorRecord::TABLE, &self.calibrated)?;
        write_table(dir, EgoPoseRecord::TABLE, &self.ego_poses)?;
        write_table(dir, LogRecord::TABLE, &self.logs)?;
        write_table(dir, SceneRecord::TABLE, &self.scenes)?;
        write_table(dir, SampleRecord::TABLE, &self.samples)?;
        write_table(dir, SampleDataRecord::TABLE, &self.sample_data)?;
        write_table(dir, SampleAnnotationRecord::TABLE, &self.annotations)?;
        write_table(dir, MapRecord::TABLE, &self.map_records)
    }
}

fn annotation(o: &WorldObject, offset: Point, sample: &str, k: usize) -> SampleAnnotationRecord {
    SampleAnnotationRecord {
        token: token(T_ANNOTATION, k),
        sample_token: sample.into(),
        instance_token: token(T_INSTANCE, k),
        visibility_token: "4".into(),
        attribute_tokens: Vec::new(),
        translation: [
            o.center[0] + offset[0],
            o.center[1] + offset[1],
            o.height / 2.0,
        ],
        size: [o.width, o.length, o.height],
        rotation: yaw_quaternion(o.heading),
        prev: String::new(),
        next: String::new(),
        num_lidar_pts: 0,
        num_radar_pts: 0,
    }
}

/// World `i` of the export: generated from its own stream, rendered (with the same
/// stream, after the world, as `bevgraph synth`) when it has a sample.
fn generate(opts: &ExportOptions, i: usize) -> Result<Generated, DataError> {
    let mut rng: Rng = sample_rng(opts.seed, i as u64);
    let (world, rig) = generate_world(&mut rng, &opts.world);
    let jpeg = if i < opts.samples {
        let rendered = render(&world, &rig, &opts.render, &mut rng);
        Some(
            encode_jpeg(&rendered.image, opts.quality).map_err(|e| DataError::Image {
                path: format!("world {i}").into(),
                message: e.to_string(),
            })?,
        )
    } else {
        None
    };
    Ok(Generated { world, rig, jpeg })
}

/// An 8 x 8 all-drivable semantic-prior mask (PNG): the devkit only checks that the file
/// exists, and nothing of bevgraph reads it.
fn placeholder_mask() -> Result<Vec<u8>, DataError> {
    let img = image::GrayImage::from_pixel(8, 8, image::Luma([255]));
    let mut out = io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)
        .map_err(|e| DataError::Image {
            path: "maps/placeholder.png".into(),
            message: e.to_string(),
        })?;
    Ok(out.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nuscenes::arcline::{RESOLUTION, discretize_lane};

    /// The largest distance of the polyline's points from the discretised arclines, and
    /// of the discretised poses from the polyline.
    fn deviation(points: &[Point], paths: &[ArclinePath]) -> (f64, f64) {
        let poses = discretize_lane(paths, RESOLUTION).expect("discretize");
        let seg_dist = |q: Point, a: Point, b: Point| {
            let d = [b[0] - a[0], b[1] - a[1]];
            let l2 = d[0] * d[0] + d[1] * d[1];
            let t = if l2 > 0.0 {
                (((q[0] - a[0]) * d[0] + (q[1] - a[1]) * d[1]) / l2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            (q[0] - a[0] - t * d[0]).hypot(q[1] - a[1] - t * d[1])
        };
        let to_poly = |q: Point, poly: &[Point]| {
            poly.windows(2)
                .map(|w| seg_dist(q, w[0], w[1]))
                .fold(f64::INFINITY, f64::min)
        };
        let pose_pts: Vec<Point> = poses.iter().map(|p| [p[0], p[1]]).collect();
        let a = points
            .iter()
            .map(|&q| to_poly(q, &pose_pts))
            .fold(0.0, f64::max);
        let b = pose_pts
            .iter()
            .map(|&q| to_poly(q, points))
            .fold(0.0, f64::max);
        (a, b)
    }

    #[test]
    fn a_straight_line_is_one_straight_path() {
        let pts: Vec<Point> = (0..41).map(|k| [k as f64 * 0.5, 3.0]).collect();
        let (paths, err) = fit_arclines(&pts, DEFAULT_TOLERANCE).expect("fit");
        assert_eq!(paths.len(), 1);
        assert_eq!(paths[0].shape, "LSL");
        assert!((paths[0].segment_length[1] - 20.0).abs() < 1e-9);
        assert!(err < 1e-9);
        let poses = discretize_lane(&paths, RESOLUTION).expect("discretize");
        assert_eq!(poses.len(), 81);
        assert!((poses[80][0] - 20.0).abs() < 1e-9 && (poses[80][1] - 3.0).abs() < 1e-9);
    }

    #[test]
    fn arcs_are_followed_within_the_tolerance_and_turn_the_right_way() {
        for (radius, sign) in [(40.0, 1.0), (12.0, -1.0), (250.0, 1.0)] {
            // A quarter circle sampled every 0.5 m, starting at the origin heading +x.
            let n = (radius * std::f64::consts::FRAC_PI_2 / 0.5).ceil() as usize;
            let pts: Vec<Point> = (0..=n)
                .map(|k| {
                    let t = k as f64 / n as f64 * std::f64::consts::FRAC_PI_2;
                    [radius * t.sin(), sign * radius * (1.0 - t.cos())]
                })
                .collect();
            let (paths, err) = fit_arclines(&pts, DEFAULT_TOLERANCE).expect("fit");
            assert!(err <= DEFAULT_TOLERANCE);
            assert!(paths.len() <= 4, "{radius}: {} paths", paths.len());
            let want = if sign > 0.0 { "LSL" } else { "RSR" };
            assert!(paths.iter().all(|p| p.shape == want), "{paths:?}");
            for p in &paths {
                assert!((p.radius - radius).abs() / radius < 0.02, "{p:?}");
            }
            let (a, b) = deviation(&pts, &paths);
            assert!(a < 0.03 && b < 0.03, "{radius}: {a} {b}");
        }
    }

    #[test]
    fn worldgen_lanes_fit_within_the_tolerance() {
        let cfg = WorldConfig::default();
        let mut worst: f64 = 0.0;
        let mut lanes = 0;
        for i in 0..20 {
            let (w, _) = generate_world(&mut sample_rng(11, i), &cfg);
            for l in &w.lanes {
                let (paths, err) = fit_arclines(&l.centerline, DEFAULT_TOLERANCE)
                    .unwrap_or_else(|e| panic!("world {i} lane {}: {e}", l.id));
                assert!(err <= DEFAULT_TOLERANCE);
                let (a, b) = deviation(&l.centerline, &paths);
                worst = worst.max(a).max(b);
                lanes += 1;
            }
        }
        assert!(lanes > 200);
        // Chords of the polyline vs the arcs: a little more than the tolerance.
        assert!(worst < 0.05, "worst {worst}");
    }

    #[test]
    fn bad_polylines_are_errors() {
        assert!(fit_arclines(&[[0.0, 0.0]], 0.02).is_err());
        assert!(fit_arclines(&[[0.0, 0.0], [0.0, 0.0]], 0.02).is_err());
        // A hairpin: back the way it came.
        let e = fit_arclines(&[[0.0, 0.0], [1.0, 0.0], [0.0, 0.0001]], 0.02);
        assert!(e.is_err(), "{e:?}");
    }

    #[test]
    fn the_camera_chain_is_the_rigs() {
        let cfg = WorldConfig::default();
        let (_, rig) = generate_world(&mut sample_rng(5, 3), &cfg);
        let q = camera_to_ego(&rig);
        let ego = yaw_quaternion(rig.heading);
        let to_q = |q: [f64; 4]| {
            UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]))
        };
        let (cam_to_ego, ego_to_world) = (to_q(q), to_q(ego));
        let p = [rig.position[0] + 7.0, rig.position[1] - 3.0, 0.4];
        // world -> ego -> camera.
        let pe = ego_to_world.inverse()
            * nalgebra::Vector3::new(p[0] - rig.position[0], p[1] - rig.position[1], p[2]);
        let pc = cam_to_ego.inverse() * (pe - nalgebra::Vector3::new(0.0, 0.0, rig.height));
        let want = rig.world_to_camera(p);
        for k in 0..3 {
            assert!((pc[k] - want[k]).abs() < 1e-9, "{pc:?} vs {want:?}");
        }
    }
}
