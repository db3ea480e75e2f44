//! HungarianMatcher: costs against scalar formulas, brute-force optimality, batched vs one by
//! one, empty ground truth, every target matched once.

use burn::prelude::*;
use model::{LaneOutput, ObjectOutput};
use proptest::prelude::*;
use train::{HungarianMatcher, MatcherConfig, SampleTargets};

/// A hand-made batch of network outputs (host values, in the network's units).
#[derive(Clone, Debug)]
struct Outputs {
    /// `[B][N][2]` lane logits.
    lane_logits: Vec<Vec<[f32; 2]>>,
    /// `[B][N][R]` control points.
    control: Vec<Vec<Vec<[f32; 2]>>>,
    /// `[B][M][C + 1]` object logits.
    object_logits: Vec<Vec<Vec<f32>>>,
    /// `[B][M]` boxes.
    boxes: Vec<Vec<[f32; 5]>>,
}

impl Outputs {
    fn tensors(&self, device: &Device) -> (LaneOutput, ObjectOutput) {
        let b = self.lane_logits.len();
        let n = self.lane_logits[0].len();
        let r = self.control[0][0].len();
        let m = self.boxes[0].len();
        let c1 = self.object_logits[0][0].len();
        let flat = |v: Vec<f32>, shape: Vec<usize>| TensorData::new(v, shape);
        let logits = flat(
            self.lane_logits
                .iter()
                .flatten()
                .flatten()
                .copied()
                .collect(),
            vec![b, n, 2],
        );
        let control = flat(
            self.control
                .iter()
                .flatten()
                .flatten()
                .flatten()
                .copied()
                .collect(),
            vec![b, n, r, 2],
        );
        let ologits = flat(
            self.object_logits
                .iter()
                .flatten()
                .flatten()
                .copied()
                .collect(),
            vec![b, m, c1],
        );
        let boxes = flat(
            self.boxes.iter().flatten().flatten().copied().collect(),
            vec![b, m, 5],
        );
        let lanes = LaneOutput {
            logits: Tensor::from_data(logits, device),
            endpoints: None,
            control: Tensor::from_data(control, device),
            assoc_features: Tensor::zeros([b, n, 4], device),
            assoc_logits: Tensor::zeros([b, n, n], device),
        };
        let objects = ObjectOutput {
            logits: Tensor::from_data(ologits, device),
            boxes: Tensor::from_data(boxes, device),
        };
        (lanes, objects)
    }

    fn sample(&self, s: usize) -> Outputs {
        Outputs {
            lane_logits: vec![self.lane_logits[s].clone()],
            control: vec![self.control[s].clone()],
            object_logits: vec![self.object_logits[s].clone()],
            boxes: vec![self.boxes[s].clone()],
        }
    }
}

fn softmax(l: &[f32]) -> Vec<f64> {
    let max = l
        .iter()
        .fold(f64::NEG_INFINITY, |m, &v| m.max(f64::from(v)));
    let e: Vec<f64> = l.iter().map(|&v| (f64::from(v) - max).exp()).collect();
    let s: f64 = e.iter().sum();
    e.iter().map(|v| v / s).collect()
}

/// `docs/model.md` §2's lane cost, as a scalar formula.
fn lane_cost(cfg: &MatcherConfig, o: &Outputs, s: usize, q: usize, t: &[[f32; 2]]) -> f64 {
    let p = softmax(&o.lane_logits[s][q])[1];
    let l1: f64 = o.control[s][q]
        .iter()
        .zip(t)
        .map(|(a, b)| f64::from((a[0] - b[0]).abs() + (a[1] - b[1]).abs()))
        .sum();
    -cfg.cost_class * p + cfg.cost_control * l1
}

/// `docs/model.md` §2's object cost, as a scalar formula.
fn object_cost(
    cfg: &MatcherConfig,
    o: &Outputs,
    s: usize,
    q: usize,
    class: usize,
    t: &[f32; 5],
) -> f64 {
    let p = softmax(&o.object_logits[s][q])[class];
    let b = o.boxes[s][q].map(f64::from);
    let t = t.map(f64::from);
    let center = (b[0] - t[0]).abs() + (b[1] - t[1]).abs();
    let size = (b[2] - t[2]).abs() + (b[3] - t[3]).abs();
    let angle = ((2.0 * b[4]).cos() - (2.0 * t[4]).cos()).abs()
        + ((2.0 * b[4]).sin() - (2.0 * t[4]).sin()).abs();
    -cfg.cost_object_class * p
        + cfg.cost_center * center
        + cfg.cost_size * size
        + cfg.cost_angle * angle
}

/// The minimal total cost over all one-to-one assignments of `min(rows, cols)` pairs.
fn brute_force(rows: usize, cols: usize, cost: &dyn Fn(usize, usize) -> f64) -> f64 {
    fn rec(
        i: usize,
        rows: usize,
        cols: usize,
        used: &mut Vec<bool>,
        cost: &dyn Fn(usize, usize) -> f64,
    ) -> f64 {
        // Assign the smaller side completely: iterate over the rows when rows <= cols.
        if i == rows.min(cols) {
            return 0.0;
        }
        let other = rows.max(cols);
        let mut best = f64::INFINITY;
        for j in 0..other {
            if used[j] {
                continue;
            }
            used[j] = true;
            let c = if rows <= cols { cost(i, j) } else { cost(j, i) };
            best = best.min(c + rec(i + 1, rows, cols, used, cost));
            used[j] = false;
        }
        best
    }
    rec(0, rows, cols, &mut vec![false; rows.max(cols)], cost)
}

const R: usize = 3;
const C: usize = 3;

fn point() -> impl Strategy<Value = [f32; 2]> {
    [0.0f32..1.0, 0.0f32..1.0]
}

fn a_box() -> impl Strategy<Value = [f32; 5]> {
    [
        0.0f32..1.0,
        0.0f32..1.0,
        0.0f32..0.2,
        0.0f32..0.1,
        0.0f32..std::f32::consts::PI,
    ]
}

/// A batch of `b` samples with `n` lane and `m` object queries.
fn outputs(b: usize, n: usize, m: usize) -> impl Strategy<Value = Outputs> {
    (
        prop::collection::vec(prop::collection::vec([-3.0f32..3.0, -3.0f32..3.0], n), b),
        prop::collection::vec(
            prop::collection::vec(prop::collection::vec(point(), R), n),
            b,
        ),
        prop::collection::vec(
            prop::collection::vec(prop::collection::vec(-3.0f32..3.0, C + 1), m),
            b,
        ),
        prop::collection::vec(prop::collection::vec(a_box(), m), b),
    )
        .prop_map(|(lane_logits, control, object_logits, boxes)| Outputs {
            lane_logits,
            control,
            object_logits,
            boxes,
        })
}

fn targets(max_lanes: usize, max_objects: usize) -> impl Strategy<Value = SampleTargets> {
    (
        prop::collection::vec(prop::collection::vec(point(), R), 0..=max_lanes),
        prop::collection::vec((0..C, a_box()), 0..=max_objects),
    )
        .prop_map(|(lane_control, objects)| {
            let n = lane_control.len();
            SampleTargets {
                lane_control,
                incidence: vec![vec![false; n]; n],
                object_classes: objects.iter().map(|o| o.0).collect(),
                object_boxes: objects.iter().map(|o| o.1).collect(),
            }
        })
}

fn check_one_to_one(pairs: &[(usize, usize)], rows: usize, cols: usize) {
    assert_eq!(pairs.len(), rows.min(cols), "{pairs:?}");
    assert!(
        pairs.windows(2).all(|w| w[0].0 < w[1].0),
        "sorted by query, distinct: {pairs:?}"
    );
    let mut seen = vec![false; cols];
    for &(q, t) in pairs {
        assert!(q < rows && t < cols && !seen[t], "{pairs:?}");
        seen[t] = true;
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// The assignment's total cost equals the brute-force minimum, for up to 6 queries and
    /// 4 targets (and the transposed case, more targets than queries); the costs are the
    /// scalar formulas of `docs/model.md` §2.
    #[test]
    fn equals_brute_force(
        (o, t) in (1usize..=6, 1usize..=6).prop_flat_map(|(n, m)| (outputs(1, n, m), targets(6, 6)))
    ) {
        let device = Device::flex();
        let cfg = MatcherConfig::new();
        let matcher = HungarianMatcher::new(cfg.clone());
        let (lanes, objects) = o.tensors(&device);
        let costs = &matcher.costs(&lanes, &objects, std::slice::from_ref(&t))[0];
        let matched = &matcher.forward(&lanes, &objects, std::slice::from_ref(&t))[0];
        let n = o.lane_logits[0].len();
        let m = o.boxes[0].len();
        // Device costs agree with the scalar formulas.
        for q in 0..n {
            for (j, tl) in t.lane_control.iter().enumerate() {
                let want = lane_cost(&cfg, &o, 0, q, tl);
                prop_assert!((costs.lanes.get(q, j) - want).abs() < 1e-4, "{} vs {want}", costs.lanes.get(q, j));
            }
            }
        for q in 0..m {
            for j in 0..t.num_objects() {
                let want = object_cost(&cfg, &o, 0, q, t.object_classes[j], &t.object_boxes[j]);
                prop_assert!((costs.objects.get(q, j) - want).abs() < 1e-4, "{} vs {want}", costs.objects.get(q, j));
            }
        }
        check_one_to_one(&matched.lanes, n, t.num_lanes());
        check_one_to_one(&matched.objects, m, t.num_objects());
        if n <= 6 && t.num_lanes() <= 6 {
            let best = brute_force(n, t.num_lanes(), &|q, j| lane_cost(&cfg, &o, 0, q, &t.lane_control[j]));
            let got: f64 = matched.lanes.iter().map(|&(q, j)| lane_cost(&cfg, &o, 0, q, &t.lane_control[j])).sum();
            prop_assert!((got - best).abs() < 1e-6 * (1.0 + best.abs()) + 1e-5, "{got} vs brute force {best}");
        }
        let ocost = |q: usize, j: usize| object_cost(&cfg, &o, 0, q, t.object_classes[j], &t.object_boxes[j]);
        let best = brute_force(m, t.num_objects(), &ocost);
        let got: f64 = matched.objects.iter().map(|&(q, j)| ocost(q, j)).sum();
        prop_assert!((got - best).abs() < 1e-6 * (1.0 + best.abs()) + 1e-5, "{got} vs brute force {best}");
    }

    /// A batch gives the same assignment as each sample on its own, whatever the GT counts.
    #[test]
    fn batched_equals_one_by_one(
        (o, ts) in (1usize..=4).prop_flat_map(|b| (outputs(b, 6, 5), prop::collection::vec(targets(6, 5), b)))
    ) {
        let device = Device::flex();
        let matcher = HungarianMatcher::new(MatcherConfig::new());
        let (lanes, objects) = o.tensors(&device);
        let batched = matcher.forward(&lanes, &objects, &ts);
        prop_assert_eq!(batched.len(), ts.len());
        for (s, t) in ts.iter().enumerate() {
            let (l, ob) = o.sample(s).tensors(&device);
            let single = matcher.forward(&l, &ob, std::slice::from_ref(t));
            prop_assert_eq!(&batched[s], &single[0], "sample {}", s);
        }
    }

    /// With at least as many queries as targets, every target is matched exactly once.
    #[test]
    fn every_target_matched_once(
        (o, t) in (4usize..=8).prop_flat_map(|n| (outputs(1, n, n), targets(4, 4)))
    ) {
        let device = Device::flex();
        let matcher = HungarianMatcher::new(MatcherConfig::new());
        let (lanes, objects) = o.tensors(&device);
        let m = &matcher.forward(&lanes, &objects, std::slice::from_ref(&t))[0];
        let mut lane_targets: Vec<usize> = m.lanes.iter().map(|p| p.1).collect();
        lane_targets.sort_unstable();
        prop_assert_eq!(lane_targets, (0..t.num_lanes()).collect::<Vec<_>>());
        let mut object_targets: Vec<usize> = m.objects.iter().map(|p| p.1).collect();
        object_targets.sort_unstable();
        prop_assert_eq!(object_targets, (0..t.num_objects()).collect::<Vec<_>>());
    }
}

#[test]
fn empty_ground_truth_gives_an_empty_match() {
    let device = Device::flex();
    let o = Outputs {
        lane_logits: vec![vec![[0.0, 1.0]; 3]; 2],
        control: vec![vec![vec![[0.5, 0.5]; R]; 3]; 2],
        object_logits: vec![vec![vec![0.0; C + 1]; 2]; 2],
        boxes: vec![vec![[0.5, 0.5, 0.1, 0.05, 1.0]; 2]; 2],
    };
    let (lanes, objects) = o.tensors(&device);
    let matcher = HungarianMatcher::default();
    let empty = SampleTargets::default();
    let m = matcher.forward(&lanes, &objects, &[empty.clone(), empty.clone()]);
    assert!(
        m.iter().all(|s| s.lanes.is_empty() && s.objects.is_empty()),
        "{m:?}"
    );
    // One sample with ground truth, one without.
    let one = SampleTargets {
        lane_control: vec![vec![[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]]],
        incidence: vec![vec![false]],
        object_classes: vec![2],
        object_boxes: vec![[0.4, 0.4, 0.1, 0.05, 0.5]],
    };
    let m = matcher.forward(&lanes, &objects, &[empty, one]);
    assert!(m[0].lanes.is_empty() && m[0].objects.is_empty());
    assert_eq!(m[1].lanes.len(), 1);
    assert_eq!(m[1].objects.len(), 1);
}

#[test]
fn hand_case_picks_the_nearest_confident_query() {
    // Query 0 is far from the target, query 1 near but unsure, query 2 near and sure.
    let device = Device::flex();
    let target = vec![[0.2, 0.2], [0.4, 0.4], [0.6, 0.6]];
    let o = Outputs {
        lane_logits: vec![vec![[-4.0, 4.0], [4.0, -4.0], [-4.0, 4.0]]],
        control: vec![vec![
            vec![[0.9, 0.9]; R],
            target.clone(),
            vec![[0.21, 0.2], [0.4, 0.4], [0.6, 0.6]],
        ]],
        object_logits: vec![vec![vec![0.0; C + 1]]],
        boxes: vec![vec![[0.5; 5]]],
    };
    let (lanes, objects) = o.tensors(&device);
    let t = SampleTargets {
        lane_control: vec![target],
        incidence: vec![vec![false]],
        ..SampleTargets::default()
    };
    let matcher = HungarianMatcher::default();
    let costs = &matcher.costs(&lanes, &objects, std::slice::from_ref(&t))[0];
    // Query 1: p = sigmoid(-8) = 3.35e-4, L1 = 0: cost -2p. Query 2: p ~ 1, L1 = 0.01.
    let p1 = 1.0 / (1.0 + 8f64.exp());
    assert!((costs.lanes.get(1, 0) - (-2.0 * p1)).abs() < 1e-6);
    assert!((costs.lanes.get(2, 0) - (-2.0 * (1.0 - p1) + 0.01)).abs() < 1e-5);
    let m = matcher.forward(&lanes, &objects, &[t]);
    assert_eq!(m[0].lanes, vec![(2, 0)]);
}

#[test]
fn non_finite_outputs_still_assign() {
    let device = Device::flex();
    let mut o = Outputs {
        lane_logits: vec![vec![[0.0, 1.0]; 2]],
        control: vec![vec![vec![[0.5, 0.5]; R]; 2]],
        object_logits: vec![vec![vec![0.0; C + 1]]],
        boxes: vec![vec![[0.5; 5]]],
    };
    o.control[0][0][1][0] = f32::NAN;
    let (lanes, objects) = o.tensors(&device);
    let t = SampleTargets {
        lane_control: vec![vec![[0.5, 0.5]; R]],
        incidence: vec![vec![false]],
        ..SampleTargets::default()
    };
    let m = HungarianMatcher::default().forward(&lanes, &objects, &[t]);
    assert_eq!(m[0].lanes, vec![(1, 0)], "the NaN query loses");
}
