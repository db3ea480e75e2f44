//! `bevgraph.Model`: a checkpoint's network on the CPU, burn's (`flex` backend) or ONNX
//! Runtime's, images in, scenes out, by the steps `bevgraph predict` takes: the image resized
//! as the model was trained to see it, the camera scaled to the image, the forward pass, the
//! post-processing of the checkpoint's config. (Not yet: the refinement net's semantic map.)

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use burn::prelude::*;
use geom::Pinhole;
use image::RgbImage;
use model::{InputResize, PostProcess, SampleCamera, Stsu, StsuConfig, StsuInput};
use pyo3::prelude::*;
use pyo3::types::PyBytes;

use crate::error;

/// The network's engine.
// One per model, built once: boxing the network would buy nothing.
#[allow(clippy::large_enum_variant)]
enum Engine {
    /// burn on the CPU.
    Burn(Stsu),
    /// ONNX Runtime (its session runs one batch at a time).
    Ort(Mutex<onnx::OrtEngine>),
}

/// A loaded checkpoint.
#[pyclass(name = "_Model", frozen)]
pub struct Model {
    engine: Engine,
    cfg: StsuConfig,
    post: PostProcess,
    device: Device,
}

/// One image to predict: its pixels and its camera.
pub struct Job {
    token: String,
    image: RgbImage,
    camera: SampleCamera,
}

impl Model {
    /// `img` as the network's input pixels, channel-major in [0, 1] (as `bevgraph predict`).
    fn pixels(&self, img: &RgbImage, w: u32, h: u32) -> Vec<f32> {
        match self.cfg.input_resize {
            InputResize::Triangle => dataset::chw_pixels(&dataset::input_image(img, w, h)),
            InputResize::OpencvBilinear => dataset::opencv_bilinear_chw(img, w, h),
        }
    }

    /// The scenes of `jobs`, `batch` images at a time.
    fn run(&self, jobs: &[Job], batch: usize) -> Result<Vec<scene::Scene>, String> {
        let [h, w] = self.cfg.input_size;
        let (hu, wu) = (
            u32::try_from(h).map_err(|e| e.to_string())?,
            u32::try_from(w).map_err(|e| e.to_string())?,
        );
        let mut scenes = Vec::with_capacity(jobs.len());
        for chunk in jobs.chunks(batch.max(1)) {
            let mut pixels = Vec::with_capacity(chunk.len() * 3 * h * w);
            for j in chunk {
                pixels.extend(self.pixels(&j.image, wu, hu));
            }
            let cameras: Vec<SampleCamera> = chunk.iter().map(|j| j.camera).collect();
            let images = Tensor::<4>::from_data(
                TensorData::new(pixels, [chunk.len(), 3, h, w]),
                &self.device,
            );
            let input = StsuInput::new(images, &cameras);
            let output = match &self.engine {
                Engine::Burn(net) => net.forward(input),
                Engine::Ort(e) => e
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner)
                    .run(&input, &self.device)
                    .map_err(|e| e.to_string())?,
            };
            let tokens: Vec<&str> = chunk.iter().map(|j| j.token.as_str()).collect();
            scenes.extend(self.post.forward(&output, &tokens));
        }
        Ok(scenes)
    }
}

#[pymethods]
impl Model {
    /// Loads the checkpoint directory `path` (`config.json` + `model.bpk`) for `engine`
    /// (`burn` or `ort`); with `ort`: the model file `onnx` (default: the checkpoint exported
    /// in memory), the library `ort_library` (default: `$ORT_DYLIB_PATH`, then this
    /// checkout's `.cache/onnxruntime`), `threads` inside an operator (0: all cores).
    #[new]
    #[pyo3(signature = (path, engine, onnx=None, ort_library=None, threads=0))]
    fn new(
        py: Python<'_>,
        path: String,
        engine: &str,
        onnx: Option<String>,
        ort_library: Option<String>,
        threads: usize,
    ) -> PyResult<Model> {
        if engine != "burn" && engine != "ort" {
            return Err(error(format!(
                "engine: expected \"burn\" or \"ort\", found {engine:?}"
            )));
        }
        if engine == "burn" && (onnx.is_some() || ort_library.is_some() || threads != 0) {
            return Err(error(
                "onnx, ort_library and threads need engine=\"ort\" (burn uses every core)",
            ));
        }
        let ort = engine == "ort";
        py.detach(|| {
            let device = Device::flex();
            let (net, cfg) =
                model::checkpoint::load(Path::new(&path), &device).map_err(|e| e.to_string())?;
            let post = cfg
                .postprocess()
                .map_err(|e| format!("{path}: the checkpoint's config: {e}"))?;
            let net = net.valid();
            let engine = if ort {
                let options = onnx::EngineOptions {
                    library: ort_library.map(PathBuf::from),
                    intra_threads: threads,
                    cuda: false,
                };
                let e = onnx::OrtEngine::for_checkpoint(
                    &net,
                    &cfg,
                    onnx.as_deref().map(Path::new),
                    &options,
                )
                .map_err(|e| e.to_string())?;
                Engine::Ort(Mutex::new(e))
            } else {
                Engine::Burn(net)
            };
            Ok::<_, String>(Model {
                engine,
                cfg,
                post,
                device,
            })
        })
        .map_err(error)
    }

    /// The engine: `burn` or `ort`.
    #[getter]
    fn engine(&self) -> &'static str {
        match self.engine {
            Engine::Burn(_) => "burn",
            Engine::Ort(_) => "ort",
        }
    }

    /// The checkpoint's config as JSON text (`config.json`).
    fn config_json(&self) -> String {
        burn::config::config_to_json(&self.cfg)
    }

    /// Scenes (a JSON array) of `images`: per image `(token, source, camera)`, `source` a
    /// file path (`str`) or `(rgb bytes, width, height)`, `camera` `None` (nuScenes
    /// CAM_FRONT scaled to the image) or `(fx, fy, cx, cy, width, height)` (intrinsics at
    /// `width x height`, scaled to the image; 0 x 0: at the image's size); `camera_height`
    /// metres; `left_hand_traffic`.
    #[allow(clippy::type_complexity)]
    fn predict_json(
        &self,
        py: Python<'_>,
        images: Vec<(
            String,
            Bound<'_, PyAny>,
            Option<(f64, f64, f64, f64, u32, u32)>,
        )>,
        camera_height: f64,
        left_hand_traffic: bool,
        batch: usize,
    ) -> PyResult<String> {
        if !(camera_height.is_finite() && camera_height > 0.0) {
            return Err(error(format!(
                "camera_height: expected a positive number of metres, found {camera_height}"
            )));
        }
        let mut jobs = Vec::with_capacity(images.len());
        for (k, (token, source, camera)) in images.into_iter().enumerate() {
            let image = if let Ok(path) = source.extract::<String>() {
                py.detach(|| dataset::read_image(Path::new(&path)))
                    .map_err(error)?
            } else {
                let (bytes, w, h): (Bound<'_, PyBytes>, u32, u32) = source.extract()?;
                RgbImage::from_raw(w, h, bytes.as_bytes().to_vec()).ok_or_else(|| {
                    error(format!(
                        "images[{k}]: {} bytes are not a {w} x {h} RGB image",
                        bytes.as_bytes().len()
                    ))
                })?
            };
            let given = match camera {
                None => geom::NUSCENES_FRONT,
                Some((fx, fy, cx, cy, width, height)) => Pinhole {
                    fx,
                    fy,
                    cx,
                    cy,
                    width,
                    height,
                },
            };
            if ![given.fx, given.fy, given.cx, given.cy]
                .iter()
                .all(|v| v.is_finite())
                || given.fx <= 0.0
                || given.fy <= 0.0
            {
                return Err(error(format!(
                    "images[{k}]: camera: expected positive fx, fy and finite cx, cy, found {given:?}"
                )));
            }
            jobs.push(Job {
                token,
                camera: SampleCamera {
                    camera: given.resized_to(image.width(), image.height()),
                    height: camera_height,
                    left_hand_traffic,
                },
                image,
            });
        }
        let mut tokens = std::collections::HashSet::new();
        if let Some(j) = jobs.iter().find(|j| !tokens.insert(j.token.as_str())) {
            return Err(error(format!(
                "two images have the token {:?}: tokens must be unique",
                j.token
            )));
        }
        py.detach(|| {
            let scenes = self.run(&jobs, batch)?;
            serde_json::to_string(&scenes).map_err(|e| e.to_string())
        })
        .map_err(error)
    }
}
