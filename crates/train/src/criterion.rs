//! [`SetCriterion`]: the losses of docs/model.md §2 on the matched queries (DETR's `SetCriterion`),
//! with typed [`LossWeights`] and [`LossTerms`].

use burn::prelude::*;
use burn::tensor::activation::{log_softmax, softplus};
use serde::{Deserialize, Serialize};

use crate::matcher::{HungarianMatcher, SampleMatch, angle_distance};
use crate::targets::SampleTargets;

/// The weights of the loss terms and the class balancing inside them.
///
/// Defaults are this project's recipe (docs/model.md §2.5), which follows docs/model.md §2
/// (`L_CE + lambda L1`, no-object weight 0.3 for lanes) and DETR. For comparison, the
/// reference code's training script uses detection 3, control points 3 (an L1 *mean* over
/// the coordinates, i.e. `1 / 2R` of our sum), association 2 (positives weighted 3), object
/// class 3 (with per-class weights and no-object weight 1), centre 3, size 1, angle 2,
/// every box term a mean over coordinates and boxes.
#[derive(Config, Debug)]
pub struct LossWeights {
    /// Lane existence cross-entropy.
    #[config(default = 1.0)]
    pub lane_class: f64,
    /// Control-point L1 (summed over the `2 R` coordinates, divided by the batch's GT
    /// lanes). 3 as the recipe; docs/model.md §2's matching uses 1, the reference code 3 on a mean.
    #[config(default = 3.0)]
    pub lane_control: f64,
    /// Association binary cross-entropy.
    #[config(default = 1.0)]
    pub association: f64,
    /// Object class cross-entropy.
    #[config(default = 1.0)]
    pub object_class: f64,
    /// End-point L1 of the reference code's endpoint head (`endpoints_loss_coef`, 1 there):
    /// only a network with that head (`lane_head.endpoints`, the imported `stsu-reference`
    /// models) has the term; for the others it is 0.
    #[config(default = 1.0)]
    pub lane_endpoints: f64,
    /// Box-centre L1 (docs/model.md §2's matching weight).
    #[config(default = 2.0)]
    pub object_center: f64,
    /// Box-size L1 (long and short side).
    #[config(default = 1.0)]
    pub object_size: f64,
    /// Box angle `|cos 2a - cos 2phi| + |sin 2a - sin 2phi|`.
    #[config(default = 1.0)]
    pub object_angle: f64,
    /// Class weight of "no lane" (class 0) in the lane cross-entropy (docs/model.md §2: 0.3).
    #[config(default = 0.3)]
    pub lane_no_object: f64,
    /// Class weight of "no object" (the last class) in the object cross-entropy: 0.1 as
    /// DETR's `eos_coef` (most object queries are unmatched).
    #[config(default = 0.1)]
    pub object_no_object: f64,
    /// Class weights of the object classes in the object cross-entropy, one per class in the
    /// model's class order; empty: 1 for every class. The reference code weights its eight
    /// nuScenes classes 3, 5, 5, 5, 10, 12, 12, 12 (car .. bicycle) against "no object" 1.
    /// On our synthetic data that scheme flooded the scenes with pedestrians
    /// (docs/model.md §2.7).
    #[config(default = "Vec::new()")]
    pub object_class_weights: Vec<f64>,
    /// Focusing parameter `gamma` of a focal loss on the object classes (Lin et al. 2017):
    /// each query's weighted cross-entropy times `(1 - p_t)^gamma`, `p_t` the probability of
    /// its target class, over the same denominator. 0 (the default): the plain
    /// cross-entropy. Easy queries (most are unmatched, and most objects cars) then count
    /// less than the rare classes the network gets wrong.
    #[config(default = 0.0)]
    pub object_focal_gamma: f64,
    /// Weight of the positive pairs in the association BCE (PyTorch's `pos_weight`). About
    /// 5% of the matched pairs are edges; unbalanced, the BCE settles on the base rate and
    /// no pair passes the 0.4 threshold (recipe: 10).
    #[config(default = 10.0)]
    pub association_pos_weight: f64,
}

/// The set criterion: Hungarian matching, then the loss terms of the matched queries.
#[derive(Clone, Debug)]
pub struct SetCriterion {
    /// Matches queries to ground truth, per decoder layer.
    pub matcher: HungarianMatcher,
    /// The loss weights.
    pub weights: LossWeights,
    /// Whether the earlier decoder layers ([`model::StsuOutput::aux`]) add their losses.
    pub aux: bool,
}

/// The loss terms of one forward, each a scalar tensor `[1]` on the outputs' (autodiff)
/// device.
///
/// The eight named terms are the LAST decoder layer's, unweighted (what to plot);
/// `aux_total` is the weighted sum of every auxiliary layer's terms (0 without aux), and
/// `total = sum_k weight_k * term_k + aux_total` is what to call `backward` on.
#[derive(Clone, Debug)]
pub struct LossTerms {
    /// Lane existence cross-entropy, the weighted mean over all queries of the batch.
    pub lane_class: Tensor<1>,
    /// Control-point L1 of the matched lanes, over the batch's GT lanes.
    pub lane_control: Tensor<1>,
    /// Association BCE (with `pos_weight`), the mean over the matched pairs.
    pub association: Tensor<1>,
    /// End-point L1 of the matched lanes: `sum |E - E_gt|` over their 4 coordinates (the
    /// GT's first and last control points), over 4 times the batch's GT lanes (the
    /// reference code's mean); 0 without an endpoint head.
    pub lane_endpoints: Tensor<1>,
    /// Object class cross-entropy, the weighted mean over all queries of the batch.
    pub object_class: Tensor<1>,
    /// Box-centre L1 of the matched objects, over the batch's GT objects.
    pub object_center: Tensor<1>,
    /// Box-size L1 of the matched objects, over the batch's GT objects.
    pub object_size: Tensor<1>,
    /// Angle loss of the matched objects, over the batch's GT objects.
    pub object_angle: Tensor<1>,
    /// The weighted sum of the auxiliary decoder layers' terms.
    pub aux_total: Tensor<1>,
    /// The loss to minimise.
    pub total: Tensor<1>,
}

/// Host copies of [`LossTerms`] for logging.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LossValues {
    /// See [`LossTerms::lane_class`].
    pub lane_class: f64,
    /// See [`LossTerms::lane_control`].
    pub lane_control: f64,
    /// See [`LossTerms::association`].
    pub association: f64,
    /// See [`LossTerms::lane_endpoints`] (absent in logs written before it: 0).
    #[serde(default)]
    pub lane_endpoints: f64,
    /// See [`LossTerms::object_class`].
    pub object_class: f64,
    /// See [`LossTerms::object_center`].
    pub object_center: f64,
    /// See [`LossTerms::object_size`].
    pub object_size: f64,
    /// See [`LossTerms::object_angle`].
    pub object_angle: f64,
    /// See [`LossTerms::aux_total`].
    #[serde(default)]
    pub aux_total: f64,
    /// See [`LossTerms::total`].
    pub total: f64,
}

impl LossValues {
    /// Whether every value is finite (the trainer's NaN guard).
    pub fn is_finite(&self) -> bool {
        [
            self.lane_class,
            self.lane_control,
            self.association,
            self.lane_endpoints,
            self.object_class,
            self.object_center,
            self.object_size,
            self.object_angle,
            self.aux_total,
            self.total,
        ]
        .iter()
        .all(|v| v.is_finite())
    }
}

impl std::ops::Add for LossValues {
    type Output = LossValues;

    /// Term by term: the loss of a batch from its shards' (see [`Normalizers`]).
    fn add(self, o: LossValues) -> LossValues {
        LossValues {
            lane_class: self.lane_class + o.lane_class,
            lane_control: self.lane_control + o.lane_control,
            association: self.association + o.association,
            lane_endpoints: self.lane_endpoints + o.lane_endpoints,
            object_class: self.object_class + o.object_class,
            object_center: self.object_center + o.object_center,
            object_size: self.object_size + o.object_size,
            object_angle: self.object_angle + o.object_angle,
            aux_total: self.aux_total + o.aux_total,
            total: self.total + o.total,
        }
    }
}

impl LossTerms {
    /// The values on the host (one device read).
    pub fn values(&self) -> LossValues {
        let all = Tensor::cat(
            vec![
                self.lane_class.clone(),
                self.lane_control.clone(),
                self.association.clone(),
                self.lane_endpoints.clone(),
                self.object_class.clone(),
                self.object_center.clone(),
                self.object_size.clone(),
                self.object_angle.clone(),
                self.aux_total.clone(),
                self.total.clone(),
            ],
            0,
        );
        let v: Vec<f64> = all
            .inner()
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .unwrap_or_else(|e| unreachable!("converted to f32: {e:?}"))
            .into_iter()
            .map(f64::from)
            .collect();
        LossValues {
            lane_class: v[0],
            lane_control: v[1],
            association: v[2],
            lane_endpoints: v[3],
            object_class: v[4],
            object_center: v[5],
            object_size: v[6],
            object_angle: v[7],
            aux_total: v[8],
            total: v[9],
        }
    }
}

/// One decoder layer's unweighted terms.
struct LayerTerms {
    lane_class: Tensor<1>,
    lane_control: Tensor<1>,
    association: Tensor<1>,
    lane_endpoints: Tensor<1>,
    object_class: Tensor<1>,
    object_center: Tensor<1>,
    object_size: Tensor<1>,
    object_angle: Tensor<1>,
}

/// The denominators of the loss terms, from a batch's targets: every term is a sum over
/// the batch divided by one of these, so a batch split into shards (the trainer's
/// data-parallel workers) gives each shard the whole batch's and the shards' losses, and
/// their gradients, add up to the batch's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Normalizers {
    /// `sum w[y]` of the lane cross-entropy over all `B x N` queries: 1 per matched query,
    /// `lane_no_object` per other.
    pub lane_class: f64,
    /// GT lanes (at least 1): the control-point L1's.
    pub lanes: f64,
    /// Ordered pairs of matched lanes, `sum_b min(G_b, N)^2`: the association BCE's.
    pub pairs: f64,
    /// `sum w[y]` of the object cross-entropy over all `B x M` queries.
    pub object_class: f64,
    /// GT objects (at least 1): the box terms'.
    pub objects: f64,
}

/// The matched `(query, target)` pairs of a batch, flattened: `rows[k] = b * Q + query`
/// and `(b, target)` per pair.
struct Matched {
    rows: Vec<i64>,
    pairs: Vec<(usize, usize)>,
}

impl Matched {
    fn new(
        matches: &[SampleMatch],
        queries: usize,
        of: impl Fn(&SampleMatch) -> &[(usize, usize)],
    ) -> Self {
        let mut rows = Vec::new();
        let mut pairs = Vec::new();
        for (b, m) in matches.iter().enumerate() {
            for &(q, t) in of(m) {
                rows.push((b * queries + q) as i64);
                pairs.push((b, t));
            }
        }
        Matched { rows, pairs }
    }

    fn len(&self) -> usize {
        self.rows.len()
    }

    /// The matched rows of `t [B * Q, K]`: one `select` for the whole batch.
    fn gather(&self, t: Tensor<2>) -> Tensor<2> {
        let device = t.device();
        let idx = Tensor::<1, Int>::from_data(
            TensorData::new(self.rows.clone(), [self.rows.len()]),
            &device,
        );
        t.select(0, idx)
    }

    /// Class targets for all `B * Q` queries: `unmatched` everywhere, the matched target's
    /// class at the matched queries.
    fn class_targets(
        &self,
        total_queries: usize,
        unmatched: usize,
        class_of: impl Fn(usize, usize) -> usize,
    ) -> Vec<usize> {
        let mut y = vec![unmatched; total_queries];
        for (&row, &(b, t)) in self.rows.iter().zip(&self.pairs) {
            y[row as usize] = class_of(b, t);
        }
        y
    }
}

/// A host matrix `[rows, cols]` as a tensor.
fn matrix(values: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(values, [rows, cols]), device)
}

/// Weighted cross-entropy as PyTorch's `F.cross_entropy(weight=w)`:
/// `sum_p w[y_p] * -log softmax(x_p)[y_p] / norm`, where `norm` is `sum_p w[y_p]` over the
/// whole batch ([`Normalizers`]: a shard of it divides by the batch's sum).
///
/// # Shapes
/// - `logits [P, K]`, `y`: `P` class indices, `class_weights`: `K`; returns `[1]`
fn weighted_cross_entropy(
    logits: Tensor<2>,
    y: &[usize],
    class_weights: &[f64],
    norm: f64,
) -> Tensor<1> {
    weighted_focal_loss(logits, y, class_weights, 0.0, norm)
}

/// [`weighted_cross_entropy`] with each query's term times `(1 - p_t)^gamma` (`p_t =
/// softmax(x_p)[y_p]`; the gradient flows through the factor too, as in the focal loss'
/// definition); `gamma = 0` is the cross-entropy itself, computed as before.
///
/// # Shapes
/// - as [`weighted_cross_entropy`]
fn weighted_focal_loss(
    logits: Tensor<2>,
    y: &[usize],
    class_weights: &[f64],
    gamma: f64,
    norm: f64,
) -> Tensor<1> {
    let [p, k] = logits.dims();
    let device = logits.device();
    let mut w = vec![0f32; p * k];
    for (i, &c) in y.iter().enumerate() {
        w[i * k + c] = class_weights[c] as f32;
    }
    let w = matrix(w, p, k, &device);
    let log_probs = log_softmax(logits, 1);
    let nll = if gamma == 0.0 {
        (log_probs * w).sum().neg()
    } else {
        // The weighted log-probability of each query's target `[P, 1]`, and `p_t` from the
        // unweighted one.
        let mut one_hot = vec![0f32; p * k];
        for (i, &c) in y.iter().enumerate() {
            one_hot[i * k + c] = 1.0;
        }
        let log_pt = (log_probs.clone() * matrix(one_hot, p, k, &device)).sum_dim(1);
        let factor = (log_pt.exp().neg() + 1.0).powf_scalar(gamma as f32);
        ((log_probs * w).sum_dim(1) * factor).sum().neg()
    };
    if norm > 0.0 { nll / norm } else { nll * 0.0 }
}

/// `0` as a `[1]` tensor on `device`.
fn zero(device: &Device) -> Tensor<1> {
    Tensor::zeros([1], device)
}

impl SetCriterion {
    /// A criterion with this matcher and these weights; `aux` adds the auxiliary decoder
    /// layers' losses.
    pub fn new(matcher: HungarianMatcher, weights: LossWeights, aux: bool) -> Self {
        SetCriterion {
            matcher,
            weights,
            aux,
        }
    }

    /// The loss of one forward, and the last layer's matches.
    ///
    /// Every decoder layer that is present (the last, and with `aux` every entry of
    /// `output.aux`) is matched on its own and adds its terms with the same weights (as
    /// DETR). Per layer:
    /// - `lane_class`: cross-entropy over all `B x N` queries, target 1 for matched queries
    ///   and 0 ("no lane") otherwise, class weights `[lane_no_object, 1]`, weighted mean;
    ///   with three lane logits (the reference code's layout) the unmatched target is 2,
    ///   class weights `[1, 1, lane_no_object]` (class 0 is never a target, as there);
    /// - `lane_control`: `sum |P - P_gt|` over the matched lanes' `2 R` coordinates, divided
    ///   by the batch's GT lane count (at least 1);
    /// - `lane_endpoints` (a network with the endpoint head only): `sum |E - E_gt|` over the
    ///   matched lanes' start and end points, the GT's being its first and last control
    ///   points, divided by 4 times the batch's GT lane count;
    /// - `association`: BCE with logits and `pos_weight` over every ordered pair `(i, j)` of
    ///   each sample's matched queries (the diagonal included, target 0) against the
    ///   incidence of their targets; the mean over all pairs of the batch (0 when none);
    /// - `object_class`: cross-entropy over all `B x M` queries, target the matched class or
    ///   "no object" (the last), class weights `[object_class_weights.., object_no_object]`
    ///   (1 per class when `object_class_weights` is empty);
    /// - `object_center`, `object_size`: L1 over the matched boxes' 2 coordinates each,
    ///   divided by the batch's GT object count (at least 1);
    /// - `object_angle`: `|cos 2a - cos 2phi| + |sin 2a - sin 2phi|` summed over the
    ///   matched boxes, divided likewise.
    ///
    /// A batch without GT lanes (objects) gives 0 for the lane L1 and association (box)
    /// terms, never NaN. Matched rows are gathered with one index `select` per batch.
    ///
    /// # Panics
    /// As [`HungarianMatcher::forward`].
    pub fn forward(
        &self,
        output: &model::StsuOutput,
        targets: &[SampleTargets],
    ) -> (LossTerms, Vec<SampleMatch>) {
        let norms = self.normalizers(output, targets);
        self.forward_normalized(output, targets, &norms)
    }

    /// The denominators of [`Self::forward`]'s terms for the batch `targets` and the
    /// query counts of `output` (of the batch or of a shard of it; a sample's GT beyond
    /// its queries is not matched).
    pub fn normalizers(
        &self,
        output: &model::StsuOutput,
        targets: &[SampleTargets],
    ) -> Normalizers {
        let [_, lane_queries, _] = output.lanes.logits.dims();
        let [_, object_queries, _] = output.objects.logits.dims();
        let w = &self.weights;
        let mut n = Normalizers {
            lane_class: 0.0,
            lanes: 0.0,
            pairs: 0.0,
            object_class: 0.0,
            objects: 0.0,
        };
        for t in targets {
            let lanes = t.num_lanes().min(lane_queries);
            let objects = t.num_objects().min(object_queries);
            n.lane_class += lanes as f64 + (lane_queries - lanes) as f64 * w.lane_no_object;
            n.pairs += (lanes * lanes) as f64;
            n.object_class += self.matched_class_weight(t, object_queries)
                + (object_queries - objects) as f64 * w.object_no_object;
            n.lanes += t.num_lanes() as f64;
            n.objects += t.num_objects() as f64;
        }
        n.lanes = n.lanes.max(1.0);
        n.objects = n.objects.max(1.0);
        n
    }

    /// The weight of one object class in the cross-entropy ([`LossWeights::object_class_weights`]).
    fn object_class_weight(&self, class: usize) -> f64 {
        self.weights
            .object_class_weights
            .get(class)
            .copied()
            .unwrap_or(1.0)
    }

    /// `sum w[class]` over the GT objects of `t` that `queries` object queries match: all of
    /// them when there are at most `queries`, else their mean weight `queries` times (which
    /// ones stay unmatched is known only after matching).
    fn matched_class_weight(&self, t: &SampleTargets, queries: usize) -> f64 {
        let all: f64 = t
            .object_classes
            .iter()
            .map(|&c| self.object_class_weight(c))
            .sum();
        let n = t.num_objects();
        if n <= queries {
            all
        } else {
            all * queries as f64 / n as f64
        }
    }

    /// [`Self::forward`] with the denominators given: those of a whole batch when `output`
    /// and `targets` are one shard of it.
    pub fn forward_normalized(
        &self,
        output: &model::StsuOutput,
        targets: &[SampleTargets],
        norms: &Normalizers,
    ) -> (LossTerms, Vec<SampleMatch>) {
        let (last, matches) = self.layer(&output.lanes, &output.objects, targets, norms);
        let device = output.lanes.logits.device();
        let mut aux_total = zero(&device);
        if self.aux {
            for (lanes, objects) in &output.aux {
                let (terms, _) = self.layer(lanes, objects, targets, norms);
                aux_total = aux_total + self.weighted(&terms);
            }
        }
        let total = self.weighted(&last) + aux_total.clone();
        let terms = LossTerms {
            lane_class: last.lane_class,
            lane_control: last.lane_control,
            association: last.association,
            lane_endpoints: last.lane_endpoints,
            object_class: last.object_class,
            object_center: last.object_center,
            object_size: last.object_size,
            object_angle: last.object_angle,
            aux_total,
            total,
        };
        (terms, matches)
    }

    fn weighted(&self, t: &LayerTerms) -> Tensor<1> {
        let w = &self.weights;
        t.lane_class.clone() * w.lane_class
            + t.lane_control.clone() * w.lane_control
            + t.association.clone() * w.association
            + t.lane_endpoints.clone() * w.lane_endpoints
            + t.object_class.clone() * w.object_class
            + t.object_center.clone() * w.object_center
            + t.object_size.clone() * w.object_size
            + t.object_angle.clone() * w.object_angle
    }

    fn layer(
        &self,
        lanes: &model::LaneOutput,
        objects: &model::ObjectOutput,
        targets: &[SampleTargets],
        norms: &Normalizers,
    ) -> (LayerTerms, Vec<SampleMatch>) {
        let matches = self.matcher.forward(lanes, objects, targets);
        let (lane_class, lane_control, association, lane_endpoints) =
            self.lane_terms(lanes, targets, &matches, norms);
        let (object_class, object_center, object_size, object_angle) =
            self.object_terms(objects, targets, &matches, norms);
        let terms = LayerTerms {
            lane_class,
            lane_control,
            association,
            lane_endpoints,
            object_class,
            object_center,
            object_size,
            object_angle,
        };
        (terms, matches)
    }

    fn lane_terms(
        &self,
        lanes: &model::LaneOutput,
        targets: &[SampleTargets],
        matches: &[SampleMatch],
        norms: &Normalizers,
    ) -> (Tensor<1>, Tensor<1>, Tensor<1>, Tensor<1>) {
        let [b, n, r, _] = lanes.control.dims();
        let device = lanes.control.device();
        let matched = Matched::new(matches, n, |m| &m.lanes);
        // Two logits: "no lane" 0, "lane" 1; three (the reference code's DETR layout for one
        // class): an unused class 0, "lane" 1, "no object" 2.
        let k = lanes.logits.dims()[2];
        let (no_lane, class_weights) = if k == 3 {
            (2, vec![1.0, 1.0, self.weights.lane_no_object])
        } else {
            (0, vec![self.weights.lane_no_object, 1.0])
        };
        let y = matched.class_targets(b * n, no_lane, |_, _| 1);
        let class = weighted_cross_entropy(
            lanes.logits.clone().reshape([b * n, k]),
            &y,
            &class_weights,
            norms.lane_class,
        );
        if matched.len() == 0 {
            return (class, zero(&device), zero(&device), zero(&device));
        }
        let pred = matched.gather(lanes.control.clone().reshape([b * n, 2 * r]));
        let gt: Vec<f32> = matched
            .pairs
            .iter()
            .flat_map(|&(s, t)| targets[s].lane_control[t].iter().flatten().copied())
            .collect();
        let gt = matrix(gt, matched.len(), 2 * r, &device);
        let control = (pred - gt).abs().sum() / norms.lanes;
        let association = self.association(lanes, targets, matches, norms.pairs);
        let endpoints = match &lanes.endpoints {
            Some(e) => {
                let pred = matched.gather(e.clone().reshape([b * n, 4]));
                let gt: Vec<f32> = matched
                    .pairs
                    .iter()
                    .flat_map(|&(s, t)| {
                        let c = &targets[s].lane_control[t];
                        [c[0], c[c.len() - 1]].into_iter().flatten()
                    })
                    .collect();
                let gt = matrix(gt, matched.len(), 4, &device);
                (pred - gt).abs().sum() / (4.0 * norms.lanes)
            }
            None => zero(&device),
        };
        (class, control, association, endpoints)
    }

    /// The association BCE of the matched pairs (see [`Self::forward`]).
    fn association(
        &self,
        lanes: &model::LaneOutput,
        targets: &[SampleTargets],
        matches: &[SampleMatch],
        norm: f64,
    ) -> Tensor<1> {
        let [b, n, _] = lanes.assoc_logits.dims();
        let device = lanes.assoc_logits.device();
        let mut rows = Vec::new();
        // Per pair: the coefficient of softplus(-x) (pos_weight * y) and of softplus(x)
        // (1 - y), so that BCE = pw * y * -log(sigmoid x) + (1 - y) * -log(1 - sigmoid x).
        let (mut pos, mut neg) = (Vec::new(), Vec::new());
        let pw = self.weights.association_pos_weight as f32;
        for (s, m) in matches.iter().enumerate() {
            for &(qi, ti) in &m.lanes {
                for &(qj, tj) in &m.lanes {
                    rows.push(((s * n + qi) * n + qj) as i64);
                    let edge = targets[s].incidence[ti][tj];
                    pos.push(if edge { pw } else { 0.0 });
                    neg.push(if edge { 0.0 } else { 1.0 });
                }
            }
        }
        if rows.is_empty() {
            return zero(&device);
        }
        let pairs = rows.len();
        let matched = Matched {
            rows,
            pairs: Vec::new(),
        };
        let x = matched.gather(lanes.assoc_logits.clone().reshape([b * n * n, 1]));
        let pos = matrix(pos, pairs, 1, &device);
        let neg = matrix(neg, pairs, 1, &device);
        let loss = softplus(x.clone().neg(), 1.0) * pos + softplus(x, 1.0) * neg;
        loss.sum() / norm
    }

    fn object_terms(
        &self,
        objects: &model::ObjectOutput,
        targets: &[SampleTargets],
        matches: &[SampleMatch],
        norms: &Normalizers,
    ) -> (Tensor<1>, Tensor<1>, Tensor<1>, Tensor<1>) {
        let [b, m, c1] = objects.logits.dims();
        let device = objects.boxes.device();
        let matched = Matched::new(matches, m, |s| &s.objects);
        let y = matched.class_targets(b * m, c1 - 1, |s, t| targets[s].object_classes[t]);
        let mut class_weights: Vec<f64> = (0..c1).map(|c| self.object_class_weight(c)).collect();
        class_weights[c1 - 1] = self.weights.object_no_object;
        let class = weighted_focal_loss(
            objects.logits.clone().reshape([b * m, c1]),
            &y,
            &class_weights,
            self.weights.object_focal_gamma,
            norms.object_class,
        );
        if matched.len() == 0 {
            return (class, zero(&device), zero(&device), zero(&device));
        }
        let num_objects = norms.objects;
        let pred = matched.gather(objects.boxes.clone().reshape([b * m, 5]));
        let gt: Vec<f32> = matched
            .pairs
            .iter()
            .flat_map(|&(s, t)| targets[s].object_boxes[t])
            .collect();
        let gt = matrix(gt, matched.len(), 5, &device);
        let part = |t: &Tensor<2>, start: usize, len: usize| t.clone().narrow(1, start, len);
        let l1 = |start: usize, len: usize| {
            (part(&pred, start, len) - part(&gt, start, len))
                .abs()
                .sum()
                / num_objects
        };
        let (center, size) = (l1(0, 2), l1(2, 2));
        let angle = angle_distance(part(&pred, 4, 1), part(&gt, 4, 1)).sum() / num_objects;
        (class, center, size, angle)
    }
}

/// The mean absolute error per coordinate (normalised units) between the matched queries'
/// control points and their GT lanes; `None` when nothing is matched. What the trainer logs
/// next to the losses, from [`SetCriterion::forward`]'s matches.
pub fn matched_control_error(
    lanes: &model::LaneOutput,
    targets: &[SampleTargets],
    matches: &[SampleMatch],
) -> Option<f64> {
    let [b, n, r, _] = lanes.control.dims();
    let matched = Matched::new(matches, n, |m| &m.lanes);
    if matched.len() == 0 {
        return None;
    }
    let control = lanes.control.clone().inner();
    let device = control.device();
    let pred = matched.gather(control.reshape([b * n, 2 * r]));
    let gt: Vec<f32> = matched
        .pairs
        .iter()
        .flat_map(|&(s, t)| targets[s].lane_control[t].iter().flatten().copied())
        .collect();
    let gt = matrix(gt, matched.len(), 2 * r, &device);
    let mean = (pred - gt).abs().mean().into_scalar::<f32>();
    Some(f64::from(mean))
}
