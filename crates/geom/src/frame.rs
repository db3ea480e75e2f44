//! The bird's-eye-view region of interest and the ONE place that converts between metres,
//! normalised coordinates and grid cells / pixels (docs/protocol.md §1).
//!
//! Three frames:
//!
//! - **metres** `[x, z]`: the camera-aligned BEV plane, x to the right, z forward;
//! - **normalised** `[u, v]`: `u = (x - x_min) / (x_max - x_min)`,
//!   `v = (z_max - z) / (z_max - z_min)`, both in `[0, 1]` inside the ROI; `v = 0` is the far
//!   edge. This is what the network predicts and the metrics use;
//! - **pixels** `[col, row]` (continuous): `[u * cols, v * rows]`, row 0 at the far edge. The
//!   reference code renders boxes by scaling normalised vertices by `(200, 196)` and
//!   rounding, i.e. exactly [`Roi::normalised_to_pixel`] followed by rounding.
//!
//! Grid **cells** `(row, col)` (integers) are the label grid's cells: see [`Roi::cell_of`]
//! for how a metric point is assigned to a cell (the reference code's lane rasterisation,
//! which is not `floor`).

use crate::raster::round_half_even;
use crate::{GeomError, Point};

/// An axis-aligned BEV region of interest in metres with a square grid resolution.
///
/// The default is the paper's: x in [-25, 25] m, z in [1, 50] m, 0.25 m cells: 196 rows x
/// 200 columns.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Roi {
    /// Left edge (metres).
    pub x_min: f64,
    /// Right edge (metres).
    pub x_max: f64,
    /// Near edge (metres).
    pub z_min: f64,
    /// Far edge (metres).
    pub z_max: f64,
    /// Cell size (metres).
    pub resolution: f64,
}

impl Default for Roi {
    fn default() -> Self {
        Self {
            x_min: -25.0,
            x_max: 25.0,
            z_min: 1.0,
            z_max: 50.0,
            resolution: 0.25,
        }
    }
}

impl Roi {
    /// Checks that the ROI is a usable grid: finite values, `x_max > x_min`, `z_max > z_min`,
    /// `resolution > 0`, and both extents a whole number of cells (to a relative 1e-6).
    ///
    /// # Errors
    /// [`GeomError::InvalidRoi`] naming the violated condition.
    pub fn validate(&self) -> Result<(), GeomError> {
        let values = [
            self.x_min,
            self.x_max,
            self.z_min,
            self.z_max,
            self.resolution,
        ];
        if values.iter().any(|v| !v.is_finite()) {
            return Err(GeomError::InvalidRoi(format!(
                "all bounds and the resolution must be finite, got {self:?}"
            )));
        }
        if self.x_max <= self.x_min {
            return Err(GeomError::InvalidRoi(format!(
                "x_max ({}) must exceed x_min ({})",
                self.x_max, self.x_min
            )));
        }
        if self.z_max <= self.z_min {
            return Err(GeomError::InvalidRoi(format!(
                "z_max ({}) must exceed z_min ({})",
                self.z_max, self.z_min
            )));
        }
        if self.resolution <= 0.0 {
            return Err(GeomError::InvalidRoi(format!(
                "resolution must be positive, got {}",
                self.resolution
            )));
        }
        for (name, extent) in [
            ("x", self.x_max - self.x_min),
            ("z", self.z_max - self.z_min),
        ] {
            let cells = extent / self.resolution;
            if cells.round() < 1.0 || (cells - cells.round()).abs() > 1e-6 * cells.max(1.0) {
                return Err(GeomError::InvalidRoi(format!(
                    "the {name} extent ({extent} m) is not a whole number of {} m cells",
                    self.resolution
                )));
            }
        }
        Ok(())
    }

    /// Number of grid rows: the z extent over the resolution, rounded (196 by default).
    pub fn rows(&self) -> usize {
        ((self.z_max - self.z_min) / self.resolution)
            .round()
            .max(0.0) as usize
    }

    /// Number of grid columns: the x extent over the resolution, rounded (200 by default).
    pub fn cols(&self) -> usize {
        ((self.x_max - self.x_min) / self.resolution)
            .round()
            .max(0.0) as usize
    }

    /// The extents in metres, `[x_max - x_min, z_max - z_min]` (`[50, 49]` by default).
    pub fn size(&self) -> [f64; 2] {
        [self.x_max - self.x_min, self.z_max - self.z_min]
    }

    /// Metres `[x, z]` to normalised `[u, v]`: `u = (x - x_min) / (x_max - x_min)`,
    /// `v = (z_max - z) / (z_max - z_min)`.
    pub fn to_normalised(&self, p: Point) -> Point {
        [
            (p[0] - self.x_min) / (self.x_max - self.x_min),
            (self.z_max - p[1]) / (self.z_max - self.z_min),
        ]
    }

    /// Normalised `[u, v]` to metres `[x, z]` (the inverse of [`Roi::to_normalised`]).
    pub fn to_metres(&self, q: Point) -> Point {
        [
            self.x_min + q[0] * (self.x_max - self.x_min),
            self.z_max - q[1] * (self.z_max - self.z_min),
        ]
    }

    /// Normalised `[u, v]` to continuous pixel coordinates `[col, row] = [u * cols, v * rows]`
    /// (the reference code's render convention: vertices scaled by `(200, 196)`).
    pub fn normalised_to_pixel(&self, q: Point) -> Point {
        [q[0] * self.cols() as f64, q[1] * self.rows() as f64]
    }

    /// Continuous pixel coordinates `[col, row]` to normalised `[u, v]`
    /// (`[col / cols, row / rows]`).
    pub fn pixel_to_normalised(&self, px: Point) -> Point {
        [px[0] / self.cols() as f64, px[1] / self.rows() as f64]
    }

    /// Metres to continuous pixel coordinates: [`Roi::to_normalised`] then
    /// [`Roi::normalised_to_pixel`], the same floating-point operations as the reference.
    pub fn metres_to_pixel(&self, p: Point) -> Point {
        self.normalised_to_pixel(self.to_normalised(p))
    }

    /// Continuous pixel coordinates to metres (inverse of [`Roi::metres_to_pixel`]).
    pub fn pixel_to_metres(&self, px: Point) -> Point {
        self.to_metres(self.pixel_to_normalised(px))
    }

    /// The label-grid cell `(row, col)` holding the metric point `p`, or `None` outside.
    ///
    /// # Convention (the reference code's lane rasterisation)
    ///
    /// The reference code (`get_centerlines` in `src/data/nuscenes/utils.py`) writes a lane
    /// point into its label image at `np.round((p - [x_min, z_min]) / resolution)` in a
    /// near-edge-first image, keeps it when both indices are in range, and flips the image
    /// up-down when loading it (`np.flipud` in `nuscenes/dataset.py`). Its visibility mask
    /// (`get_visible_mask`) likewise evaluates cell `(r, c)` at `x_min + c * res`,
    /// `z_min + r * res`. So a cell is centred on a grid *node*, not between nodes:
    ///
    /// - `col = round_half_even((x - x_min) / resolution)`,
    /// - `row = rows - 1 - round_half_even((z - z_min) / resolution)` (row 0 is the far edge),
    /// - `None` when `p` is outside the closed ROI (or not finite) or an index falls outside
    ///   the grid. Hence the half-cell strips `x >= x_max - res / 2` and
    ///   `z >= z_max - res / 2` belong to no cell, and the first column / last row are
    ///   half-cells, exactly as in the reference.
    ///
    /// The reference tests ROI membership with shapely's strict `contains` (in the world
    /// frame); we use the closed ROI, which differs only for points exactly on the ROI's
    /// left or near edge, so that `cell_of(cell_center(row, col)) == Some((row, col))` for
    /// every cell.
    ///
    /// Note that the reference code then uses `[col / cols, row / rows]` as the lane point's
    /// normalised coordinates ([`Roi::cell_to_normalised`]), which is one row (0.25 m)
    /// farther than [`Roi::to_normalised`] of the cell centre.
    pub fn cell_of(&self, p: Point) -> Option<(usize, usize)> {
        if !self.contains(p) {
            return None;
        }
        let c = round_half_even((p[0] - self.x_min) / self.resolution);
        let r = round_half_even((p[1] - self.z_min) / self.resolution);
        let (rows, cols) = (self.rows(), self.cols());
        if !(c >= 0.0 && r >= 0.0 && c < cols as f64 && r < rows as f64) {
            return None;
        }
        Some((rows - 1 - r as usize, c as usize))
    }

    /// The metric centre of cell `(row, col)` under the [`Roi::cell_of`] convention:
    /// `[x_min + col * res, z_min + (rows - 1 - row) * res]`.
    /// Indices beyond the grid extrapolate the same formula.
    pub fn cell_center(&self, row: usize, col: usize) -> Point {
        let r = self.rows() as f64 - 1.0 - row as f64;
        [
            self.x_min + col as f64 * self.resolution,
            self.z_min + r * self.resolution,
        ]
    }

    /// The normalised coordinates the reference code gives a lane point rasterised into
    /// cell `(row, col)`: `[col / cols, row / rows]` (its `np.where(mask) / shape`).
    pub fn cell_to_normalised(&self, row: usize, col: usize) -> Point {
        self.pixel_to_normalised([col as f64, row as f64])
    }

    /// Whether the metric point lies in the closed ROI
    /// `[x_min, x_max] x [z_min, z_max]` (false for NaN).
    pub fn contains(&self, p: Point) -> bool {
        p[0] >= self.x_min && p[0] <= self.x_max && p[1] >= self.z_min && p[1] <= self.z_max
    }
}

/// Where the BEV plane lies in a map: the affine map `[X, Y] = M [x, z, 1]` of BEV metres
/// `[x, z]` onto a dataset's global ground plane (nuScenes' log map, an Argoverse 2 city),
/// X east and Y north, metres. For nuScenes it is the exact inverse of the ground truth's
/// map-plane-to-BEV transform (the camera's x and z axes projected onto the map plane, so
/// not quite a rotation: z distances carry the reference code's `1 / cos(pitch)`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BevToMap(pub [[f64; 3]; 2]);

impl BevToMap {
    /// The map point of the BEV point `p`.
    pub fn point(&self, [x, z]: Point) -> Point {
        let m = &self.0;
        [
            m[0][0] * x + m[0][1] * z + m[0][2],
            m[1][0] * x + m[1][1] * z + m[1][2],
        ]
    }

    /// The map vector of the BEV vector `v` (the linear part only).
    pub fn vector(&self, [x, z]: Point) -> Point {
        let m = &self.0;
        [m[0][0] * x + m[0][1] * z, m[1][0] * x + m[1][1] * z]
    }

    /// Every entry finite and the linear part invertible (it keeps or turns the plane, does
    /// not flatten it).
    pub fn is_valid(&self) -> bool {
        let m = &self.0;
        let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
        m.iter().flatten().all(|v| v.is_finite()) && det.abs() > 1e-9
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_grid() {
        let roi = Roi::default();
        roi.validate().expect("default is valid");
        assert_eq!(roi.rows(), 196);
        assert_eq!(roi.cols(), 200);
        assert_eq!(roi.size(), [50.0, 49.0]);
    }

    #[test]
    fn validate_rejects() {
        let ok = Roi::default();
        for bad in [
            Roi { x_max: -30.0, ..ok },
            Roi { z_min: 50.0, ..ok },
            Roi {
                resolution: 0.0,
                ..ok
            },
            Roi {
                resolution: 0.3,
                ..ok
            },
            Roi {
                x_min: f64::NAN,
                ..ok
            },
        ] {
            let err = bad.validate().expect_err("invalid");
            assert!(err.to_string().starts_with("invalid region of interest"));
        }
    }

    #[test]
    fn normalised_hand_values() {
        let roi = Roi::default();
        assert_eq!(roi.to_normalised([-25.0, 50.0]), [0.0, 0.0]);
        assert_eq!(roi.to_normalised([25.0, 1.0]), [1.0, 1.0]);
        assert_eq!(roi.to_normalised([0.0, 25.5]), [0.5, 0.5]);
        assert_eq!(roi.to_metres([0.5, 0.5]), [0.0, 25.5]);
        assert_eq!(roi.normalised_to_pixel([0.5, 0.5]), [100.0, 98.0]);
        assert_eq!(roi.pixel_to_normalised([100.0, 98.0]), [0.5, 0.5]);
        assert_eq!(roi.metres_to_pixel([0.0, 25.5]), [100.0, 98.0]);
        assert_eq!(roi.pixel_to_metres([100.0, 98.0]), [0.0, 25.5]);
        // 0.01 normalised is about half a metre.
        assert!((roi.to_metres([0.01, 0.0])[0] - (-24.5)).abs() < 1e-12);
    }

    #[test]
    fn cell_of_follows_reference_rounding() {
        let roi = Roi::default();
        // Near-left corner region: col round(0.1 / 0.25) = 0, z = 1.1 -> r = 0 -> row 195.
        assert_eq!(roi.cell_of([-24.9, 1.1]), Some((195, 0)));
        // x = -24.875 -> 0.5 -> half to even -> col 0; x = -24.625 -> 1.5 -> col 2.
        assert_eq!(roi.cell_of([-24.875, 1.0]), Some((195, 0)));
        assert_eq!(roi.cell_of([-24.625, 1.0]), Some((195, 2)));
        // Far strip z >= 49.875 and right strip x >= 24.875 belong to no cell.
        assert_eq!(roi.cell_of([0.0, 49.9]), None);
        assert_eq!(roi.cell_of([24.9, 10.0]), None);
        assert_eq!(roi.cell_of([24.8, 49.8]), Some((0, 199)));
        // Outside the ROI.
        assert_eq!(roi.cell_of([0.0, 0.9]), None);
        assert_eq!(roi.cell_of([-25.1, 10.0]), None);
        assert_eq!(roi.cell_of([f64::NAN, 10.0]), None);
        // Centre of the ROI: x = 0 -> col 100, z = 25.5 -> r = 98 -> row 97.
        assert_eq!(roi.cell_of([0.0, 25.5]), Some((97, 100)));
    }

    #[test]
    fn cell_center_round_trips_every_cell() {
        let roi = Roi::default();
        assert_eq!(roi.cell_center(0, 0), [-25.0, 49.75]);
        assert_eq!(roi.cell_center(195, 199), [24.75, 1.0]);
        for row in 0..roi.rows() {
            for col in 0..roi.cols() {
                assert_eq!(roi.cell_of(roi.cell_center(row, col)), Some((row, col)));
            }
        }
    }

    #[test]
    fn cell_to_normalised_is_reference_lane_point() {
        let roi = Roi::default();
        assert_eq!(roi.cell_to_normalised(98, 100), [0.5, 0.5]);
        // One row farther than the cell centre's own normalised coordinates.
        let centre = roi.to_normalised(roi.cell_center(98, 100));
        assert!((centre[1] * 196.0 - 99.0).abs() < 1e-9);
    }

    #[test]
    fn contains_is_closed() {
        let roi = Roi::default();
        assert!(roi.contains([-25.0, 1.0]));
        assert!(roi.contains([25.0, 50.0]));
        assert!(!roi.contains([25.000001, 10.0]));
        assert!(!roi.contains([0.0, f64::NAN]));
    }

    #[test]
    fn bev_to_map_moves_points_and_turns_vectors() {
        // A camera at (100, 200) facing west (BEV z = map -X), its right (BEV x) = map +Y.
        let m = BevToMap([[0.0, -1.0, 100.0], [1.0, 0.0, 200.0]]);
        assert!(m.is_valid());
        assert_eq!(m.point([0.0, 0.0]), [100.0, 200.0]);
        assert_eq!(m.point([2.0, 10.0]), [90.0, 202.0]);
        assert_eq!(m.vector([2.0, 10.0]), [-10.0, 2.0]);
        assert!(!BevToMap([[1.0, 2.0, 0.0], [2.0, 4.0, 0.0]]).is_valid());
        assert!(!BevToMap([[1.0, 0.0, f64::NAN], [0.0, 1.0, 0.0]]).is_valid());
    }
}
