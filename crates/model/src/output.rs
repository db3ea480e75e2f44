//! Typed network outputs (no string-keyed maps).

use burn::prelude::*;

/// The lane branch's output for every centerline query.
#[derive(Clone, Debug)]
pub struct LaneOutput {
    /// Detection logits `[B, N, K]`: index 1 is "lane" (K = 2: index 0 "no lane"; K = 3,
    /// the reference code's layout: 0 unused, 2 "no object").
    pub logits: Tensor<3>,
    /// Control points `[B, N, R, 2]`, `(u, v)` in normalised BEV coordinates (sigmoid),
    /// start first.
    pub control: Tensor<4>,
    /// End points `[B, N, 2, 2]` (start, end; `(u, v)`, sigmoid), from the reference
    /// code's endpoint head when the model has one.
    pub endpoints: Option<Tensor<4>>,
    /// Association features `[B, N, delta]`.
    pub assoc_features: Tensor<3>,
    /// Association logits `[B, N, N]`: entry `[b, i, j]` is the logit that lane `j`
    /// follows lane `i`, for every ordered pair (the diagonal included).
    pub assoc_logits: Tensor<3>,
}

/// The object branch's output for every object query.
#[derive(Clone, Debug)]
pub struct ObjectOutput {
    /// Class logits `[B, M, C + 1]`; the last class is "no object".
    pub logits: Tensor<3>,
    /// Box parameters `[B, M, 5]`: centre `u, v`, long side, short side (sigmoid; see
    /// [`crate::BoxParams`]) and the yaw in `(0, pi)` (sigmoid times `pi`).
    pub boxes: Tensor<3>,
}

/// What [`crate::Stsu::forward`] returns.
#[derive(Clone, Debug)]
pub struct StsuOutput {
    /// The lanes from the last decoder layer.
    pub lanes: LaneOutput,
    /// The objects from the last decoder layer.
    pub objects: ObjectOutput,
    /// The heads applied to each earlier decoder layer, first layer first (DETR's
    /// `aux_outputs`: the last layer is `lanes` / `objects`, not repeated here). Empty when
    /// the config's `aux_loss` is off.
    pub aux: Vec<(LaneOutput, ObjectOutput)>,
}

impl StsuOutput {
    /// The batch size.
    pub fn batch_size(&self) -> usize {
        self.lanes.logits.dims()[0]
    }
    /// How far `other` (the same network on another device or engine) is from these
    /// outputs: per output of the last decoder layer, the largest absolute difference and
    /// the largest entry here (the scale a tolerance is relative to). Reads both back.
    ///
    /// # Panics
    /// When the two have other shapes.
    pub fn differences(self, other: StsuOutput) -> Vec<OutputDifference> {
        fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
            t.into_data()
                .convert::<f32>()
                .try_to_vec::<f32>()
                .unwrap_or_default()
        }
        let pairs = [
            (
                "lane logits",
                host(self.lanes.logits),
                host(other.lanes.logits),
            ),
            (
                "lane control points",
                host(self.lanes.control),
                host(other.lanes.control),
            ),
            (
                "association logits",
                host(self.lanes.assoc_logits),
                host(other.lanes.assoc_logits),
            ),
            (
                "object logits",
                host(self.objects.logits),
                host(other.objects.logits),
            ),
            (
                "object boxes",
                host(self.objects.boxes),
                host(other.objects.boxes),
            ),
        ];
        pairs
            .into_iter()
            .map(|(name, a, b)| {
                assert_eq!(a.len(), b.len(), "{name}: the outputs differ in size");
                OutputDifference {
                    name,
                    max_abs: a
                        .iter()
                        .zip(&b)
                        .fold(0f32, |m, (x, y)| m.max((x - y).abs())),
                    scale: a.iter().fold(0f32, |m, v| m.max(v.abs())),
                }
            })
            .collect()
    }
}

/// One output's entry of [`StsuOutput::differences`].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct OutputDifference {
    /// The output (`lane logits`, `object boxes`, ...).
    pub name: &'static str,
    /// The largest absolute difference.
    pub max_abs: f32,
    /// The largest absolute entry of the first output.
    pub scale: f32,
}

impl OutputDifference {
    /// [`OutputDifference::max_abs`] relative to the scale (plus a floor of 1e-6, for
    /// all-zero outputs).
    pub fn relative(&self) -> f32 {
        self.max_abs / (self.scale + 1e-6)
    }
}
