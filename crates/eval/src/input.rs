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
        Some(ObjectCells {
            class,
            cells: geom::box_cells(&BevBox::new(o.center, o.length, o.width, o.yaw), roi),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::Protocol;
    use scene::{Centerline, Object};

    fn lane(points: &[[f64; 2]], score: Option<f64>) -> Centerline {
        Centerline {
            points: points.to_vec(),
            score,
        }
    }

    fn object(class: &str, center: [f64; 2], score: Option<f64>) -> Object {
        Object {
            class: class.into(),
            center,
            length: 4.0,
            width: 2.0,
            yaw: 0.0,
            score,
        }
    }

    /// Four predicted lanes with scores 0.9, 0.3 (dropped: not > 0.3), 0.31 and none (1.0).
    fn prediction() -> Scene {
        let mut p = Scene::new("t");
        p.lanes.lanes = vec![
            lane(&[[-25.0, 50.0], [0.0, 25.5], [25.0, 1.0]], Some(0.9)),
            lane(&[[0.0, 1.0], [0.0, 10.0], [0.0, 20.0]], Some(0.3)),
            lane(&[[12.5, 37.75], [12.5, 25.5], [12.5, 1.0]], Some(0.31)),
            lane(&[[-12.5, 1.0], [-12.5, 25.5], [-12.5, 50.0]], None),
        ];
        // association[i][j] = (10 i + j) / 100, to see which entries are kept.
        p.lanes.association = Some(
            (0..4)
                .flat_map(|i| (0..4).map(move |j| (10 * i + j) as f64 / 100.0))
                .collect(),
        );
        p
    }

    #[test]
    fn lane_samples_are_normalised_filtered_and_keep_the_association_submatrix() {
        let roi = Roi::default();
        let cfg = Protocol::stsu_v1().lanes;
        let mut gt = Scene::new("t");
        gt.lanes.lanes = vec![
            lane(&[[-25.0, 50.0], [0.0, 25.5], [25.0, 1.0]], None),
            lane(&[[12.5, 37.75], [12.5, 25.5], [12.5, 1.0]], None),
        ];
        gt.lanes.edges = vec![[0, 1]];
        let s = lane_sample(&roi, &cfg, &gt, Some(&prediction())).expect("sample");
        // u = (x + 25) / 50, v = (50 - z) / 49: exact for these values.
        assert_eq!(
            s.gt_control,
            vec![
                [0.0, 0.0],
                [0.5, 0.5],
                [1.0, 1.0],
                [0.75, 0.25],
                [0.75, 0.5],
                [0.75, 1.0]
            ]
        );
        assert_eq!(s.gt_incidence, vec![false, true, false, false]);
        assert_eq!((s.n_control, s.n_gt(), s.n_pred()), (3, 2, 3));
        // Kept: lanes 0, 2 and 3 (lane 1's score 0.3 is not > 0.3).
        assert_eq!(
            s.pred_control,
            vec![
                [0.0, 0.0],
                [0.5, 0.5],
                [1.0, 1.0],
                [0.75, 0.25],
                [0.75, 0.5],
                [0.75, 1.0],
                [0.25, 1.0],
                [0.25, 0.5],
                [0.25, 0.0]
            ]
        );
        assert_eq!(
            s.pred_assoc,
            vec![0.0, 0.02, 0.03, 0.2, 0.22, 0.23, 0.3, 0.32, 0.33]
        );

        // Without an association the edges count as probability 1 (self-edges included).
        let mut p = prediction();
        p.lanes.association = None;
        p.lanes.edges = vec![[0, 1], [0, 2], [3, 3]];
        let s = lane_sample(&roi, &cfg, &gt, Some(&p)).expect("sample");
        assert_eq!(
            s.pred_assoc,
            vec![0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
        );

        // No prediction: GT only.
        let s = lane_sample(&roi, &cfg, &gt, None).expect("sample");
        assert_eq!((s.n_control, s.n_gt(), s.n_pred()), (3, 2, 0));

        // Kept predictions must have the GT's number of control points.
        let mut p = prediction();
        for l in &mut p.lanes.lanes {
            l.points.push([0.0, 1.0]);
        }
        let e = lane_sample(&roi, &cfg, &gt, Some(&p)).expect_err("4 vs 3 control points");
        assert!(matches!(
            e,
            EvalError::ControlPointCount { gt: 3, pred: 4, .. }
        ));
    }

    #[test]
    fn object_samples_keep_scored_classes_and_scores_from_the_threshold_on() {
        let roi = Roi::default();
        let cfg = Protocol::stsu_v1().objects.expect("objects");
        let mut gt = Scene::new("t");
        gt.objects = vec![
            object("trailer", [5.0, 30.0], None), // not scored: left out
            object("car", [0.0, 25.5], None),
        ];
        let mut p = Scene::new("t");
        p.objects = vec![
            object("car", [0.0, 25.5], Some(0.3)), // kept: >= 0.3
            object("car", [5.0, 25.5], Some(0.29)),
            object("bus", [-5.0, 25.5], None),
            object("trailer", [5.0, 30.0], Some(0.9)),
        ];
        let s = object_sample(&roi, &cfg, &gt, Some(&p), Some(Mask::full(196, 200)));
        assert_eq!((s.rows, s.cols), (196, 200));
        assert_eq!(s.visible.as_ref().map(Mask::count), Some(196 * 200));
        assert_eq!(s.gt.iter().map(|o| o.class).collect::<Vec<_>>(), vec![0]);
        assert_eq!(
            s.pred.iter().map(|o| o.class).collect::<Vec<_>>(),
            vec![0, 2]
        );
        // The 4 m x 2 m car at (0, 25.5), yaw 0: corners at columns 100 -+ 8 and rows
        // 98 -+ 4, boundary included: 17 x 9 cells.
        assert_eq!(s.gt[0].cells.area(), 17 * 9);
        assert!(s.gt[0].cells.contains(94, 92) && s.gt[0].cells.contains(102, 108));
        assert!(!s.gt[0].cells.contains(93, 100) && !s.gt[0].cells.contains(98, 109));
        assert_eq!(s.pred[0].cells, s.gt[0].cells);
        let none = object_sample(&roi, &cfg, &gt, None, None);
        assert!(none.pred.is_empty() && none.visible.is_none());
    }

    #[test]
    fn pairing_by_token() {
        let scenes =
            |tokens: &[&str]| -> Vec<Scene> { tokens.iter().map(|&t| Scene::new(t)).collect() };
        let gt = scenes(&["a", "b", "c"]);

        let pairs = pair_by_token(&gt, &scenes(&["c", "b", "a"]), false).expect("complete");
        assert_eq!(pairs, vec![Some(2), Some(1), Some(0)]);

        let e = pair_by_token(&gt, &scenes(&["c", "a"]), false).expect_err("b missing");
        assert!(
            matches!(&e, EvalError::MissingPredictions { count: 1, first } if first == "b"),
            "{e}"
        );
        assert!(e.to_string().contains("--allow-missing"), "{e}");
        let pairs = pair_by_token(&gt, &scenes(&["c", "a"]), true).expect("allowed");
        assert_eq!(pairs, vec![Some(1), None, Some(0)]);

        let e = pair_by_token(&gt, &scenes(&["a", "b", "a"]), true).expect_err("duplicate");
        assert!(
            matches!(&e, EvalError::DuplicatePrediction { token } if token == "a"),
            "{e}"
        );

        let e = pair_by_token(&gt, &scenes(&["a", "z"]), true).expect_err("unknown");
        assert!(
            matches!(&e, EvalError::UnknownToken { token, index: 1 } if token == "z"),
            "{e}"
        );
    }
}
