//! OpenDRIVE 1.7 maps (`.xodr`).
//!
//! - One road per kept centerline (`id` = its place among the kept lanes + 1, `name` =
//!   `lane <index in the scene>`), its reference line the centerline itself, junction ends
//!   merged (crate doc). A curve of two control points is a `line`; of three or four, one
//!   `paramPoly3` with `pRange="normalized"`, which a quadratic or cubic Bezier is exactly:
//!   `B(p) - B(0)` in the start frame (`hdg` the direction of the first control leg) has
//!   the power-basis coefficients `b = n (P1 - P0)`, `c`, `d` of the Bezier polynomial; of
//!   more, `line`s through the samples.
//! - One driving lane (`id -1`, on the right of the reference line, width
//!   [`crate::MapOptions::lane_width`]) and a `laneOffset` of half the width, so the lane's
//!   centre is the reference line.
//! - Links: where one lane ends and one starts at a junction, the two roads link directly
//!   (`successor` / `predecessor` `elementType="road"`, lane links `-1 -> -1`). Where more
//!   meet, a direct junction (`type="direct"`, OpenDRIVE 1.7) holds one `connection` per
//!   successor edge (`incomingRoad`, `linkedRoad`, `contactPoint="start"`, lane link
//!   `-1 -> -1`), and the roads link to the junction: unlike Lanelet2's shared nodes, only
//!   the scene's edges are connections.
//! - The header's `geoReference` is the transverse Mercator projection at the origin (the
//!   local tangent plane's equivalent within millimetres over a scene).

use std::fmt::Write;

use geom::Point;
use scene::Scene;

use crate::{LaneMap, MapLane, MapOptions};

/// One planView geometry: start, heading, length and its shape.
struct Piece {
    start: Point,
    hdg: f64,
    length: f64,
    shape: Shape,
}

enum Shape {
    Line,
    /// `[aU, bU, cU, dU, aV, bV, cV, dV]`.
    Poly3([f64; 8]),
}

fn sub(a: Point, b: Point) -> Point {
    [a[0] - b[0], a[1] - b[1]]
}

/// The arc length of a sampled curve.
fn length(points: &[Point]) -> f64 {
    points.windows(2).map(|w| geom::distance(w[0], w[1])).sum()
}

/// The power-basis coefficients of a Bezier curve of degree 1 to 3 (`B(p) = sum_k a_k p^k`).
fn power_basis(c: &[Point]) -> Vec<Point> {
    let lin = |k: [f64; 4]| -> Point {
        let mut p = [0.0; 2];
        for (w, q) in k.iter().zip(c) {
            p[0] += w * q[0];
            p[1] += w * q[1];
        }
        p
    };
    match c.len() {
        2 => vec![c[0], lin([-1.0, 1.0, 0.0, 0.0])],
        3 => vec![c[0], lin([-2.0, 2.0, 0.0, 0.0]), lin([1.0, -2.0, 1.0, 0.0])],
        _ => vec![
            c[0],
            lin([-3.0, 3.0, 0.0, 0.0]),
            lin([3.0, -6.0, 3.0, 0.0]),
            lin([-1.0, 3.0, -3.0, 1.0]),
        ],
    }
}

/// The reference line of one lane as planView geometries.
fn pieces(lane: &MapLane) -> Vec<Piece> {
    let c = &lane.control;
    let dense = |n: usize| geom::Bezier::new(c.clone()).map_or_else(|_| c.clone(), |b| b.sample(n));
    match c.len() {
        3 | 4 => {
            // The start frame: the first control leg that has a direction.
            let leg = c[1..]
                .iter()
                .map(|&q| sub(q, c[0]))
                .find(|d| d[0].hypot(d[1]) > 1e-9)
                .unwrap_or([0.0, 1.0]);
            let hdg = leg[1].atan2(leg[0]);
            let (s, co) = hdg.sin_cos();
            let a = power_basis(c);
            let mut k = [0.0; 8];
            for (i, v) in a.iter().enumerate().skip(1) {
                // Into the start frame: u along the heading, v to its left.
                k[i] = v[0] * co + v[1] * s;
                k[4 + i] = -v[0] * s + v[1] * co;
            }
            vec![Piece {
                start: c[0],
                hdg,
                length: length(&dense(4096)),
                shape: Shape::Poly3(k),
            }]
        }
        _ => {
            let pts = if c.len() == 2 {
                c.clone()
            } else {
                lane.center.clone()
            };
            pts.windows(2)
                .filter(|w| geom::distance(w[0], w[1]) > 1e-9)
                .map(|w| {
                    let d = sub(w[1], w[0]);
                    Piece {
                        start: w[0],
                        hdg: d[1].atan2(d[0]),
                        length: d[0].hypot(d[1]),
                        shape: Shape::Line,
                    }
                })
                .collect()
        }
    }
}

/// How a road end is linked: nothing, a road (its id and the contact point), or a junction.
#[derive(Clone, Copy)]
enum Link {
    None,
    Road(usize, &'static str),
    Junction(usize),
}

fn link_xml(tag: &str, l: Link) -> String {
    match l {
        Link::None => String::new(),
        Link::Road(id, contact) => {
            format!(
                "        <{tag} elementType=\"road\" elementId=\"{id}\" contactPoint=\"{contact}\"/>\n"
            )
        }
        Link::Junction(id) => {
            format!("        <{tag} elementType=\"junction\" elementId=\"{id}\"/>\n")
        }
    }
}

/// The scene's lanes as an OpenDRIVE 1.7 document (see the module doc).
pub fn to_xodr(scene: &Scene, opts: &MapOptions) -> String {
    let map = LaneMap::new(scene, opts);
    let road = |k: usize| k + 1;
    // Junction j's incoming and outgoing lanes.
    let mut ins = vec![Vec::new(); map.junctions];
    let mut outs = vec![Vec::new(); map.junctions];
    for (k, lane) in map.lanes.iter().enumerate() {
        if let Some(j) = lane.ends[1] {
            ins[j].push(k);
        }
        if let Some(j) = lane.ends[0] {
            outs[j].push(k);
        }
    }
    let direct = |j: usize| ins[j].len() == 1 && outs[j].len() == 1;
    // Junction ids follow the road ids.
    let junction_id = |j: usize| map.lanes.len() + 1 + j;
    let mut xml = String::new();
    let [lat, lon] = opts.origin;
    let _ = write!(
        xml,
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<OpenDRIVE>\n  <header revMajor=\"1\" revMinor=\"7\" name=\"{}\" version=\"1\" vendor=\"bevgraph {}\">\n    <geoReference><![CDATA[+proj=tmerc +lat_0={lat} +lon_0={lon} +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs]]></geoReference>\n  </header>\n",
        escape(&scene.token),
        env!("CARGO_PKG_VERSION")
    );
    let w = opts.lane_width;
    for (k, lane) in map.lanes.iter().enumerate() {
        let pieces = pieces(lane);
        let total: f64 = pieces.iter().map(|p| p.length).sum();
        let pred = match lane.ends[0] {
            Some(j) if direct(j) => Link::Road(road(ins[j][0]), "end"),
            Some(j) => Link::Junction(junction_id(j)),
            None => Link::None,
        };
        let succ = match lane.ends[1] {
            Some(j) if direct(j) => Link::Road(road(outs[j][0]), "start"),
            Some(j) => Link::Junction(junction_id(j)),
            None => Link::None,
        };
        let _ = writeln!(
            xml,
            "  <road name=\"lane {}\" length=\"{total:.9}\" id=\"{}\" junction=\"-1\" rule=\"RHT\">\n    <link>\n{}{}    </link>\n    <type s=\"0\" type=\"town\"/>\n    <planView>",
            lane.index,
            road(k),
            link_xml("predecessor", pred),
            link_xml("successor", succ)
        );
        let mut s = 0.0;
        for p in &pieces {
            let shape = match p.shape {
                Shape::Line => "<line/>".to_owned(),
                Shape::Poly3(c) => format!(
                    "<paramPoly3 aU=\"{:.12e}\" bU=\"{:.12e}\" cU=\"{:.12e}\" dU=\"{:.12e}\" aV=\"{:.12e}\" bV=\"{:.12e}\" cV=\"{:.12e}\" dV=\"{:.12e}\" pRange=\"normalized\"/>",
                    c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]
                ),
            };
            let _ = writeln!(
                xml,
                "      <geometry s=\"{s:.9}\" x=\"{:.9}\" y=\"{:.9}\" hdg=\"{:.12}\" length=\"{:.9}\">{shape}</geometry>",
                p.start[0], p.start[1], p.hdg, p.length
            );
            s += p.length;
        }
        let lane_link = |l: Link, tag: &str| match l {
            Link::Road(..) => format!("<{tag} id=\"-1\"/>"),
            _ => String::new(),
        };
        let _ = writeln!(
            xml,
            "    </planView>\n    <elevationProfile/>\n    <lateralProfile/>\n    <lanes>\n      <laneOffset s=\"0\" a=\"{:.6}\" b=\"0\" c=\"0\" d=\"0\"/>\n      <laneSection s=\"0\">\n        <center>\n          <lane id=\"0\" type=\"none\" level=\"false\"/>\n        </center>\n        <right>\n          <lane id=\"-1\" type=\"driving\" level=\"false\">\n            <link>{}{}</link>\n            <width sOffset=\"0\" a=\"{w:.6}\" b=\"0\" c=\"0\" d=\"0\"/>\n            <roadMark sOffset=\"0\" type=\"broken\" weight=\"standard\" color=\"standard\" width=\"0.12\"/>\n          </lane>\n        </right>\n      </laneSection>\n    </lanes>\n  </road>",
            0.5 * w,
            lane_link(pred, "predecessor"),
            lane_link(succ, "successor")
        );
    }
    for j in (0..map.junctions).filter(|&j| !direct(j)) {
        let _ = writeln!(
            xml,
            "  <junction id=\"{}\" name=\"junction {j}\" type=\"direct\">",
            junction_id(j)
        );
        let mut id = 0;
        for &[a, b] in &map.edges {
            if map.lanes[a].ends[1] == Some(j) && map.lanes[b].ends[0] == Some(j) {
                let _ = writeln!(
                    xml,
                    "    <connection id=\"{id}\" incomingRoad=\"{}\" linkedRoad=\"{}\" contactPoint=\"start\">\n      <laneLink from=\"-1\" to=\"-1\"/>\n    </connection>",
                    road(a),
                    road(b)
                );
                id += 1;
            }
        }
        xml.push_str("  </junction>\n");
    }
    xml.push_str("</OpenDRIVE>\n");
    xml
}

/// `text` for an XML attribute.
fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('"', "&quot;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}
