//! Exports for peers outside burn: the weights of a [`Stsu`] in PyTorch's conventions and
//! named input / output tensors, both as safetensors.
//!
//! The PyTorch reference of the network (`bench/stsu_torch.py`) loads these to check that
//! it computes the same outputs from the same weights and inputs (parity), and to time the
//! same network (the side-by-side benchmark).
//!
//! - [`torch_weights`]: every parameter and batch-norm buffer, named by its burn path with
//!   enum variants left out (`backbone.features.3.dw.conv.weight`), laid out as PyTorch
//!   lays them out: linear weights `[out, in]` (burn: `[in, out]`), norms' `gamma` /
//!   `beta` named `weight` / `bias`. A PyTorch module with the same attribute names loads
//!   it with `load_state_dict`.
//! - [`ParityTensors`]: an input batch and the network's outputs (every output of every
//!   decoder layer), named `images`, `intrinsics`, `camera_height`, `left_hand_traffic`
//!   (1.0 for left-hand traffic), `lanes.logits`, `lanes.control`, `lanes.assoc_features`,
//!   `lanes.assoc_logits`, `objects.logits`, `objects.boxes`, and `aux.{i}.lanes.*`,
//!   `aux.{i}.objects.*` for the earlier decoder layers.
//!
//! [`write_reference_dir`] writes both, with the config, into the directory the reference
//! reads (each file atomically, through `scene::write_bytes_atomic`):
//!
//! ```text
//! DIR/config.json          the resolved StsuConfig (as in a checkpoint)
//! DIR/weights.safetensors  torch_weights
//! DIR/io.safetensors       ParityTensors of the given input
//! ```

use std::path::{Path, PathBuf};

use burn::module::Param;
use burn::prelude::*;
use burn::store::{BurnToPyTorchAdapter, ModuleSnapshot, SafetensorsStore};

use crate::config::StsuConfig;
use crate::input::StsuInput;
use crate::output::{LaneOutput, ObjectOutput, StsuOutput};
use crate::stsu::Stsu;

/// Why an export failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// burn-store could not serialise the tensors.
    #[error("cannot serialise the tensors as safetensors: {0}")]
    Safetensors(String),
    /// A file could not be written.
    #[error("{}: {message}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
}

/// The config file of [`write_reference_dir`].
pub const CONFIG_FILE: &str = "config.json";
/// The weights file of [`write_reference_dir`].
pub const WEIGHTS_FILE: &str = "weights.safetensors";
/// The input / output file of [`write_reference_dir`].
pub const IO_FILE: &str = "io.safetensors";

/// Runs `model` (built from `config`) on `input` and writes what the PyTorch reference
/// needs into `dir` (created if missing): the config, the weights and the input with the
/// outputs (see the [module docs](self)). Returns the outputs.
///
/// # Errors
/// [`ExportError::Io`] naming the file that could not be written, or
/// [`ExportError::Safetensors`].
pub fn write_reference_dir(
    dir: &Path,
    model: &Stsu,
    config: &StsuConfig,
    input: &StsuInput,
) -> Result<StsuOutput, ExportError> {
    std::fs::create_dir_all(dir).map_err(|e| ExportError::Io {
        path: dir.to_path_buf(),
        message: format!("cannot create the directory: {e}"),
    })?;
    let output = model.forward(input.clone());
    let write = |name: &str, bytes: &[u8]| {
        let path = dir.join(name);
        scene::write_bytes_atomic(&path, bytes).map_err(|e| ExportError::Io {
            path,
            message: e.to_string(),
        })
    };
    write(CONFIG_FILE, burn::config::config_to_json(config).as_bytes())?;
    write(WEIGHTS_FILE, &torch_weights(model)?)?;
    write(IO_FILE, &ParityTensors::new(input, &output).to_bytes()?)?;
    Ok(output)
}

/// The weights of `model` as safetensors bytes in PyTorch's layout (see the
/// [module docs](self)).
///
/// # Errors
/// [`ExportError::Safetensors`] when burn-store fails.
pub fn torch_weights(model: &Stsu) -> Result<Vec<u8>, ExportError> {
    let mut store = SafetensorsStore::from_bytes(None)
        .skip_enum_variants(true)
        .with_to_adapter(BurnToPyTorchAdapter);
    model
        .save_into(&mut store)
        .and_then(|()| store.get_bytes())
        .map_err(|e| ExportError::Safetensors(e.to_string()))
}

/// The lane outputs of one decoder layer as parameters (names as [`LaneOutput`]'s fields).
#[derive(Module, Debug)]
pub struct LaneTensors {
    /// `[B, N, 2]`.
    pub logits: Param<Tensor<3>>,
    /// `[B, N, R, 2]`.
    pub control: Param<Tensor<4>>,
    /// `[B, N, delta]`.
    pub assoc_features: Param<Tensor<3>>,
    /// `[B, N, N]`.
    pub assoc_logits: Param<Tensor<3>>,
}

/// The object outputs of one decoder layer (names as [`ObjectOutput`]'s fields).
#[derive(Module, Debug)]
pub struct ObjectTensors {
    /// `[B, M, C + 1]`.
    pub logits: Param<Tensor<3>>,
    /// `[B, M, 5]`.
    pub boxes: Param<Tensor<3>>,
}

/// One earlier decoder layer's outputs.
#[derive(Module, Debug)]
pub struct AuxTensors {
    /// The lane branch.
    pub lanes: LaneTensors,
    /// The object branch.
    pub objects: ObjectTensors,
}

/// An input batch and the outputs computed from it, as one module so that burn-store
/// writes it as a safetensors file (see the [module docs](self) for the names).
#[derive(Module, Debug)]
pub struct ParityTensors {
    /// `[B, 3, H, W]`, RGB in `[0, 1]`.
    pub images: Param<Tensor<4>>,
    /// `[B, 4]`: `fx, fy, cx, cy` at the images' size.
    pub intrinsics: Param<Tensor<2>>,
    /// `[B]`, metres.
    pub camera_height: Param<Tensor<1>>,
    /// `[B]`: 1.0 for left-hand traffic, 0.0 for right-hand.
    pub left_hand_traffic: Param<Tensor<1>>,
    /// The last decoder layer's lane outputs.
    pub lanes: LaneTensors,
    /// The last decoder layer's object outputs.
    pub objects: ObjectTensors,
    /// The earlier decoder layers, first first.
    pub aux: Vec<AuxTensors>,
}

/// An input batch alone, with the names of [`ParityTensors`]'s inputs (the training
/// benchmark writes one per step).
#[derive(Module, Debug)]
pub struct InputTensors {
    /// `[B, 3, H, W]`, RGB in `[0, 1]`.
    pub images: Param<Tensor<4>>,
    /// `[B, 4]`: `fx, fy, cx, cy` at the images' size.
    pub intrinsics: Param<Tensor<2>>,
    /// `[B]`, metres.
    pub camera_height: Param<Tensor<1>>,
    /// `[B]`: 1.0 for left-hand traffic, 0.0 for right-hand.
    pub left_hand_traffic: Param<Tensor<1>>,
}

impl InputTensors {
    /// The tensors of `input`.
    pub fn new(input: &StsuInput) -> Self {
        InputTensors {
            images: param(&input.images),
            intrinsics: param(&input.intrinsics),
            camera_height: param(&input.camera_height),
            left_hand_traffic: param(&input.left_hand_traffic.clone().float()),
        }
    }

    /// The tensors as safetensors bytes.
    ///
    /// # Errors
    /// [`ExportError::Safetensors`] when burn-store fails.
    pub fn to_bytes(&self) -> Result<Vec<u8>, ExportError> {
        let mut store = SafetensorsStore::from_bytes(None);
        self.save_into(&mut store)
            .and_then(|()| store.get_bytes())
            .map_err(|e| ExportError::Safetensors(e.to_string()))
    }
}

fn param<const D: usize>(t: &Tensor<D>) -> Param<Tensor<D>> {
    Param::from_tensor(t.clone())
}

impl LaneTensors {
    fn new(o: &LaneOutput) -> Self {
        LaneTensors {
            logits: param(&o.logits),
            control: param(&o.control),
            assoc_features: param(&o.assoc_features),
            assoc_logits: param(&o.assoc_logits),
        }
    }
}

impl ObjectTensors {
    fn new(o: &ObjectOutput) -> Self {
        ObjectTensors {
            logits: param(&o.logits),
            boxes: param(&o.boxes),
        }
    }
}

impl ParityTensors {
    /// The tensors of `input` and of `output` (computed from it).
    pub fn new(input: &StsuInput, output: &StsuOutput) -> Self {
        ParityTensors {
            images: param(&input.images),
            intrinsics: param(&input.intrinsics),
            camera_height: param(&input.camera_height),
            left_hand_traffic: param(&input.left_hand_traffic.clone().float()),
            lanes: LaneTensors::new(&output.lanes),
            objects: ObjectTensors::new(&output.objects),
            aux: output
                .aux
                .iter()
                .map(|(l, o)| AuxTensors {
                    lanes: LaneTensors::new(l),
                    objects: ObjectTensors::new(o),
                })
                .collect(),
        }
    }

    /// The tensors as safetensors bytes.
    ///
    /// # Errors
    /// [`ExportError::Safetensors`] when burn-store fails.
    pub fn to_bytes(&self) -> Result<Vec<u8>, ExportError> {
        let mut store = SafetensorsStore::from_bytes(None);
        self.save_into(&mut store)
            .and_then(|()| store.get_bytes())
            .map_err(|e| ExportError::Safetensors(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::StsuConfig;
    use crate::input::SampleCamera;

    /// The names PyTorch will see: no enum variants, `weight` / `bias` for norms, linear
    /// weights transposed to `[out, in]`.
    #[test]
    fn torch_names_and_layouts() {
        let dev = Device::flex();
        let cfg = StsuConfig::tiny();
        let net = cfg.init(&dev);
        let bytes = torch_weights(&net).expect("export");
        let mut back = SafetensorsStore::from_bytes(Some(bytes));
        use burn::store::ModuleStore;
        let keys = back.keys().expect("keys");
        for k in [
            "backbone.conv1.weight",
            "backbone.bn1.weight",
            "backbone.bn1.running_var",
            "backbone.layer2.0.downsample.conv.weight",
            "head.aspp.atrous.2.bn.bias",
            "transformer.encoder.layers.0.self_attn.query.weight",
            "transformer.decoder.norm.weight",
            "query_embed.weight",
            "lane_head.assoc_classifier.layers.1.weight",
        ] {
            assert!(keys.iter().any(|x| x == k), "{k} missing from {keys:?}");
        }
        let d = cfg.transformer.d_model;
        let ff = back
            .get_tensor("transformer.encoder.layers.0.linear1.weight")
            .expect("read")
            .expect("present");
        assert_eq!(ff.shape.as_slice(), [cfg.transformer.d_ff, d]);

        let camera = geom::Pinhole {
            fx: 100.0,
            fy: 100.0,
            cx: 56.0,
            cy: 32.0,
            width: 0,
            height: 0,
        };
        let [h, w] = cfg.input_size;
        let input = StsuInput::new(
            Tensor::<4>::ones([1, 3, h, w], &dev),
            &[SampleCamera {
                camera,
                height: 1.5,
                left_hand_traffic: true,
            }],
        );
        let out = net.forward(input.clone());
        let io = ParityTensors::new(&input, &out).to_bytes().expect("io");
        let mut io = SafetensorsStore::from_bytes(Some(io));
        let keys = io.keys().expect("keys");
        for k in [
            "images",
            "left_hand_traffic",
            "lanes.assoc_logits",
            "objects.boxes",
        ] {
            assert!(keys.iter().any(|x| x == k), "{k} missing from {keys:?}");
        }
    }
}
