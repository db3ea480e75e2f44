//! Object metrics of protocol `stsu` (SPEC §5): per-class IoU on the BEV grid over visible
//! cells (summed over the dataset), and instance precision / recall with Hungarian matching
//! on mask IoU.
//!
//! Boxes are rasterised as the reference code does: corners in normalised units times
//! (200, 196), rounded, filled as a convex polygon ([`geom::rasterise_convex`]).

use geom::{Mask, Spans};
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

/// Accumulates the object metrics over a dataset.
#[derive(Clone, Debug)]
pub struct ObjectAccumulator {
    cfg: ObjectProtocol,
    seg_tp: Vec<u64>,
    seg_fp: Vec<u64>,
    seg_fn: Vec<u64>,
    /// `[threshold][class]`
    inst_tp: Vec<Vec<u64>>,
    inst_fp: Vec<Vec<u64>>,
    inst_fn: Vec<Vec<u64>>,
    gt_objects: Vec<u64>,
    pred_objects: Vec<u64>,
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
            seg_tp: vec![0; c],
            seg_fp: vec![0; c],
            seg_fn: vec![0; c],
            inst_tp: vec![vec![0; c]; t],
            inst_fp: vec![vec![0; c]; t],
            inst_fn: vec![vec![0; c]; t],
            gt_objects: vec![0; c],
            pred_objects: vec![0; c],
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
            self.seg_tp[cl] += tp;
            self.seg_fp[cl] += fp;
            self.seg_fn[cl] += fn_;
        }
    }

    fn add_instances(&mut self, cl: usize, gt: &[&Spans], est: &[&Spans]) {
        let n_thr = self.cfg.iou_thresholds.len();
        let (n_est, n_gt) = (est.len(), gt.len());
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
            let tp = rows
                .iter()
                .zip(&cols)
                .filter(|&(&r, &c)| iou[r * n_gt + c] >= thr)
                .count() as u64;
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
        add(&mut self.seg_tp, &o.seg_tp);
        add(&mut self.seg_fp, &o.seg_fp);
        add(&mut self.seg_fn, &o.seg_fn);
        add(&mut self.gt_objects, &o.gt_objects);
        add(&mut self.pred_objects, &o.pred_objects);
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
        let iou: Vec<f64> = (0..n_class)
            .map(|c| {
                let tp = self.seg_tp[c] as f64;
                tp / (tp + self.seg_fp[c] as f64 + self.seg_fn[c] as f64 + eps)
            })
            .collect();
        let miou = iou.iter().sum::<f64>() / n_class as f64;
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
            seg_tp: self.seg_tp.clone(),
            seg_fp: self.seg_fp.clone(),
            seg_fn: self.seg_fn.clone(),
            instance: InstanceMetrics {
                thresholds: self.cfg.iou_thresholds.clone(),
                precision: ratios(&tp, &fp, ieps),
                recall: ratios(&tp, &fn_, ieps),
                tp,
                fp,
                fn_,
                per_class,
            },
        }
    }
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
