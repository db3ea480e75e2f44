//! What of a scene is drawn: score thresholds, junction merging, the edges to show.

use geom::{Bezier, Point};
use scene::{Centerline, LaneGraph, Object, Scene, merge_junctions};

/// Which lanes, edges and objects of a scene a picture shows, and how lane ends are placed.
///
/// The default shows everything as it is (ground truth). For predictions,
/// [`Selection::predictions`] applies the stsu-v1 score thresholds and merges junctions as
/// the paper's figures do.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Selection {
    /// Lanes are drawn when their score is above this (lanes without a score always are).
    pub lane_score_above: Option<f64>,
    /// Objects are drawn when their score is at least this (objects without a score always
    /// are).
    pub object_score_at_least: Option<f64>,
    /// An edge `i -> j` is shown (and joins a junction) when its association (or edge
    /// indicator) is above this.
    pub edge_above: f64,
    /// Merge the junctions of the shown edges before drawing ([`scene::merge_junctions`]:
    /// end and start points meeting at a junction move to their mean). Display only.
    pub merge_junctions: bool,
    /// With [`Selection::merge_junctions`], an edge joins a junction only when lane `i`'s
    /// end and lane `j`'s start are at most this far apart (metres); a farther edge is
    /// drawn as a connector instead. Without it, a weak model's spurious edges chain every
    /// lane into one star-shaped junction and hide the curves. `None`: no limit (the
    /// supplementary's rule as written).
    pub merge_max_gap: Option<f64>,
}

impl Default for Selection {
    fn default() -> Self {
        Selection {
            lane_score_above: None,
            object_score_at_least: None,
            edge_above: 0.5,
            merge_junctions: false,
            merge_max_gap: None,
        }
    }
}

impl Selection {
    /// For predictions: lanes with score > 0.3, objects with score >= 0.3 (protocol
    /// stsu-v1's defaults), edges with association > 0.5, junctions merged (the paper's
    /// supplementary) where an edge's end and start are within [`PREDICTION_MERGE_GAP`].
    pub fn predictions() -> Self {
        Selection {
            lane_score_above: Some(0.3),
            object_score_at_least: Some(0.3),
            edge_above: 0.5,
            merge_junctions: true,
            merge_max_gap: Some(PREDICTION_MERGE_GAP),
        }
    }
}

/// The largest end-to-start gap (metres) that [`Selection::predictions`] merges into a
/// junction: a lane width and a bit.
pub const PREDICTION_MERGE_GAP: f64 = 4.0;

/// A lane ready to draw.
#[derive(Clone, Debug)]
pub(crate) struct Lane {
    /// Its index in the scene (for its colour).
    pub index: usize,
    /// Its score, if it has one.
    pub score: Option<f64>,
    /// Control points after merging, metres.
    pub control: Vec<Point>,
    /// The curve sampled at [`CURVE_SAMPLES`] points, metres.
    pub curve: Vec<Point>,
}

/// Points per drawn centerline.
pub(crate) const CURVE_SAMPLES: usize = 50;

/// The selected part of a scene.
#[derive(Clone, Debug, Default)]
pub(crate) struct Selected<'a> {
    pub lanes: Vec<Lane>,
    /// Shown edges, as indices into `lanes`.
    pub edges: Vec<[usize; 2]>,
    pub objects: Vec<&'a Object>,
}

fn keep_score(score: Option<f64>, keep: impl Fn(f64) -> bool) -> bool {
    score.is_none_or(keep)
}

/// `graph` with the association of every pair whose end-to-start gap exceeds `gap`
/// metres set to 0 (so that it joins no junction).
fn within_gap(graph: &LaneGraph, gap: f64) -> LaneGraph {
    let m = graph.len();
    let mut association = graph.association_or_edges();
    for (i, a) in graph.lanes.iter().enumerate() {
        for (j, b) in graph.lanes.iter().enumerate() {
            let (Some(end), Some(start)) = (a.points.last(), b.points.first()) else {
                continue;
            };
            if (end[0] - start[0]).hypot(end[1] - start[1]) > gap {
                association[i * m + j] = 0.0;
            }
        }
    }
    LaneGraph {
        lanes: graph.lanes.clone(),
        edges: Vec::new(),
        association: Some(association),
    }
}

pub(crate) fn select<'a>(scene: &'a Scene, sel: &Selection) -> Selected<'a> {
    let graph = &scene.lanes;
    let n = graph.len();
    let kept: Vec<usize> = (0..n)
        .filter(|&i| {
            let lane = &graph.lanes[i];
            lane.points.len() >= 2
                && keep_score(lane.score, |s| sel.lane_score_above.is_none_or(|t| s > t))
        })
        .collect();
    // The graph of the kept lanes: edges and association restricted and renumbered.
    let full = graph.association_or_edges();
    let m = kept.len();
    let mut association = vec![0.0; m * m];
    for (a, &i) in kept.iter().enumerate() {
        for (b, &j) in kept.iter().enumerate() {
            association[a * m + b] = full.get(i * n + j).copied().unwrap_or(0.0);
        }
    }
    let sub = LaneGraph {
        lanes: kept.iter().map(|&i| graph.lanes[i].clone()).collect(),
        edges: Vec::new(),
        association: Some(association),
    };
    let edges: Vec<[usize; 2]> = (0..m)
        .flat_map(|a| (0..m).map(move |b| [a, b]))
        .filter(|&[a, b]| {
            a != b
                && sub
                    .association
                    .as_ref()
                    .is_some_and(|p| p[a * m + b] > sel.edge_above)
        })
        .collect();
    let placed: Vec<Centerline> = if sel.merge_junctions {
        match sel.merge_max_gap {
            Some(gap) => merge_junctions(&within_gap(&sub, gap), sel.edge_above),
            None => merge_junctions(&sub, sel.edge_above),
        }
    } else {
        sub.lanes.clone()
    };
    let lanes = kept
        .iter()
        .zip(placed)
        .filter_map(|(&index, lane)| {
            let curve = Bezier::new(lane.points.clone()).ok()?.sample(CURVE_SAMPLES);
            let finite = curve.iter().all(|p| p[0].is_finite() && p[1].is_finite());
            finite.then_some(Lane {
                index,
                score: lane.score,
                control: lane.points,
                curve,
            })
        })
        .collect::<Vec<_>>();
    // A lane dropped for non-finite points takes its edges with it.
    let position: Vec<Option<usize>> = {
        let mut pos = vec![None; n];
        for (k, lane) in lanes.iter().enumerate() {
            pos[lane.index] = Some(k);
        }
        pos
    };
    let edges = edges
        .into_iter()
        .filter_map(|[a, b]| Some([position[kept[a]]?, position[kept[b]]?]))
        .collect();
    let objects = scene
        .objects
        .iter()
        .filter(|o| {
            keep_score(o.score, |s| {
                sel.object_score_at_least.is_none_or(|t| s >= t)
            })
        })
        .collect();
    Selected {
        lanes,
        edges,
        objects,
    }
}

/// Line opacity for a lane: 1 without a score, otherwise growing with the score from 0.25.
pub(crate) fn lane_alpha(score: Option<f64>) -> u8 {
    match score {
        None => 255,
        Some(s) => {
            let s = if s.is_finite() {
                s.clamp(0.0, 1.0)
            } else {
                0.0
            };
            (255.0 * (0.25 + 0.75 * s)).round() as u8
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lane(points: &[[f64; 2]], score: Option<f64>) -> Centerline {
        Centerline {
            points: points.to_vec(),
            score,
        }
    }

    #[test]
    fn thresholds_renumber_edges_and_merge() {
        let mut s = Scene::new("t");
        s.lanes.lanes = vec![
            lane(&[[0.0, 1.0], [0.0, 10.0]], Some(0.9)),
            lane(&[[5.0, 1.0], [5.0, 10.0]], Some(0.1)),
            lane(&[[1.0, 12.0], [2.0, 20.0]], Some(0.8)),
        ];
        // 0 -> 2 strongly, 1 -> 2 strongly (but 1 is dropped by its score).
        s.lanes.association = Some(vec![0.0, 0.0, 0.9, 0.0, 0.0, 0.9, 0.0, 0.0, 0.0]);
        let sel = select(&s, &Selection::predictions());
        assert_eq!(
            sel.lanes.iter().map(|l| l.index).collect::<Vec<_>>(),
            vec![0, 2]
        );
        assert_eq!(sel.edges, vec![[0, 1]]);
        // The junction of lane 0's end (0, 10) and lane 2's start (1, 12).
        assert_eq!(sel.lanes[0].control[1], [0.5, 11.0]);
        assert_eq!(sel.lanes[1].control[0], [0.5, 11.0]);
        assert_eq!(sel.lanes[0].curve.len(), CURVE_SAMPLES);
        // Without thresholds everything is kept and nothing moves.
        let all = select(&s, &Selection::default());
        assert_eq!(all.lanes.len(), 3);
        assert_eq!(all.lanes[0].control[1], [0.0, 10.0]);
        assert_eq!(all.edges, vec![[0, 2], [1, 2]]);
    }

    #[test]
    fn alpha_follows_score() {
        assert_eq!(lane_alpha(None), 255);
        assert_eq!(lane_alpha(Some(1.0)), 255);
        assert_eq!(lane_alpha(Some(0.0)), 64);
        assert_eq!(lane_alpha(Some(f64::NAN)), 64);
        assert!(lane_alpha(Some(0.5)) < lane_alpha(Some(0.9)));
    }
}
