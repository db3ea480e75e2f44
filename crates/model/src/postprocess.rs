//! [`PostProcess`]: network outputs to [`scene::Scene`]s (DETR's `PostProcess`).

use burn::prelude::*;
use burn::tensor::activation::{sigmoid, softmax};
use geom::Roi;
use scene::{Centerline, ClassList, LaneGraph, Object, Scene};

use crate::boxes::BoxParams;
use crate::config::{ConfigError, StsuConfig};
use crate::output::StsuOutput;

/// The smallest box side post-processing emits (metres): a sigmoid that underflowed to 0
/// would otherwise give an invalid zero-size object.
pub const MIN_BOX_SIDE: f64 = 1e-3;

/// Thresholds and the BEV region of [`PostProcess`].
///
/// The scenes keep every lane above a LOW emit threshold, with its score, rather than only
/// those above the docs/protocol.md §5 score threshold: the evaluation applies its own
/// (versioned) thresholds to the scores and the association matrix, and a PR curve needs the
/// low scores too. `lane_score_threshold` and `association_threshold` decide only the `edges`
/// list (for pictures).
#[derive(Config, Debug)]
pub struct PostProcessConfig {
    /// A lane is emitted when its existence probability is `>` this.
    #[config(default = 0.05)]
    pub lane_emit_threshold: f64,
    /// Lanes scoring `>` this take part in `edges` (docs/protocol.md §5: 0.3).
    #[config(default = 0.3)]
    pub lane_score_threshold: f64,
    /// An edge `[i, j]` is listed when the association probability is `>` this (docs/protocol.md
    /// §5: 0.4) and both lanes pass `lane_score_threshold`.
    #[config(default = 0.4)]
    pub association_threshold: f64,
    /// An object is emitted when its class score is `>=` this (the evaluation then applies
    /// docs/protocol.md §5's 0.3).
    #[config(default = 0.05)]
    pub object_emit_threshold: f64,
    /// The BEV region `[x_min, x_max, z_min, z_max]` in metres that normalised coordinates
    /// refer to (docs/protocol.md §1: `[-25, 25, 1, 50]`).
    #[config(default = "[-25.0, 25.0, 1.0, 50.0]")]
    pub roi: [f64; 4],
    /// The grid resolution of the region (metres per cell; only checked, not used).
    #[config(default = 0.25)]
    pub resolution: f64,
    /// The box outputs follow the STSU reference code's convention instead of ours
    /// ([`BoxParams`]): see [`reference_box`].
    #[config(default = false)]
    pub reference_boxes: bool,
}

impl PostProcessConfig {
    /// The region as a [`Roi`].
    pub fn roi(&self) -> Roi {
        let [x_min, x_max, z_min, z_max] = self.roi;
        Roi {
            x_min,
            x_max,
            z_min,
            z_max,
            resolution: self.resolution,
        }
    }

    /// Checks thresholds (in `[0, 1]`) and the region.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the bad setting.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (name, v) in [
            ("lane_emit_threshold", self.lane_emit_threshold),
            ("lane_score_threshold", self.lane_score_threshold),
            ("association_threshold", self.association_threshold),
            ("object_emit_threshold", self.object_emit_threshold),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(ConfigError::Invalid(format!(
                    "postprocess.{name} must be in [0, 1], got {v}"
                )));
            }
        }
        self.roi()
            .validate()
            .map_err(|e| ConfigError::Invalid(format!("postprocess.roi: {e}")))
    }
}

/// Turns [`StsuOutput`] into one [`Scene`] per sample.
///
/// - Lanes: existence probability `p = softmax(logits)[1]`; every query with
///   `p > lane_emit_threshold` becomes a lane (in query order) with score `p` and its
///   control points converted from `(u, v)` to metres ([`Roi::to_metres`]).
/// - `association`: `sigmoid(assoc_logits)` restricted to the emitted lanes, row-major
///   `K x K` (row `i` = from lane `i`), the diagonal included.
/// - `edges`: `[i, j]`, `i != j`, for emitted lanes both scoring
///   `> lane_score_threshold` with association `> association_threshold`.
/// - Objects: `probs = softmax(logits)`; class = argmax over the real classes (the
///   no-object class excluded), score = its probability; emitted when
///   `score >= object_emit_threshold`; the box from [`BoxParams::to_metres`] with sides
///   at least [`MIN_BOX_SIDE`].
#[derive(Clone, Debug)]
pub struct PostProcess {
    config: PostProcessConfig,
    classes: ClassList,
    roi: Roi,
}

impl StsuConfig {
    /// The post-processing of this model (its thresholds and class list).
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] for a bad class list or post-processing setting.
    pub fn postprocess(&self) -> Result<PostProcess, ConfigError> {
        PostProcess::new(self.postprocess.clone(), self.class_list()?)
    }
}

/// Host copies of the batch's outputs.
struct HostOutput {
    lane_prob: Vec<f32>,
    control: Vec<f32>,
    assoc: Vec<f32>,
    object_prob: Vec<f32>,
    boxes: Vec<f32>,
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .unwrap_or_else(|e| unreachable!("converted to f32: {e:?}"))
}

impl PostProcess {
    /// Post-processing with `config` for a model predicting `classes`.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] for a bad setting.
    pub fn new(config: PostProcessConfig, classes: ClassList) -> Result<Self, ConfigError> {
        config.validate()?;
        let roi = config.roi();
        Ok(PostProcess {
            config,
            classes,
            roi,
        })
    }

    /// The settings.
    pub fn config(&self) -> &PostProcessConfig {
        &self.config
    }

    /// One scene per sample of `output`, with the given tokens.
    ///
    /// # Panics
    /// If `tokens.len()` is not the batch size, or the output has a different number of
    /// object classes than this post-processing's class list.
    pub fn forward(&self, output: &StsuOutput, tokens: &[&str]) -> Vec<Scene> {
        let lanes = &output.lanes;
        let [b, n, r, _] = lanes.control.dims();
        let [_, m, c1] = output.objects.logits.dims();
        assert_eq!(tokens.len(), b, "one token per sample");
        assert_eq!(
            c1,
            self.classes.len() + 1,
            "class count of the model and the class list"
        );
        let h = HostOutput {
            lane_prob: host(softmax(lanes.logits.clone(), 2).narrow(2, 1, 1)),
            control: host(lanes.control.clone()),
            assoc: host(sigmoid(lanes.assoc_logits.clone())),
            object_prob: host(softmax(output.objects.logits.clone(), 2)),
            boxes: host(output.objects.boxes.clone()),
        };
        (0..b)
            .map(|s| {
                let mut scene = Scene::new(tokens[s]);
                scene.lanes = self.lane_graph(&h, s, n, r);
                scene.objects = self.objects(&h, s, m, c1);
                scene
            })
            .collect()
    }

    fn lane_graph(&self, h: &HostOutput, s: usize, n: usize, r: usize) -> LaneGraph {
        let cfg = &self.config;
        let keep: Vec<usize> = (0..n)
            .filter(|&q| f64::from(h.lane_prob[s * n + q]) > cfg.lane_emit_threshold)
            .collect();
        let lanes = keep
            .iter()
            .map(|&q| {
                let base = (s * n + q) * r * 2;
                let points = (0..r)
                    .map(|k| {
                        let uv = [
                            f64::from(h.control[base + 2 * k]),
                            f64::from(h.control[base + 2 * k + 1]),
                        ];
                        self.roi.to_metres(uv)
                    })
                    .collect();
                Centerline {
                    points,
                    score: Some(f64::from(h.lane_prob[s * n + q]).clamp(0.0, 1.0)),
                }
            })
            .collect::<Vec<_>>();
        let assoc_of = |i: usize, j: usize| f64::from(h.assoc[(s * n + i) * n + j]).clamp(0.0, 1.0);
        let association: Vec<f64> = keep
            .iter()
            .flat_map(|&i| keep.iter().map(move |&j| assoc_of(i, j)))
            .collect();
        let k = keep.len();
        let strong = |a: usize| lanes[a].score.unwrap_or(0.0) > cfg.lane_score_threshold;
        let mut edges = Vec::new();
        for i in 0..k {
            for j in 0..k {
                if i != j
                    && strong(i)
                    && strong(j)
                    && association[i * k + j] > cfg.association_threshold
                {
                    edges.push([i, j]);
                }
            }
        }
        LaneGraph {
            lanes,
            edges,
            association: Some(association),
        }
    }

    fn objects(&self, h: &HostOutput, s: usize, m: usize, c1: usize) -> Vec<Object> {
        let names = self.classes.names();
        (0..m)
            .filter_map(|q| {
                let probs = &h.object_prob[(s * m + q) * c1..(s * m + q + 1) * c1 - 1];
                let (class, &p) = probs.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))?;
                let score = f64::from(p).clamp(0.0, 1.0);
                if score < self.config.object_emit_threshold {
                    return None;
                }
                let b = &h.boxes[(s * m + q) * 5..(s * m + q + 1) * 5];
                let raw = [0, 1, 2, 3, 4].map(|i| f64::from(b[i]));
                let bb = if self.config.reference_boxes {
                    reference_box(raw, &self.roi)
                } else {
                    BoxParams::from_array(raw).to_metres(&self.roi)
                };
                Some(Object {
                    class: names[class].clone(),
                    center: bb.center,
                    length: bb.length.max(MIN_BOX_SIDE),
                    width: bb.width.max(MIN_BOX_SIDE),
                    yaw: bb.yaw,
                    score: Some(score),
                })
            })
            .collect()
    }
}

/// A box of the STSU reference code's object head as a metric [`geom::BevBox`].
///
/// The reference predicts `[u, w, long, short, angle]`: the centre `u` across and
/// `w = 1 - v` (its box frame counts depth from the near edge), both sides in normalised
/// units and the angle of the long side in `(0, pi)` in that normalised frame. Its
/// `PostProcess` takes the long side as `(cos a L, |sin a| L)` and the short side as
/// `(-sgn(cos a) sin a S, |cos a| S)` in `(u, w)` units, which are 50 m and 49 m: a
/// rectangle in normalised units, a parallelogram (sheared by at most 2 %) in metres. The
/// scene's box has its centre, the metric lengths of both side vectors and the metric
/// heading of the long side; its corners differ from the reference's by that shear only.
pub fn reference_box([u, w, long, short, angle]: [f64; 5], roi: &Roi) -> geom::BevBox {
    let [sx, sz] = roi.size();
    let (sin, cos) = angle.sin_cos();
    let long_v = [cos * long * sx, (sin * long).abs() * sz];
    let short_v = [-cos.signum() * sin * short * sx, (cos * short).abs() * sz];
    let length = long_v[0].hypot(long_v[1]);
    let width = short_v[0].hypot(short_v[1]);
    geom::BevBox::new(
        roi.to_metres([u, 1.0 - w]),
        length,
        width,
        long_v[1].atan2(long_v[0]),
    )
}
