//! Which samples a report draws: the best and the worst by per-sample M-F.

use std::cmp::Ordering;

use eval::per_sample::SampleMetrics;

/// The samples a report draws, as indices into the per-sample list.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Ranking {
    /// The highest M-F first.
    pub best: Vec<usize>,
    /// The lowest M-F first.
    pub worst: Vec<usize>,
    /// Ranked samples drawn in neither list (the cap left them out).
    pub not_drawn: usize,
    /// Samples without an M-F (no GT centerline, skipped by the protocol): never ranked.
    pub unranked: Vec<usize>,
}

/// Ranks the samples by M-F (ties by token) and picks at most `cap` to draw: the best
/// `ceil(cap / 2)` and the worst of the rest, so that with `cap >= n` every ranked sample
/// is drawn exactly once (the better half under "best", the worse under "worst").
pub fn rank_samples(metrics: &[SampleMetrics], cap: usize) -> Ranking {
    let mut ranked: Vec<usize> = (0..metrics.len())
        .filter(|&i| metrics[i].m_f.is_some())
        .collect();
    let unranked = (0..metrics.len())
        .filter(|&i| metrics[i].m_f.is_none())
        .collect();
    ranked.sort_by(|&a, &b| {
        let (ma, mb) = (&metrics[a], &metrics[b]);
        mb.m_f
            .partial_cmp(&ma.m_f)
            .unwrap_or(Ordering::Equal)
            .then_with(|| ma.token.cmp(&mb.token))
    });
    let n = ranked.len();
    let shown = cap.min(n);
    let n_best = shown.div_ceil(2);
    let n_worst = shown - n_best;
    let best = ranked[..n_best].to_vec();
    let worst = ranked[n - n_worst..].iter().rev().copied().collect();
    Ranking {
        best,
        worst,
        not_drawn: n - shown,
        unranked,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use eval::{EvalOptions, Protocol, per_sample::evaluate_per_sample};
    use scene::{Centerline, LaneGraph, Scene};

    fn scene(token: &str, dx: f64, lanes: usize) -> Scene {
        let lane = |x: f64| Centerline {
            points: vec![[x, 5.0], [x, 20.0], [x, 40.0]],
            score: Some(0.9),
        };
        Scene {
            token: token.into(),
            lanes: LaneGraph {
                lanes: (0..lanes).map(|k| lane(10.0 * k as f64 + dx)).collect(),
                edges: vec![],
                association: None,
            },
            objects: vec![],
            visibility: None,
            semantic: None,
        }
    }

    /// Five samples whose predictions are off by 0, 0.6, 1.2, 1.8, 2.4 m, and one without
    /// GT lanes.
    fn metrics() -> Vec<SampleMetrics> {
        let offsets = [1.2, 0.0, 2.4, 0.6, 1.8];
        let mut gt: Vec<Scene> = (0..5).map(|i| scene(&format!("s{i}"), 0.0, 2)).collect();
        let mut pred: Vec<Scene> = offsets
            .iter()
            .enumerate()
            .map(|(i, &d)| scene(&format!("s{i}"), d, 2))
            .collect();
        gt.push(scene("empty", 0.0, 0));
        pred.push(scene("empty", 0.0, 1));
        evaluate_per_sample(
            &gt,
            &pred,
            &[],
            &Protocol::stsu_v1(),
            &EvalOptions::default(),
        )
        .expect("per sample")
    }

    #[test]
    fn best_then_worst_within_the_cap() {
        let m = metrics();
        let r = rank_samples(&m, 3);
        assert_eq!(r.best, vec![1, 3]);
        assert_eq!(r.worst, vec![2]);
        assert_eq!(r.not_drawn, 2);
        assert_eq!(r.unranked, vec![5]);
        let all = rank_samples(&m, 100);
        assert_eq!(all.best, vec![1, 3, 0]);
        assert_eq!(all.worst, vec![2, 4]);
        assert_eq!(all.not_drawn, 0);
        let none = rank_samples(&m, 0);
        assert!(none.best.is_empty() && none.worst.is_empty());
        assert_eq!(none.not_drawn, 5);
    }
}
