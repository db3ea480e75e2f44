//! Where the ego car stands: on a lane, biased towards approaching an intersection or a
//! lane split / merge so that many samples see one.

use geom::{Point, Rng};

use super::WorldConfig;
use super::lanes::{LaneSource, Lanes};
use super::network::Network;
use crate::world::LaneKind;

/// The ego pose on the ground (before the jitter of the camera rig).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct EgoPose {
    pub position: Point,
    pub heading: f64,
}

/// The point and heading at arc length `a` along a polyline (clamped).
pub(crate) fn along(poly: &[Point], a: f64) -> (Point, f64) {
    let mut left = a.max(0.0);
    for w in poly.windows(2) {
        let len = (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
        if left <= len || len == 0.0 {
            let f = if len > 0.0 { left / len } else { 0.0 };
            let p = [
                w[0][0] + f * (w[1][0] - w[0][0]),
                w[0][1] + f * (w[1][1] - w[0][1]),
            ];
            return (p, (w[1][1] - w[0][1]).atan2(w[1][0] - w[0][0]));
        }
        left -= len;
    }
    let n = poly.len();
    if n >= 2 {
        let (p, q) = (poly[n - 2], poly[n - 1]);
        return (q, (q[1] - p[1]).atan2(q[0] - p[0]));
    }
    (poly.first().copied().unwrap_or([0.0, 0.0]), 0.0)
}

/// The length of a polyline.
pub(crate) fn length(poly: &[Point]) -> f64 {
    poly.windows(2)
        .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
        .sum()
}

fn on_road(net: &Network, road: usize, forward: bool, k: usize, s: f64) -> Option<EgoPose> {
    let r = &net.roads[road];
    if !(0.0..=r.length()).contains(&s) {
        return None;
    }
    let off = r.lane_offset(forward, k, s)?;
    let pose = r.line.pose(s);
    let heading = if forward {
        pose.theta
    } else {
        pose.theta + std::f64::consts::PI
    };
    Some(EgoPose {
        position: pose.offset(off),
        heading,
    })
}

fn approach_node(rng: &mut Rng, cfg: &WorldConfig, net: &Network) -> Option<EgoPose> {
    if net.nodes.is_empty() {
        return None;
    }
    let node = &net.nodes[rng.int(0, net.nodes.len() - 1)];
    let arm = &node.arms[rng.int(0, node.arms.len() - 1)];
    let road = &net.roads[arm.road];
    let forward = arm.incoming_forward();
    let n = road.side(forward).count_at(arm.mouth_s(road)).round() as usize;
    if n == 0 {
        return None;
    }
    let k = rng.int(0, n - 1);
    let d = rng.range(cfg.approach_distance[0], cfg.approach_distance[1]);
    let s = arm.s_into(road, d);
    on_road(net, arm.road, forward, k, s).or_else(|| on_road(net, arm.road, forward, 0, s))
}

fn approach_taper(rng: &mut Rng, cfg: &WorldConfig, net: &Network) -> Option<EgoPose> {
    let mut tapers = Vec::new();
    for (ri, r) in net.roads.iter().enumerate() {
        for forward in [true, false] {
            if r.side(forward).has_taper() {
                tapers.push((ri, forward));
            }
        }
    }
    if tapers.is_empty() {
        return None;
    }
    let (ri, forward) = tapers[rng.int(0, tapers.len() - 1)];
    let side = *net.roads[ri].side(forward);
    let d = rng.range(cfg.approach_distance[0], cfg.approach_distance[1]);
    let s = if forward { side.t0 - d } else { side.t1 + d };
    let n = if forward { side.n0 } else { side.n1 };
    let k = rng.int(0, n.max(1) - 1);
    on_road(net, ri, forward, k, s).or_else(|| on_road(net, ri, forward, 0, s))
}

fn on_connector(rng: &mut Rng, lanes: &Lanes) -> Option<EgoPose> {
    let conns: Vec<usize> = (0..lanes.lanes.len())
        .filter(|&i| matches!(lanes.sources[i], LaneSource::Connector { .. }))
        .collect();
    if conns.is_empty() {
        return None;
    }
    let lane = &lanes.lanes[conns[rng.int(0, conns.len() - 1)]];
    let len = length(&lane.centerline);
    let (p, heading) = along(&lane.centerline, len * rng.range(0.1, 0.8));
    Some(EgoPose {
        position: p,
        heading,
    })
}

fn anywhere(rng: &mut Rng, cfg: &WorldConfig, lanes: &Lanes) -> Option<EgoPose> {
    let roads: Vec<usize> = (0..lanes.lanes.len())
        .filter(|&i| lanes.lanes[i].kind == LaneKind::Road)
        .collect();
    for _ in 0..40 {
        let lane = &lanes.lanes[roads[rng.int(0, roads.len().max(1) - 1)]];
        let len = length(&lane.centerline);
        let (p, heading) = along(&lane.centerline, len * rng.uniform());
        if p[0].hypot(p[1]) <= cfg.ego_max_radius * 0.75 {
            return Some(EgoPose {
                position: p,
                heading,
            });
        }
    }
    None
}

/// Places the ego: by the weights of [`super::EgoWeights`], approaching an intersection,
/// approaching a taper (lane split or merge), inside an intersection on a connector, or
/// anywhere on a road lane near the map centre; modes that the map cannot offer fall
/// back to the last. The pose is on the lane's centreline (jitter comes later).
pub(crate) fn place(rng: &mut Rng, cfg: &WorldConfig, net: &Network, lanes: &Lanes) -> EgoPose {
    let w = &cfg.ego;
    let total =
        w.approach_intersection + w.approach_split_or_merge + w.in_intersection + w.anywhere;
    for _ in 0..12 {
        let u = rng.uniform() * total;
        let pose = if u < w.approach_intersection {
            approach_node(rng, cfg, net)
        } else if u < w.approach_intersection + w.approach_split_or_merge {
            approach_taper(rng, cfg, net)
        } else if u < w.approach_intersection + w.approach_split_or_merge + w.in_intersection {
            on_connector(rng, lanes)
        } else {
            anywhere(rng, cfg, lanes)
        };
        if let Some(p) = pose
            && p.position[0].hypot(p.position[1]) <= cfg.ego_max_radius
        {
            return p;
        }
    }
    if let Some(p) = anywhere(rng, cfg, lanes) {
        return p;
    }
    // The first road lane's start: always exists.
    let lane = &lanes.lanes[0];
    let (p, heading) = along(&lane.centerline, 0.0);
    EgoPose {
        position: p,
        heading,
    }
}
