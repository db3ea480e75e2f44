//! Traffic objects: vehicles on lanes along the lane direction, pedestrians and bicycles on
//! sidewalks and crosswalks; none overlapping another or the ego car.

use std::f64::consts::{FRAC_PI_2, PI};

use geom::{Point, Rng};

use super::WorldConfig;
use super::ego::{EgoPose, along, length};
use super::lanes::{LaneSource, Lanes};
use super::network::Network;
use crate::world::WorldObject;

/// Length, width and height of the ego car, and how far its centre is behind the camera.
const EGO_SIZE: [f64; 3] = [4.7, 2.0, 1.5];
const EGO_CAMERA_AHEAD: f64 = 1.3;
/// Clearance kept between objects (metres).
const CLEARANCE: f64 = 0.4;

fn clamp_normal(rng: &mut Rng, mean: f64, sd: f64, lo: f64, hi: f64) -> f64 {
    (mean + sd * rng.normal()).clamp(lo, hi)
}

/// A realistic size `[length, width, height]` for a class.
fn size(rng: &mut Rng, class: &str) -> [f64; 3] {
    match class {
        "car" => [
            clamp_normal(rng, 4.5, 0.35, 3.6, 5.3),
            clamp_normal(rng, 1.85, 0.08, 1.65, 2.05),
            clamp_normal(rng, 1.5, 0.12, 1.35, 1.95),
        ],
        "truck" => [
            rng.range(6.0, 9.5),
            rng.range(2.3, 2.6),
            rng.range(2.7, 3.6),
        ],
        "bus" => [
            rng.range(10.0, 12.5),
            rng.range(2.5, 2.95),
            rng.range(3.0, 3.4),
        ],
        "motorcycle" => [
            rng.range(1.9, 2.3),
            rng.range(0.7, 0.95),
            rng.range(1.25, 1.5),
        ],
        "bicycle" => [
            rng.range(1.65, 1.9),
            rng.range(0.5, 0.7),
            rng.range(1.5, 1.75),
        ],
        _ => {
            let l = rng.range(0.5, 0.75);
            [
                l,
                rng.range(0.45, l),
                clamp_normal(rng, 1.73, 0.1, 1.45, 1.95),
            ]
        }
    }
}

const CAR_COLOURS: [[u8; 3]; 10] = [
    [240, 240, 240],
    [20, 20, 22],
    [150, 150, 155],
    [90, 92, 98],
    [170, 30, 30],
    [30, 60, 140],
    [40, 100, 60],
    [200, 180, 150],
    [220, 200, 40],
    [110, 60, 40],
];

fn colour(rng: &mut Rng, class: &str) -> [u8; 3] {
    match class {
        "bus" => [
            [220, 180, 30],
            [200, 40, 40],
            [40, 90, 170],
            [235, 235, 235],
        ][rng.int(0, 3)],
        "truck" => [
            [235, 235, 235],
            [60, 80, 120],
            [180, 60, 40],
            [120, 120, 120],
        ][rng.int(0, 3)],
        "pedestrian" => [
            rng.int(20, 220) as u8,
            rng.int(20, 200) as u8,
            rng.int(20, 200) as u8,
        ],
        _ => CAR_COLOURS[rng.int(0, CAR_COLOURS.len() - 1)],
    }
}

fn vehicle_class(rng: &mut Rng) -> &'static str {
    let u = rng.uniform();
    if u < 0.74 {
        "car"
    } else if u < 0.84 {
        "truck"
    } else if u < 0.90 {
        "bus"
    } else if u < 0.96 {
        "motorcycle"
    } else {
        "bicycle"
    }
}

/// Whether two convex quads come closer than `gap` (separating-axis test).
pub(crate) fn overlaps(a: &[Point; 4], b: &[Point; 4], gap: f64) -> bool {
    for poly in [a, b] {
        for i in 0..4 {
            let (p, q) = (poly[i], poly[(i + 1) % 4]);
            let (ex, ey) = (q[0] - p[0], q[1] - p[1]);
            let len = ex.hypot(ey);
            if len == 0.0 {
                continue;
            }
            let axis = [-ey / len, ex / len];
            let proj = |x: &Point| x[0] * axis[0] + x[1] * axis[1];
            let (mut a0, mut a1) = (f64::INFINITY, f64::NEG_INFINITY);
            let (mut b0, mut b1) = (f64::INFINITY, f64::NEG_INFINITY);
            for x in a {
                a0 = a0.min(proj(x));
                a1 = a1.max(proj(x));
            }
            for x in b {
                b0 = b0.min(proj(x));
                b1 = b1.max(proj(x));
            }
            if a1 + gap <= b0 || b1 + gap <= a0 {
                return false;
            }
        }
    }
    true
}

struct Placer {
    placed: Vec<WorldObject>,
    boxes: Vec<([Point; 4], Point, f64)>,
}

impl Placer {
    fn try_add(&mut self, o: WorldObject) -> bool {
        let fp = o.footprint();
        let r = o.length.hypot(o.width) / 2.0;
        for (b, c, rb) in &self.boxes {
            let d = (c[0] - o.center[0]).hypot(c[1] - o.center[1]);
            if d > r + rb + CLEARANCE {
                continue;
            }
            if overlaps(&fp, b, CLEARANCE) {
                return false;
            }
        }
        self.boxes.push((fp, o.center, r));
        self.placed.push(o);
        true
    }
}

fn object(rng: &mut Rng, class: &str, center: Point, heading: f64) -> WorldObject {
    let [length, width, height] = size(rng, class);
    WorldObject {
        class: class.to_owned(),
        center,
        length,
        width,
        height,
        heading,
        color: colour(rng, class),
    }
}

fn near(p: Point, q: Point, r: f64) -> bool {
    (p[0] - q[0]).hypot(p[1] - q[1]) <= r
}

/// Places the objects of a world around the ego.
pub(crate) fn place(
    rng: &mut Rng,
    cfg: &WorldConfig,
    net: &Network,
    lanes: &Lanes,
    ego: &EgoPose,
) -> Vec<WorldObject> {
    let (s, c) = ego.heading.sin_cos();
    let ego_box = WorldObject {
        class: "ego".into(),
        center: [
            ego.position[0] - (EGO_SIZE[0] / 2.0 - EGO_CAMERA_AHEAD) * c,
            ego.position[1] - (EGO_SIZE[0] / 2.0 - EGO_CAMERA_AHEAD) * s,
        ],
        length: EGO_SIZE[0] + 1.0,
        width: EGO_SIZE[1] + 0.6,
        height: EGO_SIZE[2],
        heading: ego.heading,
        color: [0, 0, 0],
    };
    let mut placer = Placer {
        placed: Vec::new(),
        boxes: Vec::new(),
    };
    placer.try_add(ego_box);
    let radius = cfg.object_radius;
    let traffic = rng.range(cfg.traffic_density[0], cfg.traffic_density[1]);
    let peds = rng.range(cfg.pedestrian_density[0], cfg.pedestrian_density[1]);

    // Vehicles on lanes.
    for (i, lane) in lanes.lanes.iter().enumerate() {
        let pts = &lane.centerline;
        if !pts
            .iter()
            .step_by(8)
            .any(|p| near(*p, ego.position, radius))
        {
            continue;
        }
        let connector = matches!(lanes.sources[i], LaneSource::Connector { .. });
        if connector && rng.uniform() > 0.25 * traffic {
            continue;
        }
        let len = length(pts);
        let mean_gap = 25.0 / traffic.max(0.05);
        let mut a = rng.range(0.0, mean_gap);
        while a < len {
            let class = vehicle_class(rng);
            let mut o = object(rng, class, [0.0, 0.0], 0.0);
            let mid = a + o.length / 2.0;
            if mid > len {
                break;
            }
            let (p, heading) = along(pts, mid);
            let two_wheeler = matches!(class, "motorcycle" | "bicycle");
            let lateral = if two_wheeler {
                -rng.range(0.3, 0.9)
            } else {
                rng.range(-0.25, 0.25)
            };
            let (sh, ch) = heading.sin_cos();
            o.center = [p[0] - lateral * sh, p[1] + lateral * ch];
            o.heading = heading + rng.range(-2f64, 2.0).to_radians();
            let l = o.length;
            placer.try_add(o);
            a += l + 2.0 + mean_gap * -rng.uniform().max(1e-9).ln();
            if connector {
                break;
            }
        }
    }

    // Pedestrians and bicycles on sidewalks.
    for road in &net.roads {
        if road.sidewalk < 1.2 {
            continue;
        }
        let len = road.length();
        let mean = peds * len / 12.0;
        let n = (rng.uniform() * 2.0 * mean).round() as usize;
        for _ in 0..n {
            let s = rng.range(0.0, len);
            let left = rng.uniform() < 0.5;
            let hw = road.half_width(!left, s);
            let lateral = hw + rng.range(0.5, road.sidewalk - 0.5);
            let pose = road.line.pose(s);
            let p = pose.offset(if left { lateral } else { -lateral });
            if !near(p, ego.position, radius) {
                continue;
            }
            let bike = rng.uniform() < 0.12;
            let class = if bike { "bicycle" } else { "pedestrian" };
            let heading = if bike || rng.uniform() < 0.7 {
                pose.theta + if rng.uniform() < 0.5 { 0.0 } else { PI } + rng.range(-0.2, 0.2)
            } else {
                rng.range(-PI, PI)
            };
            let o = object(rng, class, p, heading);
            placer.try_add(o);
        }
    }

    // Pedestrians on crosswalks.
    for node in &net.nodes {
        for arm in &node.arms {
            let Some(cw) = arm.crosswalk else { continue };
            if rng.uniform() > peds {
                continue;
            }
            let road = &net.roads[arm.road];
            for _ in 0..rng.int(1, 3) {
                let s = arm.s_into(road, 1.0 + cw / 2.0 + rng.range(-cw / 3.0, cw / 3.0));
                let hl = road.half_width(false, s);
                let hr = road.half_width(true, s);
                let off = rng.range(-hr + 0.5, hl - 0.5);
                let pose = road.line.pose(s);
                let p = pose.offset(off);
                if !near(p, ego.position, radius) {
                    continue;
                }
                let heading = pose.theta + FRAC_PI_2 + if rng.uniform() < 0.5 { 0.0 } else { PI };
                let heading = heading + rng.range(-0.2, 0.2);
                let o = object(rng, "pedestrian", p, heading);
                placer.try_add(o);
            }
        }
    }

    placer.placed.remove(0);
    placer.placed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn separating_axis() {
        let sq = |x: f64, y: f64| [[x, y], [x + 1.0, y], [x + 1.0, y + 1.0], [x, y + 1.0]];
        assert!(overlaps(&sq(0.0, 0.0), &sq(0.5, 0.5), 0.0));
        assert!(!overlaps(&sq(0.0, 0.0), &sq(1.5, 0.0), 0.0));
        assert!(overlaps(&sq(0.0, 0.0), &sq(1.2, 0.0), 0.4));
    }
}
