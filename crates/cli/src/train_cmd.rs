//! `bevgraph train`: trains a model on a dataset directory into a run directory
//! (crate `train`), with a progress bar and a line per validation.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use train::config::{DEFAULT_PRETRAINED, Duration, TrainConfig};
use train::trainer::{EvalRecord, Observer, StepRecord, TrainOptions};

pub const EXAMPLES: &str = "\
Examples:
  bevgraph synth --out data/synth --samples 3000 --seed 7
  scripts/fetch-weights.sh
  bevgraph train --config configs/train/synth-small.toml --data data/synth --out runs/small
  bevgraph train --data data/synth --out runs/small --resume            # after a stop or kill
  bevgraph train --data data/synth --out runs/small --resume --steps 3000   # train longer
  bevgraph train --data data/synth --out runs/small --resume --stop-at 1000 # one piece of it
  bevgraph train --config configs/train/nuscenes-large.toml --data data/nusc --out runs/nusc --device cuda
  bevgraph train --config configs/train/synth-small.toml --data mine --out runs/mine --train-split unassigned
  bevgraph predict --checkpoint runs/small/best --dataset data/synth --out pred.jsonl
  bevgraph train --stage refine --config configs/refine/default.toml --data data/synth --out runs/small

RUN/train.json is the resolved config, RUN/log.jsonl has one line per step (loss terms,
learning rates, gradient norm, samples/s) and per validation (the stsu-v1 metrics),
RUN/last is the latest checkpoint (with the optimizer state, for --resume) and RUN/best
the one with the best validation M-F; both load in `bevgraph predict --checkpoint`.
--stage refine then trains the refinement net on the frozen RUN/best (configs/refine/*.toml)
into RUN/refine/ (train.json, log.jsonl, last/); with --resume it continues the stage.
A checkpoint is replaced as a whole: a run killed at any moment resumes from its last
checkpoint. The pretrained MobileNetV2 weights are read from
.cache/weights/mobilenet_v2-b0353104.pth (scripts/fetch-weights.sh; the directory can be
changed with BEVGRAPH_WEIGHTS_DIR).";

/// Arguments of `bevgraph train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// The training config (configs/train/NAME.toml). With --resume the run's own
    /// RUN/train.json is used instead.
    #[arg(long, value_name = "FILE", required_unless_present = "resume")]
    pub config: Option<PathBuf>,
    /// The dataset directory (`bevgraph synth` or `bevgraph prepare` output).
    #[arg(long, value_name = "DIR")]
    pub data: PathBuf,
    /// The run directory (created; must not hold a run unless --resume).
    #[arg(long, value_name = "RUN")]
    pub out: PathBuf,
    /// Continue the run in --out from RUN/last (weights, optimizer state, step, data order).
    #[arg(long)]
    pub resume: bool,
    /// Data loader threads (overrides the config's loader.threads; 0: all cores).
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// Data-parallel workers (overrides the config's workers: each step's batch is cut into
    /// N shards trained at the same time, one per share of the cores; 1 on a GPU).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub workers: Option<u64>,
    /// Train for this many steps in total (overrides the config's steps / epochs).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub steps: Option<u64>,
    /// Stop after this step (counted from the run's start), writing RUN/last, while the
    /// schedule still runs to the full number of steps: train a long run in pieces, then
    /// continue it with --resume (another --stop-at, or none to finish it).
    #[arg(long, value_name = "STEP", value_parser = clap::value_parser!(u64).range(1..))]
    pub stop_at: Option<u64>,
    /// Where to train: auto (burn's choice: CUDA, then wgpu, then the CPU, of those built
    /// in), cpu, wgpu, cuda or cuda:N; overrides the config's device (wgpu and cuda need
    /// bevgraph built with `--features wgpu` / `--features cuda`).
    #[arg(long, value_name = "DEVICE")]
    pub device: Option<model::DeviceSpec>,
    /// The samples to train on: train, val or unassigned (overrides the config's
    /// train_split; a dataset of one's own whose scenes are in no split prepares as
    /// unassigned).
    #[arg(long, value_name = "SPLIT")]
    pub train_split: Option<dataset::Split>,
    /// The samples to validate on (overrides the config's val_split; a split with no
    /// samples: no validation).
    #[arg(long, value_name = "SPLIT")]
    pub val_split: Option<dataset::Split>,
    /// `main` trains the network; `refine` trains the refinement net on the frozen network
    /// of the finished run in --out (--config is then a configs/refine/*.toml; it writes
    /// RUN/refine/).
    #[arg(long, value_enum, default_value = "main")]
    pub stage: TrainStage,
}

/// What `bevgraph train` trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TrainStage {
    /// The network of the paper.
    Main,
    /// The refinement net (`train::refine`), the network frozen.
    Refine,
}

/// `--stage refine`: trains RUN/refine/ on the frozen RUN/<checkpoint> (`--resume`:
/// continues it from RUN/refine/last with its own RUN/refine/train.json).
fn run_refine(a: &TrainArgs) -> Result<()> {
    let refine_dir = a.out.join(train::refine::REFINE_DIR);
    let path = if a.resume {
        if a.config.is_some() {
            eprintln!(
                "note: resuming with {} (the stage's resolved config); --config is not read",
                refine_dir.join(train::run::CONFIG_FILE).display()
            );
        }
        refine_dir.join(train::run::CONFIG_FILE)
    } else {
        a.config.clone().context("--config is required")?
    };
    let mut cfg = train::refine::RefineTrainConfig::load(&path)
        .with_context(|| format!("reading the refine config {}", path.display()))?;
    if let Some(n) = a.steps {
        cfg.steps = n;
    }
    if let Some(t) = a.threads {
        cfg.loader.threads = crate::resolve_threads(t);
    }
    if let Some(d) = a.device {
        cfg.device = d;
    }
    if a.train_split.is_some() || a.val_split.is_some() {
        anyhow::bail!(
            "--train-split and --val-split are the main run's (RUN/train.json): the refine stage trains and scores on its splits"
        );
    }
    if let (true, Some(name)) = (a.resume, burn_device_rerun(cfg.device)) {
        return crate::bench_model::rerun_with_env("BURN_DEVICE", name);
    }
    let resume = a.resume && restart_unless_checkpointed(&refine_dir)?;
    let summary = train::refine::train_refine(&cfg, &path, &a.data, &a.out, resume, &mut |r| {
        if r.step.is_multiple_of(10) {
            crate::outln!(
                "refine step {} loss {:.4} |g| {:.3} ({:.2} s)",
                r.step,
                r.loss,
                r.grad_norm,
                r.step_s
            );
        }
    })
    .with_context(|| format!("training the refinement net of {}", a.out.display()))?;
    crate::outln!(
        "trained the refinement net, steps {}..{} ({:.2} samples/s, last loss {:.4}) into {}",
        summary.first_step,
        summary.steps,
        summary.samples_per_s,
        summary.last_loss.unwrap_or(f64::NAN),
        summary.checkpoint.display()
    );
    if let Some(e) = &summary.eval {
        let row = |v: &[f64]| {
            v.iter()
                .map(|x| format!("{x:.4}"))
                .collect::<Vec<_>>()
                .join(" ")
        };
        crate::outln!(
            "object IoU on {} val samples ({}):\n  raw boxes   mIoU {:.4}  {}\n  refined     mIoU {:.4}  {}\n  refined argmax mIoU {:.4}  {}",
            e.samples,
            e.classes.join(" "),
            e.raw_miou,
            row(&e.raw_iou),
            e.refined_miou,
            row(&e.refined_iou),
            e.argmax_miou,
            row(&e.argmax_iou)
        );
    }
    Ok(())
}

/// For `--resume` of the run (or refine stage) in `dir`: whether it has a checkpoint to
/// resume from. A run killed before its first checkpoint holds its train.json (and maybe
/// the log of its first steps) but no `last`: resuming it is starting it again from step 0
/// with its own config (read before this), so its log and train.json are removed and
/// `false` returned (a resume drops the log lines after its checkpoint: here every one).
fn restart_unless_checkpointed(dir: &Path) -> Result<bool> {
    if train::run::has_last_checkpoint(dir) {
        return Ok(true);
    }
    crate::outln!(
        "{} has no checkpoint yet: starting it again from step 0",
        dir.display()
    );
    for name in [train::run::LOG_FILE, train::run::CONFIG_FILE] {
        let p = dir.join(name);
        if p.exists() {
            std::fs::remove_file(&p)
                .with_context(|| format!("{}: cannot remove it to restart", p.display()))?;
        }
    }
    Ok(false)
}

/// For a resume on `device`: `Some(name)` when this process must run again with
/// `BURN_DEVICE=name` ([`model::DeviceSpec::burn_device_name`]: burn loads the optimizer
/// state on its default device first), i.e. when the build's default device is another one
/// and `BURN_DEVICE` does not already say it.
fn burn_device_rerun(device: model::DeviceSpec) -> Option<&'static str> {
    let name = device.burn_device_name()?;
    let wanted = device.device().ok()?;
    let default_differs = burn::prelude::Device::default() != wanted;
    let unset = std::env::var("BURN_DEVICE").map_or(true, |v| !v.eq_ignore_ascii_case(name));
    (default_differs && unset).then_some(name)
}

/// Runs the training.
pub fn run(a: &TrainArgs) -> Result<()> {
    if a.stage == TrainStage::Refine {
        return run_refine(a);
    }
    let config_path = if a.resume {
        if a.config.is_some() {
            eprintln!(
                "note: resuming with {} (the run's resolved config); --config is not read",
                a.out.join(train::run::CONFIG_FILE).display()
            );
        }
        a.out.join(train::run::CONFIG_FILE)
    } else {
        a.config.clone().context("--config is required")?
    };
    let mut cfg = TrainConfig::load(&config_path)
        .with_context(|| format!("reading the training config {}", config_path.display()))?;
    if let Some(n) = a.steps {
        cfg.duration = Duration::Steps(n);
    }
    if let Some(t) = a.threads {
        cfg.loader.threads = crate::resolve_threads(t);
    }
    if let Some(n) = a.workers {
        cfg.set_workers(n as usize)
            .map_err(|m| anyhow::anyhow!("--workers {n} for {}: {m}", config_path.display()))?;
    }
    if let Some(d) = a.device {
        cfg.device = d;
    }
    cfg.set_splits(a.train_split, a.val_split)
        .map_err(|m| anyhow::anyhow!("--val-split for {}: {m}", config_path.display()))?;
    let default_weights = cfg.pretrained.as_deref() == Some(Path::new(DEFAULT_PRETRAINED));
    if let (false, true, Some(dir)) = (
        a.resume,
        default_weights,
        std::env::var_os("BEVGRAPH_WEIGHTS_DIR"),
    ) {
        cfg.pretrained = Some(PathBuf::from(dir).join(model::pretrained::MOBILENET_V2_FILE));
    }
    if let (true, Some(name)) = (a.resume, burn_device_rerun(cfg.device)) {
        return crate::bench_model::rerun_with_env("BURN_DEVICE", name);
    }
    let resume = a.resume && restart_unless_checkpointed(&a.out)?;
    let opts = TrainOptions {
        run_dir: a.out.clone(),
        resume,
        stop_at: a.stop_at,
    };
    let mut progress = Progress::new();
    let result = train::trainer::train(&cfg, &a.data, &opts, &mut progress);
    progress.bar.finish_and_clear();
    let summary = result.with_context(|| format!("training into {}", a.out.display()))?;
    let best = summary
        .best
        .map_or("no validation".to_owned(), |(m_f, step)| {
            format!("best M-F {m_f:.4} at step {step}")
        });
    crate::outln!(
        "trained steps {}..{} into {} ({:.2} samples/s); {best}; checkpoints {} and {}",
        summary.first_step,
        summary.steps,
        a.out.display(),
        summary.samples_per_s,
        a.out.join(train::run::LAST).display(),
        a.out.join(train::run::BEST).display(),
    );
    if a.stop_at.is_some_and(|s| summary.steps >= s) {
        crate::outln!(
            "stopped at step {} (--stop-at): continue with --resume",
            summary.steps
        );
    }
    Ok(())
}

/// The progress bar (hidden when stderr is not a terminal, then a line every 10 steps).
struct Progress {
    bar: ProgressBar,
    terminal: bool,
    /// Running means of the loss terms (exponential, 0.9).
    running: Option<[f64; 4]>,
}

impl Progress {
    fn new() -> Self {
        let terminal = std::io::stderr().is_terminal();
        let bar = ProgressBar::with_draw_target(
            Some(0),
            if terminal {
                ProgressDrawTarget::stderr()
            } else {
                ProgressDrawTarget::hidden()
            },
        );
        bar.set_style(
            ProgressStyle::with_template("{spinner} train [{bar:25}] {pos}/{len} eta {eta} {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        Progress {
            bar,
            terminal,
            running: None,
        }
    }
}

impl Observer for Progress {
    fn start(&mut self, first: u64, total: u64) {
        self.bar.set_length(total);
        self.bar.set_position(first);
        if first > 0 {
            crate::outln!("resuming at step {first} of {total}");
        }
    }

    fn step(&mut self, r: &StepRecord) {
        let l = &r.loss;
        let now = [l.total, l.lane_class, l.lane_control, l.association];
        let run = match self.running {
            Some(prev) => std::array::from_fn(|i| 0.9 * prev[i] + 0.1 * now[i]),
            None => now,
        };
        self.running = Some(run);
        let msg = format!(
            "loss {:.3} (cls {:.3} ctl {:.3} assoc {:.3}) |g| {:.2} {:.1} samples/s",
            run[0], run[1], run[2], run[3], r.grad_norm, r.samples_per_s
        );
        self.bar.set_position(r.step + 1);
        if self.terminal {
            self.bar.set_message(msg);
        } else if r.step.is_multiple_of(10) {
            crate::outln!("step {} {msg}", r.step);
        }
    }

    fn eval(&mut self, r: &EvalRecord) {
        self.bar.suspend(|| {
            crate::outln!(
                "eval at step {}: M-F {:.4} detection {:.4} C-IoU {:.4} mIoU {:.4} ({} samples, {:.1} s){}",
                r.step,
                r.m_f,
                r.detection,
                r.c_iou,
                r.miou,
                r.samples,
                r.seconds,
                if r.best { ", best so far" } else { "" }
            );
        });
    }
}
