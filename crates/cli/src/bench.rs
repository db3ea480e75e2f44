//! `bevgraph bench`: throughput of bevgraph's own components on generated data.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use eval::bench::{PairSettings, generate_pairs};
use eval::{EvalOptions, Protocol};

/// Benchmarks.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Evaluation throughput (protocol stsu-v1) on generated scene pairs with 10-40 lanes each.
    #[command(
        after_help = "Example:\n  bevgraph bench eval --samples 10000 --write-pairs bench-out/pairs"
    )]
    Eval(BenchEvalArgs),
    /// Synthetic data generation speed: world, ground truth, rendering and JPEG encoding,
    /// per stage on one thread and end to end on all threads (in memory: no disk).
    #[command(after_help = "Example:\n  bevgraph bench synth --samples 200 --size 800x448")]
    Synth(BenchSynthArgs),
    /// Inference latency of the network (burn, CPU), optionally per stage, with BN folded,
    /// and side by side with the PyTorch reference (bench/stsu_torch.py).
    #[command(after_help = BENCH_MODEL_EXAMPLES)]
    Model(BenchModelArgs),
    /// Inference: burn, ONNX Runtime and (optionally) PyTorch side by side, with FLOPs and
    /// the fraction of the f32 peak (needs the `ort` feature, on by default).
    #[command(after_help = crate::bench_ort::EXAMPLES)]
    Ort(crate::bench_ort::BenchOrtArgs),
    /// Training throughput of a config's step (samples per second), side by side with the
    /// PyTorch reference doing the same step (bench/stsu_torch.py train-bench).
    #[command(after_help = crate::bench_train::EXAMPLES)]
    Train(crate::bench_train::BenchTrainArgs),
}

const BENCH_MODEL_EXAMPLES: &str = "\
Examples:
  bevgraph bench model --preset small --threads 2 --runs 10 --profile
  bevgraph bench model --preset large --threads 1 --fold-bn \\
      --torch-python .cache/venv-torch/bin/python --json bench-out/model/large-1t.json
  bevgraph bench model --preset tiny --export /tmp/ref   # files for stsu_torch.py check

The weights are the preset's, seeded (--seed), or a checkpoint's (--checkpoint); the input is
a seeded random image batch with the nuScenes CAM_FRONT camera. Each run is one forward pass
whose outputs are read back; the median and the minimum of --runs are reported after
--warmup untimed runs. --threads N runs burn's thread pool (RAYON_NUM_THREADS) and the
PyTorch reference (torch.set_num_threads) on N threads. With --torch-python the reference
gets the same weights and the same input (written to --export DIR, default
bench-out/model/<preset>-<W>x<H>) and is timed the same way; the ratio is ours / PyTorch.
scripts/bench-model.sh runs the whole comparison (small and large, 2 and 1 threads).";

/// Arguments of `bevgraph bench model`.
#[derive(Debug, Args)]
pub struct BenchModelArgs {
    /// Model preset (tiny, small, large, stsu-reference), with seeded random weights.
    #[arg(long, default_value = "small", conflicts_with = "checkpoint")]
    pub preset: String,
    /// A checkpoint directory to time instead of a preset.
    #[arg(long, value_name = "DIR")]
    pub checkpoint: Option<PathBuf>,
    /// Input size WIDTHxHEIGHT (default: the model's, 800x448 for small and large).
    #[arg(long, value_parser = crate::synth_cmd::parse_size)]
    pub size: Option<(u32, u32)>,
    /// Images per forward pass.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub batch: u64,
    /// Timed runs (the median is reported).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    pub runs: u64,
    /// Untimed runs first.
    #[arg(long, default_value_t = 2)]
    pub warmup: u64,
    /// Threads for burn and the reference (0: burn's default, all cores or
    /// RAYON_NUM_THREADS).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Seed of the weights and of the input.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Where to run: cpu (burn's flex), wgpu, cuda or cuda:N (those two need bevgraph built
    /// with the feature), auto (burn's choice).
    #[arg(long, value_name = "DEVICE", default_value = "cpu")]
    pub device: model::DeviceSpec,
    /// Also run the same weights and input on this device (e.g. cpu, with --device cuda)
    /// and report how far the outputs are apart; fails beyond --tolerance.
    #[arg(long, value_name = "DEVICE")]
    pub against: Option<model::DeviceSpec>,
    /// With --against: the largest difference allowed, relative to each output's largest
    /// entry.
    #[arg(long, default_value_t = 1e-3, requires = "against")]
    pub tolerance: f32,
    /// Fold the batch norms into the convolutions first (Stsu::fold_batch_norm).
    #[arg(long)]
    pub fold_bn: bool,
    /// Attention with burn's MultiHeadAttention::forward instead of the fused kernel
    /// (for before / after comparisons).
    #[arg(long)]
    pub unfused_attention: bool,
    /// Also report the time of each stage (backbone, ASPP, encoder, decoder, heads...).
    #[arg(long)]
    pub profile: bool,
    /// Write config.json, weights.safetensors and io.safetensors (this input and our
    /// outputs for it) for bench/stsu_torch.py into DIR.
    #[arg(long, value_name = "DIR")]
    pub export: Option<PathBuf>,
    /// Time the PyTorch reference too, with this Python (bench/setup.sh makes one).
    #[arg(long, value_name = "PYTHON")]
    pub torch_python: Option<PathBuf>,
    /// The reference script.
    #[arg(long, value_name = "FILE", default_value = "bench/stsu_torch.py")]
    pub torch_script: PathBuf,
    /// Write the results as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
}

/// Arguments of `bevgraph bench synth`.
#[derive(Debug, Args)]
pub struct BenchSynthArgs {
    /// Samples to generate per measurement.
    #[arg(long, default_value_t = 200)]
    pub samples: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Image size, WIDTHxHEIGHT.
    #[arg(long, default_value = "800x448", value_parser = crate::synth_cmd::parse_size)]
    pub size: (u32, u32),
    /// Worker threads for the end-to-end run (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Write the results as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
}

/// Arguments of `bevgraph bench eval`.
#[derive(Debug, Args)]
pub struct BenchEvalArgs {
    /// Scene pairs to generate.
    #[arg(long, default_value_t = 10_000)]
    pub samples: usize,
    /// Seed of the generator.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Timed repetitions (the best is reported).
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
    /// Also write the pairs as DIR/gt.jsonl and DIR/pred.jsonl (for a peer implementation)
    /// and time reading them back.
    #[arg(long, value_name = "DIR")]
    pub write_pairs: Option<PathBuf>,
    /// Score the lane graph only (no object metrics), to compare with a lanes-only peer run.
    #[arg(long)]
    pub no_objects: bool,
    /// Also write the report as JSON.
    #[arg(long, value_name = "OUT")]
    pub json: Option<PathBuf>,
}

/// Runs a benchmark.
pub fn run(cmd: &BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Eval(a) => bench_eval(a),
        BenchCommand::Synth(a) => bench_synth(a),
        BenchCommand::Model(a) => crate::bench_model::run(a),
        BenchCommand::Ort(a) => crate::bench_ort::run(a),
        BenchCommand::Train(a) => crate::bench_train::run(a),
    }
}

fn bench_eval(a: &BenchEvalArgs) -> Result<()> {
    let mut protocol = Protocol::stsu_v1();
    let classes = scene::ClassList::new(protocol.known_classes())?;
    let what = if a.no_objects {
        "lanes only"
    } else {
        "lanes + objects"
    };
    if a.no_objects {
        protocol.objects = None;
    }
    let t0 = Instant::now();
    let (gt, pred) = generate_pairs(a.seed, a.samples, &PairSettings::default());
    let gen_s = t0.elapsed().as_secs_f64();
    let lanes: usize = gt.iter().map(|s| s.lanes.lanes.len()).sum();
    let pred_lanes: usize = pred.iter().map(|s| s.lanes.lanes.len()).sum();
    crate::outln!(
        "generated {} pairs in {gen_s:.2} s: {lanes} GT lanes, {pred_lanes} predicted lanes (seed {})",
        a.samples,
        a.seed
    );
    let opts = EvalOptions {
        allow_missing: false,
        threads: a.threads,
    };
    let threads = crate::resolve_threads(a.threads);
    let mut best = f64::INFINITY;
    let mut report = None;
    for _ in 0..a.repeat.max(1) {
        let t = Instant::now();
        let r = eval::evaluate(&gt, &pred, &[], &protocol, &opts)?;
        best = best.min(t.elapsed().as_secs_f64());
        report = Some(r);
    }
    crate::outln!(
        "metric time (stsu-v1, {what}, {threads} thread{}): {best:.3} s for {} samples = {:.0} samples/s",
        if threads == 1 { "" } else { "s" },
        a.samples,
        a.samples as f64 / best
    );
    if let Some(dir) = &a.write_pairs {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
        let (g, p) = (dir.join("gt.jsonl"), dir.join("pred.jsonl"));
        scene::write_scenes(&g, &gt)?;
        scene::write_scenes(&p, &pred)?;
        let t = Instant::now();
        let gt2 = scene::read_scenes(
            &g,
            &scene::ReadOptions {
                kind: scene::SceneKind::GroundTruth,
                classes: &classes,
            },
        )?;
        let pred2 = scene::read_scenes(
            &p,
            &scene::ReadOptions {
                kind: scene::SceneKind::Prediction,
                classes: &classes,
            },
        )?;
        let read_s = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let r2 = eval::evaluate(&gt2.scenes, &pred2.scenes, &[], &protocol, &opts)?;
        let eval_s = t.elapsed().as_secs_f64();
        crate::outln!("wrote {} and {}", g.display(), p.display());
        crate::outln!(
            "from files: read {read_s:.3} s + metrics {eval_s:.3} s = {:.0} samples/s end to end",
            a.samples as f64 / (read_s + eval_s)
        );
        if let Some(r) = &report {
            // Written with 17 significant digits, read back: the same numbers.
            if r2.lanes != r.lanes || r2.connectivity != r.connectivity {
                anyhow::bail!("the report from the written files differs from the in-memory one");
            }
        }
    }
    if let (Some(out), Some(r)) = (&a.json, &report) {
        scene::write_bytes_atomic(out, r.to_json_pretty().as_bytes())?;
    }
    if let Some(r) = &report {
        crate::out!("\n{r}");
    }
    Ok(())
}

fn bench_synth(a: &BenchSynthArgs) -> Result<()> {
    use dataset::groundtruth::ground_truth;
    use synth::{encode_jpeg, generate_world, render, sample_rng};

    let p = crate::synth_cmd::Pipeline::new(a.size, synth::RigPreset::Default)?;
    let n = a.samples.max(1);

    // Per stage, one thread.
    let mut t = [0.0f64; 4];
    let mut bytes = 0usize;
    for i in 0..n {
        let mut rng = sample_rng(a.seed, i as u64);
        let s0 = Instant::now();
        let (world, rig) = generate_world(&mut rng, &p.world);
        let s1 = Instant::now();
        let gt = ground_truth(&world, &rig, &p.roi, &p.classes, p.fit);
        let s2 = Instant::now();
        let img = render(&world, &rig, &p.render, &mut rng);
        let s3 = Instant::now();
        let jpeg = encode_jpeg(&img.image, 92).map_err(|e| anyhow::anyhow!("{e}"))?;
        let s4 = Instant::now();
        bytes += jpeg.len() + gt.scene.lanes.len();
        for (k, (x, y)) in [(s0, s1), (s1, s2), (s2, s3), (s3, s4)]
            .into_iter()
            .enumerate()
        {
            t[k] += (y - x).as_secs_f64();
        }
    }
    let ms = |v: f64| 1000.0 * v / n as f64;
    crate::outln!(
        "synthetic data, {} x {}, {n} samples (seed {}), one thread:",
        a.size.0,
        a.size.1,
        a.seed
    );
    crate::outln!(
        "  world {:.2} ms  ground truth {:.2} ms  render {:.2} ms  JPEG {:.2} ms  = {:.2} ms per sample ({:.1} samples/s)",
        ms(t[0]),
        ms(t[1]),
        ms(t[2]),
        ms(t[3]),
        ms(t.iter().sum()),
        n as f64 / t.iter().sum::<f64>()
    );

    // End to end on all threads.
    let threads = crate::resolve_threads(a.threads);
    let next = std::sync::atomic::AtomicUsize::new(0);
    let start = Instant::now();
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if i >= n {
                        break;
                    }
                    let g = p.generate(a.seed, i);
                    let jpeg = encode_jpeg(&g.rendered.image, 92).unwrap_or_default();
                    std::hint::black_box((g.gt, jpeg));
                }
            });
        }
    });
    let secs = start.elapsed().as_secs_f64();
    crate::outln!(
        "end to end, {threads} thread{}: {:.1} samples/s ({secs:.2} s for {n}; writing files not included)",
        if threads == 1 { "" } else { "s" },
        n as f64 / secs
    );
    std::hint::black_box(bytes);
    if let Some(out) = &a.json {
        let report = serde_json::json!({
            "size": [a.size.0, a.size.1],
            "samples": n,
            "seed": a.seed,
            "one_thread_ms_per_sample": {
                "world": ms(t[0]),
                "ground_truth": ms(t[1]),
                "render": ms(t[2]),
                "jpeg": ms(t[3]),
                "total": ms(t.iter().sum()),
            },
            "end_to_end": {"threads": threads, "seconds": secs, "samples_per_s": n as f64 / secs},
        });
        crate::bench_model::write_report(out, &report)?;
    }
    Ok(())
}
