//! Consistency of the synthetic world, its rendering and its ground truth (issue 3, item 6):
//!
//! 1. the projection: a GT lane's map centerline, projected into the rendered image, lands
//!    on ground (the depth buffer) and, in the world, on asphalt between the lane's painted
//!    boundary lines; the fitted GT curve follows the map lane;
//! 2. determinism: same seed, same world, GT and bytes; different seeds differ;
//! 3. the GT invariants of `docs/protocol.md` §4, recomputed independently of
//!    `groundtruth.rs`;
//! 4. a dataset round trip through `DatasetWriter` / `Dataset::open`, and its errors.
//!
//! Images are small (320 x 180) so that the suite stays fast in the dev profile. Set
//! `BEVGRAPH_HEAVY_TESTS=1` for many more seeds; run with `--nocapture` to see the
//! measured numbers.

use std::collections::BTreeSet;
use std::path::Path;
use std::time::Instant;

use dataset::groundtruth::{
    GroundTruth, LANE_RESOLUTION, MIN_VISIBLE_CELLS, fov_mask, ground_truth,
};
use dataset::{DataError, Dataset, DatasetMeta, DatasetWriter, Sample, Split};
use geom::{BevBox, Bezier, Mask, Parametrisation, Point, Roi};
use scene::ClassList;
use synth::render::{RenderConfig, Rendered, encode_jpeg, render};
use synth::world::{CameraRig, LaneKind, MarkingStyle, SurfaceKind, World};
use synth::worldgen::{WorldConfig, generate_world, sample_rng};

/// The dataset seed of these tests (samples are `sample_rng(SEED, index)`).
const SEED: u64 = 7;
/// Image size: small, for speed in the dev profile.
const WIDTH: u32 = 320;
const HEIGHT: u32 = 180;

use testkit::heavy;

/// Sample indices: `light` of them normally, `heavy` with `BEVGRAPH_HEAVY_TESTS=1`.
fn indices(light: u64, heavy_n: u64) -> std::ops::Range<u64> {
    0..if heavy() { heavy_n } else { light }
}

fn world_cfg() -> WorldConfig {
    WorldConfig {
        image_width: WIDTH,
        image_height: HEIGHT,
        ..WorldConfig::default()
    }
}

/// One sample made as `bevgraph synth` makes it: world and rig, GT, then the render from
/// the same rng.
struct Made {
    world: World,
    rig: CameraRig,
    gt: GroundTruth,
    rendered: Option<Rendered>,
}

fn make(seed: u64, index: u64, with_render: bool) -> Made {
    let mut rng = sample_rng(seed, index);
    let (world, rig) = generate_world(&mut rng, &world_cfg());
    let gt = ground_truth(
        &world,
        &rig,
        &Roi::default(),
        &ClassList::paper(),
        Parametrisation::ChordLength,
    );
    let rendered = with_render.then(|| render(&world, &rig, &RenderConfig::default(), &mut rng));
    Made {
        world,
        rig,
        gt,
        rendered,
    }
}

// ---------------------------------------------------------------------------------------
// Geometry helpers (written here, independently of the crate's own code).

fn sub(a: Point, b: Point) -> Point {
    [a[0] - b[0], a[1] - b[1]]
}

fn cross(a: Point, b: Point) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

fn dist_to_segment(p: Point, a: Point, b: Point) -> f64 {
    let ab = sub(b, a);
    let ap = sub(p, a);
    let len2 = ab[0] * ab[0] + ab[1] * ab[1];
    let t = if len2 > 0.0 {
        ((ap[0] * ab[0] + ap[1] * ab[1]) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let q = [a[0] + t * ab[0], a[1] + t * ab[1]];
    (p[0] - q[0]).hypot(p[1] - q[1])
}

fn dist_to_polyline(p: Point, poly: &[Point]) -> f64 {
    match poly {
        [] => f64::INFINITY,
        [a] => (p[0] - a[0]).hypot(p[1] - a[1]),
        _ => poly
            .windows(2)
            .map(|w| dist_to_segment(p, w[0], w[1]))
            .fold(f64::INFINITY, f64::min),
    }
}

/// Even-odd point in polygon (either orientation).
fn in_polygon(poly: &[Point], p: Point) -> bool {
    let mut inside = false;
    let n = poly.len();
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + n - 1) % n]);
        if (a[1] > p[1]) != (b[1] > p[1]) {
            let x = a[0] + (p[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
            if p[0] < x {
                inside = !inside;
            }
        }
    }
    inside
}

/// `[x_min, y_min, x_max, y_max]` grown by `margin`.
fn bbox(poly: &[Point], margin: f64) -> [f64; 4] {
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for p in poly {
        b[0] = b[0].min(p[0]);
        b[1] = b[1].min(p[1]);
        b[2] = b[2].max(p[0]);
        b[3] = b[3].max(p[1]);
    }
    [b[0] - margin, b[1] - margin, b[2] + margin, b[3] + margin]
}

fn in_bbox(b: &[f64; 4], p: Point) -> bool {
    p[0] >= b[0] && p[0] <= b[2] && p[1] >= b[1] && p[1] <= b[3]
}

/// The surface at a world point: the last surface polygon holding it, else the background
/// (the renderer's rule: later polygons are drawn over earlier ones).
fn surface_at(world: &World, boxes: &[[f64; 4]], p: Point) -> SurfaceKind {
    world
        .surfaces
        .iter()
        .zip(boxes)
        .rev()
        .find(|(s, b)| in_bbox(b, p) && in_polygon(&s.polygon, p))
        .map_or(world.background, |(s, _)| s.kind)
}

/// Points along a polyline at most `step` apart (every vertex kept), each with the unit
/// direction of its segment.
fn walk(poly: &[Point], step: f64) -> Vec<(Point, Point)> {
    let mut out = Vec::new();
    for w in poly.windows(2) {
        let (a, b) = (w[0], w[1]);
        let d = sub(b, a);
        let len = d[0].hypot(d[1]);
        if len <= 0.0 {
            continue;
        }
        let dir = [d[0] / len, d[1] / len];
        let n = (len / step).ceil().max(1.0) as usize;
        for i in 0..n {
            let f = i as f64 / n as f64;
            out.push(([a[0] + f * d[0], a[1] + f * d[1]], dir));
        }
    }
    if let (Some(&last), Some(&(_, dir))) = (poly.last(), out.last()) {
        out.push((last, dir));
    }
    out
}

/// The camera-z depth of the ground (`z = 0`) along the ray through pixel coordinate `px`
/// (`None` above the horizon).
fn ground_depth(rig: &CameraRig, px: Point) -> Option<f64> {
    let k = &rig.intrinsics;
    let d = [(px[0] - k.cx) / k.fx, (px[1] - k.cy) / k.fy, 1.0];
    let r = rig.rotation();
    // World direction of the ray: R^T d (rows of R are the camera axes in the world).
    let wz = r[0][2] * d[0] + r[1][2] * d[1] + r[2][2] * d[2];
    // Camera points along the ray are t * d, so the camera z of the hit is t.
    (wz < 0.0).then(|| rig.height / -wz)
}

/// Where a lateral cross-section `p + s * n`, `s` in `[-reach, reach]`, first meets a line
/// marking on each side: `(left, right)` distances (infinite when none).
fn lateral_hits(lines: &[(&[Point], [f64; 4])], p: Point, n: Point, reach: f64) -> (f64, f64) {
    let (mut left, mut right) = (f64::INFINITY, f64::INFINITY);
    let q0 = [p[0] - reach * n[0], p[1] - reach * n[1]];
    let cross_dir = [2.0 * reach * n[0], 2.0 * reach * n[1]];
    let probe = bbox(&[q0, [q0[0] + cross_dir[0], q0[1] + cross_dir[1]]], 0.0);
    for (poly, b) in lines {
        if b[0] > probe[2] || b[2] < probe[0] || b[1] > probe[3] || b[3] < probe[1] {
            continue;
        }
        for w in poly.windows(2) {
            let (a, e) = (w[0], sub(w[1], w[0]));
            let den = cross(cross_dir, e);
            if den == 0.0 {
                continue;
            }
            let aq = sub(a, q0);
            let t = cross(aq, e) / den; // along the cross-section, 0..1
            let u = cross(aq, cross_dir) / den; // along the marking segment, 0..1
            if (0.0..=1.0).contains(&t) && (0.0..=1.0).contains(&u) {
                let s = (t - 0.5) * 2.0 * reach;
                if s >= 0.0 {
                    left = left.min(s);
                } else {
                    right = right.min(-s);
                }
            }
        }
    }
    (left, right)
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

// ---------------------------------------------------------------------------------------
// 1. The projection.

/// Tolerance (metres) of "between the markings". A lane's centre lies exactly half a lane
/// width from the polylines of its boundary lines in the generator's construction (lane
/// `k` at `(k + 1/2) w` from the road's reference line, the lines at `k w`, the edge line
/// at `n w + 0.15`). What is left is the chord error of the polylines: markings are
/// sampled every 2 m on arcs of radius >= 40 m less an offset of at most about 15 m
/// (sagitta `2^2 / (8 * 25) = 0.02` m), lane points every 0.45 m. Measured over 300
/// samples: the nearest line is never closer than `w/2 - 0.008` m.
const MARKING_TOL: f64 = 0.05;

/// Where a road lane's painted lines are legitimately absent, so that the two-sided check
/// does not apply: within this distance (metres) of an end of the lane that joins an
/// intersection connector (lines stop at the stop line, at most 1 + 4 (crosswalk) + 1 m
/// before the intersection's mouth).
const NEAR_NODE: f64 = 6.5;

/// GT curve vs map lane (metres), road lanes. Measured over 300 samples (2,923 road
/// lanes): max 0.507 m (sample 162, an S-bend road: a 3-point Bezier has no inflection),
/// p90 0.005 m; in the default run (6 samples) max 0.057 m.
const FIT_TOL_ROAD: f64 = 0.6;
/// GT curve vs map lane, intersection connectors, as a fraction of the visible length:
/// a 3-point Bezier cannot follow a 90-degree turn of a cubic connector (nor an S-shaped
/// straight connector between arms that are not aligned). Measured over 300 samples
/// (1,978 connectors): max 1.17 m (sample 177), at most 0.0515 x the visible length; 256
/// of them over 0.5 m. With the reference code's uniform parameters: max 1.39 m,
/// 0.080 x length.
const FIT_TOL_CONNECTOR: f64 = 0.06;

/// For each map lane, whether its line markings may be absent over part of it because it
/// is next to a split or a merge (the dashed line between the added lane and its
/// neighbour starts only where the taper ends): the lane, a predecessor or a successor is
/// a branch of a road-lane fork or merge.
fn taper_zone(world: &World) -> Vec<bool> {
    let n = world.lanes.len();
    let mut preds = vec![Vec::new(); n];
    for l in &world.lanes {
        for &s in &l.successors {
            preds[s].push(l.id);
        }
    }
    let road = |i: usize| matches!(world.lanes[i].kind, LaneKind::Road);
    let branch: Vec<bool> = (0..n)
        .map(|i| {
            let forked = preds[i].iter().any(|&p| {
                world.lanes[p]
                    .successors
                    .iter()
                    .filter(|&&s| road(s))
                    .count()
                    >= 2
            });
            let merged = world.lanes[i]
                .successors
                .iter()
                .any(|&s| preds[s].iter().filter(|&&p| road(p)).count() >= 2);
            forked || merged
        })
        .collect();
    (0..n)
        .map(|i| {
            branch[i]
                || preds[i].iter().any(|&p| branch[p])
                || world.lanes[i].successors.iter().any(|&s| branch[s])
        })
        .collect()
}

/// Whether lane `li`'s start / end joins an intersection connector.
fn joins_connector(world: &World, li: usize) -> (bool, bool) {
    let conn = |i: usize| matches!(world.lanes[i].kind, LaneKind::Connector(_));
    let at_start = world
        .lanes
        .iter()
        .any(|l| conn(l.id) && l.successors.contains(&li));
    let at_end = world.lanes[li].successors.iter().any(|&s| conn(s));
    (at_start, at_end)
}

/// Largest spacing (metres) of the points checked along each map lane; every vertex of
/// the centerline (at most 0.45 m apart) is checked too.
const POINT_STEP: f64 = 1.0;

#[derive(Default)]
struct Projection {
    lanes: usize,
    points: usize,
    outside_image: usize,
    occluded: usize,
    occluded_in_gt_mask: usize,
    on_asphalt: usize,
    between: usize,
    road_points: usize,
    both_sides: usize,
    exempt: usize,
    depth_rel: Vec<f64>,
    margins: Vec<f64>,
    fit: Vec<(f64, bool, u64, usize, usize)>,
    fit_back: Vec<f64>,
    failures: Vec<String>,
}

impl Projection {
    fn fail(&mut self, msg: String) {
        if self.failures.len() < 30 {
            self.failures.push(msg);
        }
    }
}

/// Checks one sample's GT lanes against its world and its rendering (see the test).
fn check_projection(index: u64, acc: &mut Projection) {
    let roi = Roi::default();
    let m = make(SEED, index, true);
    let (world, rig, gt) = (&m.world, &m.rig, &m.gt);
    let out = m.rendered.as_ref().expect("rendered");
    let cam = &rig.intrinsics;
    let fov = fov_mask(&roi, cam);
    let surface_boxes: Vec<[f64; 4]> = world
        .surfaces
        .iter()
        .map(|s| bbox(&s.polygon, 0.0))
        .collect();
    let lines: Vec<(&[Point], [f64; 4])> = world
        .markings
        .iter()
        .filter(|mk| {
            matches!(
                mk.style,
                MarkingStyle::Dashed | MarkingStyle::Solid | MarkingStyle::DoubleSolid
            )
        })
        .map(|mk| (mk.polyline.as_slice(), bbox(&mk.polyline, 0.0)))
        .collect();
    let taper = taper_zone(world);
    for (gi, &li) in gt.lane_ids.iter().enumerate() {
        acc.lanes += 1;
        let lane = &world.lanes[li];
        let half = lane.width / 2.0;
        let is_connector = matches!(lane.kind, LaneKind::Connector(_));
        let (start_joins, end_joins) = joins_connector(world, li);
        let length: f64 = lane
            .centerline
            .windows(2)
            .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
            .sum();
        let mut along = 0.0;
        let mut prev: Option<Point> = None;
        let mut visible_bev = Vec::new();
        let where_ = |p: Point| {
            format!(
                "seed {SEED} sample {index}: GT lane {gi} (map lane {li}, {:?}) at world {p:.2?}",
                lane.kind
            )
        };
        for (p, dir) in walk(&lane.centerline, POINT_STEP) {
            if let Some(q) = prev {
                along += (p[0] - q[0]).hypot(p[1] - q[1]);
            }
            prev = Some(p);
            let bev = rig.ground_to_bev(p);
            let Some((r, c)) = roi.cell_of(bev) else {
                continue;
            };
            if !fov.get(r, c) {
                continue;
            }
            acc.points += 1;
            visible_bev.push(bev);

            // (b) World level: on asphalt, and between the lane's lines.
            let surface = surface_at(world, &surface_boxes, p);
            let mut ok = surface == SurfaceKind::Asphalt;
            acc.on_asphalt += usize::from(ok);
            let mut nearest = f64::INFINITY;
            if !is_connector {
                acc.road_points += 1;
                nearest = lines
                    .iter()
                    .filter(|(_, b)| {
                        in_bbox(&[b[0] - half, b[1] - half, b[2] + half, b[3] + half], p)
                    })
                    .map(|(poly, _)| dist_to_polyline(p, poly))
                    .fold(f64::INFINITY, f64::min);
                if nearest.is_finite() {
                    acc.margins.push(nearest - half);
                }
                ok &= nearest >= half - MARKING_TOL;
                // A line at w/2 on each side (the edge line is 0.15 m further out).
                let (l, r) = lateral_hits(&lines, p, [-dir[1], dir[0]], lane.width);
                let bounded = |s: f64| s >= half - MARKING_TOL && s <= half + 0.15 + MARKING_TOL;
                if bounded(l) && bounded(r) {
                    acc.both_sides += 1;
                } else {
                    let near_node = (start_joins && along < NEAR_NODE)
                        || (end_joins && length - along < NEAR_NODE);
                    if near_node || taper[li] {
                        acc.exempt += 1;
                    } else {
                        acc.fail(format!(
                            "{}: lines across the lane at {l:.2} m left and {r:.2} m right, \
                             expected {half:.2} (+0.15 for an edge line)",
                            where_(p)
                        ));
                    }
                }
            }
            acc.between += usize::from(ok);
            if !ok {
                acc.fail(format!(
                    "{}: surface {surface:?}, nearest line {nearest:.3} m, half width {half:.3}",
                    where_(p)
                ));
            }

            // (a) Image level: the pixel shows this ground point unless something stands
            // in front of it.
            let c3 = rig.world_to_camera([p[0], p[1], 0.0]);
            let Some(px) = cam.project(c3) else {
                acc.outside_image += 1;
                continue;
            };
            let (col, row) = (px[0].round(), px[1].round());
            if !(col >= 0.0 && row >= 0.0 && col < f64::from(WIDTH) && row < f64::from(HEIGHT)) {
                acc.outside_image += 1; // near the car, below the image's bottom edge
                continue;
            }
            let depth = f64::from(out.depth[row as usize * WIDTH as usize + col as usize]);
            let Some(expected) = ground_depth(rig, [col, row]) else {
                acc.fail(format!("{}: projects above the horizon", where_(p)));
                continue;
            };
            if depth < expected * (1.0 - 1e-3) {
                acc.occluded += 1; // an object or a building in front
                acc.occluded_in_gt_mask += usize::from(!gt.visibility.get(r, c));
                continue;
            }
            // The pixel's depth is the ground's along the pixel's own ray (not the sky, not
            // a surface behind) ...
            if (depth - expected).abs() > 1e-3 * expected {
                acc.fail(format!(
                    "{}: pixel ({col}, {row}) has depth {depth:.3}, the ground along its ray \
                     {expected:.3}",
                    where_(p)
                ));
                continue;
            }
            // ... and close to the point's own camera z: they differ only by the offset of
            // at most half a pixel between the point and the pixel centre, bounded by the
            // ground depth at the pixel's corners (up to 7% at 50 m in a 320-pixel image).
            let rel = (depth - c3[2]).abs() / c3[2];
            let bound = [[-0.5, -0.5], [0.5, -0.5], [-0.5, 0.5], [0.5, 0.5]]
                .iter()
                .filter_map(|o| ground_depth(rig, [col + o[0], row + o[1]]))
                .map(|d| (d - c3[2]).abs() / c3[2])
                .fold(0.0, f64::max);
            if rel > bound + 1e-3 {
                acc.fail(format!(
                    "{}: depth {depth:.3} vs camera z {:.3} ({:.1}%, half-pixel bound {:.1}%)",
                    where_(p),
                    c3[2],
                    100.0 * rel,
                    100.0 * bound
                ));
            }
            acc.depth_rel.push(rel);
        }

        // The GT side: the fitted curve (scene control points, metres, BEV frame) follows
        // the map lane seen in the BEV frame, and the visible map points follow the curve.
        let curve = Bezier::new(gt.scene.lanes.lanes[gi].points.clone()).expect("finite");
        let map_bev: Vec<Point> = lane
            .centerline
            .iter()
            .map(|&p| rig.ground_to_bev(p))
            .collect();
        let d_fit = curve
            .sample(50)
            .iter()
            .map(|&q| dist_to_polyline(q, &map_bev))
            .fold(0.0, f64::max);
        let dense = curve.sample(400);
        let d_back = visible_bev
            .iter()
            .map(|&q| dist_to_polyline(q, &dense))
            .fold(0.0, f64::max);
        let visible_length: f64 = visible_bev
            .windows(2)
            .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
            .sum();
        let tol = if is_connector {
            FIT_TOL_CONNECTOR * visible_length
        } else {
            FIT_TOL_ROAD
        };
        if d_fit > tol || d_back > tol {
            acc.fail(format!(
                "seed {SEED} sample {index}: GT lane {gi} (map lane {li}, {:?}, {visible_length:.1} m \
                 visible): GT curve up to {d_fit:.3} m from the map lane, visible map points up \
                 to {d_back:.3} m from the curve (tolerance {tol:.3})",
                lane.kind
            ));
        }
        acc.fit.push((d_fit, is_connector, index, gi, li));
        acc.fit_back.push(d_back);
    }
}

/// For each kept GT lane, the points of its MAP lane in ROI ∩ FOV: (a) projected with
/// `intrinsics.project(world_to_camera)`, the rendered depth at the pixel is the ground's
/// (unless an object or building stands in front), close to the point's camera z within
/// the half-pixel bound; (b) in the world, the point is on asphalt, no line marking is
/// closer than half the lane width, and (road lanes away from intersections and tapers)
/// a lateral cut meets a line at w/2 on each side. The GT curve (3 control points,
/// metres) stays within a tolerance of the map lane in the BEV frame, and back.
#[test]
fn projected_gt_lanes_fall_on_ground_between_their_markings() {
    let start = Instant::now();
    let mut acc = Projection::default();
    for index in indices(6, 300) {
        check_projection(index, &mut acc);
    }
    let elapsed = start.elapsed();
    let frac = |a: usize, b: usize| a as f64 / b.max(1) as f64;
    println!(
        "projection, samples {:?}: {} GT lanes, {} points in ROI ∩ FOV ({} outside the image, \
         {} occluded in the image, of which {} hidden in the GT mask)",
        indices(6, 300),
        acc.lanes,
        acc.points,
        acc.outside_image,
        acc.occluded,
        acc.occluded_in_gt_mask
    );
    println!(
        "  on asphalt {:.4}; on asphalt and between the lines {:.4} ({}/{}); road-lane points \
         with a line at w/2 on both sides {:.4} ({}/{}; {} exempt: near an intersection or a \
         taper)",
        frac(acc.on_asphalt, acc.points),
        frac(acc.between, acc.points),
        acc.between,
        acc.points,
        frac(acc.both_sides, acc.road_points),
        acc.both_sides,
        acc.road_points,
        acc.exempt
    );
    println!(
        "  nearest line - w/2 (m): min {:.4}, p01 {:.4}, median {:.4}",
        quantile(&mut acc.margins, 0.0),
        quantile(&mut acc.margins, 0.01),
        quantile(&mut acc.margins, 0.5)
    );
    println!(
        "  |depth - camera z| / z on ground pixels: median {:.4}, p99 {:.4}, max {:.4} ({} \
         points)",
        quantile(&mut acc.depth_rel, 0.5),
        quantile(&mut acc.depth_rel, 0.99),
        quantile(&mut acc.depth_rel, 1.0),
        acc.depth_rel.len()
    );
    for connector in [false, true] {
        let mut d: Vec<f64> = acc
            .fit
            .iter()
            .filter(|f| f.1 == connector)
            .map(|f| f.0)
            .collect();
        let worst = acc
            .fit
            .iter()
            .filter(|f| f.1 == connector)
            .fold((0.0, false, 0, 0, 0), |a, &b| if b.0 > a.0 { b } else { a });
        println!(
            "  GT curve -> map lane (m), {}: {} lanes, median {:.3}, p90 {:.3}, max {:.3} \
             (sample {}, GT lane {}, map lane {}); over 0.5 m: {}",
            if connector {
                "connectors"
            } else {
                "road lanes"
            },
            d.len(),
            quantile(&mut d, 0.5),
            quantile(&mut d, 0.9),
            worst.0,
            worst.2,
            worst.3,
            worst.4,
            d.iter().filter(|&&x| x > 0.5).count()
        );
    }
    println!(
        "  visible map points -> GT curve (m): median {:.3}, p90 {:.3}, max {:.3}",
        quantile(&mut acc.fit_back, 0.5),
        quantile(&mut acc.fit_back, 0.9),
        quantile(&mut acc.fit_back, 1.0)
    );
    println!("  took {elapsed:.2?}");
    assert!(acc.failures.is_empty(), "{}", acc.failures.join("\n"));
    assert!(acc.points > 1000, "too few points checked: {}", acc.points);
    assert!(
        acc.depth_rel.len() > acc.points / 2,
        "too few ground pixels checked"
    );
}

// ---------------------------------------------------------------------------------------
// 2. Determinism.

fn bytes_of(r: &Rendered) -> (Vec<u8>, Vec<u32>) {
    (
        r.image.as_raw().clone(),
        r.depth.iter().map(|d| d.to_bits()).collect(),
    )
}

#[test]
fn the_same_seed_gives_the_same_world_gt_and_bytes() {
    let start = Instant::now();
    let first: Vec<Made> = indices(1, 20).map(|i| make(SEED, i, true)).collect();
    for (index, a) in (0..).zip(&first) {
        let b = make(SEED, index, true);
        assert_eq!(a.world, b.world, "sample {index}: world");
        assert_eq!(a.rig, b.rig, "sample {index}: rig");
        assert_eq!(a.gt, b.gt, "sample {index}: ground truth");
        let (ra, rb) = (
            a.rendered.as_ref().expect("rendered"),
            b.rendered.as_ref().expect("rendered"),
        );
        assert!(
            bytes_of(ra) == bytes_of(rb),
            "sample {index}: image or depth differ"
        );
        let (ja, jb) = (
            encode_jpeg(&ra.image, 90).expect("jpeg"),
            encode_jpeg(&rb.image, 90).expect("jpeg"),
        );
        assert!(ja == jb, "sample {index}: JPEG bytes differ");
    }
    // Another sample index, or another dataset seed, gives another sample.
    let base = &first[0];
    for (seed, index) in [(SEED, 1), (SEED + 1, 0)] {
        let other = make(seed, index, true);
        assert_ne!(
            base.world, other.world,
            "seed {seed} sample {index}: same world"
        );
        assert_ne!(base.rig, other.rig, "seed {seed} sample {index}: same rig");
        assert_ne!(base.gt, other.gt, "seed {seed} sample {index}: same GT");
        let (x, y) = (
            base.rendered.as_ref().expect("rendered"),
            other.rendered.as_ref().expect("rendered"),
        );
        assert!(
            x.image.as_raw() != y.image.as_raw(),
            "seed {seed} sample {index}: same image"
        );
    }
    println!("determinism: took {:.2?}", start.elapsed());
}

// ---------------------------------------------------------------------------------------
// 3. GT invariants, recomputed here.

/// The lane's points as `docs/protocol.md` §4 discretises them (each polyline segment cut
/// into equal steps of at most 0.25 m, its vertices kept).
fn discretise(poly: &[Point], step: f64) -> Vec<Point> {
    let mut out = Vec::new();
    let Some(&first) = poly.first() else {
        return out;
    };
    out.push(first);
    for w in poly.windows(2) {
        let (a, b) = (w[0], w[1]);
        let n = ((b[0] - a[0]).hypot(b[1] - a[1]) / step).ceil() as usize;
        for i in 1..n {
            let f = i as f64 / n as f64;
            out.push([a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])]);
        }
        if n >= 1 {
            out.push(b);
        }
    }
    out
}

/// The distinct ROI cells in the FOV that a map lane's points (within 100 m L1 of the
/// camera) fall into.
fn visible_cells(lane: &[Point], rig: &CameraRig, roi: &Roi, fov: &Mask) -> usize {
    let near = |p: &Point| (p[0] - rig.position[0]).abs() + (p[1] - rig.position[1]).abs() < 100.0;
    let cells: BTreeSet<(usize, usize)> = discretise(lane, LANE_RESOLUTION)
        .into_iter()
        .filter(near)
        .filter_map(|p| roi.cell_of(rig.ground_to_bev(p)))
        .filter(|&(r, c)| fov.get(r, c))
        .collect();
    cells.len()
}

/// Whether a BEV corner is "in ROI ∩ FOV" by `docs/protocol.md` §4.6 (the reference's cell
/// of a corner: `(floor(v * rows), floor(u * cols))`, clipped to the grid).
fn corner_in_view(roi: &Roi, fov: &Mask, c: Point) -> bool {
    if !roi.contains(c) {
        return false;
    }
    let [u, v] = roi.to_normalised(c);
    let row = ((v * roi.rows() as f64) as usize).min(roi.rows() - 1);
    let col = ((u * roi.cols() as f64) as usize).min(roi.cols() - 1);
    fov.get(row, col)
}

#[test]
fn ground_truth_invariants_hold_over_many_seeds() {
    let start = Instant::now();
    let roi = Roi::default();
    let classes = ClassList::paper();
    let (mut lanes, mut edges, mut objects) = (0, 0, 0);
    for index in indices(30, 500) {
        let m = make(SEED, index, false);
        let (world, rig, gt) = (&m.world, &m.rig, &m.gt);
        let at = format!("seed {SEED} sample {index}");
        let scene = &gt.scene;
        let n = scene.lanes.len();
        lanes += n;
        let fov = fov_mask(&roi, &rig.intrinsics);
        assert_eq!(gt.lane_ids.len(), n, "{at}");

        // Control points in the ROI: normalised coordinates in [0, 1].
        for (i, lane) in scene.lanes.lanes.iter().enumerate() {
            assert_eq!(lane.points.len(), 3, "{at}: lane {i}");
            for &p in &lane.points {
                let q = roi.to_normalised(p);
                assert!(
                    q.iter().all(|c| (-1e-12..=1.0 + 1e-12).contains(c)),
                    "{at}: lane {i} control point {p:?} -> {q:?}"
                );
            }
        }

        // Kept lanes are exactly the map lanes with >= 10 visible cells (recomputed).
        assert_eq!(gt.stats.lanes_unfitted, 0, "{at}");
        let mut kept = Vec::new();
        for (li, lane) in world.lanes.iter().enumerate() {
            let cells = visible_cells(&lane.centerline, rig, &roi, &fov);
            if cells >= MIN_VISIBLE_CELLS {
                kept.push((li, cells));
            }
        }
        let expected_ids: Vec<usize> = kept.iter().map(|k| k.0).collect();
        assert_eq!(gt.lane_ids, expected_ids, "{at}: kept lanes");
        let expected_cells: Vec<usize> = kept.iter().map(|k| k.1).collect();
        assert_eq!(
            gt.stats.visible_cells, expected_cells,
            "{at}: visible cells"
        );

        // Edges: only between kept lanes, exactly the map's successor links among them.
        let mut expected_edges = BTreeSet::new();
        for (i, &li) in gt.lane_ids.iter().enumerate() {
            for &s in &world.lanes[li].successors {
                if let Some(j) = gt.lane_ids.iter().position(|&k| k == s)
                    && j != i
                {
                    expected_edges.insert([i, j]);
                }
            }
        }
        for &[i, j] in &scene.lanes.edges {
            assert!(
                i < n && j < n && i != j,
                "{at}: edge [{i}, {j}] with {n} lanes"
            );
            assert!(
                world.lanes[gt.lane_ids[i]]
                    .successors
                    .contains(&gt.lane_ids[j]),
                "{at}: edge [{i}, {j}] is not a map successor link"
            );
        }
        let got: BTreeSet<[usize; 2]> = scene.lanes.edges.iter().copied().collect();
        assert_eq!(got.len(), scene.lanes.edges.len(), "{at}: repeated edge");
        assert_eq!(got, expected_edges, "{at}: edges");
        edges += got.len();

        // Objects: those of the paper's classes with a footprint corner in ROI ∩ FOV, in
        // world order, as 5-parameter boxes of the right size and heading.
        let in_view: Vec<_> = world
            .objects
            .iter()
            .filter(|o| {
                o.footprint()
                    .iter()
                    .any(|&c| corner_in_view(&roi, &fov, rig.ground_to_bev(c)))
            })
            .collect();
        let known: Vec<_> = in_view
            .iter()
            .filter(|o| classes.index_of(&o.class).is_some())
            .collect();
        assert_eq!(scene.objects.len(), known.len(), "{at}: objects");
        assert_eq!(
            gt.stats.objects_unknown_class,
            in_view.len() - known.len(),
            "{at}"
        );
        objects += known.len();
        for (k, (o, w)) in scene.objects.iter().zip(&known).enumerate() {
            assert_eq!(o.class, w.class, "{at}: object {k}");
            assert!(
                (0.0..std::f64::consts::PI).contains(&o.yaw),
                "{at}: object {k} yaw {}",
                o.yaw
            );
            assert!(o.length >= o.width && o.width > 0.0, "{at}: object {k}");
            let b = BevBox::new(o.center, o.length, o.width, o.yaw);
            assert!(
                b.corners().iter().any(|&c| corner_in_view(&roi, &fov, c)),
                "{at}: object {k} has no corner in ROI ∩ FOV"
            );
            // The BEV frame is the camera's x-z plane (`docs/protocol.md` §1), not the
            // ground: with the pitch and roll (at most 1.5 and 1 degree) the ground maps onto
            // it by a slightly non-rigid affine map (lengths scaled by up to 1 - cos 1.5° =
            // 3.4e-4).
            let c = rig.ground_to_bev(w.center);
            assert!(
                (o.center[0] - c[0]).hypot(o.center[1] - c[1]) < 1e-6,
                "{at}: object {k}"
            );
            let (long, short) = (w.length.max(w.width), w.length.min(w.width));
            assert!(
                (o.length - long).abs() < 1e-3 * long && (o.width - short).abs() < 1e-3 * short,
                "{at}: object {k} is {} x {} in the BEV frame, {long} x {short} in the world",
                o.length,
                o.width
            );
            // The heading of the long side in the BEV frame, modulo pi.
            let h = if w.length >= w.width {
                w.heading
            } else {
                w.heading + std::f64::consts::FRAC_PI_2
            };
            let ahead = rig.ground_to_bev([w.center[0] + h.cos(), w.center[1] + h.sin()]);
            let yaw = (ahead[1] - c[1]).atan2(ahead[0] - c[0]);
            let diff = (yaw - o.yaw).rem_euclid(std::f64::consts::PI);
            assert!(
                diff.min(std::f64::consts::PI - diff) < 1e-3,
                "{at}: object {k} yaw {} vs {yaw}",
                o.yaw
            );
        }

        // Visibility: a subset of the FOV mask; what is missing is the occluded cells.
        assert_eq!(
            gt.visibility.and_count(&fov),
            gt.visibility.count(),
            "{at}: visible cells outside the FOV"
        );
        assert_eq!(gt.stats.fov_cells, fov.count(), "{at}");
        assert_eq!(
            gt.visibility.count() + gt.stats.occluded_cells,
            fov.count(),
            "{at}"
        );
        assert!(scene.visibility.is_none(), "{at}");

        // A valid ground-truth scene.
        let mut named = scene.clone();
        named.token = format!("s{index}");
        scene::validate(&named, &scene::ReadOptions::ground_truth(&classes))
            .unwrap_or_else(|v| panic!("{at}: invalid ground truth: {v}"));
    }
    println!(
        "invariants, samples {:?}: {lanes} lanes, {edges} edges, {objects} objects; took {:.2?}",
        indices(30, 500),
        start.elapsed()
    );
}

// ---------------------------------------------------------------------------------------
// 4. Dataset round trip.

fn open_error(dir: &Path) -> DataError {
    match Dataset::open(dir) {
        Ok(_) => panic!("{} opened, expected an error", dir.display()),
        Err(e) => e,
    }
}

#[test]
fn a_dataset_round_trips_and_names_broken_files() {
    let start = Instant::now();
    let tmp = tempfile::tempdir().expect("temp dir");
    let dir = tmp.path().join("ds");
    let roi = Roi::default();
    let classes = ClassList::paper();
    let meta = DatasetMeta::new(
        "consistency",
        "synthetic",
        &roi,
        &classes,
        Parametrisation::ChordLength,
    );
    let mut writer = DatasetWriter::create(&dir, meta).expect("create");
    let mut expected = Vec::new();
    for index in 0..3u64 {
        let m = make(SEED, index, true);
        let jpeg = encode_jpeg(&m.rendered.as_ref().expect("rendered").image, 90).expect("jpeg");
        let split = if index == 1 { Split::Val } else { Split::Train };
        let token = format!("s7-{index:06}");
        let sample = Sample::from_rig(
            token.clone(),
            split,
            &m.rig,
            m.world.left_hand_traffic,
            m.gt.scene.clone(),
        );
        writer
            .add(sample, &jpeg, Some(&m.gt.visibility))
            .expect("add");
        expected.push((token, split, m, jpeg));
    }
    let written = writer.finish().expect("finish");
    assert_eq!((written.counts.train, written.counts.val), (2, 1));

    let ds = Dataset::open(&dir).expect("open");
    assert_eq!(ds.meta, written);
    assert_eq!(ds.roi(), roi);
    assert_eq!(ds.samples.len(), 3);
    for (r, (token, split, m, jpeg)) in ds.samples.iter().zip(&expected) {
        assert_eq!(&r.token, token);
        assert_eq!(r.split, *split);
        assert_eq!(r.camera, m.rig.intrinsics);
        assert_eq!(
            (r.camera_height, r.pitch, r.roll),
            (m.rig.height, m.rig.pitch, m.rig.roll)
        );
        assert_eq!(r.left_hand_traffic, m.world.left_hand_traffic);
        // The scene comes back to the bit (float_roundtrip), with its token and mask path.
        let mut scene = m.gt.scene.clone();
        scene.token = token.clone();
        scene.visibility = Some(format!("masks/{token}.png"));
        assert_eq!(r.scene, scene, "{token}");
        assert_eq!(
            ds.load_mask(r).expect("mask").as_ref(),
            Some(&m.gt.visibility)
        );
        let bytes = std::fs::read(ds.image_path(r)).expect("image");
        assert!(&bytes == jpeg, "{token}: image bytes");
        let img = image::load_from_memory(&bytes).expect("decodes");
        assert_eq!((img.width(), img.height()), (WIDTH, HEIGHT));
    }

    // A truncated line: the error names samples.jsonl and the line.
    let samples = dir.join("samples.jsonl");
    let text = std::fs::read_to_string(&samples).expect("read");
    let lines: Vec<&str> = text.lines().collect();
    let cut = format!(
        "{}\n{}\n{}\n",
        lines[0],
        &lines[1][..lines[1].len() / 2],
        lines[2]
    );
    std::fs::write(&samples, cut).expect("write");
    let e = open_error(&dir);
    let msg = e.to_string();
    match &e {
        DataError::Invalid { path, line, .. } => {
            assert_eq!(path, &samples, "{msg}");
            assert_eq!(*line, Some(2), "{msg}");
        }
        other => panic!("expected an Invalid error, got {other:?}"),
    }
    assert!(msg.contains("samples.jsonl:2"), "{msg}");
    std::fs::write(&samples, &text).expect("restore");
    Dataset::open(&dir).expect("restored");

    // A missing image: the error names the image file (and the line that refers to it).
    let image = dir.join("images/s7-000001.jpg");
    std::fs::remove_file(&image).expect("remove");
    let e = open_error(&dir);
    let msg = e.to_string();
    assert!(msg.contains("images/s7-000001.jpg"), "{msg}");
    assert!(msg.contains("samples.jsonl:2"), "{msg}");
    assert!(
        matches!(&e, DataError::Invalid { field, .. } if field == "image"),
        "{msg}"
    );
    println!("dataset round trip: took {:.2?}", start.elapsed());
}
