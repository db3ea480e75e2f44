//! `bevgraph import stsu`: the STSU reference code's checkpoints as bevgraph models
//! (docs/model.md §4).
//!
//! The reference saves `torch.save({"model": state_dict, "optimizer": ..., "scheduler": ...,
//! "epoch": ..., ...})` (PyTorch's zip format; before PyTorch 1.6 the legacy format). The
//! file is read by burn-store's PyTorch reader, which interprets the pickle opcodes itself
//! and never runs pickled code: only the calls that rebuild tensors and ordered dicts are
//! understood, anything else (an optimizer's or scheduler's objects) stays an opaque value
//! that is never called. Only the `model` entry is used (a file that is a bare state dict
//! is read as one).
//!
//! [`plan`] maps every key of the reference state dict to the parameters of the
//! [`StsuConfig::stsu_reference`] network ([`Target`]s), with what each needs
//! ([`Transform`]: linear weights are transposed, `nn.MultiheadAttention`'s packed
//! `in_proj` is cut into the query, key and value projections, batch-norm `weight` / `bias`
//! become `gamma` / `beta`). The reference's `Joiner` keeps the backbone twice, so every
//! backbone tensor is under `backbone.0.*` and again under `backbone.backbone_net.*`: the
//! second copy is skipped when the first is there. `num_batches_tracked` counters are
//! skipped. A `module.` prefix (a model saved inside `nn.DataParallel`) is removed.
//! The refinement decoder (`coord_refiner.*`, the reference's `Decoder`) maps onto a
//! [`RefineNet`] with the reference's inputs ([`RefineConfig::stsu_reference`]): a checkpoint
//! of a configuration without object refinement has none of its keys and imports without it.
//!
//! [`import_stsu`] then builds the networks, applies the tensors and refuses a load that
//! leaves any parameter of the network (or of a refinement decoder the file has keys of) at
//! its random initialisation unless [`ImportOptions::allow_partial`]; every unused key of the
//! file is reported. The reference itself loads with `strict=False`, which hides both.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::{Path, PathBuf};

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;
use burn::store::pytorch_reader::{DType as TorchDType, PytorchReader, Tensor as TorchTensor};
use burn::store::{ModuleSnapshot, bridge};
use burn::tensor::DType;

use crate::config::StsuConfig;
use crate::refine::{RefineConfig, RefineNet};
use crate::stsu::Stsu;

/// How a reference tensor becomes one of ours.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Transform {
    /// The same values and layout.
    Copy,
    /// `nn.Linear`'s `[out, in]` weight as burn's `[in, out]`.
    Transpose,
    /// Part `k` (0 query, 1 key, 2 value) of `nn.MultiheadAttention`'s `in_proj_weight`
    /// `[3 d, d]`, transposed.
    InProjWeight(usize),
    /// Part `k` of `in_proj_bias` `[3 d]`.
    InProjBias(usize),
}

/// One of our parameters and the reference tensor it comes from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Target {
    /// The reference key (as in the file, after the `module.` prefix is removed).
    pub source: String,
    /// Our parameter path (burn's, without enum variant names).
    pub path: String,
    /// What the tensor needs.
    pub transform: Transform,
}

/// What [`plan`] makes of a state dict's keys.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Plan {
    /// Our parameters and where each comes from.
    pub targets: Vec<Target>,
    /// The refinement decoder's parameters ([`RefineNet`] paths) and where each comes from.
    pub refine: Vec<Target>,
    /// Keys deliberately not used, with why (batch counters, the backbone's second copy).
    pub skipped: Vec<(String, &'static str)>,
    /// Keys no rule knows: not the reference network's.
    pub unused: Vec<String>,
}

/// The reference key prefix of the backbone's first copy.
const BACKBONE: &str = "backbone.0.";
/// The prefix of its second copy (`Joiner.backbone_net`).
const BACKBONE_TWIN: &str = "backbone.backbone_net.";

/// Maps the keys of a reference state dict (`keys`, in any order) to our parameters.
pub fn plan<S: AsRef<str>>(keys: &[S]) -> Plan {
    let keys: Vec<&str> = keys.iter().map(AsRef::as_ref).collect();
    let present: BTreeSet<&str> = keys.iter().copied().collect();
    let mut plan = Plan::default();
    for &key in &keys {
        if key.ends_with(".num_batches_tracked") {
            plan.skipped
                .push((key.to_owned(), "batch-norm step counter"));
            continue;
        }
        let canonical = match key.strip_prefix(BACKBONE_TWIN) {
            Some(rest) => {
                let first = format!("{BACKBONE}{rest}");
                if present.contains(first.as_str()) {
                    plan.skipped
                        .push((key.to_owned(), "second copy of a backbone.0 tensor"));
                    continue;
                }
                first
            }
            None => key.to_owned(),
        };
        if let Some(rest) = canonical.strip_prefix(REFINER) {
            match map_refiner(rest) {
                Some(path) => plan.refine.push(Target {
                    source: key.to_owned(),
                    path,
                    transform: Transform::Copy,
                }),
                None => plan.unused.push(key.to_owned()),
            }
            continue;
        }
        match map_key(&canonical) {
            Some(targets) => plan
                .targets
                .extend(targets.into_iter().map(|(path, transform)| Target {
                    source: key.to_owned(),
                    path,
                    transform,
                })),
            None => plan.unused.push(key.to_owned()),
        }
    }
    plan.targets.sort_by(|a, b| a.path.cmp(&b.path));
    plan.refine.sort_by(|a, b| a.path.cmp(&b.path));
    plan.skipped.sort();
    plan.unused.sort();
    plan
}

/// The reference key prefix of the refinement decoder.
const REFINER: &str = "coord_refiner.";

/// A key of the reference's refinement `Decoder` (after `coord_refiner.`) as our
/// [`RefineNet`] path: `convFM`, `conv_inter`, `pred2` and the residual blocks `ResMM1`,
/// `ResMM2`, `Res_side`, `Res_tot`, and its `Refine` block `RF2` (`convFS`, `ResFS`,
/// `ResMM`), each convolution's `weight` and `bias`.
fn map_refiner(rest: &str) -> Option<String> {
    let (module, param) = rest.split_once('.')?;
    let conv = |ours: &str, param: &str| -> Option<String> {
        matches!(param, "weight" | "bias").then(|| format!("{ours}.{param}"))
    };
    let block = |ours: &str, param: &str| -> Option<String> {
        let (conv_name, p) = param.split_once('.')?;
        matches!(conv_name, "conv1" | "conv2")
            .then_some(())
            .and_then(|()| conv(&format!("{ours}.{conv_name}"), p))
    };
    match module {
        "convFM" => conv("conv_fm", param),
        "conv_inter" => conv("conv_inter", param),
        "pred2" => conv("pred", param),
        "ResMM1" => block("res_mm1", param),
        "ResMM2" => block("res_mm2", param),
        "Res_side" => block("res_side", param),
        "Res_tot" => block("res_tot", param),
        "RF2" => {
            let (inner, p) = param.split_once('.')?;
            match inner {
                "convFS" => conv("conv_fs", p),
                "ResFS" => block("res_fs", p),
                "ResMM" => block("res_mm", p),
                _ => None,
            }
        }
        _ => None,
    }
}

/// Our parameters for one reference key (backbone keys under `backbone.0.`).
fn map_key(key: &str) -> Option<Vec<(String, Transform)>> {
    use Transform::*;
    let one = |path: String, t: Transform| Some(vec![(path, t)]);
    if let Some(rest) = key.strip_prefix("backbone.0.encoder.") {
        return map_xception(rest).and_then(|p| one(format!("backbone.{p}"), Copy));
    }
    if let Some(rest) = key.strip_prefix("backbone.0.spp.") {
        return map_aspp(rest).and_then(|p| one(format!("head.aspp.{p}"), Copy));
    }
    if let Some(rest) = key.strip_prefix("transformer.") {
        return map_transformer(rest);
    }
    match key {
        "input_proj.weight" | "input_proj.bias" => return one(key.to_owned(), Copy),
        "query_embed.weight"
        | "left_query_embed.weight"
        | "object_embed.weight"
        | "left_object_embed.weight" => return one(key.to_owned(), Copy),
        _ => {}
    }
    let (head, rest) = key.split_once('.')?;
    let ours = match head {
        "class_embed" => "lane_head.class_embed",
        "spline_embed" => "lane_head.control_embed",
        "endpoint_embed" => "lane_head.endpoint_embed",
        "association_embed_maker" => "lane_head.assoc_embed",
        "association_classifier" => "lane_head.assoc_classifier",
        "object8_class_net" => "object_head.class_embed",
        "object_bbox_net" => "object_head.bbox_embed",
        "object_slope_net" => "object_head.angle_embed",
        _ => return None,
    };
    // MLP: layers.{i}.{weight, bias}
    let (layer, param) = rest.strip_prefix("layers.")?.split_once('.')?;
    let layer: usize = layer.parse().ok()?;
    let t = match param {
        "weight" => Transpose,
        "bias" => Copy,
        _ => return None,
    };
    one(format!("{ours}.layers.{layer}.{param}"), t)
}

/// A batch norm's parameter under our name (`weight` -> `gamma`, `bias` -> `beta`).
fn bn(param: &str) -> Option<&'static str> {
    Some(match param {
        "weight" => "gamma",
        "bias" => "beta",
        "running_mean" => "running_mean",
        "running_var" => "running_var",
        _ => return None,
    })
}

/// A `SeparableConv2d`'s `block.{depthwise, bn_depth, pointwise, bn_point}.*` (after
/// `block.`) as ours.
fn map_separable(rest: &str) -> Option<String> {
    let (part, param) = rest.split_once('.')?;
    Some(match (part, param) {
        ("depthwise", "weight") => "depthwise.conv.weight".to_owned(),
        ("pointwise", "weight") => "pointwise.conv.weight".to_owned(),
        ("bn_depth", p) => format!("depthwise.bn.{}", bn(p)?),
        ("bn_point", p) => format!("pointwise.bn.{}", bn(p)?),
        _ => return None,
    })
}

/// A key of the reference `Xception65` (after `encoder.`) as our path under `backbone.`.
fn map_xception(rest: &str) -> Option<String> {
    let (module, param) = rest.split_once('.')?;
    match (module, param) {
        ("conv1", "weight") => return Some("conv1.conv.weight".to_owned()),
        ("conv2", "weight") => return Some("conv2.conv.weight".to_owned()),
        ("bn1", p) => return Some(format!("conv1.bn.{}", bn(p)?)),
        ("bn2", p) => return Some(format!("conv2.bn.{}", bn(p)?)),
        _ => {}
    }
    let n: usize = module.strip_prefix("block")?.parse().ok()?;
    if !(1..=crate::backbone::XCEPTION65_BLOCKS).contains(&n) {
        return None;
    }
    let b = n - 1;
    let (part, param) = param.split_once('.')?;
    match part {
        "conv" if param == "weight" => Some(format!("blocks.{b}.shortcut.conv.weight")),
        "bn" => Some(format!("blocks.{b}.shortcut.bn.{}", bn(param)?)),
        _ => {
            let k: usize = part.strip_prefix("sep_conv")?.parse().ok()?;
            if !(1..=3).contains(&k) {
                return None;
            }
            let inner = map_separable(param.strip_prefix("block.")?)?;
            Some(format!("blocks.{b}.sep.{}.{inner}", k - 1))
        }
    }
}

/// A key of the reference `ASPP` (after `spp.`) as our path under `head.aspp.`.
fn map_aspp(rest: &str) -> Option<String> {
    let (module, param) = rest.split_once('.')?;
    let conv_bn = |ours: &str, param: &str| -> Option<String> {
        match param.split_once('.') {
            Some(("conv", "weight")) => Some(format!("{ours}.conv.weight")),
            Some(("bn", p)) => Some(format!("{ours}.bn.{}", bn(p)?)),
            _ => None,
        }
    };
    match module {
        "aspp0" => conv_bn("conv1x1", param),
        "image_pooling" => conv_bn("pooling", param),
        "conv" if param == "weight" => Some("project.conv.weight".to_owned()),
        "bn" => Some(format!("project.bn.{}", bn(param)?)),
        "aspp1" | "aspp2" | "aspp3" => {
            let k = usize::from(module.as_bytes()[4] - b'1');
            let inner = map_separable(param.strip_prefix("block.")?)?;
            Some(format!("separable_atrous.{k}.{inner}"))
        }
        _ => None,
    }
}

/// A key of the reference `Transformer` (after `transformer.`).
fn map_transformer(rest: &str) -> Option<Vec<(String, Transform)>> {
    use Transform::*;
    let one = |path: String, t: Transform| Some(vec![(path, t)]);
    if let Some(param) = rest.strip_prefix("decoder.norm.") {
        return one(
            format!("transformer.decoder.norm.{}", layer_norm(param)?),
            Copy,
        );
    }
    let (stack, rest) = rest.split_once(".layers.")?;
    if !matches!(stack, "encoder" | "decoder") {
        return None;
    }
    let (index, rest) = rest.split_once('.')?;
    let index: usize = index.parse().ok()?;
    let base = format!("transformer.{stack}.layers.{index}");
    let (module, param) = rest.split_once('.')?;
    match module {
        "self_attn" | "multihead_attn" => {
            if module == "multihead_attn" && stack == "encoder" {
                return None;
            }
            let att = format!("{base}.{module}");
            match param {
                "in_proj_weight" => Some(
                    ["query", "key", "value"]
                        .iter()
                        .enumerate()
                        .map(|(k, p)| (format!("{att}.{p}.weight"), InProjWeight(k)))
                        .collect(),
                ),
                "in_proj_bias" => Some(
                    ["query", "key", "value"]
                        .iter()
                        .enumerate()
                        .map(|(k, p)| (format!("{att}.{p}.bias"), InProjBias(k)))
                        .collect(),
                ),
                "out_proj.weight" => one(format!("{att}.output.weight"), Transpose),
                "out_proj.bias" => one(format!("{att}.output.bias"), Copy),
                _ => None,
            }
        }
        "linear1" | "linear2" => match param {
            "weight" => one(format!("{base}.{module}.weight"), Transpose),
            "bias" => one(format!("{base}.{module}.bias"), Copy),
            _ => None,
        },
        "norm1" | "norm2" | "norm3" => {
            if module == "norm3" && stack == "encoder" {
                return None;
            }
            one(format!("{base}.{module}.{}", layer_norm(param)?), Copy)
        }
        _ => None,
    }
}

fn layer_norm(param: &str) -> Option<&'static str> {
    match param {
        "weight" => Some("gamma"),
        "bias" => Some("beta"),
        _ => None,
    }
}

/// The shape our parameter gets from a reference tensor of `shape`, or why it cannot.
pub fn target_shape(t: Transform, shape: &[usize]) -> Result<Vec<usize>, String> {
    match (t, shape) {
        (Transform::Copy, s) => Ok(s.to_vec()),
        (Transform::Transpose, [o, i]) => Ok(vec![*i, *o]),
        (Transform::InProjWeight(_), [three_d, d]) if *three_d == 3 * d => Ok(vec![*d, *d]),
        (Transform::InProjBias(_), [three_d]) if three_d % 3 == 0 => Ok(vec![three_d / 3]),
        (t, s) => Err(format!(
            "{t:?} needs a matrix (a [3 d, d] one for in_proj), got {s:?}"
        )),
    }
}

/// `values` (row-major, `shape`) transformed.
fn transform(t: Transform, values: Vec<f32>, shape: &[usize]) -> Vec<f32> {
    let transpose = |v: &[f32], rows: usize, cols: usize| {
        let mut out = vec![0.0; rows * cols];
        for r in 0..rows {
            for c in 0..cols {
                out[c * rows + r] = v[r * cols + c];
            }
        }
        out
    };
    match (t, shape) {
        (Transform::Copy, _) => values,
        (Transform::Transpose, [o, i]) => transpose(&values, *o, *i),
        (Transform::InProjWeight(k), [_, d]) => {
            transpose(&values[k * d * d..(k + 1) * d * d], *d, *d)
        }
        (Transform::InProjBias(k), [three_d]) => {
            let d = three_d / 3;
            values[k * d..(k + 1) * d].to_vec()
        }
        _ => unreachable!("target_shape accepted the shape"),
    }
}

/// The parameter paths and shapes of `module` (burn's paths without enum variant names),
/// without materialising lazily initialised parameters.
pub fn parameter_shapes<M: Module>(module: &M) -> BTreeMap<String, Vec<usize>> {
    #[derive(Default)]
    struct Shapes {
        path: Vec<String>,
        out: BTreeMap<String, Vec<usize>>,
    }
    impl ModuleVisitor for Shapes {
        fn enter_module(&mut self, name: &str, container_type: &str) {
            // Enum variants are not path segments (burn-store's `skip_enum_variants`).
            self.path.push(if container_type.starts_with("Enum:") {
                String::new()
            } else {
                name.to_owned()
            });
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let parts: Vec<&str> = self
                .path
                .iter()
                .map(String::as_str)
                .filter(|s| !s.is_empty())
                .collect();
            self.out
                .insert(parts.join("."), param.lazy_shape().to_vec());
        }
    }
    let mut v = Shapes::default();
    module.visit(&mut v);
    v.out
}

/// Options of [`import_stsu`].
#[derive(Clone, Copy, Debug, Default)]
pub struct ImportOptions {
    /// Accept a checkpoint that leaves some of the network's parameters unset (they keep
    /// their random initialisation; [`ImportReport::missing`] lists them).
    pub allow_partial: bool,
}

/// What [`import_stsu`] did.
#[derive(Clone, Debug, Default)]
pub struct ImportReport {
    /// Tensors in the file's state dict.
    pub file_tensors: usize,
    /// Our parameters set from the file.
    pub loaded: usize,
    /// The refinement decoder's parameters set from the file (0 without one).
    pub refine_loaded: usize,
    /// Keys skipped on purpose, with why.
    pub skipped: Vec<(String, &'static str)>,
    /// Keys no rule maps.
    pub unused: Vec<String>,
    /// Our parameters the file did not set (empty unless `allow_partial`); those of the
    /// refinement decoder under `refine.`.
    pub missing: Vec<String>,
}

/// What [`import_stsu`] builds.
#[derive(Debug)]
pub struct Imported {
    /// The [`StsuConfig::stsu_reference`] network.
    pub model: Stsu,
    /// Its configuration.
    pub config: StsuConfig,
    /// The refinement decoder and its configuration, when the file has one.
    pub refine: Option<(RefineNet, RefineConfig)>,
    /// What was read, skipped and left.
    pub report: ImportReport,
}

/// Why a checkpoint cannot be imported.
#[derive(Debug)]
pub enum ImportError {
    /// The file is missing or is not a PyTorch checkpoint the reader understands.
    Read {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A tensor of the file does not fit the reference network.
    Tensor {
        /// The file.
        path: PathBuf,
        /// The key in the file.
        key: String,
        /// What is wrong with it.
        message: String,
    },
    /// The file is not (all of) the reference network: parameters of the network that
    /// no key of the file sets, and the keys of the file no rule knows.
    Incomplete {
        /// The file.
        path: PathBuf,
        /// Our parameters left unset.
        missing: Vec<String>,
        /// Keys of the file that are not the reference network's.
        unused: Vec<String>,
    },
}

impl fmt::Display for ImportError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ImportError::Read { path, message } => {
                write!(f, "cannot read {}: {message}", path.display())
            }
            ImportError::Tensor { path, key, message } => {
                write!(f, "{}: tensor {key}: {message}", path.display())
            }
            ImportError::Incomplete {
                path,
                missing,
                unused,
            } => {
                write!(
                    f,
                    "{} is not a complete STSU reference checkpoint: {} of the network's parameters have no tensor in it",
                    path.display(),
                    missing.len()
                )?;
                let list = |f: &mut fmt::Formatter<'_>, what: &str, keys: &[String]| {
                    if keys.is_empty() {
                        return Ok(());
                    }
                    write!(f, "\n{what} ({}):", keys.len())?;
                    for k in keys.iter().take(LISTED) {
                        write!(f, "\n  {k}")?;
                    }
                    if keys.len() > LISTED {
                        write!(f, "\n  ... and {} more", keys.len() - LISTED)?;
                    }
                    Ok(())
                };
                list(f, "missing from the file", missing)?;
                list(
                    f,
                    "keys of the file that are not the reference network's",
                    unused,
                )?;
                write!(
                    f,
                    "\n(--allow-partial imports it anyway, leaving the missing parameters random)"
                )
            }
        }
    }
}

impl std::error::Error for ImportError {}

/// How many keys an error lists before "... and N more".
const LISTED: usize = 20;

/// The state dict of a reference checkpoint: its `model` entry, or the whole file when it
/// has none (a bare `torch.save(model.state_dict())`), with a `module.` prefix removed.
///
/// # Errors
/// [`ImportError::Read`] naming the file.
pub fn read_state_dict(path: &Path) -> Result<BTreeMap<String, TorchTensor>, ImportError> {
    let read_error = |e: &dyn fmt::Display| ImportError::Read {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    if !path.is_file() {
        return Err(read_error(&"no such file"));
    }
    let reader = match PytorchReader::with_top_level_key(path, "model") {
        Ok(r) => r,
        Err(burn::store::pytorch_reader::PytorchError::KeyNotFound(_)) => {
            PytorchReader::new(path).map_err(|e| read_error(&e))?
        }
        Err(e) => return Err(read_error(&e)),
    };
    let tensors = reader.into_tensors();
    if tensors.is_empty() {
        return Err(read_error(&"no tensors in the file's state dict"));
    }
    let all_wrapped = tensors.keys().all(|k| k.starts_with("module."));
    Ok(tensors
        .into_iter()
        .map(|(k, t)| {
            let k = match k.strip_prefix("module.") {
                Some(rest) if all_wrapped => rest.to_owned(),
                _ => k,
            };
            (k, t)
        })
        .collect())
}

/// The values of a float tensor of the file as `f32`.
fn read_f32(path: &Path, key: &str, t: &TorchTensor) -> Result<Vec<f32>, ImportError> {
    let err = |message: String| ImportError::Tensor {
        path: path.to_path_buf(),
        key: key.to_owned(),
        message,
    };
    let dtype = match t.dtype() {
        TorchDType::F32 => DType::F32,
        TorchDType::F64 => DType::F64,
        TorchDType::F16 => DType::F16,
        TorchDType::BF16 => DType::BF16,
        other => return Err(err(format!("expected a float tensor, found {other:?}"))),
    };
    let bytes = t.read().map_err(|e| err(e.to_string()))?;
    TensorData::from_bytes_vec(bytes, t.shape().to_vec(), dtype)
        .convert::<f32>()
        .try_into_vec::<f32>()
        .map_err(|e| err(format!("{e:?}")))
}

/// Reads a reference checkpoint into the [`StsuConfig::stsu_reference`] network on
/// `device`, and its refinement decoder into the [`RefineConfig::stsu_reference`] net when
/// the file has `coord_refiner.*` keys (see the [module docs](self)).
///
/// # Errors
/// [`ImportError::Read`] for a file that is not a PyTorch checkpoint, [`ImportError::Tensor`]
/// naming the key of a tensor of the wrong shape or type, [`ImportError::Incomplete`] when
/// parameters of the network (or of the refinement decoder) are left unset (unless
/// `allow_partial`).
pub fn import_stsu(
    path: &Path,
    options: ImportOptions,
    device: &Device,
) -> Result<Imported, ImportError> {
    let state = read_state_dict(path)?;
    let config = StsuConfig::stsu_reference();
    let mut model = config.init(device);
    let keys: Vec<&str> = state.keys().map(String::as_str).collect();
    let plan = plan(&keys);
    let (loaded, mut missing) = load_planned(&mut model, path, &state, &plan.targets, |_| true)?;
    let mut refine = None;
    let mut refine_loaded = 0;
    if !plan.refine.is_empty() {
        let refine_config = RefineConfig::stsu_reference(&config);
        let mut net = refine_config.init(device);
        let (n, refine_missing) = load_planned(&mut net, path, &state, &plan.refine, |_| true)?;
        refine_loaded = n;
        missing.extend(refine_missing.into_iter().map(|p| format!("refine.{p}")));
        refine = Some((net, refine_config));
    }
    if !missing.is_empty() && !options.allow_partial {
        return Err(ImportError::Incomplete {
            path: path.to_path_buf(),
            missing,
            unused: plan.unused,
        });
    }
    let report = ImportReport {
        file_tensors: state.len(),
        loaded,
        refine_loaded,
        skipped: plan.skipped,
        unused: plan.unused,
        missing,
    };
    Ok(Imported {
        model,
        config,
        refine,
        report,
    })
}

/// Loads the reference code's DeepLab checkpoint (`deeplab.pth`: the state dict of its
/// `SPPNet`, trained on Cityscapes; keys `encoder.*`, `spp.*`, and a decoder and logits
/// STSU does not use) into `model`'s Xception-65 backbone and, when the model has the
/// reference's separable ASPP, its ASPP: the backbone initialisation the reference
/// recommends for training.
///
/// # Errors
/// As [`import_stsu`]; [`ImportError::Incomplete`] when a backbone (or separable ASPP)
/// parameter has no tensor in the file, or the model's backbone is not Xception-65.
pub fn import_deeplab(model: &mut Stsu, path: &Path) -> Result<ImportReport, ImportError> {
    if !matches!(model.backbone, crate::backbone::Backbone::Xception65(_)) {
        return Err(ImportError::Read {
            path: path.to_path_buf(),
            message:
                "a DeepLab (Xception-65) checkpoint needs a model with the Xception65 backbone"
                    .into(),
        });
    }
    let state = read_state_dict(path)?;
    let with_aspp = model.head.aspp.is_separable();
    let scope = |p: &str| p.starts_with("backbone.") || (with_aspp && p.starts_with("head.aspp."));
    let renamed: BTreeMap<String, TorchTensor> = state
        .iter()
        .map(|(k, t)| (format!("{BACKBONE}{k}"), t.clone()))
        .collect();
    let keys: Vec<&str> = renamed.keys().map(String::as_str).collect();
    let mut plan = plan(&keys);
    // The segmentation decoder and classifier of the DeepLab net, and its ASPP when ours
    // is not the reference's, are not part of the STSU network.
    let (unused, not_stsu): (Vec<String>, Vec<String>) = plan.unused.drain(..).partition(|k| {
        !(k.starts_with("backbone.0.decoder.") || k.starts_with("backbone.0.logits."))
    });
    plan.skipped.extend(
        not_stsu
            .into_iter()
            .map(|k| (k, "DeepLab decoder or classifier")),
    );
    plan.unused = unused;
    if !with_aspp {
        let (aspp, rest): (Vec<Target>, Vec<Target>) = plan
            .targets
            .drain(..)
            .partition(|t| t.path.starts_with("head."));
        plan.targets = rest;
        plan.skipped.extend(
            aspp.into_iter()
                .map(|t| (t.source, "ASPP of another layout")),
        );
    }
    let (loaded, missing) = load_planned(model, path, &renamed, &plan.targets, scope)?;
    if !missing.is_empty() || !plan.unused.is_empty() {
        return Err(ImportError::Incomplete {
            path: path.to_path_buf(),
            missing,
            unused: plan.unused,
        });
    }
    let strip = |k: String| k.strip_prefix(BACKBONE).map(str::to_owned).unwrap_or(k);
    Ok(ImportReport {
        file_tensors: state.len(),
        loaded,
        skipped: plan
            .skipped
            .into_iter()
            .map(|(k, why)| (strip(k), why))
            .collect(),
        refine_loaded: 0,
        unused: Vec::new(),
        missing: Vec::new(),
    })
}

/// Applies the tensors of `targets` to `model`, checking each shape; returns how many of
/// the model's parameters within `scope` were set and which were not.
fn load_planned<M: Module>(
    model: &mut M,
    path: &Path,
    state: &BTreeMap<String, TorchTensor>,
    targets: &[Target],
    scope: impl Fn(&str) -> bool,
) -> Result<(usize, Vec<String>), ImportError> {
    let expected: BTreeMap<String, Vec<usize>> = parameter_shapes(&*model)
        .into_iter()
        .filter(|(k, _)| scope(k))
        .collect();
    let mut tensors = Vec::with_capacity(targets.len());
    let mut set = BTreeSet::new();
    for target in targets {
        let t = &state[&target.source];
        let tensor_error = |message: String| ImportError::Tensor {
            path: path.to_path_buf(),
            key: target.source.clone(),
            message,
        };
        let shape = target_shape(target.transform, t.shape()).map_err(tensor_error)?;
        match expected.get(&target.path) {
            Some(want) if *want == shape => {}
            Some(want) => {
                return Err(tensor_error(format!(
                    "shape {:?} gives {shape:?} for {}, which is {want:?} in the reference network",
                    t.shape(),
                    target.path
                )));
            }
            None => {
                return Err(tensor_error(format!(
                    "maps to {}, which this network does not have (another configuration?)",
                    target.path
                )));
            }
        }
        let values = transform(
            target.transform,
            read_f32(path, &target.source, t)?,
            t.shape(),
        );
        tensors.push(bridge::from_data(
            TensorData::new(values, shape),
            target.path.clone(),
            None,
        ));
        set.insert(target.path.clone());
    }
    let result = model.apply(tensors, None, None, true);
    if let Some(e) = result.errors.first() {
        return Err(ImportError::Read {
            path: path.to_path_buf(),
            message: crate::checkpoint::apply_error(e),
        });
    }
    let missing = expected
        .keys()
        .filter(|k| !set.contains(*k))
        .cloned()
        .collect();
    Ok((set.len(), missing))
}
