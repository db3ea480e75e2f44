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
}
