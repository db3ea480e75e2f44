//! Object metrics of protocol `stsu` (docs/protocol.md §5): per-class IoU on the BEV grid over
//! visible cells (summed over the dataset), and instance precision / recall with Hungarian matching
//! on mask IoU.
//!
//! Boxes are rasterised as the reference code does: corners in normalised units times
//! (200, 196), rounded, filled as a convex polygon ([`geom::rasterise_convex`]).
//!
//! The refinement net's semantic map ([`scene::SemanticMap`]) is scored the same way
//! ([`RefinedAccumulator`]): a cell is class `c` where the map's probability of `c` is
//! strictly above the protocol's `refine_thresholds[c]` (0.5 for a class without one), and
//! the IoU against the union of the class's GT boxes is counted over visible cells and
//! summed over the dataset, with the same [`CellCounts`] as the raw boxes.

use geom::{Mask, Spans};
use scene::SemanticMap;
use serde::Serialize;

use crate::protocol::{ObjectProtocol, SurplusEstimates};

/// One rasterised object of a sample.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectCells {
    /// Index into the protocol's scored classes.
    pub class: usize,
    /// The box's cells on the grid.
    pub cells: Spans,
}

/// One sample's objects as the metrics read them.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectSample {
    /// Ground-truth objects of scored classes.
    pub gt: Vec<ObjectCells>,
    /// Predicted objects of scored classes with a score at or above the threshold.
    pub pred: Vec<ObjectCells>,
    /// Visible cells (None: every cell counts).
    pub visible: Option<Mask>,
    /// Grid rows.
    pub rows: usize,
    /// Grid columns.
    pub cols: usize,
}

/// Cell confusion counts per class over visible cells, summed over samples: the
/// semantic IoU of boxes and of semantic maps.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct CellCounts {
    /// Cells in the GT and predicted, per class.
    pub tp: Vec<u64>,
    /// Cells predicted but not in the GT.
    pub fp: Vec<u64>,
    /// Cells in the GT but not predicted.
    pub fn_: Vec<u64>,
}

impl CellCounts {
    /// Zero counts for `n` classes.
    pub fn new(n: usize) -> Self {
        CellCounts {
            tp: vec![0; n],
            fp: vec![0; n],
            fn_: vec![0; n],
        }
    }

    /// Adds class `class` of sample `s`: the GT is the union of its boxes of that class, the
    /// estimate every cell `i` (row-major, `row * cols + col`) where `predicted(i)` holds;
    /// cells outside `s.visible` are not counted. `s.pred` is not read.
    pub fn add_dense(&mut self, class: usize, s: &ObjectSample, predicted: impl Fn(usize) -> bool) {
        let (mut tp, mut fp, mut fn_) = (0u64, 0u64, 0u64);
        visit_visible(s, class, |i, g| match (g, predicted(i)) {
            (true, true) => tp += 1,
            (false, true) => fp += 1,
            (true, false) => fn_ += 1,
            (false, false) => {}
        });
        self.tp[class] += tp;
        self.fp[class] += fp;
        self.fn_[class] += fn_;
    }

    /// Adds another's counts.
    pub fn merge(&mut self, o: &CellCounts) {
        for (a, b) in [
            (&mut self.tp, &o.tp),
            (&mut self.fp, &o.fp),
            (&mut self.fn_, &o.fn_),
        ] {
            a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
        }
    }

    /// `tp / (tp + fp + fn + epsilon)` per class, and their mean (0 without classes).
    pub fn iou(&self, epsilon: f64) -> (Vec<f64>, f64) {
        let iou: Vec<f64> = (0..self.tp.len())
            .map(|c| {
                let tp = self.tp[c] as f64;
                tp / (tp + self.fp[c] as f64 + self.fn_[c] as f64 + epsilon)
            })
            .collect();
        let mean = iou.iter().sum::<f64>() / iou.len().max(1) as f64;
        (iou, mean)
    }
}

/// Calls `f(i, in_gt)` for every visible cell `i` (row-major) of sample `s`, `in_gt` when a
/// GT box of `class` covers it.
fn visit_visible(s: &ObjectSample, class: usize, mut f: impl FnMut(usize, bool)) {
    let cols = s.cols;
    let mut gt = vec![false; s.rows * cols];
    for o in s.gt.iter().filter(|o| o.class == class) {
        for (row, c0, c1) in o.cells.iter() {
            let base = row as usize * cols;
            gt[base + c0 as usize..=base + c1 as usize].fill(true);
        }
    }
    for (i, &g) in gt.iter().enumerate() {
        if s.visible.as_ref().is_none_or(|m| m.get(i / cols, i % cols)) {
            f(i, g);
        }
    }
}

/// Accumulates the object metrics over a dataset.
#[derive(Clone, Debug)]
pub struct ObjectAccumulator {
    cfg: ObjectProtocol,
    seg: CellCounts,
    /// `[threshold][class]`
    inst_tp: Vec<Vec<u64>>,
    inst_fp: Vec<Vec<u64>>,
    inst_fn: Vec<Vec<u64>>,
    gt_objects: Vec<u64>,
    pred_objects: Vec<u64>,
    /// `[band]` GT objects and `[threshold][band]` of them matched at the threshold
    /// ([`DEPTH_BANDS`]).
    band_gt: Vec<u64>,
    band_tp: Vec<Vec<u64>>,
    /// rows * cols cells, all zero between calls: bit 0 = GT, bit 1 = estimate.
    scratch: Vec<u8>,
}

impl ObjectAccumulator {
    /// An empty accumulator.
    pub fn new(cfg: &ObjectProtocol) -> Self {
        let c = cfg.classes.len();
        let t = cfg.iou_thresholds.len();
        ObjectAccumulator {
            cfg: cfg.clone(),
            seg: CellCounts::new(c),
            inst_tp: vec![vec![0; c]; t],
            inst_fp: vec![vec![0; c]; t],
            inst_fn: vec![vec![0; c]; t],
            gt_objects: vec![0; c],
            pred_objects: vec![0; c],
            band_gt: vec![0; DEPTH_BANDS.len()],
            band_tp: vec![vec![0; DEPTH_BANDS.len()]; t],
            scratch: Vec::new(),
        }
    }

    /// Adds one sample.
    pub fn add(&mut self, s: &ObjectSample) {
        let n_class = self.cfg.classes.len();
        self.scratch.resize(s.rows * s.cols, 0);
        for cl in 0..n_class {
            let gt: Vec<&Spans> =
                s.gt.iter()
                    .filter(|o| o.class == cl)
                    .map(|o| &o.cells)
                    .collect();
            let est: Vec<&Spans> = s
                .pred
                .iter()
                .filter(|o| o.class == cl)
                .map(|o| &o.cells)
                .collect();
            self.gt_objects[cl] += gt.len() as u64;
            self.pred_objects[cl] += est.len() as u64;
            self.add_instances(cl, &gt, &est);

            // Semantic IoU over visible cells: union of the class's boxes.
            let (tp, fp, fn_) = union_confusion(&mut self.scratch, s, &gt, &est);
            self.seg.tp[cl] += tp;
            self.seg.fp[cl] += fp;
            self.seg.fn_[cl] += fn_;
        }
    }

    fn add_instances(&mut self, cl: usize, gt: &[&Spans], est: &[&Spans]) {
        let n_thr = self.cfg.iou_thresholds.len();
        let (n_est, n_gt) = (est.len(), gt.len());
        let bands: Vec<Option<usize>> = gt.iter().map(|g| depth_band(g)).collect();
        for b in bands.iter().flatten() {
            self.band_gt[*b] += 1;
        }
        if n_est == 0 {
            for t in 0..n_thr {
                self.inst_fn[t][cl] += n_gt as u64;
            }
            return;
        }
        if n_gt == 0 {
            for t in 0..n_thr {
                self.inst_fp[t][cl] += n_est as u64;
            }
            return;
        }
        // IoU between full box masks (not restricted to visible cells), as the reference.
        let mut iou = vec![0.0f64; n_est * n_gt];
        for (i, e) in est.iter().enumerate() {
            for (j, g) in gt.iter().enumerate() {
                let inter = e.intersection_area(g) as f64;
                let union = (e.area() + g.area()) as f64 - inter;
                iou[i * n_gt + j] = if union > 0.0 { inter / union } else { 0.0 };
            }
        }
        let cost: Vec<f64> = iou.iter().map(|v| 1.0 - v).collect();
        let (rows, cols) =
            lsap::solve(n_est, n_gt, &cost, false).unwrap_or_else(|_| (Vec::new(), Vec::new()));
        let pairs = rows.len() as u64;
        for (t, &thr) in self.cfg.iou_thresholds.iter().enumerate() {
            let mut tp = 0u64;
            for (&r, &c) in rows.iter().zip(&cols) {
                if iou[r * n_gt + c] >= thr {
                    tp += 1;
                    if let Some(b) = bands[c] {
                        self.band_tp[t][b] += 1;
                    }
                }
            }
            self.inst_tp[t][cl] += tp;
            self.inst_fp[t][cl] += pairs - tp;
            self.inst_fn[t][cl] += pairs - tp;
        }
        if n_gt > n_est {
            for t in 0..n_thr {
                self.inst_fn[t][cl] += (n_gt - n_est) as u64;
            }
        } else {
            let surplus = (n_est - n_gt) as u64;
            match self.cfg.surplus_estimates {
                SurplusEstimates::LastThreshold => self.inst_fp[n_thr - 1][cl] += surplus,
                SurplusEstimates::AllThresholds => {
                    for t in 0..n_thr {
                        self.inst_fp[t][cl] += surplus;
                    }
                }
            }
        }
    }

    /// Adds another accumulator's counts (for parallel evaluation).
    pub fn merge(&mut self, o: &ObjectAccumulator) {
        let add = |a: &mut Vec<u64>, b: &Vec<u64>| a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
        self.seg.merge(&o.seg);
        add(&mut self.gt_objects, &o.gt_objects);
        add(&mut self.pred_objects, &o.pred_objects);
        add(&mut self.band_gt, &o.band_gt);
        for (a, b) in self.band_tp.iter_mut().zip(&o.band_tp) {
            add(a, b);
        }
        for t in 0..self.inst_tp.len() {
            add(&mut self.inst_tp[t], &o.inst_tp[t]);
            add(&mut self.inst_fp[t], &o.inst_fp[t]);
            add(&mut self.inst_fn[t], &o.inst_fn[t]);
        }
    }

    /// Divides once and returns the report.
    pub fn finish(&self) -> ObjectMetrics {
        let eps = self.cfg.epsilon;
        let ieps = self.cfg.instance_epsilon;
        let n_class = self.cfg.classes.len();
        let (iou, miou) = self.seg.iou(eps);
        let per_class = (0..n_class)
            .map(|c| {
                let column = |m: &Vec<Vec<u64>>| m.iter().map(|row| row[c]).collect::<Vec<u64>>();
                let (tp, fp, fn_) = (
                    column(&self.inst_tp),
                    column(&self.inst_fp),
                    column(&self.inst_fn),
                );
                ClassInstances {
                    class: self.cfg.classes[c].clone(),
                    precision: ratios(&tp, &fp, ieps),
                    recall: ratios(&tp, &fn_, ieps),
                    tp,
                    fp,
                    fn_,
                    gt_objects: self.gt_objects[c],
                    pred_objects: self.pred_objects[c],
                }
            })
            .collect::<Vec<_>>();
        let pooled = |m: &Vec<Vec<u64>>| m.iter().map(|row| row.iter().sum()).collect::<Vec<u64>>();
        let (tp, fp, fn_) = (
            pooled(&self.inst_tp),
            pooled(&self.inst_fp),
            pooled(&self.inst_fn),
        );
        ObjectMetrics {
            classes: self.cfg.classes.clone(),
            iou,
            miou,
            seg_tp: self.seg.tp.clone(),
            seg_fp: self.seg.fp.clone(),
            seg_fn: self.seg.fn_.clone(),
            refined: None,
            instance: InstanceMetrics {
                thresholds: self.cfg.iou_thresholds.clone(),
                precision: ratios(&tp, &fp, ieps),
                recall: ratios(&tp, &fn_, ieps),
                tp,
                fp,
                fn_,
                per_class,
                by_depth: DEPTH_BANDS
                    .iter()
                    .enumerate()
                    .map(|(b, &[z_min, z_max])| {
                        let tp: Vec<u64> = self.band_tp.iter().map(|row| row[b]).collect();
                        let gt = self.band_gt[b];
                        DepthInstances {
                            z_min,
                            z_max,
                            gt_objects: gt,
                            recall: tp.iter().map(|&t| t as f64 / (gt as f64 + ieps)).collect(),
                            tp,
                        }
                    })
                    .collect(),
            },
        }
    }
}

/// The depth bands of [`InstanceMetrics::by_depth`]: `[z_min, z_max)` metres ahead of the
/// camera, over the ROI's depth `[1, 50]` (the last band includes 50).
pub const DEPTH_BANDS: [[f64; 2]; 5] = [
    [1.0, 10.0],
    [10.0, 20.0],
    [20.0, 30.0],
    [30.0, 40.0],
    [40.0, 50.0],
];

/// The band of [`DEPTH_BANDS`] of a box from its cells: the depth of the middle of its
/// rows (grid row `r` spans `z_max - (r + 1) res .. z_max - r res`, [`geom::Roi::default`]);
/// `None` for a box without cells.
fn depth_band(cells: &Spans) -> Option<usize> {
    let roi = geom::Roi::default();
    let (lo, hi) = cells
        .iter()
        .fold(None, |acc: Option<(u32, u32)>, (row, _, _)| match acc {
            None => Some((row, row)),
            Some((a, b)) => Some((a.min(row), b.max(row))),
        })?;
    let middle = (f64::from(lo) + f64::from(hi) + 1.0) / 2.0;
    let z = roi.z_max - middle * roi.resolution;
    let last = DEPTH_BANDS.len() - 1;
    Some(
        DEPTH_BANDS
            .iter()
            .position(|&[a, b]| z >= a && z < b)
            .unwrap_or(if z < DEPTH_BANDS[0][0] { 0 } else { last }),
    )
}

fn ratios(tp: &[u64], other: &[u64], eps: f64) -> Vec<f64> {
    tp.iter()
        .zip(other)
        .map(|(&t, &o)| t as f64 / (t as f64 + o as f64 + eps))
        .collect()
}

/// TP, FP, FN cell counts of the union of the `est` boxes against the union of the `gt`
/// boxes, over visible cells. Touches only the boxes' cells and leaves `scratch` all zero.
fn union_confusion(
    scratch: &mut [u8],
    s: &ObjectSample,
    gt: &[&Spans],
    est: &[&Spans],
) -> (u64, u64, u64) {
    let cols = s.cols;
    for (boxes, bit) in [(gt, 1u8), (est, 2u8)] {
        for b in boxes {
            for (row, c0, c1) in b.iter() {
                let base = row as usize * cols;
                for cell in &mut scratch[base + c0 as usize..=base + c1 as usize] {
                    *cell |= bit;
                }
            }
        }
    }
    let (mut tp, mut fp, mut fn_) = (0u64, 0u64, 0u64);
    for b in gt.iter().chain(est) {
        for (row, c0, c1) in b.iter() {
            let base = row as usize * cols;
            for c in c0 as usize..=c1 as usize {
                let v = std::mem::take(&mut scratch[base + c]);
                if v == 0 {
                    continue; // counted already (overlapping boxes)
                }
                let visible = s.visible.as_ref().is_none_or(|m| m.get(row as usize, c));
                if visible {
                    match v {
                        3 => tp += 1,
                        2 => fp += 1,
                        _ => fn_ += 1,
                    }
                }
            }
        }
    }
    (tp, fp, fn_)
}

/// Object IoU per class and instance precision / recall.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectMetrics {
    /// Scored classes, in report order.
    pub classes: Vec<String>,
    /// IoU per class over visible cells, summed over the dataset.
    pub iou: Vec<f64>,
    /// Mean of `iou` over the classes.
    pub miou: f64,
    /// Raw cell counts per class.
    pub seg_tp: Vec<u64>,
    /// Raw cell counts per class.
    pub seg_fp: Vec<u64>,
    /// Raw cell counts per class.
    pub seg_fn: Vec<u64>,
    /// Instance precision / recall.
    pub instance: InstanceMetrics,
    /// The refined semantic map's IoU, when the predictions carry maps.
    pub refined: Option<RefinedMetrics>,
}

/// Accumulates the IoU of the refined semantic maps over a dataset (see the module docs).
#[derive(Clone, Debug)]
pub struct RefinedAccumulator {
    classes: Vec<String>,
    thresholds: Vec<f64>,
    epsilon: f64,
    counts: CellCounts,
    with_map: u64,
    /// Per class, over the visible cells of the samples with a map: the sum of the stored
    /// values and the number of cells, on GT cells of the class (`[0]`) and elsewhere (`[1]`).
    value_sums: Vec<[u64; 2]>,
    value_cells: Vec<[u64; 2]>,
}

impl RefinedAccumulator {
    /// An empty accumulator for the scored classes of `cfg` and its `refine_thresholds`
    /// (0.5 for a class without one).
    pub fn new(cfg: &ObjectProtocol) -> Self {
        RefinedAccumulator {
            classes: cfg.classes.clone(),
            thresholds: cfg
                .classes
                .iter()
                .map(|c| cfg.refine_thresholds.get(c).copied().unwrap_or(0.5))
                .collect(),
            epsilon: cfg.epsilon,
            counts: CellCounts::new(cfg.classes.len()),
            with_map: 0,
            value_sums: vec![[0; 2]; cfg.classes.len()],
            value_cells: vec![[0; 2]; cfg.classes.len()],
        }
    }

    /// Adds one sample: its GT boxes (`s.gt`, `s.visible`) against `map`, the prediction's
    /// semantic map. `None` (no map) predicts no cell of any class; a scored class that the
    /// map has no plane for is predicted nowhere.
    pub fn add(&mut self, s: &ObjectSample, map: Option<&SemanticMap>) {
        self.with_map += u64::from(map.is_some());
        for (c, name) in self.classes.iter().enumerate() {
            let plane = map.and_then(|m| {
                let k = m.classes().iter().position(|n| n == name)?;
                m.plane(k)
            });
            let t = self.thresholds[c];
            match plane {
                Some(p) => {
                    self.counts
                        .add_dense(c, s, |i| SemanticMap::probability(p[i]) > t);
                    let (sums, cells) = (&mut self.value_sums[c], &mut self.value_cells[c]);
                    visit_visible(s, c, |i, g| {
                        let k = usize::from(!g);
                        sums[k] += u64::from(p[i]);
                        cells[k] += 1;
                    });
                }
                None => self.counts.add_dense(c, s, |_| false),
            }
        }
    }

    /// Adds another accumulator's counts.
    pub fn merge(&mut self, o: &RefinedAccumulator) {
        self.counts.merge(&o.counts);
        self.with_map += o.with_map;
        for (a, b) in self
            .value_sums
            .iter_mut()
            .zip(&o.value_sums)
            .chain(self.value_cells.iter_mut().zip(&o.value_cells))
        {
            a[0] += b[0];
            a[1] += b[1];
        }
    }

    /// Divides once and returns the metrics.
    pub fn finish(&self) -> RefinedMetrics {
        let (iou, miou) = self.counts.iou(self.epsilon);
        let mean = |k: usize| -> Vec<f64> {
            self.value_sums
                .iter()
                .zip(&self.value_cells)
                // One stored unit stands for probability(1).
                .map(|(s, n)| s[k] as f64 / n[k].max(1) as f64 * SemanticMap::probability(1))
                .collect()
        };
        RefinedMetrics {
            classes: self.classes.clone(),
            thresholds: self.thresholds.clone(),
            iou,
            miou,
            cells: self.counts.clone(),
            samples_with_map: self.with_map,
            mean_probability_gt: mean(0),
            mean_probability_other: mean(1),
        }
    }
}

/// The refined semantic map's IoU per class over visible cells, summed over the dataset.
#[derive(Clone, Debug, PartialEq)]
pub struct RefinedMetrics {
    /// Scored classes, in report order.
    pub classes: Vec<String>,
    /// The probability each class must exceed.
    pub thresholds: Vec<f64>,
    /// IoU per class.
    pub iou: Vec<f64>,
    /// Mean of `iou` over the classes.
    pub miou: f64,
    /// Raw cell counts per class.
    pub cells: CellCounts,
    /// Scored samples whose prediction had a map (the others predicted nothing).
    pub samples_with_map: u64,
    /// Per class, the map's mean probability of the class on the visible cells of its GT
    /// boxes (samples with a map; 0 without such cells): with
    /// [`RefinedMetrics::mean_probability_other`], whether the map separates the class
    /// at all, whatever the threshold.
    pub mean_probability_gt: Vec<f64>,
    /// The same on every other visible cell.
    pub mean_probability_other: Vec<f64>,
}

/// Instance precision / recall per IoU threshold, pooled over classes and per class.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct InstanceMetrics {
    /// IoU thresholds.
    pub thresholds: Vec<f64>,
    /// Pooled precision per threshold.
    pub precision: Vec<f64>,
    /// Pooled recall per threshold.
    pub recall: Vec<f64>,
    /// Pooled TPs per threshold.
    pub tp: Vec<u64>,
    /// Pooled FPs per threshold.
    pub fp: Vec<u64>,
    /// Pooled FNs per threshold.
    #[serde(rename = "fn")]
    pub fn_: Vec<u64>,
    /// The same per class.
    pub per_class: Vec<ClassInstances>,
    /// Recall per depth band of the GT objects ([`DEPTH_BANDS`]; not in the reference code):
    /// a GT object counts in the band of its box's middle row, and as found at a threshold
    /// when the instance matching above pairs it with an estimate at that IoU or more.
    pub by_depth: Vec<DepthInstances>,
}

/// Instance recall of the GT objects in one depth band.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DepthInstances {
    /// The band's nearest depth (metres).
    pub z_min: f64,
    /// The band's farthest depth (metres).
    pub z_max: f64,
    /// GT objects in the band (every scored class).
    pub gt_objects: u64,
    /// Of them, matched at each threshold.
    pub tp: Vec<u64>,
    /// Recall per threshold, `tp / (gt_objects + instance_epsilon)`.
    pub recall: Vec<f64>,
}

/// Instance counts of one class.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ClassInstances {
    /// Class name.
    pub class: String,
    /// Precision per threshold.
    pub precision: Vec<f64>,
    /// Recall per threshold.
    pub recall: Vec<f64>,
    /// TPs per threshold.
    pub tp: Vec<u64>,
    /// FPs per threshold.
    pub fp: Vec<u64>,
    /// FNs per threshold.
    #[serde(rename = "fn")]
    pub fn_: Vec<u64>,
    /// GT objects of the class.
    pub gt_objects: u64,
    /// Scored predicted objects of the class.
    pub pred_objects: u64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::Protocol;

    const ROWS: usize = 196;
    const COLS: usize = 200;
    const EPS: f64 = 1e-4;
    const IEPS: f64 = 1e-3;
    // Class indices of stsu-v1: car, truck, bus, pedestrian, motorcycle, bicycle.
    const CAR: usize = 0;
    const TRUCK: usize = 1;

    fn cfg() -> ObjectProtocol {
        Protocol::stsu_v1().objects.expect("stsu-v1 has objects")
    }

    /// The axis-aligned box with corner pixels `(c0, r0)` and `(c1, r1)`, rasterised by
    /// geom: boundary pixels are included, so it covers `(c1 - c0 + 1) * (r1 - r0 + 1)` cells.
    fn rect(class: usize, c0: u32, r0: u32, c1: u32, r1: u32) -> ObjectCells {
        let (x0, y0, x1, y1) = (c0 as f64, r0 as f64, c1 as f64, r1 as f64);
        let cells = geom::rasterise_convex(&[[x0, y0], [x1, y0], [x1, y1], [x0, y1]], ROWS, COLS);
        assert_eq!(
            cells.area() as u32,
            (c1 - c0 + 1) * (r1 - r0 + 1),
            "raster convention"
        );
        ObjectCells { class, cells }
    }

    /// 10 x 4 = 40 cells: columns 10..=19, rows 20..=23.
    fn car_a() -> ObjectCells {
        rect(CAR, 10, 20, 19, 23)
    }

    fn sample(gt: Vec<ObjectCells>, pred: Vec<ObjectCells>) -> ObjectSample {
        ObjectSample {
            gt,
            pred,
            visible: None,
            rows: ROWS,
            cols: COLS,
        }
    }

    #[test]
    fn recall_by_depth_counts_each_gt_box_in_the_band_of_its_middle_row() {
        // Rows 0..=3 lie 49-50 m ahead (band 40-50), rows 188..=191 2-3 m (band 1-10),
        // rows 100..=103 about 24 m (band 20-30). Only the near box is found, and the
        // middle one at IoU 0.5 (half its rows).
        let far = rect(CAR, 10, 0, 19, 3);
        let near = rect(TRUCK, 50, 188, 59, 191);
        let middle = rect(CAR, 100, 100, 109, 103);
        let half = rect(CAR, 100, 100, 109, 101);
        let m = run_with(
            &cfg(),
            &[sample(vec![far, near.clone(), middle], vec![near, half])],
        );
        let bands = &m.instance.by_depth;
        assert_eq!(bands.len(), DEPTH_BANDS.len());
        let gt: Vec<u64> = bands.iter().map(|b| b.gt_objects).collect();
        assert_eq!(gt, [1, 0, 1, 0, 1]);
        // Thresholds 0.1, 0.25, 0.5.
        assert_eq!(bands[0].tp, [1, 1, 1]);
        assert_eq!(bands[2].tp, [1, 1, 1]);
        assert_eq!(bands[4].tp, [0, 0, 0]);
        assert!((bands[0].recall[0] - 1.0 / (1.0 + IEPS)).abs() < 1e-12);
        assert_eq!(bands[1].recall, [0.0; 3], "an empty band has recall 0");
        // The bands add up to the pooled recall's counts.
        let found: u64 = bands.iter().map(|b| b.tp[1]).sum();
        assert_eq!(found, m.instance.tp[1]);
    }

    fn run_with(cfg: &ObjectProtocol, samples: &[ObjectSample]) -> ObjectMetrics {
        let mut acc = ObjectAccumulator::new(cfg);
        for s in samples {
            acc.add(s);
        }
        acc.finish()
    }

    fn run(samples: &[ObjectSample]) -> ObjectMetrics {
        run_with(&cfg(), samples)
    }

    fn class_counts(m: &ObjectMetrics, class: usize) -> (Vec<u64>, Vec<u64>, Vec<u64>) {
        let c = &m.instance.per_class[class];
        (c.tp.clone(), c.fp.clone(), c.fn_.clone())
    }

    #[test]
    fn no_data_scores_zero() {
        for m in [run(&[]), run(&[sample(vec![], vec![])])] {
            assert_eq!(m.iou, vec![0.0; 6]);
            assert_eq!(m.miou, 0.0);
            assert_eq!(m.instance.precision, vec![0.0; 3]);
            assert_eq!(m.instance.recall, vec![0.0; 3]);
            assert_eq!(m.instance.tp, vec![0; 3]);
            assert_eq!((m.seg_tp[CAR], m.seg_fp[CAR], m.seg_fn[CAR]), (0, 0, 0));
        }
    }

    #[test]
    fn perfect_prediction_scores_the_reference_epsilon_value() {
        let m = run(&[sample(vec![car_a()], vec![car_a()])]);
        assert_eq!((m.seg_tp[CAR], m.seg_fp[CAR], m.seg_fn[CAR]), (40, 0, 0));
        let iou = 40.0 / (40.0 + EPS);
        assert_eq!(m.iou, vec![iou, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(m.miou, iou / 6.0);
        assert_eq!(class_counts(&m, CAR), (vec![1; 3], vec![0; 3], vec![0; 3]));
        let p = 1.0 / (1.0 + IEPS);
        assert_eq!(m.instance.precision, vec![p; 3]);
        assert_eq!(m.instance.recall, vec![p; 3]);
        let car = &m.instance.per_class[CAR];
        assert_eq!((car.gt_objects, car.pred_objects), (1, 1));
    }

    #[test]
    fn a_prediction_of_the_wrong_class_is_an_fp_and_an_fn() {
        let truck = ObjectCells {
            class: TRUCK,
            ..car_a()
        };
        let m = run(&[sample(vec![car_a()], vec![truck])]);
        assert_eq!((m.seg_tp[CAR], m.seg_fp[CAR], m.seg_fn[CAR]), (0, 0, 40));
        assert_eq!(
            (m.seg_tp[TRUCK], m.seg_fp[TRUCK], m.seg_fn[TRUCK]),
            (0, 40, 0)
        );
        assert_eq!(m.iou, vec![0.0; 6]);
        assert_eq!(class_counts(&m, CAR), (vec![0; 3], vec![0; 3], vec![1; 3]));
        assert_eq!(
            class_counts(&m, TRUCK),
            (vec![0; 3], vec![1; 3], vec![0; 3])
        );
        // Pooled over the classes.
        assert_eq!(
            (
                m.instance.tp.clone(),
                m.instance.fp.clone(),
                m.instance.fn_.clone()
            ),
            (vec![0; 3], vec![1; 3], vec![1; 3])
        );
        assert_eq!(m.instance.precision, vec![0.0; 3]);
    }

    #[test]
    fn half_overlap_is_a_tp_below_iou_one_third_only() {
        // GT columns 10..=19, estimate 15..=24 (rows 20..=23): 20 shared cells of 40 + 40.
        let est = rect(CAR, 15, 20, 24, 23);
        let m = run(&[sample(vec![car_a()], vec![est])]);
        assert_eq!((m.seg_tp[CAR], m.seg_fp[CAR], m.seg_fn[CAR]), (20, 20, 20));
        assert_eq!(m.iou[CAR], 20.0 / (60.0 + EPS));
        // Instance IoU 20 / 60 = 1/3: >= 0.1 and >= 0.25, not >= 0.5.
        assert_eq!(
            class_counts(&m, CAR),
            (vec![1, 1, 0], vec![0, 0, 1], vec![0, 0, 1])
        );
        let p = 1.0 / (1.0 + IEPS);
        assert_eq!(m.instance.precision, vec![p, p, 0.0]);
        assert_eq!(m.instance.recall, vec![p, p, 0.0]);
    }

    #[test]
    fn surplus_estimates_are_fps_at_the_last_threshold_only_as_the_reference() {
        // Two estimates for one GT box: the exact one is matched, the far one is surplus.
        let far = rect(CAR, 100, 50, 109, 53);
        let s = sample(vec![car_a()], vec![far.clone(), car_a()]);
        let m = run(std::slice::from_ref(&s));
        assert_eq!(
            class_counts(&m, CAR),
            (vec![1; 3], vec![0, 0, 1], vec![0; 3])
        );
        let p = 1.0 / (1.0 + IEPS);
        assert_eq!(m.instance.precision, vec![p, p, 1.0 / (2.0 + IEPS)]);
        // The far estimate's cells are FPs of the semantic IoU in any case.
        assert_eq!((m.seg_tp[CAR], m.seg_fp[CAR], m.seg_fn[CAR]), (40, 40, 0));

        let mut all = cfg();
        all.surplus_estimates = SurplusEstimates::AllThresholds;
        let m = run_with(&all, &[s]);
        assert_eq!(class_counts(&m, CAR), (vec![1; 3], vec![1; 3], vec![0; 3]));
        assert_eq!(m.instance.precision, vec![1.0 / (2.0 + IEPS); 3]);
    }

    #[test]
    fn more_gt_than_estimates_adds_fns_at_every_threshold() {
        let b = rect(CAR, 100, 50, 109, 53);
        let m = run(&[sample(vec![car_a(), b], vec![car_a()])]);
        assert_eq!(class_counts(&m, CAR), (vec![1; 3], vec![0; 3], vec![1; 3]));
        assert_eq!(m.instance.recall, vec![1.0 / (2.0 + IEPS); 3]);
        assert_eq!((m.seg_tp[CAR], m.seg_fp[CAR], m.seg_fn[CAR]), (40, 0, 40));
    }

    #[test]
    fn visibility_restricts_the_semantic_iou_but_not_the_instance_iou() {
        // GT columns 10..=19, estimate 15..=24; only columns 0..=19 are visible.
        let mut visible = Mask::new(ROWS, COLS);
        for r in 0..ROWS {
            for c in 0..20 {
                visible.set(r, c, true);
            }
        }
        let mut s = sample(vec![car_a()], vec![rect(CAR, 15, 20, 24, 23)]);
        s.visible = Some(visible);
        let m = run(&[s]);
        // Visible: the 20 shared cells (TP) and the GT's other 20 (FN); the estimate's own
        // 20 cells lie in columns 20..=24, hidden.
        assert_eq!((m.seg_tp[CAR], m.seg_fp[CAR], m.seg_fn[CAR]), (20, 0, 20));
        assert_eq!(m.iou[CAR], 20.0 / (40.0 + EPS));
        // The instance IoU still sees whole boxes: 1/3, so no TP at 0.5 (within the visible
        // cells it would be 20 / 40 = 0.5, a TP).
        assert_eq!(
            class_counts(&m, CAR),
            (vec![1, 1, 0], vec![0, 0, 1], vec![0, 0, 1])
        );
    }

    #[test]
    fn two_samples_accumulate_before_dividing() {
        let perfect = sample(vec![car_a()], vec![car_a()]);
        // 5 x 4 = 20 GT cells, not predicted.
        let missed = sample(vec![rect(CAR, 0, 0, 4, 3)], vec![]);
        let m = run(&[perfect, missed]);
        assert_eq!((m.seg_tp[CAR], m.seg_fp[CAR], m.seg_fn[CAR]), (40, 0, 20));
        // Pooled cells: 40 / 60, not the mean of the per-sample IoUs (1 and 0).
        assert_eq!(m.iou[CAR], 40.0 / (60.0 + EPS));
        assert_eq!(class_counts(&m, CAR), (vec![1; 3], vec![0; 3], vec![1; 3]));
        assert_eq!(m.instance.precision, vec![1.0 / (1.0 + IEPS); 3]);
        assert_eq!(m.instance.recall, vec![1.0 / (2.0 + IEPS); 3]);
        let car = &m.instance.per_class[CAR];
        assert_eq!((car.gt_objects, car.pred_objects), (2, 1));
    }

    #[test]
    fn overlapping_boxes_of_one_class_count_their_cells_once() {
        // Two GT cars sharing 20 cells, one estimate equal to the first.
        let b = rect(CAR, 15, 20, 24, 23);
        let m = run(&[sample(vec![car_a(), b], vec![car_a()])]);
        // Union of the GT boxes: 60 cells, 40 of them estimated.
        assert_eq!((m.seg_tp[CAR], m.seg_fp[CAR], m.seg_fn[CAR]), (40, 0, 20));
    }

    #[test]
    fn merging_partial_accumulators_equals_one_pass() {
        let a = sample(
            vec![car_a(), rect(TRUCK, 50, 60, 59, 69)],
            vec![rect(CAR, 12, 20, 21, 23), rect(TRUCK, 52, 60, 61, 69)],
        );
        let b = sample(
            vec![rect(CAR, 0, 0, 4, 3)],
            vec![rect(CAR, 1, 0, 5, 3), rect(CAR, 100, 50, 109, 53)],
        );
        let one_pass = run(&[a.clone(), b.clone()]);
        let mut x = ObjectAccumulator::new(&cfg());
        x.add(&a);
        let mut y = ObjectAccumulator::new(&cfg());
        y.add(&b);
        x.merge(&y);
        assert_eq!(x.finish(), one_pass);
    }

    /// `(row, col, probability)` cells of one plane.
    type Cells<'a> = &'a [(usize, usize, f32)];

    /// A map of the stsu-v1 classes (plus one it does not score) with the given values.
    fn semantic_map(planes: &[(&str, Cells<'_>)]) -> SemanticMap {
        let n = ROWS * COLS;
        let mut probs = vec![0.0f32; planes.len() * n];
        for (k, (_, cells)) in planes.iter().enumerate() {
            for &(r, c, p) in *cells {
                probs[k * n + r * COLS + c] = p;
            }
        }
        let names = planes.iter().map(|(n, _)| (*n).to_owned()).collect();
        SemanticMap::from_probabilities(names, &probs).expect("valid map")
    }

    #[test]
    fn a_refined_map_is_scored_at_the_per_class_thresholds() {
        let cfg = cfg();
        // car threshold 0.5, bus 0.4 (stsu-v1, the reference code's).
        let bus = 2;
        let gt = vec![car_a(), rect(bus, 100, 50, 109, 53)];
        // car: the left half of car_a (rows 20..=23, columns 10..=14: 20 cells) at 0.6,
        // 10 cells outside at 0.9, its right half at 0.45 (below 0.5: not car).
        let mut car = Vec::new();
        for r in 20..=23 {
            car.extend((10..=14).map(|c| (r, c, 0.6)));
            car.extend((15..=19).map(|c| (r, c, 0.45)));
        }
        car.extend((0..10).map(|c| (0, c, 0.9)));
        // bus: all 40 cells at 0.45 (above 0.4).
        let bus_cells: Vec<_> = (50..=53)
            .flat_map(|r| (100..=109).map(move |c| (r, c, 0.45)))
            .collect();
        let map = semantic_map(&[("bus", &bus_cells), ("car", &car), ("trailer", &[])]);
        let mut acc = RefinedAccumulator::new(&cfg);
        acc.add(&sample(gt.clone(), vec![]), Some(&map));
        let m = acc.finish();
        assert_eq!(m.thresholds, vec![0.5, 0.5, 0.4, 0.5, 0.4, 0.4]);
        assert_eq!(
            (m.cells.tp[CAR], m.cells.fp[CAR], m.cells.fn_[CAR]),
            (20, 10, 20)
        );
        assert_eq!(
            (m.cells.tp[bus], m.cells.fp[bus], m.cells.fn_[bus]),
            (40, 0, 0)
        );
        assert_eq!(m.iou[CAR], 20.0 / (50.0 + EPS));
        assert_eq!(m.iou[bus], 40.0 / (40.0 + EPS));
        assert_eq!(m.miou, (m.iou[CAR] + m.iou[bus]) / 6.0);
        assert_eq!(m.samples_with_map, 1);
        // Mean probabilities: car on its 40 GT cells (20 at 0.6, 20 at 0.45), elsewhere
        // 10 cells at 0.9 among the other visible cells; stored values rounded.
        let q = |p: f32| (f64::from(p) * 65535.0).round() / 65535.0;
        let other = (ROWS * COLS - 40) as f64;
        assert!(
            (m.mean_probability_gt[CAR] - (20.0 * q(0.6) + 20.0 * q(0.45)) / 40.0).abs() < 1e-12
        );
        assert!((m.mean_probability_other[CAR] - 10.0 * q(0.9) / other).abs() < 1e-12);
        assert!((m.mean_probability_gt[bus] - q(0.45)).abs() < 1e-12);
        assert_eq!(m.mean_probability_other[bus], 0.0);
        assert_eq!(m.mean_probability_gt[TRUCK], 0.0); // no truck cells, no plane

        // A sample without a map predicts nothing; visibility restricts the cells.
        let mut acc = RefinedAccumulator::new(&cfg);
        acc.add(&sample(gt.clone(), vec![]), None);
        let mut hidden = sample(gt, vec![]);
        let mut mask = Mask::full(ROWS, COLS);
        for c in 10..=19 {
            mask.set(20, c, false); // one row of car_a (10 cells), 5 of them predicted
        }
        hidden.visible = Some(mask);
        let mut other = RefinedAccumulator::new(&cfg);
        other.add(&hidden, Some(&map));
        acc.merge(&other);
        let m = acc.finish();
        assert_eq!(
            (m.cells.tp[CAR], m.cells.fp[CAR], m.cells.fn_[CAR]),
            (15, 10, 40 + 15)
        );
        assert_eq!(m.samples_with_map, 1);
    }

    /// The dense count of [`CellCounts::add_dense`] is the boxes' own semantic count (two
    /// code paths that must agree): random boxes of every class, with and without a mask.
    #[test]
    fn dense_counts_agree_with_the_box_counts() {
        let cfg = cfg();
        let mut rng = geom::Rng::new(9);
        let mut boxes = |n: usize| -> Vec<ObjectCells> {
            (0..n)
                .map(|_| {
                    let c0 = rng.int(0, COLS - 30) as u32;
                    let r0 = rng.int(0, ROWS - 20) as u32;
                    let (w, h) = (rng.int(0, 29) as u32, rng.int(0, 19) as u32);
                    rect(rng.int(0, 5), c0, r0, c0 + w, r0 + h)
                })
                .collect()
        };
        let mut acc = ObjectAccumulator::new(&cfg);
        let mut dense = CellCounts::new(cfg.classes.len());
        for k in 0..6 {
            let gt = boxes(8);
            let mut pred = boxes(8);
            pred.extend(gt.iter().take(3).cloned());
            let mut s = sample(gt, pred);
            if k % 2 == 0 {
                let mut m = Mask::new(ROWS, COLS);
                for r in 0..ROWS {
                    for c in 0..COLS {
                        m.set(r, c, (r + c + k) % 3 != 0);
                    }
                }
                s.visible = Some(m);
            }
            acc.add(&s);
            for class in 0..cfg.classes.len() {
                let mut predicted = Mask::new(ROWS, COLS);
                for o in s.pred.iter().filter(|o| o.class == class) {
                    predicted.fill_spans(&o.cells);
                }
                dense.add_dense(class, &s, |i| predicted.get(i / COLS, i % COLS));
            }
        }
        let m = acc.finish();
        assert_eq!(
            (&dense.tp, &dense.fp, &dense.fn_),
            (&m.seg_tp, &m.seg_fp, &m.seg_fn)
        );
        assert!(dense.tp.iter().sum::<u64>() > 0 && dense.fp.iter().sum::<u64>() > 0);
        assert_eq!(dense.iou(cfg.epsilon), (m.iou, m.miou));
    }
}
