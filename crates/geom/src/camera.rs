//! The pinhole camera and flat-world geometry.
//!
//! Camera frame: x to the right, y down, z forward (metres). Pixels: u to the right, v down.
//! The ground is the plane `y = +camera_height` (below the camera).

use crate::Point;

/// A pinhole camera without skew or distortion, with its image size in pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pinhole {
    /// Horizontal focal length (pixels).
    pub fx: f64,
    /// Vertical focal length (pixels).
    pub fy: f64,
    /// Principal point, horizontal (pixels).
    pub cx: f64,
    /// Principal point, vertical (pixels).
    pub cy: f64,
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
}

/// nuScenes CAM_FRONT's intrinsics (pixels, at its 1600 x 900; its calibration): the camera
/// `bevgraph predict` assumes for an image of unknown camera, scaled to the image.
pub const NUSCENES_FRONT: Pinhole = Pinhole {
    fx: 1266.417,
    fy: 1266.417,
    cx: 816.267,
    cy: 491.507,
    width: 1600,
    height: 900,
};

/// nuScenes CAM_FRONT's height above the ground (metres).
pub const NUSCENES_FRONT_HEIGHT: f64 = 1.51;

impl Pinhole {
    /// Projects a camera-frame point to pixel coordinates `[u, v]`:
    /// `u = x / z * fx + cx`, `v = y / z * fy + cy` (operations in the reference code's
    /// order). `None` if `z <= 0` (or NaN). The pixel may lie outside the image.
    pub fn project(&self, p: [f64; 3]) -> Option<Point> {
        let [x, y, z] = p;
        let in_front = z > 0.0;
        if !in_front {
            return None;
        }
        Some([x / z * self.fx + self.cx, y / z * self.fy + self.cy])
    }

    /// Whether the ground point `(x, z)` lies in the horizontal field of view:
    /// `z > 0` and `x / z * fx + cx` in `[0, width)` (docs/protocol.md §4.3; the reference code's
    /// `get_visible_mask`, same floating-point operations).
    pub fn in_horizontal_fov(&self, x: f64, z: f64) -> bool {
        let in_front = z > 0.0;
        if !in_front {
            return false;
        }
        let u = x / z * self.fx + self.cx;
        u >= 0.0 && u < f64::from(self.width)
    }

    /// The ground point `(x, z)` seen at `pixel` under a flat world: where the ray through
    /// the pixel meets the plane `y = camera_height`. `None` for pixels at or above the
    /// horizon (`v <= cy`), for a non-positive or non-finite camera height, and for
    /// non-finite input.
    pub fn ground_point(&self, pixel: Point, camera_height: f64) -> Option<Point> {
        if !(camera_height > 0.0 && camera_height.is_finite()) {
            return None;
        }
        // Ray direction (a, b, 1) with a = (u - cx) / fx, b = (v - cy) / fy.
        let a = (pixel[0] - self.cx) / self.fx;
        let b = (pixel[1] - self.cy) / self.fy;
        let below_horizon = b > 0.0 && a.is_finite() && b.is_finite();
        if !below_horizon {
            return None;
        }
        let z = camera_height / b;
        let x = a * z;
        (x.is_finite() && z.is_finite()).then_some([x, z])
    }

    /// The camera for its image resized to exactly `w x h` pixels: [`Pinhole::scaled`] by
    /// `w / width` and `h / height`, the size then set to `w x h` (not rounded from the
    /// scale). The same size gives the same camera; a camera of unknown size (0) is taken
    /// as given at `w x h` already (its intrinsics unchanged).
    pub fn resized_to(&self, w: u32, h: u32) -> Pinhole {
        let mut k = if self.width == 0 || self.height == 0 {
            *self
        } else {
            self.scaled(
                f64::from(w) / f64::from(self.width),
                f64::from(h) / f64::from(self.height),
            )
        };
        k.width = w;
        k.height = h;
        k
    }

    /// The camera for the image resized by `sx` horizontally and `sy` vertically: `fx`, `cx`
    /// scaled by `sx`, `fy`, `cy` by `sy` (as the reference code's `load_calib` scales the
    /// rows of K), and the image size scaled and rounded to whole pixels.
    pub fn scaled(&self, sx: f64, sy: f64) -> Pinhole {
        let size = |n: u32, s: f64| {
            let v = (f64::from(n) * s).round();
            if v.is_finite() && v >= 0.0 {
                v.min(f64::from(u32::MAX)) as u32
            } else {
                0
            }
        };
        Pinhole {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: self.cx * sx,
            cy: self.cy * sy,
            width: size(self.width, sx),
            height: size(self.height, sy),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resized_to_an_exact_size() {
        let k = cam();
        assert_eq!(
            k.resized_to(k.width, k.height),
            k,
            "the same size, the same camera"
        );
        let r = k.resized_to(800, 448);
        assert_eq!((r.width, r.height), (800, 448));
        assert_eq!(r.fx, k.fx * 0.5);
        assert_eq!(r.cy, k.cy * 448.0 / 900.0);
        let unknown = Pinhole {
            width: 0,
            height: 0,
            ..k
        };
        let u = unknown.resized_to(640, 480);
        assert_eq!((u.fx, u.cx, u.width, u.height), (k.fx, k.cx, 640, 480));
    }

    fn cam() -> Pinhole {
        Pinhole {
            fx: 1000.0,
            fy: 1000.0,
            cx: 800.0,
            cy: 450.0,
            width: 1600,
            height: 900,
        }
    }

    #[test]
    fn project_hand_values() {
        let c = cam();
        assert_eq!(c.project([0.0, 0.0, 10.0]), Some([800.0, 450.0]));
        assert_eq!(c.project([2.0, 1.5, 10.0]), Some([1000.0, 600.0]));
        assert_eq!(c.project([1.0, 1.0, 0.0]), None);
        assert_eq!(c.project([1.0, 1.0, -3.0]), None);
        assert_eq!(c.project([1.0, 1.0, f64::NAN]), None);
    }

    #[test]
    fn fov_hand_values() {
        let c = cam();
        assert!(c.in_horizontal_fov(0.0, 10.0));
        // u = x / z * 1000 + 800: x = -8 at z = 10 gives u = 0 (inside), x = 8 gives 1600
        // (outside, the interval is half open).
        assert!(c.in_horizontal_fov(-8.0, 10.0));
        assert!(!c.in_horizontal_fov(8.0, 10.0));
        assert!(c.in_horizontal_fov(7.99, 10.0));
        assert!(!c.in_horizontal_fov(0.0, 0.0));
        assert!(!c.in_horizontal_fov(0.0, -1.0));
    }

    #[test]
    fn ground_point_hand_values() {
        let c = cam();
        // v - cy = 100 -> b = 0.1 -> z = 1.5 / 0.1 = 15; u - cx = 200 -> a = 0.2 -> x = 3.
        let g = c.ground_point([1000.0, 550.0], 1.5).expect("below horizon");
        assert!((g[0] - 3.0).abs() < 1e-12 && (g[1] - 15.0).abs() < 1e-12);
        assert_eq!(c.ground_point([800.0, 450.0], 1.5), None);
        assert_eq!(c.ground_point([800.0, 300.0], 1.5), None);
        assert_eq!(c.ground_point([800.0, 600.0], 0.0), None);
        assert_eq!(c.ground_point([f64::NAN, 600.0], 1.5), None);
    }

    #[test]
    fn ground_point_projects_back() {
        let c = cam();
        let h = 1.6;
        let g = c.ground_point([123.0, 777.0], h).expect("below horizon");
        let p = c.project([g[0], h, g[1]]).expect("in front");
        assert!((p[0] - 123.0).abs() < 1e-9 && (p[1] - 777.0).abs() < 1e-9);
    }

    #[test]
    fn scaled_hand_values() {
        let s = cam().scaled(0.5, 448.0 / 900.0);
        assert_eq!(s.fx, 500.0);
        assert_eq!(s.cx, 400.0);
        assert!((s.cy - 224.0).abs() < 1e-12);
        assert_eq!((s.width, s.height), (800, 448));
        assert_eq!(cam().scaled(-1.0, f64::NAN).width, 0);
    }
}
