//! The engines `bevgraph predict` can run the network on: burn (in-process, default) or
//! ONNX Runtime (`--engine ort`, cargo feature `ort`). Both return [`StsuOutput`], so the
//! same post-processing makes the scenes.

use std::path::PathBuf;

use anyhow::Result;
use burn::prelude::*;
use clap::Args;
use model::{Stsu, StsuConfig, StsuInput, StsuOutput};

/// The engine options of `bevgraph predict`.
#[derive(Debug, Args)]
pub struct EngineArgs {
    /// The inference engine: burn, or ONNX Runtime (`ort`: needs bevgraph built with
    /// the `ort` feature, on by default, and libonnxruntime, see scripts/fetch-onnxruntime.sh).
    #[arg(long, default_value = "burn", value_parser = ["burn", "ort"])]
    pub engine: String,
    /// With --engine ort: the model file of `bevgraph export` for this checkpoint (default:
    /// the checkpoint is exported in memory).
    #[arg(long, value_name = "FILE")]
    pub onnx: Option<PathBuf>,
    /// With --engine ort: the ONNX Runtime library (default: $ORT_DYLIB_PATH, else
    /// .cache/onnxruntime/libonnxruntime.so).
    #[arg(long, value_name = "FILE")]
    pub ort_library: Option<PathBuf>,
    /// With --engine ort: intra-op threads (0: all cores).
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub ort_threads: usize,
    /// With --engine ort: run on ONNX Runtime's CUDA execution provider (needs bevgraph
    /// built with `--features ort-cuda` and a CUDA build of libonnxruntime; untested here).
    #[arg(long)]
    pub ort_cuda: bool,
}

/// A network ready to run.
// One per command, built once: boxing the network would buy nothing.
#[allow(clippy::large_enum_variant)]
pub enum Engine {
    /// burn, on the checkpoint's device.
    Burn(Stsu),
    /// ONNX Runtime.
    #[cfg(feature = "ort")]
    Ort(onnx::OrtEngine),
}

impl Engine {
    /// The engine `args` ask for, for `net` built from `cfg`.
    pub fn new(args: &EngineArgs, net: Stsu, cfg: &StsuConfig) -> Result<Engine> {
        if args.engine == "burn" {
            if args.onnx.is_some() || args.ort_library.is_some() || args.ort_cuda {
                anyhow::bail!("--onnx, --ort-library and --ort-cuda need --engine ort");
            }
            return Ok(Engine::Burn(net));
        }
        ort_engine(args, net, cfg)
    }

    /// Runs a batch.
    pub fn forward(&mut self, input: StsuInput, device: &Device) -> Result<StsuOutput> {
        let _ = device;
        match self {
            Engine::Burn(net) => Ok(net.forward(input)),
            #[cfg(feature = "ort")]
            Engine::Ort(e) => Ok(e.run(&input, device)?),
        }
    }
}

#[cfg(not(feature = "ort"))]
fn ort_engine(_args: &EngineArgs, _net: Stsu, _cfg: &StsuConfig) -> Result<Engine> {
    anyhow::bail!(
        "--engine ort: this bevgraph is built without ONNX Runtime (--no-default-features); build it with the default features"
    )
}

#[cfg(feature = "ort")]
fn ort_engine(args: &EngineArgs, net: Stsu, cfg: &StsuConfig) -> Result<Engine> {
    let options = onnx::EngineOptions {
        library: args.ort_library.clone(),
        intra_threads: args.ort_threads,
        cuda: args.ort_cuda,
    };
    let engine = onnx::OrtEngine::for_checkpoint(&net, cfg, args.onnx.as_deref(), &options)?;
    Ok(Engine::Ort(engine))
}
