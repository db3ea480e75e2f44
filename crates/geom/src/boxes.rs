//! Objects on the ground plane as 5-parameter boxes (docs/protocol.md §3).
//!
//! A [`BevBox`] is a centre, a length (the long side), a width (the short side) and a yaw in
//! `[0, pi)`: the direction of the long side measured from +x towards +z. A box and the
//! box turned by 180 degrees are the same box, hence the half-open range.
//!
//! Corners are ordered counter-clockwise in the `(x, z)` plane (positive signed area under
//! [`crate::signed_area`]), starting at `centre + (l / 2) dir + (w / 2) normal` with
//! `dir = (cos yaw, sin yaw)` and `normal = (-sin yaw, cos yaw)`.

use std::f64::consts::{FRAC_PI_2, PI};

use crate::{GeomError, Point};

/// Wraps an angle into `[0, pi)` (NaN and infinities give NaN).
pub fn normalise_yaw(yaw: f64) -> f64 {
    let r = yaw.rem_euclid(PI);
    // rem_euclid can round up to exactly pi for tiny negative inputs.
    if r >= PI { 0.0 } else { r }
}

/// A rotated rectangle on the ground: `length >= width`, `yaw` in `[0, pi)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BevBox {
    /// Centre `[x, z]`.
    pub center: Point,
    /// The long side.
    pub length: f64,
    /// The short side.
    pub width: f64,
    /// Direction of the long side in `[0, pi)`, from +x towards +z.
    pub yaw: f64,
}

impl BevBox {
    /// A normalised box: negative sizes are made positive; if `width > length` the two are
    /// swapped and the yaw turned by `pi / 2`; the yaw is wrapped into `[0, pi)`.
    pub fn new(center: Point, length: f64, width: f64, yaw: f64) -> Self {
        let (mut length, mut width, mut yaw) = (length.abs(), width.abs(), yaw);
        if width > length {
            std::mem::swap(&mut length, &mut width);
            yaw += FRAC_PI_2;
        }
        Self {
            center,
            length,
            width,
            yaw: normalise_yaw(yaw),
        }
    }

    /// The unit direction of the long side, `(cos yaw, sin yaw)`.
    pub fn direction(&self) -> Point {
        let (s, c) = self.yaw.sin_cos();
        [c, s]
    }

    /// The four corners, counter-clockwise in `(x, z)`, starting at
    /// `centre + (l / 2) dir + (w / 2) normal` (see the [module docs](self)).
    pub fn corners(&self) -> [Point; 4] {
        let [dx, dz] = self.direction();
        let (hl, hw) = (self.length / 2.0, self.width / 2.0);
        let d = [hl * dx, hl * dz];
        let n = [-hw * dz, hw * dx];
        let [cx, cz] = self.center;
        [
            [cx + d[0] + n[0], cz + d[1] + n[1]],
            [cx - d[0] + n[0], cz - d[1] + n[1]],
            [cx - d[0] - n[0], cz - d[1] - n[1]],
            [cx + d[0] - n[0], cz + d[1] - n[1]],
        ]
    }

    /// Fits a box to four corners of a rectangle-ish quad given in any order (e.g. the
    /// nuScenes bottom corners, clockwise or counter-clockwise): the corners are sorted by
    /// angle around their mean (the centre), the two pairs of opposite sides are averaged
    /// for the side lengths and directions, and the longer pair gives length and yaw.
    /// Round-trips with [`BevBox::corners`].
    ///
    /// # Errors
    /// [`GeomError::NonFinite`] for a NaN or infinite corner, [`GeomError::DegenerateBox`]
    /// if all corners coincide.
    pub fn from_corners(c: &[Point; 4]) -> Result<BevBox, GeomError> {
        if let Some(index) = c
            .iter()
            .position(|p| !(p[0].is_finite() && p[1].is_finite()))
        {
            return Err(GeomError::NonFinite {
                what: "box corner",
                index,
                point: c[index],
            });
        }
        let center = [
            (c[0][0] + c[1][0] + c[2][0] + c[3][0]) / 4.0,
            (c[0][1] + c[1][1] + c[2][1] + c[3][1]) / 4.0,
        ];
        let mut sorted = *c;
        sorted.sort_by(|a, b| {
            let ang = |p: &Point| (p[1] - center[1]).atan2(p[0] - center[0]);
            ang(a).total_cmp(&ang(b))
        });
        let edge = |i: usize| {
            let (a, b) = (sorted[i], sorted[(i + 1) % 4]);
            [b[0] - a[0], b[1] - a[1]]
        };
        let len = |e: Point| e[0].hypot(e[1]);
        let (e0, e1, e2, e3) = (edge(0), edge(1), edge(2), edge(3));
        // Opposite sides point in opposite directions around the quad.
        let side_a = [e0[0] - e2[0], e0[1] - e2[1]];
        let side_b = [e1[0] - e3[0], e1[1] - e3[1]];
        let len_a = (len(e0) + len(e2)) / 2.0;
        let len_b = (len(e1) + len(e3)) / 2.0;
        let (length, width, dir) = if len_a >= len_b {
            (len_a, len_b, side_a)
        } else {
            (len_b, len_a, side_b)
        };
        let has_sides = length > 0.0 && len(dir) > 0.0;
        if !has_sides {
            return Err(GeomError::DegenerateBox(*c));
        }
        let yaw = normalise_yaw(dir[1].atan2(dir[0]));
        Ok(BevBox {
            center,
            length,
            width,
            yaw,
        })
    }

    /// Area `length * width`.
    pub fn area(&self) -> f64 {
        self.length * self.width
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::signed_area;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn normalise_yaw_hand_values() {
        assert_eq!(normalise_yaw(0.0), 0.0);
        assert!(close(normalise_yaw(PI + 0.5), 0.5));
        assert!(close(normalise_yaw(-0.5), PI - 0.5));
        assert_eq!(normalise_yaw(PI), 0.0);
        assert!(close(normalise_yaw(-3.0 * PI + 0.25), 0.25));
        let tiny = normalise_yaw(-1e-300);
        assert!((0.0..PI).contains(&tiny));
        assert!(normalise_yaw(f64::NAN).is_nan());
    }

    #[test]
    fn new_normalises() {
        let b = BevBox::new([1.0, 2.0], 1.9, 4.5, 0.1);
        assert_eq!((b.length, b.width), (4.5, 1.9));
        assert!(close(b.yaw, 0.1 + FRAC_PI_2));
        let b = BevBox::new([0.0, 0.0], -4.0, 2.0, -0.25);
        assert_eq!((b.length, b.width), (4.0, 2.0));
        assert!(close(b.yaw, PI - 0.25));
        assert_eq!(b.area(), 8.0);
    }

    #[test]
    fn corners_hand_values() {
        let b = BevBox::new([10.0, 20.0], 4.0, 2.0, 0.0);
        assert_eq!(
            b.corners(),
            [[12.0, 21.0], [8.0, 21.0], [8.0, 19.0], [12.0, 19.0]]
        );
        assert!(close(signed_area(&b.corners()), 8.0));
        // Yaw pi/2: the long side along +z.
        let b = BevBox::new([0.0, 0.0], 4.0, 2.0, FRAC_PI_2);
        let c = b.corners();
        assert!(close(c[0][0], -1.0) && close(c[0][1], 2.0));
        assert!(signed_area(&c) > 0.0);
    }

    #[test]
    fn from_corners_either_order() {
        let b = BevBox::new([3.0, 14.0], 4.6, 1.9, 1.52);
        let c = b.corners();
        let mut cw = c;
        cw.reverse();
        let crossed = [c[0], c[2], c[1], c[3]];
        for q in [c, cw, crossed, [c[2], c[3], c[0], c[1]]] {
            let f = BevBox::from_corners(&q).expect("rectangle");
            assert!(close(f.center[0], 3.0) && close(f.center[1], 14.0), "{f:?}");
            assert!(close(f.length, 4.6) && close(f.width, 1.9), "{f:?}");
            assert!(close(f.yaw, 1.52), "{f:?}");
        }
    }

    #[test]
    fn from_corners_hand_quad_and_errors() {
        // A 2 x 1 axis-aligned rectangle given clockwise from the origin.
        let q = [[0.0, 0.0], [0.0, 1.0], [2.0, 1.0], [2.0, 0.0]];
        let f = BevBox::from_corners(&q).expect("rectangle");
        assert_eq!(f.center, [1.0, 0.5]);
        assert_eq!((f.length, f.width, f.yaw), (2.0, 1.0, 0.0));
        assert!(matches!(
            BevBox::from_corners(&[[1.0, 1.0]; 4]),
            Err(GeomError::DegenerateBox(_))
        ));
        assert!(matches!(
            BevBox::from_corners(&[[0.0, 0.0], [1.0, f64::NAN], [1.0, 1.0], [0.0, 1.0]]),
            Err(GeomError::NonFinite { index: 1, .. })
        ));
        // A segment (zero width) is still a box.
        let seg = BevBox::from_corners(&[[0.0, 0.0], [0.0, 0.0], [3.0, 0.0], [3.0, 0.0]])
            .expect("segment");
        assert_eq!((seg.length, seg.width, seg.yaw), (3.0, 0.0, 0.0));
    }
}
