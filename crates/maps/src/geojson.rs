//! GeoJSON (RFC 7946): one `FeatureCollection` per scene, coordinates `[longitude,
//! latitude]` in degrees (WGS84), as QGIS and geojson.io read it.
//!
//! - A lane is a `LineString` of its centerline samples (junctions merged, see the crate
//!   doc) with the properties `kind` = `"lane"`, `id` (its index in the scene), `score`
//!   (`null` for ground truth) and `successors` (the ids of the lanes its edges lead to).
//! - An object is a `Polygon` of its footprint (one ring, counter-clockwise, closed), with
//!   `kind` = `"object"`, `id` (its index in the scene), `class`, `score`, `heading` (the
//!   long side's direction, degrees counter-clockwise from east, in [0, 180)) and `length`
//!   and `width` (metres).
//!
//! The collection's `bevgraph` member carries the scene's token and the origin of the local
//! frame (a foreign member, which GeoJSON readers ignore).

use geom::{BevBox, Point};
use scene::Scene;
use serde_json::{Value, json};

use crate::{LaneMap, LocalFrame, MapOptions, kept};

/// `[lon, lat]` of a local point.
fn position(frame: &LocalFrame, p: Point) -> Value {
    let [lat, lon] = frame.lat_lon(p);
    json!([lon, lat])
}

/// The scene as a GeoJSON `FeatureCollection` (see the module doc).
pub fn to_geojson(scene: &Scene, opts: &MapOptions) -> Value {
    let frame = LocalFrame::new(opts.origin);
    let map = LaneMap::new(scene, opts);
    let mut features = Vec::new();
    for (k, lane) in map.lanes.iter().enumerate() {
        let successors: Vec<usize> = map
            .edges
            .iter()
            .filter(|e| e[0] == k)
            .map(|e| map.lanes[e[1]].index)
            .collect();
        features.push(json!({
            "type": "Feature",
            "geometry": {
                "type": "LineString",
                "coordinates": lane.center.iter().map(|&p| position(&frame, p)).collect::<Vec<_>>(),
            },
            "properties": {
                "kind": "lane",
                "id": lane.index,
                "score": lane.score,
                "successors": successors,
            },
        }));
    }
    for (i, o) in scene.objects.iter().enumerate() {
        if !kept(o.score, opts.min_score) {
            continue;
        }
        let b = BevBox::new(o.center, o.length, o.width, o.yaw);
        let mut ring: Vec<Point> = b.corners().to_vec();
        if geom::signed_area(&ring) < 0.0 {
            ring.reverse();
        }
        ring.push(ring[0]);
        features.push(json!({
            "type": "Feature",
            "geometry": {
                "type": "Polygon",
                "coordinates": [ring.iter().map(|&p| position(&frame, p)).collect::<Vec<_>>()],
            },
            "properties": {
                "kind": "object",
                "id": i,
                "class": o.class,
                "score": o.score,
                "heading": b.yaw.to_degrees(),
                "length": b.length,
                "width": b.width,
            },
        }));
    }
    json!({
        "type": "FeatureCollection",
        "bevgraph": {"token": scene.token, "origin": {"lat": opts.origin[0], "lon": opts.origin[1]}},
        "features": features,
    })
}
