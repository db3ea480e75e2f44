//! `bevgraph bench ort`: the burn engine, the ONNX Runtime engine and (optionally) the
//! PyTorch reference side by side on the same network, weights and input.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

pub const EXAMPLES: &str = "\
Examples:
  cargo build --release && scripts/fetch-onnxruntime.sh
  target/release/bevgraph bench ort --preset small --preset large --threads 2
  target/release/bevgraph bench ort --preset small --torch-python .cache/venv-torch/bin/python \\
      --json bench-out/ort/small.json
  target/release/bevgraph bench ort --preset small --model-config configs/model/small-resnet18.json

For each preset: seeded random weights (timings do not depend on them), a random image
batch with the nuScenes CAM_FRONT camera at --size. burn runs the model in-process (its
thread pool has one thread per core: RAYON_NUM_THREADS sets it); ONNX Runtime runs the
graph of `bevgraph export` on --threads intra-op threads, portable and with `--attention
ort-fused`; with --torch-python, bench/stsu_torch.py runs the same weights in PyTorch,
fp32 and channels_last. Batch 1: the median of --runs forward passes after --warmup; batch
--batch: the best of --batch-runs, as images/s. FLOPs are counted from the exported graph
(2 x multiply-adds of Conv and MatMul); the peak is ONNX Runtime's best f32 GEMM (1024^3
or 2048^3) on the same threads, and each engine's fraction of it is FLOPs / latency /
peak.";

/// Arguments of `bevgraph bench ort`.
#[derive(Debug, Args)]
pub struct BenchOrtArgs {
    /// Model presets to time (tiny, small, large, stsu-reference); repeatable.
    #[arg(long = "preset", value_name = "NAME", default_values_t = ["small".to_owned(), "large".to_owned()])]
    pub presets: Vec<String>,
    /// Also time the network of a model config file (a checkpoint's config.json, e.g. a
    /// ResNet backbone), named by the file's stem; repeatable.
    #[arg(long = "model-config", value_name = "FILE")]
    pub model_configs: Vec<PathBuf>,
    /// Input size HxW.
    #[arg(long, value_name = "HxW", default_value = "448x800", value_parser = crate::export_cmd::parse_size)]
    pub size: [usize; 2],
    /// ONNX Runtime intra-op threads and PyTorch threads.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Timed batch-1 runs per engine (the median is reported).
    #[arg(long, default_value_t = 10)]
    pub runs: usize,
    /// Untimed runs before them.
    #[arg(long, default_value_t = 2)]
    pub warmup: usize,
    /// The throughput batch size.
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Timed runs at --batch (the best is reported).
    #[arg(long, default_value_t = 2)]
    pub batch_runs: usize,
    /// A Python with torch, numpy and safetensors (bench/setup.sh): also time PyTorch.
    #[arg(long, value_name = "PYTHON")]
    pub torch_python: Option<PathBuf>,
    /// The PyTorch reference script.
    #[arg(long, value_name = "FILE", default_value = "bench/stsu_torch.py")]
    pub torch_script: PathBuf,
    /// The ONNX Runtime library (default: $ORT_DYLIB_PATH or .cache/onnxruntime).
    #[arg(long, value_name = "FILE")]
    pub ort_library: Option<PathBuf>,
    /// Where the PyTorch reference's files go.
    #[arg(long, value_name = "DIR", default_value = "bench-out/ort")]
    pub work_dir: PathBuf,
    /// Also write the results as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Keep each preset's exported graph as WORK_DIR/NAME-HxW.onnx (e.g. to profile it
    /// with ONNX Runtime's own profiler).
    #[arg(long)]
    pub keep_onnx: bool,
    /// Seed of the weights and the input.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Runs the benchmark.
#[cfg(not(feature = "ort"))]
pub fn run(_a: &BenchOrtArgs) -> Result<()> {
    anyhow::bail!(
        "this bevgraph is built without ONNX Runtime (--no-default-features): build it with the default features"
    )
}

/// Runs the benchmark.
#[cfg(feature = "ort")]
pub fn run(a: &BenchOrtArgs) -> Result<()> {
    imp::run(a)
}

#[cfg(feature = "ort")]
mod imp {
    use std::path::Path;
    use std::process::Command;
    use std::time::Instant;

    use anyhow::{Context, Result, bail};
    use burn::prelude::*;
    use burn::tensor::Distribution;
    use model::{SampleCamera, Stsu, StsuConfig, StsuInput, StsuOutput};
    use serde_json::{Value, json};

    use super::BenchOrtArgs;

    fn camera() -> SampleCamera {
        SampleCamera {
            camera: geom::NUSCENES_FRONT,
            height: geom::NUSCENES_FRONT_HEIGHT,
            left_hand_traffic: false,
        }
    }

    fn batch(size: [usize; 2], b: usize, device: &Device) -> StsuInput {
        let [h, w] = size;
        let images = Tensor::<4>::random([b, 3, h, w], Distribution::Uniform(0.0, 1.0), device);
        StsuInput::new(images, &vec![camera(); b])
    }

    /// Forces the outputs to the host (what a caller of the engine gets).
    fn read_back(o: StsuOutput) -> usize {
        let n = |t: Tensor<3>| t.into_data().num_elements();
        n(o.lanes.logits)
            + o.lanes.control.into_data().num_elements()
            + n(o.lanes.assoc_features)
            + n(o.lanes.assoc_logits)
            + n(o.objects.logits)
            + n(o.objects.boxes)
    }

    fn median(mut v: Vec<f64>) -> f64 {
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n == 0 {
            f64::NAN
        } else if n % 2 == 1 {
            v[n / 2]
        } else {
            (v[n / 2 - 1] + v[n / 2]) / 2.0
        }
    }

    /// Times `f` (ms): `warmup` untimed calls, then `runs` timed ones.
    fn time(warmup: usize, runs: usize, mut f: impl FnMut() -> Result<()>) -> Result<Vec<f64>> {
        for _ in 0..warmup {
            f()?;
        }
        let mut out = Vec::with_capacity(runs);
        for _ in 0..runs.max(1) {
            let t = Instant::now();
            f()?;
            out.push(t.elapsed().as_secs_f64() * 1e3);
        }
        Ok(out)
    }

    /// A batch as the host arrays of `OrtEngine::run_host`.
    type HostBatch = (Vec<f32>, Vec<f32>, Vec<f32>, Vec<bool>);

    /// One engine's numbers for one preset.
    struct Row {
        engine: String,
        latency_ms: f64,
        throughput: f64,
    }

    fn torch(
        a: &BenchOrtArgs,
        python: &Path,
        dir: &Path,
        runs: usize,
        warmup: usize,
        channels_last: bool,
    ) -> Result<f64> {
        let json_path = dir.join(if channels_last {
            "torch-cl.json"
        } else {
            "torch.json"
        });
        let mut cmd = Command::new(python);
        cmd.arg(&a.torch_script)
            .arg("bench")
            .arg(dir)
            .args(["--threads", &a.threads.to_string()])
            .args(["--runs", &runs.to_string()])
            .args(["--warmup", &warmup.to_string()])
            .arg("--json")
            .arg(&json_path);
        if channels_last {
            cmd.arg("--channels-last");
        }
        let status = cmd.status().with_context(|| {
            format!("running {} {}", python.display(), a.torch_script.display())
        })?;
        if !status.success() {
            bail!(
                "the PyTorch reference failed ({status}) on {}",
                dir.display()
            );
        }
        let text = std::fs::read_to_string(&json_path)
            .with_context(|| format!("{}: cannot read the PyTorch timings", json_path.display()))?;
        let v: Value = serde_json::from_str(&text)
            .with_context(|| format!("{}: not JSON", json_path.display()))?;
        v.get("median_ms")
            .and_then(Value::as_f64)
            .with_context(|| format!("{}: no number median_ms", json_path.display()))
    }

    pub fn run(a: &BenchOrtArgs) -> Result<()> {
        let device = Device::flex();
        let options = onnx::EngineOptions {
            library: a.ort_library.clone(),
            intra_threads: a.threads,
            cuda: false,
        };
        // The best of several square GEMMs: a 1024^3 product alone is not always at the
        // machine's peak (ResNet convolutions measured faster than one).
        let mut peak = 0.0f64;
        for (n, runs) in [(1024, 10), (2048, 5)] {
            let g = onnx::gemm_gflops(&options, n, runs)
                .context("measuring the f32 GEMM peak through ONNX Runtime")?;
            peak = peak.max(g);
        }
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        crate::outln!(
            "f32 peak (ONNX Runtime MatMul, best of 1024^3 and 2048^3, {} threads): {peak:.0} GFLOP/s; burn uses {} threads (RAYON_NUM_THREADS or all {cores} cores)",
            a.threads,
            std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| cores.to_string())
        );
        let mut models = Vec::new();
        for name in &a.presets {
            models.push((name.clone(), StsuConfig::preset(name)?));
        }
        for path in &a.model_configs {
            let cfg = model::checkpoint::read_config(path)?;
            let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned());
            models.push((stem.unwrap_or_else(|| "config".to_owned()), cfg));
        }
        let mut report = Vec::new();
        for (name, mut cfg) in models {
            cfg.input_size = a.size;
            device.seed(a.seed);
            let net: Stsu = cfg.init(&device).valid();
            let one = batch(a.size, 1, &device);
            let many = batch(a.size, a.batch, &device);
            let t = Instant::now();
            let exported = onnx::export(&net, &cfg, &onnx::ExportOptions::default())?;
            let export_s = t.elapsed().as_secs_f64();
            let flops = exported.stats.flops as f64;
            let fused = onnx::export(
                &net,
                &cfg,
                &onnx::ExportOptions {
                    attention: onnx::AttentionOps::OrtFused,
                    ..Default::default()
                },
            )?;
            let mut engines = Vec::new();
            for (label, graph, suffix) in [
                ("ONNX Runtime", &exported, ""),
                ("ONNX Runtime, fused attention", &fused, "-fused"),
            ] {
                let bytes = graph.to_bytes();
                if a.keep_onnx {
                    let [h, w] = a.size;
                    let path = a.work_dir.join(format!("{name}-{h}x{w}{suffix}.onnx"));
                    std::fs::create_dir_all(&a.work_dir)
                        .with_context(|| format!("creating {}", a.work_dir.display()))?;
                    scene::write_bytes_atomic(&path, &bytes)
                        .with_context(|| format!("writing {}", path.display()))?;
                    crate::outln!("kept the exported graph: {}", path.display());
                }
                engines.push((label, onnx::OrtEngine::from_bytes(&bytes, &options)?));
            }
            let mut rows = Vec::new();

            let lat = time(a.warmup, a.runs, || {
                read_back(net.forward(one.clone()));
                Ok(())
            })?;
            let thr = time(1, a.batch_runs, || {
                read_back(net.forward(many.clone()));
                Ok(())
            })?;
            rows.push(Row {
                engine: "burn (flex)".into(),
                latency_ms: median(lat),
                throughput: a.batch as f64 * 1e3
                    / thr.iter().copied().fold(f64::INFINITY, f64::min),
            });

            let host = |input: &StsuInput| -> Result<HostBatch> {
                let f = |t: Tensor<2>| t.into_data().convert::<f32>().try_into_vec::<f32>();
                let err = |e| anyhow::anyhow!("reading the input back: {e:?}");
                Ok((
                    input
                        .images
                        .clone()
                        .into_data()
                        .convert::<f32>()
                        .try_into_vec::<f32>()
                        .map_err(err)?,
                    f(input.intrinsics.clone()).map_err(err)?,
                    f(input.camera_height.clone().unsqueeze::<2>()).map_err(err)?,
                    vec![false; input.batch_size()],
                ))
            };
            let (h1, hm) = (host(&one)?, host(&many)?);
            for (label, engine) in &mut engines {
                let mut ort_run = |h: &HostBatch| -> Result<()> {
                    engine.run_host(h.0.clone(), h.1.clone(), h.2.clone(), h.3.clone())?;
                    Ok(())
                };
                let lat = time(a.warmup + 1, a.runs, || ort_run(&h1))?;
                let thr = time(1, a.batch_runs, || ort_run(&hm))?;
                rows.push(Row {
                    engine: (*label).into(),
                    latency_ms: median(lat),
                    throughput: a.batch as f64 * 1e3
                        / thr.iter().copied().fold(f64::INFINITY, f64::min),
                });
            }

            if let Some(python) = &a.torch_python {
                let [h, w] = a.size;
                for (b, input) in [(1, &one), (a.batch, &many)] {
                    let dir = a.work_dir.join(format!("{name}-{h}x{w}-b{b}"));
                    model::torch_reference::write_reference_dir(&dir, &net, &cfg, input)
                        .with_context(|| {
                            format!("writing the PyTorch reference files to {}", dir.display())
                        })?;
                }
                for cl in [false, true] {
                    let d1 = a.work_dir.join(format!("{name}-{h}x{w}-b1"));
                    let db = a.work_dir.join(format!("{name}-{h}x{w}-b{}", a.batch));
                    let lat = torch(a, python, &d1, a.runs, a.warmup, cl)?;
                    let thr_ms = torch(a, python, &db, a.batch_runs, 1, cl)?;
                    rows.push(Row {
                        engine: if cl {
                            "PyTorch channels_last"
                        } else {
                            "PyTorch fp32"
                        }
                        .into(),
                        latency_ms: lat,
                        throughput: a.batch as f64 * 1e3 / thr_ms,
                    });
                }
            }

            crate::outln!(
                "\n{name} at {}x{}: {:.2} GFLOPs per image (counted from the ONNX graph; export {export_s:.1} s)",
                a.size[0],
                a.size[1],
                flops / 1e9
            );
            crate::outln!(
                "{:<29} {:>12} {:>14} {:>10} {:>16}",
                "engine",
                "batch 1 ms",
                format!("batch {} img/s", a.batch),
                "% of peak",
                "vs PyTorch fp32"
            );
            let torch_ms = rows
                .iter()
                .find(|r| r.engine == "PyTorch fp32")
                .map(|r| r.latency_ms);
            let mut rows_json = Vec::new();
            for r in &rows {
                let frac = flops / (r.latency_ms * 1e-3) / (peak * 1e9);
                let ratio = torch_ms.map(|t| r.latency_ms / t);
                crate::outln!(
                    "{:<29} {:>12.1} {:>14.2} {:>9.0}% {:>16}",
                    r.engine,
                    r.latency_ms,
                    r.throughput,
                    100.0 * frac,
                    ratio.map_or("-".to_owned(), |x| format!("{x:.2}x"))
                );
                rows_json.push(json!({
                    "engine": r.engine, "latency_ms": r.latency_ms, "images_per_s": r.throughput,
                    "fraction_of_peak": frac, "latency_vs_torch_fp32": ratio,
                }));
            }
            report.push(json!({
                "preset": name, "input": a.size, "flops_per_image": flops, "batch": a.batch,
                "engines": rows_json,
            }));
        }
        if let Some(path) = &a.json {
            let v = json!({
                "threads": a.threads, "runs": a.runs, "warmup": a.warmup,
                "peak_gflops": peak, "presets": report,
            });
            crate::bench_model::write_report(path, &v)?;
        }
        Ok(())
    }
}
