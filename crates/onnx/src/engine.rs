//! [`OrtEngine`]: an exported model run by ONNX Runtime, returning the burn model's typed
//! outputs.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use burn::prelude::*;
use model::{LaneOutput, ObjectOutput, StsuConfig, StsuOutput};
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::Tensor as OrtTensor;
use prost::Message;

use crate::export::{ENDPOINTS_OUTPUT, INPUTS, META_CONFIG, META_INPUT_SIZE, OUTPUTS};
use crate::proto::ModelProto;

/// The library file name `scripts/fetch-onnxruntime.sh` unpacks.
pub const LIBRARY_FILE: &str = "libonnxruntime.so";

/// Why the engine cannot be built or run.
#[derive(Debug, thiserror::Error)]
pub enum OrtError {
    /// No ONNX Runtime library was found.
    #[error(
        "no ONNX Runtime library: looked for {0}; run scripts/fetch-onnxruntime.sh or give the library's path"
    )]
    NoLibrary(String),
    /// The library could not be loaded.
    #[error("{path}: cannot load the ONNX Runtime library: {message}")]
    Load {
        /// The library.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// ONNX Runtime is already loaded from another file in this process.
    #[error("ONNX Runtime is already loaded from {loaded}; cannot also load {requested}")]
    OtherLibrary {
        /// The library in use.
        loaded: PathBuf,
        /// The library asked for.
        requested: PathBuf,
    },
    /// The model file could not be read or is not one of ours.
    #[error("{path}: {message}")]
    Model {
        /// The model file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// An input does not fit the model.
    #[error("bad input: {0}")]
    Input(String),
    /// ONNX Runtime reported an error.
    #[error("ONNX Runtime: {0}")]
    Runtime(String),
}

fn rt(e: impl std::fmt::Display) -> OrtError {
    OrtError::Runtime(e.to_string())
}

/// How to run the model.
#[derive(Clone, Debug, Default)]
pub struct EngineOptions {
    /// The ONNX Runtime library; `None`: [`default_library_path`].
    pub library: Option<PathBuf>,
    /// Threads inside an operator (0: ONNX Runtime's default, all cores).
    pub intra_threads: usize,
    /// Register the CUDA execution provider first (needs the `cuda` feature and a CUDA
    /// build of the library; ONNX Runtime falls back to the CPU when it is unavailable).
    pub cuda: bool,
}

/// Where the library is looked for when none is given: `$ORT_DYLIB_PATH`, else
/// `<repo>/.cache/onnxruntime/libonnxruntime.so` (what `scripts/fetch-onnxruntime.sh`
/// unpacks), else the same under the current directory. `None` when none exists.
pub fn default_library_path() -> Option<PathBuf> {
    candidates().into_iter().find(|p| p.is_file())
}

fn candidates() -> Vec<PathBuf> {
    let mut c = Vec::new();
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        c.push(PathBuf::from(p));
    }
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    c.push(repo.join(".cache/onnxruntime").join(LIBRARY_FILE));
    c.push(PathBuf::from(".cache/onnxruntime").join(LIBRARY_FILE));
    c
}

/// The one ONNX Runtime environment of the process and the library it came from (ONNX
/// Runtime allows one environment per process).
static ENVIRONMENT: Mutex<Option<(PathBuf, ort::environment::Environment)>> = Mutex::new(None);

fn environment(library: &Path) -> Result<ort::environment::Environment, OrtError> {
    let mut guard = ENVIRONMENT.lock().unwrap_or_else(|p| p.into_inner());
    if let Some((loaded, env)) = guard.as_ref() {
        let same = loaded == library
            || std::fs::canonicalize(loaded).ok() == std::fs::canonicalize(library).ok();
        if !same {
            return Err(OrtError::OtherLibrary {
                loaded: loaded.clone(),
                requested: library.to_path_buf(),
            });
        }
        return Ok(env.clone());
    }
    let load = |e: &dyn std::fmt::Display| OrtError::Load {
        path: library.to_path_buf(),
        message: e.to_string(),
    };
    let env = ort::init_from(library)
        .map_err(|e| load(&e))?
        .with_name("bevgraph")
        .build()
        .map_err(|e| load(&e))?;
    *guard = Some((library.to_path_buf(), env.clone()));
    Ok(env)
}

/// One output as host data: its shape and its elements, row-major.
pub type HostArray = (Vec<usize>, Vec<f32>);

/// The library of `options`, or the default one.
fn library(options: &EngineOptions) -> Result<PathBuf, OrtError> {
    let library = match &options.library {
        Some(p) => p.clone(),
        None => default_library_path().ok_or_else(|| {
            OrtError::NoLibrary(
                candidates()
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", "),
            )
        })?,
    };
    if !library.is_file() {
        return Err(OrtError::NoLibrary(library.display().to_string()));
    }
    Ok(library)
}

/// A session builder with the options' threads and execution providers.
fn session_builder(
    options: &EngineOptions,
) -> Result<ort::session::builder::SessionBuilder, OrtError> {
    let env = environment(&library(options)?)?;
    let mut builder = Session::builder(&env)
        .map_err(rt)?
        .with_optimization_level(GraphOptimizationLevel::Level3)
        .map_err(rt)?;
    if options.intra_threads > 0 {
        builder = builder
            .with_intra_threads(options.intra_threads)
            .map_err(rt)?;
    }
    if options.cuda {
        builder = with_cuda(builder)?;
    }
    Ok(builder)
}

/// The f32 GEMM speed of ONNX Runtime with `options`: the best of `runs` products of two
/// `n x n` matrices ([`crate::matmul_model`]), in GFLOP/s (`2 n^3` per product).
///
/// # Errors
/// As [`OrtEngine::new`].
pub fn gemm_gflops(options: &EngineOptions, n: usize, runs: usize) -> Result<f64, OrtError> {
    let bytes = crate::matmul_model(n).encode_to_vec();
    let mut session = session_builder(options)?
        .commit_from_memory(&bytes)
        .map_err(rt)?;
    let a: Vec<f32> = (0..n * n).map(|i| ((i % 5) as f32 - 2.0) * 0.1).collect();
    let mut best = f64::INFINITY;
    for _ in 0..runs.max(1) + 1 {
        let input = OrtTensor::from_array(([n, n], a.clone())).map_err(rt)?;
        let t = std::time::Instant::now();
        let out = session.run(ort::inputs!["a" => input]).map_err(rt)?;
        let secs = t.elapsed().as_secs_f64();
        drop(out);
        best = best.min(secs);
    }
    Ok(2.0 * (n as f64).powi(3) / best / 1e9)
}

/// An exported STSU model in an ONNX Runtime session.
pub struct OrtEngine {
    session: Session,
    config: StsuConfig,
    input_size: [usize; 2],
}

impl std::fmt::Debug for OrtEngine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OrtEngine")
            .field("input_size", &self.input_size)
            .finish_non_exhaustive()
    }
}

impl OrtEngine {
    /// Loads the library (once per process) and the model file written by
    /// [`crate::export`] (its metadata carries the config and the input size).
    ///
    /// # Errors
    /// [`OrtError`] naming the library or the model file.
    pub fn new(model: &Path, options: &EngineOptions) -> Result<Self, OrtError> {
        let bytes = std::fs::read(model).map_err(|e| OrtError::Model {
            path: model.to_path_buf(),
            message: format!("cannot read the file: {e}"),
        })?;
        Self::from_bytes(&bytes, options).map_err(|e| match e {
            OrtError::Model { message, .. } => OrtError::Model {
                path: model.to_path_buf(),
                message,
            },
            e => e,
        })
    }

    /// [`OrtEngine::new`] from the file's bytes.
    ///
    /// # Errors
    /// As [`OrtEngine::new`] (the model's path is empty in the messages).
    pub fn from_bytes(bytes: &[u8], options: &EngineOptions) -> Result<Self, OrtError> {
        let bad = |message: String| OrtError::Model {
            path: PathBuf::new(),
            message,
        };
        let proto = ModelProto::decode(bytes).map_err(|e| bad(format!("not an ONNX file: {e}")))?;
        let meta = |key: &str| {
            proto
                .metadata_props
                .iter()
                .find(|p| p.key.as_deref() == Some(key))
                .and_then(|p| p.value.clone())
                .ok_or_else(|| {
                    bad(format!(
                        "no {key:?} metadata: not a file written by `bevgraph export`"
                    ))
                })
        };
        let config = StsuConfig::read_stored(meta(META_CONFIG)?.as_bytes())
            .map_err(|e| bad(format!("metadata {META_CONFIG:?}: {e}")))?;
        let size = meta(META_INPUT_SIZE)?;
        let input_size = size
            .split_once('x')
            .and_then(|(h, w)| Some([h.parse().ok()?, w.parse().ok()?]))
            .ok_or_else(|| {
                bad(format!(
                    "metadata {META_INPUT_SIZE:?}: expected HxW, found {size:?}"
                ))
            })?;

        let session = session_builder(options)?
            .commit_from_memory(bytes)
            .map_err(rt)?;
        Ok(OrtEngine {
            session,
            config,
            input_size,
        })
    }

    /// The engine for the checkpoint network `net` built from `cfg`: the model file `model`
    /// (`bevgraph export` of this checkpoint: its stored config and input size must be the
    /// checkpoint's), or without one `net` exported in memory with ONNX Runtime's fused
    /// attention (the faster graph there).
    ///
    /// # Errors
    /// As [`OrtEngine::new`]; [`OrtError::Model`] for a model file of another config or
    /// input size, or a network the writer cannot export.
    pub fn for_checkpoint(
        net: &model::Stsu,
        cfg: &StsuConfig,
        model: Option<&Path>,
        options: &EngineOptions,
    ) -> Result<Self, OrtError> {
        let Some(path) = model else {
            let export_options = crate::ExportOptions {
                attention: crate::AttentionOps::OrtFused,
                ..Default::default()
            };
            let exported =
                crate::export(net, cfg, &export_options).map_err(|e| OrtError::Model {
                    path: PathBuf::new(),
                    message: format!("exporting the checkpoint for ONNX Runtime: {e}"),
                })?;
            return Self::from_bytes(&exported.to_bytes(), options);
        };
        let engine = Self::new(path, options)?;
        let mismatch = |message: String| OrtError::Model {
            path: path.to_path_buf(),
            message,
        };
        if burn::config::config_to_json(&engine.config) != burn::config::config_to_json(cfg) {
            return Err(mismatch(
                "the model file was exported from another config than the checkpoint's".into(),
            ));
        }
        if engine.input_size != cfg.input_size {
            return Err(mismatch(format!(
                "exported for {:?} inputs, the checkpoint runs at {:?}",
                engine.input_size, cfg.input_size
            )));
        }
        Ok(engine)
    }

    /// The config stored in the model file.
    pub fn config(&self) -> &StsuConfig {
        &self.config
    }

    /// The input size `[H, W]` the model was exported for.
    pub fn input_size(&self) -> [usize; 2] {
        self.input_size
    }

    /// Runs a batch given as host arrays and returns the six outputs as host arrays
    /// (shape, row-major data) in the order of [`OUTPUTS`], then [`ENDPOINTS_OUTPUT`] when
    /// the graph has it.
    ///
    /// # Shapes
    /// - `images`: `B x 3 x H x W` RGB in `[0, 1]` (`H x W` = [`OrtEngine::input_size`])
    /// - `intrinsics`: `B x 4`; `camera_height`, `left_hand_traffic`: `B`
    ///
    /// # Errors
    /// [`OrtError::Input`] for arrays of the wrong size, [`OrtError::Runtime`] otherwise.
    pub fn run_host(
        &mut self,
        images: Vec<f32>,
        intrinsics: Vec<f32>,
        camera_height: Vec<f32>,
        left_hand_traffic: Vec<bool>,
    ) -> Result<Vec<HostArray>, OrtError> {
        let b = camera_height.len();
        let [h, w] = self.input_size;
        if b == 0
            || images.len() != b * 3 * h * w
            || intrinsics.len() != 4 * b
            || left_hand_traffic.len() != b
        {
            return Err(OrtError::Input(format!(
                "expected {b} images of 3 x {h} x {w}, {b} x 4 intrinsics and {b} traffic sides, got {} image values, {} intrinsics, {} sides",
                images.len(),
                intrinsics.len(),
                left_hand_traffic.len()
            )));
        }
        let inputs = ort::inputs![
            INPUTS[0] => OrtTensor::from_array(([b, 3, h, w], images)).map_err(rt)?,
            INPUTS[1] => OrtTensor::from_array(([b, 4], intrinsics)).map_err(rt)?,
            INPUTS[2] => OrtTensor::from_array(([b], camera_height)).map_err(rt)?,
            INPUTS[3] => OrtTensor::from_array(([b], left_hand_traffic)).map_err(rt)?,
        ];
        let outputs = self.session.run(inputs).map_err(rt)?;
        let names = OUTPUTS
            .iter()
            .copied()
            .chain(outputs.get(ENDPOINTS_OUTPUT).map(|_| ENDPOINTS_OUTPUT));
        names
            .map(|name| {
                let (shape, data) = outputs[name].try_extract_tensor::<f32>().map_err(rt)?;
                let shape: Vec<usize> = shape.iter().map(|&d| d as usize).collect();
                Ok((shape, data.to_vec()))
            })
            .collect()
    }

    /// Runs a batch and returns the burn model's typed outputs on `device` (no auxiliary
    /// layers), ready for [`model::PostProcess::forward`].
    ///
    /// # Errors
    /// As [`OrtEngine::run_host`].
    pub fn run(
        &mut self,
        input: &model::StsuInput,
        device: &Device,
    ) -> Result<StsuOutput, OrtError> {
        let read = |t: Tensor<2>| t.into_data().convert::<f32>().try_into_vec::<f32>();
        let images = input
            .images
            .clone()
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .map_err(|e| OrtError::Input(format!("images: {e:?}")))?;
        let intrinsics = read(input.intrinsics.clone())
            .map_err(|e| OrtError::Input(format!("intrinsics: {e:?}")))?;
        let heights = read(input.camera_height.clone().unsqueeze::<2>())
            .map_err(|e| OrtError::Input(format!("camera_height: {e:?}")))?;
        let left = input
            .left_hand_traffic
            .clone()
            .into_data()
            .convert::<bool>()
            .try_into_vec::<bool>()
            .map_err(|e| OrtError::Input(format!("left_hand_traffic: {e:?}")))?;
        let outs = self.run_host(images, intrinsics, heights, left)?;
        to_output(outs, device)
    }
}

#[cfg(feature = "cuda")]
fn with_cuda(
    builder: ort::session::builder::SessionBuilder,
) -> Result<ort::session::builder::SessionBuilder, OrtError> {
    builder
        .with_execution_providers([ort::ep::CUDA::default().build()])
        .map_err(rt)
}

#[cfg(not(feature = "cuda"))]
fn with_cuda(
    _builder: ort::session::builder::SessionBuilder,
) -> Result<ort::session::builder::SessionBuilder, OrtError> {
    Err(OrtError::Runtime(
        "the CUDA execution provider needs bevgraph built with the `ort-cuda` feature".to_owned(),
    ))
}

/// Host arrays in [`OUTPUTS`] order to [`StsuOutput`].
fn to_output(mut outs: Vec<HostArray>, device: &Device) -> Result<StsuOutput, OrtError> {
    const RANKS: [usize; 6] = [3, 4, 3, 3, 3, 3];
    if !(RANKS.len()..=RANKS.len() + 1).contains(&outs.len()) {
        return Err(OrtError::Runtime(format!(
            "expected {} outputs (and {ENDPOINTS_OUTPUT}), got {}",
            RANKS.len(),
            outs.len()
        )));
    }
    let extra = if outs.len() > RANKS.len() {
        outs.pop()
    } else {
        None
    };
    let endpoints = match extra {
        Some((s, d)) if s.len() == 4 && s.iter().product::<usize>() == d.len() => Some(
            Tensor::<4>::from_data(TensorData::new(d, [s[0], s[1], s[2], s[3]]), device),
        ),
        Some((s, _)) => {
            return Err(OrtError::Runtime(format!(
                "output {ENDPOINTS_OUTPUT}: expected rank 4, got shape {s:?}"
            )));
        }
        None => None,
    };
    for ((s, d), (rank, name)) in outs.iter().zip(RANKS.into_iter().zip(OUTPUTS)) {
        if s.len() != rank || s.iter().product::<usize>() != d.len() {
            return Err(OrtError::Runtime(format!(
                "output {name}: expected rank {rank}, got shape {s:?} with {} values",
                d.len()
            )));
        }
    }
    let mut it = outs.into_iter();
    let mut t3 = || {
        let (s, d) = it.next().unwrap_or_default();
        Tensor::<3>::from_data(TensorData::new(d, [s[0], s[1], s[2]]), device)
    };
    let logits = t3();
    let (s, d) = it.next().unwrap_or_default();
    let control = Tensor::<4>::from_data(TensorData::new(d, [s[0], s[1], s[2], s[3]]), device);
    let mut t3 = || {
        let (s, d) = it.next().unwrap_or_default();
        Tensor::<3>::from_data(TensorData::new(d, [s[0], s[1], s[2]]), device)
    };
    let assoc_features = t3();
    let assoc_logits = t3();
    let object_logits = t3();
    let boxes = t3();
    Ok(StsuOutput {
        lanes: LaneOutput {
            logits,
            endpoints,
            control,
            assoc_features,
            assoc_logits,
        },
        objects: ObjectOutput {
            logits: object_logits,
            boxes,
        },
        aux: Vec::new(),
    })
}
