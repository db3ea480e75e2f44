//! From scenes (metres, the file format) to the normalised samples the metrics read, and the
//! pairing of ground truth with predictions by token.

use std::collections::HashMap;

use geom::{BevBox, Mask, Point, Roi};
use scene::Scene;

use crate::EvalError;
use crate::lanes::LaneSample;
use crate::objects::{ObjectCells, ObjectSample};
use crate::protocol::{LaneProtocol, ObjectProtocol};

/// For each GT scene (in GT order), the index of its prediction, or None when it has none
/// and missing predictions are allowed (counted as empty).
pub fn pair_by_token(
    gt: &[Scene],
    pred: &[Scene],
    allow_missing: bool,
) -> Result<Vec<Option<usize>>, EvalError> {
    let mut by_token: HashMap<&str, usize> = HashMap::with_capacity(pred.len());
    for (i, p) in pred.iter().enumerate() {
        if by_token.insert(p.token.as_str(), i).is_some() {
            return Err(EvalError::DuplicatePrediction {
                token: p.token.clone(),
            });
        }
    }
    let gt_tokens: std::collections::HashSet<&str> = gt.iter().map(|g| g.token.as_str()).collect();
    if let Some((i, p)) = pred
        .iter()
        .enumerate()
        .find(|(_, p)| !gt_tokens.contains(p.token.as_str()))
    {
        return Err(EvalError::UnknownToken {
            token: p.token.clone(),
            index: i,
        });
    }
    let mut missing = Vec::new();
    let pairs: Vec<Option<usize>> = gt
        .iter()
        .map(|g| {
            let found = by_token.get(g.token.as_str()).copied();
            if found.is_none() {
                missing.push(g.token.clone());
            }
            found
        })
        .collect();
    if !missing.is_empty() && !allow_missing {
        return Err(EvalError::MissingPredictions {
            count: missing.len(),
            first: missing[0].clone(),
        });
    }
    Ok(pairs)
}

fn normalised<'a>(roi: &'a Roi, pts: &'a [[f64; 2]]) -> impl Iterator<Item = Point> + 'a {
    pts.iter().map(move |&p| roi.to_normalised(p))
}

/// The lane sample of one GT / prediction pair.
pub fn lane_sample(
    roi: &Roi,
    cfg: &LaneProtocol,
    gt: &Scene,
    pred: Option<&Scene>,
) -> Result<LaneSample, EvalError> {
    let gt_lanes = &gt.lanes.lanes;
    let n_gt = gt_lanes.len();
    let mut n_control = gt_lanes.first().map_or(0, |c| c.points.len());
    let mut s = LaneSample {
        gt_incidence: gt.lanes.incidence(),
        ..LaneSample::default()
    };
    for c in gt_lanes {
        s.gt_control.extend(normalised(roi, &c.points));
    }
    let Some(pred) = pred else {
        s.n_control = n_control;
        return Ok(s);
    };
    let kept: Vec<usize> = pred
        .lanes
        .lanes
        .iter()
        .enumerate()
        .filter(|(_, c)| c.score.unwrap_or(1.0) > cfg.score_threshold)
        .map(|(i, _)| i)
        .collect();
    if let Some(&first) = kept.first() {
        let pred_n = pred.lanes.lanes[first].points.len();
        if n_gt == 0 {
            n_control = pred_n;
        } else if pred_n != n_control {
            return Err(EvalError::ControlPointCount {
                token: gt.token.clone(),
                gt: n_control,
                pred: pred_n,
            });
        }
    }
    let assoc = pred.lanes.association_or_edges();
    let n_all = pred.lanes.lanes.len();
    for &i in &kept {
        s.pred_control
            .extend(normalised(roi, &pred.lanes.lanes[i].points));
        for &j in &kept {
            s.pred_assoc.push(assoc[i * n_all + j]);
        }
    }
    s.n_control = n_control;
    debug_assert_eq!(n_gt, s.n_gt());
    Ok(s)
}

/// The object sample of one GT / prediction pair. Objects of unscored classes are left out.
pub fn object_sample(
    roi: &Roi,
    cfg: &ObjectProtocol,
    gt: &Scene,
    pred: Option<&Scene>,
    visible: Option<Mask>,
) -> ObjectSample {
    let rows = roi.rows();
    let cols = roi.cols();
    let cells = |o: &scene::Object| -> Option<ObjectCells> {
        let class = cfg.classes.iter().position(|c| *c == o.class)?;
        let corners = BevBox::new(o.center, o.length, o.width, o.yaw).corners();
        let px: Vec<Point> = corners.iter().map(|&p| roi.metres_to_pixel(p)).collect();
        Some(ObjectCells {
            class,
            cells: geom::rasterise_convex(&px, rows, cols),
        })
    };
    let gt_cells = gt.objects.iter().filter_map(cells).collect();
    let pred_cells = pred
        .map(|p| {
            p.objects
                .iter()
                .filter(|o| o.score.unwrap_or(1.0) >= cfg.score_threshold)
                .filter_map(cells)
                .collect()
        })
        .unwrap_or_default();
    ObjectSample {
        gt: gt_cells,
        pred: pred_cells,
        visible,
        rows,
        cols,
    }
}
