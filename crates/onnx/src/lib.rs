//! ONNX export of the STSU network and, behind the `ort` feature, an ONNX Runtime engine.
//!
//! [`export`] walks a [`model::Stsu`] through its public fields and writes the same
//! operations as an ONNX graph (our own writer: the protobuf messages of [`proto`] are
//! declared by hand with `prost`'s derive, so no `protoc` is needed): batch norms folded
//! into the convolutions (by the model's `Stsu::fold_batch_norm`), opset 17, a dynamic batch axis, the
//! positional encodings computed inside the graph from the camera inputs, named inputs
//! ([`INPUTS`]) and outputs ([`OUTPUTS`]: everything [`model::PostProcess`] needs). The
//! resolved [`model::StsuConfig`] travels in the file's metadata, so the file alone
//! rebuilds the post-processing. [`write_model`] writes the file atomically.
//!
//! With the `ort` feature, [`OrtEngine`] loads `libonnxruntime` at run time (from a given
//! path, `$ORT_DYLIB_PATH`, or `.cache/onnxruntime/` where `scripts/fetch-onnxruntime.sh`
//! unpacks the PyPI wheel), runs an exported file and returns [`model::StsuOutput`], so the
//! burn engine's post-processing gives the same scenes.
//!
//! # Example
//!
//! ```
//! use burn::prelude::*;
//! use model::StsuConfig;
//!
//! let device = Device::flex();
//! device.seed(0);
//! let cfg = StsuConfig::tiny();
//! let net = cfg.init(&device);
//! let exported = onnx::export(&net, &cfg, &onnx::ExportOptions::default())?;
//! assert_eq!(exported.model.graph.as_ref().map(|g| g.output.len()), Some(6));
//! assert!(exported.stats.flops > 0);
//! let bytes = exported.to_bytes();
//! assert!(bytes.len() > 4 * exported.stats.parameters as usize);
//! # Ok::<(), onnx::ExportError>(())
//! ```

#[cfg(feature = "ort")]
mod engine;
mod export;
mod fold;
mod graph;
pub mod proto;

use std::path::{Path, PathBuf};

#[cfg(feature = "ort")]
pub use engine::{
    EngineOptions, HostArray, OrtEngine, OrtError, default_library_path, gemm_gflops,
};
pub use export::{
    AttentionOps, ENDPOINTS_OUTPUT, ExportOptions, Exported, INPUTS, IR_VERSION, META_CONFIG,
    META_FLOPS, META_INPUT_SIZE, OPSET, OUTPUTS, export, matmul_model,
};
pub use fold::{ConvWeights, conv_weights};
pub use graph::GraphStats;

/// Why a network cannot be exported or written.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// A module or setting the writer does not handle; the message names it.
    #[error("cannot export to ONNX: {0}")]
    Unsupported(String),
    /// A weight could not be read back from the device.
    #[error("cannot read a weight: {0}")]
    Weights(String),
    /// The file could not be written.
    #[error("{path}: cannot write the ONNX file: {message}")]
    Write {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
}

/// Writes `exported` to `path` atomically (`scene::write_bytes_atomic`).
///
/// # Errors
/// [`ExportError::Write`] naming the file; a previous file stays whole.
pub fn write_model(path: &Path, exported: &Exported) -> Result<(), ExportError> {
    scene::write_bytes_atomic(path, &exported.to_bytes()).map_err(|e| ExportError::Write {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}
