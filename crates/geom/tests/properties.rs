//! Property tests for the geometry crate.

use std::f64::consts::PI;

use geom::{
    BevBox, Bezier, BezierSampler, Mask, Parametrisation, Point, Roi, box_iou, chamfer,
    discrete_frechet, distance, rasterise_convex, signed_area,
};
use proptest::prelude::*;

fn point(lo: f64, hi: f64) -> impl Strategy<Value = Point> {
    (lo..hi, lo..hi).prop_map(|(x, y)| [x, y])
}

fn curve(n_control: std::ops::RangeInclusive<usize>) -> impl Strategy<Value = Bezier> {
    n_control
        .prop_flat_map(|n| prop::collection::vec(point(0.0, 1.0), n))
        .prop_map(|c| Bezier::new(c).expect("finite"))
}

fn polyline(max_len: usize) -> impl Strategy<Value = Vec<Point>> {
    prop::collection::vec(point(-10.0, 10.0), 1..max_len)
}

fn bev_box() -> impl Strategy<Value = BevBox> {
    (point(-20.0, 20.0), 0.3..12.0f64, 0.2..1.0f64, 0.0..PI)
        .prop_map(|(c, l, ratio, yaw)| BevBox::new(c, l, l * ratio, yaw))
}

fn close(a: Point, b: Point, tol: f64) -> bool {
    (a[0] - b[0]).abs() <= tol && (a[1] - b[1]).abs() <= tol
}

/// Smallest angle between two undirected lines.
fn yaw_gap(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(PI);
    d.min(PI - d)
}

proptest! {
    #[test]
    fn fit_uniform_recovers_exact_samples(c in curve(1..=5), extra in 0usize..40) {
        let m = c.control().len() + 1 + extra;
        let fitted = Bezier::fit(&c.sample(m), c.control().len(), Parametrisation::UniformIndex)
            .expect("fit");
        for (a, b) in fitted.control().iter().zip(c.control()) {
            prop_assert!(close(*a, *b, 1e-9), "{a:?} vs {b:?}");
        }
    }

    /// Chord length equals the curve parameter when the curve has constant speed: control
    /// points evenly spaced on a segment.
    #[test]
    fn fit_chord_length_recovers_constant_speed_curves(
        a in point(0.0, 1.0),
        b in point(0.0, 1.0),
        n_control in 2usize..=4,
        extra in 0usize..30,
    ) {
        prop_assume!(distance(a, b) > 1e-3);
        let n = (n_control - 1) as f64;
        let control: Vec<Point> = (0..n_control)
            .map(|k| {
                let s = k as f64 / n;
                [a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1])]
            })
            .collect();
        let c = Bezier::new(control).expect("finite");
        let pts = c.sample(n_control + 1 + extra);
        let fitted = Bezier::fit(&pts, n_control, Parametrisation::ChordLength).expect("fit");
        for (p, q) in fitted.control().iter().zip(c.control()) {
            prop_assert!(close(*p, *q, 1e-9), "{p:?} vs {q:?}");
        }
    }

    #[test]
    fn split_halves_trace_the_curve(c in curve(1..=5), t in 0.0..=1.0f64, s in 0.0..=1.0f64) {
        let (left, right) = c.split(t);
        prop_assert_eq!(left.degree(), c.degree());
        prop_assert_eq!(right.degree(), c.degree());
        prop_assert!(close(left.eval(s), c.eval(s * t), 1e-12));
        prop_assert!(close(right.eval(s), c.eval(t + s * (1.0 - t)), 1e-12));
    }

    #[test]
    fn reversed_is_an_involution(c in curve(1..=6), t in 0.0..=1.0f64) {
        prop_assert_eq!(c.reversed().reversed(), c.clone());
        prop_assert!(close(c.reversed().eval(t), c.eval(1.0 - t), 1e-12));
    }

    /// The sampler, `sample` and `eval` are the same floating-point computation.
    #[test]
    fn sampler_sample_and_eval_agree_bitwise(c in curve(1..=5), n in 0usize..120) {
        let sampler = BezierSampler::new(c.control().len(), n);
        let mut out = Vec::new();
        sampler.sample_into(c.control(), &mut out);
        prop_assert_eq!(&out, &c.sample(n));
        if n >= 2 {
            for (i, p) in out.iter().enumerate() {
                prop_assert_eq!(*p, c.eval(i as f64 / (n - 1) as f64));
            }
        }
    }

    #[test]
    fn frame_round_trips(p in point(-30.0, 60.0), q in point(-0.5, 1.5)) {
        let roi = Roi::default();
        prop_assert!(close(roi.to_metres(roi.to_normalised(p)), p, 1e-12));
        prop_assert!(close(roi.pixel_to_normalised(roi.normalised_to_pixel(q)), q, 1e-15));
        prop_assert!(close(roi.to_normalised(roi.to_metres(q)), q, 1e-15));
        prop_assert!(close(roi.pixel_to_metres(roi.metres_to_pixel(p)), p, 1e-12));
    }

    #[test]
    fn frame_round_trips_other_rois(
        x_min in -40.0..0.0f64,
        z_min in 0.0..5.0f64,
        cols in 1usize..300,
        rows in 1usize..300,
        res in 0.05..1.0f64,
        q in point(0.0, 1.0),
    ) {
        let roi = Roi {
            x_min,
            x_max: x_min + cols as f64 * res,
            z_min,
            z_max: z_min + rows as f64 * res,
            resolution: res,
        };
        prop_assert!(roi.validate().is_ok());
        prop_assert_eq!((roi.rows(), roi.cols()), (rows, cols));
        prop_assert!(close(roi.to_normalised(roi.to_metres(q)), q, 1e-12));
        prop_assert!(close(roi.pixel_to_normalised(roi.normalised_to_pixel(q)), q, 1e-15));
    }

    /// A point's cell centre is within half a cell of it, and the strips the reference
    /// rounding leaves out are exactly the far and right half-cells.
    #[test]
    fn cell_of_is_nearest_cell_centre(x in -25.0..=25.0f64, z in 1.0..=50.0f64) {
        let roi = Roi::default();
        match roi.cell_of([x, z]) {
            Some((row, col)) => {
                prop_assert!(row < 196 && col < 200);
                let c = roi.cell_center(row, col);
                prop_assert!((c[0] - x).abs() <= 0.125 + 1e-12);
                prop_assert!((c[1] - z).abs() <= 0.125 + 1e-12);
            }
            None => prop_assert!(x >= 24.875 - 1e-12 || z >= 49.875 - 1e-12),
        }
    }

    #[test]
    fn box_corners_round_trip(b in bev_box(), shift in 0usize..4, flip in any::<bool>()) {
        prop_assert!((0.0..PI).contains(&b.yaw) && b.length >= b.width);
        let corners = b.corners();
        prop_assert!(signed_area(&corners) > 0.0);
        prop_assert!((signed_area(&corners) - b.area()).abs() < 1e-9 * b.area().max(1.0));
        let mut q = corners;
        q.rotate_left(shift);
        if flip {
            q.reverse();
        }
        let f = BevBox::from_corners(&q).expect("rectangle");
        prop_assert!(close(f.center, b.center, 1e-9));
        prop_assert!((f.length - b.length).abs() < 1e-9);
        prop_assert!((f.width - b.width).abs() < 1e-9);
        prop_assert!((0.0..PI).contains(&f.yaw));
        // Squares have no distinguished long side: compare the corner sets instead.
        if b.length > 1.001 * b.width {
            prop_assert!(yaw_gap(f.yaw, b.yaw) < 1e-9, "{} vs {}", f.yaw, b.yaw);
        }
        for c in f.corners() {
            prop_assert!(corners.iter().any(|d| close(c, *d, 1e-9)));
        }
    }

    #[test]
    fn box_iou_basic_properties(a in bev_box(), b in bev_box()) {
        let ab = box_iou(&a, &b);
        let ba = box_iou(&b, &a);
        prop_assert!((0.0..=1.0).contains(&ab));
        prop_assert!((ab - ba).abs() < 1e-12, "{ab} vs {ba}");
        prop_assert!((box_iou(&a, &a) - 1.0).abs() < 1e-9);
        let far = BevBox { center: [a.center[0] + 100.0, a.center[1]], ..a };
        prop_assert_eq!(box_iou(&a, &far), 0.0);
    }
}

/// Whether `p` lies in the box (its local frame test).
fn in_box(b: &BevBox, p: Point) -> bool {
    let [dx, dz] = b.direction();
    let (rx, rz) = (p[0] - b.center[0], p[1] - b.center[1]);
    (rx * dx + rz * dz).abs() <= b.length / 2.0 && (-rx * dz + rz * dx).abs() <= b.width / 2.0
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// The polygon IoU agrees with a brute-force estimate on a fine grid of sample points.
    #[test]
    fn box_iou_matches_grid_estimate(
        a in bev_box(),
        offset in point(-3.0, 3.0),
        l in 0.5..8.0f64,
        ratio in 0.2..1.0f64,
        yaw in 0.0..PI,
    ) {
        let b = BevBox::new([a.center[0] + offset[0], a.center[1] + offset[1]], l, l * ratio, yaw);
        let pts: Vec<Point> = a.corners().into_iter().chain(b.corners()).collect();
        let (x0, x1) = pts.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| (lo.min(p[0]), hi.max(p[0])));
        let (z0, z1) = pts.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| (lo.min(p[1]), hi.max(p[1])));
        let n = 160;
        let (mut inter, mut union) = (0usize, 0usize);
        for i in 0..n {
            for j in 0..n {
                let p = [
                    x0 + (i as f64 + 0.5) / n as f64 * (x1 - x0),
                    z0 + (j as f64 + 0.5) / n as f64 * (z1 - z0),
                ];
                let (ia, ib) = (in_box(&a, p), in_box(&b, p));
                inter += usize::from(ia && ib);
                union += usize::from(ia || ib);
            }
        }
        let estimate = inter as f64 / union.max(1) as f64;
        let iou = box_iou(&a, &b);
        prop_assert!((iou - estimate).abs() < 0.03, "iou {iou} vs grid {estimate}");
    }
}

/// A random box in pixel coordinates on a 60 x 70 grid, partly outside at times.
fn pixel_box() -> impl Strategy<Value = [Point; 4]> {
    (point(-10.0, 75.0), 0.5..40.0f64, 0.1..1.0f64, 0.0..PI)
        .prop_map(|(c, l, ratio, yaw)| BevBox::new(c, l, l * ratio, yaw).corners())
}

proptest! {
    #[test]
    fn spans_agree_with_masks(a in pixel_box(), b in pixel_box()) {
        let (rows, cols) = (60, 70);
        let sa = rasterise_convex(&a, rows, cols);
        let sb = rasterise_convex(&b, rows, cols);
        let ma = Mask::from_spans(rows, cols, &sa);
        let mb = Mask::from_spans(rows, cols, &sb);
        prop_assert_eq!(sa.area(), ma.count());
        prop_assert_eq!(sa.intersection_area(&sb), ma.and_count(&mb));
        prop_assert_eq!(sa.intersection_area(&sb), sb.intersection_area(&sa));
        prop_assert_eq!(sa.count_in(&mb), ma.and_count(&mb));
        let mut mu = ma.clone();
        mu.or_assign(&mb);
        prop_assert_eq!(sa.union_area(&sb), mu.count());
        for r in 0..rows {
            for c in 0..cols {
                prop_assert_eq!(sa.contains(r, c), ma.get(r, c));
            }
        }
        // Runs are sorted, disjoint and non-adjacent within a row.
        let runs: Vec<_> = sa.iter().collect();
        for w in runs.windows(2) {
            prop_assert!(w[0].0 < w[1].0 || (w[0].0 == w[1].0 && w[0].2 + 1 < w[1].1));
        }
    }

    /// Every pixel well inside the rounded polygon is covered, and nothing is covered
    /// outside the bounding box of the rounded vertices.
    #[test]
    fn raster_covers_interior_and_stays_in_bbox(a in pixel_box()) {
        let (rows, cols) = (60, 70);
        let s = rasterise_convex(&a, rows, cols);
        let v: Vec<Point> = a.iter().map(|p| [p[0].round_ties_even(), p[1].round_ties_even()]).collect();
        let orient = signed_area(&v).signum();
        let (x0, x1) = v.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| (lo.min(p[0]), hi.max(p[0])));
        let (y0, y1) = v.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| (lo.min(p[1]), hi.max(p[1])));
        for r in 0..rows {
            for c in 0..cols {
                let p = [c as f64, r as f64];
                let inside = orient != 0.0 && (0..4).all(|k| {
                    let (e0, e1) = (v[k], v[(k + 1) % 4]);
                    let cross = (e1[0] - e0[0]) * (p[1] - e0[1]) - (e1[1] - e0[1]) * (p[0] - e0[0]);
                    let len = distance(e0, e1);
                    orient * cross > 0.01 * len
                });
                if inside {
                    prop_assert!(s.contains(r, c), "interior pixel ({r}, {c}) missing");
                }
                if s.contains(r, c) {
                    prop_assert!(p[0] >= x0 && p[0] <= x1 && p[1] >= y0 && p[1] <= y1);
                }
            }
        }
    }

    #[test]
    fn frechet_properties(a in polyline(30), b in polyline(30)) {
        let f = discrete_frechet(&a, &b);
        prop_assert_eq!(f, discrete_frechet(&b, &a));
        let ends = distance(a[0], b[0]).max(distance(a[a.len() - 1], b[b.len() - 1]));
        prop_assert!(f >= ends);
        prop_assert_eq!(discrete_frechet(&a, &a), 0.0);
        // Bounded by the largest pairwise distance.
        let max_pair = a.iter().flat_map(|p| b.iter().map(move |q| distance(*p, *q))).fold(0.0, f64::max);
        prop_assert!(f <= max_pair);
        // At least the directed chamfer's mean in either direction.
        prop_assert!(f >= geom::directed_chamfer(&a, &b) - 1e-12);
    }

    #[test]
    fn chamfer_properties(a in polyline(30), b in polyline(30)) {
        prop_assert_eq!(chamfer(&a, &b), chamfer(&b, &a));
        prop_assert!(chamfer(&a, &b) >= 0.0);
        prop_assert_eq!(chamfer(&a, &a), 0.0);
    }
}
