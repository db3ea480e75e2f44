//! Lane-graph metrics of protocol `stsu` (docs/protocol.md §5): point precision / recall per
//! threshold, the detection ratio and connectivity, accumulated over the dataset and divided once.
//!
//! Everything here works in normalised BEV units (`u = (x + 25) / 50`, `v = (50 - z) / 49`),
//! as the reference code does; the conversion from metres happens in [`crate::input`].

use geom::{BezierSampler, Point};
use serde::Serialize;

use crate::numpy;
use crate::protocol::{EmptyGt, LaneProtocol, Matching};

/// One sample's lanes in normalised units, as the metrics read them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LaneSample {
    /// Control points per curve (all curves of the sample have the same count).
    pub n_control: usize,
    /// GT control points, `n_gt * n_control`, curve after curve.
    pub gt_control: Vec<Point>,
    /// GT incidence, `n_gt * n_gt` row-major: `[m * n_gt + n]` when GT lane n succeeds m.
    pub gt_incidence: Vec<bool>,
    /// Control points of the predicted curves that passed the score threshold.
    pub pred_control: Vec<Point>,
    /// Association probabilities among the kept predictions, `n_pred * n_pred` row-major.
    pub pred_assoc: Vec<f64>,
}

impl LaneSample {
    /// Number of GT centerlines.
    pub fn n_gt(&self) -> usize {
        self.gt_control
            .len()
            .checked_div(self.n_control)
            .unwrap_or(0)
    }
    /// Number of (kept) predicted centerlines.
    pub fn n_pred(&self) -> usize {
        self.pred_control
            .len()
            .checked_div(self.n_control)
            .unwrap_or(0)
    }
    fn gt(&self, k: usize) -> &[Point] {
        &self.gt_control[k * self.n_control..(k + 1) * self.n_control]
    }
    fn pred(&self, i: usize) -> &[Point] {
        &self.pred_control[i * self.n_control..(i + 1) * self.n_control]
    }
}

/// Each estimate's ONE ground-truth lane: `argmin_k D[i, k]` (first minimum on ties, as
/// `np.argmin`). Several estimates may pick the same GT lane. Empty when there is no GT.
pub fn match_estimates(sample: &LaneSample, matching: Matching) -> Vec<usize> {
    let n_gt = sample.n_gt();
    if n_gt == 0 {
        return Vec::new();
    }
    (0..sample.n_pred())
        .map(|i| {
            let est = sample.pred(i);
            let mut best = 0;
            let mut best_d = f64::INFINITY;
            for k in 0..n_gt {
                let d = curve_distance(est, sample.gt(k), matching);
                // Strict `<` keeps the first minimum; NaN never wins (np.argmin would pick it,
                // but inputs are validated finite).
                if d < best_d || k == 0 {
                    best_d = d;
                    best = k;
                }
            }
            best
        })
        .collect()
}

/// `D[i, k]` of docs/protocol.md §5 between two control polygons of equal length.
pub fn curve_distance(a: &[Point], b: &[Point], matching: Matching) -> f64 {
    let n = a.len();
    match matching {
        Matching::MeanSquared => {
            // np.mean(np.sum(np.square(a - b), axis=-1), axis=-1)
            let per_point: Vec<f64> = a
                .iter()
                .zip(b)
                .map(|(p, q)| {
                    let dx = p[0] - q[0];
                    let dy = p[1] - q[1];
                    dx * dx + dy * dy
                })
                .collect();
            numpy::mean(&per_point)
        }
        Matching::L1 => {
            let total: f64 = a
                .iter()
                .zip(b)
                .map(|(p, q)| (p[0] - q[0]).abs() + (p[1] - q[1]).abs())
                .sum();
            total / (2 * n) as f64
        }
    }
}

/// Raw connectivity counts, with the TPs broken down by kind (docs/protocol.md §5).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct ConnectivityCounts {
    /// True positives as the reference code counts them.
    pub tp: u64,
    /// False positives.
    pub fp: u64,
    /// False negatives (GT edges not recovered).
    pub fn_: u64,
    /// TPs from an estimate associated with itself.
    pub tp_self: u64,
    /// TPs from two different estimates matched to the same GT lane.
    pub tp_same_lane: u64,
    /// TPs from a true GT edge.
    pub tp_edges: u64,
}

/// Accumulates the lane metrics over a dataset.
#[derive(Clone, Debug)]
pub struct LaneAccumulator {
    cfg: LaneProtocol,
    sampler: Option<BezierSampler>,
    tp: Vec<u64>,
    fp: Vec<u64>,
    fn_: Vec<u64>,
    matched_gt: u64,
    unmatched_gt: u64,
    conn: ConnectivityCounts,
    samples: u64,
    skipped: u64,
    // scratch buffers
    gt_pts: Vec<Point>,
    est_pts: Vec<Point>,
    gt_min: Vec<f64>,
    est_min: Vec<f64>,
}

impl LaneAccumulator {
    /// An empty accumulator for the protocol's lane settings.
    pub fn new(cfg: &LaneProtocol) -> Self {
        let k = cfg.thresholds.len();
        LaneAccumulator {
            cfg: cfg.clone(),
            sampler: None,
            tp: vec![0; k],
            fp: vec![0; k],
            fn_: vec![0; k],
            matched_gt: 0,
            unmatched_gt: 0,
            conn: ConnectivityCounts::default(),
            samples: 0,
            skipped: 0,
            gt_pts: Vec::new(),
            est_pts: Vec::new(),
            gt_min: Vec::new(),
            est_min: Vec::new(),
        }
    }

    /// Whether the protocol leaves this sample out entirely (objects included).
    pub fn skips(&self, sample: &LaneSample) -> bool {
        sample.n_gt() == 0 && self.cfg.samples_without_gt == EmptyGt::Skip
    }

    fn sampler(&mut self, n_control: usize) -> &BezierSampler {
        let n = self.cfg.samples_per_curve;
        let stale = self
            .sampler
            .as_ref()
            .is_none_or(|s| s.n_control() != n_control);
        if stale {
            self.sampler = Some(BezierSampler::new(n_control, n));
        }
        self.sampler
            .get_or_insert_with(|| BezierSampler::new(n_control, n))
    }

    /// Adds one sample. Samples without GT are counted as skipped or scored per the protocol.
    pub fn add(&mut self, sample: &LaneSample) {
        let n_gt = sample.n_gt();
        let n_pred = sample.n_pred();
        let n_thr = self.cfg.thresholds.len();
        let ns = self.cfg.samples_per_curve as u64;
        if n_gt == 0 {
            if self.cfg.samples_without_gt == EmptyGt::Skip {
                self.skipped += 1;
                return;
            }
            self.samples += 1;
            for k in 0..n_thr {
                self.fp[k] += ns * n_pred as u64;
            }
            let thr = self.cfg.association_threshold;
            self.conn.fp += sample.pred_assoc.iter().filter(|&&a| a > thr).count() as u64;
            return;
        }
        self.samples += 1;
        if n_pred == 0 {
            for k in 0..n_thr {
                self.fn_[k] += ns * n_gt as u64;
            }
            self.unmatched_gt += n_gt as u64;
            self.conn.fn_ += sample.gt_incidence.iter().filter(|&&e| e).count() as u64;
            return;
        }
        let idx = match_estimates(sample, self.cfg.matching);
        self.add_points(sample, &idx);
        self.add_connectivity(sample, &idx);
    }

    fn add_points(&mut self, sample: &LaneSample, idx: &[usize]) {
        let n_gt = sample.n_gt();
        let mut seen = vec![false; n_gt];
        for &g in idx {
            seen[g] = true;
        }
        let m_g = seen.iter().filter(|&&s| s).count() as u64;
        self.matched_gt += m_g;
        self.unmatched_gt += n_gt as u64 - m_g;

        let ns = self.cfg.samples_per_curve;
        let cutoff = self.cfg.thresholds.last().copied().unwrap_or(0.0);
        let sampler = self.sampler(sample.n_control).clone();
        // Sample every GT curve once.
        let mut gt_pts = std::mem::take(&mut self.gt_pts);
        gt_pts.clear();
        let mut buf = std::mem::take(&mut self.est_pts);
        for k in 0..n_gt {
            sampler.sample_into(sample.gt(k), &mut buf);
            gt_pts.extend_from_slice(&buf);
        }
        let mut est_min = std::mem::take(&mut self.est_min);
        let mut gt_min = std::mem::take(&mut self.gt_min);
        for (i, &g) in idx.iter().enumerate() {
            sampler.sample_into(sample.pred(i), &mut buf);
            let gt = &gt_pts[g * ns..(g + 1) * ns];
            nearest_distances(&buf, gt, cutoff, &mut est_min, &mut gt_min);
            for (k, &tau) in self.cfg.thresholds.iter().enumerate() {
                let mut tp = 0;
                let mut fp = 0;
                for &d in &est_min {
                    tp += (d < tau) as u64;
                    fp += (d > tau) as u64;
                }
                let fn_ = gt_min.iter().filter(|&&d| d > tau).count() as u64;
                self.tp[k] += tp;
                self.fp[k] += fp;
                self.fn_[k] += fn_;
            }
        }
        self.gt_pts = gt_pts;
        self.est_pts = buf;
        self.est_min = est_min;
        self.gt_min = gt_min;
    }

    fn add_connectivity(&mut self, sample: &LaneSample, idx: &[usize]) {
        let n_gt = sample.n_gt();
        let n_pred = idx.len();
        let thr = self.cfg.association_threshold;
        let a = &sample.pred_assoc;
        let inc = &sample.gt_incidence;
        for i in 0..n_pred {
            let gi = idx[i];
            for j in 0..n_pred {
                if a[i * n_pred + j] > thr {
                    let gj = idx[j];
                    if gj == gi {
                        self.conn.tp += 1;
                        if i == j {
                            self.conn.tp_self += 1;
                        } else {
                            self.conn.tp_same_lane += 1;
                        }
                    } else if inc[gi * n_gt + gj] {
                        self.conn.tp += 1;
                        self.conn.tp_edges += 1;
                    } else {
                        self.conn.fp += 1;
                    }
                }
            }
        }
        // FN: GT edges (m, n) with no associated pair of estimates matched to m and n.
        let mut ests_of: Vec<Vec<usize>> = vec![Vec::new(); n_gt];
        for (i, &g) in idx.iter().enumerate() {
            ests_of[g].push(i);
        }
        for m in 0..n_gt {
            for n in 0..n_gt {
                if !inc[m * n_gt + n] {
                    continue;
                }
                let found = ests_of[m]
                    .iter()
                    .any(|&i| ests_of[n].iter().any(|&j| a[i * n_pred + j] > thr));
                if !found {
                    self.conn.fn_ += 1;
                }
            }
        }
    }

    /// Divides once and returns the report.
    pub fn finish(&self) -> (LaneMetrics, ConnectivityMetrics) {
        let eps = self.cfg.epsilon;
        let f_eps = self.cfg.f_epsilon;
        let precision: Vec<f64> = (0..self.tp.len())
            .map(|k| self.tp[k] as f64 / (self.fp[k] as f64 + self.tp[k] as f64 + eps))
            .collect();
        let recall: Vec<f64> = (0..self.tp.len())
            .map(|k| self.tp[k] as f64 / (self.fn_[k] as f64 + self.tp[k] as f64 + eps))
            .collect();
        let m_precision = numpy::mean(&precision);
        let m_recall = numpy::mean(&recall);
        let m_f = m_precision * m_recall * 2.0 / (m_precision + m_recall + f_eps);
        let detection =
            self.matched_gt as f64 / (self.matched_gt as f64 + self.unmatched_gt as f64 + f_eps);
        let lanes = LaneMetrics {
            m_precision,
            m_recall,
            m_f,
            detection,
            thresholds: self.cfg.thresholds.clone(),
            precision,
            recall,
            tp: self.tp.clone(),
            fp: self.fp.clone(),
            fn_: self.fn_.clone(),
            matched_gt: self.matched_gt,
            unmatched_gt: self.unmatched_gt,
        };
        let c = self.conn;
        let connectivity = ConnectivityMetrics::from_counts(c.tp, c.fp, c.fn_, eps, f_eps, Some(c));
        let strict = ConnectivityMetrics::from_counts(c.tp_edges, c.fp, c.fn_, eps, f_eps, None);
        (
            lanes,
            ConnectivityMetrics {
                strict: Some(Box::new(strict)),
                ..connectivity
            },
        )
    }

    /// Adds another accumulator's counts (for parallel evaluation; counts are integers, so
    /// the result does not depend on how the samples were split).
    pub fn merge(&mut self, o: &LaneAccumulator) {
        for k in 0..self.tp.len() {
            self.tp[k] += o.tp[k];
            self.fp[k] += o.fp[k];
            self.fn_[k] += o.fn_[k];
        }
        self.matched_gt += o.matched_gt;
        self.unmatched_gt += o.unmatched_gt;
        let (a, b) = (&mut self.conn, &o.conn);
        a.tp += b.tp;
        a.fp += b.fp;
        a.fn_ += b.fn_;
        a.tp_self += b.tp_self;
        a.tp_same_lane += b.tp_same_lane;
        a.tp_edges += b.tp_edges;
        self.samples += o.samples;
        self.skipped += o.skipped;
    }

    /// Samples scored.
    pub fn samples(&self) -> u64 {
        self.samples
    }
    /// Samples left out because they have no GT centerline.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }
}

/// For every point of `est` the distance to the nearest point of `gt`, and vice versa, with
/// the Euclidean distance of `scipy.spatial.distance.cdist` (`sqrt(dx² + dy²)`, taken after the
/// minimum: sqrt is monotonic and correctly rounded, so the values are identical).
///
/// Only distances up to `cutoff` need to be exact: a point whose nearest neighbour is farther
/// than `cutoff` gets some value above `cutoff` (possibly infinity). The points are cut into
/// runs of [`CHUNK`] consecutive samples; two runs whose bounding boxes are farther apart than
/// `cutoff` are not compared point by point. Consecutive samples of a curve are close to each
/// other, so the boxes are small and most pairs of runs of two distant curves are skipped.
pub fn nearest_distances(
    est: &[Point],
    gt: &[Point],
    cutoff: f64,
    est_min: &mut Vec<f64>,
    gt_min: &mut Vec<f64>,
) {
    est_min.clear();
    est_min.resize(est.len(), f64::INFINITY);
    gt_min.clear();
    gt_min.resize(gt.len(), f64::INFINITY);
    // A margin keeps the pruning conservative under rounding.
    let reach = cutoff * (1.0 + 1e-9) + 1e-12;
    let reach2 = reach * reach;
    let est_boxes: Vec<[f64; 4]> = est.chunks(CHUNK).map(bounds).collect();
    let gt_boxes: Vec<[f64; 4]> = gt.chunks(CHUNK).map(bounds).collect();
    for (a, ea) in est_boxes.iter().enumerate() {
        for (b, gb) in gt_boxes.iter().enumerate() {
            let dx = (ea[0] - gb[2]).max(gb[0] - ea[2]).max(0.0);
            let dy = (ea[1] - gb[3]).max(gb[1] - ea[3]).max(0.0);
            if dx * dx + dy * dy > reach2 {
                continue;
            }
            let e0 = a * CHUNK;
            let g0 = b * CHUNK;
            let e_pts = &est[e0..(e0 + CHUNK).min(est.len())];
            let g_pts = &gt[g0..(g0 + CHUNK).min(gt.len())];
            let g_min = &mut gt_min[g0..g0 + g_pts.len()];
            for (i, p) in e_pts.iter().enumerate() {
                let mut best = est_min[e0 + i];
                for (q, m) in g_pts.iter().zip(g_min.iter_mut()) {
                    let dx = p[0] - q[0];
                    let dy = p[1] - q[1];
                    let d = dx * dx + dy * dy;
                    best = if d < best { d } else { best };
                    *m = if d < *m { d } else { *m };
                }
                est_min[e0 + i] = best;
            }
        }
    }
    for d in est_min.iter_mut().chain(gt_min.iter_mut()) {
        *d = d.sqrt();
    }
}

/// Samples per run in [`nearest_distances`].
pub const CHUNK: usize = 10;

fn bounds(pts: &[Point]) -> [f64; 4] {
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for p in pts {
        b[0] = b[0].min(p[0]);
        b[1] = b[1].min(p[1]);
        b[2] = b[2].max(p[0]);
        b[3] = b[3].max(p[1]);
    }
    b
}

/// Point precision / recall and detection (the `lanes` block of the report).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LaneMetrics {
    /// M-Pre: mean precision over the thresholds.
    pub m_precision: f64,
    /// M-Rec: mean recall over the thresholds.
    pub m_recall: f64,
    /// M-F: harmonic mean of M-Pre and M-Rec (`+ f_epsilon`).
    pub m_f: f64,
    /// Detection ratio: unique matched GT curves / all GT curves.
    pub detection: f64,
    /// The distance thresholds (normalised units).
    pub thresholds: Vec<f64>,
    /// Precision per threshold.
    pub precision: Vec<f64>,
    /// Recall per threshold.
    pub recall: Vec<f64>,
    /// Raw TP point counts per threshold.
    pub tp: Vec<u64>,
    /// Raw FP point counts per threshold.
    pub fp: Vec<u64>,
    /// Raw FN point counts per threshold.
    #[serde(rename = "fn")]
    pub fn_: Vec<u64>,
    /// GT curves matched by at least one estimate (summed over samples).
    pub matched_gt: u64,
    /// GT curves matched by none.
    pub unmatched_gt: u64,
}

/// Connectivity precision / recall / IoU / F with raw counts.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ConnectivityMetrics {
    /// C-Pre.
    pub precision: f64,
    /// C-Rec.
    pub recall: f64,
    /// C-IoU = TP / (TP + FP + FN).
    pub iou: f64,
    /// C-F.
    pub f: f64,
    /// True positives.
    pub tp: u64,
    /// False positives.
    pub fp: u64,
    /// False negatives.
    #[serde(rename = "fn")]
    pub fn_: u64,
    /// The reference code's TPs split into self-pairs, same-GT-lane pairs and true edges.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tp_breakdown: Option<TpBreakdown>,
    /// The strict variant: only true GT edges are TPs; self-pairs and same-lane pairs are
    /// neither TP nor FP.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub strict: Option<Box<ConnectivityMetrics>>,
}

/// Kinds of connectivity TPs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct TpBreakdown {
    /// An estimate associated with itself.
    pub self_pairs: u64,
    /// Two estimates matched to the same GT lane.
    pub same_lane: u64,
    /// A true GT edge.
    pub edges: u64,
}

impl ConnectivityMetrics {
    fn from_counts(
        tp: u64,
        fp: u64,
        fn_: u64,
        eps: f64,
        f_eps: f64,
        kinds: Option<ConnectivityCounts>,
    ) -> Self {
        let (tp_f, fp_f, fn_f) = (tp as f64, fp as f64, fn_ as f64);
        let iou = tp_f / (tp_f + fn_f + fp_f + eps);
        let precision = tp_f / (tp_f + fp_f + eps);
        let recall = tp_f / (tp_f + fn_f + eps);
        let f = precision * recall * 2.0 / (precision + recall + f_eps);
        ConnectivityMetrics {
            precision,
            recall,
            iou,
            f,
            tp,
            fp,
            fn_,
            tp_breakdown: kinds.map(|c| TpBreakdown {
                self_pairs: c.tp_self,
                same_lane: c.tp_same_lane,
                edges: c.tp_edges,
            }),
            strict: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::Protocol;

    const EPS: f64 = 1e-4;
    const F_EPS: f64 = 1e-3;

    fn cfg() -> LaneProtocol {
        Protocol::stsu_v1().lanes
    }

    /// A straight vertical curve at `u` from v = 0.1 to v = 0.9, 3 control points.
    fn vertical(u: f64) -> Vec<Point> {
        vec![[u, 0.1], [u, 0.5], [u, 0.9]]
    }

    fn sample(
        gt: &[Vec<Point>],
        edges: &[(usize, usize)],
        pred: &[Vec<Point>],
        assoc: &[(usize, usize, f64)],
    ) -> LaneSample {
        let n_gt = gt.len();
        let n_pred = pred.len();
        let mut inc = vec![false; n_gt * n_gt];
        for &(m, n) in edges {
            inc[m * n_gt + n] = true;
        }
        let mut a = vec![0.0; n_pred * n_pred];
        for &(i, j, p) in assoc {
            a[i * n_pred + j] = p;
        }
        LaneSample {
            n_control: 3,
            gt_control: gt.concat(),
            gt_incidence: inc,
            pred_control: pred.concat(),
            pred_assoc: a,
        }
    }

    fn run(samples: &[LaneSample]) -> (LaneMetrics, ConnectivityMetrics, LaneAccumulator) {
        run_with(cfg(), samples)
    }

    fn run_with(
        cfg: LaneProtocol,
        samples: &[LaneSample],
    ) -> (LaneMetrics, ConnectivityMetrics, LaneAccumulator) {
        let mut acc = LaneAccumulator::new(&cfg);
        for s in samples {
            acc.add(s);
        }
        let (l, c) = acc.finish();
        (l, c, acc)
    }

    #[test]
    fn no_data_scores_zero() {
        let (l, c, acc) = run(&[]);
        assert_eq!(acc.samples(), 0);
        assert_eq!(
            (l.m_precision, l.m_recall, l.m_f, l.detection),
            (0.0, 0.0, 0.0, 0.0)
        );
        assert_eq!((c.precision, c.recall, c.iou, c.f), (0.0, 0.0, 0.0, 0.0));
        assert_eq!(l.precision, vec![0.0; 10]);
    }

    #[test]
    fn perfect_prediction_scores_the_reference_epsilon_value() {
        let s = sample(&[vertical(0.3)], &[], &[vertical(0.3)], &[]);
        let (l, c, _) = run(&[s]);
        assert_eq!(l.tp, vec![100; 10]);
        assert_eq!(l.fp, vec![0; 10]);
        assert_eq!(l.fn_, vec![0; 10]);
        let p = 100.0 / (100.0 + EPS);
        assert_eq!(l.precision, vec![p; 10]);
        assert_eq!(l.m_precision, crate::numpy::mean(&[p; 10]));
        assert_eq!(
            l.m_f,
            l.m_precision * l.m_recall * 2.0 / (l.m_precision + l.m_recall + F_EPS)
        );
        assert!((l.m_f - 0.9995).abs() < 1e-6, "{}", l.m_f);
        assert_eq!(l.detection, 1.0 / (1.0 + F_EPS));
        // No association above the threshold: nothing to count.
        assert_eq!((c.tp, c.fp, c.fn_), (0, 0, 0));
    }

    #[test]
    fn constant_offset_is_a_tp_only_above_the_offset() {
        // Every estimate point is 0.035 from the GT line: FP and FN at 0.01..0.03, TP above.
        let s = sample(&[vertical(0.3)], &[], &[vertical(0.335)], &[]);
        let (l, _, _) = run(&[s]);
        assert_eq!(l.tp, vec![0, 0, 0, 100, 100, 100, 100, 100, 100, 100]);
        assert_eq!(l.fp, vec![100, 100, 100, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(l.fn_, vec![100, 100, 100, 0, 0, 0, 0, 0, 0, 0]);
        let p = 100.0 / (100.0 + EPS);
        let expect = [0.0, 0.0, 0.0, p, p, p, p, p, p, p];
        assert_eq!(l.precision, expect);
        assert_eq!(l.recall, expect);
        assert_eq!(l.m_precision, crate::numpy::mean(&expect));
        assert!((l.m_precision - 0.7).abs() < 1e-6);
    }

    #[test]
    fn a_distance_exactly_at_the_threshold_is_neither_tp_fp_nor_fn() {
        let mut c = cfg();
        c.thresholds = vec![0.5];
        let mut s = sample(&[vec![[0.0, 0.0]]], &[], &[vec![[0.5, 0.0]]], &[]);
        s.n_control = 1;
        let (l, _, _) = run_with(c.clone(), &[s.clone()]);
        assert_eq!((l.tp[0], l.fp[0], l.fn_[0]), (0, 0, 0));
        c.thresholds = vec![0.5000001];
        let (l, _, _) = run_with(c, &[s]);
        assert_eq!((l.tp[0], l.fp[0], l.fn_[0]), (100, 0, 0));
    }

    #[test]
    fn partial_overlap_counts_points_on_both_sides() {
        // The estimate covers the upper half of the GT line only.
        let gt = vertical(0.5);
        let est = vec![[0.5, 0.1], [0.5, 0.3], [0.5, 0.5]];
        let (l, _, _) = run(&[sample(&[gt], &[], &[est], &[])]);
        // Every estimate point lies on the GT line (within < 0.01 of a GT sample: spacing
        // 0.8/99 ≈ 0.0081, so the nearest is at most 0.004 away): all TP, no FP.
        assert_eq!(l.tp, vec![100; 10]);
        assert_eq!(l.fp, vec![0; 10]);
        // GT points farther than tau from the half-line are FN: those with v > 0.5 + tau.
        let gt_pts = BezierSampler::new(3, 100);
        let mut pts = Vec::new();
        gt_pts.sample_into(&vertical(0.5), &mut pts);
        for (k, &tau) in cfg().thresholds.iter().enumerate() {
            // nearest estimate point of a GT point beyond the end is the end point (0.5, 0.5)
            // or a sample near it; count GT points farther than tau from the estimate samples.
            let mut est_pts = Vec::new();
            gt_pts.sample_into(&[[0.5, 0.1], [0.5, 0.3], [0.5, 0.5]], &mut est_pts);
            let expected = pts
                .iter()
                .filter(|g| {
                    est_pts
                        .iter()
                        .map(|e| ((g[0] - e[0]).powi(2) + (g[1] - e[1]).powi(2)).sqrt())
                        .fold(f64::INFINITY, f64::min)
                        > tau
                })
                .count() as u64;
            assert_eq!(l.fn_[k], expected, "tau {tau}");
            // and that is about the GT points with v > 0.5 + tau: 0.4 - tau over a length 0.8
            let approx = (100.0 * (0.4 - tau) / 0.8) as i64;
            assert!(
                (l.fn_[k] as i64 - approx).abs() <= 2,
                "tau {tau}: {} vs {approx}",
                l.fn_[k]
            );
        }
    }

    #[test]
    fn two_samples_accumulate_before_dividing() {
        let perfect = sample(&[vertical(0.3)], &[], &[vertical(0.3)], &[]);
        let nothing = sample(&[vertical(0.3), vertical(0.6)], &[(0, 1)], &[], &[]);
        let (l, c, acc) = run(&[perfect, nothing]);
        assert_eq!(acc.samples(), 2);
        // A sample with no estimate adds 100 FN per GT curve.
        assert_eq!(l.tp, vec![100; 10]);
        assert_eq!(l.fn_, vec![200; 10]);
        assert_eq!(l.recall[0], 100.0 / (300.0 + EPS));
        assert_eq!((l.matched_gt, l.unmatched_gt), (1, 2));
        assert_eq!(l.detection, 1.0 / (3.0 + F_EPS));
        // Its GT edge is a connectivity FN.
        assert_eq!((c.tp, c.fp, c.fn_), (0, 0, 1));
    }

    #[test]
    fn duplicates_score_the_gt_lane_twice_and_pair_as_tp() {
        let s = sample(
            &[vertical(0.3)],
            &[],
            &[vertical(0.3), vertical(0.301)],
            &[(0, 1, 0.9), (1, 1, 0.41)],
        );
        let (l, c, _) = run(&[s]);
        // Both estimates match GT 0; its points are scored once per estimate.
        assert_eq!(l.tp, vec![200; 10]);
        assert_eq!(l.fp, vec![0; 10]);
        assert_eq!(l.fn_, vec![0; 10]);
        assert_eq!(l.detection, 1.0 / (1.0 + F_EPS));
        // Same-lane pair and self-pair are TPs under stsu-v1, neither under strict.
        assert_eq!((c.tp, c.fp, c.fn_), (2, 0, 0));
        let b = c.tp_breakdown.expect("breakdown");
        assert_eq!((b.self_pairs, b.same_lane, b.edges), (1, 1, 0));
        let strict = c.strict.as_ref().expect("strict");
        assert_eq!((strict.tp, strict.fp, strict.fn_), (0, 0, 0));
    }

    #[test]
    fn reversed_curves_match_by_direction_but_points_ignore_it() {
        // GT: the line upwards (0) and, 0.02 to the right, the line downwards (1).
        let up = vertical(0.3);
        let down: Vec<Point> = vertical(0.32).into_iter().rev().collect();
        let est: Vec<Point> = vertical(0.3).into_iter().rev().collect(); // lane 0, reversed
        let s = sample(&[up, down], &[], &[est], &[]);
        // The control points see direction: the reversed estimate picks GT 1.
        assert_eq!(match_estimates(&s, Matching::MeanSquared), vec![1]);
        let (l, _, _) = run(&[s]);
        // Its points lie 0.02 from GT 1: FP at 0.01 and 0.02 (0.02 is not < 0.02 ... but the
        // distance is 0.02 + rounding), TP from 0.03 on, whatever the direction.
        assert_eq!(&l.tp[2..], &[100; 8]);
        assert_eq!(l.tp[0], 0);
        assert_eq!((l.matched_gt, l.unmatched_gt), (1, 1));
    }

    #[test]
    fn unmatched_gt_lowers_detection_but_adds_no_point_fn() {
        let s = sample(&[vertical(0.3), vertical(0.7)], &[], &[vertical(0.3)], &[]);
        let (l, _, _) = run(&[s]);
        assert_eq!(l.fn_, vec![0; 10]);
        assert_eq!(l.detection, 1.0 / (2.0 + F_EPS));
    }

    #[test]
    fn connectivity_counts_edges_self_pairs_and_wrong_directions() {
        // GT: lane 0 -> lane 1. Estimates a (= 0), b (= 1).
        let gt = [vertical(0.3), vertical(0.7)];
        let est = [vertical(0.3), vertical(0.7)];
        let s = sample(
            &gt,
            &[(0, 1)],
            &est,
            &[(0, 1, 0.9), (0, 0, 0.5), (1, 0, 0.9), (1, 1, 0.4)],
        );
        let (_, c, _) = run(&[s]);
        // (0,1): GT edge TP; (0,0): self TP; (1,0): wrong direction FP; (1,1) = 0.4 is not > 0.4.
        assert_eq!((c.tp, c.fp, c.fn_), (2, 1, 0));
        assert_eq!(c.precision, 2.0 / (3.0 + EPS));
        assert_eq!(c.recall, 2.0 / (2.0 + EPS));
        assert_eq!(c.iou, 2.0 / (3.0 + EPS));
        assert_eq!(
            c.f,
            c.precision * c.recall * 2.0 / (c.precision + c.recall + F_EPS)
        );
        let strict = c.strict.as_ref().expect("strict");
        assert_eq!((strict.tp, strict.fp, strict.fn_), (1, 1, 0));
    }

    #[test]
    fn a_gt_edge_is_missed_when_its_end_is_unmatched_or_unassociated() {
        let gt = [vertical(0.3), vertical(0.7)];
        // Only lane 0 is estimated: the edge 0 -> 1 cannot be found.
        let (_, c, _) = run(&[sample(&gt, &[(0, 1)], &[vertical(0.3)], &[(0, 0, 0.9)])]);
        assert_eq!((c.tp, c.fp, c.fn_), (1, 0, 1));
        // Both estimated but not associated.
        let (_, c, _) = run(&[sample(&gt, &[(0, 1)], &gt, &[(0, 1, 0.3)])]);
        assert_eq!((c.tp, c.fp, c.fn_), (0, 0, 1));
    }

    #[test]
    fn samples_without_gt_are_skipped_or_counted() {
        let s = sample(
            &[],
            &[],
            &[vertical(0.3), vertical(0.5)],
            &[(0, 1, 0.9), (1, 1, 0.8)],
        );
        let (l, c, acc) = run(std::slice::from_ref(&s));
        assert_eq!((acc.samples(), acc.skipped()), (0, 1));
        assert_eq!(l.fp, vec![0; 10]);
        assert_eq!(c.fp, 0);
        let mut counting = cfg();
        counting.samples_without_gt = EmptyGt::Count;
        let (l, c, acc) = run_with(counting, &[s]);
        assert_eq!((acc.samples(), acc.skipped()), (1, 0));
        assert_eq!(l.fp, vec![200; 10]);
        assert_eq!(c.fp, 2);
    }

    #[test]
    fn l1_matching_is_the_papers_variant() {
        // GT 0 is 0.1 away in both coordinates (sq 0.02, L1 0.1); GT 1 is 0.15 away in u
        // only (sq 0.0225, L1 0.075).
        let est = vertical(0.5);
        let gt0: Vec<Point> = est.iter().map(|p| [p[0] + 0.1, p[1] + 0.1]).collect();
        let gt1: Vec<Point> = est.iter().map(|p| [p[0] - 0.15, p[1]]).collect();
        let s = sample(&[gt0, gt1], &[], &[est], &[]);
        assert_eq!(match_estimates(&s, Matching::MeanSquared), vec![0]);
        assert_eq!(match_estimates(&s, Matching::L1), vec![1]);
    }

    #[test]
    fn ties_pick_the_first_gt_lane_as_argmin() {
        let s = sample(&[vertical(0.4), vertical(0.6)], &[], &[vertical(0.5)], &[]);
        assert_eq!(match_estimates(&s, Matching::MeanSquared), vec![0]);
    }

    #[test]
    fn pruned_nearest_distances_agree_with_brute_force_below_the_cutoff() {
        let mut rng = crate::bench::Rng::new(7);
        let sampler = BezierSampler::new(3, 100);
        let (mut e, mut g) = (Vec::new(), Vec::new());
        let (mut em, mut gm) = (Vec::new(), Vec::new());
        for _ in 0..300 {
            let mut curve = || -> Vec<Point> {
                (0..3)
                    .map(|_| [rng.range(0.0, 0.6), rng.range(0.0, 0.6)])
                    .collect()
            };
            sampler.sample_into(&curve(), &mut e);
            sampler.sample_into(&curve(), &mut g);
            nearest_distances(&e, &g, 0.1, &mut em, &mut gm);
            let brute = |a: &[Point], b: &[Point]| -> Vec<f64> {
                a.iter()
                    .map(|p| {
                        b.iter()
                            .map(|q| (p[0] - q[0]) * (p[0] - q[0]) + (p[1] - q[1]) * (p[1] - q[1]))
                            .fold(f64::INFINITY, f64::min)
                            .sqrt()
                    })
                    .collect()
            };
            for (fast, exact) in em
                .iter()
                .zip(brute(&e, &g))
                .chain(gm.iter().zip(brute(&g, &e)))
            {
                if exact <= 0.1 {
                    assert_eq!(fast.to_bits(), exact.to_bits());
                } else {
                    assert!(*fast > 0.1);
                }
            }
        }
    }

    #[test]
    fn merging_partial_accumulators_equals_one_pass() {
        let a = sample(
            &[vertical(0.3), vertical(0.7)],
            &[(0, 1)],
            &[vertical(0.31), vertical(0.69)],
            &[(0, 1, 0.8)],
        );
        let b = sample(
            &[vertical(0.5)],
            &[],
            &[vertical(0.52), vertical(0.9)],
            &[(1, 0, 0.6)],
        );
        let (l1, c1, _) = run(&[a.clone(), b.clone()]);
        let mut x = LaneAccumulator::new(&cfg());
        x.add(&a);
        let mut y = LaneAccumulator::new(&cfg());
        y.add(&b);
        x.merge(&y);
        let (l2, c2) = x.finish();
        assert_eq!((l1, c1), (l2, c2));
    }
}
