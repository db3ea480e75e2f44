//! The network's 5 box parameters and their conversion to metric boxes.

use geom::{BevBox, Roi, normalise_yaw};

/// The 5 parameters of [`crate::ObjectOutput::boxes`], in the units the network predicts.
///
/// Convention (ours; the reference code computes corners in the anisotropic normalised
/// frame instead):
/// - `center`: `(u, v)` normalised BEV coordinates ([`Roi::to_normalised`]);
/// - `length` (the long side) and `width` (the short side): metres divided by the ROI's
///   **x extent** (`x_max - x_min`, 50 m by default) — both sides by the same extent, so
///   that a box keeps its shape and heading whatever its orientation;
/// - `yaw`: the heading of the long side in the **metric** frame, radians in `[0, pi)`
///   measured from +x towards +z (as [`BevBox::yaw`] and `scene::Object::yaw`; the network
///   outputs it directly as `sigmoid * pi`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoxParams {
    /// Centre `(u, v)`, normalised.
    pub center: [f64; 2],
    /// Long side over the ROI's x extent.
    pub length: f64,
    /// Short side over the ROI's x extent.
    pub width: f64,
    /// Heading of the long side in `[0, pi)` (metric frame, from +x towards +z).
    pub yaw: f64,
}

impl BoxParams {
    /// From `[u, v, length, width, yaw]` (the order of the network's output).
    pub fn from_array([u, v, length, width, yaw]: [f64; 5]) -> Self {
        BoxParams {
            center: [u, v],
            length,
            width,
            yaw,
        }
    }

    /// `[u, v, length, width, yaw]`.
    pub fn to_array(&self) -> [f64; 5] {
        [
            self.center[0],
            self.center[1],
            self.length,
            self.width,
            self.yaw,
        ]
    }

    /// The metric box: centre by [`Roi::to_metres`], sides times the x extent, normalised
    /// by [`BevBox::new`] (a short side longer than the long side swaps them and turns the
    /// yaw by `pi / 2`; the yaw is wrapped into `[0, pi)`).
    pub fn to_metres(&self, roi: &Roi) -> BevBox {
        let scale = roi.size()[0];
        BevBox::new(
            roi.to_metres(self.center),
            self.length * scale,
            self.width * scale,
            self.yaw,
        )
    }

    /// The parameters of a metric box (the training target of [`BoxParams::to_metres`]).
    pub fn from_metres(b: &BevBox, roi: &Roi) -> Self {
        let scale = roi.size()[0];
        BoxParams {
            center: roi.to_normalised(b.center),
            length: b.length / scale,
            width: b.width / scale,
            yaw: normalise_yaw(b.yaw),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_hand_values() {
        let roi = Roi::default();
        let car = BevBox::new([3.5, 14.0], 4.5, 1.9, 1.52);
        let p = BoxParams::from_metres(&car, &roi);
        assert!((p.length - 0.09).abs() < 1e-12 && (p.width - 0.038).abs() < 1e-12);
        assert!((p.center[0] - 0.57).abs() < 1e-12);
        let back = p.to_metres(&roi);
        for (a, b) in back.corners().iter().zip(car.corners()) {
            assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9);
        }
        assert_eq!(BoxParams::from_array(p.to_array()), p);
        // A "short" side above the long one is the same box turned by pi / 2.
        let swapped = BoxParams::from_array([0.5, 0.5, 0.02, 0.08, 0.1]).to_metres(&roi);
        assert!((swapped.length - 4.0).abs() < 1e-12 && (swapped.width - 1.0).abs() < 1e-12);
        assert!((swapped.yaw - (0.1 + std::f64::consts::FRAC_PI_2)).abs() < 1e-12);
    }
}
