//! The road network: roads (reference lines with lanes) between intersections ("nodes")
//! and the map boundary, drawn from one of three templates (a corridor without
//! intersections, one intersection, two intersections joined by a road), in right-hand
//! traffic. Left-hand traffic is made by mirroring the finished world
//! ([`super::mirror`]).

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use geom::{Point, Rng};

use super::WorldConfig;
use super::road::{Pose, RefLine, Road, Separator, Side};

/// One road end at a node.
#[derive(Clone, Debug)]
pub(crate) struct Arm {
    /// Outward direction of the arm (radians from +x towards +y).
    pub angle: f64,
    /// The road of this arm.
    pub road: usize,
    /// Whether the road's `s = 0` end is at this node (else its `s = length` end).
    pub at_start: bool,
    /// Distance of the road end (the "mouth") from the node centre.
    pub mouth: f64,
    /// Crosswalk length along the road, if the arm has one.
    pub crosswalk: Option<f64>,
}

impl Arm {
    /// Unit outward direction.
    pub fn dir(&self) -> Point {
        let (s, c) = self.angle.sin_cos();
        [c, s]
    }

    /// The road's arc length at the mouth.
    pub fn mouth_s(&self, road: &Road) -> f64 {
        if self.at_start { 0.0 } else { road.length() }
    }

    /// Arc length of a point `d` metres from the mouth into the road.
    pub fn s_into(&self, road: &Road, d: f64) -> f64 {
        if self.at_start { d } else { road.length() - d }
    }

    /// Whether traffic entering the node uses the road's forward side.
    pub fn incoming_forward(&self) -> bool {
        !self.at_start
    }

    /// Distance from the mouth to the stop line.
    pub fn stop_distance(&self) -> f64 {
        match self.crosswalk {
            Some(len) => 1.0 + len + 1.0,
            None => 1.0,
        }
    }
}

/// An intersection.
#[derive(Clone, Debug)]
pub(crate) struct Node {
    pub center: Point,
    /// Arms in counter-clockwise order of their angles.
    pub arms: Vec<Arm>,
}

/// Roads and nodes.
#[derive(Clone, Debug)]
pub(crate) struct Network {
    pub roads: Vec<Road>,
    pub nodes: Vec<Node>,
    /// Sidewalk width of the whole map (0: rural, no sidewalks).
    pub sidewalk: f64,
    /// Whether the separator between directions is painted yellow.
    pub yellow_separator: bool,
}

/// The layout of lanes of an arm before its geometry exists.
#[derive(Clone, Copy, Debug)]
struct ArmPlan {
    angle: f64,
    /// Lanes leaving the node (the road's forward side when the road starts here).
    out: usize,
    /// Lanes entering the node.
    inc: usize,
    lane_width: f64,
}

fn wrap(a: f64) -> f64 {
    let r = a.rem_euclid(TAU);
    if r >= TAU { 0.0 } else { r }
}

fn lane_count(rng: &mut Rng, cfg: &WorldConfig) -> usize {
    let w = &cfg.lane_count_weights;
    let total: f64 = w.iter().sum();
    let mut u = rng.uniform() * total;
    for (i, &wi) in w.iter().enumerate() {
        if u < wi {
            return i + 1;
        }
        u -= wi;
    }
    1
}

fn lane_width(rng: &mut Rng, cfg: &WorldConfig) -> f64 {
    rng.range(cfg.lane_width[0], cfg.lane_width[1])
}

fn chance(rng: &mut Rng, p: f64) -> bool {
    rng.uniform() < p
}

/// Pieces `(length, curvature)` from `start` outwards until the map radius is passed:
/// a first straight of `first` metres, then straights and arcs (if `curvy`), the total
/// heading change kept within +-60 degrees, and a final straight to the boundary.
fn chain(
    rng: &mut Rng,
    cfg: &WorldConfig,
    start: Pose,
    first: f64,
    curvy: bool,
) -> Vec<(f64, f64)> {
    let radius = cfg.map_radius;
    let mut pieces = vec![(first, 0.0)];
    let mut pose = start.advance(first, 0.0);
    let mut turned: f64 = 0.0;
    for _ in 0..5 {
        if pose.p[0].hypot(pose.p[1]) >= radius {
            break;
        }
        if curvy && chance(rng, cfg.curve_probability) {
            let r = rng.range(cfg.curve_radius[0], cfg.curve_radius[1]);
            // At most 80 m of arc, so that wide arcs do not carry roads far off the map.
            let ang = rng
                .range(10f64.to_radians(), 45f64.to_radians())
                .min(80.0 / r);
            let sign = if chance(rng, 0.5) { 1.0 } else { -1.0 };
            if (turned + sign * ang).abs() > 60f64.to_radians() {
                // Would turn too far one way: skip this piece.
                continue;
            }
            let len = r * ang;
            pieces.push((len, sign / r));
            pose = pose.advance(len, sign / r);
            turned += sign * ang;
        } else {
            let len = rng.range(15.0, 60.0);
            pieces.push((len, 0.0));
            pose = pose.advance(len, 0.0);
        }
    }
    // Extend straight to the boundary circle.
    let d = pose.dir();
    let pd = pose.p[0] * d[0] + pose.p[1] * d[1];
    let pp = pose.p[0] * pose.p[0] + pose.p[1] * pose.p[1];
    let disc = pd * pd - pp + radius * radius;
    let t = if disc > 0.0 { -pd + disc.sqrt() } else { 0.0 };
    pieces.push((t.max(0.0) + 2.0, 0.0));
    pieces
}

/// With probability [`WorldConfig::taper_probability`], a taper over `[t_lo, t_lo + 25..45]`
/// on a side with `n` lanes at its low-`s` end (`at_low_end`, else at its high end): the
/// other end gets one lane more or less (within 1–4); otherwise a uniform side.
fn maybe_taper(rng: &mut Rng, cfg: &WorldConfig, n: usize, at_low_end: bool, t_lo: f64) -> Side {
    if !chance(rng, cfg.taper_probability) {
        return Side::uniform(n);
    }
    let len = rng.range(25.0, 45.0);
    let (t0, t1) = (t_lo, t_lo + len);
    // The count at the low-s end stays `n` when the mouth is there, else at the high end.
    let other = if n >= 4 {
        n - 1
    } else if n <= 1 {
        2
    } else if chance(rng, 0.6) {
        n + 1
    } else {
        n - 1
    };
    if at_low_end {
        Side {
            n0: n,
            n1: other,
            t0,
            t1,
        }
    } else {
        Side {
            n0: other,
            n1: n,
            t0,
            t1,
        }
    }
}

fn separator(rng: &mut Rng) -> Separator {
    if chance(rng, 0.55) {
        Separator::Double
    } else {
        Separator::Solid
    }
}

/// Arm angles of a node, counter-clockwise from `base`, at least 60 degrees apart.
fn arm_angles(rng: &mut Rng, cfg: &WorldConfig, base: f64, four_way: bool) -> Vec<f64> {
    let j = cfg.arm_angle_jitter_deg.to_radians();
    let offsets: Vec<f64> = if four_way {
        vec![0.0, FRAC_PI_2, PI, 1.5 * PI]
    } else if chance(rng, 0.7) {
        vec![0.0, FRAC_PI_2, PI]
    } else {
        vec![0.0, 2.0 * PI / 3.0, 4.0 * PI / 3.0]
    };
    let mut out: Vec<f64> = offsets
        .iter()
        .enumerate()
        .map(|(i, o)| {
            let jitter = if i == 0 { 0.0 } else { rng.range(-j, j) };
            base + o + jitter
        })
        .collect();
    // Keep the first arm's angle exact (it may be a connecting road).
    for a in &mut out {
        *a = wrap(*a - base) + base;
    }
    out
}

/// Distance of each arm's mouth from the node centre: far enough that the asphalt edges of
/// neighbouring arms meet inside the node, plus a curb radius.
fn mouths(plans: &[ArmPlan], shoulder: f64, curb: f64) -> Vec<f64> {
    let n = plans.len();
    let hw_left = |p: &ArmPlan| p.inc as f64 * p.lane_width + shoulder; // CCW side: incoming
    let hw_right = |p: &ArmPlan| p.out as f64 * p.lane_width + shoulder;
    (0..n)
        .map(|i| {
            let me = &plans[i];
            let mut t: f64 = 2.0;
            for (j, facing_me, mine) in [
                ((i + 1) % n, true, hw_left(me)),
                ((i + n - 1) % n, false, hw_right(me)),
            ] {
                let other = &plans[j];
                let delta = if facing_me {
                    wrap(other.angle - me.angle)
                } else {
                    wrap(me.angle - other.angle)
                };
                if delta > 150f64.to_radians() || delta < 1e-3 {
                    continue;
                }
                // The neighbour's edge that faces this arm.
                let theirs = if facing_me {
                    hw_right(other)
                } else {
                    hw_left(other)
                };
                t = t.max((theirs + mine * delta.cos()) / delta.sin());
            }
            t + curb
        })
        .collect()
}

/// Which side of the arm's road is incoming: in right-hand traffic the lanes entering the
/// node are on the arm's counter-clockwise side. For an arm road that starts at the node,
/// that is the road's left (backward) side.
fn side_counts(plan: &ArmPlan, at_start: bool) -> (usize, usize) {
    // (fwd, bwd) lane counts at the mouth.
    if at_start {
        (plan.out, plan.inc)
    } else {
        (plan.inc, plan.out)
    }
}

struct Builder<'a> {
    rng: &'a mut Rng,
    cfg: &'a WorldConfig,
    roads: Vec<Road>,
    nodes: Vec<Node>,
    sidewalk: f64,
}

impl Builder<'_> {
    fn road(&mut self, line: RefLine, lane_width: f64, fwd: Side, bwd: Side) -> usize {
        let separator = separator(self.rng);
        self.roads.push(Road {
            line,
            lane_width,
            fwd,
            bwd,
            shoulder: self.cfg.shoulder,
            sidewalk: self.sidewalk,
            separator,
            breaks: Vec::new(),
            start_node: None,
            end_node: None,
        });
        self.roads.len() - 1
    }

    fn crosswalk(&mut self) -> Option<f64> {
        (self.sidewalk > 0.0 && chance(self.rng, self.cfg.crosswalk_probability))
            .then(|| self.rng.range(3.0, 4.0))
    }

    /// Plans for the arms of a node: lane counts, opposite arms of a 4-way sharing a through
    /// road's counts and width.
    fn plans(&mut self, angles: &[f64]) -> Vec<ArmPlan> {
        let mut plans: Vec<ArmPlan> = angles
            .iter()
            .map(|&angle| ArmPlan {
                angle,
                out: lane_count(self.rng, self.cfg),
                inc: lane_count(self.rng, self.cfg),
                lane_width: lane_width(self.rng, self.cfg),
            })
            .collect();
        let n = plans.len();
        for i in 0..n {
            for j in i + 1..n {
                let d = wrap(plans[j].angle - plans[i].angle);
                if (d - PI).abs() < 0.35 && chance(self.rng, 0.75) {
                    plans[j].out = plans[i].inc;
                    plans[j].inc = plans[i].out;
                    plans[j].lane_width = plans[i].lane_width;
                }
            }
        }
        plans
    }

    /// A node with arms to the map boundary for every plan except `skip` (the arms listed
    /// in `linked` are filled in by the caller).
    fn node(&mut self, center: Point, plans: &[ArmPlan], linked: &[usize]) -> usize {
        let curb = self
            .rng
            .range(self.cfg.curb_radius[0], self.cfg.curb_radius[1]);
        let mouth = mouths(plans, self.cfg.shoulder, curb);
        let id = self.nodes.len();
        let mut arms = Vec::with_capacity(plans.len());
        for (i, plan) in plans.iter().enumerate() {
            let crosswalk = self.crosswalk();
            if linked.contains(&i) {
                arms.push(Arm {
                    angle: plan.angle,
                    road: usize::MAX,
                    at_start: true,
                    mouth: mouth[i],
                    crosswalk,
                });
                continue;
            }
            let (s, c) = plan.angle.sin_cos();
            let start = Pose {
                p: [center[0] + mouth[i] * c, center[1] + mouth[i] * s],
                theta: plan.angle,
            };
            let first = self.rng.range(25.0, 45.0);
            let curvy = self.cfg.curve_probability > 0.0;
            let pieces = chain(self.rng, self.cfg, start, first, curvy);
            let line = RefLine::new(start, &pieces);
            let (nf, nb) = side_counts(plan, true);
            let t_lo = self.rng.range(12.0, 22.0) + 3.0 + crosswalk.unwrap_or(0.0);
            let fwd = maybe_taper(self.rng, self.cfg, nf, true, t_lo);
            let bwd = maybe_taper(self.rng, self.cfg, nb, true, t_lo);
            let (fwd, bwd) = align_tapers(fwd, bwd);
            let r = self.road(line, plan.lane_width, fwd, bwd);
            self.roads[r].start_node = Some(id);
            arms.push(Arm {
                angle: plan.angle,
                road: r,
                at_start: true,
                mouth: mouth[i],
                crosswalk,
            });
        }
        self.nodes.push(Node { center, arms });
        id
    }
}

/// Sorts a node's arms counter-clockwise by angle.
fn sort_arms(node: &mut Node) {
    node.arms
        .sort_by(|a, b| wrap(a.angle).total_cmp(&wrap(b.angle)));
}

fn corridor(b: &mut Builder<'_>) {
    let cfg = b.cfg;
    let theta = b.rng.range(0.0, TAU);
    let center = Pose {
        p: [b.rng.range(-8.0, 8.0), b.rng.range(-8.0, 8.0)],
        theta,
    };
    let curvy = cfg.curve_probability > 0.0;
    let first_f = b.rng.range(5.0, 40.0);
    let fwd_pieces = chain(b.rng, cfg, center, first_f, curvy);
    let back_start = Pose {
        p: center.p,
        theta: theta + PI,
    };
    let first_b = b.rng.range(5.0, 40.0);
    let back_pieces = chain(b.rng, cfg, back_start, first_b, curvy);
    let back = RefLine::new(back_start, &back_pieces);
    let rev = back.reversed();
    let mut pieces: Vec<(f64, f64)> = back_pieces.iter().rev().map(|&(l, k)| (l, -k)).collect();
    pieces.extend(fwd_pieces);
    let line = RefLine::new(rev.start(), &pieces);
    let s_center = back.length();
    let (nf, nb) = (lane_count(b.rng, cfg), lane_count(b.rng, cfg));
    let w = lane_width(b.rng, cfg);
    let t_lo = s_center + b.rng.range(-35.0, 25.0);
    let fwd = maybe_taper(b.rng, cfg, nf, true, t_lo);
    let t_lo = s_center + b.rng.range(-35.0, 25.0);
    let bwd = maybe_taper(b.rng, cfg, nb, true, t_lo);
    let (fwd, bwd) = align_tapers(fwd, bwd);
    b.road(line, w, fwd, bwd);
}

fn one_node(b: &mut Builder<'_>) {
    let center = [b.rng.range(-15.0, 15.0), b.rng.range(-15.0, 15.0)];
    let four = chance(b.rng, b.cfg.four_way_probability);
    let base = b.rng.range(0.0, TAU);
    let angles = arm_angles(b.rng, b.cfg, base, four);
    let plans = b.plans(&angles);
    let id = b.node(center, &plans, &[]);
    sort_arms(&mut b.nodes[id]);
}

fn two_nodes(b: &mut Builder<'_>) {
    let cfg = b.cfg;
    let phi = b.rng.range(0.0, TAU);
    let dist = b.rng.range(cfg.node_distance[0], cfg.node_distance[1]);
    let c = [b.rng.range(-10.0, 10.0), b.rng.range(-10.0, 10.0)];
    let (s, co) = phi.sin_cos();
    let ca = [c[0] - dist / 2.0 * co, c[1] - dist / 2.0 * s];
    let cb = [c[0] + dist / 2.0 * co, c[1] + dist / 2.0 * s];
    let four_a = chance(b.rng, cfg.four_way_probability);
    let four_b = chance(b.rng, cfg.four_way_probability);
    let angles_a = arm_angles(b.rng, cfg, phi, four_a);
    let angles_b = arm_angles(b.rng, cfg, phi + PI, four_b);
    let mut plans_a = b.plans(&angles_a);
    let mut plans_b = b.plans(&angles_b);
    // The link: leaving A along phi is entering B.
    let w = lane_width(b.rng, cfg);
    plans_a[0].lane_width = w;
    plans_b[0].lane_width = w;
    plans_b[0].inc = plans_a[0].out;
    plans_b[0].out = plans_a[0].inc;
    let a = b.node(ca, &plans_a, &[0]);
    let bn = b.node(cb, &plans_b, &[0]);
    let ma = b.nodes[a].arms[0].mouth;
    let mb = b.nodes[bn].arms[0].mouth;
    let start = Pose {
        p: [ca[0] + ma * co, ca[1] + ma * s],
        theta: phi,
    };
    let len = dist - ma - mb;
    let line = RefLine::new(start, &[(len, 0.0)]);
    let (nf, nb) = side_counts(&plans_a[0], true);
    let cw_a = b.nodes[a].arms[0].crosswalk.unwrap_or(0.0);
    let cw_b = b.nodes[bn].arms[0].crosswalk.unwrap_or(0.0);
    let room = len - cw_a - cw_b - 2.0 * (45.0 + 20.0);
    let (fwd, bwd) = if room > 0.0 {
        let t_lo = 15.0 + cw_a + b.rng.range(0.0, room);
        let fwd = maybe_taper(b.rng, cfg, nf, true, t_lo);
        let t_lo = 15.0 + cw_a + b.rng.range(0.0, room);
        // Keep the counts at both mouths as planned: a taper changes the far end's count,
        // so only the near end (s = 0) is fixed; the far end's count follows.
        let bwd = maybe_taper(b.rng, cfg, nb, true, t_lo);
        align_tapers(fwd, bwd)
    } else {
        (Side::uniform(nf), Side::uniform(nb))
    };
    let r = b.road(line, w, fwd, bwd);
    b.roads[r].start_node = Some(a);
    b.roads[r].end_node = Some(bn);
    b.nodes[a].arms[0].road = r;
    b.nodes[a].arms[0].at_start = true;
    b.nodes[bn].arms[0].road = r;
    b.nodes[bn].arms[0].at_start = false;
    // Node B's mouth geometry was planned with the untapered counts; if the road's far-end
    // counts changed, the mouth distance still leaves room (it was computed with the curb
    // radius on top), so the node keeps its planned layout.
    sort_arms(&mut b.nodes[a]);
    sort_arms(&mut b.nodes[bn]);
}

/// Distance from `p` to the segment `a`-`b`.
pub(crate) fn seg_distance(p: Point, a: Point, b: Point) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let l2 = dx * dx + dy * dy;
    let t = if l2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let q = [a[0] + t * dx, a[1] + t * dy];
    (p[0] - q[0]).hypot(p[1] - q[1])
}

/// Whether the roads keep clear of each other and of the nodes they do not belong to.
fn valid(net: &Network) -> bool {
    let samples: Vec<Vec<Point>> = net
        .roads
        .iter()
        .map(|r| {
            r.line
                .stations(0.0, r.length(), 3.0, 0.0)
                .into_iter()
                .map(|s| r.line.pose(s).p)
                .collect()
        })
        .collect();
    let clear = |r: &Road| r.max_half_width() + r.sidewalk + 1.0;
    let node_reach: Vec<f64> = net
        .nodes
        .iter()
        .map(|n| {
            n.arms
                .iter()
                .map(|a| a.mouth + clear(&net.roads[a.road]))
                .fold(0.0, f64::max)
        })
        .collect();
    // Roads against nodes they do not touch.
    for (ni, node) in net.nodes.iter().enumerate() {
        for (ri, road) in net.roads.iter().enumerate() {
            if road.start_node == Some(ni) || road.end_node == Some(ni) {
                continue;
            }
            let limit = node_reach[ni] + clear(road) + 2.0;
            if samples[ri]
                .iter()
                .any(|p| (p[0] - node.center[0]).hypot(p[1] - node.center[1]) < limit)
            {
                return false;
            }
        }
    }
    // Roads against each other, away from the nodes they share.
    for i in 0..net.roads.len() {
        for j in i + 1..net.roads.len() {
            let (ri, rj) = (&net.roads[i], &net.roads[j]);
            let shared: Vec<usize> = [ri.start_node, ri.end_node]
                .into_iter()
                .flatten()
                .filter(|n| rj.start_node == Some(*n) || rj.end_node == Some(*n))
                .collect();
            let near_shared = |p: &Point| {
                shared.iter().any(|&n| {
                    let c = net.nodes[n].center;
                    (p[0] - c[0]).hypot(p[1] - c[1]) < node_reach[n] + 25.0
                })
            };
            let limit = clear(ri) + clear(rj);
            for p in samples[i].iter().filter(|p| !near_shared(p)) {
                for w in samples[j].windows(2) {
                    if near_shared(&w[0]) && near_shared(&w[1]) {
                        continue;
                    }
                    if seg_distance(*p, w[0], w[1]) < limit {
                        return false;
                    }
                }
            }
        }
    }
    true
}

/// Shortest map lane cut from a road (metres): shorter lanes would have too few visible
/// cells to be kept and would break the graph.
const MIN_SECTION: f64 = 8.0;

/// Makes the tapers of a road's two sides either coincide or lie at least
/// [`MIN_SECTION`] apart, so that no map lane between their ends is too short.
fn align_tapers(fwd: Side, mut bwd: Side) -> (Side, Side) {
    if fwd.has_taper() && bwd.has_taper() {
        let ends = [fwd.t0, fwd.t1];
        let close = [bwd.t0, bwd.t1]
            .iter()
            .any(|b| ends.iter().any(|e| (b - e).abs() < MIN_SECTION + 2.0));
        let overlap = bwd.t0 < fwd.t1 + MIN_SECTION && fwd.t0 < bwd.t1 + MIN_SECTION;
        if close || overlap {
            bwd.t0 = fwd.t0;
            bwd.t1 = fwd.t1;
        }
    }
    (fwd, bwd)
}

/// Cuts every road into map-lane sections: at the taper ends (never inside a taper), and
/// every 15–45 m, no section shorter than [`MIN_SECTION`].
fn place_breaks(rng: &mut Rng, road: &mut Road) {
    let len = road.length();
    let tapers: Vec<(f64, f64)> = road.tapers().collect();
    let mut fixed = vec![0.0, len];
    for &(t0, t1) in &tapers {
        fixed.push(t0);
        fixed.push(t1);
    }
    let mut breaks = fixed.clone();
    let mut s = rng.range(10.0, 40.0);
    while s < len - MIN_SECTION {
        let outside = tapers.iter().all(|&(t0, t1)| s < t0 || s > t1);
        let far = breaks.iter().all(|b| (b - s).abs() >= MIN_SECTION);
        if outside && far {
            breaks.push(s);
        }
        s += rng.range(15.0, 45.0);
    }
    breaks.sort_by(f64::total_cmp);
    breaks.dedup_by(|a, b| (*a - *b).abs() < 1e-6);
    // Keep the exact ends.
    if let Some(first) = breaks.first_mut() {
        *first = 0.0;
    }
    if let Some(last) = breaks.last_mut() {
        *last = len;
    }
    road.breaks = breaks;
}

/// Which template a network was drawn from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Template {
    Corridor,
    OneNode,
    TwoNodes,
}

/// Draws a valid road network (retrying a few times, then falling back to a straight
/// corridor, which is always valid).
pub(crate) fn network(rng: &mut Rng, cfg: &WorldConfig) -> Network {
    let sidewalk = if chance(rng, cfg.sidewalk_probability) {
        rng.range(cfg.sidewalk_width[0], cfg.sidewalk_width[1])
    } else {
        0.0
    };
    let yellow_separator = chance(rng, cfg.yellow_separator_probability);
    let w = &cfg.template_weights;
    let total = w.corridor + w.one_intersection + w.two_intersections;
    for attempt in 0..8 {
        let u = rng.uniform() * total;
        let template = if u < w.corridor {
            Template::Corridor
        } else if u < w.corridor + w.one_intersection {
            Template::OneNode
        } else {
            Template::TwoNodes
        };
        let mut local = cfg.clone();
        if attempt >= 4 {
            local.curve_probability = 0.0;
        }
        let mut b = Builder {
            rng,
            cfg: &local,
            roads: Vec::new(),
            nodes: Vec::new(),
            sidewalk,
        };
        match template {
            Template::Corridor => corridor(&mut b),
            Template::OneNode => one_node(&mut b),
            Template::TwoNodes => two_nodes(&mut b),
        }
        let Builder { roads, nodes, .. } = b;
        let mut net = Network {
            roads,
            nodes,
            sidewalk,
            yellow_separator,
        };
        if valid(&net) {
            for road in &mut net.roads {
                drop_stray_tapers(road);
                place_breaks(rng, road);
            }
            return net;
        }
    }
    let mut local = cfg.clone();
    local.curve_probability = 0.0;
    let mut b = Builder {
        rng,
        cfg: &local,
        roads: Vec::new(),
        nodes: Vec::new(),
        sidewalk,
    };
    corridor(&mut b);
    let Builder { roads, nodes, .. } = b;
    let mut net = Network {
        roads,
        nodes,
        sidewalk,
        yellow_separator,
    };
    for road in &mut net.roads {
        drop_stray_tapers(road);
        place_breaks(rng, road);
    }
    net
}

/// Removes a taper that does not fit inside its road with [`MIN_SECTION`] to spare at both
/// ends (the side keeps its lane count at `s = 0`).
fn drop_stray_tapers(road: &mut Road) {
    let len = road.length();
    for side in [&mut road.fwd, &mut road.bwd] {
        if side.has_taper() && (side.t0 < MIN_SECTION || side.t1 > len - MIN_SECTION) {
            *side = Side::uniform(side.n0);
        }
    }
}
