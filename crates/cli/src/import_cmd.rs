//! `bevgraph import stsu`: a checkpoint of the STSU reference code as a bevgraph
//! checkpoint (`model::import`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use burn::prelude::*;
use clap::{Args, Subcommand};

pub const EXAMPLES: &str = "\
Examples:
  bevgraph import stsu transformer.pth --out models/stsu
  bevgraph predict --checkpoint models/stsu --images CAM_FRONT.jpg --left-hand-traffic --out pred.jsonl --viz viz/
  bevgraph export --checkpoint models/stsu --format onnx --out stsu.onnx

transformer.pth is the nuScenes model the STSU authors publish (see README.md, \"Use the
published STSU models\"); any checkpoint its train_tr.py writes imports the same way.
The network is the `stsu-reference` preset: exactly the reference code's, with its input
(800 x 448, OpenCV bilinear resize, x / 255 * 2 - 1), its fixed camera height of 1.7 m in
the positional encoding, its eight nuScenes classes and its thresholds. The file is read
without running any of its pickled code. Every key is accounted for: a parameter of the
network with no tensor in the file refuses the import (--allow-partial accepts it and says
what stays random), keys the network does not have are listed. The refinement decoder
(coord_refiner), when the file has one, is written beside the network (refine.json +
refine.bpk in the same directory) with the reference's own inputs, so that `predict` writes
the refined semantic maps as its validator computes them.";

/// `bevgraph import ...`.
#[derive(Debug, Subcommand)]
pub enum ImportCommand {
    /// A checkpoint of the STSU reference code (github.com/ybarancan/STSU: its
    /// transformer.pth or any checkpoint its train_tr.py saves).
    #[command(after_help = EXAMPLES)]
    Stsu(StsuArgs),
}

/// Arguments of `bevgraph import stsu`.
#[derive(Debug, Args)]
pub struct StsuArgs {
    /// The reference checkpoint (`torch.save` of a dict with `model`, zip or legacy format;
    /// a bare state dict is accepted too).
    #[arg(value_name = "FILE.pth")]
    pub checkpoint: PathBuf,
    /// The bevgraph checkpoint directory to write (config.json + model.bpk, and refine.json
    /// + refine.bpk for the refinement decoder).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Accept a checkpoint that leaves parameters of the network unset (they stay at their
    /// random initialisation; each is listed).
    #[arg(long)]
    pub allow_partial: bool,
}

pub fn run(cmd: &ImportCommand) -> Result<()> {
    match cmd {
        ImportCommand::Stsu(a) => run_stsu(a),
    }
}

fn run_stsu(a: &StsuArgs) -> Result<()> {
    let device = Device::flex();
    let options = model::import::ImportOptions {
        allow_partial: a.allow_partial,
    };
    let imported = model::import::import_stsu(&a.checkpoint, options, &device)?;
    let report = &imported.report;
    model::checkpoint::save(&a.out, &imported.model, &imported.config)
        .with_context(|| format!("writing the checkpoint {}", a.out.display()))?;
    println!(
        "imported {}: {} of the file's {} tensors set {} parameters of the stsu-reference network",
        a.checkpoint.display(),
        report.file_tensors - report.skipped.len() - report.unused.len(),
        report.file_tensors,
        report.loaded + report.refine_loaded,
    );
    let twins = report
        .skipped
        .iter()
        .filter(|(_, why)| why.starts_with("second copy"))
        .count();
    let counters = report.skipped.len() - twins;
    println!(
        "skipped: {twins} second copies of backbone tensors (backbone.backbone_net.*), {counters} batch-norm step counters"
    );
    match &imported.refine {
        Some((net, cfg)) => {
            model::refine::save(&a.out, net, cfg).with_context(|| {
                format!("writing the refinement decoder into {}", a.out.display())
            })?;
            println!(
                "refinement decoder: {} tensors (coord_refiner.*) -> {}",
                report.refine_loaded,
                a.out.join(model::refine::CONFIG_FILE).display()
            );
        }
        None => {
            // A refinement decoder of an earlier import into the same directory would
            // otherwise be run with this network.
            for f in [model::refine::CONFIG_FILE, model::refine::WEIGHTS_FILE] {
                let stale = a.out.join(f);
                if stale.is_file() {
                    std::fs::remove_file(&stale)
                        .with_context(|| format!("removing the stale {}", stale.display()))?;
                }
            }
            println!(
                "no refinement decoder in the file (no coord_refiner.* keys): predict writes no semantic maps"
            );
        }
    }
    for k in &report.unused {
        println!("unused (not the reference network's): {k}");
    }
    for k in &report.missing {
        println!("left random (--allow-partial): {k}");
    }
    println!("wrote {}", a.out.display());
    Ok(())
}
