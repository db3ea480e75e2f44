//! Ground truth from a world, by docs/protocol.md §4 (the reference code's nuScenes pipeline,
//! adapted to our synthetic map): lane graph, objects and the visibility mask of one camera view.
//!
//! # What we follow, and where we had to choose
//!
//! | step | the reference code (nuScenes) | here |
//! | --- | --- | --- |
//! | lane points | map lanes and lane connectors discretised at 0.25 m | every [`MapLane`](synth::world::MapLane), each segment of its polyline cut into equal steps of at most 0.25 m (its points kept) |
//! | near the ego | points with L1 distance `|dx| + |dy| < 100` m from the camera, in the map frame | the same test on the same points |
//! | to the BEV frame | world → ego → camera, keep `(x, z)` | [`CameraRig::ground_to_bev`] (the same arithmetic, with the rotation computed once) |
//! | cells | `round((p - [x_min, z_min]) / res)`, flipped up-down | [`Roi::cell_of`] (the same rounding and flip) |
//! | field of view | the mask `get_visible_mask`, evaluated at the cell's grid node | [`Pinhole::in_horizontal_fov`] at [`Roi::cell_center`] of the point's cell |
//! | visible cells of a lane | the lane's cells in one label image, where a later lane overwrites an earlier one's cells | each lane's own distinct cells (no overwriting: two lanes sharing a cell both keep it) |
//! | dropped lanes | fewer than 10 visible cells | the same; a lane leaving and re-entering the view stays one lane |
//! | fit | `fit_bezier` on the visible cells' normalised indices `(col / 200, row / 196)` in row-major scan order, uniform `t`, then flipped to match the first / last visible cell in travel order | `Bezier::fit` on the visible points themselves (not their cells) in normalised coordinates ([`Roi::to_normalised`]), in travel order, with the chosen [`Parametrisation`] (chord length by default; uniform index is the reference's `t`); travel order makes the orientation start → end without a flip |
//! | control points | clipped to `[0, 1]` | the same, then stored in metres ([`Roi::to_metres`]): the scene format is metric |
//! | incidence | the map's outgoing lanes, restricted to kept lanes | [`MapLane::successors`](synth::world::MapLane::successors), restricted to kept lanes |
//! | objects | kept when a corner lies in the ROI and its cell `(floor(v * 196), floor(u * 200))` is in the FOV mask | the same test on the footprint corners; the box is [`BevBox::from_corners`] of the four corners in the BEV frame |
//! | visibility | the FOV mask, and cells beyond the farthest lidar return on their ray occluded | the FOV mask, minus cells hidden behind an object's footprint (see below) |
//!
//! # The occlusion approximation
//!
//! We have no lidar; instead a cell is **occluded** when the segment from the camera
//! `(0, 0)` to the cell's centre ([`Roi::cell_center`]) passes through an object's BEV
//! footprint before reaching the cell. Objects are thus treated as infinitely tall: a
//! low car hides the whole ground behind it, where a real camera 1.6 m up would see the
//! ground again some way behind a car lower than itself. Cells inside an object's own
//! footprint stay visible (the object itself is seen), unless another object hides them.
//! This is the same ray-based notion as PON's lidar occlusion mask, with the objects as
//! the only obstacles.

use geom::{BevBox, Bezier, Mask, Parametrisation, Pinhole, Point, Roi};
use scene::{Centerline, ClassList, LaneGraph, Object, Scene};

use synth::world::{CameraRig, LaneKind, World};

/// Lanes with fewer visible cells than this are dropped (docs/protocol.md §4.3).
pub const MIN_VISIBLE_CELLS: usize = 10;
/// Map lanes are considered within this L1 distance (metres) of the camera (docs/protocol.md §4.3).
pub const NEAR_DISTANCE: f64 = 100.0;
/// Lane points are resampled at most this far apart (metres), as nuScenes' map lanes.
pub const LANE_RESOLUTION: f64 = 0.25;
/// Control points per lane (the paper's 3).
pub const N_CONTROL: usize = 3;

/// What [`ground_truth`] found, for statistics and checks.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GtStats {
    /// Map lanes with a point within [`NEAR_DISTANCE`] of the camera.
    pub lanes_near: usize,
    /// Lanes in the scene.
    pub lanes_kept: usize,
    /// Lanes with 1 to 9 visible cells (dropped).
    pub lanes_too_few_cells: usize,
    /// Lanes whose fit failed (dropped; should not happen).
    pub lanes_unfitted: usize,
    /// Visible cells of each kept lane, in scene order.
    pub visible_cells: Vec<usize>,
    /// Edges of the scene.
    pub edges: usize,
    /// Kept lanes with two or more kept successors (a lane splitting, or an intersection
    /// entry with several connectors).
    pub forks: usize,
    /// Kept lanes with two or more kept predecessors.
    pub merges: usize,
    /// Kept lanes that are intersection connectors.
    pub connectors: usize,
    /// Intersections with at least one kept connector.
    pub intersections: usize,
    /// Objects in the scene per class, in the class list's order.
    pub objects_per_class: Vec<(String, usize)>,
    /// Objects in ROI ∩ FOV whose class is not in the class list (left out).
    pub objects_unknown_class: usize,
    /// Cells in the horizontal field of view.
    pub fov_cells: usize,
    /// FOV cells occluded by objects.
    pub occluded_cells: usize,
}

impl GtStats {
    /// Whether the scene shows a fork, a merge or an intersection.
    pub(crate) fn has_fork_or_intersection(&self) -> bool {
        self.forks > 0 || self.merges > 0 || self.connectors > 0
    }

    /// Objects in the scene.
    pub fn objects(&self) -> usize {
        self.objects_per_class.iter().map(|(_, n)| n).sum()
    }
}

/// The ground truth of one view.
#[derive(Clone, Debug, PartialEq)]
pub struct GroundTruth {
    /// Lane graph and objects, metres in the camera's BEV frame. The token is empty: the
    /// caller names the sample. `visibility` is `None` (the dataset writer sets it).
    pub scene: Scene,
    /// The visibility mask on the ROI grid (row 0 at the far edge): 1 = visible.
    pub visibility: Mask,
    /// For each lane of the scene, the index of its map lane in [`World::lanes`].
    pub lane_ids: Vec<usize>,
    /// What was found.
    pub stats: GtStats,
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// `CameraRig::ground_to_bev` with the rotation computed once: the same operations, so the
/// same bits.
struct BevTransform {
    r: [[f64; 3]; 3],
    position: Point,
    height: f64,
}

impl BevTransform {
    fn new(rig: &CameraRig) -> Self {
        BevTransform {
            r: rig.rotation(),
            position: rig.position,
            height: rig.height,
        }
    }

    fn apply(&self, p: Point) -> Point {
        let d = [
            p[0] - self.position[0],
            p[1] - self.position[1],
            0.0 - self.height,
        ];
        [dot(self.r[0], d), dot(self.r[2], d)]
    }
}

/// The polyline resampled at equal arc-length steps of at most `step`, ends kept.
pub fn discretise(poly: &[Point], step: f64) -> Vec<Point> {
    if poly.len() < 2 {
        return poly.to_vec();
    }
    let mut out = Vec::with_capacity(poly.len() * 2 + 1);
    out.push(poly[0]);
    for w in poly.windows(2) {
        let (a, b) = (w[0], w[1]);
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        let n = (len / step).ceil() as usize;
        for i in 1..n {
            let f = i as f64 / n as f64;
            out.push([a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])]);
        }
        if n >= 1 {
            out.push(b);
        }
    }
    out
}

/// The horizontal-FOV mask on the ROI grid: cell `(row, col)` is set when its centre is in
/// the camera's horizontal field of view (the reference's `get_visible_mask`).
pub fn fov_mask(roi: &Roi, camera: &Pinhole) -> Mask {
    let (rows, cols) = (roi.rows(), roi.cols());
    let mut m = Mask::new(rows, cols);
    for r in 0..rows {
        for c in 0..cols {
            let [x, z] = roi.cell_center(r, c);
            if camera.in_horizontal_fov(x, z) {
                m.set(r, c, true);
            }
        }
    }
    m
}

/// The reference's cell of an object corner (`np.int64` truncation of the normalised
/// position times the grid size, clipped to the grid); `None` outside the closed ROI.
pub(crate) fn corner_cell(roi: &Roi, p: Point) -> Option<(usize, usize)> {
    if !roi.contains(p) {
        return None;
    }
    let [u, v] = roi.to_normalised(p);
    let row = ((v * roi.rows() as f64) as usize).min(roi.rows() - 1);
    let col = ((u * roi.cols() as f64) as usize).min(roi.cols() - 1);
    Some((row, col))
}

/// A convex polygon as outward half-planes `(n, n · a)`: inside iff `n · p <= c` for all.
fn half_planes(poly: &[Point; 4]) -> [(Point, f64); 4] {
    let ccw = geom::signed_area(poly) >= 0.0;
    let mut out = [([0.0, 0.0], 0.0); 4];
    for i in 0..4 {
        let (a, b) = (poly[i], poly[(i + 1) % 4]);
        let e = [b[0] - a[0], b[1] - a[1]];
        // Outward normal: right of the edge for a counter-clockwise polygon.
        let n = if ccw { [e[1], -e[0]] } else { [-e[1], e[0]] };
        out[i] = (n, n[0] * a[0] + n[1] * a[1]);
    }
    out
}

/// Whether the segment from the origin to `p` meets the polygon, and whether `p` is inside.
fn segment_hits(planes: &[(Point, f64); 4], p: Point) -> (bool, bool) {
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    let mut inside = true;
    for &(n, c) in planes {
        let den = n[0] * p[0] + n[1] * p[1];
        // Along t * p: n · (t p) <= c.
        if den > c {
            inside = false;
        }
        if den == 0.0 {
            if c < 0.0 {
                return (false, false);
            }
        } else if den > 0.0 {
            hi = hi.min(c / den);
        } else {
            lo = lo.max(c / den);
        }
    }
    (lo <= hi, inside)
}

/// Clears the cells of `mask` hidden behind the footprints (BEV corners) of `occluders`;
/// returns how many it cleared.
pub(crate) fn occlude(mask: &mut Mask, roi: &Roi, occluders: &[[Point; 4]]) -> usize {
    let far = [[-1e5, 1e-3], [1e5, 1e-3], [1e5, 1e5], [-1e5, 1e5]];
    let (rows, cols) = (roi.rows(), roi.cols());
    let mut hidden = 0;
    for quad in occluders {
        let front = geom::clip_convex(quad, &far);
        if front.len() < 3 {
            continue;
        }
        let (mut amin, mut amax, mut zmin) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY);
        for q in &front {
            let a = q[0] / q[1];
            amin = amin.min(a);
            amax = amax.max(a);
            zmin = zmin.min(q[1]);
        }
        let planes = half_planes(quad);
        for r in 0..rows {
            let z = roi.cell_center(r, 0)[1];
            if z < zmin - roi.resolution {
                continue;
            }
            let (x0, x1) = (z * amin, z * amax);
            let c0 = ((x0 - roi.x_min) / roi.resolution).floor() - 1.0;
            let c1 = ((x1 - roi.x_min) / roi.resolution).ceil() + 1.0;
            if c1 < 0.0 || c0 >= cols as f64 {
                continue;
            }
            let c0 = c0.max(0.0) as usize;
            let c1 = (c1 as usize).min(cols - 1);
            for c in c0..=c1 {
                if !mask.get(r, c) {
                    continue;
                }
                let p = roi.cell_center(r, c);
                let (hit, inside) = segment_hits(&planes, p);
                if hit && !inside {
                    mask.set(r, c, false);
                    hidden += 1;
                }
            }
        }
    }
    hidden
}

/// The ROI grid and FOV mask of one view, for finding the visible part of each map lane
/// (docs/protocol.md §4.3). Every source (the synthetic world, nuScenes, Argoverse 2) goes
/// through it.
pub struct ViewGrid<'a> {
    roi: &'a Roi,
    fov: &'a Mask,
    /// Per cell, the last lane that counted it (distinct cells per lane).
    stamp: Vec<u32>,
    lane: u32,
    /// The visible points of the current lane (normalised).
    points: Vec<Point>,
}

impl<'a> ViewGrid<'a> {
    /// The grid of `roi` with its field-of-view mask `fov`.
    pub fn new(roi: &'a Roi, fov: &'a Mask) -> Self {
        ViewGrid {
            roi,
            fov,
            stamp: vec![u32::MAX; roi.rows() * roi.cols()],
            lane: 0,
            points: Vec::new(),
        }
    }

    /// The GT centerline of one map lane from its points (BEV frame, metres, travel
    /// order), by docs/protocol.md §4.3-4: its [visible](Self::visible) part, fitted with
    /// [`fit_centerline`]. `None` for a lane with fewer than [`MIN_VISIBLE_CELLS`] visible
    /// cells (counted in `stats.lanes_too_few_cells` when it has some) or whose fit fails
    /// (`stats.lanes_unfitted`); a kept lane's cell count goes to `stats.visible_cells`.
    pub fn centerline(
        &mut self,
        points: impl IntoIterator<Item = Point>,
        fit: Parametrisation,
        stats: &mut GtStats,
    ) -> Option<Centerline> {
        let mut visible = std::mem::take(&mut self.points);
        let cells = self.visible(points, &mut visible);
        let kept = if cells < MIN_VISIBLE_CELLS {
            if cells > 0 {
                stats.lanes_too_few_cells += 1;
            }
            None
        } else if let Some(c) = fit_centerline(&visible, self.roi, fit) {
            stats.visible_cells.push(cells);
            Some(c)
        } else {
            stats.lanes_unfitted += 1;
            None
        };
        self.points = visible;
        kept
    }

    /// The visible part of one lane: of its points (BEV frame, metres, in travel order),
    /// those whose cell ([`Roi::cell_of`]) is in the FOV, as normalised coordinates into
    /// `visible` (cleared first). Returns the number of distinct cells they cover.
    pub fn visible(
        &mut self,
        points: impl IntoIterator<Item = Point>,
        visible: &mut Vec<Point>,
    ) -> usize {
        let lane = self.lane;
        self.lane = self.lane.wrapping_add(1);
        if self.lane == u32::MAX {
            self.stamp.fill(u32::MAX);
            self.lane = 0;
        }
        visible.clear();
        let cols = self.roi.cols();
        let mut cells = 0;
        for b in points {
            let Some((r, c)) = self.roi.cell_of(b) else {
                continue;
            };
            if !self.fov.get(r, c) {
                continue;
            }
            visible.push(self.roi.to_normalised(b));
            let s = &mut self.stamp[r * cols + c];
            if *s != lane {
                *s = lane;
                cells += 1;
            }
        }
        cells
    }
}

/// The GT centerline of a lane's visible points (normalised, travel order): [`N_CONTROL`]
/// control points fitted under `fit`, clipped to `[0, 1]`, stored in metres. `None` when
/// the fit fails.
pub fn fit_centerline(visible: &[Point], roi: &Roi, fit: Parametrisation) -> Option<Centerline> {
    let curve = Bezier::fit(visible, N_CONTROL, fit).ok()?;
    let points = curve
        .clipped(0.0, 1.0)
        .control()
        .iter()
        .map(|&q| roi.to_metres(q))
        .collect();
    Some(Centerline {
        points,
        score: None,
    })
}

/// The incidence of the kept lanes (docs/protocol.md §4.5): `successors[i]` lists the scene indices
/// of the successors of kept lane `i`, `usize::MAX` for a successor that was not kept. Self
/// links and repeats are dropped; edges come in order of `i`, then `j`.
pub fn successor_edges<S, I>(successors: S) -> Vec<[usize; 2]>
where
    S: IntoIterator<Item = I>,
    I: IntoIterator<Item = usize>,
{
    let mut edges = Vec::new();
    let mut succ = Vec::new();
    for (i, list) in successors.into_iter().enumerate() {
        succ.clear();
        succ.extend(list.into_iter().filter(|&j| j != usize::MAX && j != i));
        succ.sort_unstable();
        succ.dedup();
        edges.extend(succ.iter().map(|&j| [i, j]));
    }
    edges
}

/// Sets the graph counts of `stats` (edges, forks, merges) from the scene's `edges`
/// among `lanes` lanes.
pub fn count_graph(edges: &[[usize; 2]], lanes: usize, stats: &mut GtStats) {
    let mut succs = vec![0usize; lanes];
    let mut preds = vec![0usize; lanes];
    for &[i, j] in edges {
        succs[i] += 1;
        preds[j] += 1;
    }
    stats.edges = edges.len();
    stats.forks = succs.iter().filter(|&&s| s >= 2).count();
    stats.merges = preds.iter().filter(|&&p| p >= 2).count();
}

/// Whether an object with these footprint corners (BEV frame) is in view: a corner lies in
/// the ROI and its cell ([`corner_cell`]) is in the FOV (docs/protocol.md §4.6).
pub fn object_in_view(roi: &Roi, fov: &Mask, corners: &[Point; 4]) -> bool {
    corners
        .iter()
        .any(|&c| corner_cell(roi, c).is_some_and(|(r, col)| fov.get(r, col)))
}

/// The scene object of class `class` with these footprint corners (BEV frame); `None` for a
/// degenerate footprint.
pub fn object_from_corners(class: &str, corners: &[Point; 4]) -> Option<Object> {
    let b = BevBox::from_corners(corners).ok()?;
    Some(Object {
        class: class.to_owned(),
        center: b.center,
        length: b.length,
        width: b.width,
        yaw: b.yaw,
        score: None,
    })
}

/// Clears the cells of `mask` that a lidar does not see through (docs/protocol.md §4.7; Roddick and
/// Cipolla's PON labels, which the reference code uses): rays are bins of `x / z` of
/// width `resolution / z_max` (the reference's rounding to the nearest bin); each ray
/// reaches as far as its deepest return among `points` (camera frame, metres); a cell
/// whose centre ([`Roi::cell_center`], as [`fov_mask`]) lies deeper than its ray
/// reaches is occluded. A ray without returns occludes all its cells. Returns how many
/// cells of `mask` it cleared.
pub fn occlude_by_lidar(
    mask: &mut Mask,
    roi: &Roi,
    points: impl IntoIterator<Item = [f64; 3]>,
) -> usize {
    let ray_width = roi.resolution / roi.z_max;
    let offset = roi.x_min / ray_width;
    let rays = ((roi.x_max - roi.x_min) / ray_width) as usize;
    let ray_of = |x: f64, z: f64| geom::round_half_even(x / z / ray_width - offset);
    let mut reach = vec![0.0f64; rays];
    for [x, _, z] in points {
        let r = ray_of(x, z);
        // The reference keeps rays 1 .. rays - 1 and points in front of the camera.
        if z > 0.0 && r > 0.0 && r < rays as f64 {
            let d = &mut reach[r as usize];
            *d = d.max(z);
        }
    }
    let mut hidden = 0;
    for row in 0..roi.rows() {
        for col in 0..roi.cols() {
            if !mask.get(row, col) {
                continue;
            }
            let [x, z] = roi.cell_center(row, col);
            let r = ray_of(x, z);
            let seen = r >= 0.0 && (r as usize) < rays && reach[r as usize] >= z;
            if !seen {
                mask.set(row, col, false);
                hidden += 1;
            }
        }
    }
    hidden
}

/// Margin (metres) added around connector bounding boxes when grouping them.
const GROUP_MARGIN: f64 = 2.0;

/// Groups the world's connectors into intersections and returns, per lane, its group
/// (`usize::MAX` for road lanes). Two connectors are in the same intersection when they
/// share a predecessor or a successor, or their bounding boxes grown by [`GROUP_MARGIN`]
/// overlap (transitively): connectors of one intersection cross or run beside one
/// another, those of different intersections lie apart.
fn connector_groups(world: &World) -> Vec<usize> {
    let n = world.lanes.len();
    let conns: Vec<usize> = (0..n)
        .filter(|&i| matches!(world.lanes[i].kind, LaneKind::Connector(_)))
        .collect();
    let mut slot = vec![usize::MAX; n];
    for (k, &i) in conns.iter().enumerate() {
        slot[i] = k;
    }
    let mut parent: Vec<usize> = (0..conns.len()).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    fn union(p: &mut [usize], a: usize, b: usize) {
        let (ra, rb) = (find(p, a), find(p, b));
        if ra != rb {
            p[ra.max(rb)] = ra.min(rb);
        }
    }
    // Shared predecessor (a lane with several connector successors) or shared successor.
    let mut first_pred: Vec<Option<usize>> = vec![None; n];
    for lane in &world.lanes {
        let mut first: Option<usize> = None;
        for &s in &lane.successors {
            let Some(&k) = slot.get(s) else { continue };
            if k == usize::MAX {
                continue;
            }
            match first {
                Some(f) => union(&mut parent, f, k),
                None => first = Some(k),
            }
        }
        if let Some(k) = slot.get(lane.id).copied().filter(|&k| k != usize::MAX) {
            for &s in &lane.successors {
                if let Some(slot_pred) = first_pred.get_mut(s) {
                    match *slot_pred {
                        Some(f) => union(&mut parent, f, k),
                        None => *slot_pred = Some(k),
                    }
                }
            }
        }
    }
    let boxes: Vec<[f64; 4]> = conns
        .iter()
        .map(|&i| {
            let mut b = [
                f64::INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::NEG_INFINITY,
            ];
            for p in &world.lanes[i].centerline {
                b[0] = b[0].min(p[0]);
                b[1] = b[1].min(p[1]);
                b[2] = b[2].max(p[0]);
                b[3] = b[3].max(p[1]);
            }
            b
        })
        .collect();
    for i in 0..boxes.len() {
        for j in i + 1..boxes.len() {
            let (a, b) = (boxes[i], boxes[j]);
            let m = 2.0 * GROUP_MARGIN;
            if a[0] <= b[2] + m && b[0] <= a[2] + m && a[1] <= b[3] + m && b[1] <= a[3] + m {
                union(&mut parent, i, j);
            }
        }
    }
    let mut group = vec![usize::MAX; n];
    for (k, &lane) in conns.iter().enumerate() {
        group[lane] = find(&mut parent, k);
    }
    group
}

/// The ground truth of the view of `rig` into `world` (see the [module docs](self)).
///
/// Lanes are fitted with [`N_CONTROL`] control points under `fit`; objects whose class is
/// not in `classes` are left out (and counted in [`GtStats::objects_unknown_class`]).
pub fn ground_truth(
    world: &World,
    rig: &CameraRig,
    roi: &Roi,
    classes: &ClassList,
    fit: Parametrisation,
) -> GroundTruth {
    let tf = BevTransform::new(rig);
    let camera = &rig.intrinsics;
    let fov = fov_mask(roi, camera);
    let mut stats = GtStats {
        fov_cells: fov.count(),
        ..GtStats::default()
    };

    // Lanes.
    let mut grid = ViewGrid::new(roi, &fov);
    let mut kept_index = vec![usize::MAX; world.lanes.len()];
    let mut kept_map_ids = Vec::new();
    let mut lanes = Vec::new();
    let near =
        |p: &Point| (p[0] - rig.position[0]).abs() + (p[1] - rig.position[1]).abs() < NEAR_DISTANCE;
    for (li, lane) in world.lanes.iter().enumerate() {
        if !lane.centerline.iter().any(near) {
            continue;
        }
        stats.lanes_near += 1;
        let points = discretise(&lane.centerline, LANE_RESOLUTION)
            .into_iter()
            .filter(near)
            .map(|p| tf.apply(p));
        let Some(centerline) = grid.centerline(points, fit, &mut stats) else {
            continue;
        };
        kept_index[li] = lanes.len();
        kept_map_ids.push(li);
        lanes.push(centerline);
    }
    stats.lanes_kept = lanes.len();

    // Edges and graph statistics.
    let edges = successor_edges(kept_map_ids.iter().map(|&li| {
        world.lanes[li]
            .successors
            .iter()
            .filter_map(|&s| kept_index.get(s).copied())
    }));
    count_graph(&edges, lanes.len(), &mut stats);
    stats.connectors = kept_map_ids
        .iter()
        .filter(|&&li| matches!(world.lanes[li].kind, LaneKind::Connector(_)))
        .count();
    if stats.connectors > 0 {
        let groups = connector_groups(world);
        let mut seen: Vec<usize> = kept_map_ids
            .iter()
            .map(|&li| groups[li])
            .filter(|&g| g != usize::MAX)
            .collect();
        seen.sort_unstable();
        seen.dedup();
        stats.intersections = seen.len();
    }

    // Objects.
    let mut per_class = vec![0usize; classes.len()];
    let mut objects = Vec::new();
    let mut occluders = Vec::new();
    for o in &world.objects {
        let corners = o.footprint().map(|c| tf.apply(c));
        if corners.iter().any(|c| c[1] > 0.0)
            && corners
                .iter()
                .any(|c| c[0].abs() < 2.0 * NEAR_DISTANCE && c[1] < 2.0 * NEAR_DISTANCE)
        {
            occluders.push(corners);
        }
        if !object_in_view(roi, &fov, &corners) {
            continue;
        }
        let Some(class) = classes.index_of(&o.class) else {
            stats.objects_unknown_class += 1;
            continue;
        };
        let Some(object) = object_from_corners(&o.class, &corners) else {
            continue;
        };
        per_class[class] += 1;
        objects.push(object);
    }
    stats.objects_per_class = classes.names().iter().cloned().zip(per_class).collect();

    // Visibility.
    let mut visibility = fov;
    stats.occluded_cells = occlude(&mut visibility, roi, &occluders);

    GroundTruth {
        scene: Scene {
            token: String::new(),
            lanes: LaneGraph {
                lanes,
                edges,
                association: None,
            },
            objects,
            visibility: None,
            semantic: None,
        },
        visibility,
        lane_ids: kept_map_ids,
        stats,
    }
}

/// A distribution of a per-sample count: `counts[k]` samples had the value `k`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Histogram {
    /// Samples per value.
    pub counts: Vec<usize>,
}

impl Histogram {
    fn add(&mut self, v: usize) {
        if self.counts.len() <= v {
            self.counts.resize(v + 1, 0);
        }
        self.counts[v] += 1;
    }

    /// Number of samples.
    pub fn samples(&self) -> usize {
        self.counts.iter().sum()
    }

    /// The mean value (0 with no samples).
    pub fn mean(&self) -> f64 {
        let n = self.samples();
        if n == 0 {
            return 0.0;
        }
        let total: usize = self.counts.iter().enumerate().map(|(v, c)| v * c).sum();
        total as f64 / n as f64
    }

    /// The largest value seen (0 with no samples).
    pub fn max(&self) -> usize {
        self.counts.iter().rposition(|&c| c > 0).unwrap_or(0)
    }

    /// The value below which at least the fraction `q` of the samples lie.
    pub fn quantile(&self, q: f64) -> usize {
        let n = self.samples();
        let target = (q * n as f64).ceil().max(1.0) as usize;
        let mut acc = 0;
        for (v, &c) in self.counts.iter().enumerate() {
            acc += c;
            if acc >= target {
                return v;
            }
        }
        self.max()
    }
}

impl std::fmt::Display for Histogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "mean {:.2}, median {}, p90 {}, max {}",
            self.mean(),
            self.quantile(0.5),
            self.quantile(0.9),
            self.max()
        )
    }
}

/// How varied a set of samples is (the variety report).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct VarietyStats {
    /// Number of samples.
    pub samples: usize,
    /// Lanes per scene.
    pub lanes: Histogram,
    /// Edges per scene.
    pub edges: Histogram,
    /// Intersections (with a kept connector) per scene.
    pub intersections: Histogram,
    /// Objects per scene.
    pub objects: Histogram,
    /// Objects per class over all samples, in the class list's order.
    pub objects_per_class: Vec<(String, usize)>,
    /// Samples without any lane.
    pub without_lanes: usize,
    /// Samples with a kept lane with two or more kept successors.
    pub with_fork: usize,
    /// Samples with a kept lane with two or more kept predecessors.
    pub with_merge: usize,
    /// Samples with an intersection connector in the scene.
    pub with_intersection: usize,
    /// Samples with a fork, a merge or an intersection.
    pub with_fork_or_intersection: usize,
}

impl VarietyStats {
    /// The fraction of samples with a fork, merge or intersection in the GT.
    #[cfg(test)]
    pub(crate) fn fork_or_intersection_fraction(&self) -> f64 {
        if self.samples == 0 {
            0.0
        } else {
            self.with_fork_or_intersection as f64 / self.samples as f64
        }
    }
}

/// The variety of a set of samples from their [`GtStats`].
pub fn variety<'a>(samples: impl IntoIterator<Item = &'a GtStats>) -> VarietyStats {
    let mut v = VarietyStats::default();
    for s in samples {
        v.samples += 1;
        v.lanes.add(s.lanes_kept);
        v.edges.add(s.edges);
        v.intersections.add(s.intersections);
        v.objects.add(s.objects());
        for (name, n) in &s.objects_per_class {
            match v.objects_per_class.iter_mut().find(|(c, _)| c == name) {
                Some((_, total)) => *total += n,
                None => v.objects_per_class.push((name.clone(), *n)),
            }
        }
        v.without_lanes += usize::from(s.lanes_kept == 0);
        v.with_fork += usize::from(s.forks > 0);
        v.with_merge += usize::from(s.merges > 0);
        v.with_intersection += usize::from(s.connectors > 0);
        v.with_fork_or_intersection += usize::from(s.has_fork_or_intersection());
    }
    v
}

impl std::fmt::Display for VarietyStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let pct = |n: usize| {
            if self.samples == 0 {
                0.0
            } else {
                100.0 * n as f64 / self.samples as f64
            }
        };
        writeln!(f, "samples:            {}", self.samples)?;
        writeln!(f, "lanes / scene:      {}", self.lanes)?;
        writeln!(f, "edges / scene:      {}", self.edges)?;
        writeln!(f, "intersections:      {}", self.intersections)?;
        writeln!(f, "objects / scene:    {}", self.objects)?;
        let per: Vec<String> = self
            .objects_per_class
            .iter()
            .map(|(c, n)| format!("{c} {n}"))
            .collect();
        writeln!(f, "objects per class:  {}", per.join(", "))?;
        writeln!(
            f,
            "with fork {:.1}%, merge {:.1}%, intersection {:.1}%, any {:.1}%, no lanes {:.1}%",
            pct(self.with_fork),
            pct(self.with_merge),
            pct(self.with_intersection),
            pct(self.with_fork_or_intersection),
            pct(self.without_lanes)
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};
    use synth::world::{MapLane, SurfaceKind, WorldObject};
    use synth::worldgen::{WorldConfig, generate_world, sample_rng};

    /// A level camera at the world origin looking along +x: the BEV point `(x, z)` is the
    /// world point `(z, -x)`.
    fn level_rig() -> CameraRig {
        CameraRig {
            intrinsics: WorldConfig::default().nominal_intrinsics(),
            position: [0.0, 0.0],
            heading: 0.0,
            height: 1.6,
            pitch: 0.0,
            roll: 0.0,
        }
    }

    fn from_bev(p: Point) -> Point {
        [p[1], -p[0]]
    }

    /// A map lane through BEV points, sampled every 0.4 m.
    fn lane(id: usize, bev: &[Point], successors: Vec<usize>) -> MapLane {
        let mut pts = Vec::new();
        for w in bev.windows(2) {
            let (a, b) = (from_bev(w[0]), from_bev(w[1]));
            let n = ((a[0] - b[0]).hypot(a[1] - b[1]) / 0.4).ceil() as usize;
            for i in 0..n {
                let f = i as f64 / n as f64;
                pts.push([a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])]);
            }
        }
        pts.push(from_bev(bev[bev.len() - 1]));
        MapLane {
            id,
            centerline: pts,
            width: 3.5,
            successors,
            kind: LaneKind::Road,
        }
    }

    fn car(bev_center: Point, bev_yaw: f64) -> WorldObject {
        // BEV direction (cos a, sin a) is the world direction (sin a, -cos a).
        WorldObject {
            class: "car".into(),
            center: from_bev(bev_center),
            length: 4.5,
            width: 1.9,
            height: 1.5,
            heading: bev_yaw - FRAC_PI_2,
            color: [200, 0, 0],
        }
    }

    fn world(lanes: Vec<MapLane>, objects: Vec<WorldObject>) -> World {
        World {
            lanes,
            markings: Vec::new(),
            surfaces: Vec::new(),
            background: SurfaceKind::Grass,
            buildings: Vec::new(),
            objects,
            left_hand_traffic: false,
            intersections: 0,
        }
    }

    fn gt(w: &World) -> GroundTruth {
        ground_truth(
            w,
            &level_rig(),
            &Roi::default(),
            &ClassList::paper(),
            Parametrisation::ChordLength,
        )
    }

    #[test]
    fn bev_transform_is_ground_to_bev_bit_for_bit() {
        let mut rng = geom::Rng::new(5);
        for _ in 0..200 {
            let rig = CameraRig {
                position: [rng.range(-50.0, 50.0), rng.range(-50.0, 50.0)],
                heading: rng.range(-PI, PI),
                pitch: rng.range(-0.03, 0.03),
                roll: rng.range(-0.02, 0.02),
                height: rng.range(1.5, 1.8),
                ..level_rig()
            };
            let tf = BevTransform::new(&rig);
            let p = [rng.range(-100.0, 100.0), rng.range(-100.0, 100.0)];
            assert_eq!(tf.apply(p), rig.ground_to_bev(p));
        }
    }

    #[test]
    fn a_straight_lane_ahead_is_a_straight_vertical_curve_at_its_x() {
        let w = world(
            vec![lane(0, &[[1.85, -5.0], [1.85, 120.0]], vec![])],
            vec![],
        );
        let g = gt(&w);
        assert_eq!(g.scene.lanes.len(), 1);
        assert_eq!(g.lane_ids, vec![0]);
        let pts = &g.scene.lanes.lanes[0].points;
        assert_eq!(pts.len(), N_CONTROL);
        for p in pts {
            assert!((p[0] - 1.85).abs() < 1e-9, "{pts:?}");
        }
        // From where the lane enters the FOV (x / z < 400 / 633, at the cell centre
        // x = 1.75: z = 2.77) to the far edge of the grid (the last cell's centre is at
        // z = 49.75, its half-cell strip reaches 49.875), in the direction of travel.
        assert!((pts[0][1] - 2.77).abs() < 0.3, "{pts:?}");
        assert!(pts[2][1] > 49.6 && pts[2][1] <= 49.875, "{pts:?}");
        assert!((pts[1][1] - (pts[0][1] + pts[2][1]) / 2.0).abs() < 1e-6);
        assert!(g.scene.lanes.edges.is_empty());
    }

    #[test]
    fn a_lane_behind_the_camera_is_dropped() {
        let w = world(
            vec![lane(0, &[[1.85, -100.0], [1.85, -2.0]], vec![])],
            vec![],
        );
        let g = gt(&w);
        assert!(g.scene.lanes.is_empty());
        assert_eq!(g.stats.lanes_near, 1);
        assert_eq!(g.stats.lanes_too_few_cells, 0);
        // Beyond 100 m (L1) it is not even considered.
        let far = world(vec![lane(0, &[[70.0, 40.0], [70.0, 80.0]], vec![])], vec![]);
        assert_eq!(gt(&far).stats.lanes_near, 0);
    }

    #[test]
    fn a_lane_crossing_the_fov_edge_keeps_only_its_visible_part() {
        // A 45-degree lane from (0, 5): in view while x / z < 400 / 633.2, to about
        // (8.6, 13.6).
        let w = world(vec![lane(0, &[[0.0, 5.0], [40.0, 45.0]], vec![])], vec![]);
        let g = gt(&w);
        assert_eq!(g.scene.lanes.len(), 1);
        let pts = &g.scene.lanes.lanes[0].points;
        assert!(
            pts[0][0].abs() < 0.1 && (pts[0][1] - 5.0).abs() < 0.1,
            "{pts:?}"
        );
        assert!(
            (pts[2][0] - 8.6).abs() < 0.4 && (pts[2][1] - 13.6).abs() < 0.4,
            "{pts:?}"
        );
        let cells = g.stats.visible_cells[0];
        assert!((30..=60).contains(&cells), "{cells} cells");
        // A lane leaving the view and coming back stays one lane.
        let w = world(
            vec![lane(
                0,
                &[
                    [0.0, 3.0],
                    [0.0, 20.0],
                    [-22.0, 24.0],
                    [0.0, 40.0],
                    [0.0, 49.0],
                ],
                vec![],
            )],
            vec![],
        );
        let g = gt(&w);
        assert_eq!(g.scene.lanes.len(), 1);
        let pts = &g.scene.lanes.lanes[0].points;
        // One least-squares curve over both visible parts, start near, end far.
        assert!(pts[0][1] < 10.0 && pts[2][1] > 40.0, "{pts:?}");
    }

    #[test]
    fn short_lanes_are_dropped_and_edges_join_only_kept_lanes() {
        // 0 -> 1 -> 2 ahead; 1 is 2 m long (8 cells): dropped, so no edge survives; 2 -> 3
        // where 3 is behind the camera.
        let w = world(
            vec![
                lane(0, &[[0.0, 5.0], [0.0, 20.0]], vec![1]),
                lane(1, &[[0.0, 20.0], [0.0, 22.0]], vec![2]),
                lane(2, &[[0.0, 22.0], [0.0, 45.0]], vec![4]),
                lane(3, &[[5.0, -30.0], [5.0, -2.0]], vec![]),
                lane(4, &[[0.0, 45.0], [0.0, 60.0]], vec![3]),
            ],
            vec![],
        );
        let g = gt(&w);
        assert_eq!(g.lane_ids, vec![0, 2, 4]);
        assert_eq!(g.stats.lanes_too_few_cells, 1);
        assert_eq!(g.scene.lanes.edges, vec![[1, 2]]);
        assert_eq!((g.stats.forks, g.stats.merges), (0, 0));
    }

    #[test]
    fn an_object_behind_another_is_hidden_in_the_mask() {
        let w = world(
            vec![],
            vec![car([0.0, 10.0], FRAC_PI_2), car([0.0, 25.0], FRAC_PI_2)],
        );
        let g = gt(&w);
        let roi = Roi::default();
        let cell = |x: f64, z: f64| roi.cell_of([x, z]).expect("in the grid");
        let vis = |x: f64, z: f64| {
            let (r, c) = cell(x, z);
            g.visibility.get(r, c)
        };
        assert!(vis(0.0, 5.0), "in front of the first car");
        assert!(vis(0.0, 10.0), "the first car itself");
        assert!(!vis(0.0, 18.0), "behind the first car");
        assert!(!vis(0.0, 25.0), "the second car, behind the first");
        assert!(!vis(0.0, 45.0), "far behind both");
        assert!(vis(6.0, 20.0), "beside the shadow");
        assert!(g.stats.occluded_cells > 0);
        // The mask is the FOV mask less the shadows.
        let fov = fov_mask(&roi, &level_rig().intrinsics);
        assert_eq!(fov.count(), g.stats.fov_cells);
        assert_eq!(g.visibility.count() + g.stats.occluded_cells, fov.count());
        assert_eq!(g.visibility.and_count(&fov), g.visibility.count());
        // Both cars are objects of the scene: along z, so yaw pi / 2.
        assert_eq!(g.scene.objects.len(), 2);
        for (o, z) in g.scene.objects.iter().zip([10.0, 25.0]) {
            assert!((o.center[0]).abs() < 1e-9 && (o.center[1] - z).abs() < 1e-9);
            assert!((o.length - 4.5).abs() < 1e-9 && (o.width - 1.9).abs() < 1e-9);
            assert!((o.yaw - FRAC_PI_2).abs() < 1e-9, "{}", o.yaw);
        }
        assert_eq!(g.stats.objects_per_class[0], ("car".to_owned(), 2));
    }

    #[test]
    fn lidar_returns_bound_what_is_visible_on_their_ray() {
        let roi = Roi::default();
        let fov = fov_mask(&roi, &level_rig().intrinsics);
        // A wall 20 m ahead, returns every 5 cm from x = -5 to 5 m; nothing elsewhere.
        let wall = (0..=200).map(|i| [-5.0 + 0.05 * f64::from(i), 0.0, 20.0]);
        let mut mask = fov.clone();
        let hidden = occlude_by_lidar(&mut mask, &roi, wall);
        assert_eq!(mask.count() + hidden, fov.count());
        let vis = |x: f64, z: f64| {
            let (r, c) = roi.cell_of([x, z]).expect("in the grid");
            mask.get(r, c)
        };
        assert!(
            vis(0.0, 10.0) && vis(0.0, 19.9) && vis(2.0, 15.0),
            "in front of the wall"
        );
        assert!(!vis(0.0, 20.5) && !vis(0.0, 45.0), "behind the wall");
        assert!(!vis(10.0, 30.0), "a ray without returns");
        // Returns behind the camera or on rays outside the grid change nothing.
        let mut m = fov.clone();
        let none = occlude_by_lidar(&mut m, &roi, [[0.0, 0.0, -30.0], [1e3, 0.0, 1.0]]);
        assert_eq!((m.count(), none), (0, fov.count()));
    }

    #[test]
    fn objects_need_a_corner_in_roi_and_fov() {
        let w = world(
            vec![],
            vec![
                car([-20.0, 5.0], 0.0),       // outside the FOV
                car([0.0, -10.0], FRAC_PI_2), // behind
                car([0.0, 51.0], FRAC_PI_2),  // a corner inside the far edge
                car([10.0, 20.0], PI + 0.3),  // yaw wraps into [0, pi)
            ],
        );
        let g = gt(&w);
        assert_eq!(g.scene.objects.len(), 2);
        assert!((g.scene.objects[0].center[1] - 51.0).abs() < 1e-9);
        assert!((g.scene.objects[1].yaw - 0.3).abs() < 1e-9);
        let mut w = w;
        w.objects[3].class = "tram".into();
        let g = gt(&w);
        assert_eq!(
            (g.scene.objects.len(), g.stats.objects_unknown_class),
            (1, 1)
        );
    }

    #[test]
    fn generated_ground_truth_obeys_its_invariants() {
        let cfg = WorldConfig::default();
        let roi = Roi::default();
        let classes = ClassList::paper();
        for seed in 0..50 {
            let (w, rig) = generate_world(&mut sample_rng(21, seed), &cfg);
            let g = ground_truth(&w, &rig, &roi, &classes, Parametrisation::ChordLength);
            let n = g.scene.lanes.len();
            assert_eq!(g.lane_ids.len(), n);
            assert_eq!(g.stats.visible_cells.len(), n);
            for (i, l) in g.scene.lanes.lanes.iter().enumerate() {
                assert_eq!(l.points.len(), N_CONTROL);
                for p in &l.points {
                    let q = roi.to_normalised(*p);
                    assert!(
                        q.iter().all(|c| (-1e-12..=1.0 + 1e-12).contains(c)),
                        "seed {seed}: {q:?}"
                    );
                }
                assert!(g.stats.visible_cells[i] >= MIN_VISIBLE_CELLS);
            }
            // Edges: exactly the map's successor links between kept lanes.
            let mut expected = Vec::new();
            for (i, &li) in g.lane_ids.iter().enumerate() {
                for &s in &w.lanes[li].successors {
                    if let Some(j) = g.lane_ids.iter().position(|&m| m == s) {
                        expected.push([i, j]);
                    }
                }
            }
            let mut edges = g.scene.lanes.edges.clone();
            edges.sort_unstable();
            expected.sort_unstable();
            assert_eq!(edges, expected, "seed {seed}");
            for o in &g.scene.objects {
                assert!((0.0..PI).contains(&o.yaw), "seed {seed}: yaw {}", o.yaw);
                assert!(o.length >= o.width && o.width > 0.0);
            }
            assert_eq!(
                g.visibility.count() + g.stats.occluded_cells,
                g.stats.fov_cells
            );
            let mut scene = g.scene.clone();
            scene.token = format!("s{seed}");
            scene::validate(&scene, &scene::ReadOptions::ground_truth(&classes))
                .expect("valid ground truth");
            if seed < 10 {
                // Deterministic; the uniform parametrisation keeps the same lanes.
                let again = ground_truth(&w, &rig, &roi, &classes, Parametrisation::ChordLength);
                assert_eq!(again, g);
                let (w2, rig2) = generate_world(&mut sample_rng(21, seed), &cfg);
                assert_eq!((&w2, &rig2), (&w, &rig));
                let uniform = ground_truth(&w, &rig, &roi, &classes, Parametrisation::UniformIndex);
                assert_eq!(uniform.lane_ids, g.lane_ids);
            }
        }
    }

    #[test]
    fn variety_counts_samples() {
        let a = GtStats {
            lanes_kept: 3,
            edges: 2,
            forks: 1,
            objects_per_class: vec![("car".into(), 2), ("bus".into(), 0)],
            ..GtStats::default()
        };
        let b = GtStats {
            lanes_kept: 5,
            connectors: 2,
            intersections: 1,
            objects_per_class: vec![("car".into(), 1), ("bus".into(), 1)],
            ..GtStats::default()
        };
        let c = GtStats::default();
        let v = variety([&a, &b, &c]);
        assert_eq!(v.samples, 3);
        assert_eq!(v.lanes.counts, vec![1, 0, 0, 1, 0, 1]);
        assert!((v.lanes.mean() - 8.0 / 3.0).abs() < 1e-12);
        assert_eq!((v.lanes.quantile(0.5), v.lanes.max()), (3, 5));
        assert_eq!(
            v.objects_per_class,
            vec![("car".into(), 3), ("bus".into(), 1)]
        );
        assert_eq!(
            (v.with_fork, v.with_intersection, v.without_lanes),
            (1, 1, 1)
        );
        assert!((v.fork_or_intersection_fraction() - 2.0 / 3.0).abs() < 1e-12);
        assert!(v.to_string().contains("objects per class:  car 3, bus 1"));
    }

    /// The variety report of the issue over 1,000 generated samples, and the generation
    /// speed (run with `BEVGRAPH_VARIETY=1 cargo test --release -p data variety_report --
    /// --nocapture`).
    #[test]
    fn variety_report() {
        let Ok(n) = std::env::var("BEVGRAPH_VARIETY") else {
            return;
        };
        let n: u64 = if n == "1" {
            1000
        } else {
            n.parse().unwrap_or(1000)
        };
        let cfg = WorldConfig::default();
        let (roi, classes) = (Roi::default(), ClassList::paper());
        let start = std::time::Instant::now();
        let mut stats = Vec::new();
        for i in 0..n {
            let (w, rig) = generate_world(&mut sample_rng(7, i), &cfg);
            stats.push(ground_truth(&w, &rig, &roi, &classes, Parametrisation::ChordLength).stats);
        }
        let per = start.elapsed().as_secs_f64() / n as f64;
        let v = variety(&stats);
        println!("{v}");
        println!("world + GT: {:.3} ms per sample", per * 1e3);
        assert!(v.fork_or_intersection_fraction() >= 1.0 / 3.0);
    }
}
