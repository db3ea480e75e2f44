//! The Argoverse 2 vector map of a log (`map/log_map_archive_*.json`): lane segments with
//! their left and right boundaries (city frame, metres), lane type, intersection flag and
//! successor / predecessor links.
//!
//! The map stores no centerline. As av2-api's `get_lane_segment_centerline`, the
//! centerline is the mean of the two boundaries after resampling each one to
//! [`CENTERLINE_POINTS`] points equally spaced in normalised 3D arc length; when a boundary
//! is a single point (a cul-de-sac), the centerline is the mean of that point with each
//! vertex of the other boundary, as given.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use serde::Deserialize;

use dataset::DataError;

/// Points of an inferred centerline (av2-api's `NUM_CENTERLINE_INTERP_PTS`).
pub const CENTERLINE_POINTS: usize = 10;

/// A 3D point in the city frame (metres).
pub type Point3 = [f64; 3];

/// What a lane segment is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum LaneType {
    /// `VEHICLE`: a lane for cars.
    Vehicle,
    /// `BUS`: a bus lane.
    Bus,
    /// `BIKE`: a bike lane.
    Bike,
}

impl LaneType {
    fn parse(s: &str) -> Option<LaneType> {
        match s {
            "VEHICLE" => Some(LaneType::Vehicle),
            "BUS" => Some(LaneType::Bus),
            "BIKE" => Some(LaneType::Bike),
            _ => None,
        }
    }
}

/// One lane segment of the map.
#[derive(Clone, Debug, PartialEq)]
pub struct LaneSegment {
    /// The map's id.
    pub id: i64,
    /// Lane type.
    pub lane_type: LaneType,
    /// Whether the segment lies in an intersection.
    pub is_intersection: bool,
    /// Left boundary, in the direction of travel (city frame).
    pub left: Vec<Point3>,
    /// Right boundary, in the direction of travel (city frame).
    pub right: Vec<Point3>,
    /// Ids of the segments that continue this one (some may lie outside the map archive).
    pub successors: Vec<i64>,
    /// Ids of the segments this one continues.
    pub predecessors: Vec<i64>,
}

impl LaneSegment {
    /// The centerline (see the [module docs](self)), in the direction of travel.
    pub fn centerline(&self) -> Vec<Point3> {
        let mid = |a: Point3, b: Point3| {
            [
                (a[0] + b[0]) / 2.0,
                (a[1] + b[1]) / 2.0,
                (a[2] + b[2]) / 2.0,
            ]
        };
        match (self.left.as_slice(), self.right.as_slice()) {
            ([p], other) | (other, [p]) => other.iter().map(|&q| mid(*p, q)).collect(),
            (l, r) => {
                let l = resample_by_arc_length(l, CENTERLINE_POINTS);
                let r = resample_by_arc_length(r, CENTERLINE_POINTS);
                l.into_iter().zip(r).map(|(a, b)| mid(a, b)).collect()
            }
        }
    }
}

/// `n` points along the polyline at equal steps of normalised 3D arc length, the first and
/// last at its ends (av2-api's `interp_arc`). Zero-length pieces are passed over; a
/// polyline of zero length gives `n` copies of its first point.
pub(crate) fn resample_by_arc_length(poly: &[Point3], n: usize) -> Vec<Point3> {
    let Some(&first) = poly.first() else {
        return Vec::new();
    };
    let seg: Vec<f64> = poly
        .windows(2)
        .map(|w| {
            let d = [w[1][0] - w[0][0], w[1][1] - w[0][1], w[1][2] - w[0][2]];
            (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
        })
        .collect();
    let total: f64 = seg.iter().sum();
    if n == 1 || total <= 0.0 || !total.is_finite() {
        return vec![first; n];
    }
    let mut out = Vec::with_capacity(n);
    // Cumulative normalised length at the start of piece `j`.
    let mut j = 0;
    let mut start = 0.0;
    for k in 0..n {
        let t = k as f64 / (n - 1) as f64;
        while j + 1 < seg.len() && start + seg[j] / total < t {
            start += seg[j] / total;
            j += 1;
        }
        let f = if seg[j] > 0.0 {
            ((t - start) * total / seg[j]).clamp(0.0, 1.0)
        } else {
            1.0
        };
        let (a, b) = (poly[j], poly[j + 1]);
        out.push([
            a[0] + f * (b[0] - a[0]),
            a[1] + f * (b[1] - a[1]),
            a[2] + f * (b[2] - a[2]),
        ]);
    }
    out
}

/// The lane segments of a log's map, sorted by id.
#[derive(Clone, Debug, PartialEq)]
pub struct Av2Map {
    /// The file read.
    pub path: PathBuf,
    /// Lane segments, by increasing id.
    pub lanes: Vec<LaneSegment>,
    index: HashMap<i64, usize>,
}

#[derive(Deserialize)]
struct PointJson {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Deserialize)]
struct LaneJson {
    id: i64,
    is_intersection: bool,
    lane_type: String,
    left_lane_boundary: Vec<PointJson>,
    right_lane_boundary: Vec<PointJson>,
    successors: Vec<i64>,
    predecessors: Vec<i64>,
}

#[derive(Deserialize)]
struct MapJson {
    lane_segments: BTreeMap<String, LaneJson>,
}

impl Av2Map {
    /// Reads a map archive file.
    pub fn read(path: &Path) -> Result<Av2Map, DataError> {
        let text = std::fs::read_to_string(path).map_err(|error| DataError::Read {
            path: path.to_path_buf(),
            error,
        })?;
        Av2Map::from_json(path, &text)
    }

    /// Parses the text of a map archive; `path` names it in errors.
    pub fn from_json(path: &Path, text: &str) -> Result<Av2Map, DataError> {
        let bad = |line: Option<usize>, column: Option<usize>, field: String, message: String| {
            DataError::Invalid {
                path: path.to_path_buf(),
                line,
                column,
                field,
                message,
            }
        };
        let map: MapJson = scene::json::from_str(text).map_err(|e| {
            bad(
                Some(e.line),
                Some(e.column),
                e.field.clone(),
                format!("not an Argoverse 2 map archive: {}", e.with_position()),
            )
        })?;
        let mut lanes = Vec::with_capacity(map.lane_segments.len());
        for (key, l) in map.lane_segments {
            let field = |name: &str| format!("lane_segments.{key}.{name}");
            if key != l.id.to_string() {
                return Err(bad(
                    None,
                    None,
                    field("id"),
                    format!("expected the id {key} of its key, found {}", l.id),
                ));
            }
            let lane_type = LaneType::parse(&l.lane_type).ok_or_else(|| {
                bad(
                    None,
                    None,
                    field("lane_type"),
                    format!("expected VEHICLE, BUS or BIKE, found {:?}", l.lane_type),
                )
            })?;
            let points = |name: &str, pts: Vec<PointJson>| {
                if pts.is_empty() {
                    return Err(bad(
                        None,
                        None,
                        field(name),
                        "expected at least one point, found none".into(),
                    ));
                }
                pts.into_iter()
                    .map(|p| {
                        if p.x.is_finite() && p.y.is_finite() && p.z.is_finite() {
                            Ok([p.x, p.y, p.z])
                        } else {
                            Err(bad(
                                None,
                                None,
                                field(name),
                                "expected finite coordinates".into(),
                            ))
                        }
                    })
                    .collect::<Result<Vec<_>, _>>()
            };
            lanes.push(LaneSegment {
                id: l.id,
                lane_type,
                is_intersection: l.is_intersection,
                left: points("left_lane_boundary", l.left_lane_boundary)?,
                right: points("right_lane_boundary", l.right_lane_boundary)?,
                successors: l.successors,
                predecessors: l.predecessors,
            });
        }
        lanes.sort_by_key(|l| l.id);
        let index = lanes.iter().enumerate().map(|(i, l)| (l.id, i)).collect();
        Ok(Av2Map {
            path: path.to_path_buf(),
            lanes,
            index,
        })
    }

    /// The map archive of the log in `log_dir`: the one `map/log_map_archive_*.json`.
    pub fn find(log_dir: &Path) -> Result<PathBuf, DataError> {
        let dir = log_dir.join("map");
        let entries = std::fs::read_dir(&dir).map_err(|error| DataError::Read {
            path: dir.clone(),
            error,
        })?;
        let mut found = Vec::new();
        for e in entries {
            let e = e.map_err(|error| DataError::Read {
                path: dir.clone(),
                error,
            })?;
            let name = e.file_name();
            let name = name.to_string_lossy();
            if name.starts_with("log_map_archive_") && name.ends_with(".json") {
                found.push(e.path());
            }
        }
        found.sort();
        match found.len() {
            1 => Ok(found.remove(0)),
            0 => Err(DataError::Invalid {
                path: dir,
                line: None,
                column: None,
                field: String::new(),
                message: "expected a map archive log_map_archive_*.json, found none".into(),
            }),
            _ => Err(DataError::Invalid {
                path: dir,
                line: None,
                column: None,
                field: String::new(),
                message: format!(
                    "expected one map archive log_map_archive_*.json, found {}",
                    found.len()
                ),
            }),
        }
    }

    /// The lane segment with this id.
    pub fn get(&self, id: i64) -> Option<&LaneSegment> {
        self.index.get(&id).map(|&i| &self.lanes[i])
    }

    /// The index in [`Av2Map::lanes`] of the segment with this id.
    pub fn index_of(&self, id: i64) -> Option<usize> {
        self.index.get(&id).copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seg(left: Vec<Point3>, right: Vec<Point3>) -> LaneSegment {
        LaneSegment {
            id: 1,
            lane_type: LaneType::Vehicle,
            is_intersection: false,
            left,
            right,
            successors: vec![],
            predecessors: vec![],
        }
    }

    #[test]
    fn resampling_spaces_points_evenly_along_the_polyline() {
        // An L of legs 3 and 1 (length 4): 5 points at 0, 1, 2, 3, 4 along it.
        let poly = [[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [3.0, 1.0, 0.0]];
        let r = resample_by_arc_length(&poly, 5);
        let expected = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [3.0, 1.0]];
        assert_eq!(r.len(), 5);
        for (p, e) in r.iter().zip(expected) {
            assert!(
                (p[0] - e[0]).abs() < 1e-12 && (p[1] - e[1]).abs() < 1e-12,
                "{r:?}"
            );
        }
        // Repeated vertices and a degenerate line do not divide by zero.
        let dup = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]];
        let r = resample_by_arc_length(&dup, 3);
        assert!(
            (r[1][0] - 1.0).abs() < 1e-12 && (r[2][0] - 2.0).abs() < 1e-12,
            "{r:?}"
        );
        let point = [[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]];
        assert_eq!(resample_by_arc_length(&point, 4), vec![[1.0, 2.0, 3.0]; 4]);
        // The z coordinate counts in the arc length (3D, as av2-api).
        let slope = [[0.0, 0.0, 0.0], [3.0, 0.0, 4.0], [8.0, 0.0, 4.0]];
        let r = resample_by_arc_length(&slope, 3);
        assert!(
            (r[1][0] - 3.0).abs() < 1e-12 && (r[1][2] - 4.0).abs() < 1e-12,
            "{r:?}"
        );
    }

    #[test]
    fn the_centerline_is_the_mean_of_the_resampled_boundaries() {
        // Left boundary with 2 vertices, right with 3, both straight along x, 3.5 m apart.
        let s = seg(
            vec![[0.0, 3.5, 0.0], [9.0, 3.5, 0.0]],
            vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [9.0, 0.0, 0.0]],
        );
        let c = s.centerline();
        assert_eq!(c.len(), CENTERLINE_POINTS);
        for (k, p) in c.iter().enumerate() {
            assert!(
                (p[0] - k as f64).abs() < 1e-12 && (p[1] - 1.75).abs() < 1e-12,
                "{c:?}"
            );
        }
        // A cul-de-sac: one boundary a single point.
        let s = seg(
            vec![[0.0, 2.0, 0.0]],
            vec![[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [4.0, 0.0, 0.0]],
        );
        assert_eq!(
            s.centerline(),
            vec![[0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [2.0, 1.0, 0.0]]
        );
    }

    #[test]
    fn bad_maps_name_the_file_the_lane_and_the_field() {
        let path = Path::new("map/log_map_archive_x.json");
        let lane = |id: &str, ty: &str, left: &str| {
            format!(
                r#"{{"lane_segments": {{"{id}": {{"id": 7, "is_intersection": false, "lane_type": "{ty}",
                "left_lane_boundary": {left}, "right_lane_boundary": [{{"x": 0, "y": 0, "z": 0}}],
                "successors": [], "predecessors": []}}}}}}"#
            )
        };
        let ok = lane("7", "VEHICLE", r#"[{"x": 0, "y": 1, "z": 0}]"#);
        let map = Av2Map::from_json(path, &ok).expect("valid map");
        assert_eq!(map.lanes.len(), 1);
        assert_eq!(map.get(7).map(|l| l.lane_type), Some(LaneType::Vehicle));
        let cases = [
            (lane("8", "VEHICLE", "[]"), "lane_segments.8.id"),
            (lane("7", "TRAM", "[]"), "lane_segments.7.lane_type"),
            (
                lane("7", "BIKE", "[]"),
                "lane_segments.7.left_lane_boundary",
            ),
            (
                lane("7", "BIKE", r#"[{"x": "a", "y": 1, "z": 0}]"#),
                "line 2",
            ),
            ("{}".to_owned(), "lane_segments"),
        ];
        for (text, expect) in cases {
            let e = Av2Map::from_json(path, &text)
                .expect_err("invalid map")
                .to_string();
            assert!(e.contains("log_map_archive_x.json"), "{e}");
            assert!(e.contains(expect), "{expect:?} not in {e}");
        }
    }
}
