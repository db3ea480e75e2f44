//! Map lanes from the network: every road lane cut at the road's breaks, connectors through
//! every intersection (cubic Hermite curves between lane ends), successor links, and the
//! snapping that makes a successor's first point equal its predecessor's last point
//! exactly.

use std::f64::consts::{FRAC_PI_2, PI};

use geom::{Point, Rng};

use super::network::{Arm, Network, Node};
use crate::world::{LaneKind, MapLane, Turn};

/// Largest spacing of map-lane points (the format allows 0.5 m).
pub(crate) const LANE_STEP: f64 = 0.45;

/// Where a map lane comes from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum LaneSource {
    /// Lane `k` of a road side, over the road's `interval`-th section.
    Road {
        road: usize,
        forward: bool,
        k: usize,
        interval: usize,
    },
    /// A connector through a node.
    Connector { node: usize },
}

/// The map lanes and, per road end, the lanes that end / start there (by lane index `k`).
pub(crate) struct Lanes {
    pub lanes: Vec<MapLane>,
    pub sources: Vec<LaneSource>,
    /// Per road: lanes entering the node at `s = 0` (backward side), by `k`.
    pub start_in: Vec<Vec<usize>>,
    /// Per road: lanes leaving the node at `s = 0` (forward side), by `k`.
    pub start_out: Vec<Vec<usize>>,
    /// Per road: lanes entering the node at `s = length` (forward side), by `k`.
    pub end_in: Vec<Vec<usize>>,
    /// Per road: lanes leaving the node at `s = length` (backward side), by `k`.
    pub end_out: Vec<Vec<usize>>,
}

fn dir(theta: f64) -> Point {
    let (s, c) = theta.sin_cos();
    [c, s]
}

/// Wraps an angle into `(-pi, pi]`.
fn signed(a: f64) -> f64 {
    let r = (a + PI).rem_euclid(2.0 * PI) - PI;
    if r <= -PI { r + 2.0 * PI } else { r }
}

/// A cubic Hermite curve from `p0` (direction `t0`) to `p1` (direction `t1`), tangent
/// magnitude `m`, resampled at equal arc-length steps of at most [`LANE_STEP`]; the end
/// points are exact.
pub(crate) fn hermite(p0: Point, t0: Point, p1: Point, t1: Point, m: f64) -> Vec<Point> {
    let chord = (p1[0] - p0[0]).hypot(p1[1] - p0[1]);
    let fine_n = ((chord * 8.0).ceil() as usize).max(16);
    let eval = |t: f64| {
        let (t2, t3) = (t * t, t * t * t);
        let h00 = 2.0 * t3 - 3.0 * t2 + 1.0;
        let h10 = t3 - 2.0 * t2 + t;
        let h01 = -2.0 * t3 + 3.0 * t2;
        let h11 = t3 - t2;
        [
            h00 * p0[0] + h10 * m * t0[0] + h01 * p1[0] + h11 * m * t1[0],
            h00 * p0[1] + h10 * m * t0[1] + h01 * p1[1] + h11 * m * t1[1],
        ]
    };
    let fine: Vec<Point> = (0..=fine_n)
        .map(|i| eval(i as f64 / fine_n as f64))
        .collect();
    resample(&fine, LANE_STEP)
}

/// A polyline resampled at equal arc-length steps of at most `step`; the end points are
/// kept exactly.
pub(crate) fn resample(poly: &[Point], step: f64) -> Vec<Point> {
    if poly.len() < 2 {
        return poly.to_vec();
    }
    let mut cum = Vec::with_capacity(poly.len());
    cum.push(0.0);
    for w in poly.windows(2) {
        let last = cum.last().copied().unwrap_or(0.0);
        cum.push(last + (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]));
    }
    let total = cum.last().copied().unwrap_or(0.0);
    let n = ((total / step).ceil() as usize).max(1);
    let mut out = Vec::with_capacity(n + 1);
    out.push(poly[0]);
    let mut seg = 0;
    for i in 1..n {
        let a = total * i as f64 / n as f64;
        while seg + 2 < cum.len() && cum[seg + 1] < a {
            seg += 1;
        }
        let len = cum[seg + 1] - cum[seg];
        let f = if len > 0.0 { (a - cum[seg]) / len } else { 0.0 };
        let (p, q) = (poly[seg], poly[seg + 1]);
        out.push([p[0] + f * (q[0] - p[0]), p[1] + f * (q[1] - p[1])]);
    }
    out.push(poly[poly.len() - 1]);
    out
}

/// Builds all map lanes of the network.
pub(crate) fn build(rng: &mut Rng, net: &Network) -> Lanes {
    let nr = net.roads.len();
    let mut out = Lanes {
        lanes: Vec::new(),
        sources: Vec::new(),
        start_in: vec![Vec::new(); nr],
        start_out: vec![Vec::new(); nr],
        end_in: vec![Vec::new(); nr],
        end_out: vec![Vec::new(); nr],
    };
    for (ri, road) in net.roads.iter().enumerate() {
        let nb = road.breaks.len();
        let reach = road.max_half_width() + 1.0;
        for forward in [true, false] {
            let side = *road.side(forward);
            // segment[k][interval] = lane id
            let mut segment: Vec<Vec<Option<usize>>> = vec![vec![None; nb - 1]; side.max()];
            for (k, row) in segment.iter_mut().enumerate() {
                for i in 0..nb - 1 {
                    let (a, b) = (road.breaks[i], road.breaks[i + 1]);
                    if !side.exists_over(k, a, b) {
                        continue;
                    }
                    let mut pts: Vec<Point> = road
                        .line
                        .stations(a, b, LANE_STEP, reach)
                        .into_iter()
                        .map(|s| {
                            let d = road.lane_offset(forward, k, s).unwrap_or(0.0);
                            road.line.at(s, d)
                        })
                        .collect();
                    if !forward {
                        pts.reverse();
                    }
                    let id = out.lanes.len();
                    out.lanes.push(MapLane {
                        id,
                        centerline: pts,
                        width: road.lane_width,
                        successors: Vec::new(),
                        kind: LaneKind::Road,
                    });
                    out.sources.push(LaneSource::Road {
                        road: ri,
                        forward,
                        k,
                        interval: i,
                    });
                    row[i] = Some(id);
                }
            }
            // Links across each inner break, in travel order.
            for i in 0..nb.saturating_sub(2) {
                let s = road.breaks[i + 1];
                for ka in 0..side.max() {
                    for kb in 0..side.max() {
                        let (Some(oa), Some(ob)) =
                            (side.lane_offset(ka, s), side.lane_offset(kb, s))
                        else {
                            continue;
                        };
                        if (oa - ob).abs() > 1e-9 {
                            continue;
                        }
                        let (from, to) = if forward {
                            (segment[ka][i], segment[kb][i + 1])
                        } else {
                            (segment[ka][i + 1], segment[kb][i])
                        };
                        if let (Some(from), Some(to)) = (from, to) {
                            out.lanes[from].successors.push(to);
                        }
                    }
                }
            }
            let first: Vec<usize> = segment.iter().filter_map(|r| r[0]).collect();
            let last: Vec<usize> = segment.iter().filter_map(|r| r[nb - 2]).collect();
            if forward {
                out.start_out[ri] = first;
                out.end_in[ri] = last;
            } else {
                out.start_in[ri] = first;
                out.end_out[ri] = last;
            }
        }
    }
    for ni in 0..net.nodes.len() {
        connectors(rng, net, ni, &mut out);
    }
    snap(&mut out.lanes);
    out
}

/// The turn from travelling at heading `from` to heading `to`.
fn classify(delta: f64) -> Turn {
    if delta.abs() < 40f64.to_radians() {
        Turn::Straight
    } else if delta > 0.0 {
        Turn::Left
    } else {
        Turn::Right
    }
}

/// Connectors through node `ni` (right-hand traffic): the curb lane turns right into the
/// curb lane, the innermost lane turns left into the innermost lane, lanes go straight
/// pairwise from the inside out (on three or more approach lanes the innermost may be
/// left-turn only); a lane left without a connector turns right if it is in the outer
/// half of its approach, left if in the inner half (multi-lane turns, side by side), else
/// goes straight on, else to the nearest exit.
fn connectors(rng: &mut Rng, net: &Network, ni: usize, out: &mut Lanes) {
    let node = &net.nodes[ni];
    let lanes_at = |arm: &Arm, incoming: bool| -> Vec<usize> {
        match (arm.at_start, incoming) {
            (true, true) => out.start_in[arm.road].clone(),
            (true, false) => out.start_out[arm.road].clone(),
            (false, true) => out.end_in[arm.road].clone(),
            (false, false) => out.end_out[arm.road].clone(),
        }
    };
    let mut new: Vec<Connection> = Vec::new();
    for ai in 0..node.arms.len() {
        new.extend(approach_connectors(rng, node, ai, &lanes_at));
    }
    feed_unfed_exits(node, &lanes_at, &mut new);
    for c in new {
        add_connector(out, ni, c);
    }
}

/// A connector to be: lane `from` into lane `to`, turning by `delta` (radians) onto the
/// exit arm's heading `out_angle`.
#[derive(Clone, Copy, Debug)]
struct Connection {
    from: usize,
    to: usize,
    turn: Turn,
    delta: f64,
    out_angle: f64,
}

/// The lanes (indices into the network's lanes) of an arm's road at that node, coming in
/// or going out.
type LanesAt<'a> = dyn Fn(&Arm, bool) -> Vec<usize> + 'a;

/// The connectors of the lanes coming in on arm `ai` (see [`connectors`]): at most one
/// straight exit (the one closest to straight ahead), the curb and inner turns, straight
/// pairs, then a connector for every lane still without one.
fn approach_connectors(
    rng: &mut Rng,
    node: &Node,
    ai: usize,
    lanes_at: &LanesAt<'_>,
) -> Vec<Connection> {
    let arm = &node.arms[ai];
    let inc = lanes_at(arm, true);
    if inc.is_empty() {
        return Vec::new();
    }
    let heading_in = arm.angle + PI;
    let left_only_inner = inc.len() >= 3 && rng.uniform() < 0.5;
    // Exits with their turn and heading change.
    let mut exits: Vec<(usize, f64, Turn)> = node
        .arms
        .iter()
        .enumerate()
        .filter(|(bi, _)| *bi != ai)
        .map(|(bi, b)| {
            let d = signed(b.angle - heading_in);
            (bi, d, classify(d))
        })
        .collect();
    // At most one straight exit: the one closest to straight ahead.
    let straight: Vec<usize> = (0..exits.len())
        .filter(|&e| exits[e].2 == Turn::Straight)
        .collect();
    if straight.len() > 1 {
        let best = straight
            .iter()
            .copied()
            .min_by(|&a, &b| exits[a].1.abs().total_cmp(&exits[b].1.abs()))
            .unwrap_or(straight[0]);
        for &e in &straight {
            if e != best {
                exits[e].2 = if exits[e].1 > 0.0 {
                    Turn::Left
                } else {
                    Turn::Right
                };
            }
        }
    }
    let mut served = vec![false; inc.len()];
    let mut pairs: Vec<(usize, usize, usize, Turn, f64)> = Vec::new();
    for &(bi, delta, turn) in &exits {
        let outs = lanes_at(&node.arms[bi], false);
        if outs.is_empty() {
            continue;
        }
        match turn {
            Turn::Right => pairs.push((inc.len() - 1, bi, outs.len() - 1, turn, delta)),
            Turn::Left => pairs.push((0, bi, 0, turn, delta)),
            Turn::Straight => {
                for k in 0..inc.len().min(outs.len()) {
                    if k == 0 && left_only_inner {
                        continue;
                    }
                    pairs.push((k, bi, k, turn, delta));
                }
            }
        }
    }
    for p in &pairs {
        served[p.0] = true;
    }
    // Lanes without a connector: the outer half turns right, the inner half left
    // (side by side, not crossing), else straight on, else to the nearest exit.
    let n_in = inc.len();
    for (k, s) in served.iter().enumerate() {
        if *s {
            continue;
        }
        let outer = 2 * k + 1 >= n_in;
        let find = |t: Turn| exits.iter().find(|e| e.2 == t).copied();
        let target = if outer {
            find(Turn::Right)
        } else {
            find(Turn::Left)
        }
        .or_else(|| find(Turn::Straight))
        .or_else(|| {
            exits
                .iter()
                .min_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
                .copied()
        });
        if let Some((bi, delta, turn)) = target {
            let n_out = lanes_at(&node.arms[bi], false).len();
            if n_out > 0 {
                let ko = if turn == Turn::Right {
                    (n_out - 1).saturating_sub(n_in - 1 - k)
                } else {
                    k.min(n_out - 1)
                };
                pairs.push((k, bi, ko, turn, delta));
            }
        }
    }
    pairs.sort_by_key(|p| (p.0, p.1, p.2));
    pairs.dedup_by_key(|p| (p.0, p.1, p.2));
    pairs
        .into_iter()
        .map(|(k, bi, ko, turn, delta)| Connection {
            from: inc[k],
            to: lanes_at(&node.arms[bi], false)[ko],
            turn,
            delta,
            out_angle: node.arms[bi].angle,
        })
        .collect()
}

/// Exit lanes nothing leads into: fed from the approach that goes straight into them, else
/// by a turn from the approach's curb lane (right turn, into the outer half of the exit) or
/// inner lane (left turn, into the inner half).
fn feed_unfed_exits(node: &Node, lanes_at: &LanesAt<'_>, new: &mut Vec<Connection>) {
    let mut fed: Vec<usize> = new.iter().map(|c| c.to).collect();
    fed.sort_unstable();
    for (bi, b) in node.arms.iter().enumerate() {
        let outs = lanes_at(b, false);
        for (ko, &lane) in outs.iter().enumerate() {
            if fed.binary_search(&lane).is_ok() {
                continue;
            }
            let outer = 2 * ko + 1 >= outs.len();
            let mut best: Option<(usize, usize, Turn, f64, u8)> = None;
            for (ai, a) in node.arms.iter().enumerate() {
                let inc = lanes_at(a, true);
                if ai == bi || inc.is_empty() {
                    continue;
                }
                let delta = signed(b.angle - (a.angle + PI));
                let turn = classify(delta);
                let (k, rank) = match turn {
                    Turn::Straight => (ko.min(inc.len() - 1), 0),
                    Turn::Right if outer => (inc.len() - 1, 1),
                    Turn::Left if !outer => (0, 1),
                    Turn::Right => (inc.len() - 1, 2),
                    Turn::Left => (0, 2),
                };
                if best.is_none_or(|x| rank < x.4) {
                    best = Some((inc[k], lane, turn, delta, rank));
                }
            }
            if let Some((from, to, turn, delta, _)) = best {
                new.push(Connection {
                    from,
                    to,
                    turn,
                    delta,
                    out_angle: b.angle,
                });
            }
        }
    }
}

/// Adds connector `c` at node `ni` to `out`: a Hermite curve from the end of lane `from` to
/// the start of lane `to`, linked in between them.
fn add_connector(out: &mut Lanes, ni: usize, c: Connection) {
    let Connection {
        from,
        to,
        turn,
        delta,
        out_angle,
    } = c;
    let p0 = out.lanes[from]
        .centerline
        .last()
        .copied()
        .unwrap_or([0.0, 0.0]);
    let p1 = out.lanes[to]
        .centerline
        .first()
        .copied()
        .unwrap_or([0.0, 0.0]);
    let heading_in = out_angle - delta;
    let chord = (p1[0] - p0[0]).hypot(p1[1] - p0[1]);
    let m = chord * (1.0 + 0.172 * (delta.abs() / FRAC_PI_2).min(1.5));
    let pts = hermite(p0, dir(heading_in), p1, dir(out_angle), m);
    let id = out.lanes.len();
    let width = out.lanes[from].width;
    out.lanes.push(MapLane {
        id,
        centerline: pts,
        width,
        successors: vec![to],
        kind: LaneKind::Connector(turn),
    });
    out.sources.push(LaneSource::Connector { node: ni });
    out.lanes[from].successors.push(id);
}

/// Makes every successor's first point equal its predecessor's last point exactly: the
/// lane ends joined by links form groups, and every member of a group gets the group's
/// first point.
fn snap(lanes: &mut [MapLane]) {
    // Union-find over 2 * n items: end of lane i is 2i + 1, start of lane j is 2j.
    let n = lanes.len();
    let mut parent: Vec<usize> = (0..2 * n).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    for i in 0..n {
        for &j in &lanes[i].successors {
            let (a, b) = (find(&mut parent, 2 * i + 1), find(&mut parent, 2 * j));
            if a != b {
                parent[b.max(a)] = a.min(b);
            }
        }
    }
    let mut canon: Vec<Option<Point>> = vec![None; 2 * n];
    for item in 0..2 * n {
        let root = find(&mut parent, item);
        let lane = &lanes[item / 2];
        let p = if item % 2 == 1 {
            lane.centerline.last().copied()
        } else {
            lane.centerline.first().copied()
        };
        if canon[root].is_none() {
            canon[root] = p;
        }
    }
    for item in 0..2 * n {
        let root = find(&mut parent, item);
        let Some(p) = canon[root] else { continue };
        let lane = &mut lanes[item / 2];
        let slot = if item % 2 == 1 {
            lane.centerline.last_mut()
        } else {
            lane.centerline.first_mut()
        };
        if let Some(s) = slot {
            *s = p;
        }
    }
}
