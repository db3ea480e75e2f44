//! Distances between points and polylines.
//!
//! Point distances are Euclidean, computed as `sqrt(dx * dx + dy * dy)` (scipy's `cdist`
//! `'euclidean'`), which is exactly symmetric in its arguments.

use crate::Point;

/// Euclidean distance `sqrt((a0 - b0)^2 + (a1 - b1)^2)`.
#[inline]
pub fn distance(a: Point, b: Point) -> f64 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    (dx * dx + dy * dy).sqrt()
}

/// The discrete Fréchet distance between two polylines (Eiter & Mannila 1994): the smallest
/// over monotone couplings of the largest coupled point distance.
///
/// O(n m) time and O(min(n, m)) memory. `f64::INFINITY` if either polyline is empty.
/// Exactly symmetric.
pub fn discrete_frechet(a: &[Point], b: &[Point]) -> f64 {
    if a.is_empty() || b.is_empty() {
        return f64::INFINITY;
    }
    // Keep one row over the shorter polyline; the coupling is symmetric, so the roles of
    // `a` and `b` can be swapped without changing the result.
    let (long, short) = if a.len() >= b.len() { (a, b) } else { (b, a) };
    let mut row = vec![0.0_f64; short.len()];
    for (i, &p) in long.iter().enumerate() {
        let mut diag = 0.0; // row[j - 1] of the previous row
        for (j, &q) in short.iter().enumerate() {
            let d = distance(p, q);
            let up = row[j]; // (i - 1, j)
            let value = match (i, j) {
                (0, 0) => d,
                (0, _) => d.max(row[j - 1]),
                (_, 0) => d.max(up),
                _ => d.max(up.min(diag).min(row[j - 1])),
            };
            diag = up;
            row[j] = value;
        }
    }
    row[short.len() - 1]
}

/// Mean over the points of `a` of the distance to the nearest point of `b`.
/// 0 if `a` is empty; `f64::INFINITY` if only `b` is.
pub fn directed_chamfer(a: &[Point], b: &[Point]) -> f64 {
    if a.is_empty() {
        return 0.0;
    }
    if b.is_empty() {
        return f64::INFINITY;
    }
    let total: f64 = a
        .iter()
        .map(|&p| {
            b.iter()
                .map(|&q| distance(p, q))
                .fold(f64::INFINITY, f64::min)
        })
        .sum();
    total / a.len() as f64
}

/// The symmetric chamfer distance `(directed(a, b) + directed(b, a)) / 2`.
pub fn chamfer(a: &[Point], b: &[Point]) -> f64 {
    (directed_chamfer(a, b) + directed_chamfer(b, a)) / 2.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distance_hand_values() {
        assert_eq!(distance([0.0, 0.0], [3.0, 4.0]), 5.0);
        assert_eq!(distance([1.0, 1.0], [1.0, 1.0]), 0.0);
    }

    #[test]
    fn frechet_hand_values() {
        let a = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]];
        let b = [[0.0, 1.0], [1.0, 1.0], [2.0, 1.0]];
        assert_eq!(discrete_frechet(&a, &b), 1.0);
        assert_eq!(discrete_frechet(&a, &a), 0.0);
        // Reversed direction: the ends must be coupled, distance 2.
        let r = [[2.0, 0.0], [1.0, 0.0], [0.0, 0.0]];
        assert_eq!(discrete_frechet(&a, &r), 2.0);
        // Different lengths: a single point against a segment -> farthest point.
        assert_eq!(
            discrete_frechet(&[[0.0, 0.0]], &[[0.0, 3.0], [4.0, 0.0]]),
            4.0
        );
        // Classic: the coupling may linger on a point.
        let p = [[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [2.0, 0.0]];
        assert_eq!(discrete_frechet(&p, &a), 0.0);
        assert_eq!(discrete_frechet(&[], &a), f64::INFINITY);
        assert_eq!(discrete_frechet(&a, &[]), f64::INFINITY);
    }

    #[test]
    fn frechet_not_hausdorff() {
        // Same point sets, different order: Hausdorff 0 but Fréchet positive.
        let a = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]];
        let b = [[0.0, 0.0], [2.0, 0.0], [1.0, 0.0]];
        assert_eq!(discrete_frechet(&a, &b), 1.0);
    }

    #[test]
    fn chamfer_hand_values() {
        let a = [[0.0, 0.0], [2.0, 0.0]];
        let b = [[0.0, 1.0]];
        // a -> b: (1 + sqrt 5) / 2; b -> a: 1.
        let ab = (1.0 + 5f64.sqrt()) / 2.0;
        assert!((directed_chamfer(&a, &b) - ab).abs() < 1e-15);
        assert_eq!(directed_chamfer(&b, &a), 1.0);
        assert!((chamfer(&a, &b) - (ab + 1.0) / 2.0).abs() < 1e-15);
        assert_eq!(chamfer(&a, &b), chamfer(&b, &a));
        assert_eq!(directed_chamfer(&[], &a), 0.0);
        assert_eq!(directed_chamfer(&a, &[]), f64::INFINITY);
        assert_eq!(chamfer(&[], &[]), 0.0);
    }
}
