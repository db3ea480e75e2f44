//! [`LaneMap`]: the centerlines of one map expansion file, discretised once, with their
//! successors, ready for the per-sample ground truth.
//!
//! As the reference code (which calls the devkit's `discretize_centerlines(0.25)`), the
//! centerlines are every `lane` then every `lane_connector` record, in file order, each its
//! `arcline_path_3` list discretised at [`RESOLUTION`](super::arcline::RESOLUTION).
//! Successors are the `connectivity[token].outgoing` tokens that name a lane or connector of
//! the same file (the reference code logs and ignores the others; we count them).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use geom::Point;

use super::arcline::{RESOLUTION, discretize_lane};
use super::db::{invalid, json_error};
use super::map::{LaneMapFile, MIN_MAP_VERSION, version_at_least};
use dataset::DataError;

/// The map expansion file of a location, relative to the data root.
pub(crate) fn map_file(location: &str) -> PathBuf {
    Path::new("maps")
        .join("expansion")
        .join(format!("{location}.json"))
}

/// One centerline of the map.
#[derive(Clone, Debug, PartialEq)]
pub struct MapCenterline {
    /// The lane or lane connector token.
    pub token: String,
    /// Whether it is a lane connector (a lane through an intersection).
    pub connector: bool,
    /// The discretised poses' positions, global frame, metres, in travel order.
    pub points: Vec<Point>,
    /// `[x_min, y_min, x_max, y_max]` of `points` (empty lanes: inverted infinities).
    pub bbox: [f64; 4],
    /// Indices of its successors in [`LaneMap::lanes`].
    pub successors: Vec<usize>,
}

/// What loading a map found that the ground truth silently works around.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct MapIssues {
    /// Lanes and connectors without an `arcline_path_3` entry (they have no points and are
    /// never in a scene, as in the reference code).
    pub lanes_without_path: Vec<String>,
    /// Outgoing tokens in `connectivity` that are neither a lane nor a connector of the map
    /// (ignored, as in the reference code).
    pub unknown_successors: usize,
}

/// The centerlines of one map expansion file (see the [module docs](self)).
#[derive(Clone, Debug, PartialEq)]
pub struct LaneMap {
    /// The file it was read from.
    pub path: PathBuf,
    /// The map version.
    pub version: String,
    /// Lanes, then lane connectors, in file order.
    pub lanes: Vec<MapCenterline>,
    /// What was worked around.
    pub issues: MapIssues,
}

impl LaneMap {
    /// Reads and discretises `path`.
    ///
    /// # Errors
    /// A missing or unreadable file, a JSON error (line and column), a version older than
    /// [`MIN_MAP_VERSION`] or none, duplicate lane tokens, or an invalid arcline path (the
    /// error names `arcline_path_3[token][i]` and what is wrong).
    pub fn open(path: &Path) -> Result<LaneMap, DataError> {
        let raw: LaneMapFile = scene::json::from_file(path)
            .map_err(|error| DataError::Read {
                path: path.to_path_buf(),
                error,
            })?
            .map_err(|e| json_error(path, e))?;
        LaneMap::from_file(path, raw)
    }

    /// Builds the lane map from the parsed layers (`path` names the file in errors).
    ///
    /// # Errors
    /// As [`LaneMap::open`], after parsing.
    pub fn from_file(path: &Path, raw: LaneMapFile) -> Result<LaneMap, DataError> {
        let version = raw.version.unwrap_or_else(|| "1.0".to_owned());
        if !version_at_least(&version, MIN_MAP_VERSION) {
            return Err(invalid(
                path,
                "version",
                format!(
                    "map expansion version {version:?} is older than {MIN_MAP_VERSION}, the first \
                     with arcline paths and connectivity; download the map expansion v1.3 or later"
                ),
            ));
        }
        let mut issues = MapIssues::default();
        let mut lanes = Vec::with_capacity(raw.lane.len() + raw.lane_connector.len());
        let mut index: HashMap<String, usize> = HashMap::with_capacity(lanes.capacity());
        let records = raw
            .lane
            .iter()
            .map(|l| (l, false))
            .chain(raw.lane_connector.iter().map(|l| (l, true)));
        for (rec, connector) in records {
            let layer = if connector { "lane_connector" } else { "lane" };
            if index.insert(rec.token.clone(), lanes.len()).is_some() {
                return Err(invalid(
                    path,
                    layer,
                    format!(
                        "the token {:?} names two lanes or lane connectors",
                        rec.token
                    ),
                ));
            }
            let points: Vec<Point> = match raw.arcline_path_3.get(&rec.token) {
                None => {
                    issues.lanes_without_path.push(rec.token.clone());
                    Vec::new()
                }
                Some(paths) => discretize_lane(paths, RESOLUTION)
                    .map_err(|(i, e)| {
                        invalid(
                            path,
                            format!("arcline_path_3[{:?}][{i}]", rec.token),
                            e.to_string(),
                        )
                    })?
                    .into_iter()
                    .map(|p| [p[0], p[1]])
                    .collect(),
            };
            let mut bbox = [
                f64::INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::NEG_INFINITY,
            ];
            for p in &points {
                bbox = [
                    bbox[0].min(p[0]),
                    bbox[1].min(p[1]),
                    bbox[2].max(p[0]),
                    bbox[3].max(p[1]),
                ];
            }
            lanes.push(MapCenterline {
                token: rec.token.clone(),
                connector,
                points,
                bbox,
                successors: Vec::new(),
            });
        }
        for lane in &mut lanes {
            let Some(c) = raw.connectivity.get(&lane.token) else {
                continue;
            };
            for t in &c.outgoing {
                match index.get(t) {
                    Some(&j) => lane.successors.push(j),
                    None => issues.unknown_successors += 1,
                }
            }
        }
        Ok(LaneMap {
            path: path.to_path_buf(),
            version,
            lanes,
            issues,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nuscenes::map::{ArclinePath, Connectivity, TokenOnly};

    fn straight(x0: f64, len: f64) -> Vec<ArclinePath> {
        vec![ArclinePath {
            start_pose: [x0, 0.0, 0.0],
            end_pose: [x0 + len, 0.0, 0.0],
            shape: "LSL".into(),
            radius: 999.999,
            segment_length: [0.0, len, 0.0],
        }]
    }

    fn file(version: Option<&str>) -> LaneMapFile {
        let mut f = LaneMapFile {
            version: version.map(str::to_owned),
            lane: vec![
                TokenOnly { token: "a".into() },
                TokenOnly { token: "b".into() },
            ],
            lane_connector: vec![TokenOnly { token: "c".into() }],
            arcline_path_3: HashMap::new(),
            connectivity: HashMap::new(),
        };
        f.arcline_path_3.insert("a".into(), straight(0.0, 10.0));
        f.arcline_path_3.insert("c".into(), straight(10.0, 1.0));
        f.connectivity.insert(
            "a".into(),
            Connectivity {
                incoming: vec![],
                outgoing: vec!["c".into(), "elsewhere".into()],
            },
        );
        f
    }

    #[test]
    fn lanes_then_connectors_with_successors_and_issues() {
        let m = LaneMap::from_file(Path::new("m.json"), file(Some("1.3"))).expect("valid");
        let tokens: Vec<&str> = m.lanes.iter().map(|l| l.token.as_str()).collect();
        assert_eq!(tokens, ["a", "b", "c"]);
        assert_eq!(m.lanes[0].points.len(), 41);
        assert_eq!(m.lanes[0].bbox, [0.0, 0.0, 10.0, 0.0]);
        assert_eq!(m.lanes[0].successors, vec![2]);
        assert!(m.lanes[2].connector);
        assert_eq!(m.issues.lanes_without_path, vec!["b".to_owned()]);
        assert_eq!(m.issues.unknown_successors, 1);
    }

    #[test]
    fn old_versions_and_bad_paths_are_errors() {
        for v in [None, Some("1.2")] {
            let e = LaneMap::from_file(Path::new("m.json"), file(v)).expect_err("old");
            assert!(e.to_string().contains("older than 1.3"), "{e}");
        }
        let mut f = file(Some("1.3"));
        f.arcline_path_3.get_mut("c").expect("c")[0].shape = "SSS".into();
        let e = LaneMap::from_file(Path::new("m.json"), f).expect_err("bad shape");
        let text = e.to_string();
        assert!(
            text.contains("m.json: arcline_path_3[\"c\"][0]: shape \"SSS\""),
            "{text}"
        );
    }
}
