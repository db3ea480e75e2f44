//! `bevgraph bench model`: forward latency of the network on a device (the CPU by default),
//! per stage, side by side with the PyTorch reference (`bench/stsu_torch.py`), and with
//! `--against` the same outputs on another device.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use burn::prelude::*;
use burn::tensor::Distribution;
use model::{DeviceSpec, OutputDifference, SampleCamera, Stage, Stsu, StsuConfig, StsuInput};
use serde_json::{Value, json};

use crate::bench::BenchModelArgs;

/// burn's thread pool size comes from this variable, read once per process.
const RAYON_THREADS: &str = "RAYON_NUM_THREADS";

/// Runs the benchmark.
pub fn run(a: &BenchModelArgs) -> Result<()> {
    if a.threads > 0 && rayon_threads() != Some(a.threads) {
        return rerun_with_threads(a.threads);
    }
    let threads = rayon_threads().unwrap_or_else(|| crate::resolve_threads(0));
    let device = a.device.device()?;
    let backend = model::device::describe(&device);
    device.seed(a.seed);
    let (net, mut cfg, name) = match &a.checkpoint {
        Some(dir) => {
            let (net, cfg) = model::checkpoint::load(dir, &device)
                .with_context(|| format!("loading the checkpoint {}", dir.display()))?;
            (net, cfg, dir.display().to_string())
        }
        None => {
            let cfg = StsuConfig::preset(&a.preset)?;
            (cfg.init(&device), cfg, a.preset.clone())
        }
    };
    if let Some((w, h)) = a.size {
        cfg = cfg.with_input_size([h as usize, w as usize]);
    }
    let net = net.valid();
    let [h, w] = cfg.input_size;
    let batch = usize::try_from(a.batch).context("--batch")?;
    let input = bench_input(&cfg, batch, &device);

    let export_dir = a.export.clone().or_else(|| {
        a.torch_python
            .as_ref()
            .map(|_| PathBuf::from(format!("bench-out/model/{}-{w}x{h}", file_name(&name))))
    });
    if let Some(dir) = &export_dir {
        model::torch_reference::write_reference_dir(dir, &net, &cfg, &input).with_context(
            || format!("exporting for the PyTorch reference into {}", dir.display()),
        )?;
        crate::outln!(
            "wrote the reference's config, weights and input/outputs to {}",
            dir.display()
        );
    }
    let mut net = if a.fold_bn {
        net.fold_batch_norm()
    } else {
        net
    };
    if a.unfused_attention {
        net.transformer = net.transformer.with_fused_attention(false);
    }

    crate::outln!(
        "model {name}: {} trainable parameters, input {batch} x 3 x {h} x {w}, burn on {backend}, {threads} thread{}{}{}",
        model::num_trainable_params(&net),
        if threads == 1 { "" } else { "s" },
        if a.fold_bn {
            ", batch norms folded"
        } else {
            ""
        },
        if a.unfused_attention {
            ", unfused attention"
        } else {
            ""
        }
    );
    let mut times = Vec::new();
    let mut stages: Vec<Vec<f64>> = vec![Vec::new(); Stage::ALL.len()];
    for i in 0..a.warmup + a.runs {
        let t = Instant::now();
        let out = if a.profile {
            let (out, st) = net.forward_profiled(input.clone());
            if i >= a.warmup {
                for (k, (_, d)) in st.iter().enumerate() {
                    stages[k].push(d.as_secs_f64() * 1e3);
                }
            }
            out
        } else {
            net.forward(input.clone())
        };
        // Reading the outputs back makes sure the work is done.
        let _ = out.lanes.assoc_logits.into_data();
        let _ = out.objects.boxes.into_data();
        if i >= a.warmup {
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    let (median, min) = (median_of(&times), min(&times));
    crate::outln!(
        "ours:    median {median:.1} ms over {} runs (min {min:.1} ms, {} warm-up)",
        a.runs,
        a.warmup
    );
    let mut stage_json = serde_json::Map::new();
    if a.profile {
        let total: f64 = stages.iter().map(|s| median_of(s)).sum();
        for (stage, t) in Stage::ALL.iter().zip(&stages) {
            let m = median_of(t);
            crate::outln!(
                "  {:<10} {m:8.1} ms  {:5.1}%",
                stage.name(),
                100.0 * m / total.max(1e-9)
            );
            stage_json.insert(stage.name().to_owned(), json!(m));
        }
    }
    let parity = match a.against {
        Some(spec) => Some(parity(&net, &input, spec, a.tolerance)?),
        None => None,
    };
    let mut report = json!({
        "model": name,
        "input": [batch, 3, h, w],
        "threads": threads,
        "fold_bn": a.fold_bn,
        "fused_attention": !a.unfused_attention,
        "device": backend,
        "ours": {"engine": format!("burn-{}", a.device), "median_ms": median, "min_ms": min, "times_ms": times,
                 "stages_median_ms": stage_json},
    });
    if let Some(p) = parity {
        report["parity"] = p;
    }
    if let Some(py) = &a.torch_python {
        let dir = export_dir.as_deref().unwrap_or(Path::new("."));
        let torch = run_reference(
            py,
            &a.torch_script,
            "bench",
            dir,
            threads,
            &[
                "--runs".into(),
                a.runs.to_string(),
                "--warmup".into(),
                a.warmup.to_string(),
            ],
        )?;
        let t_med = torch["median_ms"].as_f64().unwrap_or(f64::NAN);
        crate::outln!(
            "pytorch: median {t_med:.1} ms over {} runs (min {:.1} ms; torch {}, {} threads)",
            a.runs,
            torch["min_ms"].as_f64().unwrap_or(f64::NAN),
            torch["torch"].as_str().unwrap_or("?"),
            torch["threads"]
        );
        crate::outln!("ratio ours / pytorch: {:.2}", median / t_med);
        report["pytorch"] = torch;
        report["ratio"] = json!(median / t_med);
    }
    if let Some(out) = &a.json {
        write_report(out, &report)?;
    }
    Ok(())
}

/// `--against`: `net` and `input` moved to `spec`'s device, run there, and compared with
/// the outputs here; an error when an output is further off than `tolerance` (relative to
/// its largest entry).
fn parity(net: &Stsu, input: &StsuInput, spec: DeviceSpec, tolerance: f32) -> Result<Value> {
    let other = spec.device()?;
    let here = net.forward(input.clone());
    let there = net
        .clone()
        .to_device(&other)
        .forward(input.to_device(&other));
    let diffs = here.differences(there);
    let worst = diffs
        .iter()
        .map(OutputDifference::relative)
        .fold(0f32, |m, r| {
            if m.is_nan() || r.is_nan() {
                f32::NAN
            } else {
                m.max(r)
            }
        });
    crate::outln!(
        "against {} ({}): worst relative difference {worst:.2e} (tolerance {tolerance:.0e})",
        spec,
        model::device::describe(&other)
    );
    for d in &diffs {
        crate::outln!(
            "  {:<20} off by {:.2e} (largest {:.3})",
            d.name,
            d.max_abs,
            d.scale
        );
    }
    let report = json!({"against": spec, "tolerance": tolerance, "worst_relative": worst,
                        "outputs": diffs});
    // NaN (an output that is not finite on one side) fails too.
    if worst.is_nan() || worst > tolerance {
        bail!(
            "the outputs on {spec} differ by {worst:.2e} relative, more than --tolerance {tolerance:.0e}"
        );
    }
    Ok(report)
}

/// `RAYON_NUM_THREADS` when it is a positive number.
pub(crate) fn rayon_threads() -> Option<usize> {
    std::env::var(RAYON_THREADS)
        .ok()
        .and_then(|v| v.trim().parse().ok())
        .filter(|&n| n > 0)
}

/// Runs this same command again with `RAYON_NUM_THREADS=threads` (burn's pool reads it
/// once, at its first use).
pub(crate) fn rerun_with_threads(threads: usize) -> Result<()> {
    rerun_with_env(RAYON_THREADS, &threads.to_string())
}

/// Runs this same command again with the environment variable `var` set to `value`, and
/// fails when it fails.
pub(crate) fn rerun_with_env(var: &str, value: &str) -> Result<()> {
    let exe = std::env::current_exe().context("locating the bevgraph binary")?;
    let status = Command::new(&exe)
        .args(std::env::args_os().skip(1))
        .env(var, value)
        .status()
        .with_context(|| format!("running {}", exe.display()))?;
    if !status.success() {
        bail!("the command with {var}={value} failed ({status})");
    }
    Ok(())
}

/// A seeded random batch at the config's input size, nuScenes CAM_FRONT cameras,
/// right-hand traffic.
fn bench_input(cfg: &StsuConfig, batch: usize, device: &Device) -> StsuInput {
    let [h, w] = cfg.input_size;
    let images = Tensor::<4>::random([batch, 3, h, w], Distribution::Uniform(0.0, 1.0), device);
    let (camera, height) = crate::predict_cmd::NUSCENES_FRONT;
    let cams = vec![
        SampleCamera {
            camera,
            height,
            left_hand_traffic: false,
        };
        batch
    ];
    StsuInput::new(images, &cams)
}

/// Runs `python script command dir [args] --threads N --json dir/pytorch.json` (the PyTorch
/// reference, bench/stsu_torch.py) and returns the JSON report it wrote.
pub(crate) fn run_reference(
    python: &Path,
    script: &Path,
    command: &str,
    dir: &Path,
    threads: usize,
    args: &[String],
) -> Result<Value> {
    if !script.is_file() {
        bail!(
            "{}: the PyTorch reference script is missing (run from the repository root, or give --torch-script)",
            script.display()
        );
    }
    let json_path = dir.join("pytorch.json");
    let out = Command::new(python)
        .arg(script)
        .arg(command)
        .arg(dir)
        .args(["--threads", &threads.to_string()])
        .args(args)
        .arg("--json")
        .arg(&json_path)
        .env("OMP_NUM_THREADS", threads.to_string())
        .output()
        .with_context(|| format!("running {}", python.display()))?;
    if !out.status.success() {
        bail!(
            "the PyTorch reference failed ({}):\n{}{}",
            out.status,
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let text = std::fs::read_to_string(&json_path)
        .with_context(|| format!("{}: the reference wrote no report", json_path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not JSON", json_path.display()))
}

/// Writes a benchmark's JSON report to `out` (atomically, creating its directory).
pub(crate) fn write_report(out: &Path, report: &Value) -> Result<()> {
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("{}: cannot create", parent.display()))?;
    }
    let text = serde_json::to_string_pretty(report)?;
    scene::write_bytes_atomic(out, text.as_bytes())
        .with_context(|| format!("writing {}", out.display()))
}

fn file_name(s: &str) -> String {
    Path::new(s)
        .file_name()
        .map_or_else(|| s.to_owned(), |n| n.to_string_lossy().into_owned())
}

pub(crate) fn median_of(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    match s.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => s[n / 2],
        n => (s[n / 2 - 1] + s[n / 2]) / 2.0,
    }
}

pub(crate) fn min(v: &[f64]) -> f64 {
    v.iter().copied().fold(f64::INFINITY, f64::min)
}
