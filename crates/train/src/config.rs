//! [`TrainConfig`]: everything a training run needs besides the data, read from a TOML
//! preset (`configs/train/NAME.toml`) or from the resolved JSON a run saves
//! (`RUN/train.json`).
//!
//! ```toml
//! seed = 7
//! batch_size = 8
//! workers = 2                 # data-parallel shards of each batch (CPU cores; default 1)
//! steps = 1200                # or: epochs = 3.0 (of the train split)
//! eval_every = 200            # validation on the val split (0: only at the end)
//! checkpoint_every = 100      # RUN/last (0: only at the end)
//! eval_limit = 300            # validate on at most this many val samples (0: all)
//! pretrained = ".cache/weights/mobilenet_v2-b0353104.pth"   # or "none"
//! # init = "models/stsu"     # or start from a checkpoint directory: its network and weights
//! #                          # (then no [model] and no pretrained)
//! device = "auto"             # cpu | wgpu | cuda | cuda:N (model::device; train --device)
//! train_split = "train"       # the samples trained on: train | val | unassigned
//! val_split = "val"           # the samples validated on (none there: no validation)
//!
//! [model]                     # a preset plus overrides ...
//! preset = "small"
//! input_size = [128, 224]
//! d_model = 128
//! # ... or the whole model config: [model.full] (the JSON of a checkpoint's config.json)
//!
//! [matcher]                   # train::MatcherConfig fields
//! [loss]                      # train::LossWeights fields
//! [optimizer]                 # AdamW: lr, backbone_lr, weight_decay, clip_norm, betas,
//!                             # frozen_backbone_layers
//! [schedule]                  # kind = "constant" | "step" | "cosine", warmup_steps, ...
//! [augment]                   # forward motion: probability, beta = [min, max] metres
//! [loader]                    # threads, prefetch
//! ```
//!
//! Unknown keys anywhere are an error that names them; so are out-of-range values.

use std::path::{Path, PathBuf};

use dataset::Split;
use model::{DeviceSpec, StsuConfig};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::criterion::LossWeights;
use crate::matcher::MatcherConfig;
use crate::schedule::ScheduleConfig;

/// The default location of the ImageNet MobileNetV2 weights (`scripts/fetch-weights.sh`).
pub const DEFAULT_PRETRAINED: &str = ".cache/weights/mobilenet_v2-b0353104.pth";

/// Why a training configuration cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("{}: cannot read: {error}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        error: std::io::Error,
    },
    /// The file is not valid TOML / JSON, or a value has the wrong type.
    #[error("{}: {message}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message (with the line and the key).
        message: String,
    },
    /// Keys the configuration does not know.
    #[error("{}: unknown key{} {}", path.display(), if keys.len() == 1 { "" } else { "s" }, keys.join(", "))]
    UnknownKeys {
        /// The file.
        path: PathBuf,
        /// The keys, as dotted paths (`optimizer.lr_backbone`).
        keys: Vec<String>,
    },
    /// A value is out of range.
    #[error("{}: {key}: {message}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The key, as a dotted path.
        key: String,
        /// What was expected and what was found.
        message: String,
    },
}

/// AdamW with a lower learning rate for the backbone and global-norm gradient clipping.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimizerConfig {
    /// Learning rate of everything but the backbone (peak, before the schedule's factor).
    pub lr: f64,
    /// Learning rate of the backbone (scaled by the same schedule).
    pub backbone_lr: f64,
    /// The backbone's first this many layers keep their (ImageNet) weights and batch-norm
    /// statistics: no gradient, no update, no backward pass through them
    /// ([`model::backbone::Backbone::freeze_leading`]; MobileNetV2 has 18, the stem and 17
    /// blocks, ResNet 5, the stem and 4 stages). 0 trains the whole backbone.
    pub frozen_backbone_layers: usize,
    /// Decoupled weight decay.
    pub weight_decay: f64,
    /// Maximum global L2 norm of the gradients (0: no clipping).
    pub clip_norm: f64,
    /// Adam's beta 1.
    pub beta1: f64,
    /// Adam's beta 2.
    pub beta2: f64,
    /// Adam's epsilon.
    pub epsilon: f64,
}

impl OptimizerConfig {
    /// Checks the ranges of everything but `backbone_lr` (which only the main stage uses):
    /// `Err((key, message))` with keys `optimizer.*`.
    pub(crate) fn validate(&self) -> Result<(), (String, String)> {
        let err = |k: &str, m: String| Err((k.to_owned(), m));
        for (k, v) in [
            ("optimizer.lr", self.lr),
            ("optimizer.weight_decay", self.weight_decay),
            ("optimizer.clip_norm", self.clip_norm),
            ("optimizer.epsilon", self.epsilon),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return err(k, format!("must be a finite number >= 0, got {v}"));
            }
        }
        for (k, v) in [
            ("optimizer.beta1", self.beta1),
            ("optimizer.beta2", self.beta2),
        ] {
            if !(0.0..1.0).contains(&v) {
                return err(k, format!("must be in [0, 1), got {v}"));
            }
        }
        Ok(())
    }
}

impl Default for OptimizerConfig {
    /// docs/model.md §2 (reference code): lr 1e-4 for the transformer and heads, 1e-5 for the
    /// backbone, weight decay 1e-4, clipping at 0.1.
    fn default() -> Self {
        OptimizerConfig {
            lr: 1e-4,
            backbone_lr: 1e-5,
            frozen_backbone_layers: 0,
            weight_decay: 1e-4,
            clip_norm: 0.1,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
        }
    }
}

/// The forward-motion augmentation ([`dataset::augment`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AugmentConfig {
    /// Probability that a training sample is moved forward (0: never).
    pub probability: f64,
    /// The range `[min, max]` (metres, `0 <= min <= max`) the distance is drawn from,
    /// uniformly.
    pub beta: [f64; 2],
}

impl Default for AugmentConfig {
    fn default() -> Self {
        AugmentConfig {
            probability: 0.0,
            beta: [0.0, 4.0],
        }
    }
}

/// The data loader.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoaderConfig {
    /// Worker threads decoding, resizing and augmenting samples (at least 1).
    pub threads: usize,
    /// Batches each worker may have ready ahead of the training step (at least 1).
    pub prefetch: usize,
}

impl Default for LoaderConfig {
    fn default() -> Self {
        LoaderConfig {
            threads: 1,
            prefetch: 2,
        }
    }
}

/// How the model is chosen in a config file.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelSection {
    preset: Option<String>,
    full: Option<Value>,
    input_size: Option<[usize; 2]>,
    d_model: Option<usize>,
    d_ff: Option<usize>,
    n_heads: Option<usize>,
    encoder_layers: Option<usize>,
    decoder_layers: Option<usize>,
    query_as_target: Option<bool>,
    dropout: Option<f64>,
    lane_queries: Option<usize>,
    object_queries: Option<usize>,
    aspp_channels: Option<usize>,
    aux_loss: Option<bool>,
    classes: Option<Vec<String>>,
    backbone: Option<String>,
}

/// The backbones `[model] backbone = "..."` names.
pub const BACKBONES: [&str; 5] = [
    "mobilenet_v2",
    "resnet18",
    "resnet34",
    "resnet50",
    "xception65",
];

/// The file's layout; the matcher and loss tables are burn configs, checked separately.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    seed: Option<u64>,
    batch_size: Option<usize>,
    workers: Option<usize>,
    steps: Option<u64>,
    epochs: Option<f64>,
    eval_every: Option<u64>,
    checkpoint_every: Option<u64>,
    eval_limit: Option<usize>,
    pretrained: Option<String>,
    init: Option<String>,
    device: Option<DeviceSpec>,
    train_split: Option<Split>,
    val_split: Option<Split>,
    model: Option<ModelSection>,
    matcher: Option<Value>,
    loss: Option<Value>,
    #[serde(default)]
    optimizer: OptimizerConfig,
    #[serde(default)]
    schedule: ScheduleConfig,
    #[serde(default)]
    augment: AugmentConfig,
    #[serde(default)]
    loader: LoaderConfig,
}

/// How long to train.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Duration {
    /// This many optimizer steps.
    Steps(u64),
    /// This many passes over the train split (rounded up to whole steps).
    Epochs(f64),
}

impl Duration {
    /// The number of steps for a train split of `n_train` samples and batches of
    /// `batch_size`.
    pub fn steps(self, n_train: usize, batch_size: usize) -> u64 {
        match self {
            Duration::Steps(n) => n,
            Duration::Epochs(e) => (e * n_train as f64 / batch_size.max(1) as f64)
                .ceil()
                .max(1.0) as u64,
        }
    }
}

/// A validated training configuration (see the module doc for the file format).
#[derive(Clone, Debug)]
pub struct TrainConfig {
    /// The network (a preset with overrides, resolved).
    pub model: StsuConfig,
    /// ImageNet weights for the backbone (`None`: train from scratch).
    pub pretrained: Option<PathBuf>,
    /// A checkpoint directory (`config.json` + `model.bpk`) whose weights start the run:
    /// fine-tuning a trained or imported model (`bevgraph import stsu`). The network is then
    /// the checkpoint's ([`TrainConfig::model`] is its config) and `pretrained` is unused.
    pub init: Option<PathBuf>,
    /// Hungarian matching costs.
    pub matcher: MatcherConfig,
    /// Loss weights.
    pub loss: LossWeights,
    /// AdamW and clipping.
    pub optimizer: OptimizerConfig,
    /// Learning-rate schedule.
    pub schedule: ScheduleConfig,
    /// Forward-motion augmentation.
    pub augment: AugmentConfig,
    /// The data loader.
    pub loader: LoaderConfig,
    /// Seed of the weights, the data order and the augmentation.
    pub seed: u64,
    /// Samples per step.
    pub batch_size: usize,
    /// Data-parallel workers: each step's batch is cut into this many shards that replicas
    /// of the model forward and backward at the same time, each on its own
    /// `threads / workers` of the CPU, and their gradients are summed (1: one pass). Batch
    /// norms see their shard's statistics, as PyTorch's DistributedDataParallel without
    /// SyncBatchNorm; the dropout masks are drawn in thread order, so runs with more than one
    /// worker are not bit-reproducible.
    pub workers: usize,
    /// How long to train.
    pub duration: Duration,
    /// Validate every this many steps (0: only at the end).
    pub eval_every: u64,
    /// Save `last` every this many steps (0: only at the end).
    pub checkpoint_every: u64,
    /// Validate on at most this many val samples (0: all).
    pub eval_limit: usize,
    /// Where the network trains (`auto`: burn's choice, see [`model::device`]);
    /// `train --device` overrides it.
    pub device: DeviceSpec,
    /// The samples trained on (`train`; `unassigned` for a dataset whose scenes are in no
    /// split, as a nuScenes-format set of one's own prepares).
    pub train_split: Split,
    /// The samples validated on (`val`); a split with no samples skips validation.
    pub val_split: Split,
}

/// A [`ConfigError::Parse`] of the TOML `text` with the line, the column and the key: the
/// TOML parser's own error for the raw config (the path through JSON values that the
/// reader takes loses them). Other errors are returned as they are.
fn locate_toml(e: ConfigError, text: &str, path: &Path) -> ConfigError {
    match e {
        ConfigError::Parse { .. } => match toml::from_str::<RawConfig>(text) {
            Err(located) => ConfigError::Parse {
                path: path.to_path_buf(),
                message: located.to_string().trim_end().to_owned(),
            },
            Ok(_) => e,
        },
        other => other,
    }
}

impl TrainConfig {
    /// Reads a config file: TOML (`.toml`) or the resolved JSON a run saves (any other
    /// extension).
    ///
    /// # Errors
    /// [`ConfigError`] naming the file and the key.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Read {
            path: path.to_path_buf(),
            error,
        })?;
        let is_toml = path.extension().is_some_and(|e| e == "toml");
        let value = if is_toml {
            let table: toml::Table = toml::from_str(&text).map_err(|e| ConfigError::Parse {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?;
            serde_json::to_value(table).map_err(|e| ConfigError::Parse {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?
        } else {
            serde_json::from_str(&text).map_err(|e| ConfigError::Parse {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?
        };
        Self::from_value(value, path).map_err(|e| {
            if is_toml {
                locate_toml(e, &text, path)
            } else {
                e
            }
        })
    }

    /// A config from TOML text; `origin` names it in errors.
    ///
    /// # Errors
    /// As [`TrainConfig::load`].
    pub fn from_toml_str(text: &str, origin: &Path) -> Result<Self, ConfigError> {
        let table: toml::Table = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.to_path_buf(),
            message: e.to_string(),
        })?;
        let value = serde_json::to_value(table).map_err(|e| ConfigError::Parse {
            path: origin.to_path_buf(),
            message: e.to_string(),
        })?;
        Self::from_value(value, origin).map_err(|e| locate_toml(e, text, origin))
    }

    fn from_value(value: Value, path: &Path) -> Result<Self, ConfigError> {
        let parse_err = |message: String| ConfigError::Parse {
            path: path.to_path_buf(),
            message,
        };
        let raw: RawConfig = serde_json::from_value(value).map_err(|e| parse_err(e.to_string()))?;
        let invalid = |key: &str, message: String| ConfigError::Invalid {
            path: path.to_path_buf(),
            key: key.to_owned(),
            message,
        };
        let init = raw.init.as_deref().map(PathBuf::from);
        let model = match (&raw.model, &init) {
            (Some(m), _) => resolve_model(m, path)?,
            (None, Some(dir)) => {
                model::checkpoint::read_config(&dir.join(model::checkpoint::CONFIG_FILE))
                    .map_err(|e| invalid("init", e.to_string()))?
            }
            (None, None) => {
                return Err(invalid(
                    "model",
                    "missing: give a [model] table, or init (a checkpoint directory to start from)"
                        .into(),
                ));
            }
        };
        let matcher = burn_config(raw.matcher, MatcherConfig::new(), "matcher", path)?;
        let loss = burn_config(raw.loss, LossWeights::new(), "loss", path)?;
        let duration = match (raw.steps, raw.epochs) {
            (Some(s), None) if s > 0 => Duration::Steps(s),
            (None, Some(e)) if e > 0.0 && e.is_finite() => Duration::Epochs(e),
            (Some(_), Some(_)) => {
                return Err(invalid(
                    "steps",
                    "give either steps or epochs, not both".into(),
                ));
            }
            (None, None) => {
                return Err(invalid(
                    "steps",
                    "missing: give steps (optimizer steps) or epochs".into(),
                ));
            }
            (s, e) => {
                return Err(invalid(
                    if s.is_some() { "steps" } else { "epochs" },
                    format!(
                        "must be positive, got {}",
                        s.map_or_else(|| format!("{e:?}"), |s| s.to_string())
                    ),
                ));
            }
        };
        let pretrained = match raw.pretrained.as_deref() {
            Some("none") | Some("") => None,
            Some(p) if init.is_some() => {
                return Err(invalid(
                    "pretrained",
                    format!(
                        "{p}: init gives every weight of the network; set pretrained = \"none\" or leave it out"
                    ),
                ));
            }
            Some(p) => Some(PathBuf::from(p)),
            None if init.is_some() => None,
            None => match model.backbone {
                model::backbone::BackboneConfig::MobileNetV2(_) => {
                    Some(PathBuf::from(DEFAULT_PRETRAINED))
                }
                model::backbone::BackboneConfig::ResNet(_)
                | model::backbone::BackboneConfig::Xception65(_) => None,
            },
        };
        let cfg = TrainConfig {
            model,
            pretrained,
            init,
            matcher,
            loss,
            optimizer: raw.optimizer,
            schedule: raw.schedule,
            augment: raw.augment,
            loader: raw.loader,
            seed: raw.seed.unwrap_or(0),
            batch_size: raw.batch_size.unwrap_or(8),
            workers: raw.workers.unwrap_or(1),
            duration,
            eval_every: raw.eval_every.unwrap_or(0),
            checkpoint_every: raw.checkpoint_every.unwrap_or(0),
            eval_limit: raw.eval_limit.unwrap_or(0),
            device: raw.device.unwrap_or_default(),
            train_split: raw.train_split.unwrap_or(Split::Train),
            val_split: raw.val_split.unwrap_or(Split::Val),
        };
        cfg.validate()
            .map_err(|(key, message)| invalid(&key, message))?;
        Ok(cfg)
    }

    /// Sets [`TrainConfig::workers`] (a command-line override), checked as the config's own
    /// key is.
    ///
    /// # Errors
    /// What is wrong with `workers` for this config's batch size.
    pub fn set_workers(&mut self, workers: usize) -> Result<(), String> {
        workers_fit(workers, self.batch_size)?;
        self.workers = workers;
        Ok(())
    }

    /// Sets the train and val splits (the command line's overrides), checked as the
    /// config's own keys are.
    ///
    /// # Errors
    /// When the two are the same split.
    pub fn set_splits(&mut self, train: Option<Split>, val: Option<Split>) -> Result<(), String> {
        let (train, val) = (
            train.unwrap_or(self.train_split),
            val.unwrap_or(self.val_split),
        );
        splits_differ(train, val)?;
        (self.train_split, self.val_split) = (train, val);
        Ok(())
    }

    /// Checks the ranges; `Err((key, message))`.
    fn validate(&self) -> Result<(), (String, String)> {
        let err = |k: &str, m: String| Err((k.to_owned(), m));
        self.model
            .validate()
            .or_else(|e| err("model", e.to_string()))?;
        if self.batch_size == 0 {
            return err("batch_size", "must be at least 1".into());
        }
        workers_fit(self.workers, self.batch_size).or_else(|m| err("workers", m))?;
        splits_differ(self.train_split, self.val_split).or_else(|m| err("val_split", m))?;
        let backbone_lr = self.optimizer.backbone_lr;
        if !(backbone_lr.is_finite() && backbone_lr >= 0.0) {
            return err(
                "optimizer.backbone_lr",
                format!("must be a finite number >= 0, got {backbone_lr}"),
            );
        }
        let (frozen, layers) = (
            self.optimizer.frozen_backbone_layers,
            self.model.backbone.num_layers(),
        );
        if frozen > layers {
            return err(
                "optimizer.frozen_backbone_layers",
                format!("must be at most the backbone's {layers} layers, got {frozen}"),
            );
        }
        self.optimizer.validate()?;
        self.schedule.validate().or_else(|(k, m)| err(&k, m))?;
        let a = &self.augment;
        if !(0.0..=1.0).contains(&a.probability) {
            return err(
                "augment.probability",
                format!("must be in [0, 1], got {}", a.probability),
            );
        }
        let [lo, hi] = a.beta;
        if !(lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo <= hi) {
            return err(
                "augment.beta",
                format!("must be [min, max] metres with 0 <= min <= max, got [{lo}, {hi}]"),
            );
        }
        let weights = &self.loss.object_class_weights;
        let classes = self.model.classes.len();
        if !weights.is_empty() && weights.len() != classes {
            return err(
                "loss.object_class_weights",
                format!(
                    "expected one weight per class ({classes}: {}), got {}",
                    self.model.classes.join(", "),
                    weights.len()
                ),
            );
        }
        if let Some(w) = weights.iter().find(|w| !(w.is_finite() && **w >= 0.0)) {
            return err(
                "loss.object_class_weights",
                format!("weights must be finite numbers >= 0, got {w}"),
            );
        }
        let gamma = self.loss.object_focal_gamma;
        if !(gamma.is_finite() && (0.0..=10.0).contains(&gamma)) {
            return err(
                "loss.object_focal_gamma",
                format!(
                    "must be a number in [0, 10] (0: the cross-entropy, 2: the usual focal loss), got {gamma}"
                ),
            );
        }
        if self.loader.threads == 0 || self.loader.prefetch == 0 {
            return err("loader", "threads and prefetch must be at least 1".into());
        }
        Ok(())
    }

    /// The resolved configuration as JSON (every default filled in, the model as a full
    /// table): what a run saves as `RUN/train.json` and [`TrainConfig::load`] reads back.
    pub fn to_json(&self) -> String {
        let model: Value =
            serde_json::from_str(&burn::config::config_to_json(&self.model)).unwrap_or(Value::Null);
        let burn_value = |json: String| serde_json::from_str(&json).unwrap_or(Value::Null);
        let mut v = serde_json::json!({
            "seed": self.seed,
            "batch_size": self.batch_size,
            "workers": self.workers,
            "eval_every": self.eval_every,
            "checkpoint_every": self.checkpoint_every,
            "eval_limit": self.eval_limit,
            "device": self.device,
            "train_split": self.train_split,
            "val_split": self.val_split,
            "pretrained": self.pretrained.as_ref().map_or("none".to_owned(), |p| p.display().to_string()),
            "init": self.init.as_ref().map(|p| p.display().to_string()),
            "model": {"full": model},
            "matcher": burn_value(burn::config::config_to_json(&self.matcher)),
            "loss": burn_value(burn::config::config_to_json(&self.loss)),
            "optimizer": self.optimizer,
            "schedule": self.schedule,
            "augment": self.augment,
            "loader": self.loader,
        });
        if let Value::Object(m) = &mut v {
            match self.duration {
                Duration::Steps(s) => m.insert("steps".into(), s.into()),
                Duration::Epochs(e) => m.insert("epochs".into(), e.into()),
            };
        }
        serde_json::to_string_pretty(&v).unwrap_or_default()
    }
}

/// Whether `workers` data-parallel shards fit batches of `batch_size`.
fn workers_fit(workers: usize, batch_size: usize) -> Result<(), String> {
    if (1..=batch_size).contains(&workers) {
        Ok(())
    } else {
        Err(format!(
            "must be from 1 to batch_size ({batch_size}), got {workers}"
        ))
    }
}

/// Whether the val split is another than the train split.
fn splits_differ(train: Split, val: Split) -> Result<(), String> {
    if train == val {
        Err(format!(
            "is the train split ({}): validation would score the samples trained on",
            train.name()
        ))
    } else {
        Ok(())
    }
}

/// The model of a `[model]` section: a preset (or a full config) with the overrides.
fn resolve_model(m: &ModelSection, path: &Path) -> Result<StsuConfig, ConfigError> {
    let invalid = |key: &str, message: String| ConfigError::Invalid {
        path: path.to_path_buf(),
        key: key.to_owned(),
        message,
    };
    let mut cfg = match (&m.preset, &m.full) {
        (Some(name), None) => {
            StsuConfig::preset(name).map_err(|e| invalid("model.preset", e.to_string()))?
        }
        (None, Some(full)) => {
            let (cfg, unknown) = StsuConfig::load_compatible_reporting_unknown(
                full.to_string().as_bytes(),
                "model.full",
            );
            if !unknown.is_empty() {
                return Err(ConfigError::UnknownKeys {
                    path: path.to_path_buf(),
                    keys: unknown,
                });
            }
            cfg.map_err(|e| invalid("model.full", e.to_string()))?
        }
        _ => {
            return Err(invalid(
                "model",
                format!(
                    "give exactly one of preset (one of {}) or full (a whole model config)",
                    model::PRESETS.join(", ")
                ),
            ));
        }
    };
    if let Some(name) = &m.backbone {
        set_backbone(&mut cfg, name).map_err(|e| invalid("model.backbone", e))?;
    }
    if let Some(v) = m.input_size {
        cfg.input_size = v;
    }
    let t = &mut cfg.transformer;
    if let Some(v) = m.d_model {
        t.d_model = v;
    }
    if let Some(v) = m.d_ff {
        t.d_ff = v;
    }
    if let Some(v) = m.n_heads {
        t.n_heads = v;
    }
    if let Some(v) = m.encoder_layers {
        t.num_encoder_layers = v;
    }
    if let Some(v) = m.decoder_layers {
        t.num_decoder_layers = v;
    }
    if let Some(v) = m.query_as_target {
        t.query_as_target = v;
    }
    if let Some(v) = m.dropout {
        t.dropout = v;
    }
    if let Some(v) = m.lane_queries {
        cfg.num_lane_queries = v;
    }
    if let Some(v) = m.object_queries {
        cfg.num_object_queries = v;
    }
    if let Some(v) = m.aspp_channels {
        cfg.head.aspp.channels = v;
    }
    if let Some(v) = m.aux_loss {
        cfg.aux_loss = v;
    }
    if let Some(v) = &m.classes {
        cfg.classes = v.clone();
    }
    Ok(cfg)
}

/// Puts the backbone `name` (one of [`BACKBONES`]) into `cfg`, keeping its output stride.
/// Xception-65 is the paper's backbone as the STSU reference code builds it: with it come
/// the reference's separable ASPP and its input scaling (`x / 255 * 2 - 1`), which its
/// DeepLab weights (`deeplab.pth`, give it as `pretrained`) were trained with.
fn set_backbone(cfg: &mut StsuConfig, name: &str) -> Result<(), String> {
    use model::backbone::{BackboneConfig, MobileNetV2Config, ResNetConfig, Xception65Config};
    let os = cfg.backbone.output_stride();
    cfg.backbone = match name {
        "mobilenet_v2" => {
            BackboneConfig::MobileNetV2(MobileNetV2Config::new().with_output_stride(os))
        }
        "resnet18" => BackboneConfig::ResNet(ResNetConfig::resnet18().with_output_stride(os)),
        "resnet34" => BackboneConfig::ResNet(ResNetConfig::resnet34().with_output_stride(os)),
        "resnet50" => BackboneConfig::ResNet(ResNetConfig::resnet50().with_output_stride(os)),
        "xception65" => {
            cfg.head.aspp.separable = true;
            cfg.pixel_mean = [0.5; 3];
            cfg.pixel_std = [0.5; 3];
            BackboneConfig::Xception65(Xception65Config::new().with_output_stride(8))
        }
        other => {
            return Err(format!(
                "unknown backbone {other:?} (known: {})",
                BACKBONES.join(", ")
            ));
        }
    };
    Ok(())
}

/// A burn `Config` from a table laid over `defaults` (absent: the defaults), with its
/// unknown keys an error.
fn burn_config<C: burn::config::Config>(
    table: Option<Value>,
    defaults: C,
    section: &str,
    path: &Path,
) -> Result<C, ConfigError> {
    let mut merged: Value =
        serde_json::from_str(&burn::config::config_to_json(&defaults)).unwrap_or(Value::Null);
    if let Some(table) = table
        && let (Value::Object(m), Value::Object(t)) = (&mut merged, table)
    {
        m.extend(t);
    }
    let (config, unknown) = scene::json::from_value_reporting_unknown::<C>(merged, section);
    if !unknown.is_empty() {
        return Err(ConfigError::UnknownKeys {
            path: path.to_path_buf(),
            keys: unknown,
        });
    }
    config.map_err(|e| ConfigError::Invalid {
        path: path.to_path_buf(),
        key: section.to_owned(),
        message: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<TrainConfig, ConfigError> {
        TrainConfig::from_toml_str(text, Path::new("t.toml"))
    }

    const MINIMAL: &str = "steps = 10\n[model]\npreset = \"tiny\"\n";

    #[test]
    fn minimal_config_gets_the_defaults() {
        let c = parse(MINIMAL).expect("valid");
        assert_eq!(c.duration, Duration::Steps(10));
        assert_eq!(c.batch_size, 8);
        assert_eq!(c.optimizer, OptimizerConfig::default());
        assert_eq!(
            c.pretrained, None,
            "tiny has a ResNet backbone: no default weights"
        );
        let small = parse("steps = 1\n[model]\npreset = \"small\"\n").expect("valid");
        assert_eq!(small.pretrained, Some(PathBuf::from(DEFAULT_PRETRAINED)));
    }

    /// `init = DIR`: the network is the checkpoint's, no backbone weights; the resolved
    /// config reads back (a resume); a wrong directory, a pretrained path beside it and a
    /// config with neither [model] nor init are named.
    #[test]
    fn init_takes_the_network_of_a_checkpoint() {
        let tmp = tempfile::tempdir().expect("tmp");
        let mut net = StsuConfig::tiny();
        net.lane_head.num_logits = 3;
        let device = burn::prelude::Device::flex();
        model::checkpoint::save(tmp.path(), &net.init(&device), &net).expect("save");
        let dir = tmp.path().display().to_string();
        let c = parse(&format!("steps = 2\ninit = {dir:?}\n")).expect("valid");
        assert_eq!(c.init.as_deref(), Some(tmp.path()));
        assert_eq!(c.pretrained, None);
        assert_eq!(c.model.lane_head.num_logits, 3);
        let again = TrainConfig::from_value(
            serde_json::from_str(&c.to_json()).expect("json"),
            Path::new("train.json"),
        )
        .expect("reads back");
        assert_eq!(again.init, c.init);
        assert_eq!(again.to_json(), c.to_json());

        let msg = |text: String| parse(&text).expect_err("refused").to_string();
        let missing = msg(format!(
            "steps = 2\ninit = {:?}\n",
            tmp.path().join("nope").display()
        ));
        assert!(
            missing.contains("init") && missing.contains("nope"),
            "{missing}"
        );
        let both = msg(format!(
            "steps = 2\ninit = {dir:?}\npretrained = \"w.pth\"\n"
        ));
        assert!(
            both.contains("pretrained") && both.contains("init gives every weight"),
            "{both}"
        );
        let neither = msg("steps = 2\n".into());
        assert!(
            neither.contains("model") && neither.contains("init"),
            "{neither}"
        );
    }

    #[test]
    fn overrides_apply() {
        let c = parse(
            "epochs = 2.0\n[model]\npreset = \"small\"\ninput_size = [128, 224]\nd_model = 128\nencoder_layers = 2\ndecoder_layers = 2\nlane_queries = 50\naspp_channels = 64\n",
        )
        .expect("valid");
        assert_eq!(c.model.input_size, [128, 224]);
        assert_eq!(c.model.transformer.d_model, 128);
        assert_eq!(c.model.num_lane_queries, 50);
        assert_eq!(c.model.head.aspp.channels, 64);
        assert_eq!(c.duration.steps(100, 8), 25);
    }

    #[test]
    fn the_shipped_training_configs_resolve() {
        let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/train"));
        let mut n = 0;
        for entry in std::fs::read_dir(dir).expect("configs/train") {
            let path = entry.expect("entry").path();
            if path.extension().is_some_and(|e| e == "toml") {
                TrainConfig::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                n += 1;
            }
        }
        assert!(n >= 4, "{n} configs");
    }

    #[test]
    fn the_backbone_can_be_chosen() {
        let x = parse("steps = 1\n[model]\npreset = \"large\"\nbackbone = \"xception65\"\n")
            .expect("valid");
        assert!(matches!(
            x.model.backbone,
            model::backbone::BackboneConfig::Xception65(_)
        ));
        assert!(x.model.head.aspp.separable);
        assert_eq!(x.model.pixel_std, [0.5; 3]);
        assert_eq!(x.pretrained, None, "no default weights for Xception-65");
        let r = parse("steps = 1\n[model]\npreset = \"small\"\nbackbone = \"resnet18\"\n")
            .expect("valid");
        assert_eq!(r.model.backbone.output_stride(), 16);
        let e = parse("steps = 1\n[model]\npreset = \"small\"\nbackbone = \"vgg\"\n")
            .expect_err("unknown");
        assert!(
            e.to_string().contains("model.backbone") && e.to_string().contains("xception65"),
            "{e}"
        );
    }

    /// `device`, `train_split` and `val_split`: defaults, values, the resolved JSON read
    /// back, and the command line's overrides checked as the keys are.
    #[test]
    fn device_and_splits() {
        let c = parse(MINIMAL).expect("valid");
        assert_eq!(
            (c.device, c.train_split, c.val_split),
            (DeviceSpec::Auto, Split::Train, Split::Val)
        );
        let mut c = parse(&format!(
            "device = \"cuda:2\"\ntrain_split = \"unassigned\"\n{MINIMAL}"
        ))
        .expect("valid");
        assert_eq!(
            (c.device, c.train_split, c.val_split),
            (DeviceSpec::Cuda(2), Split::Unassigned, Split::Val)
        );
        let dir = tempfile::tempdir().expect("tmp");
        let p = dir.path().join("train.json");
        std::fs::write(&p, c.to_json()).expect("write");
        let back = TrainConfig::load(&p).expect("reads back");
        assert_eq!(
            (back.device, back.train_split),
            (DeviceSpec::Cuda(2), Split::Unassigned)
        );
        assert!(c.set_splits(None, Some(Split::Unassigned)).is_err());
        c.set_splits(Some(Split::Val), Some(Split::Train))
            .expect("swapped");
        assert_eq!((c.train_split, c.val_split), (Split::Val, Split::Train));
        let e = parse(&format!("val_split = \"test\"\n{MINIMAL}")).expect_err("bad");
        assert!(e.to_string().contains("val_split"), "{e}");
    }

    #[test]
    fn unknown_keys_are_named() {
        let e = parse("steps = 1\nbatchsize = 3\n[model]\npreset = \"tiny\"\n").expect_err("bad");
        assert!(e.to_string().contains("batchsize"), "{e}");
        let e = parse("steps = 1\n[model]\npreset = \"tiny\"\n[optimizer]\nlr_backbone = 1e-5\n")
            .expect_err("bad");
        assert!(e.to_string().contains("lr_backbone"), "{e}");
        let e = parse("steps = 1\n[model]\npreset = \"tiny\"\n[matcher]\ncost_klass = 1.0\n")
            .expect_err("bad");
        assert_eq!(e.to_string(), "t.toml: unknown key matcher.cost_klass");
        let e = parse("steps = 1\n[model]\npreset = \"tiny\"\ndmodel = 3\n").expect_err("bad");
        assert!(e.to_string().contains("dmodel"), "{e}");
    }

    #[test]
    fn bad_values_are_named() {
        for (text, key) in [
            ("[model]\npreset = \"tiny\"\n", "steps"),
            (
                "steps = 1\nepochs = 1.0\n[model]\npreset = \"tiny\"\n",
                "steps",
            ),
            (
                "steps = 1\nbatch_size = 0\n[model]\npreset = \"tiny\"\n",
                "batch_size",
            ),
            (
                "steps = 1\nworkers = 0\n[model]\npreset = \"tiny\"\n",
                "workers",
            ),
            (
                "steps = 1\nbatch_size = 2\nworkers = 3\n[model]\npreset = \"tiny\"\n",
                "workers",
            ),
            ("steps = 1\n[model]\npreset = \"huge\"\n", "model.preset"),
            (
                "steps = 1\n[model]\npreset = \"tiny\"\nd_model = 36\n",
                "model",
            ),
            (
                "steps = 1\n[model]\npreset = \"tiny\"\n[augment]\nbeta = [2.0, 1.0]\n",
                "augment.beta",
            ),
            (
                "steps = 1\n[model]\npreset = \"tiny\"\n[optimizer]\nlr = -1.0\n",
                "optimizer.lr",
            ),
            (
                // The tiny preset's ResNet has 5 layers to freeze (the stem and 4 stages).
                "steps = 1\n[model]\npreset = \"tiny\"\n[optimizer]\nfrozen_backbone_layers = 6\n",
                "optimizer.frozen_backbone_layers",
            ),
            (
                // One weight per class: the tiny preset has 6.
                "steps = 1\n[model]\npreset = \"tiny\"\n[loss]\nobject_class_weights = [3.0, 5.0]\n",
                "loss.object_class_weights",
            ),
            (
                "steps = 1\n[model]\npreset = \"tiny\"\n[loss]\nobject_class_weights = [3, 5, 5, 12, 12, -1]\n",
                "loss.object_class_weights",
            ),
            (
                "steps = 1\n[model]\npreset = \"tiny\"\n[loss]\nobject_focal_gamma = -1.0\n",
                "loss.object_focal_gamma",
            ),
        ] {
            match parse(text) {
                Err(ConfigError::Invalid { key: k, .. }) => assert_eq!(k, key, "{text}"),
                other => panic!("{text}: expected Invalid({key}), got {other:?}"),
            }
        }
    }

    #[test]
    fn set_workers_checks_as_the_config_key_does() {
        let mut cfg =
            parse("steps = 1\nbatch_size = 2\n[model]\npreset = \"tiny\"\n").expect("config");
        let e = cfg.set_workers(3).expect_err("more workers than samples");
        assert!(e.contains("batch_size (2)"), "{e}");
        assert!(cfg.set_workers(0).is_err());
        assert_eq!(cfg.workers, 1, "unchanged by a refused override");
        cfg.set_workers(2).expect("2 workers fit a batch of 2");
        assert_eq!(cfg.workers, 2);
    }

    #[test]
    fn frozen_backbone_layers_are_bounded_by_the_backbone() {
        let text = |n: usize, preset: &str| {
            format!(
                "steps = 1\n[model]\npreset = \"{preset}\"\n[optimizer]\nfrozen_backbone_layers = {n}\n"
            )
        };
        let c = parse(&text(5, "tiny")).expect("all 5 ResNet layers");
        assert_eq!(c.optimizer.frozen_backbone_layers, 5);
        let e = parse(&text(6, "tiny")).expect_err("too many");
        assert!(
            e.to_string()
                .contains("must be at most the backbone's 5 layers, got 6"),
            "{e}"
        );
        parse(&text(18, "small")).expect("all 18 MobileNetV2 layers");
        assert!(parse(&text(19, "small")).is_err());
        assert_eq!(
            parse(MINIMAL)
                .expect("valid")
                .optimizer
                .frozen_backbone_layers,
            0,
            "the default trains the whole backbone"
        );
    }

    #[test]
    fn resolved_json_round_trips() {
        let c = parse("steps = 5\nseed = 3\n[model]\npreset = \"tiny\"\nd_model = 64\n[augment]\nprobability = 0.5\n")
            .expect("valid");
        let dir = tempfile::tempdir().expect("tmp");
        let p = dir.path().join("train.json");
        std::fs::write(&p, c.to_json()).expect("write");
        let back = TrainConfig::load(&p).expect("reads back");
        assert_eq!(back.to_json(), c.to_json());
        assert_eq!(back.model.transformer.d_model, 64);
        assert_eq!(back.seed, 3);
    }
}
