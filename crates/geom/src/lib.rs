//! Pure geometry for bevgraph: no IO, no tensors, `f64` throughout.
//!
//! This crate holds every piece of math that the data pipeline, the evaluation and the
//! visualisation share, so that each convention lives in exactly one place:
//!
//! - [`bezier`]: Bezier curves (evaluation, sampling bit-compatible with the reference code's
//!   numpy, de Casteljau splitting, least-squares fitting) and [`BezierSampler`], the
//!   precomputed-weights hot path of the evaluation.
//! - [`frame`]: the bird's-eye-view region of interest [`Roi`] and the one conversion between
//!   metres `(x, z)`, normalised `(u, v)` and grid cells / pixels (docs/protocol.md §1).
//! - [`camera`]: the pinhole camera [`Pinhole`] and flat-world geometry.
//! - [`boxes`]: objects on the ground as 5-parameter boxes [`BevBox`] and their corners.
//! - [`polygon`]: convex polygon area, clipping and IoU (rotated-box IoU).
//! - [`raster`]: label rasters [`Mask`], rasterised convex polygons [`Spans`] and
//!   [`rasterise_convex`], which reproduces OpenCV's `fillConvexPoly`.
//! - [`distance`](mod@distance): polyline distances (discrete Fréchet, chamfer).
//!
//! Points are `[f64; 2]` ([`Point`]): `[x, z]` in metres, `[u, v]` normalised, or
//! `[col, row]` in pixels, depending on the function (each one says which).
//!
//! # Example
//!
//! Fit a centreline in normalised coordinates, sample it, and rasterise a car:
//!
//! ```
//! use geom::{BevBox, Bezier, Parametrisation, Roi, rasterise_convex};
//!
//! let roi = Roi::default();
//! // Lane points in metres, converted once to normalised (u, v).
//! let metres = [[-1.8, 2.0], [-1.7, 20.0], [-1.5, 41.0]];
//! let points: Vec<_> = metres.iter().map(|&p| roi.to_normalised(p)).collect();
//! let curve = Bezier::fit(&points, 3, Parametrisation::ChordLength)?;
//! assert_eq!(curve.degree(), 2);
//! let samples = curve.sample(100);
//! assert_eq!(samples.len(), 100);
//! assert!((samples[0][0] - points[0][0]).abs() < 1e-12);
//!
//! // A 4.5 m x 1.9 m car 14 m ahead, rasterised into the 196 x 200 label grid.
//! let car = BevBox::new([3.5, 14.0], 4.5, 1.9, 1.52);
//! let pixels = car.corners().map(|c| roi.metres_to_pixel(c));
//! let spans = rasterise_convex(&pixels, roi.rows(), roi.cols());
//! // 4.5 x 1.9 m at 0.25 m cells is about 137 cells, plus the boundary.
//! assert!(spans.area() > 120 && spans.area() < 200);
//! # Ok::<(), geom::GeomError>(())
//! ```

pub mod bezier;
pub mod boxes;
pub mod camera;
pub mod distance;
mod error;
pub mod frame;
pub mod polygon;
pub mod raster;
pub mod rng;

pub use bezier::{Bezier, BezierSampler, Parametrisation, bernstein, binomial};
pub use boxes::{BevBox, normalise_yaw};
pub use camera::{NUSCENES_FRONT, NUSCENES_FRONT_HEIGHT, Pinhole};
pub use distance::{chamfer, directed_chamfer, discrete_frechet, distance};
pub use error::GeomError;
pub use frame::{BevToMap, Roi};
pub use polygon::{box_iou, clip_convex, convex_iou, signed_area};
pub use raster::{Mask, Spans, box_cells, rasterise_convex, round_half_even};
pub use rng::Rng;

/// A 2-D point or vector: `[x, z]` metres, `[u, v]` normalised or `[col, row]` pixels.
pub type Point = [f64; 2];
