//! The training loop (docs/model.md §2): AdamW with a lower backbone learning rate, global-norm
//! gradient clipping, the [`crate::schedule`], the multi-threaded [`crate::loader`], a NaN
//! guard, a JSON-lines log, periodic validation with the `stsu-v1` metrics, and `best` /
//! `last` checkpoints that a resumed run continues from exactly ([`crate::run`]).
//!
//! # Determinism
//!
//! Everything random is a function of the seed and the step: the initial weights (the
//! device seeded once before the model is built), the batches ([`crate::loader`]) and the
//! dropout masks (the device re-seeded at every step). A resumed run therefore computes the
//! same steps as an uninterrupted one, up to the determinism of the backend's kernels.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::lr_scheduler::module_lr_scheduler::ModuleLrScheduler;
use burn::module::{Module, ModuleVisitor, Param, ParamGroup};
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use dataset::{Dataset, Split};
use geom::Mask;
use model::Stsu;
use scene::Scene;
use serde::Serialize;

use crate::config::{OptimizerConfig, TrainConfig};
use crate::criterion::{LossValues, SetCriterion};
use crate::loader::{HostBatch, Loader, LoaderError, LoaderSettings, prepare_sample};
use crate::matcher::HungarianMatcher;
use crate::run::{BEST, LAST, RunDir, RunError, TrainState};

/// Why training stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The dataset cannot be opened.
    #[error(transparent)]
    Data(#[from] dataset::DataError),
    /// The config's device cannot be opened by this build.
    #[error(transparent)]
    Device(#[from] model::DeviceError),
    /// The dataset does not fit the model.
    #[error("{}: {message}", path.display())]
    Mismatch {
        /// The dataset directory.
        path: PathBuf,
        /// What does not fit.
        message: String,
    },
    /// The pretrained weights are missing.
    #[error(
        "pretrained backbone weights {} not found: run scripts/fetch-weights.sh (it writes .cache/weights/), or set `pretrained = \"none\"` in the config to train from scratch",
        path.display()
    )]
    MissingWeights {
        /// The expected file.
        path: PathBuf,
    },
    /// The pretrained weights do not load.
    #[error(transparent)]
    Pretrained(#[from] model::pretrained::PretrainedError),
    /// The checkpoint of `init` does not load, or is not the config's network.
    #[error("init checkpoint {}: {message}", path.display())]
    Init {
        /// The checkpoint directory.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A sample cannot be loaded.
    #[error(transparent)]
    Loader(#[from] LoaderError),
    /// The run directory or a checkpoint.
    #[error(transparent)]
    Run(#[from] RunError),
    /// The NaN guard.
    #[error(
        "step {step}: the {term} is {value}; training stopped (lower optimizer.lr or raise optimizer.clip_norm; the last checkpoint is intact)"
    )]
    NonFinite {
        /// The step (0-based).
        step: u64,
        /// Which quantity: a loss term (`loss lane_class`, ...) or `gradient norm`.
        term: String,
        /// Its value.
        value: f64,
    },
    /// A data-parallel worker's thread pool could not be started.
    #[error("cannot start the training workers' threads (set workers = 1 in the config): {0}")]
    Workers(String),
    /// The evaluation failed.
    #[error("validation at step {step}: {message}")]
    Eval {
        /// The step.
        step: u64,
        /// The evaluator's message.
        message: String,
    },
}

/// Options of one run that are not part of the config.
#[derive(Clone, Debug, Default)]
pub struct TrainOptions {
    /// The run directory.
    pub run_dir: PathBuf,
    /// Continue from `RUN/last`.
    pub resume: bool,
    /// Stop once this many steps are done (saving `last` first), as an interruption
    /// would; the schedule still spans the whole run. `None`: train to the end.
    pub stop_at: Option<u64>,
}

/// One step's log line.
#[derive(Clone, Debug, Serialize)]
pub struct StepRecord {
    /// Always `"step"`.
    pub kind: &'static str,
    /// The step (0-based).
    pub step: u64,
    /// The learning rate of the transformer and heads.
    pub lr: f64,
    /// The learning rate of the backbone.
    pub backbone_lr: f64,
    /// The global gradient norm before clipping.
    pub grad_norm: f64,
    /// Samples per second of this step (loading wait included).
    pub samples_per_s: f64,
    /// Seconds of this step.
    pub step_s: f64,
    /// Seconds the step waited for its batch.
    pub wait_s: f64,
    /// The loss terms.
    pub loss: LossValues,
}

/// One evaluation's log line.
#[derive(Clone, Debug, Serialize)]
pub struct EvalRecord {
    /// Always `"eval"`.
    pub kind: &'static str,
    /// Steps done when it ran.
    pub step: u64,
    /// Validation samples.
    pub samples: usize,
    /// Seconds it took.
    pub seconds: f64,
    /// M-F (0 when the val split has no lanes).
    pub m_f: f64,
    /// The detection ratio.
    pub detection: f64,
    /// C-IoU.
    pub c_iou: f64,
    /// Object mIoU.
    pub miou: f64,
    /// Whether this is the best M-F so far (saved as `best`).
    pub best: bool,
    /// The full `stsu-v1` report.
    pub report: serde_json::Value,
}

/// What the caller sees while training runs (the CLI draws a progress bar).
pub trait Observer {
    /// Training starts at `first` of `total` steps.
    fn start(&mut self, _first: u64, _total: u64) {}
    /// A step finished.
    fn step(&mut self, _record: &StepRecord) {}
    /// A validation finished.
    fn eval(&mut self, _record: &EvalRecord) {}
    /// A checkpoint was saved (`last` or `best`) after `step` steps.
    fn checkpoint(&mut self, _name: &str, _step: u64) {}
}

/// An [`Observer`] that ignores everything.
pub struct Silent;
impl Observer for Silent {}

/// What a finished run reports.
#[derive(Clone, Debug)]
pub struct TrainSummary {
    /// Steps done in total.
    pub steps: u64,
    /// The step it started at (0, or the resumed step).
    pub first_step: u64,
    /// The last step's losses.
    pub last_loss: Option<LossValues>,
    /// The best M-F and its step.
    pub best: Option<(f64, u64)>,
    /// Mean samples per second over the steps of this invocation.
    pub samples_per_s: f64,
}

/// Global-norm gradient clipping (as `torch.nn.utils.clip_grad_norm_`): the L2 norm over
/// every gradient of `module`; when above `max_norm` (> 0) every gradient is scaled by
/// `max_norm / (norm + 1e-6)`. Returns the gradients and the norm before clipping.
pub fn clip_global_norm<M: Module>(
    module: &M,
    mut grads: GradientsParams,
    max_norm: f64,
) -> (GradientsParams, f64) {
    struct SquaredNorm<'a> {
        grads: &'a GradientsParams,
        sum: Option<Tensor<1>>,
    }
    impl ModuleVisitor for SquaredNorm<'_> {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.get::<D>(p.id) {
                let s = g.square().sum();
                self.sum = Some(match self.sum.take() {
                    Some(acc) => acc + s,
                    None => s,
                });
            }
        }
    }
    struct Scale<'a> {
        grads: &'a mut GradientsParams,
        factor: f32,
    }
    impl ModuleVisitor for Scale<'_> {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.remove::<D>(p.id) {
                self.grads.register(p.id, g * self.factor);
            }
        }
    }
    let mut v = SquaredNorm {
        grads: &grads,
        sum: None,
    };
    module.visit(&mut v);
    let norm = v
        .sum
        .map_or(0.0, |s| f64::from(s.sqrt().into_scalar::<f32>()));
    if max_norm > 0.0 && norm > max_norm && norm.is_finite() {
        let factor = (max_norm / (norm + 1e-6)) as f32;
        module.visit(&mut Scale {
            grads: &mut grads,
            factor,
        });
    }
    (grads, norm)
}

/// AdamW of `o` (clipping is done by [`clip_global_norm`], not by the optimizer).
pub fn optimizer(o: &OptimizerConfig) -> ModuleOptimizer {
    AdamWConfig::new()
        .with_beta_1(o.beta1 as f32)
        .with_beta_2(o.beta2 as f32)
        .with_epsilon(o.epsilon as f32)
        .with_weight_decay(o.weight_decay as f32)
        .init()
}

/// The per-group learning rates of one step: `lr` for everything, `backbone_lr` for the
/// parameters under `backbone`.
fn learning_rates(
    lr: f64,
    backbone_lr: f64,
) -> burn::lr_scheduler::module_lr_scheduler::ModuleLearningRate {
    ModuleLrScheduler::new(lr)
        .with_group(ParamGroup::from_predicate("backbone."), backbone_lr)
        .step()
}

/// A seed for `(seed, step)`.
fn step_seed(seed: u64, step: u64) -> u64 {
    let mut r = geom::Rng::new(seed ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    r.next_u64()
}

/// The validation samples, prepared once.
struct ValSet {
    pixels: Vec<Vec<f32>>,
    cameras: Vec<model::SampleCamera>,
    gt: Vec<Scene>,
    masks: Vec<Option<Mask>>,
}

impl ValSet {
    /// At most `cfg.eval_limit` samples (0: all) of `cfg.val_split`, at the model's input
    /// size.
    fn load(ds: &Dataset, cfg: &TrainConfig) -> Result<Self, TrainError> {
        let mut v = ValSet {
            pixels: Vec::new(),
            cameras: Vec::new(),
            gt: Vec::new(),
            masks: Vec::new(),
        };
        let limit = if cfg.eval_limit == 0 {
            usize::MAX
        } else {
            cfg.eval_limit
        };
        for r in ds
            .samples
            .iter()
            .filter(|r| r.split == cfg.val_split)
            .take(limit)
        {
            let s = prepare_sample(ds, r, cfg.model.input_size, 0.0)?;
            v.pixels.push(s.pixels);
            v.cameras.push(s.camera);
            v.masks.push(ds.load_mask(r)?);
            let mut gt = r.scene.clone();
            gt.visibility = None;
            v.gt.push(gt);
        }
        Ok(v)
    }
}

/// The train split of `ds` (opened from `data_dir`) and the loader settings of `cfg`, once
/// the dataset is checked to fit the model: the same classes, the same number of control
/// points, a non-empty train split.
///
/// # Errors
/// [`TrainError::Mismatch`] naming `data_dir`.
pub fn train_split(
    cfg: &TrainConfig,
    ds: &Dataset,
    data_dir: &Path,
) -> Result<(Vec<usize>, LoaderSettings), TrainError> {
    let mismatch = |message: String| TrainError::Mismatch {
        path: data_dir.to_path_buf(),
        message,
    };
    let classes = cfg
        .model
        .class_list()
        .map_err(|e| mismatch(e.to_string()))?;
    if ds.classes.names() != classes.names() {
        return Err(mismatch(format!(
            "the dataset has the classes {:?}, the model {:?}; set model.classes in the config",
            ds.classes.names(),
            classes.names()
        )));
    }
    let num_control = cfg.model.lane_head.num_control_points;
    if ds.meta.bezier.control_points != num_control {
        return Err(mismatch(format!(
            "the dataset's lanes have {} control points, the model predicts {num_control}",
            ds.meta.bezier.control_points
        )));
    }
    let train_idx: Vec<usize> = (0..ds.samples.len())
        .filter(|&i| ds.samples[i].split == cfg.train_split)
        .collect();
    if train_idx.is_empty() {
        return Err(mismatch(format!(
            "no samples in the {} split (the dataset's splits: {}); choose the samples to train on with train_split in the config or --train-split",
            cfg.train_split.name(),
            split_counts(ds)
        )));
    }
    let settings = LoaderSettings {
        input_size: cfg.model.input_size,
        batch_size: cfg.batch_size,
        seed: cfg.seed,
        threads: cfg.loader.threads,
        prefetch: cfg.loader.prefetch,
        augment: cfg.augment.clone(),
        classes,
        num_control,
    };
    Ok((train_idx, settings))
}

/// The log line of a run's start or resume: `{"kind": "start", "step", "device" (as
/// configured), "backend" (what it opened, [`model::device::describe`])}`.
pub(crate) fn start_record(step: u64, spec: model::DeviceSpec, device: &Device) -> String {
    serde_json::json!({
        "kind": "start",
        "step": step,
        "device": spec,
        "backend": model::device::describe(device),
    })
    .to_string()
}

/// `train 120, val 30`: how many samples each split of `ds` holds (the empty ones left out).
fn split_counts(ds: &Dataset) -> String {
    let counts: Vec<String> = [Split::Train, Split::Val, Split::Unassigned]
        .into_iter()
        .map(|split| {
            (
                split,
                ds.samples.iter().filter(|r| r.split == split).count(),
            )
        })
        .filter(|&(_, n)| n > 0)
        .map(|(split, n)| format!("{} {n}", split.name()))
        .collect();
    if counts.is_empty() {
        "none".into()
    } else {
        counts.join(", ")
    }
}

/// Trains `cfg` on the dataset in `data_dir` into `opts.run_dir` (see the module doc).
/// With `opts.resume` the run continues from `RUN/last` (its optimizer state, step and
/// best score); `cfg` should then be the run's own `train.json` (the caller may change the
/// number of steps).
///
/// # Errors
/// [`TrainError`]: the dataset, the weights, a sample, the run directory, the NaN guard.
pub fn train(
    cfg: &TrainConfig,
    data_dir: &Path,
    opts: &TrainOptions,
    observer: &mut dyn Observer,
) -> Result<TrainSummary, TrainError> {
    let ds = Arc::new(Dataset::open(data_dir)?);
    let (train_idx, settings) = train_split(cfg, &ds, data_dir)?;
    let total = cfg.duration.steps(train_idx.len(), cfg.batch_size);

    let mut run = RunDir::open(&opts.run_dir, opts.resume)?;
    let device = cfg.device.device()?;
    let ad = device.clone().autodiff();
    let mut optim = optimizer(&cfg.optimizer);
    let (mut model, mut state) = if opts.resume {
        let (state, resumed) = run.resume_last(optim)?;
        optim = resumed;
        let (model, _) = model::checkpoint::load(&run.path(LAST), &ad).map_err(RunError::from)?;
        (model, state)
    } else {
        ad.seed(cfg.seed);
        let mut model = match &cfg.init {
            Some(dir) => {
                let (model, config) =
                    model::checkpoint::load(dir, &ad).map_err(|e| TrainError::Init {
                        path: dir.clone(),
                        message: e.to_string(),
                    })?;
                let json = burn::config::config_to_json;
                if json(&config) != json(&cfg.model) {
                    return Err(TrainError::Init {
                        path: dir.clone(),
                        message: "its network (config.json) is not the config's [model]: leave [model] out to train the checkpoint's own".into(),
                    });
                }
                model
            }
            None => cfg.model.init(&ad),
        };
        if let Some(p) = &cfg.pretrained {
            if !p.is_file() {
                return Err(TrainError::MissingWeights { path: p.clone() });
            }
            model::pretrained::load_backbone(&mut model, p)?;
        }
        (model, TrainState::default())
    };
    // Not part of the checkpoint: a resumed run freezes the same layers again.
    model.backbone = model
        .backbone
        .freeze_leading(cfg.optimizer.frozen_backbone_layers);
    run.save_config(&cfg.to_json())?;

    let stepper = Stepper::new(cfg, ad.clone(), total)?;
    // Validation runs every `eval_every` steps and at the end, when there is a val split.
    let val = Some(ValSet::load(&ds, cfg)?).filter(|v| !v.gt.is_empty());
    let first = state.step;
    // Which device this piece of the run trains on (a resumed run may move).
    run.log(start_record(first, cfg.device, &device));
    observer.start(first, total);
    let mut loader = Loader::start(ds.clone(), Arc::new(train_idx), settings, first, total);
    let mut last_loss = None;
    let mut last_flush = Instant::now();
    let t_run = Instant::now();
    let mut trained = 0u64;
    // A resumed run already at its `stop_at` trains nothing.
    while state.step < total && opts.stop_at.is_none_or(|s| state.step < s) {
        let step = state.step;
        let t0 = Instant::now();
        let batch = match loader.next_batch() {
            Some(b) => b?,
            None => break,
        };
        let wait_s = t0.elapsed().as_secs_f64();
        let (next, done_step) = stepper.step(model, &mut optim, &batch, step)?;
        model = next;
        let StepOutcome {
            loss: values,
            grad_norm,
            lr,
            backbone_lr,
        } = done_step;
        state.step += 1;
        state.samples_seen += batch.len() as u64;
        trained += 1;
        let step_s = t0.elapsed().as_secs_f64();
        let record = StepRecord {
            kind: "step",
            step,
            lr,
            backbone_lr,
            grad_norm,
            samples_per_s: batch.len() as f64 / step_s.max(1e-9),
            step_s,
            wait_s,
            loss: values,
        };
        run.log(serde_json::to_string(&record).unwrap_or_default());
        observer.step(&record);
        last_loss = Some(values);

        let done = state.step == total;
        let eval_now = done || (cfg.eval_every > 0 && state.step % cfg.eval_every == 0);
        if let (true, Some(v)) = (eval_now, &val) {
            let rec = evaluate(&model, cfg, v, &device, &mut state)?;
            run.log(serde_json::to_string(&rec).unwrap_or_default());
            if rec.best {
                run.save_checkpoint(BEST, &model, &cfg.model, None, &state)?;
                observer.checkpoint(BEST, state.step);
            }
            observer.eval(&rec);
        }
        let stop = opts.stop_at.is_some_and(|s| state.step >= s);
        if done || stop || (cfg.checkpoint_every > 0 && state.step % cfg.checkpoint_every == 0) {
            // The log first: it never runs ahead of a checkpoint that a resume would redo.
            run.flush_log()?;
            run.save_checkpoint(LAST, &model, &cfg.model, Some(&optim), &state)?;
            observer.checkpoint(LAST, state.step);
            last_flush = Instant::now();
        } else if last_flush.elapsed().as_secs_f64() > 5.0 {
            run.flush_log()?;
            last_flush = Instant::now();
        }
        if stop {
            break;
        }
    }
    run.flush_log()?;
    let secs = t_run.elapsed().as_secs_f64();
    Ok(TrainSummary {
        steps: state.step,
        first_step: first,
        last_loss,
        best: state.best,
        samples_per_s: (trained * cfg.batch_size as u64) as f64 / secs.max(1e-9),
    })
}

/// What one optimisation step reports.
#[derive(Clone, Copy, Debug)]
pub struct StepOutcome {
    /// The loss terms (before the update).
    pub loss: LossValues,
    /// The global gradient norm before clipping.
    pub grad_norm: f64,
    /// The learning rate of the transformer and heads.
    pub lr: f64,
    /// The learning rate of the backbone.
    pub backbone_lr: f64,
}

/// The optimisation step of a run (docs/model.md §2), shared by [`train`] and `bevgraph bench
/// train` (which times it against the PyTorch reference).
///
/// With [`TrainConfig::workers`] > 1 the step is data-parallel on the CPU: the batch is cut
/// into shards ([`HostBatch::shards`]), worker `k` forwards and backwards shard `k` on a
/// replica of the model (the same parameters as fresh autodiff leaves, so each shard has
/// its own graph) in its own thread pool, and the gradients are summed. Every shard's
/// loss divides by the whole batch's [`Normalizers`], so the sum is the batch's loss and
/// its gradient (but for the batch norms, which see their shard). One worker per core
/// scales better than one pass on all cores: much of a step (small kernels, the autodiff
/// bookkeeping, matching) runs on one thread.
pub struct Stepper<'a> {
    cfg: &'a TrainConfig,
    criterion: SetCriterion,
    device: Device,
    total: u64,
    /// One pool per worker (none with one worker: the step runs on the caller's pool).
    /// They live as long as the stepper, so each worker keeps its thread, which is what
    /// burn's batch-norm running statistics (one slot per thread, averaged) rely on.
    pools: Vec<rayon::ThreadPool>,
}

impl<'a> Stepper<'a> {
    /// The step of `cfg` for a run of `total` steps (the schedule's length) on the autodiff
    /// `device` that the model lives on. The workers' pools share the threads of the
    /// current rayon pool (`RAYON_NUM_THREADS`, or one per core): at least one each.
    ///
    /// # Errors
    /// [`TrainError::Workers`] when a worker thread cannot be started.
    pub fn new(cfg: &'a TrainConfig, device: Device, total: u64) -> Result<Self, TrainError> {
        let criterion = SetCriterion::new(
            HungarianMatcher::new(cfg.matcher.clone()),
            cfg.loss.clone(),
            cfg.model.aux_loss,
        );
        let workers = cfg.workers.max(1);
        let pools = if workers == 1 {
            Vec::new()
        } else {
            let threads = (rayon::current_num_threads() / workers).max(1);
            (0..workers)
                .map(|k| {
                    rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .thread_name(move |i| format!("train-worker-{k}.{i}"))
                        .build()
                        .map_err(|e| TrainError::Workers(e.to_string()))
                })
                .collect::<Result<_, _>>()?
        };
        Ok(Stepper {
            cfg,
            criterion,
            device,
            total,
            pools,
        })
    }

    /// The scheduled learning rates of `step`: the transformer and heads', the backbone's.
    pub fn learning_rates(&self, step: u64) -> (f64, f64) {
        let factor = self.cfg.schedule.factor(step, self.total);
        (
            self.cfg.optimizer.lr * factor,
            self.cfg.optimizer.backbone_lr * factor,
        )
    }

    /// Step `step` on `batch`: the dropout seed of the step, forward, matching and loss
    /// (by the workers, see the type's doc), the NaN guard, backward, global-norm clipping,
    /// the scheduled learning rates and the AdamW update. Returns the updated model.
    ///
    /// # Errors
    /// [`TrainError::NonFinite`] for a non-finite loss term or gradient norm.
    pub fn step(
        &self,
        model: Stsu,
        optim: &mut ModuleOptimizer,
        batch: &HostBatch,
        step: u64,
    ) -> Result<(Stsu, StepOutcome), TrainError> {
        let cfg = self.cfg;
        self.device.seed(step_seed(cfg.seed, step));
        let (loss, grads) = self.gradients(&model, batch);
        guard(step, &loss)?;
        let (grads, grad_norm) = clip_global_norm(&model, grads, cfg.optimizer.clip_norm);
        if !grad_norm.is_finite() {
            return Err(TrainError::NonFinite {
                step,
                term: "gradient norm".into(),
                value: grad_norm,
            });
        }
        let (lr, backbone_lr) = self.learning_rates(step);
        let model = optim.step(learning_rates(lr, backbone_lr), model, grads);
        Ok((
            model,
            StepOutcome {
                loss,
                grad_norm,
                lr,
                backbone_lr,
            },
        ))
    }

    /// The loss of `batch` and its gradients with respect to `model`'s parameters: one
    /// pass, or the workers' shards summed.
    pub fn gradients(&self, model: &Stsu, batch: &HostBatch) -> (LossValues, GradientsParams) {
        // One pass over `shard` of `batch` (the loss normalised by the whole batch).
        let pass = |model: &Stsu, shard: &HostBatch| {
            let output = model.forward(shard.to_input(&self.device));
            let norms = self.criterion.normalizers(&output, &batch.targets);
            let (terms, _) = self
                .criterion
                .forward_normalized(&output, &shard.targets, &norms);
            let grads = GradientsParams::from_grads(terms.total.backward(), model);
            (terms.values(), grads)
        };
        let shards = batch.shards(self.pools.len());
        if shards.len() < 2 {
            return pass(model, batch);
        }
        // Worker 0 steps the model itself, the others replicas (`fork`: the same values as
        // new leaves on the same device, so the autodiff graphs stay apart).
        let replicas: Vec<Stsu> = (1..shards.len())
            .map(|_| model.clone().fork(&self.device))
            .collect();
        let pass = &pass;
        let mut results = std::thread::scope(|scope| {
            let others: Vec<_> = replicas
                .into_iter()
                .zip(&shards[1..])
                .zip(&self.pools[1..])
                .map(|((replica, shard), pool)| {
                    scope.spawn(move || pool.install(|| pass(&replica, shard)))
                })
                .collect();
            let first = self.pools[0].install(|| pass(model, &shards[0]));
            let mut all = vec![first];
            for worker in others {
                all.push(
                    worker
                        .join()
                        .unwrap_or_else(|p| std::panic::resume_unwind(p)),
                );
            }
            all
        })
        .into_iter();
        let (mut loss, mut grads) = results
            .next()
            .unwrap_or_else(|| unreachable!("at least two shards"));
        for (l, g) in results {
            loss = loss + l;
            grads = add_gradients(model, grads, g);
        }
        (loss, grads)
    }
}

/// `a + b` per parameter of `module` (a parameter in only one of them keeps its gradient).
fn add_gradients<M: Module>(module: &M, a: GradientsParams, b: GradientsParams) -> GradientsParams {
    struct Sum {
        a: GradientsParams,
        b: GradientsParams,
    }
    impl ModuleVisitor for Sum {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            if let Some(g) = self.b.remove::<D>(p.id) {
                let sum = match self.a.remove::<D>(p.id) {
                    Some(a) => a + g,
                    None => g,
                };
                self.a.register(p.id, sum);
            }
        }
    }
    let mut sum = Sum { a, b };
    module.visit(&mut sum);
    sum.a
}

/// The NaN guard: the first non-finite loss term.
fn guard(step: u64, v: &LossValues) -> Result<(), TrainError> {
    for (name, value) in [
        ("lane_class", v.lane_class),
        ("lane_control", v.lane_control),
        ("association", v.association),
        ("lane_endpoints", v.lane_endpoints),
        ("object_class", v.object_class),
        ("object_center", v.object_center),
        ("object_size", v.object_size),
        ("object_angle", v.object_angle),
        ("aux_total", v.aux_total),
        ("total", v.total),
    ] {
        if !value.is_finite() {
            return Err(TrainError::NonFinite {
                step,
                term: format!("loss {name}"),
                value,
            });
        }
    }
    Ok(())
}

/// Validation: the model (without autodiff, dropout off) on the val set, post-processed
/// and scored with `stsu-v1`; updates `state.best`.
fn evaluate(
    model: &Stsu,
    cfg: &TrainConfig,
    val: &ValSet,
    device: &Device,
    state: &mut TrainState,
) -> Result<EvalRecord, TrainError> {
    let t0 = Instant::now();
    let step = state.step;
    let eval_err = |message: String| TrainError::Eval { step, message };
    let net = model.valid();
    let post = cfg
        .model
        .postprocess()
        .map_err(|e| eval_err(e.to_string()))?;
    let [h, w] = cfg.model.input_size;
    let mut pred = Vec::with_capacity(val.gt.len());
    let n = val.gt.len();
    let mut start = 0;
    while start < n {
        let end = (start + cfg.batch_size).min(n);
        let pixels: Vec<f32> = val.pixels[start..end].concat();
        let images =
            Tensor::<4>::from_data(TensorData::new(pixels, [end - start, 3, h, w]), device);
        let out = net.forward(model::StsuInput::new(images, &val.cameras[start..end]));
        let tokens: Vec<&str> = val.gt[start..end]
            .iter()
            .map(|s| s.token.as_str())
            .collect();
        pred.extend(post.forward(&out, &tokens));
        start = end;
    }
    let report = eval::evaluate(
        &val.gt,
        &pred,
        &val.masks,
        &eval::Protocol::stsu_v1(),
        &eval::EvalOptions::default(),
    )
    .map_err(|e| eval_err(e.to_string()))?;
    let m_f = report.lanes.as_ref().map_or(0.0, |l| l.m_f);
    let best = state.best.is_none_or(|(b, _)| m_f > b);
    if best {
        state.best = Some((m_f, step));
    }
    Ok(EvalRecord {
        kind: "eval",
        step,
        samples: n,
        seconds: t0.elapsed().as_secs_f64(),
        m_f,
        detection: report.lanes.as_ref().map_or(0.0, |l| l.detection),
        c_iou: report.connectivity.as_ref().map_or(0.0, |c| c.iou),
        miou: report.objects.as_ref().map_or(0.0, |o| o.miou),
        best,
        report: serde_json::to_value(&report).unwrap_or_default(),
    })
}
