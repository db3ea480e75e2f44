//! The nuScenes map expansion (`DATAROOT/maps/expansion/<location>.json`, version 1.3 and
//! later): every layer as a typed record with the file's own field names, so that the
//! exporter writes a file the devkit's `NuScenesMap` loads, and the reader reads the layers
//! the ground truth needs.
//!
//! Geometry lives in `node` (points), `line` (node lists) and `polygon` (exterior + holes);
//! the other layers point at them by token. Centerlines are not geometry records: they are
//! the `arcline_path_3` entries of each `lane` and `lane_connector` token (a list of arcline
//! paths, see [`super::arcline`]), and `connectivity` holds each lane's incoming and
//! outgoing lane (or connector) tokens. Coordinates are metres in the global frame; yaw is
//! radians from +x towards +y.

use std::collections::{BTreeMap, HashMap};

use serde::{Deserialize, Serialize};

/// The oldest map expansion version with arcline paths and connectivity.
pub const MIN_MAP_VERSION: &str = "1.3";

/// A point of the map (`node` layer).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Node {
    /// Unique token.
    pub token: String,
    /// Global x, metres.
    pub x: f64,
    /// Global y, metres.
    pub y: f64,
}

/// A polyline (`line` layer).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Line {
    /// Unique token.
    pub token: String,
    /// Its nodes in order.
    pub node_tokens: Vec<String>,
}

/// A hole of a polygon.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hole {
    /// The hole's outline.
    pub node_tokens: Vec<String>,
}

/// A polygon with holes (`polygon` layer).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Polygon {
    /// Unique token.
    pub token: String,
    /// The outline.
    pub exterior_node_tokens: Vec<String>,
    /// The holes.
    pub holes: Vec<Hole>,
}

/// `drivable_area`: one or more polygons.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DrivableArea {
    /// Unique token.
    pub token: String,
    /// Its polygons.
    pub polygon_tokens: Vec<String>,
}

/// `road_segment`: a piece of road, possibly an intersection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoadSegment {
    /// Unique token.
    pub token: String,
    /// Its polygon.
    pub polygon_token: String,
    /// True for intersections.
    pub is_intersection: bool,
    /// The drivable area it belongs to.
    pub drivable_area_token: String,
}

/// `road_block`: road segments split by driving direction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoadBlock {
    /// Unique token.
    pub token: String,
    /// Its polygon.
    pub polygon_token: String,
    /// The line where traffic enters.
    pub from_edge_line_token: String,
    /// The line where traffic leaves.
    pub to_edge_line_token: String,
    /// The road segment it belongs to.
    pub road_segment_token: String,
}

/// A piece of a lane divider: the node where it starts and its kind.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DividerSegment {
    /// The node.
    pub node_token: String,
    /// `DOUBLE_DASHED_WHITE`, `SINGLE_SOLID_WHITE`, `NIL`, ...
    pub segment_type: String,
}

/// `lane`: a driving lane (its centerline is `arcline_path_3[token]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Lane {
    /// Unique token.
    pub token: String,
    /// Its polygon.
    pub polygon_token: String,
    /// `CAR` or `BIKE`.
    pub lane_type: String,
    /// The line where traffic enters.
    pub from_edge_line_token: String,
    /// The line where traffic leaves.
    pub to_edge_line_token: String,
    /// Left divider, in travel order.
    pub left_lane_divider_segments: Vec<DividerSegment>,
    /// Right divider, in travel order.
    pub right_lane_divider_segments: Vec<DividerSegment>,
}

/// `lane_connector`: a lane through an intersection (its centerline is
/// `arcline_path_3[token]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LaneConnector {
    /// Unique token.
    pub token: String,
    /// Its polygon (the devkit does not need it to exist).
    pub polygon_token: String,
}

/// `ped_crossing`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PedCrossing {
    /// Unique token.
    pub token: String,
    /// Its polygon.
    pub polygon_token: String,
    /// The road segment it crosses.
    pub road_segment_token: String,
}

/// `walkway`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Walkway {
    /// Unique token.
    pub token: String,
    /// Its polygon.
    pub polygon_token: String,
}

/// `stop_line`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StopLine {
    /// Unique token.
    pub token: String,
    /// Its polygon.
    pub polygon_token: String,
    /// `PED_CROSSING`, `TURN_STOP`, `STOP_SIGN`, `YIELD` or `TRAFFIC_LIGHT`.
    pub stop_line_type: String,
    /// The crossings it guards (`PED_CROSSING`, `TURN_STOP`).
    pub ped_crossing_tokens: Vec<String>,
    /// The traffic lights it obeys (`TRAFFIC_LIGHT`).
    pub traffic_light_tokens: Vec<String>,
    /// The road block it belongs to.
    pub road_block_token: String,
}

/// `carpark_area`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CarparkArea {
    /// Unique token.
    pub token: String,
    /// Its polygon.
    pub polygon_token: String,
    /// Main parking direction, radians.
    pub orientation: f64,
    /// The road block it belongs to, `""` if none.
    pub road_block_token: String,
}

/// `road_divider`: the line between opposite driving directions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoadDivider {
    /// Unique token.
    pub token: String,
    /// Its line.
    pub line_token: String,
    /// The road segment it belongs to.
    pub road_segment_token: String,
}

/// `lane_divider`: the line between lanes of one direction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LaneDivider {
    /// Unique token.
    pub token: String,
    /// Its line.
    pub line_token: String,
    /// Its pieces.
    pub lane_divider_segments: Vec<DividerSegment>,
}

/// A 6-DoF pose as the `traffic_light` layer stores it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LightPose {
    /// x, metres.
    pub tx: f64,
    /// y, metres.
    pub ty: f64,
    /// z, metres.
    pub tz: f64,
    /// Roll, radians.
    pub rx: f64,
    /// Pitch, radians.
    pub ry: f64,
    /// Yaw, radians.
    pub rz: f64,
}

/// One bulb of a traffic light.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LightItem {
    /// `RED`, `YELLOW`, `GREEN`.
    pub color: String,
    /// `CIRCLE`, `LEFT`, `RIGHT`, ...
    pub shape: String,
    /// Position relative to the light's pose.
    pub rel_pos: LightPose,
    /// The road blocks it controls.
    pub to_road_block_tokens: Vec<String>,
}

/// `traffic_light`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrafficLight {
    /// Unique token.
    pub token: String,
    /// Its line.
    pub line_token: String,
    /// `VERTICAL` or `HORIZONTAL`.
    pub traffic_light_type: String,
    /// The road block it faces.
    pub from_road_block_token: String,
    /// Its bulbs.
    pub items: Vec<LightItem>,
    /// Its pose.
    pub pose: LightPose,
}

/// One arcline path (an `arcline_path_3` entry): three segments of constant curvature from
/// `start_pose` (a Dubins-style path). `shape` has one letter per segment: `L` left turn,
/// `R` right turn, `S` straight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArclinePath {
    /// `[x, y, yaw]` at the start (global frame, yaw in radians).
    pub start_pose: [f64; 3],
    /// `[x, y, yaw]` at the end.
    pub end_pose: [f64; 3],
    /// `LSL`, `LSR`, `RSL`, `RSR`, `LRL` or `RLR`.
    pub shape: String,
    /// Radius of the curved segments, metres.
    pub radius: f64,
    /// Length of each of the three segments, metres.
    pub segment_length: [f64; 3],
}

/// A lane's neighbours in the graph (`connectivity[token]`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Connectivity {
    /// Lanes (or connectors) that lead into this one.
    pub incoming: Vec<String>,
    /// Lanes (or connectors) this one leads into.
    pub outgoing: Vec<String>,
}

/// A whole map expansion file, every layer. The exporter writes one of these; the
/// ground-truth reader uses [`LaneMapFile`], which skips the layers it does not need.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MapExpansion {
    /// `"1.3"` or later.
    pub version: String,
    /// `[width, height]` of the map, metres.
    pub canvas_edge: [f64; 2],
    /// Polygons.
    pub polygon: Vec<Polygon>,
    /// Polylines.
    pub line: Vec<Line>,
    /// Points.
    pub node: Vec<Node>,
    /// Drivable areas.
    pub drivable_area: Vec<DrivableArea>,
    /// Road segments.
    pub road_segment: Vec<RoadSegment>,
    /// Road blocks.
    pub road_block: Vec<RoadBlock>,
    /// Lanes.
    pub lane: Vec<Lane>,
    /// Pedestrian crossings.
    pub ped_crossing: Vec<PedCrossing>,
    /// Walkways.
    pub walkway: Vec<Walkway>,
    /// Stop lines.
    pub stop_line: Vec<StopLine>,
    /// Car parks.
    pub carpark_area: Vec<CarparkArea>,
    /// Road dividers.
    pub road_divider: Vec<RoadDivider>,
    /// Lane dividers.
    pub lane_divider: Vec<LaneDivider>,
    /// Traffic lights.
    pub traffic_light: Vec<TrafficLight>,
    /// Lane connectors.
    pub lane_connector: Vec<LaneConnector>,
    /// Centerline of each lane and lane connector, by token (sorted: a map written twice
    /// is the same bytes).
    pub arcline_path_3: BTreeMap<String, Vec<ArclinePath>>,
    /// Incoming and outgoing lanes, by token (sorted).
    pub connectivity: BTreeMap<String, Connectivity>,
}

/// A lane or connector record reduced to what the reader needs (its token).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct TokenOnly {
    /// Unique token.
    pub token: String,
}

/// The layers of a map expansion file that the ground truth reads; every other layer is
/// skipped while parsing (a real map is tens of megabytes). Missing layers are empty,
/// except `version`, which the reader checks.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct LaneMapFile {
    /// The map version; absent means 1.0 (as the devkit reads it).
    #[serde(default)]
    pub version: Option<String>,
    /// Lanes.
    #[serde(default)]
    pub lane: Vec<TokenOnly>,
    /// Lane connectors.
    #[serde(default)]
    pub lane_connector: Vec<TokenOnly>,
    /// Centerlines by token.
    #[serde(default)]
    pub arcline_path_3: HashMap<String, Vec<ArclinePath>>,
    /// Connectivity by token.
    #[serde(default)]
    pub connectivity: HashMap<String, Connectivity>,
}

/// Compares two dotted version strings numerically (`"1.10" > "1.3"`); a part that is not a
/// number compares as 0.
pub(crate) fn version_at_least(version: &str, min: &str) -> bool {
    let parts = |s: &str| -> Vec<u64> {
        s.split('.')
            .map(|p| p.trim().parse::<u64>().unwrap_or(0))
            .collect()
    };
    let (a, b) = (parts(version), parts(min));
    for i in 0..a.len().max(b.len()) {
        let (x, y) = (
            a.get(i).copied().unwrap_or(0),
            b.get(i).copied().unwrap_or(0),
        );
        if x != y {
            return x > y;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn versions_compare_numerically() {
        assert!(version_at_least("1.3", MIN_MAP_VERSION));
        assert!(version_at_least("1.10", MIN_MAP_VERSION));
        assert!(version_at_least("2.0", MIN_MAP_VERSION));
        assert!(!version_at_least("1.2", MIN_MAP_VERSION));
        assert!(!version_at_least("1.0", MIN_MAP_VERSION));
    }

    #[test]
    fn a_full_map_round_trips_and_the_reader_skips_other_layers() {
        let mut map = MapExpansion {
            version: "1.3".into(),
            canvas_edge: [100.0, 50.0],
            ..Default::default()
        };
        map.node.push(Node {
            token: "n".into(),
            x: 1.0,
            y: 2.0,
        });
        map.lane.push(Lane {
            token: "l".into(),
            polygon_token: "p".into(),
            lane_type: "CAR".into(),
            from_edge_line_token: "a".into(),
            to_edge_line_token: "b".into(),
            left_lane_divider_segments: vec![],
            right_lane_divider_segments: vec![DividerSegment {
                node_token: "n".into(),
                segment_type: "NIL".into(),
            }],
        });
        map.arcline_path_3.insert(
            "l".into(),
            vec![ArclinePath {
                start_pose: [0.0, 0.0, 0.0],
                end_pose: [10.0, 0.0, 0.0],
                shape: "LSR".into(),
                radius: 999.999,
                segment_length: [0.0, 10.0, 0.0],
            }],
        );
        map.connectivity.insert("l".into(), Connectivity::default());
        let text = serde_json::to_string(&map).expect("write");
        let back: MapExpansion = serde_json::from_str(&text).expect("read");
        assert_eq!(back, map);
        let lean: LaneMapFile = serde_json::from_str(&text).expect("read lean");
        assert_eq!(lean.version.as_deref(), Some("1.3"));
        assert_eq!(lean.lane.len(), 1);
        assert_eq!(lean.arcline_path_3["l"][0].segment_length[1], 10.0);
    }
}
