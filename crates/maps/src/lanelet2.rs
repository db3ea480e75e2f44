//! Lanelet2 maps (OSM XML, as `lanelet2.io.load` reads it with a `LocalCartesianProjector`
//! at the same origin).
//!
//! - One lanelet per kept centerline: a `relation` tagged `type=lanelet`, `subtype=road`,
//!   `location=urban`, `one_way=yes`, `participant:vehicle=yes` and `bevgraph:lane` = the
//!   lane's index in the scene (and `bevgraph:score` for a prediction), whose `left` and
//!   `right` members are `way`s tagged `type=line_thin`, `subtype=dashed`.
//! - Boundaries are the centerline offset by half the lane width (crate doc). At a junction
//!   every lanelet that ends there shares its two last boundary nodes with the first two of
//!   every lanelet that starts there, which is how Lanelet2's routing graph finds a
//!   successor.
//! - Nodes carry `lat` / `lon` (the local tangent plane at the origin, [`crate::LocalFrame`])
//!   and the tags `local_x` / `local_y` (metres) and `ele` = 0.
//!
//! Ids: nodes from 1, then ways, then relations, in the order of the lanes.

use std::collections::HashMap;
use std::fmt::Write;

use geom::Point;
use scene::Scene;

use crate::{LaneMap, LocalFrame, MapOptions};

/// The nodes and ways being written.
struct Osm {
    frame: LocalFrame,
    nodes: String,
    ways: String,
    relations: String,
    next_id: u64,
}

impl Osm {
    fn id(&mut self) -> u64 {
        self.next_id += 1;
        self.next_id
    }

    fn node(&mut self, p: Point) -> u64 {
        let id = self.id();
        let [lat, lon] = self.frame.lat_lon(p);
        let _ = writeln!(
            self.nodes,
            "  <node id=\"{id}\" lat=\"{lat:.12}\" lon=\"{lon:.12}\">\n    <tag k=\"local_x\" v=\"{:.6}\"/>\n    <tag k=\"local_y\" v=\"{:.6}\"/>\n    <tag k=\"ele\" v=\"0\"/>\n  </node>",
            p[0], p[1]
        );
        id
    }

    fn way(&mut self, nodes: &[u64]) -> u64 {
        let id = self.id();
        let _ = writeln!(self.ways, "  <way id=\"{id}\">");
        for n in nodes {
            let _ = writeln!(self.ways, "    <nd ref=\"{n}\"/>");
        }
        let _ = writeln!(
            self.ways,
            "    <tag k=\"type\" v=\"line_thin\"/>\n    <tag k=\"subtype\" v=\"dashed\"/>\n  </way>"
        );
        id
    }
}

/// The scene's lanes as a Lanelet2 OSM XML document (see the module doc).
pub fn to_osm(scene: &Scene, opts: &MapOptions) -> String {
    let map = LaneMap::new(scene, opts);
    let mut osm = Osm {
        frame: LocalFrame::new(opts.origin),
        nodes: String::new(),
        ways: String::new(),
        relations: String::new(),
        next_id: 0,
    };
    // A junction's two boundary nodes, made by the first lanelet that reaches it.
    let mut junction_nodes: HashMap<usize, [u64; 2]> = HashMap::new();
    let mut bounds = Vec::with_capacity(map.lanes.len());
    for lane in &map.lanes {
        let n = lane.center.len();
        let mut left = Vec::with_capacity(n);
        let mut right = Vec::with_capacity(n);
        for i in 0..n {
            let junction = match i {
                0 => lane.ends[0],
                _ if i == n - 1 => lane.ends[1],
                _ => None,
            };
            let pair = match junction {
                Some(j) => match junction_nodes.get(&j) {
                    Some(&pair) => pair,
                    None => {
                        let pair = [osm.node(lane.left[i]), osm.node(lane.right[i])];
                        junction_nodes.insert(j, pair);
                        pair
                    }
                },
                None => [osm.node(lane.left[i]), osm.node(lane.right[i])],
            };
            left.push(pair[0]);
            right.push(pair[1]);
        }
        bounds.push([osm.way(&left), osm.way(&right)]);
    }
    for (lane, [left, right]) in map.lanes.iter().zip(bounds) {
        let id = osm.id();
        let score = lane
            .score
            .map(|s| format!("\n    <tag k=\"bevgraph:score\" v=\"{s:.6}\"/>"))
            .unwrap_or_default();
        let _ = writeln!(
            osm.relations,
            "  <relation id=\"{id}\">\n    <member type=\"way\" ref=\"{left}\" role=\"left\"/>\n    <member type=\"way\" ref=\"{right}\" role=\"right\"/>\n    <tag k=\"type\" v=\"lanelet\"/>\n    <tag k=\"subtype\" v=\"road\"/>\n    <tag k=\"location\" v=\"urban\"/>\n    <tag k=\"one_way\" v=\"yes\"/>\n    <tag k=\"participant:vehicle\" v=\"yes\"/>\n    <tag k=\"bevgraph:lane\" v=\"{}\"/>{score}\n  </relation>",
            lane.index
        );
    }
    format!(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<osm version=\"0.6\" generator=\"bevgraph {}\">\n{}{}{}</osm>\n",
        env!("CARGO_PKG_VERSION"),
        osm.nodes,
        osm.ways,
        osm.relations
    )
}
