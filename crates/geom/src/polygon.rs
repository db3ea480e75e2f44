//! Convex polygons: signed area, Sutherland–Hodgman clipping and intersection over union.
//!
//! Polygons are vertex lists without the closing repeat, in either orientation.

use crate::{BevBox, Point};

/// The shoelace signed area: positive for counter-clockwise vertices in a right-handed
/// frame (`(x, z)` with z up the page), negative for clockwise, 0 for fewer than 3 points.
pub fn signed_area(p: &[Point]) -> f64 {
    if p.len() < 3 {
        return 0.0;
    }
    let mut twice = 0.0;
    let mut prev = p[p.len() - 1];
    for &q in p {
        twice += prev[0] * q[1] - q[0] * prev[1];
        prev = q;
    }
    twice / 2.0
}

/// `(b - a) x (c - a)`: positive if `c` is left of the directed line `a -> b`.
#[inline]
fn cross(a: Point, b: Point, c: Point) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// The part of `subject` inside the convex polygon `clip` (Sutherland–Hodgman).
///
/// Both polygons may have either orientation; the result keeps `subject`'s. `subject` must
/// be convex for the result to be a single polygon (a concave subject gives a polygon with
/// degenerate bridging edges whose area is still right). Points on `clip`'s boundary count
/// as inside. Returns an empty vector if either polygon has fewer than 3 vertices or `clip`
/// has zero area.
pub fn clip_convex(subject: &[Point], clip: &[Point]) -> Vec<Point> {
    if subject.len() < 3 || clip.len() < 3 {
        return Vec::new();
    }
    let area = signed_area(clip);
    if area == 0.0 || area.is_nan() {
        return Vec::new();
    }
    // Orient the clip polygon counter-clockwise: inside is to the left of every edge.
    let orient = if area > 0.0 { 1.0 } else { -1.0 };
    let mut output: Vec<Point> = subject.to_vec();
    let mut input: Vec<Point> = Vec::with_capacity(subject.len() + clip.len());
    let n = clip.len();
    for i in 0..n {
        let (a, b) = (clip[i], clip[(i + 1) % n]);
        std::mem::swap(&mut input, &mut output);
        output.clear();
        let Some(&last) = input.last() else {
            break;
        };
        let side = |p: Point| orient * cross(a, b, p);
        let mut s = last;
        let mut s_side = side(s);
        for &e in &input {
            let e_side = side(e);
            if e_side >= 0.0 {
                if s_side < 0.0 {
                    output.push(intersect(s, e, s_side, e_side));
                }
                output.push(e);
            } else if s_side >= 0.0 {
                output.push(intersect(s, e, s_side, e_side));
            }
            s = e;
            s_side = e_side;
        }
    }
    output
}

/// The point where segment `s -> e` crosses the clip line, from the signed distances.
#[inline]
fn intersect(s: Point, e: Point, s_side: f64, e_side: f64) -> Point {
    let t = s_side / (s_side - e_side);
    [s[0] + t * (e[0] - s[0]), s[1] + t * (e[1] - s[1])]
}

/// Intersection over union of two convex polygons (either orientation), in `[0, 1]`.
/// 0 if either is degenerate (zero or non-finite area).
pub fn convex_iou(a: &[Point], b: &[Point]) -> f64 {
    let area_a = signed_area(a).abs();
    let area_b = signed_area(b).abs();
    if !(area_a > 0.0 && area_b > 0.0 && area_a.is_finite() && area_b.is_finite()) {
        return 0.0;
    }
    let inter = signed_area(&clip_convex(a, b))
        .abs()
        .min(area_a.min(area_b));
    let union = area_a + area_b - inter;
    let has_union = union > 0.0;
    if !has_union {
        return 0.0;
    }
    (inter / union).clamp(0.0, 1.0)
}

/// Intersection over union of two rotated boxes ([`convex_iou`] of their corners).
pub fn box_iou(a: &BevBox, b: &BevBox) -> f64 {
    convex_iou(&a.corners(), &b.corners())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_4;

    fn square(x0: f64, y0: f64, s: f64) -> Vec<Point> {
        vec![[x0, y0], [x0 + s, y0], [x0 + s, y0 + s], [x0, y0 + s]]
    }

    #[test]
    fn signed_area_hand_values() {
        assert_eq!(signed_area(&square(0.0, 0.0, 2.0)), 4.0);
        let mut cw = square(0.0, 0.0, 2.0);
        cw.reverse();
        assert_eq!(signed_area(&cw), -4.0);
        assert_eq!(signed_area(&[[0.0, 0.0], [4.0, 0.0], [0.0, 3.0]]), 6.0);
        assert_eq!(signed_area(&[[0.0, 0.0], [1.0, 1.0]]), 0.0);
    }

    #[test]
    fn clip_hand_values() {
        let a = square(0.0, 0.0, 2.0);
        let b = square(1.0, 1.0, 2.0);
        assert_eq!(signed_area(&clip_convex(&a, &b)), 1.0);
        // Clockwise clip polygon is accepted.
        let mut b_cw = b.clone();
        b_cw.reverse();
        assert_eq!(signed_area(&clip_convex(&a, &b_cw)), 1.0);
        // Clockwise subject keeps its orientation.
        let mut a_cw = a.clone();
        a_cw.reverse();
        assert_eq!(signed_area(&clip_convex(&a_cw, &b)), -1.0);
        // Disjoint.
        assert!(signed_area(&clip_convex(&a, &square(5.0, 5.0, 1.0))).abs() < 1e-15);
        // Contained.
        let inner = square(0.5, 0.5, 1.0);
        assert_eq!(signed_area(&clip_convex(&inner, &a)), 1.0);
        // Degenerate inputs.
        assert!(clip_convex(&a[..2], &b).is_empty());
        assert!(clip_convex(&a, &[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]).is_empty());
    }

    #[test]
    fn iou_hand_values() {
        let a = square(0.0, 0.0, 2.0);
        let b = square(1.0, 1.0, 2.0);
        // 1 / (4 + 4 - 1).
        assert!((convex_iou(&a, &b) - 1.0 / 7.0).abs() < 1e-15);
        assert_eq!(convex_iou(&a, &a), 1.0);
        assert_eq!(convex_iou(&a, &square(3.0, 0.0, 1.0)), 0.0);
        assert_eq!(convex_iou(&a, &a[..2]), 0.0);
        // Touching along an edge: zero.
        assert_eq!(convex_iou(&a, &square(2.0, 0.0, 2.0)), 0.0);
    }

    #[test]
    fn box_iou_rotated_hand_value() {
        // A unit square and the same square turned by 45 degrees about its centre: the
        // intersection is a regular octagon of area 2 (sqrt 2 - 1) = 0.828427...
        let a = BevBox::new([0.0, 0.0], 1.0, 1.0, 0.0);
        let b = BevBox::new([0.0, 0.0], 1.0, 1.0, FRAC_PI_4);
        let inter = 2.0 * (2f64.sqrt() - 1.0);
        let expected = inter / (2.0 - inter);
        assert!((box_iou(&a, &b) - expected).abs() < 1e-12);
        // Half overlap along the long side: 4x2 boxes shifted by 2 -> 4 / 12.
        let c = BevBox::new([0.0, 0.0], 4.0, 2.0, 0.3);
        let d = BevBox::new([2.0 * 0.3f64.cos(), 2.0 * 0.3f64.sin()], 4.0, 2.0, 0.3);
        assert!((box_iou(&c, &d) - 1.0 / 3.0).abs() < 1e-12);
    }
}
