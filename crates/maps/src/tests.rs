use std::collections::HashMap;

use super::*;
use scene::{Centerline, Object};

/// Lane 0 straight ahead from 2 to 20 m, forking into lane 1 (on to 40 m) and lane 2
/// (turning right); lane 3 a low-scoring lane beside them with an edge into lane 1; a car.
fn fork() -> Scene {
    let lane = |points: Vec<Point>, score| Centerline { points, score };
    Scene {
        token: "fork".into(),
        lanes: LaneGraph {
            lanes: vec![
                lane(vec![[0.0, 2.0], [0.0, 11.0], [0.0, 20.0]], Some(0.9)),
                lane(vec![[0.1, 20.2], [0.1, 30.0], [0.2, 40.0]], Some(0.8)),
                lane(vec![[-0.1, 20.1], [2.0, 26.0], [10.0, 28.0]], Some(0.7)),
                lane(vec![[-4.0, 2.0], [-4.0, 10.0], [-4.0, 19.0]], Some(0.2)),
            ],
            edges: vec![[0, 1], [0, 2], [3, 1]],
            association: None,
        },
        objects: vec![
            Object {
                class: "car".into(),
                center: [3.5, 12.0],
                length: 4.5,
                width: 1.9,
                yaw: 1.4,
                score: Some(0.6),
            },
            Object {
                class: "pedestrian".into(),
                center: [-6.0, 8.0],
                length: 0.6,
                width: 0.5,
                yaw: 0.0,
                score: Some(0.1),
            },
        ],
        visibility: None,
        semantic: None,
    }
}

fn opts() -> MapOptions {
    MapOptions {
        origin: [48.137, 11.575],
        ..MapOptions::default()
    }
}

#[test]
fn the_local_frame_round_trips_to_a_tenth_of_a_millimetre() {
    let frame = LocalFrame::new([48.137, 11.575]);
    let [lat, lon] = frame.lat_lon([0.0, 0.0]);
    assert!((lat - 48.137).abs() < 1e-12 && (lon - 11.575).abs() < 1e-12);
    for p in [[10.0, 0.0], [0.0, 50.0], [-25.0, 49.0], [120.0, -80.0]] {
        let back = frame.local(frame.lat_lon(p));
        assert!(geom::distance(back, p) < 1e-4, "{p:?} -> {back:?}");
    }
    // North is north: 50 m north is about 0.00045 degrees of latitude, no longitude.
    let [lat, lon] = frame.lat_lon([0.0, 50.0]);
    assert!((lat - 48.137 - 50.0 / 111_200.0).abs() < 2e-6, "{lat}");
    assert!((lon - 11.575).abs() < 1e-9, "{lon}");
}

#[test]
fn lanes_below_the_score_and_their_edges_are_left_out() {
    let map = LaneMap::new(&fork(), &opts());
    let kept: Vec<usize> = map.lanes.iter().map(|l| l.index).collect();
    assert_eq!(kept, vec![0, 1, 2]);
    assert_eq!(map.edges, vec![[0, 1], [0, 2]]);
    assert_eq!(map.junctions, 1);
}

#[test]
fn successors_meet_in_one_point_with_shared_boundary_ends() {
    let map = LaneMap::new(&fork(), &opts());
    let (a, b, c) = (&map.lanes[0], &map.lanes[1], &map.lanes[2]);
    let last = |v: &Vec<Point>| v[v.len() - 1];
    for next in [b, c] {
        assert_eq!(last(&a.center), next.center[0]);
        assert_eq!(last(&a.left), next.left[0]);
        assert_eq!(last(&a.right), next.right[0]);
    }
    // ... in one direction: the curves are tangent to it there.
    let dir = |c: &[Point], end: bool| unit(end_direction(c, end)).expect("a direction");
    for next in [b, c] {
        assert!(geom::distance(dir(&a.control, true), dir(&next.control, false)) < 1e-12);
    }
    // The junction is the mean of the three ends.
    let mean = [(0.0 + 0.1 - 0.1) / 3.0, (20.0 + 20.2 + 20.1) / 3.0];
    assert!(geom::distance(last(&a.center), mean) < 1e-12);
    // Boundaries are half a lane width either side, left of the direction of travel.
    for lane in [a, b, c] {
        for ((p, l), r) in lane.center.iter().zip(&lane.left).zip(&lane.right) {
            assert!((geom::distance(*p, *l) - 1.75).abs() < 1e-9);
            assert!((geom::distance(*p, *r) - 1.75).abs() < 1e-9);
        }
    }
    assert!(a.left[3][0] < a.center[3][0] && a.right[3][0] > a.center[3][0]);
    // Samples about 0.5 m apart: lane 0 runs 18.1 m, to the junction.
    assert_eq!(a.center.len(), 38);
}

#[test]
fn geojson_has_lanes_with_successors_and_closed_counter_clockwise_boxes() {
    let o = opts();
    let v = geojson::to_geojson(&fork(), &o);
    assert_eq!(v["type"], "FeatureCollection");
    let features = v["features"].as_array().expect("features");
    assert_eq!(
        features.len(),
        4,
        "3 lanes and the car (the pedestrian scores 0.1)"
    );
    let frame = LocalFrame::new(o.origin);
    let map = LaneMap::new(&fork(), &o);
    for (f, lane) in features.iter().zip(&map.lanes) {
        assert_eq!(f["geometry"]["type"], "LineString");
        let coords = f["geometry"]["coordinates"].as_array().expect("coords");
        assert_eq!(coords.len(), lane.center.len());
        for (c, p) in coords.iter().zip(&lane.center) {
            let back = frame.local([c[1].as_f64().expect("lat"), c[0].as_f64().expect("lon")]);
            assert!(geom::distance(back, *p) < 1e-4);
        }
    }
    assert_eq!(
        features[0]["properties"]["successors"],
        serde_json::json!([1, 2])
    );
    assert_eq!(
        features[1]["properties"]["successors"],
        serde_json::json!([])
    );
    let car = &features[3];
    assert_eq!(car["properties"]["class"], "car");
    assert!(
        (car["properties"]["heading"].as_f64().expect("heading") - 1.4f64.to_degrees()).abs()
            < 1e-9
    );
    let ring: Vec<Point> = car["geometry"]["coordinates"][0]
        .as_array()
        .expect("ring")
        .iter()
        .map(|c| frame.local([c[1].as_f64().expect("lat"), c[0].as_f64().expect("lon")]))
        .collect();
    assert_eq!(ring.len(), 5);
    assert!(geom::distance(ring[0], ring[4]) < 1e-9, "closed");
    let area = geom::signed_area(&ring[..4]);
    assert!((area - 4.5 * 1.9).abs() < 1e-3, "counter-clockwise, {area}");
}

#[test]
fn lanelet2_shares_the_junction_nodes_and_tags_every_node() {
    let o = opts();
    let xml = lanelet2::to_osm(&fork(), &o);
    let doc = roxmltree::Document::parse(&xml).expect("well-formed XML");
    let frame = LocalFrame::new(o.origin);
    let mut nodes = HashMap::new();
    for n in doc.descendants().filter(|n| n.has_tag_name("node")) {
        let attr = |k: &str| n.attribute(k).expect(k).parse::<f64>().expect(k);
        let tag = |k: &str| {
            n.children()
                .find(|c| c.attribute("k") == Some(k))
                .and_then(|c| c.attribute("v"))
                .expect(k)
                .parse::<f64>()
                .expect(k)
        };
        let local = [tag("local_x"), tag("local_y")];
        let back = frame.local([attr("lat"), attr("lon")]);
        assert!(geom::distance(back, local) < 1e-4, "{local:?} vs {back:?}");
        nodes.insert(n.attribute("id").expect("id").to_owned(), local);
    }
    let ways: HashMap<String, Vec<String>> = doc
        .descendants()
        .filter(|n| n.has_tag_name("way"))
        .map(|w| {
            let refs = w
                .children()
                .filter(|c| c.has_tag_name("nd"))
                .map(|c| c.attribute("ref").expect("ref").to_owned())
                .collect();
            (w.attribute("id").expect("id").to_owned(), refs)
        })
        .collect();
    let lanelets: Vec<(String, [Vec<String>; 2])> = doc
        .descendants()
        .filter(|n| n.has_tag_name("relation"))
        .map(|r| {
            let tag = |k: &str| {
                r.children()
                    .find(|c| c.attribute("k") == Some(k))
                    .and_then(|c| c.attribute("v"))
                    .map(str::to_owned)
            };
            assert_eq!(tag("type").as_deref(), Some("lanelet"));
            let member = |role: &str| {
                let id = r
                    .children()
                    .find(|c| c.attribute("role") == Some(role))
                    .and_then(|c| c.attribute("ref"))
                    .expect(role);
                ways[id].clone()
            };
            (
                tag("bevgraph:lane").expect("lane tag"),
                [member("left"), member("right")],
            )
        })
        .collect();
    let names: Vec<&str> = lanelets.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, vec!["0", "1", "2"]);
    for next in [1, 2] {
        for side in 0..2 {
            let a = &lanelets[0].1[side];
            assert_eq!(
                a.last(),
                lanelets[next].1[side].first(),
                "lane 0 -> {next}, side {side}"
            );
        }
    }
    // Lanes 1 and 2 share their start nodes only.
    assert_ne!(lanelets[1].1[0].last(), lanelets[2].1[0].last());
    // Every way's nodes are the lane map's boundary points.
    let map = LaneMap::new(&fork(), &o);
    for ((_, [left, _]), lane) in lanelets.iter().zip(&map.lanes) {
        for (id, p) in left.iter().zip(&lane.left) {
            assert!(geom::distance(nodes[id], *p) < 1e-5);
        }
    }
}

/// The paramPoly3 of a quadratic Bezier is the curve itself: evaluated at `p` in the start
/// frame and turned back, it gives `B(p)` to 1e-9 m; roads link directly where one lane
/// meets one, through a direct junction with one connection per edge elsewhere.
#[test]
fn opendrive_reference_lines_are_the_bezier_curves_exactly() {
    let xml = opendrive::to_xodr(&fork(), &opts());
    let doc = roxmltree::Document::parse(&xml).expect("well-formed XML");
    let map = LaneMap::new(&fork(), &opts());
    let roads: Vec<_> = doc
        .descendants()
        .filter(|n| n.has_tag_name("road"))
        .collect();
    assert_eq!(roads.len(), 3);
    for (road, lane) in roads.iter().zip(&map.lanes) {
        let g = road
            .descendants()
            .find(|n| n.has_tag_name("geometry"))
            .expect("geometry");
        let num = |n: roxmltree::Node, k: &str| n.attribute(k).expect(k).parse::<f64>().expect(k);
        let (x, y, hdg) = (num(g, "x"), num(g, "y"), num(g, "hdg"));
        let poly = g.first_element_child().expect("paramPoly3");
        assert_eq!(poly.tag_name().name(), "paramPoly3");
        let k: Vec<f64> = ["aU", "bU", "cU", "dU", "aV", "bV", "cV", "dV"]
            .iter()
            .map(|a| num(poly, a))
            .collect();
        let curve = Bezier::new(lane.control.clone()).expect("curve");
        for i in 0..=10 {
            let p = f64::from(i) / 10.0;
            let u = k[0] + k[1] * p + k[2] * p * p + k[3] * p * p * p;
            let v = k[4] + k[5] * p + k[6] * p * p + k[7] * p * p * p;
            let (s, c) = hdg.sin_cos();
            let got = [x + u * c - v * s, y + u * s + v * c];
            assert!(geom::distance(got, curve.eval(p)) < 1e-9, "{got:?} at {p}");
        }
    }
    let junctions: Vec<_> = doc
        .descendants()
        .filter(|n| n.has_tag_name("junction"))
        .collect();
    assert_eq!(junctions.len(), 1, "the fork");
    assert_eq!(junctions[0].attribute("type"), Some("direct"));
    let pairs: Vec<(&str, &str)> = junctions[0]
        .children()
        .filter(|n| n.has_tag_name("connection"))
        .map(|c| {
            (
                c.attribute("incomingRoad").expect("in"),
                c.attribute("linkedRoad").expect("out"),
            )
        })
        .collect();
    assert_eq!(pairs, vec![("1", "2"), ("1", "3")]);
}

#[test]
fn scenes_move_onto_their_map() {
    // A camera at (100, 200) facing west: BEV z = map -X, BEV x (right) = map +Y; its z
    // axis stretched by 2 to check that extents follow the mapped axes.
    let m = BevToMap([[0.0, -2.0, 100.0], [1.0, 0.0, 200.0]]);
    let scene = fork();
    let moved = scene_on_map(&scene, &m);
    assert_eq!(moved.lanes.edges, scene.lanes.edges);
    for (a, b) in moved.lanes.lanes.iter().zip(&scene.lanes.lanes) {
        assert_eq!(a.score, b.score);
        for (p, q) in a.points.iter().zip(&b.points) {
            assert_eq!(*p, [100.0 - 2.0 * q[1], 200.0 + q[0]]);
        }
    }
    let (o, was) = (&moved.objects[0], &scene.objects[0]);
    assert_eq!(o.center, m.point(was.center));
    // Heading along BEV +z (yaw pi/2) becomes map -X (yaw 0 after the half-turn), twice as
    // long; across it, BEV x becomes map +Y, the width kept.
    let car = Object {
        yaw: std::f64::consts::FRAC_PI_2,
        ..was.clone()
    };
    let turned = scene_on_map(
        &Scene {
            objects: vec![car.clone()],
            ..scene.clone()
        },
        &m,
    )
    .objects
    .remove(0);
    assert!(turned.yaw.abs() < 1e-12, "{}", turned.yaw);
    assert!((turned.length - 2.0 * car.length).abs() < 1e-12);
    assert!((turned.width - car.width).abs() < 1e-12);
    assert_eq!(turned.class, car.class);
}
