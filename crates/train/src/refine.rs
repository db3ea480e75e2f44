//! The refine stage (docs/model.md §1, the paper's "we train the refinement net independently using
//! the cross-entropy loss, not backpropagating through the rest of the network"): a trained
//! main network, frozen, feeds [`model::refine::RefineNet`], which alone is optimised.
//!
//! ```text
//! bevgraph train --stage refine --config configs/refine/synth-tiny.toml --data DIR --out RUN
//!
//! RUN/train.json, RUN/best|last      the main run (read only: train.json for the data
//!                                    checks and the loader, the checkpoint `checkpoint`)
//! RUN/refine/train.json              the resolved RefineTrainConfig
//! RUN/refine/log.jsonl               one line per step: loss, gradient norm, timings
//! RUN/refine/last/refine.{json,bpk}  the refinement net (model::refine::save), with the
//!                                    optimizer state and the step (swapped in whole,
//!                                    as the main run's checkpoints: `--resume` goes on)
//! ```
//!
//! # What is frozen, and how
//!
//! The main network is loaded on the **plain** (non-autodiff) device and run under
//! `valid()` ([`refine_loss`] calls it whatever device the network is on): its outputs and
//! feature maps carry no autodiff graph, the rendered boxes are host data, and the warped
//! maps are moved to the autodiff device as leaves. No gradient can reach its weights; the
//! test `gradients_do_not_reach_the_main_network` checks it on a main network built on the
//! autodiff device.
//!
//! # Loss
//!
//! Per cell of the 196 x 200 grid, the label is the class of the ground-truth box covering
//! it (boxes rasterised exactly as the evaluation does, [`geom::box_cells`];
//! where boxes of two classes overlap the lower class index wins, as the reference code's
//! argmax over its stacked class masks), else the background (index `C`). The loss is the
//! class-weighted cross-entropy over the **visible** cells (the dataset's visibility mask;
//! all cells when a sample has none): `sum w_y · nll / sum w_y` over those cells, as
//! PyTorch's weighted mean. (The reference code divides the masked sum by every cell of the
//! grid instead; that only rescales the loss by the visible fraction.) The class weights
//! are data: `[class_weights]` in the config by class name, `background` for the last;
//! absent names weigh 1. `configs/refine/*.toml` carry the reference code's
//! (car 3, truck 5, bus 7, pedestrian / motorcycle / bicycle 25, background 1).
//!
//! # Choices
//!
//! - The stage is `bevgraph train --stage refine` with its own small config, not a section
//!   of the main config: the main run stays as it was, and a refinement net can be trained
//!   (again) on any finished run.
//! - No augmentation: the forward-motion shift would move the boxes but not the
//!   visibility mask.
//! - The learning rate is constant (`optimizer.lr`; `optimizer.backbone_lr` is not used:
//!   the refinement net has no backbone), with AdamW and global-norm clipping as the main
//!   stage ([`crate::trainer::optimizer`], [`crate::trainer::clip_global_norm`]).
//! - Boxes are rendered from the estimates scoring `>= min_score`, in training as at
//!   inference (the reference code renders its Hungarian-matched estimates in training).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use burn::tensor::activation::log_softmax;
use dataset::Dataset;
use geom::{BevBox, Mask, Roi};
use model::refine::{RefineConfig, RefineInput, RefineNet};
use model::{DeviceSpec, Stsu};
use scene::{ClassList, Scene};
use serde::{Deserialize, Serialize};

use crate::config::{AugmentConfig, ConfigError, LoaderConfig, OptimizerConfig, TrainConfig};
use crate::loader::{HostBatch, Loader};
use crate::run::{LAST, RunDir, RunError, TrainState};
use crate::trainer::{TrainError, clip_global_norm, optimizer, train_split};

/// The sub-directory of a run that the refine stage writes.
pub const REFINE_DIR: &str = "refine";
/// The key of the background class in `[class_weights]`.
pub const BACKGROUND: &str = "background";

/// Why the refine stage stopped.
#[derive(Debug, thiserror::Error)]
pub enum RefineError {
    /// The refine config or the main run's `train.json`.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The dataset, the data checks or the loader.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// The refine run directory.
    #[error(transparent)]
    Run(#[from] RunError),
    /// The main network's checkpoint.
    #[error(transparent)]
    Checkpoint(#[from] model::checkpoint::CheckpointError),
    /// A visibility mask.
    #[error(transparent)]
    Data(#[from] dataset::DataError),
    /// The refine settings do not fit the main network.
    #[error("refine config {}: {message}", path.display())]
    Invalid {
        /// The refine config file (or the run's checkpoint).
        path: PathBuf,
        /// What does not fit.
        message: String,
    },
    /// The run already holds a refine stage.
    #[error(
        "{}: already holds a refine stage (train.json exists): --resume continues it; move it away to train another",
        dir.display()
    )]
    Exists {
        /// The refine directory.
        dir: PathBuf,
    },
    /// The NaN guard.
    #[error(
        "refine step {step}: the {term} is {value}; training stopped (lower optimizer.lr; the last refine checkpoint is intact)"
    )]
    NonFinite {
        /// The step (0-based).
        step: u64,
        /// `loss` or `gradient norm`.
        term: &'static str,
        /// Its value.
        value: f64,
    },
}

/// The refine stage's settings (`configs/refine/NAME.toml`; every key optional).
///
/// ```toml
/// checkpoint = "best"      # the main network: RUN/best or RUN/last
/// seed = 0
/// batch_size = 1
/// steps = 2000
/// checkpoint_every = 500   # RUN/refine/last (0: only at the end)
/// hidden = 256             # the refinement net's width (reference: 256)
/// coords = true            # coordinate channels (reference: yes)
/// box_shortcut = true      # the full-resolution box path (ours)
/// min_score = 0.3          # boxes rendered from this object score
/// device = "auto"          # cpu | wgpu | cuda | cuda:N (model::device; train --device)
/// [class_weights]          # by class name; background = the last class; absent: 1
/// car = 3.0
/// [optimizer]              # lr, weight_decay, clip_norm, betas, epsilon
/// [loader]                 # threads, prefetch
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefineTrainConfig {
    /// The main run's checkpoint to freeze (`best` or `last`).
    pub checkpoint: String,
    /// Seed of the refinement net's weights and the data order.
    pub seed: u64,
    /// Samples per step.
    pub batch_size: usize,
    /// Optimizer steps.
    pub steps: u64,
    /// Save `RUN/refine/last` every this many steps (0: only at the end).
    pub checkpoint_every: u64,
    /// [`RefineConfig::hidden`].
    pub hidden: usize,
    /// [`RefineConfig::coords`].
    pub coords: bool,
    /// [`RefineConfig::box_shortcut`].
    pub box_shortcut: bool,
    /// [`RefineConfig::min_score`].
    pub min_score: f64,
    /// Cross-entropy weight per class name ([`BACKGROUND`] for the background).
    pub class_weights: BTreeMap<String, f64>,
    /// At the end, score raw boxes and refined map ([`evaluate_refine`], protocol
    /// `stsu-v1`) on at most this many val samples (0: no evaluation).
    pub eval_limit: usize,
    /// AdamW and clipping (`backbone_lr` unused).
    pub optimizer: OptimizerConfig,
    /// The data loader.
    pub loader: LoaderConfig,
    /// Where the stage trains (see [`model::device`]).
    pub device: DeviceSpec,
}

impl Default for RefineTrainConfig {
    fn default() -> Self {
        RefineTrainConfig {
            checkpoint: crate::run::BEST.to_owned(),
            seed: 0,
            batch_size: 1,
            steps: 1000,
            checkpoint_every: 0,
            hidden: 256,
            coords: true,
            box_shortcut: true,
            min_score: 0.3,
            class_weights: BTreeMap::new(),
            eval_limit: 100,
            optimizer: OptimizerConfig::default(),
            loader: LoaderConfig::default(),
            device: DeviceSpec::Auto,
        }
    }
}

impl RefineTrainConfig {
    /// Reads a TOML file (or the JSON a refine run saves: any other extension).
    ///
    /// # Errors
    /// [`ConfigError`] naming the file and the key (unknown keys included).
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Read {
            path: path.to_path_buf(),
            error,
        })?;
        let parse = |message: String| ConfigError::Parse {
            path: path.to_path_buf(),
            message,
        };
        let cfg: Self = if path.extension().is_some_and(|e| e == "toml") {
            toml::from_str(&text).map_err(|e| parse(e.to_string()))?
        } else {
            scene::json::from_str(&text).map_err(|e| parse(e.to_string()))?
        };
        cfg.validate()
            .map_err(|(key, message)| ConfigError::Invalid {
                path: path.to_path_buf(),
                key,
                message,
            })?;
        Ok(cfg)
    }

    /// Checks the ranges; `Err((key, message))`.
    fn validate(&self) -> Result<(), (String, String)> {
        let err = |k: &str, m: String| Err((k.to_owned(), m));
        if self.batch_size == 0 || self.steps == 0 || self.hidden == 0 {
            return err(
                "batch_size",
                format!(
                    "batch_size, steps and hidden must be at least 1, got {}, {}, {}",
                    self.batch_size, self.steps, self.hidden
                ),
            );
        }
        if !(0.0..=1.0).contains(&self.min_score) {
            return err(
                "min_score",
                format!("must be in [0, 1], got {}", self.min_score),
            );
        }
        self.optimizer.validate()?;
        for (name, &w) in &self.class_weights {
            if !(w.is_finite() && w >= 0.0) {
                return err(
                    &format!("class_weights.{name}"),
                    format!("must be a finite number >= 0, got {w}"),
                );
            }
        }
        if self.loader.threads == 0 || self.loader.prefetch == 0 {
            return err("loader", "threads and prefetch must be at least 1".into());
        }
        Ok(())
    }

    /// The cross-entropy weight of each of the `C + 1` classes of `classes` (the background
    /// last); absent names weigh 1.
    ///
    /// # Errors
    /// `Err(message)` naming a key that is neither a class nor [`BACKGROUND`], or weights
    /// that are all zero.
    pub fn weights(&self, classes: &ClassList) -> Result<Vec<f32>, String> {
        let names = classes.names();
        if let Some(unknown) = self
            .class_weights
            .keys()
            .find(|k| k.as_str() != BACKGROUND && !names.contains(k))
        {
            return Err(format!(
                "class_weights.{unknown}: not a class of the model (classes: {}; and {BACKGROUND})",
                names.join(", ")
            ));
        }
        let w: Vec<f32> = names
            .iter()
            .map(String::as_str)
            .chain([BACKGROUND])
            .map(|n| self.class_weights.get(n).copied().unwrap_or(1.0) as f32)
            .collect();
        if w.iter().all(|&v| v == 0.0) {
            return Err("class_weights: every weight is 0".into());
        }
        Ok(w)
    }

    /// The refinement net of this stage for the main network `model`.
    pub fn refine_config(&self, model: &model::StsuConfig) -> RefineConfig {
        RefineConfig::for_model(model)
            .with_hidden(self.hidden)
            .with_coords(self.coords)
            .with_box_shortcut(self.box_shortcut)
            .with_min_score(self.min_score)
    }
}

/// The semantic label of every cell of the `roi` grid (row-major): the index in `classes`
/// of the ground-truth object covering it (the lowest index where several do), else
/// `classes.len()` (the background). Objects of other classes are left out.
pub fn semantic_labels(scene: &Scene, classes: &ClassList, roi: &Roi) -> Vec<u32> {
    let (rows, cols) = (roi.rows(), roi.cols());
    let background = classes.len() as u32;
    let mut labels = vec![background; rows * cols];
    for o in &scene.objects {
        let Some(class) = classes.names().iter().position(|c| *c == o.class) else {
            continue;
        };
        let class = class as u32;
        let cells = geom::box_cells(&BevBox::new(o.center, o.length, o.width, o.yaw), roi);
        for (r, c0, c1) in cells.iter() {
            let row = r as usize * cols;
            for l in &mut labels[row + c0 as usize..=row + c1 as usize] {
                *l = (*l).min(class);
            }
        }
    }
    labels
}

/// The targets of one batch on the host: labels and per-cell weights, `[B, R, K]`.
#[derive(Clone, Debug, PartialEq)]
pub struct RefineTargets {
    /// The batch size.
    pub batch: usize,
    /// The grid `[R, K]`.
    pub grid: [usize; 2],
    /// The label of every cell ([`semantic_labels`]).
    pub labels: Vec<u32>,
    /// The class weight of the cell's label where the cell is visible, else 0.
    pub weights: Vec<f32>,
}

impl RefineTargets {
    /// The targets of `scenes` with their visibility masks (`None`: every cell visible).
    ///
    /// # Panics
    /// If `class_weights` does not hold `classes.len() + 1` weights, or a mask is not of
    /// the `roi` grid's size.
    pub fn new(
        scenes: &[(&Scene, Option<&Mask>)],
        classes: &ClassList,
        roi: &Roi,
        class_weights: &[f32],
    ) -> Self {
        assert_eq!(
            class_weights.len(),
            classes.len() + 1,
            "C + 1 class weights"
        );
        let grid = [roi.rows(), roi.cols()];
        let mut t = RefineTargets {
            batch: scenes.len(),
            grid,
            labels: Vec::with_capacity(scenes.len() * grid[0] * grid[1]),
            weights: Vec::with_capacity(scenes.len() * grid[0] * grid[1]),
        };
        for (scene, mask) in scenes {
            let labels = semantic_labels(scene, classes, roi);
            if let Some(m) = mask {
                assert_eq!(
                    [m.rows(), m.cols()],
                    grid,
                    "visibility mask of the grid's size"
                );
            }
            for (i, &l) in labels.iter().enumerate() {
                let visible = mask.is_none_or(|m| m.get(i / grid[1], i % grid[1]));
                t.weights.push(if visible {
                    class_weights[l as usize]
                } else {
                    0.0
                });
            }
            t.labels.extend(labels);
        }
        t
    }

    /// The labels and weights as tensors `[B, R, K]` on `device`.
    pub fn to_tensors(&self, device: &Device) -> (Tensor<3, Int>, Tensor<3>) {
        let shape = [self.batch, self.grid[0], self.grid[1]];
        let labels: Vec<i64> = self.labels.iter().map(|&l| i64::from(l)).collect();
        (
            Tensor::from_data(TensorData::new(labels, shape), device),
            Tensor::from_data(TensorData::new(self.weights.clone(), shape), device),
        )
    }
}

/// The weighted cross-entropy `sum w · nll / sum w` over every cell (`nll = -log
/// softmax(logits)[label]`); 0 when every weight is 0.
///
/// # Shapes
/// - `logits`: `[B, C + 1, R, K]`; `labels`, `weights`: `[B, R, K]`
/// - returns `[1]`
pub fn weighted_cross_entropy(
    logits: Tensor<4>,
    labels: Tensor<3, Int>,
    weights: Tensor<3>,
) -> Tensor<1> {
    let logp = log_softmax(logits, 1);
    let nll = -logp
        .gather(1, labels.unsqueeze_dim::<4>(1))
        .squeeze_dim::<3>(1);
    let total = weights.clone().sum().clamp_min(1e-12);
    (nll * weights).sum() / total
}

/// The refine loss of one batch: `main` (frozen: run under `valid()` on the plain device)
/// gives the object estimates and feature maps, [`RefineInput::new`] renders and warps
/// them, `net` (on its own, autodiff, device) predicts, and [`weighted_cross_entropy`]
/// scores it against `targets`.
pub fn refine_loss(
    main: &Stsu,
    net: &RefineNet,
    cfg: &RefineConfig,
    batch: &HostBatch,
    targets: &RefineTargets,
) -> Tensor<1> {
    let device = net.pred.weight.val().device();
    let frozen = main.valid();
    let plain = device.clone().inner();
    let input = batch.to_input(&plain);
    let (out, maps) = frozen.forward_with_features(input.clone());
    let refine_in = RefineInput::new(cfg, &out.objects, &maps, &input).to_device(&device);
    let logits = net.forward(refine_in);
    let (labels, weights) = targets.to_tensors(&device);
    weighted_cross_entropy(logits, labels, weights)
}

/// One step's log line.
#[derive(Clone, Debug, Serialize)]
pub struct RefineStepRecord {
    /// Always `"refine_step"`.
    pub kind: &'static str,
    /// The step (0-based).
    pub step: u64,
    /// The loss before the update.
    pub loss: f64,
    /// The global gradient norm before clipping.
    pub grad_norm: f64,
    /// The learning rate.
    pub lr: f64,
    /// Seconds of this step (loading wait included).
    pub step_s: f64,
    /// Seconds the step waited for its batch.
    pub wait_s: f64,
}

/// What a finished refine stage reports.
#[derive(Clone, Debug)]
pub struct RefineSummary {
    /// The step this call started at (0, or the resumed checkpoint's).
    pub first_step: u64,
    /// Steps done in all (the stage's step count).
    pub steps: u64,
    /// The last step's loss (of this call's steps).
    pub last_loss: Option<f64>,
    /// Mean samples per second of this call's steps.
    pub samples_per_s: f64,
    /// The refinement net's checkpoint (`RUN/refine/last`).
    pub checkpoint: PathBuf,
    /// The final evaluation on the val split (`None` when there is none or
    /// `eval_limit` is 0).
    pub eval: Option<RefineEval>,
}

/// Trains a refinement net on the frozen main network of the run `run_dir` (see the
/// [module docs](self)): `RUN/<cfg.checkpoint>` is frozen, `RUN/train.json` gives the data
/// checks and the loader, and `RUN/refine/` receives the config, the log and the
/// checkpoint. `config_path` names the refine config in errors. `on_step` sees every
/// step's record.
///
/// With `resume` the stage continues from `RUN/refine/last` (the net, the optimizer state,
/// the step; the data order is a function of the seed and the step), exactly as if it had
/// not stopped; `cfg` should then be the stage's own `RUN/refine/train.json` (the caller
/// may change the number of steps). A stage resumed at or past its last step only
/// evaluates.
///
/// # Errors
/// [`RefineError`]: the configs, the dataset, the main checkpoint, the refine directory
/// (which must not hold a refine run yet, or must hold one to resume), the NaN guard.
pub fn train_refine(
    cfg: &RefineTrainConfig,
    config_path: &Path,
    data_dir: &Path,
    run_dir: &Path,
    resume: bool,
    on_step: &mut dyn FnMut(&RefineStepRecord),
) -> Result<RefineSummary, RefineError> {
    let ds = Arc::new(Dataset::open(data_dir).map_err(TrainError::from)?);
    let mut main_cfg = TrainConfig::load(&run_dir.join(crate::run::CONFIG_FILE))?;
    main_cfg.batch_size = cfg.batch_size;
    main_cfg.seed = cfg.seed;
    main_cfg.loader = cfg.loader.clone();
    main_cfg.augment = AugmentConfig {
        probability: 0.0,
        ..AugmentConfig::default()
    };
    let (train_idx, settings) = train_split(&main_cfg, &ds, data_dir)?;

    let device = cfg.device.device().map_err(TrainError::from)?;
    let ad = device.clone().autodiff();
    let checkpoint = run_dir.join(&cfg.checkpoint);
    let (main, model_cfg) = model::checkpoint::load(&checkpoint, &device)?;
    let main = main.fold_batch_norm();
    let invalid = |message: String| RefineError::Invalid {
        path: config_path.to_path_buf(),
        message,
    };
    let classes = model_cfg.class_list().map_err(|e| invalid(e.to_string()))?;
    let class_weights = cfg.weights(&classes).map_err(invalid)?;
    let refine_cfg = cfg.refine_config(&model_cfg);
    refine_cfg.validate().map_err(|e| invalid(e.to_string()))?;
    let roi = refine_cfg.roi();

    let refine_dir = run_dir.join(REFINE_DIR);
    if !resume && refine_dir.join(crate::run::CONFIG_FILE).exists() {
        return Err(RefineError::Exists { dir: refine_dir });
    }
    let mut run = RunDir::open(&refine_dir, resume)?;
    let mut optim = optimizer(&cfg.optimizer);
    let last = run.path(LAST);
    let (mut net, mut state) = if resume {
        let (state, resumed) = run.resume_last(optim)?;
        optim = resumed;
        let (net, _) = model::refine::load(&last, &ad).map_err(RunError::from)?;
        (net, state)
    } else {
        ad.seed(cfg.seed);
        (refine_cfg.init(&ad), TrainState::default())
    };
    run.save_config(&serde_json::to_string_pretty(cfg).unwrap_or_default())?;
    let save = |run: &RunDir,
                net: &RefineNet,
                optim: &ModuleOptimizer,
                state: &TrainState|
     -> Result<(), RefineError> {
        let _ = net.valid(); // merges pending batch-norm statistics: see RunDir::save_checkpoint
        let write = |dir: &Path| model::refine::save(dir, net, &refine_cfg).map_err(Into::into);
        Ok(run.save_checkpoint_with(LAST, write, Some(optim), state)?)
    };

    let first = state.step;
    run.log(crate::trainer::start_record(first, cfg.device, &device));
    let mut loader = Loader::start(ds.clone(), Arc::new(train_idx), settings, first, cfg.steps);
    let (t_run, mut last_flush) = (Instant::now(), Instant::now());
    let (mut samples, mut last_loss) = (0u64, None);
    while state.step < cfg.steps {
        let step = state.step;
        let t0 = Instant::now();
        let Some(batch) = loader.next_batch() else {
            break;
        };
        let batch = batch.map_err(TrainError::from)?;
        let wait_s = t0.elapsed().as_secs_f64();
        let masks = batch
            .indices
            .iter()
            .map(|&i| ds.load_mask(&ds.samples[i]))
            .collect::<Result<Vec<_>, _>>()?;
        let scenes: Vec<(&Scene, Option<&Mask>)> = batch
            .indices
            .iter()
            .zip(&masks)
            .map(|(&i, m)| (&ds.samples[i].scene, m.as_ref()))
            .collect();
        let targets = RefineTargets::new(&scenes, &classes, &roi, &class_weights);
        let loss = refine_loss(&main, &net, &refine_cfg, &batch, &targets);
        let value = f64::from(loss.clone().into_scalar::<f32>());
        let non_finite = |term, value| RefineError::NonFinite { step, term, value };
        if !value.is_finite() {
            return Err(non_finite("loss", value));
        }
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        let (grads, grad_norm) = clip_global_norm(&net, grads, cfg.optimizer.clip_norm);
        if !grad_norm.is_finite() {
            return Err(non_finite("gradient norm", grad_norm));
        }
        net = optim.step(cfg.optimizer.lr, net, grads);
        state.step += 1;
        state.samples_seen += batch.len() as u64;
        samples += batch.len() as u64;
        last_loss = Some(value);
        let record = RefineStepRecord {
            kind: "refine_step",
            step,
            loss: value,
            grad_norm,
            lr: cfg.optimizer.lr,
            step_s: t0.elapsed().as_secs_f64(),
            wait_s,
        };
        run.log(serde_json::to_string(&record).unwrap_or_default());
        on_step(&record);
        let done = state.step == cfg.steps;
        if done || (cfg.checkpoint_every > 0 && state.step % cfg.checkpoint_every == 0) {
            run.flush_log()?;
            save(&run, &net, &optim, &state)?;
            last_flush = Instant::now();
        } else if last_flush.elapsed().as_secs_f64() > 5.0 {
            run.flush_log()?;
            last_flush = Instant::now();
        }
    }
    let samples_per_s = samples as f64 / t_run.elapsed().as_secs_f64().max(1e-9);
    let val: Vec<usize> = (0..ds.samples.len())
        .filter(|&i| ds.samples[i].split == main_cfg.val_split)
        .take(cfg.eval_limit)
        .collect();
    let eval = if val.is_empty() {
        None
    } else {
        let protocol = eval::protocol::Protocol::stsu_v1();
        let e = evaluate_refine(&main, &model_cfg, &net, &refine_cfg, &ds, &val, &protocol)?;
        run.log(serde_json::to_string(&e).unwrap_or_default());
        Some(e)
    };
    run.flush_log()?;
    Ok(RefineSummary {
        first_step: first,
        steps: state.step,
        last_loss,
        samples_per_s,
        checkpoint: last,
        eval,
    })
}

/// Object IoU per class of the raw boxes and of the refined map on some samples.
#[derive(Clone, Debug, Serialize)]
pub struct RefineEval {
    /// Always `"refine_eval"`.
    pub kind: &'static str,
    /// Samples scored.
    pub samples: usize,
    /// The protocol's scored classes.
    pub classes: Vec<String>,
    /// The raw boxes (the evaluation's own object IoU, score `>=` the protocol's threshold).
    pub raw_iou: Vec<f64>,
    /// Mean of `raw_iou`.
    pub raw_miou: f64,
    /// The refined map, a cell being class `c` where its probability is `>` the protocol's
    /// `refine_thresholds[c]` (0.5 for a class without one), as the reference code scores it
    /// (`eval::objects::RefinedAccumulator`, on the map quantised as `bevgraph predict`
    /// writes it, so that `bevgraph eval` gives the same numbers).
    pub refined_iou: Vec<f64>,
    /// Mean of `refined_iou`.
    pub refined_miou: f64,
    /// The refined map's argmax (the reference code's second variant).
    pub argmax_iou: Vec<f64>,
    /// Mean of `argmax_iou`.
    pub argmax_miou: f64,
}

/// Scores the raw boxes of `main` and the refined map of `net` on the dataset samples
/// `indices` (no augmentation) with the object part of `protocol`.
///
/// # Errors
/// [`RefineError`] for an unreadable image or mask, or a protocol without objects.
pub fn evaluate_refine(
    main: &Stsu,
    model_cfg: &model::StsuConfig,
    net: &RefineNet,
    cfg: &RefineConfig,
    ds: &Dataset,
    indices: &[usize],
    protocol: &eval::protocol::Protocol,
) -> Result<RefineEval, RefineError> {
    let invalid = |message: String| RefineError::Invalid {
        path: PathBuf::from(protocol.name.clone()),
        message,
    };
    let objects = protocol
        .objects
        .as_ref()
        .ok_or_else(|| invalid("the protocol scores no objects".into()))?;
    let classes = &objects.classes;
    let model_classes = &model_cfg.classes;
    let post = model_cfg
        .postprocess()
        .map_err(|e| invalid(e.to_string()))?;
    let roi = cfg.roi();
    let plane = roi.rows() * roi.cols();
    let frozen = main.valid();
    let refine = net.valid();
    let device = frozen.input_proj.weight.val().device();
    let mut raw = eval::objects::ObjectAccumulator::new(objects);
    let mut thresholded = eval::objects::RefinedAccumulator::new(objects);
    let mut argmax = eval::objects::CellCounts::new(classes.len());
    for &i in indices {
        let record = &ds.samples[i];
        let s = crate::loader::prepare_sample(ds, record, model_cfg.input_size, 0.0)
            .map_err(TrainError::from)?;
        let [h, w] = model_cfg.input_size;
        let images = Tensor::<4>::from_data(TensorData::new(s.pixels, [1, 3, h, w]), &device);
        let input = model::StsuInput::new(images, &[s.camera]);
        let (out, maps) = frozen.forward_with_features(input.clone());
        let pred = post.forward(&out, &[record.token.as_str()]);
        let mask = ds.load_mask(record)?;
        let sample = eval::input::object_sample(&roi, objects, &record.scene, pred.first(), mask);
        raw.add(&sample);
        let probs = refine.probabilities(RefineInput::new(cfg, &out.objects, &maps, &input));
        let probs: Vec<f32> = probs
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .unwrap_or_default();
        let c1 = model_classes.len() + 1;
        // The thresholded map exactly as `bevgraph eval` scores the written PNGs.
        let map = scene::SemanticMap::from_probabilities(
            model_classes.clone(),
            &probs[..(c1 - 1) * plane],
        )
        .map_err(|e| invalid(e.to_string()))?;
        thresholded.add(&sample, Some(&map));
        let best: Vec<usize> = (0..plane)
            .map(|cell| {
                (0..c1)
                    .max_by(|&a, &b| probs[a * plane + cell].total_cmp(&probs[b * plane + cell]))
                    .unwrap_or(c1 - 1)
            })
            .collect();
        for (c, name) in classes.iter().enumerate() {
            let k = model_classes.iter().position(|n| n == name);
            argmax.add_dense(c, &sample, |cell| Some(best[cell]) == k);
        }
    }
    let m = raw.finish();
    let refined = thresholded.finish();
    let (refined_iou, refined_miou) = (refined.iou, refined.miou);
    let (argmax_iou, argmax_miou) = argmax.iou(objects.epsilon);
    Ok(RefineEval {
        kind: "refine_eval",
        samples: indices.len(),
        classes: classes.clone(),
        raw_iou: m.iou,
        raw_miou: m.miou,
        refined_iou,
        refined_miou,
        argmax_iou,
        argmax_miou,
    })
}
