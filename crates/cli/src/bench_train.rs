//! `bevgraph bench train`: training throughput of a config's step (forward, matching, set
//! criterion, backward, clipping, AdamW), side by side with the PyTorch reference doing
//! the same step on the same batches from the same initial weights
//! (`bench/stsu_torch.py train-bench`).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use burn::prelude::*;
use clap::Args;
use dataset::Dataset;
use serde_json::{Value, json};
use train::SampleTargets;
use train::config::TrainConfig;
use train::loader::{HostBatch, Loader};
use train::trainer::{Stepper, optimizer, train_split};

use crate::bench_model::{
    median_of, min, rayon_threads, rerun_with_threads, run_reference, write_report,
};

/// Examples of `bevgraph bench train`.
pub const EXAMPLES: &str = "\
Examples:
  bevgraph bench train --config configs/train/synth-small.toml --data data/synth --threads 2 \\
      --torch-python .cache/venv-torch/bin/python --json bench-out/train/synth-small.json

The batches are the config's own (its loader with its augmentation, from the train split of
--data), prepared before the clock starts: the loader runs beside the step in `bevgraph train`,
so this is the step's own throughput. The weights are the config's initialisation (seed), not
the pretrained backbone (the same work). Each timed step is one optimisation step whose losses
are read back; the median of --steps after --warmup untimed steps is reported. With
--torch-python the reference gets the same initial weights, batches, targets and learning
rates (written to --export DIR, default bench-out/train/<config>) and runs the same step:
the ratio is ours / PyTorch in samples per second. Ours runs the config's data-parallel
workers (--workers 1: one pass, as PyTorch's step always is).";

/// Arguments of `bevgraph bench train`.
#[derive(Debug, Args)]
pub struct BenchTrainArgs {
    /// The training config (TOML), e.g. configs/train/synth-small.toml.
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// A prepared dataset whose train split supplies the batches.
    #[arg(long, value_name = "DIR")]
    pub data: PathBuf,
    /// Timed steps.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    pub steps: u64,
    /// Untimed steps first.
    #[arg(long, default_value_t = 2)]
    pub warmup: u64,
    /// Threads for burn's pool and for PyTorch (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Data-parallel workers (overrides the config's workers; the PyTorch reference runs its
    /// step in one pass on the same threads).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub workers: Option<u64>,
    /// Write the reference's files here (default bench-out/train/<config> with
    /// --torch-python).
    #[arg(long, value_name = "DIR")]
    pub export: Option<PathBuf>,
    /// The Python of the PyTorch reference (bench/setup.sh --print).
    #[arg(long, value_name = "PYTHON")]
    pub torch_python: Option<PathBuf>,
    /// The reference script.
    #[arg(long, value_name = "FILE", default_value = "bench/stsu_torch.py")]
    pub torch_script: PathBuf,
    /// Where to train: cpu (burn's flex), wgpu, cuda or cuda:N (those two need bevgraph
    /// built with the feature), auto (burn's choice); overrides the config's device.
    #[arg(long, value_name = "DEVICE", default_value = "cpu")]
    pub device: model::DeviceSpec,
    /// Write the results as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
}

/// Runs the benchmark.
pub fn run(a: &BenchTrainArgs) -> Result<()> {
    if a.threads > 0 && rayon_threads() != Some(a.threads) {
        return rerun_with_threads(a.threads);
    }
    let threads = rayon_threads().unwrap_or_else(|| crate::resolve_threads(0));
    let mut cfg = TrainConfig::load(&a.config)?;
    if let Some(n) = a.workers {
        cfg.set_workers(n as usize)
            .map_err(|m| anyhow::anyhow!("--workers {n} for {}: {m}", a.config.display()))?;
    }
    let ds =
        Arc::new(Dataset::open(&a.data).with_context(|| format!("opening {}", a.data.display()))?);
    let (train_idx, settings) = train_split(&cfg, &ds, &a.data)?;
    let total = a.warmup + a.steps;
    let t0 = Instant::now();
    let mut loader = Loader::start(ds, Arc::new(train_idx), settings, 0, total);
    let mut batches = Vec::new();
    while let Some(b) = loader.next_batch() {
        batches.push(b?);
    }
    drop(loader);
    let load_s = t0.elapsed().as_secs_f64();

    let host = a.device.device()?;
    let backend = model::device::describe(&host);
    let ad = host.clone().autodiff();
    ad.seed(cfg.seed);
    let mut model = cfg.model.init(&ad);
    model.backbone = model
        .backbone
        .freeze_leading(cfg.optimizer.frozen_backbone_layers);
    let [h, w] = cfg.model.input_size;
    let name = a
        .config
        .file_stem()
        .map_or_else(|| "train".to_owned(), |s| s.to_string_lossy().into_owned());
    let export_dir = a.export.clone().or_else(|| {
        a.torch_python
            .as_ref()
            .map(|_| PathBuf::from(format!("bench-out/train/{name}")))
    });
    let stepper = Stepper::new(&cfg, ad.clone(), total)?;
    if let Some(dir) = &export_dir {
        export(dir, &model, &cfg, &batches, &stepper, &host)?;
        crate::outln!(
            "wrote the initial weights, {} batches and their targets to {}",
            batches.len(),
            dir.display()
        );
    }
    crate::outln!(
        "train {name}: {} parameters{}, batch {} x 3 x {h} x {w}, burn on {backend}, {threads} thread{}{} ({} batches loaded in {load_s:.1} s, not timed)",
        model::num_trainable_params(&model),
        match cfg.optimizer.frozen_backbone_layers {
            0 => String::new(),
            n => format!(" (the backbone's first {n} layers frozen)"),
        },
        cfg.batch_size,
        if threads == 1 { "" } else { "s" },
        match cfg.workers {
            1 => String::new(),
            n => format!(", {n} data-parallel workers"),
        },
        batches.len()
    );
    let mut optim = optimizer(&cfg.optimizer);
    let mut times = Vec::new();
    let mut losses = Vec::new();
    let mut reserved = 0u64;
    for (i, batch) in batches.iter().enumerate() {
        let t = Instant::now();
        let (next, outcome) = stepper.step(model, &mut optim, batch, i as u64)?;
        model = next;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        // The device's pools after the step (`None` on flex): their high-water mark.
        if let Some(u) = host.memory_pool_usage() {
            reserved = reserved.max(u.bytes_reserved);
        }
        losses.push(outcome.loss);
        if i as u64 >= a.warmup {
            times.push(ms);
        }
    }
    let (median, fastest) = (median_of(&times), min(&times));
    let batch = cfg.batch_size as f64;
    let ours_sps = batch / (median / 1e3);
    crate::outln!(
        "ours:    median step {median:.0} ms over {} steps (min {fastest:.0} ms), {ours_sps:.2} samples/s; first loss {:.4}",
        times.len(),
        losses.first().map_or(f64::NAN, |l| l.total)
    );
    if reserved > 0 {
        crate::outln!(
            "device memory: {:.2} GiB reserved at most (the allocator's pools after each step)",
            reserved as f64 / (1u64 << 30) as f64
        );
    }
    let mut report = json!({
        "config": a.config,
        "batch": cfg.batch_size,
        "input": [cfg.batch_size, 3, h, w],
        "threads": threads,
        "workers": cfg.workers,
        "device": backend,
        "device_memory_reserved_bytes": (reserved > 0).then_some(reserved),
        "ours": {"engine": format!("burn-{}", a.device), "median_ms": median, "min_ms": fastest,
                 "samples_per_s": ours_sps, "times_ms": times, "losses": losses},
    });
    if let (Some(py), Some(dir)) = (&a.torch_python, &export_dir) {
        let torch = run_reference(
            py,
            &a.torch_script,
            "train-bench",
            dir,
            threads,
            &["--warmup".into(), a.warmup.to_string()],
        )?;
        let t_med = torch["median_ms"].as_f64().unwrap_or(f64::NAN);
        let t_sps = torch["samples_per_s"].as_f64().unwrap_or(f64::NAN);
        crate::outln!(
            "pytorch: median step {t_med:.0} ms over {} steps (min {:.0} ms), {t_sps:.2} samples/s; first loss {:.4} (torch {}, {} threads)",
            torch["steps"],
            torch["min_ms"].as_f64().unwrap_or(f64::NAN),
            torch["losses"][0]["total"].as_f64().unwrap_or(f64::NAN),
            torch["torch"].as_str().unwrap_or("?"),
            torch["threads"]
        );
        crate::outln!(
            "ratio ours / pytorch (samples per second): {:.2}",
            ours_sps / t_sps
        );
        report["pytorch"] = torch;
        report["ratio"] = json!(ours_sps / t_sps);
    }
    if let Some(out) = &a.json {
        write_report(out, &report)?;
    }
    Ok(())
}

/// The reference's files: config.json and weights.safetensors (the initial weights, with
/// io.safetensors for batch 0), train.json, one `step<i>.safetensors` input per batch and
/// targets.json (per step: the input file, the targets and the learning rates).
fn export(
    dir: &Path,
    model: &model::Stsu,
    cfg: &TrainConfig,
    batches: &[HostBatch],
    stepper: &Stepper,
    host: &Device,
) -> Result<()> {
    let first = batches.first().context("no batches")?;
    model::torch_reference::write_reference_dir(
        dir,
        &model.valid(),
        &cfg.model,
        &first.to_input(host),
    )
    .with_context(|| format!("exporting the initial weights into {}", dir.display()))?;
    let write = |name: &str, bytes: &[u8]| -> Result<()> {
        let p = dir.join(name);
        scene::write_bytes_atomic(&p, bytes).with_context(|| format!("writing {}", p.display()))
    };
    write("train.json", cfg.to_json().as_bytes())?;
    let mut steps = Vec::with_capacity(batches.len());
    for (i, b) in batches.iter().enumerate() {
        let file = format!("step{i}.safetensors");
        let bytes = model::torch_reference::InputTensors::new(&b.to_input(host)).to_bytes()?;
        write(&file, &bytes)?;
        let (lr, backbone_lr) = stepper.learning_rates(i as u64);
        steps.push(json!({
            "inputs": file,
            "lr": lr,
            "backbone_lr": backbone_lr,
            "targets": b.targets.iter().map(targets_json).collect::<Vec<_>>(),
        }));
    }
    write("targets.json", serde_json::to_string(&steps)?.as_bytes())
}

fn targets_json(t: &SampleTargets) -> Value {
    json!({
        "lane_control": t.lane_control,
        "incidence": t.incidence,
        "object_classes": t.object_classes,
        "object_boxes": t.object_boxes,
    })
}
