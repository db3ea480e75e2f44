//! Metrics of every sample on its own: the same protocol as [`evaluate`](crate::evaluate),
//! run on a dataset of one sample, so that a report can show and rank single samples.
//!
//! The per-sample numbers use exactly the dataset-level code (one call of
//! [`evaluate`](crate::evaluate) per sample); they are not averaged into the dataset's
//! numbers, which divide the pooled counts once (docs/protocol.md §5).
//!
//! ```
//! use eval::per_sample::evaluate_per_sample;
//! use eval::{EvalOptions, Protocol};
//! use scene::{Centerline, LaneGraph, Scene};
//!
//! let lane = |x: f64| Centerline { points: vec![[x, 5.0], [x, 20.0], [x, 40.0]], score: Some(0.9) };
//! let gt = Scene {
//!     token: "t0".into(),
//!     lanes: LaneGraph { lanes: vec![lane(-2.0), lane(2.0)], edges: vec![], association: None },
//!     objects: vec![],
//!     visibility: None,
//!     semantic: None,
//! };
//! let pred = gt.clone();
//! let per = evaluate_per_sample(&[gt], &[pred], &[], &Protocol::stsu_v1(), &EvalOptions::default()).unwrap();
//! assert!((per[0].m_f.unwrap() - 0.9995).abs() < 1e-3);
//! ```

use geom::Mask;
use scene::Scene;

use crate::protocol::Family;
use crate::{EvalError, EvalOptions, Protocol, Report, evaluate};

/// The metrics of one sample (fractions in [0, 1]); `None` where the protocol does not score
/// the sample or the metric (a sample without GT centerline under `skip`; no objects).
#[derive(Clone, Debug, PartialEq)]
pub struct SampleMetrics {
    /// The sample's token.
    pub token: String,
    /// Position of the sample in the ground truth.
    pub index: usize,
    /// GT centerlines.
    pub gt_lanes: usize,
    /// Predicted centerlines above the protocol's score threshold.
    pub pred_lanes: usize,
    /// GT objects.
    pub gt_objects: usize,
    /// Predicted objects at or above the protocol's object score threshold.
    pub pred_objects: usize,
    /// Whether the protocol left the sample out (no GT centerline).
    pub skipped: bool,
    /// Whether the sample had no prediction (counted as empty).
    pub missing_prediction: bool,
    /// M-Pre.
    pub m_precision: Option<f64>,
    /// M-Rec.
    pub m_recall: Option<f64>,
    /// M-F: what samples are ranked by.
    pub m_f: Option<f64>,
    /// Detection ratio.
    pub detection: Option<f64>,
    /// C-Pre (the protocol's connectivity, quirks included).
    pub c_precision: Option<f64>,
    /// C-Rec.
    pub c_recall: Option<f64>,
    /// C-IoU.
    pub c_iou: Option<f64>,
    /// C-IoU of the strict variant (true GT edges only).
    pub c_iou_strict: Option<f64>,
    /// Object IoU pooled over classes (visible cells of all classes together); `None` when
    /// neither GT nor prediction covers a cell.
    pub object_iou: Option<f64>,
    /// The sample's full report.
    pub report: Report,
}

impl SampleMetrics {
    fn from_report(
        token: &str,
        index: usize,
        gt: &Scene,
        pred: Option<&Scene>,
        protocol: &Protocol,
        report: Report,
    ) -> Self {
        let lane_thr = protocol.lanes.score_threshold;
        let obj_thr = protocol.objects.as_ref().map_or(0.0, |o| o.score_threshold);
        let pred_lanes = pred.map_or(0, |p| {
            p.lanes
                .lanes
                .iter()
                .filter(|c| c.score.unwrap_or(1.0) > lane_thr)
                .count()
        });
        let pred_objects = pred.map_or(0, |p| {
            p.objects
                .iter()
                .filter(|o| o.score.unwrap_or(1.0) >= obj_thr)
                .count()
        });
        let skipped = report.samples == 0;
        let lanes = report.lanes.as_ref().filter(|_| !skipped);
        let conn = report.connectivity.as_ref().filter(|_| !skipped);
        let object_iou = report.objects.as_ref().filter(|_| !skipped).and_then(|o| {
            let tp: u64 = o.seg_tp.iter().sum();
            let all = tp + o.seg_fp.iter().sum::<u64>() + o.seg_fn.iter().sum::<u64>();
            (all > 0).then(|| tp as f64 / all as f64)
        });
        SampleMetrics {
            token: token.to_string(),
            index,
            gt_lanes: gt.lanes.lanes.len(),
            pred_lanes,
            gt_objects: gt.objects.len(),
            pred_objects,
            skipped,
            missing_prediction: pred.is_none(),
            m_precision: lanes.map(|l| l.m_precision),
            m_recall: lanes.map(|l| l.m_recall),
            m_f: lanes.map(|l| l.m_f),
            detection: lanes.map(|l| l.detection),
            c_precision: conn.map(|c| c.precision),
            c_recall: conn.map(|c| c.recall),
            c_iou: conn.map(|c| c.iou),
            c_iou_strict: conn.and_then(|c| c.strict.as_ref().map(|s| s.iou)),
            object_iou,
            report,
        }
    }
}

/// Evaluates every GT sample on its own against its prediction (paired by token, as
/// [`evaluate`]), in GT order. Only protocols of the `stsu` family have per-sample metrics.
///
/// `visibility` is empty or holds one optional mask per GT scene, as for [`evaluate`].
pub fn evaluate_per_sample(
    gt: &[Scene],
    pred: &[Scene],
    visibility: &[Option<Mask>],
    protocol: &Protocol,
    opts: &EvalOptions,
) -> Result<Vec<SampleMetrics>, EvalError> {
    if protocol.family != Family::Stsu {
        return Err(EvalError::Unsupported(format!(
            "per-sample metrics exist for the stsu protocols only, not {}",
            protocol.name
        )));
    }
    crate::check_visibility(gt, visibility)?;
    // Checks the pairing once, with the errors of the dataset-level evaluation.
    let pairs = crate::input::pair_by_token(gt, pred, opts.allow_missing)?;
    let one = |i: usize| -> Result<SampleMetrics, EvalError> {
        let p = pairs[i].map(|j| &pred[j]);
        let vis = if visibility.is_empty() {
            &[][..]
        } else {
            std::slice::from_ref(&visibility[i])
        };
        let single = EvalOptions {
            allow_missing: true,
            threads: 1,
        };
        let report = evaluate(
            std::slice::from_ref(&gt[i]),
            p.map_or(&[][..], std::slice::from_ref),
            vis,
            protocol,
            &single,
        )?;
        Ok(SampleMetrics::from_report(
            &gt[i].token,
            i,
            &gt[i],
            p,
            protocol,
            report,
        ))
    };
    let n = gt.len();
    let n_threads = if opts.threads == 0 {
        std::thread::available_parallelism().map_or(1, |t| t.get())
    } else {
        opts.threads
    }
    .clamp(1, n.max(1));
    let chunk = n.div_ceil(n_threads).max(1);
    let parts: Vec<Result<Vec<SampleMetrics>, EvalError>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..n_threads)
            .map(|t| {
                let range = (t * chunk).min(n)..((t + 1) * chunk).min(n);
                let one = &one;
                s.spawn(move || range.map(one).collect())
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect()
    });
    let mut out = Vec::with_capacity(n);
    for part in parts {
        out.extend(part?);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use scene::{Centerline, LaneGraph};

    fn lane(x: f64) -> Centerline {
        Centerline {
            points: vec![[x, 5.0], [x, 20.0], [x, 40.0]],
            score: Some(0.9),
        }
    }

    fn scene(token: &str, xs: &[f64]) -> Scene {
        Scene {
            token: token.into(),
            lanes: LaneGraph {
                lanes: xs.iter().map(|&x| lane(x)).collect(),
                edges: vec![],
                association: None,
            },
            objects: vec![],
            visibility: None,
            semantic: None,
        }
    }

    #[test]
    fn one_sample_equals_the_dataset_evaluation() {
        let gt = vec![scene("a", &[-2.0, 2.0]), scene("b", &[-6.0, 0.0, 6.0])];
        let pred = vec![scene("b", &[-7.0, 0.1]), scene("a", &[-2.0, 2.0])];
        let protocol = Protocol::stsu_v1();
        let opts = EvalOptions::default();
        let per = evaluate_per_sample(&gt, &pred, &[], &protocol, &opts).expect("per sample");
        assert_eq!(per.len(), 2);
        assert_eq!(per[0].token, "a");
        assert_eq!(per[1].index, 1);
        let whole_b = evaluate(&gt[1..], &pred[..1], &[], &protocol, &opts).expect("b alone");
        let lanes = whole_b.lanes.as_ref().expect("lanes");
        assert_eq!(per[1].m_f, Some(lanes.m_f));
        assert_eq!(per[1].report, whole_b);
        // The perfect sample scores higher than the one with a lane 1 m off (0.02).
        assert!(per[0].m_f > per[1].m_f);
        assert_eq!((per[1].gt_lanes, per[1].pred_lanes), (3, 2));
        assert!(per[1].detection.expect("detection") < 0.7);
    }

    #[test]
    fn no_gt_lanes_is_skipped_and_missing_is_empty() {
        let gt = vec![scene("a", &[]), scene("b", &[1.0])];
        let pred = vec![scene("a", &[3.0])];
        let protocol = Protocol::stsu_v1();
        let strict = evaluate_per_sample(&gt, &pred, &[], &protocol, &EvalOptions::default());
        assert!(matches!(
            strict,
            Err(EvalError::MissingPredictions { count: 1, .. })
        ));
        let opts = EvalOptions {
            allow_missing: true,
            threads: 2,
        };
        let per = evaluate_per_sample(&gt, &pred, &[], &protocol, &opts).expect("per sample");
        assert!(per[0].skipped);
        assert_eq!(per[0].m_f, None);
        assert!(!per[1].skipped && per[1].missing_prediction);
        // No estimate: every GT point is a false negative.
        assert!(per[1].m_recall.expect("recall") < 1e-9);
        assert_eq!(per[1].object_iou, None);
    }

    #[test]
    fn openlane_has_no_per_sample_metrics() {
        let gt = vec![scene("a", &[1.0])];
        let openlane = Protocol::resolve("openlane-v2").expect("built in");
        let r = evaluate_per_sample(&gt, &gt, &[], &openlane, &EvalOptions::default());
        assert!(r.is_err());
    }

    #[test]
    fn empty_input() {
        let per = evaluate_per_sample(&[], &[], &[], &Protocol::stsu_v1(), &EvalOptions::default())
            .expect("empty");
        assert!(per.is_empty());
    }
}
