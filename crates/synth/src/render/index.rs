//! The ground index: a uniform grid of cells (about 4 m) over the world, listing for every
//! cell the surface-polygon edges, the paint primitives and the shadows that touch it, so
//! that a ground pixel tests only a few primitives.
//!
//! Surfaces: for each cell the index keeps the topmost polygon that covers the whole cell
//! (its *base*) and, above it, the polygons whose edges cross the cell (*layers*, top first),
//! each with whether the cell's reference point (near the centre) is inside it and the edges that cross the cell. A point
//! is inside a layer's polygon iff the reference's status flips an odd number of times along
//! the segment reference -> point; only edges crossing the cell can cut that segment, so the test is
//! exact and local.

use geom::Point;

use crate::world::{SurfaceKind, World};

/// A straight piece of paint (or curb): bands along the segment `a -> a + len * dir`.
#[derive(Clone, Debug)]
pub(super) struct Prim {
    /// Start point (world metres).
    pub a: Point,
    /// Unit direction.
    pub dir: Point,
    /// Length (metres).
    pub len: f64,
    /// Arc length of `a` along the whole polyline (for dash patterns).
    pub s0: f64,
    /// Lateral bands `[lo, hi]` of the signed distance (metres, positive to the left of
    /// `dir`); only the first `nbands` count.
    pub bands: [[f64; 2]; 2],
    /// How many of `bands` are used.
    pub nbands: usize,
    /// Dash pattern along the arc length, if any.
    pub pattern: Option<Pattern>,
    /// Paint colour (sRGB levels, lit).
    pub colour: [f32; 3],
    /// Opacity of full coverage.
    pub alpha: f32,
    /// Prims of one group (one polyline) share an id and sit next to each other in a cell's
    /// list; their coverages add up (a partition of unity along the polyline) before the
    /// paint is applied.
    pub group: u32,
    /// The largest `|band|` (metres).
    pub reach: f64,
}

/// The part of a [`Prim`] that the per-pixel rejection test reads, packed for the cache.
#[derive(Clone, Copy, Debug)]
pub(super) struct PrimGeom {
    /// Start point.
    pub a: Point,
    /// Unit direction.
    pub dir: Point,
    /// Length.
    pub len: f64,
    /// The largest `|band|`.
    pub reach: f64,
    /// Group id.
    pub group: u32,
}

/// A periodic pattern along the arc length: paint on `[phase + k * period, phase + k * period
/// + duty)`.
#[derive(Clone, Copy, Debug)]
pub(super) struct Pattern {
    /// Period (metres).
    pub period: f64,
    /// Painted length per period (metres).
    pub duty: f64,
    /// Arc length where a painted piece starts.
    pub phase: f64,
}

/// A soft convex shadow on the ground.
#[derive(Clone, Debug)]
pub(super) struct Shadow {
    /// Edge lines `(nx, ny, c)`, outward unit normal: the signed distance of `p` to the
    /// polygon is about `max(n . p - c)` (exact inside, slightly less near outer corners).
    pub lines: Vec<[f64; 3]>,
    /// Width of the soft edge (metres).
    pub soft: f64,
    /// Darkening at full shadow: the ground is multiplied by `1 - dark`.
    pub dark: f32,
    /// The polygon (for the grid).
    pub polygon: Vec<Point>,
}

impl Shadow {
    /// A shadow for a convex polygon (either orientation, at least three vertices).
    pub(super) fn new(polygon: Vec<Point>, soft: f64, dark: f32) -> Option<Shadow> {
        let area = geom::signed_area(&polygon);
        if polygon.len() < 3 || area.is_nan() || area.abs() <= 1e-9 {
            return None;
        }
        let sign = if area > 0.0 { 1.0 } else { -1.0 };
        let n = polygon.len();
        let mut lines = Vec::with_capacity(n);
        for i in 0..n {
            let (a, b) = (polygon[i], polygon[(i + 1) % n]);
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let len = dx.hypot(dy);
            if len < 1e-9 {
                continue;
            }
            // Outward normal of a counter-clockwise polygon: the edge turned clockwise.
            let (nx, ny) = (sign * dy / len, -sign * dx / len);
            lines.push([nx, ny, nx * a[0] + ny * a[1]]);
        }
        Some(Shadow {
            lines,
            soft,
            dark,
            polygon,
        })
    }

    /// How much of the shadow falls on `p`: 1 well inside, 0 outside the soft edge.
    #[inline]
    pub(super) fn amount(&self, p: Point) -> f32 {
        let mut d = f64::NEG_INFINITY;
        let half = 0.5 * self.soft;
        for l in &self.lines {
            d = d.max(l[0] * p[0] + l[1] * p[1] - l[2]);
            if d >= half {
                return 0.0;
            }
        }
        (0.5 - d / self.soft).clamp(0.0, 1.0) as f32
    }
}

#[derive(Clone, Copy, Debug)]
struct Cell {
    base: SurfaceKind,
    layers: (u32, u32),
    prims: (u32, u32),
    shadows: (u32, u32),
}

#[derive(Clone, Copy, Debug)]
struct Layer {
    kind: SurfaceKind,
    ref_inside: bool,
    edges: (u32, u32),
}

/// Extra reach of a paint primitive into neighbouring cells (metres): far pixels with wide
/// footprints still see faint paint a little beyond its band.
const PAINT_MARGIN: f64 = 0.75;

/// Where a cell's reference point sits, in cells from its corner.
const REF_OFFSET: [f64; 2] = [0.517_3, 0.529_1];

/// The grid index over a world's ground.
pub(super) struct GroundIndex {
    x0: f64,
    y0: f64,
    cell: f64,
    inv_cell: f64,
    nx: usize,
    ny: usize,
    cells: Vec<Cell>,
    layers: Vec<Layer>,
    edges: Vec<[f64; 4]>,
    prim_ids: Vec<u32>,
    /// Paint primitives (markings and curbs).
    pub prims: Vec<Prim>,
    /// Their geometry, packed (same indices).
    pub prim_geom: Vec<PrimGeom>,
    shadow_ids: Vec<u32>,
    /// Shadows on the ground.
    pub shadows: Vec<Shadow>,
    /// The kind of ground outside every surface polygon.
    pub background: SurfaceKind,
}

impl GroundIndex {
    /// Indexes the world's surfaces over the bounding box of the surfaces, the markings and
    /// `extra` points (shadows), with cells of about `cell` metres (larger for huge worlds,
    /// so that the grid stays under about 250 000 cells).
    pub(super) fn new(world: &World, extra: &[Point], cell: f64) -> GroundIndex {
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        let mut grow = |p: Point, r: f64| {
            if p[0].is_finite() && p[1].is_finite() {
                lo = [lo[0].min(p[0] - r), lo[1].min(p[1] - r)];
                hi = [hi[0].max(p[0] + r), hi[1].max(p[1] + r)];
            }
        };
        for s in &world.surfaces {
            for &p in &s.polygon {
                grow(p, 1.0);
            }
        }
        for m in &world.markings {
            for &p in &m.polyline {
                grow(p, m.width + PAINT_MARGIN + 1.0);
            }
        }
        for &p in extra {
            grow(p, 2.0);
        }
        let mut index = GroundIndex {
            x0: 0.0,
            y0: 0.0,
            cell: 1.0,
            inv_cell: 1.0,
            nx: 0,
            ny: 0,
            cells: Vec::new(),
            layers: Vec::new(),
            edges: Vec::new(),
            prim_ids: Vec::new(),
            prims: Vec::new(),
            prim_geom: Vec::new(),
            shadow_ids: Vec::new(),
            shadows: Vec::new(),
            background: world.background,
        };
        if !(lo[0] < hi[0] && lo[1] < hi[1]) {
            return index;
        }
        let (w, h) = (hi[0] - lo[0], hi[1] - lo[1]);
        let cell = cell.max((w * h / 250_000.0).sqrt()).max(0.5);
        index.x0 = lo[0];
        index.y0 = lo[1];
        index.cell = cell;
        index.inv_cell = 1.0 / cell;
        index.nx = (w / cell).ceil() as usize + 1;
        index.ny = (h / cell).ceil() as usize + 1;
        index.cells = vec![
            Cell {
                base: world.background,
                layers: (0, 0),
                prims: (0, 0),
                shadows: (0, 0),
            };
            index.nx * index.ny
        ];
        index.build_surfaces(world);
        index
    }

    /// The cell holding `p`, if inside the grid.
    #[inline]
    pub(super) fn cell_of(&self, p: Point) -> Option<usize> {
        let fx = (p[0] - self.x0) * self.inv_cell;
        let fy = (p[1] - self.y0) * self.inv_cell;
        if fx >= 0.0 && fy >= 0.0 {
            let (ix, iy) = (fx as usize, fy as usize);
            if ix < self.nx && iy < self.ny {
                return Some(iy * self.nx + ix);
            }
        }
        None
    }

    /// The reference point of a cell, whose inside status the layers store: near the
    /// centre, off the round coordinates that polygon edges tend to lie on.
    #[inline]
    fn reference(&self, cell: usize) -> Point {
        let (ix, iy) = (cell % self.nx, cell / self.nx);
        [
            self.x0 + (ix as f64 + REF_OFFSET[0]) * self.cell,
            self.y0 + (iy as f64 + REF_OFFSET[1]) * self.cell,
        ]
    }

    /// The surface at `p` (anywhere).
    pub(super) fn surface(&self, p: Point) -> SurfaceKind {
        match self.cell_of(p) {
            Some(c) => self.surface_in(c, p),
            None => self.background,
        }
    }

    /// The surface at `p`, which lies in `cell`.
    #[inline]
    pub(super) fn surface_in(&self, cell: usize, p: Point) -> SurfaceKind {
        let c = &self.cells[cell];
        if c.layers.0 == c.layers.1 {
            return c.base;
        }
        let reference = self.reference(cell);
        for layer in &self.layers[c.layers.0 as usize..c.layers.1 as usize] {
            let mut inside = layer.ref_inside;
            for e in &self.edges[layer.edges.0 as usize..layer.edges.1 as usize] {
                if crosses(reference, p, e) {
                    inside = !inside;
                }
            }
            if inside {
                return layer.kind;
            }
        }
        c.base
    }

    /// The nearest surface-polygon edge crossing `cell` to `p`, within `max` metres: its
    /// distance and the unit vector from `p` towards it. `None` in cells no edge crosses.
    #[inline]
    pub(super) fn nearest_edge(&self, cell: usize, p: Point, max: f64) -> Option<(f64, Point)> {
        let c = &self.cells[cell];
        if c.layers.0 == c.layers.1 {
            return None;
        }
        let first = self.layers[c.layers.0 as usize].edges.0 as usize;
        let last = self.layers[c.layers.1 as usize - 1].edges.1 as usize;
        let mut best = max * max;
        let mut found: Option<Point> = None;
        for e in &self.edges[first..last] {
            let (dx, dy) = (e[2] - e[0], e[3] - e[1]);
            let len2 = dx * dx + dy * dy;
            let t = if len2 > 0.0 {
                (((p[0] - e[0]) * dx + (p[1] - e[1]) * dy) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let v = [e[0] + t * dx - p[0], e[1] + t * dy - p[1]];
            let d2 = v[0] * v[0] + v[1] * v[1];
            if d2 < best {
                best = d2;
                found = Some(v);
            }
        }
        let v = found?;
        let d = best.sqrt();
        (d > 1e-12).then(|| (d, [v[0] / d, v[1] / d]))
    }

    /// The paint primitives listed in a cell (indices into `prims`, grouped).
    #[inline]
    pub(super) fn prims_in(&self, cell: usize) -> &[u32] {
        let r = self.cells[cell].prims;
        &self.prim_ids[r.0 as usize..r.1 as usize]
    }

    /// The shadows listed in a cell (indices into `shadows`).
    #[inline]
    pub(super) fn shadows_in(&self, cell: usize) -> &[u32] {
        let r = self.cells[cell].shadows;
        &self.shadow_ids[r.0 as usize..r.1 as usize]
    }

    /// The cells overlapping the box `[lo, hi]` (clamped to the grid), as inclusive index
    /// ranges.
    fn cell_range(&self, lo: Point, hi: Point) -> Option<((usize, usize), (usize, usize))> {
        if self.nx == 0 {
            return None;
        }
        let fx0 = ((lo[0] - self.x0) * self.inv_cell).floor();
        let fy0 = ((lo[1] - self.y0) * self.inv_cell).floor();
        let fx1 = ((hi[0] - self.x0) * self.inv_cell).floor();
        let fy1 = ((hi[1] - self.y0) * self.inv_cell).floor();
        let (mx, my) = ((self.nx - 1) as f64, (self.ny - 1) as f64);
        if !(fx1 >= 0.0 && fy1 >= 0.0 && fx0 <= mx && fy0 <= my) {
            return None;
        }
        let c = |v: f64, m: f64| v.clamp(0.0, m) as usize;
        Some(((c(fx0, mx), c(fx1, mx)), (c(fy0, my), c(fy1, my))))
    }

    /// Calls `f` with every cell within `r` of the segment `a -> b` (conservatively: the
    /// segment is cut into pieces of at most half a cell, each piece's box grown by `r`).
    fn segment_cells(&self, a: Point, b: Point, r: f64, mut f: impl FnMut(usize)) {
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        if !len.is_finite() {
            return;
        }
        let pieces = ((len / (0.5 * self.cell)).ceil() as usize).clamp(1, 1 << 20);
        for k in 0..pieces {
            let t0 = k as f64 / pieces as f64;
            let t1 = (k + 1) as f64 / pieces as f64;
            let p = [a[0] + t0 * (b[0] - a[0]), a[1] + t0 * (b[1] - a[1])];
            let q = [a[0] + t1 * (b[0] - a[0]), a[1] + t1 * (b[1] - a[1])];
            let lo = [p[0].min(q[0]) - r, p[1].min(q[1]) - r];
            let hi = [p[0].max(q[0]) + r, p[1].max(q[1]) + r];
            if let Some(((x0, x1), (y0, y1))) = self.cell_range(lo, hi) {
                for iy in y0..=y1 {
                    for ix in x0..=x1 {
                        f(iy * self.nx + ix);
                    }
                }
            }
        }
    }

    fn build_surfaces(&mut self, world: &World) {
        let ncells = self.cells.len();
        let mut base_poly: Vec<i64> = vec![-1; ncells];
        // (cell, polygon, reference inside, edge coordinates) of every cell an edge crosses.
        let mut partial: Vec<(u32, u32, bool, Vec<[f64; 4]>)> = Vec::new();
        let mut touched: Vec<(u32, u32)> = Vec::new();
        let mut stamp: Vec<u32> = vec![u32::MAX; ncells];
        for (pi, surface) in world.surfaces.iter().enumerate() {
            let poly = &surface.polygon;
            let n = poly.len();
            if n < 3 {
                continue;
            }
            touched.clear();
            for i in 0..n {
                let (a, b) = (poly[i], poly[(i + 1) % n]);
                self.segment_cells(a, b, 1e-9, |c| touched.push((c as u32, i as u32)));
            }
            touched.sort_unstable();
            touched.dedup();
            for &(c, _) in &touched {
                stamp[c as usize] = pi as u32;
            }
            // Scanlines through the cell centres: crossings of each row, sorted.
            let (mut ylo, mut yhi) = (f64::INFINITY, f64::NEG_INFINITY);
            for p in poly {
                ylo = ylo.min(p[1]);
                yhi = yhi.max(p[1]);
            }
            let Some((_, (r0, r1))) = self.cell_range([self.x0, ylo], [self.x0, yhi]) else {
                continue;
            };
            let crossings = |y: f64| {
                let mut xs = Vec::new();
                for i in 0..n {
                    let (a, b) = (poly[i], poly[(i + 1) % n]);
                    if (a[1] <= y) != (b[1] <= y) {
                        xs.push(a[0] + (y - a[1]) * (b[0] - a[0]) / (b[1] - a[1]));
                    }
                }
                xs.sort_unstable_by(f64::total_cmp);
                xs
            };
            // Per row: the crossings through the reference points (for partial cells).
            let mut rows: Vec<Vec<f64>> = Vec::with_capacity(r1 - r0 + 1);
            for r in r0..=r1 {
                let xs = crossings(self.y0 + (r as f64 + 0.5) * self.cell);
                // Cells whose centre is inside and that no edge touches: fully covered.
                for pair in xs.chunks_exact(2) {
                    let c0 = ((pair[0] - self.x0) * self.inv_cell - 0.5).ceil().max(0.0);
                    let c1 = ((pair[1] - self.x0) * self.inv_cell - 0.5).ceil() - 1.0;
                    if c1 < c0 {
                        continue;
                    }
                    let c1 = c1.min((self.nx - 1) as f64) as usize;
                    for cx in c0 as usize..=c1 {
                        let c = r * self.nx + cx;
                        if stamp[c] != pi as u32 {
                            base_poly[c] = pi as i64;
                            self.cells[c].base = surface.kind;
                        }
                    }
                }
                rows.push(crossings(self.y0 + (r as f64 + REF_OFFSET[1]) * self.cell));
            }
            // Partial cells: their reference point's status and their edges.
            let mut k = 0;
            while k < touched.len() {
                let c = touched[k].0;
                let mut edges = Vec::new();
                while k < touched.len() && touched[k].0 == c {
                    let i = touched[k].1 as usize;
                    let (a, b) = (poly[i], poly[(i + 1) % n]);
                    edges.push([a[0], a[1], b[0], b[1]]);
                    k += 1;
                }
                let reference = self.reference(c as usize);
                let row = c as usize / self.nx;
                let inside = row >= r0 && row <= r1 && {
                    let xs = &rows[row - r0];
                    xs.partition_point(|&x| x < reference[0]) % 2 == 1
                };
                partial.push((c, pi as u32, inside, edges));
            }
        }
        // Top layer first within each cell; drop layers under the cell's base.
        partial.sort_unstable_by(|a, b| a.0.cmp(&b.0).then(b.1.cmp(&a.1)));
        for (c, pi, inside, edges) in partial {
            if i64::from(pi) <= base_poly[c as usize] {
                continue;
            }
            let start = self.edges.len() as u32;
            self.edges.extend_from_slice(&edges);
            let cell = &mut self.cells[c as usize];
            if cell.layers.0 == cell.layers.1 {
                cell.layers = (self.layers.len() as u32, self.layers.len() as u32);
            }
            self.layers.push(Layer {
                kind: world.surfaces[pi as usize].kind,
                ref_inside: inside,
                edges: (start, self.edges.len() as u32),
            });
            cell.layers.1 = self.layers.len() as u32;
        }
    }

    /// Lists the paint primitives in the cells they reach. Prims must come grouped (all
    /// prims of a group contiguous).
    pub(super) fn set_prims(&mut self, prims: Vec<Prim>) {
        let mut pairs: Vec<(u32, u32)> = Vec::new();
        for (i, p) in prims.iter().enumerate() {
            let b = [p.a[0] + p.len * p.dir[0], p.a[1] + p.len * p.dir[1]];
            self.segment_cells(p.a, b, p.reach + PAINT_MARGIN, |c| {
                pairs.push((c as u32, i as u32));
            });
        }
        pairs.sort_unstable();
        pairs.dedup();
        self.prim_ids = pairs.iter().map(|&(_, i)| i).collect();
        for c in &mut self.cells {
            c.prims = (0, 0);
        }
        let mut k = 0;
        while k < pairs.len() {
            let c = pairs[k].0 as usize;
            let start = k;
            while k < pairs.len() && pairs[k].0 as usize == c {
                k += 1;
            }
            self.cells[c].prims = (start as u32, k as u32);
        }
        self.prim_geom = prims
            .iter()
            .map(|p| PrimGeom {
                a: p.a,
                dir: p.dir,
                len: p.len,
                reach: p.reach,
                group: p.group,
            })
            .collect();
        self.prims = prims;
    }

    /// Lists the shadows in the cells they reach.
    pub(super) fn set_shadows(&mut self, shadows: Vec<Shadow>) {
        let mut pairs: Vec<(u32, u32)> = Vec::new();
        for (i, s) in shadows.iter().enumerate() {
            let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
            for p in &s.polygon {
                lo = [lo[0].min(p[0]), lo[1].min(p[1])];
                hi = [hi[0].max(p[0]), hi[1].max(p[1])];
            }
            let r = s.soft;
            if let Some(((x0, x1), (y0, y1))) =
                self.cell_range([lo[0] - r, lo[1] - r], [hi[0] + r, hi[1] + r])
            {
                for iy in y0..=y1 {
                    for ix in x0..=x1 {
                        pairs.push(((iy * self.nx + ix) as u32, i as u32));
                    }
                }
            }
        }
        pairs.sort_unstable();
        self.shadow_ids = pairs.iter().map(|&(_, i)| i).collect();
        for c in &mut self.cells {
            c.shadows = (0, 0);
        }
        let mut k = 0;
        while k < pairs.len() {
            let c = pairs[k].0 as usize;
            let start = k;
            while k < pairs.len() && pairs[k].0 as usize == c {
                k += 1;
            }
            self.cells[c].shadows = (start as u32, k as u32);
        }
        self.shadows = shadows;
    }
}

/// Whether segment `p -> q` crosses the edge `e = (ax, ay, bx, by)` (half-open rules, so a
/// path through a shared vertex counts once).
#[inline]
fn crosses(p: Point, q: Point, e: &[f64; 4]) -> bool {
    let (a, b) = ([e[0], e[1]], [e[2], e[3]]);
    let side = |u: Point, v: Point, w: Point| {
        (v[0] - u[0]) * (w[1] - u[1]) - (v[1] - u[1]) * (w[0] - u[0]) > 0.0
    };
    side(a, b, p) != side(a, b, q) && side(p, q, a) != side(p, q, b)
}

/// The fraction of a box filter of width `fw` centred at `d` that falls in `[lo, hi]`.
#[inline]
pub(super) fn band_coverage(d: f64, lo: f64, hi: f64, fw: f64) -> f64 {
    let h = 0.5 * fw;
    ((d + h).clamp(lo, hi) - (d - h).clamp(lo, hi)) / fw
}

/// The fraction of a box filter of width `fw` centred at `s` that falls on the painted
/// parts `[k * period, k * period + duty)` of a periodic pattern (exact: the difference of
/// the pattern's integral at the two ends of the filter).
#[inline]
pub(super) fn periodic_coverage(s: f64, period: f64, duty: f64, fw: f64) -> f64 {
    let inv_period = 1.0 / period;
    let integral = |x: f64| {
        let k = super::texture::floor_i64(x * inv_period) as f64;
        k * duty + (x - k * period).clamp(0.0, duty)
    };
    let h = 0.5 * fw;
    ((integral(s + h) - integral(s - h)) / fw).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::Surface;
    use geom::Rng;

    fn world(surfaces: Vec<Surface>) -> World {
        World {
            lanes: vec![],
            markings: vec![],
            surfaces,
            background: SurfaceKind::Grass,
            buildings: vec![],
            objects: vec![],
            left_hand_traffic: false,
            intersections: 0,
        }
    }

    /// Even-odd point in polygon, the slow way.
    fn inside(poly: &[Point], p: Point) -> bool {
        let n = poly.len();
        let mut c = false;
        for i in 0..n {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            if (a[1] <= p[1]) != (b[1] <= p[1]) {
                let x = a[0] + (p[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1]);
                if x < p[0] {
                    c = !c;
                }
            }
        }
        c
    }

    #[test]
    fn surface_lookup_matches_brute_force_on_overlapping_concave_polygons() {
        let l_shape = vec![
            [7.0, 7.0],
            [60.0, 7.0],
            [60.0, 11.0],
            [11.0, 11.0],
            [11.0, 60.0],
            [7.0, 60.0],
        ];
        let road = vec![[-50.0, -7.0], [80.0, -7.0], [80.0, 7.0], [-50.0, 7.0]];
        let diamond = vec![[0.0, -20.0], [20.0, 0.0], [0.0, 20.0], [-20.0, 0.0]];
        // Clockwise, partly over the others.
        let patch = vec![[30.0, 30.0], [30.0, 0.0], [45.0, 0.0], [45.0, 30.0]];
        let surfaces = vec![
            Surface {
                polygon: road,
                kind: SurfaceKind::Asphalt,
            },
            Surface {
                polygon: l_shape,
                kind: SurfaceKind::Sidewalk,
            },
            Surface {
                polygon: diamond,
                kind: SurfaceKind::Sidewalk,
            },
            Surface {
                polygon: patch,
                kind: SurfaceKind::Asphalt,
            },
        ];
        let w = world(surfaces.clone());
        let index = GroundIndex::new(&w, &[], 4.0);
        let mut rng = Rng::new(3);
        for _ in 0..20_000 {
            let p = [rng.range(-60.0, 90.0), rng.range(-30.0, 70.0)];
            let expected = surfaces
                .iter()
                .rev()
                .find(|s| inside(&s.polygon, p))
                .map_or(SurfaceKind::Grass, |s| s.kind);
            assert_eq!(index.surface(p), expected, "at {p:?}");
        }
    }

    #[test]
    fn band_coverage_hand_values_and_partition() {
        assert_eq!(band_coverage(0.0, -0.1, 0.1, 0.01), 1.0);
        assert_eq!(band_coverage(1.0, -0.1, 0.1, 0.01), 0.0);
        // A wide filter sees the band's width over its own.
        assert!((band_coverage(0.0, -0.1, 0.1, 2.0) - 0.1).abs() < 1e-12);
        // Adjacent ranges add up to one.
        for d in [-0.3, 0.0, 0.04, 0.9] {
            let s = band_coverage(d, -1.0, 0.05, 0.2) + band_coverage(d, 0.05, 3.0, 0.2);
            assert!((s - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn periodic_coverage_hand_values() {
        // Dashes of 3 m every 12 m.
        assert_eq!(periodic_coverage(1.5, 12.0, 3.0, 0.1), 1.0);
        assert_eq!(periodic_coverage(7.0, 12.0, 3.0, 0.1), 0.0);
        assert!((periodic_coverage(3.0, 12.0, 3.0, 0.2) - 0.5).abs() < 1e-12);
        assert!((periodic_coverage(-9.0, 12.0, 3.0, 0.2) - 0.5).abs() < 1e-12);
        // Far away the pattern averages to its duty cycle.
        assert!((periodic_coverage(5.0, 12.0, 3.0, 120.0) - 0.25).abs() < 1e-12);
    }

    #[test]
    fn shadow_amount_is_one_inside_and_zero_outside() {
        let s = Shadow::new(
            vec![[0.0, 0.0], [0.0, 2.0], [4.0, 2.0], [4.0, 0.0]],
            0.4,
            0.5,
        )
        .expect("valid polygon");
        assert_eq!(s.amount([2.0, 1.0]), 1.0);
        assert_eq!(s.amount([5.0, 1.0]), 0.0);
        assert!((s.amount([4.0, 1.0]) - 0.5).abs() < 1e-6);
    }
}
