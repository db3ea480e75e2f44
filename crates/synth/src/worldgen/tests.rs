//! Tests of the world generator: determinism, map invariants, traffic side, objects, ego.

use std::f64::consts::PI;

use super::*;
use crate::world::{MapLane, MarkingStyle, WorldObject};

fn world(seed: u64) -> (World, CameraRig) {
    generate_world(&mut sample_rng(11, seed), &WorldConfig::default())
}

fn dist(a: geom::Point, b: geom::Point) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

fn heading_at(l: &MapLane, i: usize) -> f64 {
    let n = l.centerline.len();
    let (a, b) = if i + 1 < n {
        (l.centerline[i], l.centerline[i + 1])
    } else {
        (l.centerline[i - 1], l.centerline[i])
    };
    (b[1] - a[1]).atan2(b[0] - a[0])
}

fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(2.0 * PI);
    d.min(2.0 * PI - d)
}

/// The smallest heading difference to `heading` among lane points within `radius` of `p`
/// (infinity if none).
fn along_a_lane(world: &World, p: geom::Point, heading: f64, radius: f64) -> f64 {
    let mut best = f64::INFINITY;
    for l in &world.lanes {
        for (k, q) in l.centerline.iter().enumerate() {
            if dist(p, *q) <= radius {
                best = best.min(angle_diff(heading_at(l, k), heading));
            }
        }
    }
    best
}

/// Nearest lane point to `p`: (lane, point index, distance).
fn nearest(world: &World, p: geom::Point) -> (usize, usize, f64) {
    let mut best = (0, 0, f64::INFINITY);
    for (li, l) in world.lanes.iter().enumerate() {
        for (k, q) in l.centerline.iter().enumerate() {
            let d = dist(p, *q);
            if d < best.2 {
                best = (li, k, d);
            }
        }
    }
    best
}

#[test]
fn same_seed_same_world_different_seed_different_world() {
    for seed in 0..5 {
        assert_eq!(world(seed), world(seed));
    }
    assert_ne!(world(0), world(1));
}

#[test]
fn sample_streams_are_independent() {
    let a: Vec<u64> = (0..8).map(|_| sample_rng(3, 0).next_u64()).collect();
    assert!(a.windows(2).all(|w| w[0] == w[1]));
    let mut r0 = sample_rng(3, 0);
    let mut r1 = sample_rng(3, 1);
    let s0: Vec<u64> = (0..64).map(|_| r0.next_u64()).collect();
    let s1: Vec<u64> = (0..64).map(|_| r1.next_u64()).collect();
    // Not equal and not a shifted copy of each other.
    for shift in 0..8 {
        assert_ne!(&s0[shift..shift + 32], &s1[..32]);
        assert_ne!(&s1[shift..shift + 32], &s0[..32]);
    }
    assert_ne!(sample_rng(3, 0).next_u64(), sample_rng(4, 0).next_u64());
}

#[test]
fn map_lanes_are_dense_linked_exactly_and_without_dead_ends() {
    let cfg = WorldConfig::default();
    for seed in 0..50 {
        let (w, _) = world(seed);
        assert!(!w.lanes.is_empty());
        let mut has_pred = vec![false; w.lanes.len()];
        for (i, l) in w.lanes.iter().enumerate() {
            assert_eq!(l.id, i);
            assert!(l.centerline.len() >= 2, "seed {seed} lane {i}");
            assert!((3.0..=3.7).contains(&l.width));
            for seg in l.centerline.windows(2) {
                let d = dist(seg[0], seg[1]);
                assert!(d > 1e-6 && d <= 0.5, "seed {seed} lane {i}: spacing {d}");
            }
            let last = l.centerline[l.centerline.len() - 1];
            for &s in &l.successors {
                assert!(s < w.lanes.len() && s != i);
                // Exactly, bit for bit.
                assert_eq!(w.lanes[s].centerline[0], last, "seed {seed}: {i} -> {s}");
                has_pred[s] = true;
            }
            let mut sorted = l.successors.clone();
            sorted.sort_unstable();
            sorted.dedup();
            assert_eq!(sorted.len(), l.successors.len(), "duplicate successor");
            // Lanes end only at the map boundary (the reference line passes the boundary
            // circle; a lane up to 4 lanes off it may end inside where the road meets the
            // circle obliquely).
            if l.successors.is_empty() {
                let r = last[0].hypot(last[1]);
                assert!(
                    r > cfg.map_radius - 16.0,
                    "seed {seed}: lane {i} dead-ends at r = {r}"
                );
            }
            // Map lanes are long enough to be seen: road sections are at least 8 m along
            // the reference line (less on the inside of a curve), and roads end near the
            // boundary.
            if l.kind == LaneKind::Road {
                let len: f64 = l.centerline.windows(2).map(|s| dist(s[0], s[1])).sum();
                assert!(len > 5.0, "seed {seed}: lane {i} is {len} m");
                let r = l.centerline[0][0].hypot(l.centerline[0][1]);
                assert!(r < cfg.map_radius + 100.0, "seed {seed}: lane {i} at {r} m");
            }
        }
        for (i, l) in w.lanes.iter().enumerate() {
            if !has_pred[i] {
                let r = l.centerline[0][0].hypot(l.centerline[0][1]);
                assert!(
                    r > cfg.map_radius - 16.0,
                    "seed {seed}: lane {i} starts from nothing"
                );
            }
        }
    }
}

#[test]
fn traffic_keeps_to_its_side_and_turns_are_labelled_by_geometry() {
    let (mut rht, mut lht) = (0, 0);
    for seed in 0..40 {
        let (w, _) = world(seed);
        if w.left_hand_traffic {
            lht += 1;
        } else {
            rht += 1;
        }
        // Opposite-direction lanes next to a road lane lie on its left in right-hand
        // traffic, on its right in left-hand traffic.
        for l in w.lanes.iter().filter(|l| l.kind == LaneKind::Road) {
            let i = l.centerline.len() / 2;
            let p = l.centerline[i];
            let h = heading_at(l, i);
            let d = [h.cos(), h.sin()];
            for o in w
                .lanes
                .iter()
                .filter(|o| o.kind == LaneKind::Road && o.id != l.id)
            {
                for (k, q) in o.centerline.iter().enumerate() {
                    let v = [q[0] - p[0], q[1] - p[1]];
                    let along = v[0] * d[0] + v[1] * d[1];
                    let cross = d[0] * v[1] - d[1] * v[0];
                    if along.abs() > 0.3 || cross.abs() > 4.0 {
                        continue;
                    }
                    if angle_diff(heading_at(o, k), h + PI) < 0.2 {
                        let left = cross > 0.0;
                        assert_eq!(left, !w.left_hand_traffic, "seed {seed} lane {}", l.id);
                    }
                }
            }
        }
        // A left turn turns counter-clockwise, a right turn clockwise.
        for l in &w.lanes {
            if let LaneKind::Connector(turn) = l.kind {
                let n = l.centerline.len();
                let delta = {
                    let d = heading_at(l, n - 1) - heading_at(l, 0);
                    (d + PI).rem_euclid(2.0 * PI) - PI
                };
                match turn {
                    Turn::Left => assert!(delta > 0.5, "seed {seed}: left turn by {delta}"),
                    Turn::Right => assert!(delta < -0.5, "seed {seed}: right turn by {delta}"),
                    Turn::Straight => assert!(delta.abs() < 0.75, "seed {seed}: straight {delta}"),
                }
            }
        }
    }
    assert!(
        rht > 5 && lht > 5,
        "both traffic sides occur: {rht} / {lht}"
    );
}

#[test]
fn turns_do_not_cross_within_an_approach() {
    // Lanes entering an intersection side by side: if a lane turns towards the curb (right
    // in right-hand traffic, left in left-hand traffic), every lane beside it on the curb
    // side turns that way too; likewise for the far turn on the inner side.
    for seed in 0..40 {
        let (w, _) = world(seed);
        let (curb_turn, far_turn) = if w.left_hand_traffic {
            (Turn::Left, Turn::Right)
        } else {
            (Turn::Right, Turn::Left)
        };
        let turns_of = |l: &MapLane| -> Vec<Turn> {
            l.successors
                .iter()
                .filter_map(|&s| match w.lanes[s].kind {
                    LaneKind::Connector(t) => Some(t),
                    LaneKind::Road => None,
                })
                .collect()
        };
        for c in &w.lanes {
            let LaneKind::Connector(turn) = c.kind else {
                continue;
            };
            if turn == Turn::Straight {
                continue;
            }
            let p = c.centerline[0];
            let h = heading_at(c, 0);
            let d = [h.cos(), h.sin()];
            for o in w.lanes.iter().filter(|o| o.kind == LaneKind::Road) {
                let q = o.centerline[o.centerline.len() - 1];
                if dist(p, q) > 15.0 || q == p {
                    continue;
                }
                let v = [q[0] - p[0], q[1] - p[1]];
                let along = v[0] * d[0] + v[1] * d[1];
                let cross = d[0] * v[1] - d[1] * v[0];
                let same_way = angle_diff(heading_at(o, o.centerline.len() - 1), h) < 0.1;
                if !same_way || along.abs() > 0.5 || cross.abs() < 1.0 {
                    continue;
                }
                let right_of = cross < 0.0;
                let curb_side = right_of != w.left_hand_traffic;
                let expect = if curb_side { curb_turn } else { far_turn };
                if turn == expect {
                    assert!(
                        turns_of(o).contains(&turn),
                        "seed {seed}: lane {} beside connector {} does not turn {turn:?}",
                        o.id,
                        c.id
                    );
                }
            }
        }
    }
}

#[test]
fn objects_are_realistic_apart_and_on_lanes_or_sidewalks() {
    let classes = scene::ClassList::paper();
    let mut seen = vec![0; classes.len()];
    for seed in 0..30 {
        let (w, rig) = world(seed);
        let ego = WorldObject {
            class: "ego".into(),
            center: rig.position,
            length: 4.0,
            width: 1.8,
            height: 1.5,
            heading: rig.heading,
            color: [0; 3],
        };
        for (i, o) in w.objects.iter().enumerate() {
            let k = classes.index_of(&o.class).expect("a paper class");
            seen[k] += 1;
            let (lo, hi) = match o.class.as_str() {
                "car" => ([3.5, 1.6, 1.3], [5.4, 2.1, 2.0]),
                "truck" => ([6.0, 2.3, 2.7], [9.5, 2.6, 3.6]),
                "bus" => ([10.0, 2.5, 3.0], [12.5, 2.95, 3.4]),
                "motorcycle" => ([1.9, 0.7, 1.25], [2.3, 0.95, 1.5]),
                "bicycle" => ([1.65, 0.5, 1.5], [1.9, 0.7, 1.75]),
                _ => ([0.45, 0.45, 1.45], [0.75, 0.75, 1.95]),
            };
            let size = [o.length, o.width, o.height];
            for j in 0..3 {
                assert!(
                    size[j] >= lo[j] && size[j] <= hi[j],
                    "{} size {size:?}",
                    o.class
                );
            }
            assert!(o.length >= o.width);
            let fp = o.footprint();
            assert!(
                !super::objects::overlaps(&fp, &ego.footprint(), 0.0),
                "seed {seed}: object on the ego"
            );
            for p in &w.objects[i + 1..] {
                assert!(
                    !super::objects::overlaps(&fp, &p.footprint(), 0.0),
                    "seed {seed}: objects overlap"
                );
            }
            if matches!(o.class.as_str(), "car" | "truck" | "bus") {
                // On a lane, along it (lateral jitter 0.25 m, heading jitter 2 degrees).
                let off = along_a_lane(&w, o.center, o.heading, 0.5);
                assert!(
                    off < 0.06,
                    "seed {seed}: a {} at {off} rad to its lane",
                    o.class
                );
            }
        }
    }
    assert!(seen.iter().all(|&n| n > 0), "every class occurs: {seen:?}");
}

#[test]
fn ego_sits_on_a_lane_with_a_jittered_camera() {
    let cfg = WorldConfig::default();
    for seed in 0..40 {
        let (w, rig) = world(seed);
        let off = along_a_lane(&w, rig.position, rig.heading, cfg.lateral_jitter + 0.25);
        let jitter = cfg.heading_jitter_deg.to_radians();
        assert!(
            off <= jitter + 0.02,
            "seed {seed}: ego at {off} rad to its lane"
        );
        assert!(rig.position[0].hypot(rig.position[1]) <= cfg.ego_max_radius + 1.0);
        assert!((1.5..=1.8).contains(&rig.height));
        assert!(rig.pitch.abs() <= 1.5f64.to_radians() && rig.roll.abs() <= 1f64.to_radians());
        let k = rig.intrinsics;
        assert_eq!((k.width, k.height), (800, 448));
        assert!((k.fx - 633.2).abs() <= 6.4 && k.fx == k.fy, "fx {}", k.fx);
        assert!((k.cx - 400.0).abs() <= 4.0 && (k.cy - 224.0).abs() <= 4.0);
    }
}

#[test]
fn worlds_have_surfaces_markings_and_buildings() {
    let mut styles = std::collections::BTreeSet::new();
    let (mut buildings, mut intersections) = (0, 0);
    for seed in 0..30 {
        let (w, _) = world(seed);
        assert!(w.surfaces.iter().any(|s| s.kind == SurfaceKind::Asphalt));
        assert_eq!(w.background, SurfaceKind::Grass);
        for s in &w.surfaces {
            assert!(s.polygon.len() >= 3);
        }
        for m in &w.markings {
            assert!(m.polyline.len() >= 2 && m.width > 0.0);
            styles.insert(format!("{:?}", m.style));
            if m.style == MarkingStyle::StopLine {
                assert!(w.intersections > 0);
            }
        }
        for b in &w.buildings {
            assert_eq!(b.footprint.len(), 4);
            assert!(b.height >= 4.0);
            // Clear of the lanes.
            for c in &b.footprint {
                assert!(nearest(&w, *c).2 > 2.0, "seed {seed}: building on a lane");
            }
        }
        buildings += w.buildings.len();
        intersections += w.intersections;
    }
    assert_eq!(styles.len(), 5, "every marking style occurs: {styles:?}");
    assert!(buildings > 0 && intersections > 0);
}

#[test]
fn config_defaults_validate_round_trip_and_bad_values_are_named() {
    let cfg = WorldConfig::default();
    assert_eq!(cfg.validate(), Ok(()));
    let json = serde_json::to_string(&cfg).expect("serialise");
    let back: WorldConfig = serde_json::from_str(&json).expect("parse");
    assert_eq!(back, cfg);
    // Missing fields take their defaults; unknown fields are refused.
    let partial: WorldConfig =
        serde_json::from_str(r#"{"taper_probability": 0.5}"#).expect("parse");
    assert_eq!(partial.taper_probability, 0.5);
    assert_eq!(partial.lane_width, cfg.lane_width);
    assert!(serde_json::from_str::<WorldConfig>(r#"{"lanes": 3}"#).is_err());
    let bad = WorldConfig {
        lane_width: [3.7, 3.0],
        ..cfg.clone()
    };
    assert!(bad.validate().is_err_and(|e| e.starts_with("lane_width:")));
    let bad = WorldConfig {
        taper_probability: 1.5,
        ..cfg.clone()
    };
    assert!(
        bad.validate()
            .is_err_and(|e| e.starts_with("taper_probability:"))
    );
    let nominal = cfg.nominal_intrinsics();
    assert!((nominal.fx - 633.2).abs() < 1e-9 && nominal.cx == 400.0 && nominal.cy == 224.0);
}

#[test]
fn templates_can_be_forced() {
    // Only corridors: no intersections; only two intersections: two.
    let mut cfg = WorldConfig {
        template_weights: TemplateWeights {
            corridor: 1.0,
            one_intersection: 0.0,
            two_intersections: 0.0,
        },
        ..WorldConfig::default()
    };
    for seed in 0..5 {
        let (w, _) = generate_world(&mut sample_rng(5, seed), &cfg);
        assert_eq!(w.intersections, 0);
        assert!(w.lanes.iter().all(|l| l.kind == LaneKind::Road));
    }
    cfg.template_weights = TemplateWeights {
        corridor: 0.0,
        one_intersection: 0.0,
        two_intersections: 1.0,
    };
    let twos = (0..10)
        .filter(|&seed| {
            generate_world(&mut sample_rng(5, seed), &cfg)
                .0
                .intersections
                == 2
        })
        .count();
    // A draw that fails the layout checks eight times falls back to a corridor.
    assert!(twos >= 8, "{twos} of 10");
}

#[test]
fn rig_presets_make_the_real_cameras() {
    // Argoverse 2's front camera at half its native size: a portrait image, fx 1776 / 2.
    let (w, h) = RigPreset::Av2FrontCenter.native_size();
    let cfg = RigPreset::Av2FrontCenter.apply(&WorldConfig::default(), (w / 2, h / 2));
    assert!(cfg.validate().is_ok());
    let k = cfg.nominal_intrinsics();
    assert_eq!((k.width, k.height), (775, 1024));
    assert!((k.fx - 888.02).abs() < 0.01, "{k:?}");
    // nuScenes' front camera at its native size: its calibration's focal length.
    let nusc = RigPreset::NuscenesFront.apply(&WorldConfig::default(), (1600, 900));
    assert!((nusc.nominal_intrinsics().fx - 1266.417).abs() < 1e-9);
    // The drawn rigs keep to the preset's mounting and jitter; other settings are kept.
    for i in 0..20 {
        let (_, rig) = generate_world(&mut sample_rng(3, i), &cfg);
        assert!((1.35..=1.45).contains(&rig.height), "{}", rig.height);
        assert!(rig.pitch.abs() <= 1.0f64.to_radians() + 1e-12);
        assert!(rig.roll.abs() <= 0.6f64.to_radians() + 1e-12);
        assert!((rig.intrinsics.fx / 888.02 - 1.0).abs() <= cfg.focal_jitter + 1e-6);
    }
    assert_eq!(cfg.lane_width, WorldConfig::default().lane_width);
    // The default preset is the default config.
    assert_eq!(
        RigPreset::Default.apply(&WorldConfig::default(), (800, 448)),
        WorldConfig::default()
    );
}
