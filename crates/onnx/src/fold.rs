//! Weights read back to the host for the graph's initializers. Batch norms are folded into
//! the convolutions by the model itself (`model::Stsu::fold_batch_norm`) before export.

use burn::nn::conv::Conv2d;
use burn::prelude::*;

use crate::ExportError;

/// A tensor read back to the host: its shape and its elements, row-major.
pub(crate) fn host<const D: usize>(
    t: Tensor<D>,
    what: &str,
) -> Result<(Vec<usize>, Vec<f32>), ExportError> {
    let shape = t.dims().to_vec();
    let data = t
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .map_err(|e| ExportError::Weights(format!("{what}: {e:?}")))?;
    Ok((shape, data))
}

/// A convolution's weights and bias on the host.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvWeights {
    /// `[C_out, C_in / groups, kh, kw]`.
    pub shape: [usize; 4],
    /// The weights, row-major.
    pub weight: Vec<f32>,
    /// One bias per output channel, if the convolution has one.
    pub bias: Option<Vec<f32>>,
}

/// The weights of `conv`; `path` names it in errors.
///
/// # Errors
/// [`ExportError::Weights`] when a tensor cannot be read back.
pub fn conv_weights(conv: &Conv2d, path: &str) -> Result<ConvWeights, ExportError> {
    let (shape, weight) = host(conv.weight.val(), path)?;
    let shape = [shape[0], shape[1], shape[2], shape[3]];
    let bias = match &conv.bias {
        Some(b) => Some(host(b.val(), path)?.1),
        None => None,
    };
    Ok(ConvWeights {
        shape,
        weight,
        bias,
    })
}
