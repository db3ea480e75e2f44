//! What is painted and built on the network: markings, ground surfaces, buildings, and
//! the occupancy grid that keeps buildings off the roads and sidewalks.

use geom::{Point, Rng, rasterise_convex};

use super::WorldConfig;
use super::network::{Arm, Network, Node};
use super::road::{Road, Separator};
use crate::world::{Building, Marking, MarkingStyle, Surface, SurfaceKind};

/// A coarse occupancy raster of the ground (1 m cells) around the map centre.
pub(crate) struct Occupancy {
    origin: Point,
    res: f64,
    rows: usize,
    cols: usize,
    cells: Vec<u8>,
}

impl Occupancy {
    pub fn new(half_extent: f64) -> Self {
        let res = 1.0;
        let n = (2.0 * half_extent / res).ceil() as usize;
        Occupancy {
            origin: [-half_extent, -half_extent],
            res,
            rows: n,
            cols: n,
            cells: vec![0; n * n],
        }
    }

    fn pixels(&self, poly: &[Point]) -> Vec<Point> {
        poly.iter()
            .map(|p| {
                [
                    (p[0] - self.origin[0]) / self.res,
                    (p[1] - self.origin[1]) / self.res,
                ]
            })
            .collect()
    }

    /// Marks the cells of a convex polygon.
    pub fn fill(&mut self, poly: &[Point]) {
        let spans = rasterise_convex(&self.pixels(poly), self.rows, self.cols);
        for (r, c0, c1) in spans.iter() {
            let base = r as usize * self.cols;
            self.cells[base + c0 as usize..=base + c1 as usize].fill(1);
        }
    }

    /// Whether any cell of a convex polygon is marked, or the polygon leaves the grid.
    pub fn hits(&self, poly: &[Point]) -> bool {
        let px = self.pixels(poly);
        let outside = px.iter().any(|p| {
            p[0] < 0.0 || p[1] < 0.0 || p[0] >= self.cols as f64 || p[1] >= self.rows as f64
        });
        if outside {
            return true;
        }
        let spans = rasterise_convex(&px, self.rows, self.cols);
        spans.iter().any(|(r, c0, c1)| {
            let base = r as usize * self.cols;
            self.cells[base + c0 as usize..=base + c1 as usize]
                .iter()
                .any(|&v| v != 0)
        })
    }
}

/// The arm of `node` that holds `road`'s end at `at_start`.
fn arm_of(net: &Network, node: Option<usize>, road: usize, at_start: bool) -> Option<&Arm> {
    net.nodes
        .get(node?)?
        .arms
        .iter()
        .find(|a| a.road == road && a.at_start == at_start)
}

/// A polyline at the signed offset `off(s)` over `[a, b]`.
fn offset_polyline(road: &Road, a: f64, b: f64, step: f64, off: impl Fn(f64) -> f64) -> Vec<Point> {
    let reach = road.max_half_width() + road.sidewalk + 1.0;
    road.outline_stations(a, b, step, reach)
        .into_iter()
        .map(|s| road.line.at(s, off(s)))
        .collect()
}

/// Markings of every road: separator, lane lines, edge lines, stop lines, crosswalks.
pub(crate) fn markings(net: &Network) -> Vec<Marking> {
    let mut out = Vec::new();
    for (ri, road) in net.roads.iter().enumerate() {
        let len = road.length();
        let a0 = arm_of(net, road.start_node, ri, true);
        let a1 = arm_of(net, road.end_node, ri, false);
        let cut0 = a0.map_or(0.0, Arm::stop_distance);
        let cut1 = a1.map_or(0.0, Arm::stop_distance);
        let (lo, hi) = (cut0, len - cut1);
        if hi - lo < 1.0 {
            continue;
        }
        let w = road.lane_width;
        out.push(Marking {
            polyline: offset_polyline(road, lo, hi, 2.0, |_| 0.0),
            style: match road.separator {
                Separator::Solid => MarkingStyle::Solid,
                Separator::Double => MarkingStyle::DoubleSolid,
            },
            width: 0.12,
            yellow: net.yellow_separator,
        });
        for forward in [true, false] {
            let side = *road.side(forward);
            let sign = if forward { -1.0 } else { 1.0 };
            let low = side.n0.min(side.n1);
            for k in 1..side.max() {
                // The line between lane k-1 and lane k, where lane k is at its own place.
                let (a, b) = if k < low {
                    (lo, hi)
                } else if side.n1 > side.n0 {
                    (lo.max(side.t1), hi)
                } else {
                    (lo, hi.min(side.t0))
                };
                if b - a < 1.0 {
                    continue;
                }
                out.push(Marking {
                    polyline: offset_polyline(road, a, b, 2.0, |_| sign * k as f64 * w),
                    style: MarkingStyle::Dashed,
                    width: 0.12,
                    yellow: false,
                });
            }
            out.push(Marking {
                polyline: offset_polyline(road, 0.0, len, 2.0, |s| {
                    sign * (side.count_at(s) * w + 0.15)
                }),
                style: MarkingStyle::Solid,
                width: 0.15,
                yellow: false,
            });
        }
        for arm in [a0, a1].into_iter().flatten() {
            let forward_in = arm.incoming_forward();
            let n_in = road.side(forward_in).count_at(arm.mouth_s(road)).round();
            if n_in >= 1.0 {
                let s = arm.s_into(road, arm.stop_distance() - 0.2);
                let sign = if forward_in { -1.0 } else { 1.0 };
                out.push(Marking {
                    polyline: vec![
                        road.line.at(s, sign * 0.1),
                        road.line.at(s, sign * n_in * w),
                    ],
                    style: MarkingStyle::StopLine,
                    width: 0.4,
                    yellow: false,
                });
            }
            if let Some(cw) = arm.crosswalk {
                let s = arm.s_into(road, 1.0 + cw / 2.0);
                out.push(Marking {
                    polyline: vec![
                        road.line.at(s, -road.half_width(true, s)),
                        road.line.at(s, road.half_width(false, s)),
                    ],
                    style: MarkingStyle::Crosswalk,
                    width: cw,
                    yellow: false,
                });
            }
        }
    }
    out
}

/// The outline of a road widened by `extra` beyond the asphalt on both sides: left edge
/// forwards, right edge backwards.
fn road_outline(road: &Road, extra: f64, step: f64) -> (Vec<Point>, Vec<Point>) {
    let len = road.length();
    let left = offset_polyline(road, 0.0, len, step, |s| road.half_width(false, s) + extra);
    let right = offset_polyline(road, 0.0, len, step, |s| {
        -(road.half_width(true, s) + extra)
    });
    (left, right)
}

fn polygon_of(left: &[Point], right: &[Point]) -> Vec<Point> {
    let mut poly = left.to_vec();
    poly.extend(right.iter().rev());
    poly
}

/// The outline of a node's area, its arm mouths widened by `extra`, with curb fillets
/// (cubic Hermite curves along the arm edges) between neighbouring arms.
pub(crate) fn node_outline(net: &Network, node: &Node, extra: f64) -> Vec<Point> {
    let corners: Vec<(Point, Point)> = node
        .arms
        .iter()
        .map(|arm| {
            let road = &net.roads[arm.road];
            let s = arm.mouth_s(road);
            let pose = road.line.pose(s);
            let left = pose.offset(road.half_width(false, s) + extra);
            let right = pose.offset(-(road.half_width(true, s) + extra));
            // (clockwise-side point, counter-clockwise-side point) seen from the centre.
            if arm.at_start {
                (right, left)
            } else {
                (left, right)
            }
        })
        .collect();
    let n = node.arms.len();
    let mut poly = Vec::new();
    for i in 0..n {
        let j = (i + 1) % n;
        let (cw, ccw) = corners[i];
        poly.push(cw);
        poly.push(ccw);
        let pa = ccw;
        let pb = corners[j].0;
        let ua = node.arms[i].dir();
        let ub = node.arms[j].dir();
        let chord = (pb[0] - pa[0]).hypot(pb[1] - pa[1]);
        let m = chord * 1.1;
        let steps = 10;
        for k in 1..steps {
            let t = k as f64 / steps as f64;
            let (t2, t3) = (t * t, t * t * t);
            let h00 = 2.0 * t3 - 3.0 * t2 + 1.0;
            let h10 = t3 - 2.0 * t2 + t;
            let h01 = -2.0 * t3 + 3.0 * t2;
            let h11 = t3 - t2;
            poly.push([
                h00 * pa[0] - h10 * m * ua[0] + h01 * pb[0] + h11 * m * ub[0],
                h00 * pa[1] - h10 * m * ua[1] + h01 * pb[1] + h11 * m * ub[1],
            ]);
        }
    }
    poly
}

/// Ground surfaces: sidewalks first, asphalt over them. Also marks the occupancy grid.
pub(crate) fn surfaces(net: &Network, occ: &mut Occupancy) -> Vec<Surface> {
    let mut sidewalks = Vec::new();
    let mut asphalt = Vec::new();
    for road in &net.roads {
        let (l, r) = road_outline(road, road.sidewalk, 2.0);
        for k in 0..l.len().saturating_sub(1) {
            occ.fill(&[l[k], l[k + 1], r[k + 1], r[k]]);
        }
        if road.sidewalk > 0.0 {
            sidewalks.push(Surface {
                polygon: polygon_of(&l, &r),
                kind: SurfaceKind::Sidewalk,
            });
        }
        let (l, r) = road_outline(road, 0.0, 2.0);
        asphalt.push(Surface {
            polygon: polygon_of(&l, &r),
            kind: SurfaceKind::Asphalt,
        });
    }
    for node in &net.nodes {
        let outer = node_outline(net, node, net.sidewalk);
        for k in 0..outer.len() {
            let next = outer[(k + 1) % outer.len()];
            occ.fill(&[node.center, outer[k], next]);
        }
        if net.sidewalk > 0.0 {
            sidewalks.push(Surface {
                polygon: outer,
                kind: SurfaceKind::Sidewalk,
            });
        }
        asphalt.push(Surface {
            polygon: node_outline(net, node, 0.0),
            kind: SurfaceKind::Asphalt,
        });
    }
    sidewalks.extend(asphalt);
    sidewalks
}

const WALLS: [[u8; 3]; 8] = [
    [196, 180, 160],
    [170, 120, 100],
    [150, 150, 155],
    [210, 205, 190],
    [120, 110, 105],
    [180, 170, 140],
    [140, 160, 175],
    [200, 190, 175],
];

/// Buildings along the roads, beyond the sidewalks, clear of every road, sidewalk and
/// other building.
pub(crate) fn buildings(
    rng: &mut Rng,
    cfg: &WorldConfig,
    net: &Network,
    occ: &mut Occupancy,
) -> Vec<Building> {
    let mut out = Vec::new();
    let density = rng.range(cfg.building_density[0], cfg.building_density[1]);
    if density <= 0.0 {
        return out;
    }
    for road in &net.roads {
        let len = road.length();
        for left in [true, false] {
            let sign = if left { 1.0 } else { -1.0 };
            let hw = road.side(!left).max() as f64 * road.lane_width + road.shoulder;
            let mut s = rng.range(0.0, 10.0);
            while s < len {
                let frontage = rng.range(8.0, 25.0);
                let depth = rng.range(8.0, 20.0);
                let setback = rng.range(1.0, 6.0);
                let gap = rng.range(1.0, 10.0) / density;
                let skip = rng.uniform() > density;
                let mid = s + frontage / 2.0;
                s += frontage + gap;
                if skip || mid > len {
                    continue;
                }
                let pose = road.line.pose(mid);
                let near = hw + road.sidewalk + setback;
                let d = pose.dir();
                let c = pose.offset(sign * (near + depth / 2.0));
                if c[0].hypot(c[1]) > cfg.map_radius + 10.0 {
                    continue;
                }
                let (hl, hd) = (frontage / 2.0, depth / 2.0);
                let n = pose.left();
                let at = |a: f64, b: f64| [c[0] + a * d[0] + b * n[0], c[1] + a * d[1] + b * n[1]];
                let footprint = vec![at(hl, hd), at(-hl, hd), at(-hl, -hd), at(hl, -hd)];
                let margin = vec![
                    at(hl + 1.0, hd + 1.0),
                    at(-hl - 1.0, hd + 1.0),
                    at(-hl - 1.0, -hd - 1.0),
                    at(hl + 1.0, -hd - 1.0),
                ];
                if occ.hits(&margin) {
                    continue;
                }
                occ.fill(&footprint);
                let base = WALLS[rng.int(0, WALLS.len() - 1)];
                let shade = rng.range(0.85, 1.1);
                let color = base.map(|v| (f64::from(v) * shade).clamp(0.0, 255.0) as u8);
                // Heights: mostly low, some tall.
                let height = 4.0 + 26.0 * rng.uniform().powi(2);
                out.push(Building {
                    footprint,
                    height,
                    color,
                });
            }
        }
    }
    out
}
