//! The crate's error type.

use crate::Point;

/// What can go wrong in the geometry routines. Each message names the input at fault.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum GeomError {
    /// An input had fewer points than the operation needs.
    #[error("{what} needs at least {needed} point(s), got {got}")]
    TooFewPoints {
        /// The operation or input, e.g. "Bezier control polygon".
        what: &'static str,
        /// The minimum number of points.
        needed: usize,
        /// The number of points given.
        got: usize,
    },
    /// A coordinate was NaN or infinite.
    #[error("{what}: point {index} is not finite ({point:?})")]
    NonFinite {
        /// The input at fault.
        what: &'static str,
        /// Index of the offending point in that input.
        index: usize,
        /// The offending point.
        point: Point,
    },
    /// An argument was out of its valid range.
    #[error("invalid argument `{name}`: {reason}")]
    InvalidArgument {
        /// The argument's name.
        name: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// A least-squares Bezier fit had too few distinct curve parameters to determine the
    /// control points (e.g. repeated points under chord-length parametrisation).
    #[error(
        "Bezier fit is rank deficient: {n_control} control points need at least {n_control} \
         distinct curve parameters among the {n_points} points"
    )]
    RankDeficient {
        /// Requested number of control points.
        n_control: usize,
        /// Number of points fitted.
        n_points: usize,
    },
    /// A region of interest is not a valid grid.
    #[error("invalid region of interest: {0}")]
    InvalidRoi(String),
    /// Four corners that do not span a box (all corners (nearly) coincide).
    #[error("degenerate box corners {0:?}: the sides have zero length")]
    DegenerateBox([Point; 4]),
    /// A mask buffer whose length does not match its shape.
    #[error("mask of {rows} x {cols} needs {} cells, got {len}", .rows * .cols)]
    MaskShape {
        /// Rows of the mask.
        rows: usize,
        /// Columns of the mask.
        cols: usize,
        /// Length of the data given.
        len: usize,
    },
    /// A mask cell that is neither 0 nor 1.
    #[error("mask cell {index} has value {value}; mask cells must be 0 or 1")]
    MaskValue {
        /// Row-major index of the cell.
        index: usize,
        /// Its value.
        value: u8,
    },
}
