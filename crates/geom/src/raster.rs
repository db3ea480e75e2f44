//! Label rasters on the BEV grid: binary [`Mask`]s, rasterised convex polygons as [`Spans`],
//! and [`rasterise_convex`], which reproduces the reference code's
//! `cv2.fillConvexPoly(mask, np.round(pts).astype(np.int32), 1)`.
//!
//! Grid coordinates: `row` down (row 0 is the far edge), `col` to the right; a pixel
//! position `[x, y]` is `[col, row]`.

use crate::{GeomError, Point};

/// Round half to even, as numpy's `np.round` (the reference code's rounding of vertices and
/// of lane points to cells).
pub fn round_half_even(x: f64) -> f64 {
    x.round_ties_even()
}

/// A binary raster of `rows x cols` cells, row-major, each 0 or 1.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Mask {
    rows: usize,
    cols: usize,
    data: Vec<u8>,
}

impl Mask {
    /// An all-zero mask.
    pub fn new(rows: usize, cols: usize) -> Self {
        Self {
            rows,
            cols,
            data: vec![0; rows * cols],
        }
    }

    /// An all-one mask.
    pub fn full(rows: usize, cols: usize) -> Self {
        Self {
            rows,
            cols,
            data: vec![1; rows * cols],
        }
    }

    /// A mask from row-major cells.
    ///
    /// # Errors
    /// [`GeomError::MaskShape`] if `data.len() != rows * cols`, [`GeomError::MaskValue`] for
    /// a cell that is neither 0 nor 1.
    pub fn from_vec(rows: usize, cols: usize, data: Vec<u8>) -> Result<Self, GeomError> {
        if Some(data.len()) != rows.checked_mul(cols) {
            return Err(GeomError::MaskShape {
                rows,
                cols,
                len: data.len(),
            });
        }
        if let Some(index) = data.iter().position(|&v| v > 1) {
            return Err(GeomError::MaskValue {
                index,
                value: data[index],
            });
        }
        Ok(Self { rows, cols, data })
    }

    /// A mask with exactly the cells of `spans` set (cells outside the mask are ignored).
    pub fn from_spans(rows: usize, cols: usize, spans: &Spans) -> Self {
        let mut m = Self::new(rows, cols);
        m.fill_spans(spans);
        m
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Number of columns.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Whether cell `(row, col)` is set; `false` outside the mask.
    pub fn get(&self, row: usize, col: usize) -> bool {
        row < self.rows && col < self.cols && self.data[row * self.cols + col] != 0
    }

    /// Sets or clears cell `(row, col)`; a cell outside the mask is ignored.
    pub fn set(&mut self, row: usize, col: usize, v: bool) {
        if row < self.rows && col < self.cols {
            self.data[row * self.cols + col] = u8::from(v);
        }
    }

    /// Number of set cells.
    pub fn count(&self) -> usize {
        self.data.iter().map(|&v| usize::from(v)).sum()
    }

    /// The cells, row-major, each 0 or 1.
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    /// Sets every cell that is set in `o` (on the overlapping region if the shapes differ).
    pub fn or_assign(&mut self, o: &Mask) {
        debug_assert_eq!(
            (self.rows, self.cols),
            (o.rows, o.cols),
            "mask shapes differ"
        );
        let (rows, cols) = (self.rows.min(o.rows), self.cols.min(o.cols));
        for r in 0..rows {
            let dst = &mut self.data[r * self.cols..r * self.cols + cols];
            let src = &o.data[r * o.cols..r * o.cols + cols];
            for (d, s) in dst.iter_mut().zip(src) {
                *d |= *s;
            }
        }
    }

    /// Number of cells set in both masks (on the overlapping region if the shapes differ).
    pub fn and_count(&self, o: &Mask) -> usize {
        debug_assert_eq!(
            (self.rows, self.cols),
            (o.rows, o.cols),
            "mask shapes differ"
        );
        let (rows, cols) = (self.rows.min(o.rows), self.cols.min(o.cols));
        (0..rows)
            .map(|r| {
                let a = &self.data[r * self.cols..r * self.cols + cols];
                let b = &o.data[r * o.cols..r * o.cols + cols];
                a.iter()
                    .zip(b)
                    .map(|(x, y)| usize::from(x & y))
                    .sum::<usize>()
            })
            .sum()
    }

    /// Sets every cell of `s` (cells outside the mask are ignored).
    pub fn fill_spans(&mut self, s: &Spans) {
        for (row, c0, c1) in s.iter() {
            let row = row as usize;
            if row >= self.rows || c0 as usize >= self.cols {
                continue;
            }
            let c1 = (c1 as usize).min(self.cols - 1);
            self.data[row * self.cols + c0 as usize..=row * self.cols + c1].fill(1);
        }
    }
}

/// A rasterised convex polygon as inclusive column runs per row: compact, and IoU between two
/// of them costs O(rows).
///
/// Invariant: runs `(row, col_start, col_end)` with `col_start <= col_end`, sorted by row and
/// then column; runs of the same row are disjoint and not adjacent. A convex polygon has one
/// run per row, except where OpenCV's outline leaves a gap, which [`rasterise_convex`]
/// reproduces (rare: a polygon clipped at the grid's edge, see there).
#[derive(Clone, Debug, PartialEq, Eq, Default)]
pub struct Spans {
    runs: Vec<(u32, u32, u32)>,
}

impl Spans {
    /// Number of cells covered.
    pub fn area(&self) -> usize {
        self.runs
            .iter()
            .map(|&(_, a, b)| (b - a) as usize + 1)
            .sum()
    }

    /// Number of cells covered by both.
    pub fn intersection_area(&self, o: &Spans) -> usize {
        let (mut i, mut j, mut total) = (0, 0, 0usize);
        while i < self.runs.len() && j < o.runs.len() {
            let (ra, a0, a1) = self.runs[i];
            let (rb, b0, b1) = o.runs[j];
            if ra != rb {
                if ra < rb {
                    i += 1;
                } else {
                    j += 1;
                }
                continue;
            }
            let (lo, hi) = (a0.max(b0), a1.min(b1));
            if lo <= hi {
                total += (hi - lo) as usize + 1;
            }
            // Advance the run that ends first; the other may overlap the next one.
            if a1 <= b1 {
                i += 1;
            }
            if b1 <= a1 {
                j += 1;
            }
        }
        total
    }

    /// Number of cells covered by either.
    pub fn union_area(&self, o: &Spans) -> usize {
        self.area() + o.area() - self.intersection_area(o)
    }

    /// Whether no cell is covered.
    pub fn is_empty(&self) -> bool {
        self.runs.is_empty()
    }

    /// The runs `(row, col_start, col_end)` (inclusive), by increasing row.
    pub fn iter(&self) -> impl Iterator<Item = (u32, u32, u32)> + '_ {
        self.runs.iter().copied()
    }

    /// Whether cell `(row, col)` is covered.
    pub fn contains(&self, row: usize, col: usize) -> bool {
        let (Ok(row), Ok(col)) = (u32::try_from(row), u32::try_from(col)) else {
            return false;
        };
        // The last run starting at or before (row, col).
        let i = self.runs.partition_point(|&(r, a, _)| (r, a) <= (row, col));
        i > 0 && {
            let (r, _, b) = self.runs[i - 1];
            r == row && col <= b
        }
    }

    /// Number of covered cells that are also set in `mask`.
    pub fn count_in(&self, mask: &Mask) -> usize {
        let mut total = 0;
        for (row, c0, c1) in self.iter() {
            let row = row as usize;
            if row >= mask.rows() || c0 as usize >= mask.cols() {
                continue;
            }
            let c1 = (c1 as usize).min(mask.cols() - 1);
            let start = row * mask.cols();
            total += mask.data()[start + c0 as usize..=start + c1]
                .iter()
                .map(|&v| usize::from(v))
                .sum::<usize>();
        }
        total
    }
}

// ---------------------------------------------------------------------------------------
// Rasterisation, reproducing OpenCV's fillConvexPoly (shift 0, 8-connected, non-AA).
// ---------------------------------------------------------------------------------------

/// Fixed-point fraction bits of OpenCV's polygon filler.
const FRAC_BITS: u32 = 16;
const FIX_HALF: i128 = 1 << (FRAC_BITS - 1);

/// The pixel runs drawn so far, clipped to the grid.
struct Canvas {
    rows: i64,
    cols: i64,
    runs: Vec<(u32, u32, u32)>,
}

impl Canvas {
    fn new(rows: i64, cols: i64) -> Self {
        Self {
            rows,
            cols,
            runs: Vec::new(),
        }
    }

    /// Marks columns `c0..=c1` of row `y`, clipped to the grid.
    fn mark(&mut self, y: i64, c0: i64, c1: i64) {
        if y < 0 || y >= self.rows || c1 < 0 || c0 >= self.cols || c0 > c1 {
            return;
        }
        let (y, c0, c1) = (y as u32, c0.max(0) as u32, c1.min(self.cols - 1) as u32);
        // Consecutive pixels of a shallow segment extend the previous run.
        if let Some(last) = self.runs.last_mut()
            && last.0 == y
            && last.1 <= c0
            && c0 <= last.2.saturating_add(1)
        {
            last.2 = last.2.max(c1);
            return;
        }
        self.runs.push((y, c0, c1));
    }

    /// Sorts and merges overlapping or adjacent runs.
    fn into_spans(mut self) -> Spans {
        self.runs.sort_unstable();
        let mut runs: Vec<(u32, u32, u32)> = Vec::with_capacity(self.runs.len());
        for r in self.runs {
            match runs.last_mut() {
                Some(last) if last.0 == r.0 && r.1 <= last.2.saturating_add(1) => {
                    last.2 = last.2.max(r.2);
                }
                _ => runs.push(r),
            }
        }
        Spans { runs }
    }
}

/// Cohen–Sutherland clipping of an integer segment to `[0, w) x [0, h)` with the integer
/// arithmetic of OpenCV's `clipLine` (products in double, truncated towards zero).
/// `false` if the segment misses the grid.
fn clip_segment(w: i64, h: i64, p1: &mut [i64; 2], p2: &mut [i64; 2]) -> bool {
    let (right, bottom) = (w - 1, h - 1);
    let outcode = |p: &[i64; 2]| {
        u8::from(p[0] < 0)
            | u8::from(p[0] > right) << 1
            | u8::from(p[1] < 0) << 2
            | u8::from(p[1] > bottom) << 3
    };
    let x_code = |p: &[i64; 2]| u8::from(p[0] < 0) | u8::from(p[0] > right) << 1;
    // (a * b) / c in double, truncated: the clipped coordinate offset.
    let offset = |a: i64, b: i64, c: i64| ((a as f64) * (b as f64) / (c as f64)) as i64;
    let (mut c1, mut c2) = (outcode(p1), outcode(p2));
    if c1 & c2 == 0 && (c1 | c2) != 0 {
        if c1 & 12 != 0 {
            let a = if c1 < 8 { 0 } else { bottom };
            p1[0] += offset(a - p1[1], p2[0] - p1[0], p2[1] - p1[1]);
            p1[1] = a;
            c1 = x_code(p1);
        }
        if c2 & 12 != 0 {
            let a = if c2 < 8 { 0 } else { bottom };
            p2[0] += offset(a - p2[1], p2[0] - p1[0], p2[1] - p1[1]);
            p2[1] = a;
            c2 = x_code(p2);
        }
        if c1 & c2 == 0 && (c1 | c2) != 0 {
            if c1 != 0 {
                let a = if c1 == 1 { 0 } else { right };
                p1[1] += offset(a - p1[0], p2[1] - p1[1], p2[0] - p1[0]);
                p1[0] = a;
                c1 = 0;
            }
            if c2 != 0 {
                let a = if c2 == 1 { 0 } else { right };
                p2[1] += offset(a - p2[0], p2[1] - p1[1], p2[0] - p1[0]);
                p2[0] = a;
                c2 = 0;
            }
        }
    }
    (c1 | c2) == 0
}

/// Draws the 8-connected Bresenham segment `a -> b` as OpenCV's `LineIterator` (clipped to
/// the grid, traversed left to right) walks it.
fn draw_segment(acc: &mut Canvas, a: [i64; 2], b: [i64; 2]) {
    let rows = acc.rows;
    let (mut p1, mut p2) = (a, b);
    let outside = |p: &[i64; 2]| p[0] < 0 || p[0] >= acc.cols || p[1] < 0 || p[1] >= rows;
    if (outside(&p1) || outside(&p2)) && !clip_segment(acc.cols, rows, &mut p1, &mut p2) {
        return;
    }
    // Clipping always lands inside the grid; never walk a segment that does not.
    if outside(&p1) || outside(&p2) {
        debug_assert!(false, "clipped segment {p1:?} -> {p2:?} outside the grid");
        return;
    }
    if p2[0] < p1[0] {
        std::mem::swap(&mut p1, &mut p2);
    }
    let dx = p2[0] - p1[0];
    let dy = (p2[1] - p1[1]).abs();
    let y_step = if p2[1] < p1[1] { -1 } else { 1 };
    // The major axis advances every pixel; the minor one when the error term is negative.
    let steep = dy > dx;
    let (major, minor) = if steep { (dy, dx) } else { (dx, dy) };
    let mut err = major - 2 * minor;
    let [mut x, mut y] = p1;
    for _ in 0..=major {
        acc.mark(y, x, x);
        let minor_step = err < 0;
        if minor_step {
            err += 2 * major - 2 * minor;
        } else {
            err -= 2 * minor;
        }
        if steep {
            y += y_step;
            if minor_step {
                x += 1;
            }
        } else {
            x += 1;
            if minor_step {
                y += y_step;
            }
        }
    }
}

/// One side (left or right chain) of the scanline filler.
struct Chain {
    /// Vertex the current edge ends at.
    vertex: usize,
    /// Index step around the polygon: 1 or n - 1.
    step: usize,
    /// Current x in 16.16 fixed point.
    x: i128,
    /// x increment per row, fixed point.
    dx: i128,
    /// Row at which the current edge ends.
    y_end: i64,
}

/// The scanline part of OpenCV's convex filler: walks the two vertex chains down from the
/// topmost vertex with fixed-point edges and fills between them, row by row.
fn scan_fill(acc: &mut Canvas, v: &[[i64; 2]]) {
    let rows = acc.rows;
    let n = v.len();
    if n < 3 {
        return;
    }
    let mut top = 0;
    let (mut xmin, mut xmax, mut ymin, mut ymax) = (v[0][0], v[0][0], v[0][1], v[0][1]);
    for (i, p) in v.iter().enumerate() {
        if p[1] < ymin {
            ymin = p[1];
            top = i;
        }
        ymax = ymax.max(p[1]);
        xmax = xmax.max(p[0]);
        xmin = xmin.min(p[0]);
    }
    if xmax < 0 || ymax < 0 || xmin >= acc.cols || ymin >= rows {
        return;
    }
    let ymax = ymax.min(rows - 1);
    let mut chains = [1, n - 1].map(|step| Chain {
        vertex: top,
        step,
        x: -(1 << FRAC_BITS),
        dx: 0,
        y_end: ymin,
    });
    // OpenCV's budget of edge look-ups: exhausting it ends the fill (at the bottom vertex).
    let mut budget = n as i64;
    let mut y = ymin;
    loop {
        for c in &mut chains {
            if y < c.y_end {
                continue;
            }
            let mut from = c.vertex;
            let mut to = (from + c.step) % n;
            loop {
                let available = budget > 0;
                budget -= 1;
                if !available {
                    break;
                }
                let ty = v[to][1];
                if ty > y {
                    let xs = i128::from(v[from][0]) << FRAC_BITS;
                    let xe = i128::from(v[to][0]) << FRAC_BITS;
                    let dy = i128::from(ty - y);
                    c.y_end = ty;
                    // Rounded slope; Rust's `/` truncates towards zero like C's.
                    c.dx = ((xe - xs) * 2 + dy) / (2 * dy);
                    c.x = xs;
                    c.vertex = to;
                    break;
                }
                from = to;
                to = (to + c.step) % n;
            }
        }
        if budget < 0 {
            break;
        }
        let rows_advanced = if y >= 0 {
            let (l, r) = if chains[0].x > chains[1].x {
                (1, 0)
            } else {
                (0, 1)
            };
            let x1 = (chains[l].x + FIX_HALF) >> FRAC_BITS;
            let x2 = (chains[r].x + FIX_HALF) >> FRAC_BITS;
            let clamp = |x: i128| x.clamp(i128::from(i64::MIN), i128::from(i64::MAX)) as i64;
            acc.mark(y, clamp(x1), clamp(x2));
            1
        } else {
            // Rows above the grid draw nothing: skip to the next edge change or row 0.
            (chains[0].y_end.min(chains[1].y_end).min(0) - y).max(1)
        };
        for c in &mut chains {
            c.x += c.dx * i128::from(rows_advanced);
        }
        y += rows_advanced;
        if y > ymax {
            break;
        }
    }
}

/// The label-grid cells of a metric box as the evaluation rasterises an object
/// (docs/protocol.md §5.6): its corners through [`Roi::metres_to_pixel`] and
/// [`rasterise_convex`] on the `rows x cols` grid of `roi`. The one definition: the
/// evaluation, the refinement net's box renderer and its training targets all use it.
pub fn box_cells(b: &crate::BevBox, roi: &crate::Roi) -> Spans {
    let px: Vec<Point> = b
        .corners()
        .iter()
        .map(|&c| roi.metres_to_pixel(c))
        .collect();
    rasterise_convex(&px, roi.rows(), roi.cols())
}

/// Rasterises a convex polygon given in continuous pixel coordinates `[col, row]` into a
/// `rows x cols` grid, reproducing the reference code's
/// `cv2.fillConvexPoly(mask, np.round(pts).astype(np.int32), 1)`:
///
/// 1. every vertex is rounded half to even (`np.round`) to an integer pixel;
/// 2. the closed outline through the rounded vertices is drawn with 8-connected Bresenham
///    segments, clipped to the grid, as OpenCV's `LineIterator` walks them (boundary pixels
///    are included);
/// 3. the interior is filled scanline by scanline between the two vertex chains that run
///    down from the topmost vertex, with OpenCV's 16.16 fixed-point edge positions (rounded
///    slope per edge, spans from `round(x_left)` to `round(x_right)`); as in OpenCV the
///    bottom row is covered by the outline only.
///
/// The result is the union of both. Usually that is one run per row, but where an edge
/// leaves the grid OpenCV draws the *clipped* segment (whose Bresenham pixels differ from
/// the unclipped edge's), which can leave a one-pixel gap next to the fill; [`Spans`] keeps
/// such gaps, so the output is the same pixel set as OpenCV's.
///
/// Measured against `cv2.fillConvexPoly` of opencv-python-headless 4.5.5 and 5.1.0 on the
/// 196 x 200 grid: 33 000 random car / truck / bus / pedestrian boxes at 0.25 m cells
/// (centres up to 3 m outside the ROI, either vertex order, about 7.3 million cv2 pixels)
/// and 40 000 random convex polygons of 3 to 11 vertices on random grids of up to 60 x 60
/// (large, far outside, and with .5 ties): identical in every pixel. Deviations remain
/// possible only for inputs OpenCV itself leaves undefined: non-convex or self-intersecting
/// vertex orders, and coordinates beyond the `i32` range.
///
/// Non-finite vertices give empty spans (cv2 would see garbage integers); coordinates are
/// clamped to the `i32` range (cv2's `astype(np.int32)`).
pub fn rasterise_convex(pixel_vertices: &[Point], rows: usize, cols: usize) -> Spans {
    if rows == 0 || cols == 0 || pixel_vertices.is_empty() {
        return Spans::default();
    }
    if pixel_vertices
        .iter()
        .any(|p| !(p[0].is_finite() && p[1].is_finite()))
    {
        return Spans::default();
    }
    let to_int = |x: f64| round_half_even(x).clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i64;
    let v: Vec<[i64; 2]> = pixel_vertices
        .iter()
        .map(|p| [to_int(p[0]), to_int(p[1])])
        .collect();
    let (rows_i, cols_i) = (
        i64::try_from(rows).unwrap_or(i64::MAX),
        i64::try_from(cols).unwrap_or(i64::MAX),
    );
    let mut acc = Canvas::new(rows_i, cols_i);
    let mut prev = v[v.len() - 1];
    for &p in &v {
        draw_segment(&mut acc, prev, p);
        prev = p;
    }
    scan_fill(&mut acc, &v);
    acc.into_spans()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute(spans: &Spans, rows: usize, cols: usize) -> Vec<(usize, usize)> {
        let m = Mask::from_spans(rows, cols, spans);
        let mut v = Vec::new();
        for r in 0..rows {
            for c in 0..cols {
                if m.get(r, c) {
                    v.push((r, c));
                }
            }
        }
        v
    }

    #[test]
    fn round_half_even_like_numpy() {
        assert_eq!(round_half_even(0.5), 0.0);
        assert_eq!(round_half_even(1.5), 2.0);
        assert_eq!(round_half_even(2.5), 2.0);
        assert_eq!(round_half_even(-0.5), -0.0);
        assert_eq!(round_half_even(-1.5), -2.0);
        assert_eq!(round_half_even(2.4999), 2.0);
    }

    #[test]
    fn mask_basics() {
        let mut m = Mask::new(2, 3);
        assert_eq!((m.rows(), m.cols(), m.count()), (2, 3, 0));
        m.set(1, 2, true);
        m.set(5, 5, true); // ignored
        assert!(m.get(1, 2) && !m.get(0, 0) && !m.get(9, 9));
        assert_eq!(m.data(), &[0, 0, 0, 0, 0, 1]);
        let f = Mask::full(2, 3);
        assert_eq!(f.count(), 6);
        assert_eq!(m.and_count(&f), 1);
        let mut o = Mask::from_vec(2, 3, vec![1, 0, 0, 0, 0, 0]).expect("valid");
        o.or_assign(&m);
        assert_eq!(o.count(), 2);
        m.set(1, 2, false);
        assert_eq!(m.count(), 0);
    }

    #[test]
    fn mask_from_vec_errors() {
        let e = Mask::from_vec(2, 2, vec![0; 3]).expect_err("shape");
        assert_eq!(e.to_string(), "mask of 2 x 2 needs 4 cells, got 3");
        let e = Mask::from_vec(1, 2, vec![0, 255]).expect_err("value");
        assert!(matches!(
            e,
            GeomError::MaskValue {
                index: 1,
                value: 255
            }
        ));
    }

    #[test]
    fn spans_arithmetic_hand_values() {
        let a = Spans {
            runs: vec![(0, 0, 3), (1, 1, 2), (3, 5, 5)],
        };
        let b = Spans {
            runs: vec![(1, 2, 4), (2, 0, 9), (3, 0, 4)],
        };
        assert_eq!(a.area(), 4 + 2 + 1);
        assert_eq!(b.area(), 3 + 10 + 5);
        assert_eq!(a.intersection_area(&b), 1);
        assert_eq!(a.union_area(&b), 7 + 18 - 1);
        assert!(!a.is_empty() && Spans::default().is_empty());
        assert!(a.contains(0, 3) && !a.contains(0, 4) && !a.contains(2, 1));
        let mut m = Mask::new(4, 4);
        m.fill_spans(&b); // row 2 and 3 clipped to 4 columns
        assert_eq!(m.count(), 2 + 4 + 4);
        assert_eq!(a.count_in(&m), 1);
        assert_eq!(a.iter().count(), 3);
    }

    #[test]
    fn rasterise_axis_aligned_square() {
        // Vertices at pixel corners (1,1)-(4,3): outline and fill cover x 1..=4, y 1..=3.
        let s = rasterise_convex(&[[1.0, 1.0], [4.0, 1.0], [4.0, 3.0], [1.0, 3.0]], 6, 6);
        assert_eq!(
            s.iter().collect::<Vec<_>>(),
            vec![(1, 1, 4), (2, 1, 4), (3, 1, 4)]
        );
        // Rounded half to even: 0.5 -> 0, 3.5 -> 4.
        let s = rasterise_convex(&[[0.5, 0.5], [3.5, 0.5], [3.5, 2.5], [0.5, 2.5]], 6, 6);
        assert_eq!(
            s.iter().collect::<Vec<_>>(),
            vec![(0, 0, 4), (1, 0, 4), (2, 0, 4)]
        );
    }

    #[test]
    fn rasterise_degenerate_inputs() {
        assert!(rasterise_convex(&[], 5, 5).is_empty());
        assert!(rasterise_convex(&[[1.0, 1.0]], 0, 5).is_empty());
        assert!(rasterise_convex(&[[f64::NAN, 1.0], [2.0, 2.0], [0.0, 3.0]], 5, 5).is_empty());
        // A single point and a segment are drawn as their outline.
        assert_eq!(
            rasterise_convex(&[[2.2, 3.4]], 5, 5)
                .iter()
                .collect::<Vec<_>>(),
            vec![(3, 2, 2)]
        );
        assert_eq!(rasterise_convex(&[[0.0, 0.0], [4.0, 4.0]], 5, 5).area(), 5);
        // Entirely outside.
        assert!(rasterise_convex(&[[-9.0, -9.0], [-5.0, -9.0], [-5.0, -5.0]], 5, 5).is_empty());
        // Huge coordinates do not hang or overflow.
        let s = rasterise_convex(
            &[[-1e12, -1e12], [1e12, -1e12], [1e12, 1e12], [-1e12, 1e12]],
            7,
            9,
        );
        assert_eq!(s.area(), 63);
    }

    #[test]
    fn rasterise_triangle_hand_drawn() {
        // Triangle (0,0), (4,0), (0,4): the cells with x + y <= 4 (15 cells).
        let s = rasterise_convex(&[[0.0, 0.0], [4.0, 0.0], [0.0, 4.0]], 6, 6);
        let expected: Vec<_> = (0..5)
            .flat_map(|r| (0..5 - r).map(move |c| (r, c)))
            .collect();
        assert_eq!(brute(&s, 6, 6), expected);
    }

    /// Pixel counts of `cv2.fillConvexPoly(mask, np.round(pts).astype(np.int32), 1)` on a
    /// 196 x 200 mask (opencv-python-headless 4.5.5 and 5.1.0 agree), for boxes given in
    /// metres `(centre, length, width, yaw)` mapped to pixels as the reference code does.
    #[test]
    fn rasterise_matches_cv2_pixel_counts() {
        let cases: [(&str, [Point; 4], usize); 5] = [
            (
                // car (3.5, 14.0), 4.5 x 1.9 m, yaw 1.52
                "car",
                [
                    [110.661871817295, 134.81866566147215],
                    [109.74793108849057, 152.79544825303265],
                    [117.33812818270502, 153.18133433852785],
                    [118.25206891150944, 135.20455174696735],
                ],
                153,
            ),
            (
                // bus (-10, 30), 12 x 2.9 m, yaw 0.4
                "bus",
                [
                    [79.84683747067908, 65.31180601937567],
                    [35.63590975854058, 84.00388645019088],
                    [40.15316252932093, 94.68819398062435],
                    [84.36409024145942, 75.99611354980912],
                ],
                616,
            ),
            (
                // pedestrian (1.2, 6.3), 0.7 x 0.7 m, yaw 0.3
                "pedestrian",
                [
                    [105.72374279544998, 173.04880062589828],
                    [103.04880062589828, 173.87625720455003],
                    [103.87625720455003, 176.5511993741017],
                    [106.55119937410174, 175.72374279544997],
                ],
                17,
            ),
            (
                // truck (-25.5, 20), 7 x 2.5 m, yaw 2.8: half outside on the left
                "truck_left_edge",
                [
                    [-16.86605352014074, 120.02127760116062],
                    [9.516172018581685, 129.40094580552596],
                    [12.866053520140738, 119.9787223988394],
                    [-13.516172018581685, 110.59905419447404],
                ],
                139,
            ),
            (
                // bus (24, 40), 12 x 2.9 m, yaw 0.35: outside on the right
                "bus_right_edge",
                [
                    [216.55613782509548, 26.322090886554378],
                    [171.4662476084213, 42.78118564441601],
                    [175.44386217490452, 53.67790911344562],
                    [220.53375239157867, 37.21881435558399],
                ],
                372,
            ),
        ];
        for (name, vertices, cv2_count) in cases {
            let s = rasterise_convex(&vertices, 196, 200);
            assert_eq!(s.area(), cv2_count, "{name}");
            // Vertex order and orientation do not matter.
            let mut rev = vertices;
            rev.reverse();
            assert_eq!(rasterise_convex(&rev, 196, 200), s, "{name} reversed");
        }
        // The pedestrian's pixels, row by row, as cv2 draws them.
        let (_, ped, _) = cases[2];
        let runs: Vec<_> = rasterise_convex(&ped, 196, 200).iter().collect();
        assert_eq!(
            runs,
            vec![
                (173, 105, 106),
                (174, 103, 106),
                (175, 103, 107),
                (176, 104, 107),
                (177, 104, 105)
            ]
        );
    }

    /// Regression: OpenCV draws the outline of an edge that leaves the grid as the clipped
    /// segment, which leaves one-pixel gaps beside the fill; cv2 gives 420 pixels with
    /// (24, 198) and (25, 196) unset.
    #[test]
    fn rasterise_keeps_cv2_gaps_at_the_grid_edge() {
        let s = rasterise_convex(
            &[[177.0, 48.0], [172.0, 35.0], [221.0, 15.0], [226.0, 28.0]],
            196,
            200,
        );
        assert_eq!(s.area(), 420);
        assert!(s.contains(24, 197) && !s.contains(24, 198) && s.contains(24, 199));
        assert!(s.contains(25, 195) && !s.contains(25, 196) && s.contains(25, 197));
        let row24: Vec<_> = s.iter().filter(|r| r.0 == 24).collect();
        assert_eq!(row24, vec![(24, 196, 197), (24, 199, 199)]);
        let m = Mask::from_spans(196, 200, &s);
        assert_eq!(m.count(), 420);
        assert_eq!(s.count_in(&m), 420);
        assert_eq!(s.intersection_area(&s), 420);
    }

    #[test]
    fn rasterise_clips_to_grid() {
        // A square overlapping the top-left corner.
        let s = rasterise_convex(&[[-3.0, -3.0], [2.0, -3.0], [2.0, 2.0], [-3.0, 2.0]], 4, 4);
        assert_eq!(
            s.iter().collect::<Vec<_>>(),
            vec![(0, 0, 2), (1, 0, 2), (2, 0, 2)]
        );
    }
}
