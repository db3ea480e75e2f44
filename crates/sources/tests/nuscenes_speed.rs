//! Speed of preparing one nuScenes sample with a real-size map (issue 4's target: under
//! 20 ms on one core with 1,000+ lanes, tables indexed and the map loaded). The real frame
//! gets a generated city map around its camera: a 1.2 km × 1.2 km grid of two-way streets
//! every 60 m, each block side one lane per direction (arcline paths with curved ends),
//! and a connector for every turn at every junction, with connectivity; the sample gets a
//! lidar sweep of real size, so that the occlusion mask is part of the time.
//!
//! Heavy (it writes and parses a map of tens of megabytes): ignored by default,
//! `scripts/heavy-tests.sh` runs it. The time is printed; the 20 ms bound is asserted in
//! optimised builds (`cargo test --release`), where it is meaningful.

use std::time::Instant;

use crate::nuscenes_common::*;
use sources::nuscenes::from_synthetic::{ExportOptions, export_synthetic};
use sources::nuscenes::map::{ArclinePath, Connectivity, Lane, LaneConnector, MapExpansion};
use sources::nuscenes::{NuScenesOptions, NuScenesSource};
use sources::prepare::{PrepareSource, SampleOutcome};
use synth::render::RenderConfig;
use synth::worldgen::WorldConfig;

fn straight(from: [f64; 2], to: [f64; 2]) -> ArclinePath {
    let yaw = (to[1] - from[1]).atan2(to[0] - from[0]);
    let len = (to[0] - from[0]).hypot(to[1] - from[1]);
    ArclinePath {
        start_pose: [from[0], from[1], yaw],
        end_pose: [to[0], to[1], yaw],
        shape: "LSR".into(),
        radius: 999.999,
        segment_length: [0.0, len, 0.0],
    }
}

/// The city map centred on `centre` (see the module docs).
fn city(centre: [f64; 2]) -> MapExpansion {
    let mut map = MapExpansion {
        version: "1.3".into(),
        canvas_edge: [5000.0, 5000.0],
        ..Default::default()
    };
    let n = 20; // 20 x 20 junctions, 60 m apart
    let step = 60.0;
    let margin = 8.0; // lanes stop short of the junction
    let origin = [
        centre[0] - step * n as f64 / 2.0,
        centre[1] - step * n as f64 / 2.0,
    ];
    let node = |i: usize, j: usize| [origin[0] + step * i as f64, origin[1] + step * j as f64];
    // Lanes into and out of each junction.
    let mut into: Vec<Vec<String>> = vec![Vec::new(); n * n];
    let mut out_of: Vec<Vec<String>> = vec![Vec::new(); n * n];
    let add_lane = |map: &mut MapExpansion, token: String, path: Vec<ArclinePath>| {
        map.lane.push(Lane {
            token: token.clone(),
            polygon_token: String::new(),
            lane_type: "CAR".into(),
            from_edge_line_token: String::new(),
            to_edge_line_token: String::new(),
            left_lane_divider_segments: vec![],
            right_lane_divider_segments: vec![],
        });
        map.arcline_path_3.insert(token, path);
    };
    let off = 1.8; // half a lane: right-hand traffic
    for i in 0..n {
        for j in 0..n {
            for (dir, (di, dj)) in [(0usize, (1i64, 0i64)), (1, (0, 1))] {
                let (ti, tj) = (i as i64 + di, j as i64 + dj);
                if ti >= n as i64 || tj >= n as i64 {
                    continue;
                }
                let (a, b) = (node(i, j), node(ti as usize, tj as usize));
                let (ux, uy) = (di as f64, dj as f64);
                // Right of travel is (uy, -ux).
                for (fwd, (s, e)) in [(true, (a, b)), (false, (b, a))] {
                    let sign = if fwd { 1.0 } else { -1.0 };
                    let (dx, dy) = (ux * sign, uy * sign);
                    let r = [dy * off, -dx * off];
                    let from = [s[0] + dx * margin + r[0], s[1] + dy * margin + r[1]];
                    let to = [e[0] - dx * margin + r[0], e[1] - dy * margin + r[1]];
                    let token = format!("lane-{i}-{j}-{dir}-{fwd}");
                    add_lane(&mut map, token.clone(), vec![straight(from, to)]);
                    let (si, sj, ei, ej) = if fwd {
                        (i, j, ti as usize, tj as usize)
                    } else {
                        (ti as usize, tj as usize, i, j)
                    };
                    out_of[si * n + sj].push(token.clone());
                    into[ei * n + ej].push(token);
                }
            }
        }
    }
    // Connectors: every incoming lane to every outgoing lane of the junction (not U-turns).
    let lane_end = |m: &MapExpansion, t: &str, end: bool| {
        let p = &m.arcline_path_3[t][0];
        if end { p.end_pose } else { p.start_pose }
    };
    let mut k = 0;
    for junction in 0..n * n {
        for a in &into[junction] {
            for b in &out_of[junction] {
                let s = lane_end(&map, a, true);
                let e = lane_end(&map, b, false);
                if ((s[2] - e[2]).abs() - std::f64::consts::PI).abs() < 1e-6 {
                    continue;
                }
                let token = format!("conn-{k}");
                k += 1;
                map.lane_connector.push(LaneConnector {
                    token: token.clone(),
                    polygon_token: String::new(),
                });
                map.arcline_path_3
                    .insert(token.clone(), vec![straight([s[0], s[1]], [e[0], e[1]])]);
                map.connectivity
                    .entry(a.clone())
                    .or_default()
                    .outgoing
                    .push(token.clone());
                map.connectivity.insert(
                    token,
                    Connectivity {
                        incoming: vec![a.clone()],
                        outgoing: vec![b.clone()],
                    },
                );
            }
        }
    }
    map
}

#[test]
#[ignore = "heavy (a real-size map): scripts/heavy-tests.sh runs it"]
fn one_sample_with_a_real_size_map_is_fast() {
    let root = build_root(&frame_dir().join("CAM_FRONT.jpg"));
    let f = frame();
    let p = poses(&f);
    let t = p.cam_ego_to_global.translation.vector;
    let map = city([t.x, t.y]);
    let (lanes, connectors) = (map.lane.len(), map.lane_connector.len());
    let path = root.path().join("maps/expansion/singapore-onenorth.json");
    std::fs::write(&path, serde_json::to_string(&map).expect("serialise")).expect("write");
    let bytes = std::fs::metadata(&path).expect("map").len();
    // A sweep of real size (LIDAR_TOP: 32 beams, about 34,700 points): rings of returns
    // from 3 m to 60 m around the sensor, below it (the ground) and above (walls).
    let mut sweep = Vec::new();
    for beam in 0..32 {
        let range = 3.0 + 57.0 * f64::from(beam) / 31.0;
        let z = -1.8 + 0.1 * f64::from(beam);
        for k in 0..1085 {
            let a = f64::from(k) * std::f64::consts::TAU / 1085.0;
            for v in [range * a.cos(), range * a.sin(), z, 0.0, f64::from(beam)] {
                sweep.extend_from_slice(&(v as f32).to_le_bytes());
            }
        }
    }
    let lidar = root.path().join("samples/LIDAR_TOP/frame.pcd.bin");
    std::fs::create_dir_all(lidar.parent().expect("parent")).expect("mkdir");
    std::fs::write(&lidar, &sweep).expect("write sweep");

    let t0 = Instant::now();
    let src = NuScenesSource::open(root.path(), None, NuScenesOptions::default()).expect("opens");
    let open_s = t0.elapsed().as_secs_f64();

    let mut times = Vec::new();
    let mut kept = 0;
    for _ in 0..50 {
        let t = Instant::now();
        let out = src.prepare(&root.sample).expect("prepares");
        times.push(t.elapsed().as_secs_f64() * 1e3);
        let SampleOutcome::Ready(s) = out else {
            panic!("skipped")
        };
        let vis = s.visibility.expect("mask");
        assert!(vis.count() > 0, "the sweep leaves cells visible");
        kept = s.scene.lanes.lanes.len();
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    eprintln!(
        "map: {lanes} lanes + {connectors} connectors ({:.1} MB), opened in {open_s:.2} s; \
         prepare one sample: median {median:.2} ms, min {:.2} ms, max {:.2} ms ({kept} lanes in view, 69 annotations, a 34,720-point sweep)",
        bytes as f64 / 1e6,
        times[0],
        times[times.len() - 1]
    );
    assert!(lanes + connectors >= 1000);
    assert!(kept > 5, "the city is in view: {kept} lanes");
    if !cfg!(debug_assertions) {
        assert!(median < 20.0, "median {median} ms");
    }
}

#[test]
#[ignore = "heavy (a real-size map): scripts/heavy-tests.sh runs it"]
fn exported_synthetic_samples_with_a_real_size_map_are_fast() {
    // The exporter's synthetic worlds in the nuScenes format, with map-only worlds added
    // until each location's map has 1,000+ lanes and connectors.
    let dir = tempfile::tempdir().expect("tmp");
    let opts = ExportOptions {
        samples: 8,
        seed: 5,
        world: WorldConfig {
            image_width: 400,
            image_height: 224,
            ..WorldConfig::default()
        },
        render: RenderConfig::plain(),
        quality: 80,
        map_worlds: 120,
        threads: 2,
        ..ExportOptions::default()
    };
    let summary = export_synthetic(dir.path(), &opts, &|_, _| {}).expect("export");
    let smallest = summary
        .locations
        .iter()
        .filter(|l| l.samples > 0)
        .map(|l| l.lanes + l.lane_connectors)
        .min()
        .expect("a location with samples");
    let t0 = Instant::now();
    let src = NuScenesSource::open(dir.path(), None, NuScenesOptions::default()).expect("opens");
    let open_s = t0.elapsed().as_secs_f64();
    let keys = src.sample_keys();
    let mut times = Vec::new();
    let mut lanes = 0;
    for _ in 0..5 {
        for k in &keys {
            let t = Instant::now();
            let out = src.prepare(k).expect("prepares");
            times.push(t.elapsed().as_secs_f64() * 1e3);
            if let SampleOutcome::Ready(s) = out {
                lanes += s.scene.lanes.lanes.len();
            }
        }
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    eprintln!(
        "export: {} samples, maps of {smallest}+ lanes and connectors per location \
         ({:?}), opened in {open_s:.2} s; prepare one sample: median {median:.2} ms, \
         max {:.2} ms ({} lanes per sample on average)",
        keys.len(),
        summary
            .locations
            .iter()
            .map(|l| (l.location.as_str(), l.lanes + l.lane_connectors))
            .collect::<Vec<_>>(),
        times[times.len() - 1],
        lanes / times.len().max(1)
    );
    assert!(smallest >= 1000, "maps of {smallest} lanes: add map worlds");
    if !cfg!(debug_assertions) {
        assert!(median < 20.0, "median {median} ms");
    }
}
