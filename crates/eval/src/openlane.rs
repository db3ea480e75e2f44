//! Protocol `openlane-v2`: the OpenLane-V2 lane metrics DET_l and TOP_ll.
//!
//! DET_l is the average precision of lane centerline detection, a prediction matching a ground
//! truth (GT) lane when their discrete Fréchet distance is below a threshold, averaged over the
//! thresholds 1.0, 2.0 and 3.0 m. TOP_ll is the lane–lane topology mAP of link prediction: the
//! predicted successor graph is carried over to the GT lanes through the detection matching,
//! and each GT lane (vertex) scores the average precision of its ranked predicted successors
//! and, separately, of its predecessors.
//!
//! The definitions are those of the OpenLane-V2 devkit (`OpenDriveLab/OpenLane-V2`, version
//! 2.1.0, commit f085b3d; the metric code last changed in 5201bc2, the "v1.1 / v2.1" fix of the
//! TOP metrics, issue #76): `docs/metrics.md` (sections "Lane Centerline", "Topology",
//! "Frechet Distance") and `openlanev2/centerline/evaluation/{evaluate,distance}.py`. The code
//! here is our own; each rule below names the devkit function it follows. All results are
//! fractions in [0, 1], not percent.
//!
//! # Lanes as points
//!
//! * The devkit scores polylines. Our lanes are Bezier curves, so every lane, GT and predicted,
//!   is sampled at [`OpenLaneConfig::points_per_lane`] (11) uniform parameters
//!   `t = i / (n - 1)`, `B(t) = sum_k C(d, k) (1 - t)^(d - k) t^k P_k`, exactly as the devkit's
//!   baseline turns its Bezier predictions into submissions (`format_results` in
//!   `plugin/models/baseline/datasets/openlane_v2_dataset.py`: `n_points = 11`,
//!   `t = np.arange(n_points) / (n_points - 1)`).
//! * Points are metres in our BEV frame (x right, z forward, origin at the camera) and
//!   2-D: the devkit's points are 3-D in the ego frame, we have a flat world (height 0). The
//!   geometry is f64 (the devkit stores float32 points).
//!
//! # Distance matrix (`evaluate()` in `evaluate.py`, `pairwise` in `distance.py`)
//!
//! * Discrete Fréchet distance (Eiter & Mannila, Euclidean): `frechet_distance` in
//!   `distance.py`, which calls `similaritymeasures.frechet_dist`. It sees direction: a
//!   reversed lane is far from the original.
//! * Relaxation near the ego vehicle (`pairwise(..., relax=True)`): every distance to GT lane
//!   `g` is multiplied by `max(0.5, 1 - 0.005 * e_g)`, with `e_g` the smallest distance of the
//!   (sampled) GT points to the origin: the farther the lane, the more slack, up to twice the
//!   threshold for a lane 100 m away or more.
//!   ([`OpenLaneConfig::relax_per_metre`], [`OpenLaneConfig::relax_min_factor`].)
//! * Chamfer pre-filter: the Fréchet distance is computed only for pairs whose relaxed Chamfer
//!   distance (`chamfer_distance` in `distance.py`: mean of the nearest-point distances both
//!   ways, halved; a GT polyline whose first and last points coincide loses its last point) is
//!   below the last threshold (3.0 m); other pairs keep the distance 1024 and never match.
//!   ([`OpenLaneConfig::chamfer_prefilter`].)
//!
//! # Detection TP / FP (`_tpfp`)
//!
//! Per sample and per threshold, greedy by confidence, not Hungarian (no
//! `linear_sum_assignment` in the centerline metrics): predictions are visited by descending
//! score; each one looks only at its *nearest* GT lane (first index on ties). If that distance
//! is strictly below the threshold and the GT lane is not yet taken, the prediction is a TP and
//! takes it; otherwise it is an FP, even when another free GT lane is within the threshold. In
//! a sample without GT lanes every prediction is an FP.
//!
//! # AP (`_AP`, `_pr_curve`)
//!
//! * TP / FP flags of all samples are pooled and ranked by descending score; cumulative sums
//!   give recall `TP / max(#GT, eps)` and precision `TP / max(TP + FP, eps)`
//!   (`eps = float32 eps`).
//! * 11-point interpolated AP (the VOC 2007 rule): for `r` in 0.0, 0.1, ..., 1.0 take the
//!   largest precision among the ranks whose recall is `>= r` (0 if none), and average the 11
//!   values.
//! * The devkit computes recall, precision and the AP in float32 and pins numpy < 1.24
//!   (`requirements.txt`), which compares a float32 recall with the float64 recall points in
//!   float32. We do the same, so this part agrees with the devkit bit for bit: e.g. a recall
//!   of exactly 7 / 10 reaches the 0.7 point (under numpy 2 it would not, since
//!   `7 * 0.1 = 0.7000000000000001` there stays float64).
//! * No GT lane and no prediction in the whole set: AP 1. GT lanes but no prediction: AP 0.
//!   Predictions but no GT lane: AP 0.
//! * DET_l is the mean of the per-threshold APs (`_mAP_over_threshold(...).mean()`, float32).
//!
//! # TOP_ll (`_mAP_topology_lclc`, `_AP_directerd`, `_average_precision_per_vertex`)
//!
//! For every threshold and every sample with at least one GT lane (samples without GT lanes
//! are skipped, [`OpenLaneReport::samples_without_gt`]):
//!
//! * The matching of that threshold's `_tpfp` (the devkit's `_inject`, `idx_match_gt`) maps
//!   predictions to GT lanes, one-to-one. A GT × GT confidence matrix is built: where both GT
//!   lanes are matched, it holds the predicted association of their two predictions; every
//!   other cell holds `(1 - gt) * (0.5 + eps)`, i.e. a missed GT edge gets 0 and a non-edge
//!   gets a confidence just above the edge threshold. Edges between a matched and an
//!   unmatched prediction are dropped. The effect: an unmatched GT lane scores 0 in both
//!   directions, and a matched lane with no GT neighbour scores 0 as soon as any other GT lane
//!   is unmatched.
//! * A cell is a predicted edge when its confidence is `> 0.5`
//!   (`THRESHOLD_RELATIONSHIP_CONFIDENCE`, [`OpenLaneConfig::edge_threshold`]; the fill value
//!   follows it as `edge_threshold + eps`).
//! * Per vertex, once over rows (successors) and once over columns (predecessors): no GT and
//!   no predicted neighbour: 1; exactly one of the two empty: 0; else rank the predicted
//!   neighbours by descending confidence and take `sum_i P(i) * rel(i) / |N(v)|`, with `P(i)`
//!   the precision at rank `i` and `rel(i)` 1 when the neighbour is a GT neighbour.
//! * TOP_ll is the plain mean of these values over all (threshold, sample, vertex, direction);
//!   0 when there is none. Every threshold contributes the same number of values, so TOP_ll is
//!   also the mean of [`OpenLaneReport::top_ll_per_threshold`].
//!
//! Checked against the devkit's own `evaluate()` (numpy 1.23.5 as pinned, and numpy 2.4) on
//! 1 800 random multi-sample cases: DET_l and its per-threshold APs are bit-identical under
//! numpy 1.23.5 and TOP_ll is within 4e-8. Under numpy 2 only the recall-0.7 point differs
//! (see above).
//!
//! # Our choices where the devkit says nothing or we differ
//!
//! * The diagonal of the predicted association (a lane succeeding itself) is ignored by
//!   default, i.e. read as 0: STSU's association head scores self-pairs, which would be
//!   spurious FPs. [`OpenLaneConfig::ignore_pred_self_edges`] `= false` uses it as the devkit
//!   does. The GT incidence is used as given (its diagonal should be false).
//! * Ties in score or confidence are broken by index (stable sort: sample order, then lane
//!   order). numpy's `argsort` is stable only for short arrays; beyond that its tie order is
//!   unspecified.
//! * The TOP_ll sums are f64 (the devkit's float32 `np.dot` / `mean` differ from ours by about
//!   1e-7).
//! * No data at all (no sample, or only empty samples): DET_l = 1 (the devkit's `_AP` rule for
//!   no GT and no prediction) and TOP_ll = 0 (its rule for nothing to score). The devkit
//!   itself raises on zero samples.
//! * The devkit's confidence thresholds stored by `_inject` (recall percentiles) feed no
//!   metric and are not computed; TOP_lt and DET_t need traffic elements, which we do not
//!   have.
//!
//! ```
//! use eval::openlane::{evaluate_openlane, OlSample, OpenLaneConfig};
//!
//! let lanes = vec![vec![[0.0, 5.0], [0.0, 20.0]], vec![[0.0, 20.0], [0.0, 40.0]]];
//! let incidence = [false, true, false, false]; // lane 1 succeeds lane 0
//! let sample = OlSample {
//!     gt_lanes: &lanes,
//!     gt_incidence: &incidence,
//!     pred_lanes: &lanes,
//!     pred_scores: &[0.9, 0.8],
//!     pred_assoc: &[0.0, 0.9, 0.1, 0.0],
//! };
//! let report = evaluate_openlane([sample], &OpenLaneConfig::default());
//! assert_eq!(report.det_l, 1.0);
//! assert_eq!(report.top_ll, 1.0);
//! ```

use std::cmp::Ordering;
use std::fmt;

use serde::{Deserialize, Serialize};

/// A point in metres in the BEV frame (x right, z forward).
pub type Point = [f64; 2];

/// float32 machine epsilon, the devkit's `np.finfo(np.float32).eps`.
const EPS_F32: f32 = f32::EPSILON;

/// Distance of pairs removed by the Chamfer pre-filter (`pairwise` initialises with 1024).
const FILTERED_DISTANCE: f64 = 1024.0;

/// Number of recall points of the interpolated AP (`np.arange(0, 1 + 1e-3, 0.1)`).
const RECALL_POINTS: usize = 11;

/// One sample's lanes for the OpenLane-V2 metrics: Bezier control points in metres.
#[derive(Clone, Copy, Debug)]
pub struct OlSample<'a> {
    /// GT lanes: control points, start first.
    pub gt_lanes: &'a [Vec<Point>],
    /// N x N row-major: `[i * N + j]` is true when GT lane j succeeds lane i.
    pub gt_incidence: &'a [bool],
    /// Predicted lanes: control points, start first.
    pub pred_lanes: &'a [Vec<Point>],
    /// Confidence per predicted lane.
    pub pred_scores: &'a [f64],
    /// M x M row-major successor probabilities: `[i * M + j]` for lane j succeeding lane i
    /// (the diagonal is ignored unless [`OpenLaneConfig::ignore_pred_self_edges`] is false).
    pub pred_assoc: &'a [f64],
}

/// Settings of the `openlane-v2` protocol; the defaults are the devkit's constants.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OpenLaneConfig {
    /// Fréchet match thresholds in metres (`THRESHOLDS_FRECHET`: 1.0, 2.0, 3.0). The last one
    /// is also the Chamfer pre-filter's cut-off, as in the devkit.
    pub frechet_thresholds: Vec<f64>,
    /// Points each Bezier lane is sampled at before any distance (11, at least 2).
    pub points_per_lane: usize,
    /// A predicted association above this is an edge (`THRESHOLD_RELATIONSHIP_CONFIDENCE`,
    /// 0.5, strict `>`).
    pub edge_threshold: f64,
    /// Relaxation slope per metre of the GT lane's distance to the origin (0.005; 0 turns the
    /// relaxation off).
    pub relax_per_metre: f64,
    /// Smallest relaxation factor (0.5), in (0, 1].
    pub relax_min_factor: f64,
    /// Compute the Fréchet distance only where the relaxed Chamfer distance is below the last
    /// threshold (true, as the devkit); false scores every pair.
    pub chamfer_prefilter: bool,
    /// Read the diagonal of the predicted association as 0 (true; the devkit uses it).
    pub ignore_pred_self_edges: bool,
}

impl Default for OpenLaneConfig {
    fn default() -> Self {
        Self {
            frechet_thresholds: vec![1.0, 2.0, 3.0],
            points_per_lane: 11,
            edge_threshold: 0.5,
            relax_per_metre: 5e-3,
            relax_min_factor: 0.5,
            chamfer_prefilter: true,
            ignore_pred_self_edges: true,
        }
    }
}

/// The OpenLane-V2 lane metrics over a set of samples, fractions in [0, 1].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OpenLaneReport {
    /// Mean of [`Self::det_l_per_threshold`].
    pub det_l: f64,
    /// AP of lane detection at each Fréchet threshold, in the order of the config.
    pub det_l_per_threshold: Vec<f64>,
    /// Lane–lane topology mAP over all thresholds, samples, vertices and both directions.
    pub top_ll: f64,
    /// The same mean restricted to each threshold's matching.
    pub top_ll_per_threshold: Vec<f64>,
    /// Samples read.
    pub samples: usize,
    /// Samples without any GT lane (their predictions are FPs in DET_l; TOP_ll skips them).
    pub samples_without_gt: usize,
    /// GT lanes over all samples.
    pub gt_lanes: usize,
    /// Predicted lanes over all samples.
    pub pred_lanes: usize,
}

/// Why the metrics could not be computed.
#[derive(Clone, Debug, PartialEq)]
pub enum OpenLaneError {
    /// The configuration is unusable.
    Config(String),
    /// A sample is inconsistent (0-based index in the input order).
    Sample {
        /// Position of the sample in the input.
        index: usize,
        /// What is wrong with it.
        problem: String,
    },
}

impl fmt::Display for OpenLaneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Config(problem) => write!(f, "openlane-v2 config: {problem}"),
            Self::Sample { index, problem } => write!(f, "openlane-v2 sample {index}: {problem}"),
        }
    }
}

impl std::error::Error for OpenLaneError {}

/// Computes DET_l and TOP_ll over `samples` (see the module documentation).
///
/// # Panics
///
/// On an inconsistent sample or config; [`try_evaluate_openlane`] returns the error instead.
pub fn evaluate_openlane<'a>(
    samples: impl IntoIterator<Item = OlSample<'a>>,
    cfg: &OpenLaneConfig,
) -> OpenLaneReport {
    match try_evaluate_openlane(samples, cfg) {
        Ok(report) => report,
        Err(e) => panic!("{e}"),
    }
}

/// Computes DET_l and TOP_ll over `samples`, or says which sample or setting is unusable.
///
/// Errors: matrix sizes that do not match the lane counts, a lane without control points,
/// non-finite coordinates or scores, an empty threshold list, fewer than 2 points per lane.
pub fn try_evaluate_openlane<'a>(
    samples: impl IntoIterator<Item = OlSample<'a>>,
    cfg: &OpenLaneConfig,
) -> Result<OpenLaneReport, OpenLaneError> {
    validate_config(cfg)?;
    let n_thr = cfg.frechet_thresholds.len();
    // Per threshold: (score, is TP) of every prediction, in sample then lane order.
    let mut ranked: Vec<Vec<(f64, bool)>> = vec![Vec::new(); n_thr];
    let mut top_sum = vec![0.0f64; n_thr];
    let mut top_count = vec![0usize; n_thr];
    let mut report = OpenLaneReport {
        det_l: 0.0,
        det_l_per_threshold: Vec::new(),
        top_ll: 0.0,
        top_ll_per_threshold: Vec::new(),
        samples: 0,
        samples_without_gt: 0,
        gt_lanes: 0,
        pred_lanes: 0,
    };

    for (index, sample) in samples.into_iter().enumerate() {
        validate_sample(&sample).map_err(|problem| OpenLaneError::Sample { index, problem })?;
        let n_gt = sample.gt_lanes.len();
        let n_pred = sample.pred_lanes.len();
        report.samples += 1;
        report.gt_lanes += n_gt;
        report.pred_lanes += n_pred;
        if n_gt == 0 {
            report.samples_without_gt += 1;
        }

        let gt: Vec<Vec<Point>> = sample
            .gt_lanes
            .iter()
            .map(|c| sample_bezier(c, cfg.points_per_lane))
            .collect();
        let pred: Vec<Vec<Point>> = sample
            .pred_lanes
            .iter()
            .map(|c| sample_bezier(c, cfg.points_per_lane))
            .collect();
        let nearest = nearest_gt(&distance_matrix(&gt, &pred, cfg), n_gt, n_pred);
        let order = descending_order(sample.pred_scores);

        for (k, &threshold) in cfg.frechet_thresholds.iter().enumerate() {
            let matched = greedy_match(&nearest, &order, n_gt, threshold);
            ranked[k].extend(
                sample
                    .pred_scores
                    .iter()
                    .zip(&matched)
                    .map(|(&s, m)| (s, m.is_some())),
            );
            if n_gt > 0 {
                let (sum, count) = topology_sample(&sample, &matched, cfg);
                top_sum[k] += sum;
                top_count[k] += count;
            }
        }
    }

    let aps: Vec<f32> = ranked
        .iter_mut()
        .map(|entries| average_precision(entries, report.gt_lanes))
        .collect();
    // `np.asarray(aps).mean()` in float32: sequential sum for fewer than 8 values.
    let mut sum = 0.0f32;
    for &ap in &aps {
        sum += ap;
    }
    report.det_l = f64::from(sum / aps.len() as f32);
    report.det_l_per_threshold = aps.iter().map(|&ap| f64::from(ap)).collect();

    let total: usize = top_count.iter().sum();
    report.top_ll = if total == 0 {
        0.0
    } else {
        top_sum.iter().sum::<f64>() / total as f64
    };
    report.top_ll_per_threshold = top_sum
        .iter()
        .zip(&top_count)
        .map(|(&s, &c)| if c == 0 { 0.0 } else { s / c as f64 })
        .collect();
    Ok(report)
}

fn validate_config(cfg: &OpenLaneConfig) -> Result<(), OpenLaneError> {
    let bad = |m: &str| Err(OpenLaneError::Config(m.to_string()));
    if cfg.frechet_thresholds.is_empty() {
        return bad("frechet_thresholds is empty");
    }
    if cfg
        .frechet_thresholds
        .iter()
        .any(|t| !t.is_finite() || *t <= 0.0)
    {
        return bad("frechet_thresholds must be finite and positive");
    }
    if cfg.points_per_lane < 2 {
        return bad("points_per_lane must be at least 2");
    }
    if !cfg.edge_threshold.is_finite() {
        return bad("edge_threshold must be finite");
    }
    if !(cfg.relax_per_metre.is_finite() && cfg.relax_per_metre >= 0.0) {
        return bad("relax_per_metre must be finite and >= 0");
    }
    if !(cfg.relax_min_factor > 0.0 && cfg.relax_min_factor <= 1.0) {
        return bad("relax_min_factor must be in (0, 1]");
    }
    Ok(())
}

fn validate_sample(s: &OlSample<'_>) -> Result<(), String> {
    let (n, m) = (s.gt_lanes.len(), s.pred_lanes.len());
    if s.gt_incidence.len() != n * n {
        return Err(format!(
            "gt_incidence has {} entries, expected {n} x {n}",
            s.gt_incidence.len()
        ));
    }
    if s.pred_scores.len() != m {
        return Err(format!(
            "pred_scores has {} entries, expected {m}",
            s.pred_scores.len()
        ));
    }
    if s.pred_assoc.len() != m * m {
        return Err(format!(
            "pred_assoc has {} entries, expected {m} x {m}",
            s.pred_assoc.len()
        ));
    }
    for (what, lanes) in [("GT", s.gt_lanes), ("predicted", s.pred_lanes)] {
        for (i, lane) in lanes.iter().enumerate() {
            if lane.is_empty() {
                return Err(format!("{what} lane {i} has no control points"));
            }
            if lane.iter().flatten().any(|v| !v.is_finite()) {
                return Err(format!("{what} lane {i} has a non-finite coordinate"));
            }
        }
    }
    if let Some(i) = s.pred_scores.iter().position(|v| !v.is_finite()) {
        return Err(format!("pred_scores[{i}] is not finite"));
    }
    Ok(())
}

/// Samples a Bezier curve at `n >= 2` uniform parameters `t = i / (n - 1)`.
fn sample_bezier(control: &[Point], n: usize) -> Vec<Point> {
    let degree = control.len().saturating_sub(1);
    // Binomial coefficients C(degree, k), exact in f64 for any practical degree.
    let mut binom = Vec::with_capacity(degree + 1);
    let mut c = 1.0f64;
    for k in 0..=degree {
        binom.push(c);
        c = c * (degree - k) as f64 / (k + 1) as f64;
    }
    (0..n)
        .map(|i| {
            let t = i as f64 / (n - 1) as f64;
            let s = 1.0 - t;
            let mut p = [0.0, 0.0];
            for (k, (ctrl, b)) in control.iter().zip(&binom).enumerate() {
                let w = b * s.powi((degree - k) as i32) * t.powi(k as i32);
                p[0] += w * ctrl[0];
                p[1] += w * ctrl[1];
            }
            p
        })
        .collect()
}

fn dist(a: Point, b: Point) -> f64 {
    let (dx, dy) = (a[0] - b[0], a[1] - b[1]);
    (dx * dx + dy * dy).sqrt()
}

/// Discrete Fréchet distance (Eiter & Mannila), one DP row at a time.
fn frechet_distance(a: &[Point], b: &[Point]) -> f64 {
    if a.is_empty() || b.is_empty() {
        return f64::INFINITY;
    }
    let mut row = vec![0.0f64; b.len()];
    for (i, &p) in a.iter().enumerate() {
        // `diag` is the previous row's value at j - 1, before it is overwritten.
        let mut diag = 0.0;
        for (j, &q) in b.iter().enumerate() {
            let d = dist(p, q);
            let up = row[j];
            let value = match (i, j) {
                (0, 0) => d,
                (0, _) => row[j - 1].max(d),
                (_, 0) => up.max(d),
                _ => up.min(row[j - 1]).min(diag).max(d),
            };
            diag = up;
            row[j] = value;
        }
    }
    row[b.len() - 1]
}

/// The devkit's `chamfer_distance(gt, pred)`: a closed GT polyline loses its repeated point.
fn chamfer_distance(gt: &[Point], pred: &[Point]) -> f64 {
    let gt = match gt {
        [first, .., last] if first == last => &gt[..gt.len() - 1],
        _ => gt,
    };
    if gt.is_empty() || pred.is_empty() {
        return f64::INFINITY;
    }
    let one_way = |from: &[Point], to: &[Point]| {
        from.iter()
            .map(|&p| to.iter().map(|&q| dist(p, q)).fold(f64::INFINITY, f64::min))
            .sum::<f64>()
            / from.len() as f64
    };
    (one_way(pred, gt) + one_way(gt, pred)) / 2.0
}

/// G x P row-major distances (`pairwise(gts, preds, frechet_distance, mask, relax=True)`).
fn distance_matrix(gt: &[Vec<Point>], pred: &[Vec<Point>], cfg: &OpenLaneConfig) -> Vec<f64> {
    let cutoff = cfg
        .frechet_thresholds
        .last()
        .copied()
        .unwrap_or(f64::INFINITY);
    let mut out = Vec::with_capacity(gt.len() * pred.len());
    for g in gt {
        let ego = g
            .iter()
            .map(|&p| dist(p, [0.0, 0.0]))
            .fold(f64::INFINITY, f64::min);
        let factor = (1.0 - cfg.relax_per_metre * ego).max(cfg.relax_min_factor);
        for p in pred {
            let keep = !cfg.chamfer_prefilter || chamfer_distance(g, p) * factor < cutoff;
            out.push(if keep {
                frechet_distance(g, p) * factor
            } else {
                FILTERED_DISTANCE
            });
        }
    }
    out
}

/// Per prediction, its nearest GT lane and the distance (`min(0)` / `argmin(0)`: the first
/// index on ties); `None` when the sample has no GT lane.
fn nearest_gt(dists: &[f64], n_gt: usize, n_pred: usize) -> Vec<Option<(usize, f64)>> {
    (0..n_pred)
        .map(|p| {
            let mut best: Option<(usize, f64)> = None;
            for g in 0..n_gt {
                let d = dists[g * n_pred + p];
                if best.is_none_or(|(_, b)| d < b) {
                    best = Some((g, d));
                }
            }
            best
        })
        .collect()
}

/// Indices sorted by descending value, ties in index order (stable).
fn descending_order(values: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&a, &b| values[b].partial_cmp(&values[a]).unwrap_or(Ordering::Equal));
    order
}

/// The devkit's `_tpfp`: the GT lane each prediction is a TP for, `None` for an FP.
fn greedy_match(
    nearest: &[Option<(usize, f64)>],
    order: &[usize],
    n_gt: usize,
    threshold: f64,
) -> Vec<Option<usize>> {
    let mut matched = vec![None; nearest.len()];
    let mut covered = vec![false; n_gt];
    for &p in order {
        if let Some((g, d)) = nearest[p]
            && d < threshold
            && !covered[g]
        {
            covered[g] = true;
            matched[p] = Some(g);
        }
    }
    matched
}

/// The devkit's `_AP` + `_pr_curve` in float32: 11-point interpolated AP.
fn average_precision(entries: &mut [(f64, bool)], num_gts: usize) -> f32 {
    if entries.is_empty() && num_gts == 0 {
        return 1.0;
    }
    entries.sort_by(|a, b| b.0.partial_cmp(&a.0).unwrap_or(Ordering::Equal));
    let gt_denominator = (num_gts as f32).max(EPS_F32);
    let (mut tp, mut fp) = (0.0f32, 0.0f32);
    let curve: Vec<(f32, f32)> = entries
        .iter()
        .map(|&(_, is_tp)| {
            if is_tp {
                tp += 1.0;
            } else {
                fp += 1.0;
            }
            (tp / gt_denominator, tp / (tp + fp).max(EPS_F32))
        })
        .collect();
    let mut ap = 0.0f32;
    for k in 0..RECALL_POINTS {
        // `np.arange(0, 1 + 1e-3, 0.1)[k]`, compared with float32 recalls in float32.
        let r = (k as f64 * 0.1) as f32;
        let best = curve
            .iter()
            .filter(|(recall, _)| *recall >= r)
            .map(|&(_, precision)| precision)
            .fold(None, |acc: Option<f32>, p| {
                Some(acc.map_or(p, |a| a.max(p)))
            });
        ap += best.unwrap_or(0.0);
    }
    ap / RECALL_POINTS as f32
}

/// TOP_ll of one sample at one threshold: (sum of the per-vertex APs, their count = 2 G).
fn topology_sample(
    sample: &OlSample<'_>,
    pred_to_gt: &[Option<usize>],
    cfg: &OpenLaneConfig,
) -> (f64, usize) {
    let n = sample.gt_lanes.len();
    let m = sample.pred_lanes.len();
    let mut gt_to_pred = vec![None; n];
    for (p, g) in pred_to_gt.iter().enumerate() {
        if let Some(g) = *g {
            gt_to_pred[g] = Some(p);
        }
    }
    let fill = cfg.edge_threshold + f64::from(EPS_F32);
    let mut conf = vec![0.0f64; n * n];
    for a in 0..n {
        for b in 0..n {
            conf[a * n + b] = match (gt_to_pred[a], gt_to_pred[b]) {
                (Some(_), Some(_)) if a == b && cfg.ignore_pred_self_edges => 0.0,
                (Some(pa), Some(pb)) => sample.pred_assoc[pa * m + pb],
                _ if sample.gt_incidence[a * n + b] => 0.0,
                _ => fill,
            };
        }
    }
    let mut sum = 0.0;
    let mut neighbours = Vec::with_capacity(n);
    // Outgoing (rows), then incoming (columns), as `_AP_directerd`.
    for transpose in [false, true] {
        for v in 0..n {
            let cell = |u: usize| if transpose { u * n + v } else { v * n + u };
            neighbours.clear();
            neighbours.extend(
                (0..n)
                    .filter(|&u| conf[cell(u)] > cfg.edge_threshold)
                    .map(|u| (conf[cell(u)], sample.gt_incidence[cell(u)])),
            );
            let num_gts = (0..n).filter(|&u| sample.gt_incidence[cell(u)]).count();
            sum += vertex_ap(&mut neighbours, num_gts);
        }
    }
    (sum, 2 * n)
}

/// The devkit's `_average_precision_per_vertex` over (confidence, is a GT neighbour) pairs.
fn vertex_ap(neighbours: &mut [(f64, bool)], num_gts: usize) -> f64 {
    match (num_gts, neighbours.len()) {
        (0, 0) => return 1.0,
        (0, _) | (_, 0) => return 0.0,
        _ => {}
    }
    neighbours.sort_by(|a, b| b.0.partial_cmp(&a.0).unwrap_or(Ordering::Equal));
    let (mut tp, mut fp) = (0.0f32, 0.0f32);
    let mut sum = 0.0f64;
    for &(_, relevant) in neighbours.iter() {
        if relevant {
            tp += 1.0;
        } else {
            fp += 1.0;
        }
        if relevant {
            sum += f64::from(tp / (tp + fp).max(EPS_F32));
        }
    }
    sum / num_gts as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOL: f64 = 1e-6;

    fn straight(x: f64) -> Vec<Point> {
        vec![[x, 10.0], [x, 20.0], [x, 30.0]]
    }

    /// Owned storage for one sample.
    struct Owned {
        gt: Vec<Vec<Point>>,
        inc: Vec<bool>,
        pred: Vec<Vec<Point>>,
        scores: Vec<f64>,
        assoc: Vec<f64>,
    }

    impl Owned {
        fn new(gt: Vec<Vec<Point>>, pred: Vec<Vec<Point>>, scores: Vec<f64>) -> Self {
            let (n, m) = (gt.len(), pred.len());
            Self {
                gt,
                inc: vec![false; n * n],
                pred,
                scores,
                assoc: vec![0.0; m * m],
            }
        }
        fn view(&self) -> OlSample<'_> {
            OlSample {
                gt_lanes: &self.gt,
                gt_incidence: &self.inc,
                pred_lanes: &self.pred,
                pred_scores: &self.scores,
                pred_assoc: &self.assoc,
            }
        }
    }

    fn run(samples: &[Owned]) -> OpenLaneReport {
        evaluate_openlane(samples.iter().map(Owned::view), &OpenLaneConfig::default())
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < TOL
    }

    #[test]
    fn no_data() {
        let r = run(&[]);
        assert_eq!(r.det_l, 1.0);
        assert_eq!(r.det_l_per_threshold, vec![1.0; 3]);
        assert_eq!(r.top_ll, 0.0);
        assert_eq!(r.samples, 0);
        // Empty samples give the same.
        let r = run(&[Owned::new(vec![], vec![], vec![])]);
        assert_eq!(
            (r.det_l, r.top_ll, r.samples, r.samples_without_gt),
            (1.0, 0.0, 1, 1)
        );
    }

    #[test]
    fn perfect_prediction() {
        let lanes = vec![
            straight(-2.0),
            straight(2.0),
            vec![[2.0, 30.0], [2.0, 45.0]],
        ];
        let mut s = Owned::new(lanes.clone(), lanes, vec![0.9, 0.8, 0.7]);
        s.inc[5] = true; // [1][2]: lane 2 succeeds lane 1
        s.assoc[5] = 0.9;
        s.assoc[0] = 0.99; // a self-pair, ignored by default
        let r = run(&[s]);
        assert_eq!(r.det_l, 1.0);
        assert_eq!(r.top_ll, 1.0);
        assert_eq!((r.gt_lanes, r.pred_lanes), (3, 3));
    }

    #[test]
    fn self_pair_counts_when_not_ignored() {
        let lanes = vec![straight(0.0)];
        let mut s = Owned::new(lanes.clone(), lanes, vec![0.9]);
        s.assoc[0] = 0.99;
        let cfg = OpenLaneConfig {
            ignore_pred_self_edges: false,
            ..OpenLaneConfig::default()
        };
        // The self-edge is an FP in both directions: vertex AP 0.
        assert_eq!(evaluate_openlane([s.view()], &cfg).top_ll, 0.0);
        assert_eq!(run(&[s]).top_ll, 1.0);
    }

    #[test]
    fn shifted_lane_matches_at_two_and_three_metres() {
        // Relaxation off so that the distance is the plain 1.5 m.
        let cfg = OpenLaneConfig {
            relax_per_metre: 0.0,
            ..OpenLaneConfig::default()
        };
        let s = Owned::new(vec![straight(0.0)], vec![straight(1.5)], vec![0.9]);
        let r = evaluate_openlane([s.view()], &cfg);
        assert_eq!(r.det_l_per_threshold, vec![0.0, 1.0, 1.0]);
        assert!(close(r.det_l, 2.0 / 3.0));
        // Vertex with no neighbours, matched at 2 and 3 m (1), unmatched at 1 m (fill: 0).
        assert!(close(r.top_ll, 2.0 / 3.0));
    }

    #[test]
    fn relaxation_widens_the_threshold_far_away() {
        // GT 100 m away: factor max(0.5, 1 - 0.5) = 0.5, so 1.5 m counts as 0.75 m.
        let far = |x: f64| vec![[x, 100.0], [x, 120.0]];
        let s = Owned::new(vec![far(0.0)], vec![far(1.5)], vec![0.9]);
        assert_eq!(run(&[s]).det_l, 1.0);
    }

    #[test]
    fn duplicate_is_false_positive() {
        let s = Owned::new(
            vec![straight(0.0)],
            vec![straight(0.1), straight(0.2)],
            vec![0.9, 0.8],
        );
        let r = run(&[s]);
        // Ranks: TP (P 1, R 1), FP (P 1/2, R 1): the max precision at every recall is 1.
        assert_eq!(r.det_l, 1.0);
        // The better-placed duplicate ranked second is still the FP: greedy by score.
        let s = Owned::new(
            vec![straight(0.0)],
            vec![straight(0.9), straight(0.0)],
            vec![0.9, 0.8],
        );
        let cfg = OpenLaneConfig {
            relax_per_metre: 0.0,
            ..OpenLaneConfig::default()
        };
        let r = evaluate_openlane([s.view()], &cfg);
        // At every threshold: TP (0.9 m away) then FP.
        assert_eq!(r.det_l_per_threshold, vec![1.0; 3]);
        // Its matching feeds TOP_ll: the vertex is matched, no neighbours: 1.
        assert_eq!(r.top_ll, 1.0);
        // A far FP ranked first: FP then TP, precision 1/2 at recall 1: AP = 0.5.
        let s = Owned::new(
            vec![straight(0.0)],
            vec![straight(5.0), straight(0.2)],
            vec![0.9, 0.8],
        );
        assert!(close(run(&[s]).det_l, 0.5));
    }

    #[test]
    fn reversed_lane_is_false_positive() {
        let mut rev = straight(0.0);
        rev.reverse();
        let s = Owned::new(vec![straight(0.0)], vec![rev], vec![0.9]);
        let r = run(&[s]);
        assert_eq!(r.det_l, 0.0);
        assert_eq!(r.top_ll, 0.0);
    }

    #[test]
    fn nearest_gt_taken_means_false_positive() {
        // Prediction 1 (lower score) is nearest to GT 0, already taken by prediction 0, and
        // is an FP although GT 1 is within 3 m of it (the devkit does not fall back).
        let s = Owned::new(
            vec![straight(0.0), straight(2.5)],
            vec![straight(0.0), straight(1.0)],
            vec![0.9, 0.8],
        );
        let cfg = OpenLaneConfig {
            relax_per_metre: 0.0,
            frechet_thresholds: vec![3.0],
            ..OpenLaneConfig::default()
        };
        let r = evaluate_openlane([s.view()], &cfg);
        // TP (P 1, R 1/2), FP: recall points 0..0.5 get 1, the others 0: 6/11.
        assert!(close(r.det_l, 6.0 / 11.0));
    }

    #[test]
    fn two_samples_accumulate() {
        // Sample A: a TP (0.9). Sample B: an FP (0.95) and an unmatched GT.
        let a = Owned::new(vec![straight(0.0)], vec![straight(0.0)], vec![0.9]);
        let b = Owned::new(vec![straight(0.0)], vec![straight(8.0)], vec![0.95]);
        let r = run(&[a, b]);
        // Ranked: FP (P 0, R 0), TP (P 1/2, R 1/2): points 0..0.5 get 1/2: 6 * 0.5 / 11.
        assert!(close(r.det_l, 3.0 / 11.0));
        assert_eq!((r.samples, r.gt_lanes, r.pred_lanes), (2, 2, 2));
        // TOP: A's vertex 1 in both directions, B's vertex unmatched: 0.
        assert!(close(r.top_ll, 0.5));
    }

    #[test]
    fn unmatched_gt_lowers_recall() {
        let s = Owned::new(
            vec![straight(-4.0), straight(0.0), straight(4.0)],
            vec![straight(0.0)],
            vec![0.9],
        );
        // Recall 1/3, precision 1: points 0, 0.1, 0.2, 0.3 reached: 4/11.
        assert!(close(run(&[s]).det_l, 4.0 / 11.0));
    }

    #[test]
    fn sample_without_gt_adds_false_positives() {
        let a = Owned::new(vec![straight(0.0)], vec![straight(0.0)], vec![0.5]);
        let b = Owned::new(vec![], vec![straight(0.0)], vec![0.9]);
        let r = run(&[a, b]);
        // FP (0.9) then TP (0.5): precision 1/2 at recall 1.
        assert!(close(r.det_l, 0.5));
        assert_eq!(r.samples_without_gt, 1);
        // TOP_ll skips sample b.
        assert_eq!(r.top_ll, 1.0);
    }

    #[test]
    fn score_order_changes_ap() {
        // Two GT, two TPs and one FP; the FP ranked first, in the middle, or last.
        let ap_with_fp_score = |fp: f64| {
            let s = Owned::new(
                vec![straight(-4.0), straight(4.0)],
                vec![straight(-4.0), straight(4.0), straight(12.0)],
                vec![0.8, 0.6, fp],
            );
            run(&[s]).det_l
        };
        assert!(close(ap_with_fp_score(0.1), 1.0));
        // TP, FP, TP: P 1 up to R 0.5 (6 points), then 2/3 at R 1 (5 points).
        assert!(close(ap_with_fp_score(0.7), (6.0 + 5.0 * 2.0 / 3.0) / 11.0));
        // FP, TP, TP: P 1/2 at R 1/2, 2/3 at R 1: every point gets 2/3.
        assert!(close(ap_with_fp_score(0.9), 2.0 / 3.0));
    }

    #[test]
    fn exact_recall_point_reached_in_float32() {
        // 10 GT lanes, 7 found: recall 7/10 reaches the 0.7 point as in the pinned devkit.
        let gt: Vec<_> = (0..10).map(|i| straight(5.0 * i as f64)).collect();
        let pred: Vec<_> = (0..7).map(|i| straight(5.0 * i as f64)).collect();
        let s = Owned::new(gt, pred, vec![0.9; 7]);
        assert!(close(run(&[s]).det_l, 8.0 / 11.0));
    }

    /// Three GT lanes in a chain 0 -> 1 -> 2, all matched by identical predictions.
    fn chain() -> Owned {
        let lanes = vec![
            vec![[0.0, 5.0], [0.0, 15.0]],
            vec![[0.0, 15.0], [0.0, 25.0]],
            vec![[0.0, 25.0], [0.0, 35.0]],
        ];
        let mut s = Owned::new(lanes.clone(), lanes, vec![0.9, 0.8, 0.7]);
        s.inc[1] = true; // 0 -> 1
        s.inc[3 + 2] = true; // 1 -> 2
        s
    }

    #[test]
    fn topology_missing_edge() {
        let mut s = chain();
        s.assoc[1] = 0.9; // 0 -> 1 found, 1 -> 2 missed
        // Out: v0 1, v1 0 (GT 2, nothing predicted), v2 1 (no GT, none predicted).
        // In: v0 1, v1 1, v2 0. Mean 4/6.
        let r = run(&[s]);
        assert!(close(r.top_ll, 4.0 / 6.0));
        assert_eq!(r.det_l, 1.0);
    }

    #[test]
    fn topology_extra_edge() {
        let mut s = chain();
        s.assoc[1] = 0.9; // 0 -> 1
        s.assoc[3 + 2] = 0.8; // 1 -> 2
        s.assoc[2] = 0.95; // 0 -> 2, not in GT, ranked above 0 -> 1
        // Out: v0 ranks 2 (FP) then 1 (TP, precision 1/2): 1/2; v1 1; v2 1.
        // In: v0 1; v1 1; v2 has GT {1} and predicted {0 (0.95, FP), 1 (0.8, TP)}: 1/2.
        assert!(close(run(&[s]).top_ll, 5.0 / 6.0));
    }

    #[test]
    fn topology_edge_threshold_is_strict() {
        let mut s = chain();
        s.assoc[1] = 0.5;
        s.assoc[3 + 2] = 0.51;
        // 0 -> 1 not predicted: out v0 0, in v1 0; the rest 1.
        assert!(close(run(&[s]).top_ll, 4.0 / 6.0));
    }

    #[test]
    fn topology_unmatched_lane_fills() {
        // Lane 2 of the chain is not predicted at all.
        let mut s = chain();
        s.pred.pop();
        s.scores.pop();
        s.assoc = vec![0.0, 0.9, 0.0, 0.0];
        // Matrix (GT x GT): row 0 = [0 (self), 0.9, fill]: predicted {1 (0.9, TP), 2 (fill,
        // FP)}: AP 1. Row 1 = [0, 0, 0 (GT edge to the unmatched lane)]: 0. Row 2 (unmatched)
        // = [fill, fill, fill], no GT: 0. Columns: v0 has no GT predecessor but 2 -> 0 is a
        // fill: 0; v1 {0 (TP), 2 (fill)}: 1; v2 GT {1} gets 0, fills from 0 and 2: 0.
        let r = run(&[s]);
        assert!(close(r.top_ll, 2.0 / 6.0));
        assert!(close(r.det_l, 7.0 / 11.0)); // recall 2/3 (0 to 0.6) with precision 1
    }

    #[test]
    fn frechet_and_chamfer_basics() {
        let a = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]];
        let b = [[0.0, 1.0], [2.0, 1.0]];
        assert!(close(frechet_distance(&a, &b), 2f64.sqrt()));
        let mut r = a;
        r.reverse();
        assert!(close(frechet_distance(&a, &r), 2.0));
        assert!(close(chamfer_distance(&a, &a), 0.0));
        // Closed GT: the repeated last point is dropped.
        let closed = [[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]];
        assert!(close(
            chamfer_distance(&closed, &[[1.0, 0.0]]),
            (0.0 + 0.5) / 2.0
        ));
    }

    #[test]
    fn bezier_sampling() {
        let pts = sample_bezier(&[[0.0, 0.0], [1.0, 2.0], [2.0, 0.0]], 11);
        assert_eq!(pts.len(), 11);
        assert!(close(pts[0][0], 0.0) && close(pts[10][0], 2.0));
        assert!(close(pts[5][0], 1.0) && close(pts[5][1], 1.0));
        let single = sample_bezier(&[[3.0, 4.0]], 11);
        assert!(single.iter().all(|p| *p == [3.0, 4.0]));
    }

    #[test]
    fn bad_input_is_an_error() {
        let mut s = Owned::new(vec![straight(0.0)], vec![straight(0.0)], vec![0.9]);
        s.inc.clear();
        let err = try_evaluate_openlane([s.view()], &OpenLaneConfig::default());
        assert!(matches!(err, Err(OpenLaneError::Sample { index: 0, .. })));
        let cfg = OpenLaneConfig {
            frechet_thresholds: vec![],
            ..OpenLaneConfig::default()
        };
        assert!(matches!(
            try_evaluate_openlane([], &cfg),
            Err(OpenLaneError::Config(_))
        ));
    }
}
