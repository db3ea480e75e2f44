//! Lane graphs out to map tools and planners: a [`Scene`]'s centerlines, successor edges and
//! objects written as a Lanelet2 map ([`lanelet2`], OSM XML), an OpenDRIVE map
//! ([`opendrive`]) or GeoJSON ([`geojson`]).
//!
//! # Frames
//!
//! A scene is in the camera's BEV frame (x right, z forward, metres). The map's local
//! frame takes BEV x as local x (east) and BEV z as local y (north); local coordinates
//! become latitude and longitude by the local tangent plane (east-north-up on WGS84) at
//! [`MapOptions::origin`] ([`LocalFrame`]), as Lanelet2's `LocalCartesianProjector` reads
//! them back. [`scene_on_map`] moves a scene onto a dataset's global frame first (a
//! sample's recorded [`BevToMap`]), so that local x and y are the map's X (east) and Y
//! (north).
//!
//! # Geometry
//!
//! Each kept centerline (score above [`MapOptions::min_score`], or any GT lane) is sampled
//! about [`MapOptions::step`] apart ([`LaneMap`]). The scene's successor edges join lane
//! ends into junctions as the pictures merge them ([`scene::merge_junctions`]): every end in
//! a junction moves to the junction's centre, so a lane and its successors meet in one
//! point, and they share one direction there (the mean of the joined ends' directions): a
//! curve with an end in a junction is raised to a cubic (the same curve) whose end leg is
//! turned onto that direction, its length kept, so successive lanes join without a kink.
//! The left and right boundaries of a lanelet are the centerline offset by half of
//! [`MapOptions::lane_width`] along its normal; at a junction both boundaries use the
//! junction's direction, so successors share their boundary end points.

pub mod geojson;
pub mod lanelet2;
pub mod opendrive;

use geom::{BevToMap, Bezier, Point};
use scene::{LaneGraph, Object, Scene};

/// `scene` moved from its BEV frame onto its map's ground plane by `m`, as a scene whose
/// `x` is the map's X (east) and `z` its Y (north): lanes' control points (an affine map
/// keeps a Bezier curve a Bezier curve of the mapped points), object centres, headings and
/// extents (along the mapped heading and across it).
pub fn scene_on_map(scene: &Scene, m: &BevToMap) -> Scene {
    let mut out = scene.clone();
    for lane in &mut out.lanes.lanes {
        for p in &mut lane.points {
            *p = m.point(*p);
        }
    }
    for o in &mut out.objects {
        let (s, c) = o.yaw.sin_cos();
        let along = m.vector([c, s]);
        let across = m.vector([-s, c]);
        *o = Object {
            center: m.point(o.center),
            length: o.length * along[0].hypot(along[1]),
            width: o.width * across[0].hypot(across[1]),
            yaw: Object::normalize_yaw(along[1].atan2(along[0])),
            ..o.clone()
        };
    }
    out
}

/// How a scene becomes a map.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapOptions {
    /// Lane width (metres): the boundaries are half of it either side of the centerline.
    pub lane_width: f64,
    /// The latitude and longitude (degrees) of the local frame's origin.
    pub origin: [f64; 2],
    /// The spacing of the centerline samples (metres, about: they are uniform in the
    /// curve's parameter).
    pub step: f64,
    /// Predicted lanes and objects with a score at or below this are left out (the
    /// protocol's lane threshold, 0.3); lanes and objects without a score are kept.
    pub min_score: f64,
}

impl Default for MapOptions {
    fn default() -> Self {
        MapOptions {
            lane_width: 3.5,
            origin: [0.0, 0.0],
            step: 0.5,
            min_score: 0.3,
        }
    }
}

/// The local tangent plane at an origin: local `(x east, y north)` metres in that plane to
/// latitude and longitude (WGS84, degrees; the height above the ellipsoid, 0.2 mm at 50 m,
/// is dropped).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocalFrame {
    lat0: f64,
    lon0: f64,
}

impl LocalFrame {
    /// The frame at `[lat, lon]` (degrees).
    pub fn new([lat, lon]: [f64; 2]) -> Self {
        LocalFrame {
            lat0: lat.to_radians(),
            lon0: lon.to_radians(),
        }
    }

    /// `[lat, lon]` (degrees) of the local point `[x, y]` (metres, height 0).
    pub fn lat_lon(&self, [x, y]: Point) -> [f64; 2] {
        let (lat, lon, _) = map_3d::enu2geodetic(
            x,
            y,
            0.0,
            self.lat0,
            self.lon0,
            0.0,
            map_3d::Ellipsoid::WGS84,
        );
        [lat.to_degrees(), lon.to_degrees()]
    }

    /// The local point `[x, y]` (metres) of `[lat, lon]` (degrees) at height 0.
    pub fn local(&self, [lat, lon]: [f64; 2]) -> Point {
        let (e, n, _) = map_3d::geodetic2enu(
            lat.to_radians(),
            lon.to_radians(),
            0.0,
            self.lat0,
            self.lon0,
            0.0,
            map_3d::Ellipsoid::WGS84,
        );
        [e, n]
    }
}

/// One lane of the map: its index in the scene, its score, its samples and boundaries
/// (local frame, metres), and the junctions of its ends.
#[derive(Clone, Debug, PartialEq)]
pub struct MapLane {
    /// Its index in the scene's lane list.
    pub index: usize,
    /// Its score (`None` for ground truth).
    pub score: Option<f64>,
    /// The control points of its curve, the ends moved onto their junctions.
    pub control: Vec<Point>,
    /// The centerline samples, start to end.
    pub center: Vec<Point>,
    /// The left boundary (in the direction of travel), one point per sample.
    pub left: Vec<Point>,
    /// The right boundary.
    pub right: Vec<Point>,
    /// The junction of its start and of its end ([`LaneMap::junctions`]), if any.
    pub ends: [Option<usize>; 2],
}

/// The map geometry of a scene's lanes (see the module doc).
#[derive(Clone, Debug, PartialEq)]
pub struct LaneMap {
    /// The kept lanes, in scene order.
    pub lanes: Vec<MapLane>,
    /// The successor edges between kept lanes, as indices into [`LaneMap::lanes`].
    pub edges: Vec<[usize; 2]>,
    /// The number of junctions.
    pub junctions: usize,
}

fn unit(v: Point) -> Option<Point> {
    let n = v[0].hypot(v[1]);
    (n > 1e-12).then(|| [v[0] / n, v[1] / n])
}

/// Whether a scored item passes `min_score` (unscored ground truth always does).
fn kept(score: Option<f64>, min_score: f64) -> bool {
    score.is_none_or(|s| s > min_score)
}

impl LaneMap {
    /// The map of `scene`'s lanes and successor edges.
    pub fn new(scene: &Scene, opts: &MapOptions) -> Self {
        let graph = &scene.lanes;
        let keep: Vec<usize> = (0..graph.len())
            .filter(|&i| {
                graph.lanes[i].points.len() >= 2 && kept(graph.lanes[i].score, opts.min_score)
            })
            .collect();
        let mut new_index = vec![usize::MAX; graph.len()];
        for (k, &i) in keep.iter().enumerate() {
            new_index[i] = k;
        }
        let edges: Vec<[usize; 2]> = graph
            .edges
            .iter()
            .filter(|&&[i, j]| {
                i != j
                    && new_index.get(i).is_some_and(|&a| a != usize::MAX)
                    && new_index.get(j).is_some_and(|&b| b != usize::MAX)
            })
            .map(|&[i, j]| [new_index[i], new_index[j]])
            .collect();
        // The kept lanes as a graph of their own, joined by the edges alone.
        let kept_graph = LaneGraph {
            lanes: keep.iter().map(|&i| graph.lanes[i].clone()).collect(),
            edges: edges.clone(),
            association: None,
        };
        let merged = scene::merge_junctions(&kept_graph, 0.5);
        let ends = scene::junctions(&kept_graph, 0.5);
        let count = ends.iter().flatten().max().map_or(0, |&m| m + 1);
        // The direction of each junction: the mean of its ends' unit directions (the curves'
        // first and last control legs).
        let mut dir = vec![[0.0f64; 2]; count];
        for (k, c) in merged.iter().enumerate() {
            for (end, j) in ends[2 * k..2 * k + 2].iter().enumerate() {
                if let (Some(j), Some(d)) = (*j, unit(end_direction(&c.points, end == 1))) {
                    dir[j][0] += d[0];
                    dir[j][1] += d[1];
                }
            }
        }
        let dir: Vec<Option<Point>> = dir.into_iter().map(unit).collect();
        // Every curve tangent to its junctions' directions, then sampled (BEV (x, z) is
        // local (x, y) as it stands).
        let controls: Vec<Vec<Point>> = merged
            .iter()
            .enumerate()
            .map(|(k, c)| {
                let at = |end: usize| ends[2 * k + end].and_then(|j| dir[j]);
                tangent_to(&c.points, at(0), at(1))
            })
            .collect();
        let lanes = controls
            .into_iter()
            .enumerate()
            .map(|(k, control)| {
                let center = sample(&control, opts.step);
                let lane_ends = [ends[2 * k], ends[2 * k + 1]];
                let n = center.len();
                let (mut left, mut right) = (Vec::with_capacity(n), Vec::with_capacity(n));
                for i in 0..n {
                    let at_end = if i == 0 {
                        lane_ends[0]
                    } else if i == n - 1 {
                        lane_ends[1]
                    } else {
                        None
                    };
                    let d = at_end
                        .and_then(|j| dir[j])
                        .or_else(|| unit(tangent(&center, i)))
                        .unwrap_or([0.0, 1.0]);
                    let h = 0.5 * opts.lane_width;
                    let normal = [-d[1], d[0]];
                    let p = center[i];
                    left.push([p[0] + h * normal[0], p[1] + h * normal[1]]);
                    right.push([p[0] - h * normal[0], p[1] - h * normal[1]]);
                }
                MapLane {
                    index: keep[k],
                    score: graph.lanes[keep[k]].score,
                    control,
                    center,
                    left,
                    right,
                    ends: lane_ends,
                }
            })
            .collect();
        LaneMap {
            lanes,
            edges,
            junctions: count,
        }
    }
}

/// The direction of travel at the start (`end = false`) or the end of a curve's control
/// polygon.
fn end_direction(c: &[Point], end: bool) -> Point {
    let n = c.len();
    let (a, b) = if end {
        (c[n - 2], c[n - 1])
    } else {
        (c[0], c[1])
    };
    [b[0] - a[0], b[1] - a[1]]
}

/// A Bezier curve of degree 1 to 3 made tangent to `start` and `end` (unit directions) at
/// its ends, where given: raised to a cubic (the same curve), whose first and last control
/// legs are turned onto those directions, their lengths kept. Other curves, or none given,
/// come back unchanged.
fn tangent_to(c: &[Point], start: Option<Point>, end: Option<Point>) -> Vec<Point> {
    if (start.is_none() && end.is_none()) || !(2..=4).contains(&c.len()) {
        return c.to_vec();
    }
    let lerp = |a: Point, b: Point, t: f64| [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
    let mut cubic = match c.len() {
        2 => vec![
            c[0],
            lerp(c[0], c[1], 1.0 / 3.0),
            lerp(c[0], c[1], 2.0 / 3.0),
            c[1],
        ],
        3 => vec![
            c[0],
            lerp(c[0], c[1], 2.0 / 3.0),
            lerp(c[2], c[1], 2.0 / 3.0),
            c[2],
        ],
        _ => c.to_vec(),
    };
    if let Some(d) = start {
        let l = geom::distance(cubic[0], cubic[1]);
        cubic[1] = [cubic[0][0] + l * d[0], cubic[0][1] + l * d[1]];
    }
    if let Some(d) = end {
        let l = geom::distance(cubic[3], cubic[2]);
        cubic[2] = [cubic[3][0] - l * d[0], cubic[3][1] - l * d[1]];
    }
    cubic
}

/// The direction of travel at sample `i` (central difference inside).
fn tangent(c: &[Point], i: usize) -> Point {
    let (a, b) = (c[i.saturating_sub(1)], c[(i + 1).min(c.len() - 1)]);
    [b[0] - a[0], b[1] - a[1]]
}

/// The Bezier curve of `control` sampled about `step` apart (uniform in its parameter; at
/// least its two ends).
fn sample(control: &[Point], step: f64) -> Vec<Point> {
    let Ok(curve) = Bezier::new(control.to_vec()) else {
        return control.to_vec();
    };
    let coarse = curve.sample(64);
    let length: f64 = coarse.windows(2).map(|w| geom::distance(w[0], w[1])).sum();
    let n = ((length / step.max(1e-3)).ceil() as usize + 1).clamp(2, 10_000);
    curve.sample(n)
}

#[cfg(test)]
mod tests;
