//! Evaluation of BEV lane graphs and objects by the paper's protocol.
//!
//! Protocol `stsu-v1` reproduces the metrics of the STSU reference code (Can et al., ICCV
//! 2021) to the digit, quirks included (docs/protocol.md §5): point precision / recall of matched
//! centerlines at ten distance thresholds (M-Pre, M-Rec, M-F), the detection ratio,
//! connectivity precision / recall / IoU / F, per-class object IoU on the BEV grid and
//! instance precision / recall. Protocol `openlane-v2` computes the OpenLane-V2 lane metrics
//! DET_l and TOP_ll on the same scenes.
//!
//! Counts are accumulated over the whole dataset and divided once at the end; the raw counts
//! stay in the [`Report`] so that curves can be redrawn.
//!
//! ```
//! use eval::{evaluate, EvalOptions, Protocol};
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
//! let report = evaluate(&[gt], &[pred], &[], &Protocol::stsu_v1(), &EvalOptions::default()).unwrap();
//! let lanes = report.lanes.as_ref().unwrap();
//! assert!((lanes.m_f - 0.9995).abs() < 1e-3); // perfect, up to the reference's epsilons
//! ```

pub mod bench;
pub mod input;
pub mod lanes;
pub mod numpy;
pub mod objects;
pub mod openlane;
pub mod per_sample;
pub mod protocol;
pub mod report;

use geom::{Mask, Roi};
use scene::Scene;

pub use lanes::{ConnectivityMetrics, LaneMetrics};
pub use objects::ObjectMetrics;
pub use protocol::{Family, Protocol};
pub use report::Report;

/// Why an evaluation could not run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The prediction file names a token twice.
    #[error("predictions: token {token:?} appears more than once")]
    DuplicatePrediction {
        /// The token.
        token: String,
    },
    /// A prediction for a sample the ground truth does not have.
    #[error("predictions: scene {index} has token {token:?}, which is not in the ground truth")]
    UnknownToken {
        /// The token.
        token: String,
        /// Position of the scene in the prediction file (0-based).
        index: usize,
    },
    /// GT samples without a prediction.
    #[error(
        "predictions: {count} ground-truth sample(s) have no prediction (first: token {first:?}); pass --allow-missing to count them as empty predictions"
    )]
    MissingPredictions {
        /// How many.
        count: usize,
        /// The first missing token.
        first: String,
    },
    /// Predicted and GT curves of one sample have different numbers of control points.
    #[error(
        "sample {token:?}: the predicted centerlines have {pred} control points but the ground truth has {gt}; the metrics compare control points one to one"
    )]
    ControlPointCount {
        /// The sample.
        token: String,
        /// GT control points per curve.
        gt: usize,
        /// Predicted control points per curve.
        pred: usize,
    },
    /// The OpenLane-V2 metrics rejected their input.
    #[error("openlane-v2: {0}")]
    OpenLane(String),
    /// The visibility masks do not line up with the GT scenes.
    #[error("{0}")]
    Visibility(String),
    /// The protocol does not have the metrics asked for.
    #[error("{0}")]
    Unsupported(String),
    /// A prediction's semantic map could not be read.
    #[error("{0}")]
    SemanticMap(String),
}

/// Where the predictions' semantic maps ([`scene::Scene::semantic`]) are found.
#[derive(Clone, Copy, Debug)]
pub struct MapSource<'a> {
    /// The file the predictions were read from: map paths are relative to its directory.
    pub predictions: &'a std::path::Path,
    /// The 1-based line of each prediction scene in that file
    /// ([`scene::ReadOutcome::lines`]), for messages; empty when unknown.
    pub lines: &'a [usize],
}

impl MapSource<'_> {
    /// The map of prediction `j`, if it has one.
    fn load(&self, pred: &[Scene], j: usize) -> Result<Option<scene::SemanticMap>, EvalError> {
        let Some(r) = &pred[j].semantic else {
            return Ok(None);
        };
        scene::SemanticMap::read(r, self.predictions)
            .map(Some)
            .map_err(|e| {
                let at = match self.lines.get(j) {
                    Some(l) => format!("{}:{l}", self.predictions.display()),
                    None => format!("{} (scene {j})", self.predictions.display()),
                };
                EvalError::SemanticMap(format!("{at}: semantic.path: {e}"))
            })
    }
}

/// Options of one evaluation run (not part of the protocol).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EvalOptions {
    /// Count GT samples without a prediction as empty predictions instead of failing.
    pub allow_missing: bool,
    /// Threads to use (0: all available cores).
    pub threads: usize,
}

/// Evaluates predictions against ground truth, paired by token.
///
/// `visibility` is empty (every cell counts) or holds one optional mask per GT scene.
/// Semantic maps are not scored ([`evaluate_with_maps`] does).
pub fn evaluate(
    gt: &[Scene],
    pred: &[Scene],
    visibility: &[Option<Mask>],
    protocol: &Protocol,
    opts: &EvalOptions,
) -> Result<Report, EvalError> {
    evaluate_with_maps(gt, pred, visibility, None, protocol, opts)
}

/// [`evaluate`], and when `maps` is given and a prediction references a semantic map, the
/// refined maps' object IoU too ([`objects::RefinedAccumulator`]; the report's
/// `objects.refined`). Maps are read one sample at a time, by the evaluation threads.
pub fn evaluate_with_maps(
    gt: &[Scene],
    pred: &[Scene],
    visibility: &[Option<Mask>],
    maps: Option<MapSource<'_>>,
    protocol: &Protocol,
    opts: &EvalOptions,
) -> Result<Report, EvalError> {
    check_visibility(gt, visibility)?;
    let pairs = input::pair_by_token(gt, pred, opts.allow_missing)?;
    let roi = Roi::default();
    let missing = pairs.iter().filter(|p| p.is_none()).count();
    let mut report = match protocol.family {
        Family::Stsu => {
            let maps = maps.filter(|_| pred.iter().any(|p| p.semantic.is_some()));
            evaluate_stsu(&roi, gt, pred, &pairs, visibility, maps, protocol, opts)?
        }
        Family::Openlane => evaluate_openlane(gt, pred, &pairs, protocol)?,
    };
    report.missing_predictions = missing as u64;
    Ok(report)
}

/// `visibility` is empty (every cell counts) or holds one mask per GT scene.
pub(crate) fn check_visibility(gt: &[Scene], visibility: &[Option<Mask>]) -> Result<(), EvalError> {
    if !visibility.is_empty() && visibility.len() != gt.len() {
        return Err(EvalError::Visibility(format!(
            "{} visibility masks for {} ground-truth samples",
            visibility.len(),
            gt.len()
        )));
    }
    Ok(())
}

fn threads(opts: &EvalOptions, work: usize) -> usize {
    let n = if opts.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        opts.threads
    };
    n.clamp(1, work.max(1))
}

struct Partial {
    lanes: lanes::LaneAccumulator,
    objects: Option<objects::ObjectAccumulator>,
    refined: Option<objects::RefinedAccumulator>,
}

impl Partial {
    fn new(protocol: &Protocol, maps: bool) -> Self {
        let obj_cfg = protocol.objects.as_ref();
        Partial {
            lanes: lanes::LaneAccumulator::new(&protocol.lanes),
            objects: obj_cfg.map(objects::ObjectAccumulator::new),
            refined: obj_cfg
                .filter(|_| maps)
                .map(objects::RefinedAccumulator::new),
        }
    }
}

impl Partial {
    fn merge(&mut self, part: &Partial) {
        self.lanes.merge(&part.lanes);
        if let (Some(t), Some(p)) = (self.objects.as_mut(), part.objects.as_ref()) {
            t.merge(p);
        }
        if let (Some(t), Some(p)) = (self.refined.as_mut(), part.refined.as_ref()) {
            t.merge(p);
        }
    }

    /// The report of the counts (protocol `stsu-v1` family), without the missing count.
    fn report(&self, protocol: &Protocol) -> Report {
        let (lane_metrics, connectivity) = self.lanes.finish();
        Report {
            protocol: protocol.name.clone(),
            samples: self.lanes.samples(),
            skipped_no_gt: self.lanes.skipped(),
            missing_predictions: 0,
            lanes: Some(lane_metrics),
            connectivity: Some(connectivity),
            objects: self.objects.as_ref().map(|o| {
                let mut m = o.finish();
                m.refined = self.refined.as_ref().map(|r| r.finish());
                m
            }),
            openlane: None,
        }
    }
}

/// What one evaluation step reads: the ground truth, its visibility masks and the protocol.
struct Inputs<'a> {
    roi: &'a Roi,
    gt: &'a [Scene],
    visibility: &'a [Option<Mask>],
    protocol: &'a Protocol,
    opts: &'a EvalOptions,
}

/// The counts of the `(GT index, prediction index)` pairs `work` (`None`: no prediction),
/// on [`EvalOptions::threads`] threads; the counts are integers, so the split does not
/// change them.
fn accumulate(
    inputs: &Inputs<'_>,
    pred: &[Scene],
    work: &[(usize, Option<usize>)],
    maps: Option<MapSource<'_>>,
) -> Result<Partial, EvalError> {
    let Inputs {
        roi,
        gt,
        visibility,
        protocol,
        opts,
    } = *inputs;
    let lane_cfg = &protocol.lanes;
    let obj_cfg = protocol.objects.as_ref();
    let n = work.len();
    let n_threads = threads(opts, n);
    let chunk = n.div_ceil(n_threads).max(1);
    let run = |items: &[(usize, Option<usize>)]| -> Result<Partial, EvalError> {
        let mut part = Partial::new(protocol, maps.is_some());
        for &(i, pj) in items {
            let p = pj.map(|j| &pred[j]);
            let sample = input::lane_sample(roi, lane_cfg, &gt[i], p)?;
            // A skipped sample is counted as such; the reference code skips its objects too.
            let skip = part.lanes.skips(&sample);
            part.lanes.add(&sample);
            if skip {
                continue;
            }
            if let (Some(cfg), Some(acc)) = (obj_cfg, part.objects.as_mut()) {
                let vis = visibility.get(i).cloned().flatten();
                let sample = input::object_sample(roi, cfg, &gt[i], p, vis);
                acc.add(&sample);
                if let (Some(src), Some(refined)) = (maps, part.refined.as_mut()) {
                    let map = match pj {
                        Some(j) => src.load(pred, j)?,
                        None => None,
                    };
                    refined.add(&sample, map.as_ref());
                }
            }
        }
        Ok(part)
    };
    let parts: Vec<Result<Partial, EvalError>> = std::thread::scope(|s| {
        let handles: Vec<_> = work
            .chunks(chunk)
            .map(|items| s.spawn(move || run(items)))
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect()
    });
    let mut total = Partial::new(protocol, maps.is_some());
    for part in parts {
        total.merge(&part?);
    }
    Ok(total)
}

#[allow(clippy::too_many_arguments)]
fn evaluate_stsu(
    roi: &Roi,
    gt: &[Scene],
    pred: &[Scene],
    pairs: &[Option<usize>],
    visibility: &[Option<Mask>],
    maps: Option<MapSource<'_>>,
    protocol: &Protocol,
    opts: &EvalOptions,
) -> Result<Report, EvalError> {
    let inputs = Inputs {
        roi,
        gt,
        visibility,
        protocol,
        opts,
    };
    let work: Vec<(usize, Option<usize>)> = pairs.iter().copied().enumerate().collect();
    Ok(accumulate(&inputs, pred, &work, maps)?.report(protocol))
}

/// An evaluation of predictions that arrive in batches ([`scene::stream_scenes`]) against
/// ground truth held in memory: each batch is scored and dropped, so the memory does not
/// grow with the prediction file (only a flag per GT sample is kept). The report is the
/// one [`evaluate_with_maps`] gives on the same scenes, bit for bit: the counts are
/// integers, whatever the order they are added in. Protocols of the `stsu` family only.
pub struct StreamingEval<'a> {
    roi: Roi,
    gt: &'a [Scene],
    visibility: &'a [Option<Mask>],
    protocol: &'a Protocol,
    opts: &'a EvalOptions,
    /// The prediction file, when its semantic maps are scored.
    maps: Option<&'a std::path::Path>,
    by_token: std::collections::HashMap<&'a str, usize>,
    seen: Vec<bool>,
    received: usize,
    any_map: bool,
    total: Partial,
}

impl<'a> StreamingEval<'a> {
    /// Starts an evaluation; `maps` is the prediction file when the semantic maps its
    /// scenes reference are to be scored (paths relative to its directory).
    ///
    /// # Errors
    /// [`EvalError::Unsupported`] for the OpenLane-V2 protocols (their AP ranks every
    /// prediction at once), [`EvalError::Visibility`] for masks that do not match `gt`.
    pub fn new(
        gt: &'a [Scene],
        visibility: &'a [Option<Mask>],
        maps: Option<&'a std::path::Path>,
        protocol: &'a Protocol,
        opts: &'a EvalOptions,
    ) -> Result<Self, EvalError> {
        if protocol.family != Family::Stsu {
            return Err(EvalError::Unsupported(format!(
                "protocol {} ranks every prediction at once: it is not evaluated as a stream",
                protocol.name
            )));
        }
        check_visibility(gt, visibility)?;
        Ok(StreamingEval {
            roi: Roi::default(),
            gt,
            visibility,
            protocol,
            opts,
            maps,
            by_token: gt
                .iter()
                .enumerate()
                .map(|(i, g)| (g.token.as_str(), i))
                .collect(),
            seen: vec![false; gt.len()],
            received: 0,
            any_map: false,
            total: Partial::new(protocol, maps.is_some()),
        })
    }

    /// Scores the next batch of predictions; `lines` holds the file line of each (for the
    /// messages about semantic maps; may be empty).
    ///
    /// # Errors
    /// [`EvalError::UnknownToken`] (its index counts the scenes of every batch so far),
    /// [`EvalError::DuplicatePrediction`], and the errors of [`evaluate`].
    pub fn add(&mut self, batch: &[Scene], lines: &[usize]) -> Result<(), EvalError> {
        let mut work = Vec::with_capacity(batch.len());
        for (j, p) in batch.iter().enumerate() {
            let Some(&i) = self.by_token.get(p.token.as_str()) else {
                return Err(EvalError::UnknownToken {
                    token: p.token.clone(),
                    index: self.received + j,
                });
            };
            if std::mem::replace(&mut self.seen[i], true) {
                return Err(EvalError::DuplicatePrediction {
                    token: p.token.clone(),
                });
            }
            work.push((i, Some(j)));
        }
        self.received += batch.len();
        self.any_map |= batch.iter().any(|p| p.semantic.is_some());
        let maps = self
            .maps
            .map(|predictions| MapSource { predictions, lines });
        let part = accumulate(&self.inputs(), batch, &work, maps)?;
        self.total.merge(&part);
        Ok(())
    }

    fn inputs(&self) -> Inputs<'_> {
        Inputs {
            roi: &self.roi,
            gt: self.gt,
            visibility: self.visibility,
            protocol: self.protocol,
            opts: self.opts,
        }
    }

    /// Scores the GT samples that got no prediction (as empty predictions, when allowed)
    /// and returns the report.
    ///
    /// # Errors
    /// [`EvalError::MissingPredictions`] without [`EvalOptions::allow_missing`].
    pub fn finish(mut self) -> Result<Report, EvalError> {
        let missing: Vec<(usize, Option<usize>)> = (0..self.gt.len())
            .filter(|&i| !self.seen[i])
            .map(|i| (i, None))
            .collect();
        if let Some(&(first, _)) = missing.first()
            && !self.opts.allow_missing
        {
            return Err(EvalError::MissingPredictions {
                count: missing.len(),
                first: self.gt[first].token.clone(),
            });
        }
        let maps = self.maps.map(|predictions| MapSource {
            predictions,
            lines: &[],
        });
        let part = accumulate(&self.inputs(), &[], &missing, maps)?;
        self.total.merge(&part);
        if !self.any_map {
            // As evaluate_with_maps: no prediction referenced a map, no refined metrics.
            self.total.refined = None;
        }
        let mut report = self.total.report(self.protocol);
        report.missing_predictions = missing.len() as u64;
        Ok(report)
    }
}

fn evaluate_openlane(
    gt: &[Scene],
    pred: &[Scene],
    pairs: &[Option<usize>],
    protocol: &Protocol,
) -> Result<Report, EvalError> {
    let cfg = protocol.openlane.clone().unwrap_or_default();
    struct Owned {
        gt_lanes: Vec<Vec<[f64; 2]>>,
        gt_incidence: Vec<bool>,
        pred_lanes: Vec<Vec<[f64; 2]>>,
        pred_scores: Vec<f64>,
        pred_assoc: Vec<f64>,
    }
    let thr = protocol.lanes.score_threshold;
    let owned: Vec<Owned> = gt
        .iter()
        .zip(pairs)
        .map(|(g, p)| {
            let p = p.map(|j| &pred[j]);
            let mut o = Owned {
                gt_lanes: g.lanes.lanes.iter().map(|c| c.points.clone()).collect(),
                gt_incidence: g.lanes.incidence(),
                pred_lanes: Vec::new(),
                pred_scores: Vec::new(),
                pred_assoc: Vec::new(),
            };
            if let Some(p) = p {
                let kept: Vec<usize> = (0..p.lanes.lanes.len())
                    .filter(|&i| p.lanes.lanes[i].score.unwrap_or(1.0) > thr || thr == 0.0)
                    .collect();
                let assoc = p.lanes.association_or_edges();
                let n_all = p.lanes.lanes.len();
                for &i in &kept {
                    o.pred_lanes.push(p.lanes.lanes[i].points.clone());
                    o.pred_scores.push(p.lanes.lanes[i].score.unwrap_or(1.0));
                    for &j in &kept {
                        o.pred_assoc.push(assoc[i * n_all + j]);
                    }
                }
            }
            o
        })
        .collect();
    let samples = owned.iter().map(|o| openlane::OlSample {
        gt_lanes: &o.gt_lanes,
        gt_incidence: &o.gt_incidence,
        pred_lanes: &o.pred_lanes,
        pred_scores: &o.pred_scores,
        pred_assoc: &o.pred_assoc,
    });
    let ol_report = openlane::try_evaluate_openlane(samples, &cfg)
        .map_err(|e| EvalError::OpenLane(e.to_string()))?;
    Ok(Report {
        protocol: protocol.name.clone(),
        samples: gt.len() as u64,
        skipped_no_gt: 0,
        missing_predictions: 0,
        lanes: None,
        connectivity: None,
        objects: None,
        openlane: Some(ol_report),
    })
}
