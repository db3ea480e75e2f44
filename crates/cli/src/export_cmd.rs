//! `bevgraph export`: a checkpoint as an ONNX model (crate `onnx`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use burn::prelude::*;
use clap::Args;

pub const EXAMPLES: &str = "\
Examples:
  bevgraph export --checkpoint runs/small/best --format onnx --out small.onnx
  bevgraph export --checkpoint runs/small/best --format onnx --out small-224.onnx --input-size 224x400
  bevgraph export --checkpoint runs/small/best --out small-ort.onnx --attention ort-fused
  bevgraph predict --engine ort --onnx small.onnx --checkpoint runs/small/best --dataset data/synth --out pred.jsonl

The graph (opset 17, batch norms folded into the convolutions, dynamic batch axis) takes
  images [B,3,H,W] RGB in [0,1], intrinsics [B,4] (fx,fy,cx,cy in pixels of the images),
  camera_height [B] (metres), left_hand_traffic [B] (bool)
and computes the positional encodings itself. It returns the last decoder layer's
  lane_logits [B,N,2] (3 for an imported reference model), lane_control [B,N,R,2], assoc_features [B,N,delta],
  assoc_logits [B,N,N], object_logits [B,M,C+1], object_boxes [B,M,5]
(the tensors `predict` post-processes), and lane_endpoints [B,N,2,2] for a network with the
STSU reference code's endpoint head (`bevgraph import stsu`). The model's config is stored in the file's
metadata (bevgraph.config), so ONNX Runtime users can rebuild the post-processing.";

/// Arguments of `bevgraph export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The checkpoint directory (config.json + model.bpk).
    #[arg(long, value_name = "DIR")]
    pub checkpoint: PathBuf,
    /// The output format.
    #[arg(long, default_value = "onnx", value_parser = ["onnx"])]
    pub format: String,
    /// The model file to write (atomically).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// The input image size the graph is built for, HxW (default: the model's).
    #[arg(long, value_name = "HxW", value_parser = parse_size)]
    pub input_size: Option<[usize; 2]>,
    /// How attention is written: `portable` (standard ONNX operators, any runtime) or
    /// `ort-fused` (ONNX Runtime's com.microsoft.MultiHeadAttention: faster there, ONNX
    /// Runtime only).
    #[arg(long, value_enum, default_value_t = Attention::Portable)]
    pub attention: Attention,
}

/// `--attention`: how the exported graph writes multi-head attention.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Attention {
    /// Standard ONNX operators.
    Portable,
    /// ONNX Runtime's fused contrib operator.
    OrtFused,
}

impl From<Attention> for onnx::AttentionOps {
    fn from(a: Attention) -> Self {
        match a {
            Attention::Portable => onnx::AttentionOps::Portable,
            Attention::OrtFused => onnx::AttentionOps::OrtFused,
        }
    }
}

/// Parses `HxW`.
pub fn parse_size(s: &str) -> Result<[usize; 2], String> {
    let bad = || format!("expected HxW with positive integers, e.g. 448x800, found {s:?}");
    let (h, w) = s.split_once('x').ok_or_else(bad)?;
    let (h, w): (usize, usize) = (
        h.trim().parse().map_err(|_| bad())?,
        w.trim().parse().map_err(|_| bad())?,
    );
    if h == 0 || w == 0 {
        return Err(bad());
    }
    Ok([h, w])
}

/// Runs the export.
pub fn run(a: &ExportArgs) -> Result<()> {
    let device = Device::flex();
    let (net, cfg) = model::checkpoint::load(&a.checkpoint, &device)
        .with_context(|| format!("loading the checkpoint {}", a.checkpoint.display()))?;
    let net = net.valid();
    let exported = onnx::export(
        &net,
        &cfg,
        &onnx::ExportOptions {
            input_size: a.input_size,
            attention: a.attention.into(),
        },
    )
    .with_context(|| format!("exporting the checkpoint {}", a.checkpoint.display()))?;
    onnx::write_model(&a.out, &exported)?;
    let [h, w] = exported.input_size;
    let bytes = std::fs::metadata(&a.out).map(|m| m.len()).unwrap_or(0);
    crate::outln!(
        "wrote {} ({:.1} MB): ONNX opset {}, input {h}x{w}, dynamic batch, {} nodes, {} weights (batch norms folded), {:.2} GFLOPs per image",
        a.out.display(),
        bytes as f64 / 1e6,
        onnx::OPSET,
        exported.stats.nodes,
        exported.stats.parameters,
        exported.stats.flops as f64 / 1e9
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn size_syntax() {
        assert_eq!(parse_size("448x800"), Ok([448, 800]));
        for bad in ["", "448", "0x800", "448x", "ax800", "448x800x3"] {
            assert!(parse_size(bad).is_err(), "{bad:?}");
        }
    }
}
