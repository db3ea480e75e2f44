//! SetCriterion: every term against a scalar computation, gradients, empty ground truth,
//! perfect predictions, pos_weight, auxiliary layers, and a short overfit of the tiny model.

use burn::optim::{AdamWConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::Distribution;
use model::{LaneOutput, ObjectOutput, SampleCamera, StsuConfig, StsuInput, StsuOutput};
use train::{
    HungarianMatcher, LossValues, LossWeights, MatcherConfig, SampleMatch, SampleTargets,
    SetCriterion, matched_control_error,
};

/// One decoder layer's outputs as host values.
#[derive(Clone, Debug)]
struct Layer {
    /// `[B][N][2 or 3]`.
    lane_logits: Vec<Vec<Vec<f32>>>,
    /// `[B][N][R]`.
    control: Vec<Vec<Vec<[f32; 2]>>>,
    /// `[B][N][N]`.
    assoc: Vec<Vec<Vec<f32>>>,
    /// `[B][M][C + 1]`.
    object_logits: Vec<Vec<Vec<f32>>>,
    /// `[B][M]`.
    boxes: Vec<Vec<[f32; 5]>>,
}

/// The tensors of a [`Layer`], kept so that their gradients can be read.
struct LayerTensors {
    lane_logits: Tensor<3>,
    control: Tensor<4>,
    assoc: Tensor<3>,
    object_logits: Tensor<3>,
    boxes: Tensor<3>,
}

impl Layer {
    fn dims(&self) -> (usize, usize, usize, usize, usize) {
        (
            self.lane_logits.len(),
            self.lane_logits[0].len(),
            self.control[0][0].len(),
            self.boxes[0].len(),
            self.object_logits[0][0].len(),
        )
    }

    fn tensors(&self, device: &Device) -> LayerTensors {
        let (b, n, r, m, c1) = self.dims();
        let t = |v: Vec<f32>, shape: Vec<usize>| TensorData::new(v, shape);
        LayerTensors {
            lane_logits: Tensor::from_data(
                t(
                    self.lane_logits
                        .iter()
                        .flatten()
                        .flatten()
                        .copied()
                        .collect(),
                    vec![b, n, self.lane_logits[0][0].len()],
                ),
                device,
            )
            .require_grad(),
            control: Tensor::from_data(
                t(
                    self.control
                        .iter()
                        .flatten()
                        .flatten()
                        .flatten()
                        .copied()
                        .collect(),
                    vec![b, n, r, 2],
                ),
                device,
            )
            .require_grad(),
            assoc: Tensor::from_data(
                t(
                    self.assoc.iter().flatten().flatten().copied().collect(),
                    vec![b, n, n],
                ),
                device,
            )
            .require_grad(),
            object_logits: Tensor::from_data(
                t(
                    self.object_logits
                        .iter()
                        .flatten()
                        .flatten()
                        .copied()
                        .collect(),
                    vec![b, m, c1],
                ),
                device,
            )
            .require_grad(),
            boxes: Tensor::from_data(
                t(
                    self.boxes.iter().flatten().flatten().copied().collect(),
                    vec![b, m, 5],
                ),
                device,
            )
            .require_grad(),
        }
    }
}

impl LayerTensors {
    fn outputs(&self) -> (LaneOutput, ObjectOutput) {
        let [b, n, _] = self.lane_logits.dims();
        let device = self.lane_logits.device();
        (
            LaneOutput {
                logits: self.lane_logits.clone(),
                endpoints: None,
                control: self.control.clone(),
                assoc_features: Tensor::zeros([b, n, 4], &device),
                assoc_logits: self.assoc.clone(),
            },
            ObjectOutput {
                logits: self.object_logits.clone(),
                boxes: self.boxes.clone(),
            },
        )
    }
}

fn output(last: &LayerTensors, aux: &[LayerTensors]) -> StsuOutput {
    let (lanes, objects) = last.outputs();
    StsuOutput {
        lanes,
        objects,
        aux: aux.iter().map(LayerTensors::outputs).collect(),
    }
}

fn log_softmax(l: &[f32]) -> Vec<f64> {
    let max = l
        .iter()
        .fold(f64::NEG_INFINITY, |m, &v| m.max(f64::from(v)));
    let lse = max
        + l.iter()
            .map(|&v| (f64::from(v) - max).exp())
            .sum::<f64>()
            .ln();
    l.iter().map(|&v| f64::from(v) - lse).collect()
}

fn softplus(x: f64) -> f64 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

/// `docs/model.md` §2's loss terms of one layer, computed with scalars from the given matches.
fn scalar_terms(
    layer: &Layer,
    targets: &[SampleTargets],
    matches: &[SampleMatch],
    w: &LossWeights,
) -> LossValues {
    let (b, n, _, m, c1) = layer.dims();
    let num_lanes = targets.iter().map(|t| t.num_lanes()).sum::<usize>().max(1) as f64;
    let num_objects = targets
        .iter()
        .map(|t| t.num_objects())
        .sum::<usize>()
        .max(1) as f64;
    let mut v = LossValues::default();
    // Lane existence.
    let (mut num, mut den) = (0.0, 0.0);
    // Two logits: "no lane" 0, "lane" 1; three: "lane" 1, "no object" 2.
    let no_lane = if layer.lane_logits[0][0].len() == 3 {
        2
    } else {
        0
    };
    for s in 0..b {
        for q in 0..n {
            let matched = matches[s].lanes.iter().any(|p| p.0 == q);
            let y = if matched { 1 } else { no_lane };
            let wy = if matched { 1.0 } else { w.lane_no_object };
            num -= wy * log_softmax(&layer.lane_logits[s][q])[y];
            den += wy;
        }
    }
    v.lane_class = num / den;
    // Control points and association.
    let (mut assoc, mut pairs) = (0.0, 0);
    for s in 0..b {
        for &(q, t) in &matches[s].lanes {
            for (p, g) in layer.control[s][q].iter().zip(&targets[s].lane_control[t]) {
                v.lane_control += f64::from((p[0] - g[0]).abs() + (p[1] - g[1]).abs());
            }
        }
        for &(qi, ti) in &matches[s].lanes {
            for &(qj, tj) in &matches[s].lanes {
                let x = f64::from(layer.assoc[s][qi][qj]);
                assoc += if targets[s].incidence[ti][tj] {
                    w.association_pos_weight * softplus(-x)
                } else {
                    softplus(x)
                };
                pairs += 1;
            }
        }
    }
    v.lane_control /= num_lanes;
    v.association = if pairs > 0 { assoc / pairs as f64 } else { 0.0 };
    // Objects.
    let (mut num, mut den) = (0.0, 0.0);
    for s in 0..b {
        for q in 0..m {
            let matched = matches[s].objects.iter().find(|p| p.0 == q);
            let y = matched.map_or(c1 - 1, |&(_, t)| targets[s].object_classes[t]);
            let wy = if y == c1 - 1 {
                w.object_no_object
            } else {
                w.object_class_weights.get(y).copied().unwrap_or(1.0)
            };
            num -= wy * log_softmax(&layer.object_logits[s][q])[y];
            den += wy;
            if let Some(&(_, t)) = matched {
                let p = layer.boxes[s][q].map(f64::from);
                let g = targets[s].object_boxes[t].map(f64::from);
                v.object_center += (p[0] - g[0]).abs() + (p[1] - g[1]).abs();
                v.object_size += (p[2] - g[2]).abs() + (p[3] - g[3]).abs();
                v.object_angle += ((2.0 * p[4]).cos() - (2.0 * g[4]).cos()).abs()
                    + ((2.0 * p[4]).sin() - (2.0 * g[4]).sin()).abs();
            }
        }
    }
    v.object_class = num / den;
    v.object_center /= num_objects;
    v.object_size /= num_objects;
    v.object_angle /= num_objects;
    v.total = w.lane_class * v.lane_class
        + w.lane_control * v.lane_control
        + w.association * v.association
        + w.object_class * v.object_class
        + w.object_center * v.object_center
        + w.object_size * v.object_size
        + w.object_angle * v.object_angle;
    v
}

/// Two samples with different GT counts: sample 0 has 3 lanes (edges 0 -> 1, 1 -> 2) and 2
/// objects, sample 1 one lane and no object. 4 lane and 3 object queries, R = 3, C = 2.
fn case() -> (Layer, Vec<SampleTargets>) {
    let lane = |u: f32| vec![[u, 0.9], [u + 0.02, 0.5], [u + 0.05, 0.1]];
    let targets = vec![
        SampleTargets {
            lane_control: vec![lane(0.2), lane(0.5), lane(0.7)],
            incidence: vec![
                vec![false, true, false],
                vec![false, false, true],
                vec![false, false, false],
            ],
            object_classes: vec![1, 0],
            object_boxes: vec![[0.3, 0.4, 0.09, 0.04, 1.5], [0.6, 0.2, 0.1, 0.05, 0.3]],
        },
        SampleTargets {
            lane_control: vec![lane(0.4)],
            incidence: vec![vec![false]],
            object_classes: vec![],
            object_boxes: vec![],
        },
    ];
    let jitter = |l: Vec<[f32; 2]>, d: f32| l.into_iter().map(|[u, v]| [u + d, v - d]).collect();
    let layer = Layer {
        lane_logits: [
            [[0.1, 1.2], [0.5, -0.3], [-0.2, 0.8], [1.0, 0.0]],
            [[0.3, 0.3], [-1.0, 0.5], [0.2, 0.1], [0.0, -0.4]],
        ]
        .iter()
        .map(|s| s.iter().map(|l| l.to_vec()).collect())
        .collect(),
        control: vec![
            vec![
                jitter(lane(0.5), 0.03),
                jitter(lane(0.9), 0.0),
                jitter(lane(0.2), -0.02),
                jitter(lane(0.7), 0.01),
            ],
            vec![
                jitter(lane(0.1), 0.0),
                jitter(lane(0.4), 0.04),
                jitter(lane(0.8), 0.0),
                jitter(lane(0.6), 0.0),
            ],
        ],
        assoc: vec![
            vec![
                vec![-1.0, 0.5, 0.2, -0.3],
                vec![0.4, -2.0, 1.1, 0.0],
                vec![1.5, 0.3, -0.7, 0.2],
                vec![0.1, -0.1, 0.6, -1.2],
            ],
            vec![vec![0.3, -0.2, 0.1, 0.0]; 4],
        ],
        object_logits: vec![
            vec![
                vec![0.2, 1.0, -0.5],
                vec![1.3, -0.2, 0.1],
                vec![-0.3, 0.0, 0.9],
            ],
            vec![vec![0.1, 0.2, 0.3]; 3],
        ],
        boxes: vec![
            vec![
                [0.61, 0.22, 0.12, 0.04, 0.35],
                [0.9, 0.9, 0.3, 0.1, 2.5],
                [0.28, 0.41, 0.08, 0.05, 1.45],
            ],
            vec![[0.5; 5]; 3],
        ],
    };
    (layer, targets)
}

fn assert_close(got: &LossValues, want: &LossValues, tol: f64) {
    let pairs = [
        ("lane_class", got.lane_class, want.lane_class),
        ("lane_control", got.lane_control, want.lane_control),
        ("association", got.association, want.association),
        ("object_class", got.object_class, want.object_class),
        ("object_center", got.object_center, want.object_center),
        ("object_size", got.object_size, want.object_size),
        ("object_angle", got.object_angle, want.object_angle),
        ("total", got.total, want.total),
    ];
    for (name, g, w) in pairs {
        assert!(
            (g - w).abs() <= tol * (1.0 + w.abs()),
            "{name}: got {g}, scalar {w}"
        );
    }
}

fn criterion(weights: LossWeights, aux: bool) -> SetCriterion {
    SetCriterion::new(HungarianMatcher::new(MatcherConfig::new()), weights, aux)
}

#[test]
fn every_term_matches_a_scalar_computation() {
    let device = Device::flex().autodiff();
    let (layer, targets) = case();
    let t = layer.tensors(&device);
    let crit = criterion(LossWeights::new(), false);
    let (terms, matches) = crit.forward(&output(&t, &[]), &targets);
    // The matching is the obvious one: each GT lane's nearest query.
    assert_eq!(matches[0].lanes, vec![(0, 1), (2, 0), (3, 2)]);
    assert_eq!(matches[1].lanes, vec![(1, 0)]);
    assert_eq!(matches[0].objects, vec![(0, 1), (2, 0)]);
    assert!(matches[1].objects.is_empty());
    let got = terms.values();
    let want = scalar_terms(&layer, &targets, &matches, &crit.weights);
    assert_close(&got, &want, 1e-5);
    assert_eq!(got.aux_total, 0.0);
    // A few values by hand, to pin the normalisation: lanes are off by 0.03 / 0.0 /
    // 0.02 / 0.01 in u and v at each of R = 3 points, over 4 GT lanes.
    let hand = (6.0 * 0.03 + 6.0 * 0.02 + 6.0 * 0.01 + 6.0 * 0.04) / 4.0;
    assert!(
        (got.lane_control - hand).abs() < 1e-5,
        "{}",
        got.lane_control
    );
    let centre = (0.01 + 0.02 + 0.02 + 0.01) / 2.0;
    assert!(
        (got.object_center - centre).abs() < 1e-5,
        "{}",
        got.object_center
    );
}

/// The reference code's three lane logits (an unused class 0, "lane" 1, "no object" 2):
/// unmatched queries are pushed to class 2, and class 0 only ever loses probability.
#[test]
fn three_lane_logits_train_as_the_reference_code() {
    let device = Device::flex().autodiff();
    let (mut layer, targets) = case();
    for (s, sample) in layer.lane_logits.iter_mut().enumerate() {
        for (q, l) in sample.iter_mut().enumerate() {
            // [unused, lane, no object]: the old "no lane" logit moves to the last place.
            *l = vec![0.3 - 0.1 * (s + q) as f32, l[1], l[0]];
        }
    }
    let t = layer.tensors(&device);
    let crit = criterion(LossWeights::new(), false);
    let (terms, matches) = crit.forward(&output(&t, &[]), &targets);
    let got = terms.values();
    let want = scalar_terms(&layer, &targets, &matches, &crit.weights);
    assert_close(&got, &want, 1e-5);
    // Raising class 0 everywhere can only raise the loss: it is nobody's target.
    let mut higher = layer.clone();
    for l in higher.lane_logits.iter_mut().flatten() {
        l[0] += 1.0;
    }
    let (more, _) = crit.forward(&output(&higher.tensors(&device), &[]), &targets);
    assert!(more.values().lane_class > got.lane_class + 1e-3);
}

/// The focal loss on the object classes: each query's weighted cross-entropy times
/// `(1 - p_t)^gamma` over the same denominator, against the scalar computation; gamma 0 is
/// the cross-entropy; confident correct queries count less.
#[test]
fn the_object_focal_loss_is_the_scalar_focal_loss() {
    let device = Device::flex().autodiff();
    let (layer, targets) = case();
    let t = layer.tensors(&device);
    let plain = criterion(LossWeights::new(), false);
    let (ce, matches) = plain.forward(&output(&t, &[]), &targets);
    let zero = criterion(LossWeights::new().with_object_focal_gamma(0.0), false);
    assert_eq!(
        zero.forward(&output(&t, &[]), &targets)
            .0
            .values()
            .object_class,
        ce.values().object_class
    );
    let gamma = 2.0;
    let weights = LossWeights::new().with_object_focal_gamma(gamma);
    let focal = criterion(weights.clone(), false);
    let (terms, focal_matches) = focal.forward(&output(&t, &[]), &targets);
    assert_eq!(
        matches, focal_matches,
        "the loss does not change the matching"
    );
    // The scalar focal loss over the cross-entropy's denominator (the summed weights).
    let (b, _, _, m, c1) = layer.dims();
    let (mut num, mut den) = (0.0, 0.0);
    for s in 0..b {
        for q in 0..m {
            let matched = matches[s].objects.iter().find(|p| p.0 == q);
            let y = matched.map_or(c1 - 1, |&(_, t)| targets[s].object_classes[t]);
            let wy = if matched.is_none() {
                weights.object_no_object
            } else {
                1.0
            };
            let lp = log_softmax(&layer.object_logits[s][q])[y];
            num -= wy * (1.0 - lp.exp()).powf(gamma) * lp;
            den += wy;
        }
    }
    let want = num / den;
    let got = terms.values().object_class;
    assert!(
        (got - want).abs() < 1e-5 * want.abs().max(1.0),
        "{got} vs {want}"
    );
    assert!(got < ce.values().object_class, "every factor is below 1");
}

/// The endpoint head's L1 (the reference code's `loss_endpoints`): the matched lanes' start
/// and end points against the GT's first and last control points, over 4 x the GT lanes,
/// weighted by `lane_endpoints` in the total; 0 without the head.
#[test]
fn the_endpoint_head_has_the_reference_codes_l1() {
    let device = Device::flex().autodiff();
    let (layer, targets) = case();
    let t = layer.tensors(&device);
    let crit = criterion(LossWeights::new(), false);
    let (plain, _) = crit.forward(&output(&t, &[]), &targets);
    assert_eq!(plain.values().lane_endpoints, 0.0);

    let (b, n, _, _, _) = layer.dims();
    let ends: Vec<f32> = (0..b * n * 4)
        .map(|i| 0.05 + 0.9 * (i as f32 / (b * n * 4) as f32))
        .collect();
    let mut out = output(&t, &[]);
    out.lanes.endpoints = Some(Tensor::from_data(
        TensorData::new(ends.clone(), [b, n, 2, 2]),
        &device,
    ));
    let (terms, matches) = crit.forward(&out, &targets);
    let (mut sum, mut lanes) = (0.0, 0);
    for (s, m) in matches.iter().enumerate() {
        for &(q, tgt) in &m.lanes {
            let c = &targets[s].lane_control[tgt];
            let want = [c[0][0], c[0][1], c[c.len() - 1][0], c[c.len() - 1][1]];
            for (k, w) in want.iter().enumerate() {
                sum += f64::from((ends[(s * n + q) * 4 + k] - w).abs());
            }
        }
        lanes += targets[s].num_lanes();
    }
    let got = terms.values();
    let want = sum / (4.0 * lanes as f64);
    assert!(
        (got.lane_endpoints - want).abs() < 1e-6,
        "{} vs {want}",
        got.lane_endpoints
    );
    let weight = LossWeights::new().lane_endpoints;
    assert!((got.total - plain.values().total - weight * want).abs() < 1e-5);
}

#[test]
fn object_class_weights_weight_the_cross_entropy_and_its_denominator() {
    let device = Device::flex().autodiff();
    let (layer, targets) = case();
    let t = layer.tensors(&device);
    let plain = criterion(LossWeights::new(), false);
    let weights = LossWeights::new().with_object_class_weights(vec![3.0, 12.0]);
    let weighted = criterion(weights, false);
    let (terms, matches) = weighted.forward(&output(&t, &[]), &targets);
    let got = terms.values();
    let want = scalar_terms(&layer, &targets, &matches, &weighted.weights);
    assert_close(&got, &want, 1e-5);
    // The denominator: sample 0's two objects (classes 1 and 0 here) weigh 12 + 3, its
    // unmatched query and sample 1's three weigh 0.1 each.
    let norms = weighted.normalizers(&output(&t, &[]), &targets);
    let classes = &targets[0].object_classes;
    let sum: f64 = classes.iter().map(|&c| [3.0, 12.0][c]).sum();
    assert!(
        (norms.object_class - (sum + 4.0 * 0.1)).abs() < 1e-12,
        "{norms:?}"
    );
    let (plain_terms, _) = plain.forward(&output(&t, &[]), &targets);
    assert!((plain_terms.values().object_class - got.object_class).abs() > 1e-4);
}

#[test]
fn aux_layers_add_their_own_matched_terms() {
    let device = Device::flex().autodiff();
    let (layer, targets) = case();
    let aux = layer.permuted();
    let (t, ta) = (layer.tensors(&device), aux.tensors(&device));
    let out = output(&t, std::slice::from_ref(&ta));
    let weights = LossWeights::new()
        .with_lane_control(2.0)
        .with_association(0.5);
    let with_aux = criterion(weights.clone(), true);
    let (terms, matches) = with_aux.forward(&out, &targets);
    let got = terms.values();
    let last = scalar_terms(&layer, &targets, &matches, &weights);
    let aux_matches = with_aux
        .matcher
        .forward(&out.aux[0].0, &out.aux[0].1, &targets);
    assert_ne!(aux_matches, matches, "the aux layer is matched on its own");
    let aux_want = scalar_terms(&aux, &targets, &aux_matches, &weights);
    assert!((got.aux_total - aux_want.total).abs() < 1e-5, "{got:?}");
    assert!((got.total - (last.total + aux_want.total)).abs() < 1e-5);
    // Without aux the same output ignores the aux layer.
    let (terms, _) = criterion(weights, false).forward(&out, &targets);
    assert!((terms.values().total - last.total).abs() < 1e-5);
}

impl Layer {
    /// An aux layer for this one: its queries permuted, so that it matches differently.
    fn permuted(&self) -> Layer {
        let mut aux = self.clone();
        for s in 0..aux.control.len() {
            aux.control[s].rotate_left(1);
            aux.boxes[s].rotate_left(1);
        }
        aux
    }

    /// Samples `range` of the batch.
    fn shard(&self, range: std::ops::Range<usize>) -> Layer {
        Layer {
            lane_logits: self.lane_logits[range.clone()].to_vec(),
            control: self.control[range.clone()].to_vec(),
            assoc: self.assoc[range.clone()].to_vec(),
            object_logits: self.object_logits[range.clone()].to_vec(),
            boxes: self.boxes[range].to_vec(),
        }
    }
}

#[test]
fn shards_normalised_by_the_batch_add_up_to_the_batch_loss() {
    // What the trainer's data-parallel workers rely on: each shard divides by the whole
    // batch's counts, so the shards' terms (and gradients) sum to the batch's.
    let device = Device::flex().autodiff();
    let (layer, targets) = case();
    let aux = layer.permuted();
    let weights = LossWeights::new()
        .with_lane_no_object(0.5)
        .with_object_no_object(0.2);
    let crit = criterion(weights, true);
    let (t, ta) = (layer.tensors(&device), aux.tensors(&device));
    let whole = output(&t, std::slice::from_ref(&ta));
    let (want, _) = crit.forward(&whole, &targets);
    let norms = crit.normalizers(&whole, &targets);
    // Sample 0 has 3 GT lanes and 2 objects, sample 1 one lane and none; 4 lane queries
    // and 3 object queries each.
    assert_eq!(norms.lanes, 4.0);
    assert_eq!(norms.pairs, 9.0 + 1.0);
    assert_eq!(norms.objects, 2.0);
    assert!((norms.lane_class - (4.0 + 4.0 * 0.5)).abs() < 1e-12);
    assert!((norms.object_class - (2.0 + 4.0 * 0.2)).abs() < 1e-12);
    let mut sum = LossValues::default();
    let mut grads = Vec::new();
    for range in [0..1, 1..2] {
        let (st, sa) = (
            layer.shard(range.clone()).tensors(&device),
            aux.shard(range.clone()).tensors(&device),
        );
        let (terms, _) = crit.forward_normalized(
            &output(&st, std::slice::from_ref(&sa)),
            &targets[range],
            &norms,
        );
        sum = sum + terms.values();
        let g = terms.total.backward();
        let control = st.control.grad(&g).expect("control gradient");
        grads.push(control.into_data().try_to_vec::<f32>().expect("f32"));
    }
    let want_values = want.values();
    assert_close(&sum, &want_values, 1e-6);
    assert!((sum.aux_total - want_values.aux_total).abs() < 1e-6);
    // The gradient of the whole batch's control points is the shards' side by side.
    let g = want.total.backward();
    let whole_grad = t
        .control
        .grad(&g)
        .expect("control gradient")
        .into_data()
        .try_to_vec::<f32>()
        .expect("f32");
    let shards: Vec<f32> = grads.concat();
    assert_eq!(whole_grad.len(), shards.len());
    for (a, b) in whole_grad.iter().zip(&shards) {
        assert!((a - b).abs() <= 1e-6 * (1.0 + a.abs()), "{a} vs {b}");
    }
}

#[test]
fn gradients_reach_every_output() {
    let device = Device::flex().autodiff();
    let (layer, targets) = case();
    let t = layer.tensors(&device);
    let (terms, _) = criterion(LossWeights::new(), false).forward(&output(&t, &[]), &targets);
    let grads = terms.total.backward();
    let norm = |g: Option<Tensor<1>>| g.map(|g| g.abs().sum().into_scalar::<f32>());
    let flat = |g: Option<Tensor<3>>| g.map(|g| g.flatten::<1>(0, 2));
    let checks = [
        ("lane logits", norm(flat(t.lane_logits.grad(&grads)))),
        (
            "control points",
            norm(t.control.grad(&grads).map(|g| g.flatten::<1>(0, 3))),
        ),
        ("association logits", norm(flat(t.assoc.grad(&grads)))),
        ("object logits", norm(flat(t.object_logits.grad(&grads)))),
        ("boxes", norm(flat(t.boxes.grad(&grads)))),
    ];
    for (name, g) in checks {
        let g = g.unwrap_or_else(|| panic!("no gradient for {name}"));
        assert!(g.is_finite() && g > 0.0, "{name}: |grad| = {g}");
    }
    // Unmatched queries get no control-point gradient: query 1 of sample 0 is unmatched.
    let gc = t.control.grad(&grads).expect("control grad");
    let q1 = gc
        .slice(s![0..1, 1..2, .., ..])
        .abs()
        .sum()
        .into_scalar::<f32>();
    assert_eq!(q1, 0.0);
}

#[test]
fn empty_ground_truth_is_finite() {
    let device = Device::flex().autodiff();
    let (layer, _) = case();
    let t = layer.tensors(&device);
    let empty = vec![SampleTargets::default(); 2];
    let (terms, matches) = criterion(LossWeights::new(), true).forward(&output(&t, &[]), &empty);
    assert!(
        matches
            .iter()
            .all(|m| m.lanes.is_empty() && m.objects.is_empty())
    );
    let v = terms.values();
    assert!(v.is_finite(), "{v:?}");
    for (name, x) in [
        ("lane_control", v.lane_control),
        ("association", v.association),
        ("object_center", v.object_center),
        ("object_size", v.object_size),
        ("object_angle", v.object_angle),
    ] {
        assert_eq!(x, 0.0, "{name}");
    }
    // Every query is "no lane" / "no object": the class terms still train.
    assert!(v.lane_class > 0.0 && v.object_class > 0.0);
    let want = scalar_terms(&layer, &empty, &matches, &LossWeights::new());
    assert_close(&v, &want, 1e-5);
    let grads = terms.total.backward();
    let g = t.lane_logits.grad(&grads).expect("grad");
    assert!(g.abs().sum().into_scalar::<f32>().is_finite());
}

#[test]
fn perfect_prediction_has_no_regression_loss() {
    let device = Device::flex().autodiff();
    let (mut layer, targets) = case();
    // Put each GT exactly on its matched query; the angle differs by pi (the same box).
    for &(q, t) in &[(0usize, 1usize), (2, 0), (3, 2)] {
        layer.control[0][q] = targets[0].lane_control[t].clone();
    }
    layer.control[1][1] = targets[1].lane_control[0].clone();
    layer.boxes[0][0] = targets[0].object_boxes[1];
    layer.boxes[0][2] = targets[0].object_boxes[0];
    layer.boxes[0][2][4] += std::f32::consts::PI;
    let t = layer.tensors(&device);
    let (terms, matches) = criterion(LossWeights::new(), false).forward(&output(&t, &[]), &targets);
    let v = terms.values();
    assert!(v.lane_control < 1e-6, "{v:?}");
    assert!(v.object_center < 1e-6 && v.object_size < 1e-6, "{v:?}");
    assert!(v.object_angle < 1e-5, "{v:?}");
    let err = matched_control_error(&output(&t, &[]).lanes, &targets, &matches);
    assert!(err.expect("matched") < 1e-7);
}

#[test]
fn pos_weight_scales_the_positive_pairs() {
    let device = Device::flex().autodiff();
    let (layer, targets) = case();
    let t = layer.tensors(&device);
    let out = output(&t, &[]);
    let assoc = |pw: f64| {
        let w = LossWeights::new().with_association_pos_weight(pw);
        criterion(w, false)
            .forward(&out, &targets)
            .0
            .values()
            .association
    };
    let (a1, a10, a0) = (assoc(1.0), assoc(10.0), assoc(0.0));
    // The term is linear in pos_weight: a(pw) = a(0) + pw * (positive part).
    let positive = a1 - a0;
    assert!(
        positive > 0.0,
        "sample 0 has two GT edges among its matched pairs"
    );
    assert!(
        (a10 - (a0 + 10.0 * positive)).abs() < 1e-5,
        "{a0} {a1} {a10}"
    );
    // The positive part by hand: edges 0 -> 1 and 1 -> 2 of sample 0 are the matched
    // query pairs (2, 0) and (0, 3); 9 + 1 pairs in the batch.
    let x = [
        f64::from(layer.assoc[0][2][0]),
        f64::from(layer.assoc[0][0][3]),
    ];
    let hand = x.iter().map(|&x| softplus(-x)).sum::<f64>() / 10.0;
    assert!((positive - hand).abs() < 1e-5, "{positive} vs {hand}");
}

/// The tiny model overfits one fixed batch of 2: the total loss falls by more than 5x and
/// the matched control points approach the targets.
#[test]
fn tiny_model_overfits_one_batch() {
    let device = Device::flex().autodiff();
    device.seed(3);
    let mut cfg = StsuConfig::tiny();
    cfg.transformer.dropout = 0.0;
    cfg.head.aspp.dropout = 0.0;
    let mut net = cfg.init(&device);
    let [h, w] = cfg.input_size;
    let images = Tensor::<4>::random([2, 3, h, w], Distribution::Uniform(0.0, 1.0), &device);
    let camera = geom::Pinhole {
        fx: 90.0,
        fy: 90.0,
        cx: 56.0,
        cy: 30.0,
        width: w as u32,
        height: h as u32,
    };
    let cams = [false, true].map(|left_hand_traffic| SampleCamera {
        camera,
        height: 1.5,
        left_hand_traffic,
    });
    let input = StsuInput::new(images, &cams);
    let (_, targets) = case();
    let criterion = criterion(LossWeights::new(), true);
    let mut optim = AdamWConfig::new().with_weight_decay(1e-4).init();
    let (mut first, mut last) = (None, LossValues::default());
    let mut first_err = None;
    let mut last_err = None;
    for _ in 0..60 {
        let out = net.forward(input.clone());
        let (terms, matches) = criterion.forward(&out, &targets);
        let err = matched_control_error(&out.lanes, &targets, &matches);
        first_err = first_err.or(err);
        last_err = err;
        last = terms.values();
        assert!(last.is_finite(), "{last:?}");
        first.get_or_insert(last);
        let grads = GradientsParams::from_grads(terms.total.backward(), &net);
        net = optim.step(3e-3, net, grads);
    }
    let first = first.expect("ran");
    let (e0, e1) = (first_err.expect("matched"), last_err.expect("matched"));
    eprintln!(
        "overfit: total {:.4} -> {:.4}, matched control error {e0:.4} -> {e1:.4}",
        first.total, last.total
    );
    eprintln!("first {first:?}\nlast {last:?}");
    assert!(
        last.total * 5.0 < first.total,
        "total loss {} -> {}",
        first.total,
        last.total
    );
    assert!(
        e1 < 0.5 * e0 && e1 < 0.03,
        "matched control error {e0} -> {e1}"
    );
}
