//! Batch norms folded into the convolutions before them, on the host weights.
//!
//! `bn(conv(x)) = gamma (W x + b - mean) / sqrt(var + eps) + beta`, so with
//! `s = gamma / sqrt(var + eps)` per output channel the pair is one convolution with
//! weights `W' = s W` and bias `b' = s (b - mean) + beta` (computed in `f64`, stored as
//! `f32`).

use burn::nn::BatchNorm;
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

/// A convolution's weights and bias with any batch norm after it folded in.
#[derive(Clone, Debug, PartialEq)]
pub struct FoldedConv {
    /// `[C_out, C_in / groups, kh, kw]`.
    pub shape: [usize; 4],
    /// The weights, row-major.
    pub weight: Vec<f32>,
    /// One bias per output channel (`None`: no bias and no batch norm).
    pub bias: Option<Vec<f32>>,
}

/// Folds `bn` (when given) into `conv`; `path` names the convolution in errors.
///
/// # Errors
/// [`ExportError::Weights`] when a tensor cannot be read back, or the batch norm's size
/// differs from the convolution's output channels.
pub fn fold_conv_bn(
    conv: &Conv2d,
    bn: Option<&BatchNorm>,
    path: &str,
) -> Result<FoldedConv, ExportError> {
    let (shape, mut weight) = host(conv.weight.val(), path)?;
    let shape = [shape[0], shape[1], shape[2], shape[3]];
    let bias = match &conv.bias {
        Some(b) => Some(host(b.val(), path)?.1),
        None => None,
    };
    let Some(bn) = bn else {
        return Ok(FoldedConv {
            shape,
            weight,
            bias,
        });
    };
    let cout = shape[0];
    let read = |t: Tensor<1>, name: &str| -> Result<Vec<f32>, ExportError> {
        let v = host(t, &format!("{path} batch norm {name}"))?.1;
        if v.len() != cout {
            return Err(ExportError::Weights(format!(
                "{path}: the batch norm's {name} has {} channels, the convolution {cout}",
                v.len()
            )));
        }
        Ok(v)
    };
    let gamma = read(bn.gamma.val(), "gamma")?;
    let beta = read(bn.beta.val(), "beta")?;
    let mean = read(bn.running_mean.value(), "running_mean")?;
    let var = read(bn.running_var.value(), "running_var")?;
    let per_out = weight.len() / cout.max(1);
    let mut folded_bias = Vec::with_capacity(cout);
    for o in 0..cout {
        let s = f64::from(gamma[o]) / (f64::from(var[o]) + bn.epsilon).sqrt();
        for w in &mut weight[o * per_out..(o + 1) * per_out] {
            *w = (f64::from(*w) * s) as f32;
        }
        let b = bias.as_ref().map_or(0.0, |b| f64::from(b[o]));
        folded_bias.push((s * (b - f64::from(mean[o])) + f64::from(beta[o])) as f32);
    }
    Ok(FoldedConv {
        shape,
        weight,
        bias: Some(folded_bias),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::Param;
    use burn::nn::conv::Conv2dConfig;
    use burn::nn::{BatchNormConfig, PaddingConfig2d};
    use burn::tensor::Distribution;

    #[test]
    fn folded_conv_equals_conv_then_batch_norm() {
        let dev = Device::flex();
        dev.seed(9);
        let conv = Conv2dConfig::new([3, 5], [3, 3])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init(&dev);
        let mut bn = BatchNormConfig::new(5).init(&dev);
        let rand = |lo: f64, hi: f64| Tensor::<1>::random([5], Distribution::Uniform(lo, hi), &dev);
        bn.gamma = Param::from_tensor(rand(0.5, 1.5));
        bn.beta = Param::from_tensor(rand(-0.5, 0.5));
        bn.running_mean = burn::module::RunningState::new(rand(-0.3, 0.3));
        bn.running_var = burn::module::RunningState::new(rand(0.2, 2.0));
        let x = Tensor::<4>::random([2, 3, 6, 7], Distribution::Normal(0.0, 1.0), &dev);
        let reference = bn.forward(conv.forward(x.clone()));

        let f = fold_conv_bn(&conv, Some(&bn), "test").expect("folds");
        let w = Tensor::<4>::from_data(TensorData::new(f.weight, f.shape), &dev);
        let b = Tensor::<1>::from_data(TensorData::new(f.bias.expect("bias"), [5]), &dev);
        let mut folded = Conv2dConfig::new([3, 5], [3, 3])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init(&dev);
        folded.weight = Param::from_tensor(w);
        folded.bias = Some(Param::from_tensor(b));
        let diff = (folded.forward(x) - reference)
            .abs()
            .max()
            .into_scalar::<f32>();
        assert!(diff < 1e-5, "{diff}");
    }
}
