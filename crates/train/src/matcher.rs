//! [`HungarianMatcher`]: the one-to-one assignment of queries to ground truth (docs/model.md §2,
//! DETR's `HungarianMatcher`).

use burn::prelude::*;
use burn::tensor::activation::softmax;
use serde::Serialize;

use crate::targets::SampleTargets;

/// The weights of the matching cost (docs/model.md §2; the reference code's `set_cost_*` defaults).
///
/// Lanes: `cost_class * (-p_lane) + cost_control * L1`, the L1 distance summed over the
/// `2 R` control-point coordinates. Objects: `cost_object_class * (-p_class)
/// + cost_center * L1(centre) + cost_size * L1(length, width) + cost_angle * angle`, with
/// `angle = |cos 2a - cos 2phi| + |sin 2a - sin 2phi|` (the loss of the criterion).
#[derive(Config, Debug)]
pub struct MatcherConfig {
    /// Weight of the negated lane probability (docs/model.md §2: 2).
    #[config(default = 2.0)]
    pub cost_class: f64,
    /// Weight of the control-point L1 distance (docs/model.md §2: 1).
    #[config(default = 1.0)]
    pub cost_control: f64,
    /// Weight of the negated probability of the target's object class (docs/model.md §2: 3).
    #[config(default = 3.0)]
    pub cost_object_class: f64,
    /// Weight of the box-centre L1 distance (docs/model.md §2: 2).
    #[config(default = 2.0)]
    pub cost_center: f64,
    /// Weight of the box-size L1 distance (docs/model.md §2: 1).
    #[config(default = 1.0)]
    pub cost_size: f64,
    /// Weight of the angle term (docs/model.md §2: 1).
    #[config(default = 1.0)]
    pub cost_angle: f64,
}

/// One sample's assignment: `(query index, target index)` pairs, sorted by query index.
///
/// With `Q` queries and `T` targets there are `min(Q, T)` pairs; every query and every
/// target occurs at most once.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct SampleMatch {
    /// Centerline queries to GT lanes.
    pub lanes: Vec<(usize, usize)>,
    /// Object queries to GT objects.
    pub objects: Vec<(usize, usize)>,
}

/// A host cost matrix: `rows` queries by `cols` targets, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct CostMatrix {
    /// The number of queries.
    pub rows: usize,
    /// The number of targets.
    pub cols: usize,
    /// `rows * cols` costs; `values[q * cols + t]` is query `q` against target `t`.
    pub values: Vec<f64>,
}

/// A cost that stands in for NaN or infinite entries (a diverged network): large enough to
/// lose against every finite cost, small enough that sums of a few stay finite.
const NON_FINITE_COST: f64 = 1e15;

impl CostMatrix {
    /// The cost of query `q` against target `t`.
    pub fn get(&self, q: usize, t: usize) -> f64 {
        self.values[q * self.cols + t]
    }

    /// The minimal-cost assignment (exact, rectangular: `min(rows, cols)` pairs), sorted
    /// by query. NaN and infinite costs count as a very large finite cost.
    pub fn assign(&self) -> Vec<(usize, usize)> {
        if self.rows == 0 || self.cols == 0 {
            return Vec::new();
        }
        let values: Vec<f64> = self
            .values
            .iter()
            .map(|&v| if v.is_finite() { v } else { NON_FINITE_COST })
            .collect();
        let (rows, cols) = lsap::solve(self.rows, self.cols, &values, false)
            .unwrap_or_else(|e| unreachable!("finite rectangular costs always assign: {e:?}"));
        let mut pairs: Vec<(usize, usize)> = rows.into_iter().zip(cols).collect();
        pairs.sort_unstable();
        pairs
    }

    /// The total cost of `pairs`.
    pub fn total(&self, pairs: &[(usize, usize)]) -> f64 {
        pairs.iter().map(|&(q, t)| self.get(q, t)).sum()
    }
}

/// One sample's cost matrices.
#[derive(Clone, Debug, PartialEq)]
pub struct SampleCosts {
    /// Centerline queries by GT lanes.
    pub lanes: CostMatrix,
    /// Object queries by GT objects.
    pub objects: CostMatrix,
}

/// The Hungarian matcher of docs/model.md §2.
#[derive(Clone, Debug)]
pub struct HungarianMatcher {
    /// The cost weights.
    pub config: MatcherConfig,
}

/// Host copy of a float tensor.
fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .unwrap_or_else(|e| unreachable!("converted to f32: {e:?}"))
}

/// Pairwise L1 distance: `a [P, K]`, `b [T, K]` -> `[P, T]` (`torch.cdist(a, b, p=1)`).
fn cdist_l1(a: Tensor<2>, b: Tensor<2>) -> Tensor<2> {
    let [p, _] = a.dims();
    let [t, _] = b.dims();
    (a.unsqueeze_dim::<3>(1) - b.unsqueeze_dim::<3>(0))
        .abs()
        .sum_dim(2)
        .reshape([p, t])
}

/// `|cos 2a - cos 2b| + |sin 2a - sin 2b|` for every pair: `a [P, 1]`, `b [1, T]` -> `[P, T]`.
pub(crate) fn angle_distance(a: Tensor<2>, b: Tensor<2>) -> Tensor<2> {
    let (a2, b2) = (a * 2.0, b * 2.0);
    (a2.clone().cos() - b2.clone().cos()).abs() + (a2.sin() - b2.sin()).abs()
}

/// Cuts a `[B * Q, T_total]` host cost block into per-sample matrices: sample `b` owns rows
/// `b * Q..(b + 1) * Q` and its own targets' columns.
fn split_costs(values: &[f32], queries: usize, counts: &[usize]) -> Vec<CostMatrix> {
    let total: usize = counts.iter().sum();
    let mut offset = 0;
    counts
        .iter()
        .enumerate()
        .map(|(b, &cols)| {
            let mut m = Vec::with_capacity(queries * cols);
            for q in 0..queries {
                let row = (b * queries + q) * total + offset;
                m.extend(values[row..row + cols].iter().map(|&v| f64::from(v)));
            }
            offset += cols;
            CostMatrix {
                rows: queries,
                cols,
                values: m,
            }
        })
        .collect()
}

fn empty_costs(queries: usize, batch: usize) -> Vec<CostMatrix> {
    (0..batch)
        .map(|_| CostMatrix {
            rows: queries,
            cols: 0,
            values: Vec::new(),
        })
        .collect()
}

impl HungarianMatcher {
    /// A matcher with these weights.
    pub fn new(config: MatcherConfig) -> Self {
        HungarianMatcher { config }
    }

    /// The cost matrices of every sample, computed batched on the outputs' device without
    /// gradients (DETR's way: every query of the batch against every target of the batch,
    /// then each sample's block is kept).
    ///
    /// # Shapes
    /// - `lanes.logits [B, N, 2]`, `lanes.control [B, N, R, 2]`
    /// - `objects.logits [B, M, C + 1]`, `objects.boxes [B, M, 5]`
    /// - `targets`: `B` samples
    /// - returns `B` [`SampleCosts`]: lanes `N x T_b`, objects `M x O_b`
    ///
    /// # Panics
    /// If `targets.len()` is not `B`, or the targets do not fit the outputs
    /// ([`SampleTargets::check`] with `R` and `C` catches that beforehand).
    pub fn costs(
        &self,
        lanes: &model::LaneOutput,
        objects: &model::ObjectOutput,
        targets: &[SampleTargets],
    ) -> Vec<SampleCosts> {
        let [b, _, _] = lanes.logits.dims();
        assert_eq!(
            targets.len(),
            b,
            "one SampleTargets per sample of the batch"
        );
        let lane_costs = self.lane_costs(lanes, targets);
        let object_costs = self.object_costs(objects, targets);
        lane_costs
            .into_iter()
            .zip(object_costs)
            .map(|(lanes, objects)| SampleCosts { lanes, objects })
            .collect()
    }

    fn lane_costs(&self, lanes: &model::LaneOutput, targets: &[SampleTargets]) -> Vec<CostMatrix> {
        let [b, n, r, _] = lanes.control.dims();
        let counts: Vec<usize> = targets.iter().map(SampleTargets::num_lanes).collect();
        let total: usize = counts.iter().sum();
        if total == 0 {
            return empty_costs(n, b);
        }
        let device = lanes.control.device().inner();
        let k = 2 * r;
        let prob = softmax(lanes.logits.clone().inner(), 2)
            .narrow(2, 1, 1)
            .reshape([b * n, 1]);
        let control = lanes.control.clone().inner().reshape([b * n, k]);
        let flat: Vec<f32> = targets
            .iter()
            .flat_map(|t| t.lane_control.iter().flatten().flatten().copied())
            .collect();
        assert_eq!(flat.len(), total * k, "GT lanes need {r} control points");
        let target = Tensor::<2>::from_data(TensorData::new(flat, [total, k]), &device);
        let cost =
            cdist_l1(control, target) * self.config.cost_control - prob * self.config.cost_class;
        split_costs(&host(cost), n, &counts)
    }

    fn object_costs(
        &self,
        objects: &model::ObjectOutput,
        targets: &[SampleTargets],
    ) -> Vec<CostMatrix> {
        let [b, m, c1] = objects.logits.dims();
        let counts: Vec<usize> = targets.iter().map(SampleTargets::num_objects).collect();
        let total: usize = counts.iter().sum();
        if total == 0 {
            return empty_costs(m, b);
        }
        let device = objects.boxes.device().inner();
        let classes: Vec<i64> = targets
            .iter()
            .flat_map(|t| t.object_classes.iter().map(|&c| c as i64))
            .collect();
        assert!(
            classes.iter().all(|&c| (c as usize) < c1 - 1),
            "object class index beyond the model's {} classes",
            c1 - 1
        );
        let boxes: Vec<f32> = targets
            .iter()
            .flat_map(|t| t.object_boxes.iter().flatten().copied())
            .collect();
        assert_eq!(boxes.len(), total * 5, "one box per object class");
        let classes = Tensor::<1, Int>::from_data(TensorData::new(classes, [total]), &device);
        let target = Tensor::<2>::from_data(TensorData::new(boxes, [total, 5]), &device);
        let prob = softmax(objects.logits.clone().inner(), 2)
            .reshape([b * m, c1])
            .select(1, classes);
        let pred = objects.boxes.clone().inner().reshape([b * m, 5]);
        let part = |t: &Tensor<2>, start: usize, len: usize| t.clone().narrow(1, start, len);
        let cfg = &self.config;
        let cost = cdist_l1(part(&pred, 0, 2), part(&target, 0, 2)) * cfg.cost_center
            + cdist_l1(part(&pred, 2, 2), part(&target, 2, 2)) * cfg.cost_size
            + angle_distance(part(&pred, 4, 1), part(&target, 4, 1).transpose()) * cfg.cost_angle
            - prob * cfg.cost_object_class;
        split_costs(&host(cost), m, &counts)
    }

    /// The assignment of every sample: cost matrices on the device ([`Self::costs`]),
    /// exact rectangular assignment on the CPU with `lsap`. A sample without GT lanes
    /// (objects) gets no lane (object) pairs.
    ///
    /// # Panics
    /// As [`Self::costs`].
    pub fn forward(
        &self,
        lanes: &model::LaneOutput,
        objects: &model::ObjectOutput,
        targets: &[SampleTargets],
    ) -> Vec<SampleMatch> {
        self.costs(lanes, objects, targets)
            .iter()
            .map(|c| SampleMatch {
                lanes: c.lanes.assign(),
                objects: c.objects.assign(),
            })
            .collect()
    }
}

impl Default for HungarianMatcher {
    /// The matcher with docs/model.md §2's weights.
    fn default() -> Self {
        Self::new(MatcherConfig::new())
    }
}
