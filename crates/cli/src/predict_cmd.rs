//! `bevgraph predict`: a checkpoint run on camera images (files, or a dataset's samples),
//! the outputs post-processed to scenes and written as JSON Lines; optionally a picture per
//! sample.

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use burn::prelude::*;
use clap::Args;
use dataset::Dataset;
use geom::{Pinhole, Roi};
use image::RgbImage;
use indicatif::{ProgressBar, ProgressStyle};
use model::refine::{RefineConfig, RefineInput, RefineNet};
use model::{PostProcess, SampleCamera, StsuInput};
use scene::{Scene, SemanticMap, SemanticRef};
use viz::{BevStyle, Ground, OverlayStyle, Selection, caption, caption_rgba, draw_bev};

pub const EXAMPLES: &str = "\
Examples:
  bevgraph predict --checkpoint runs/small --dataset data/synth-val --out pred.jsonl
  bevgraph eval --gt data/synth-val --pred pred.jsonl
  bevgraph predict --checkpoint runs/small --images photos/ --out pred.jsonl --viz viz/
  bevgraph predict --checkpoint runs/small --images a.jpg b.png \\
      --camera 1266.4,1266.4,816.3,491.5,1.51 --out pred.jsonl
  bevgraph predict --checkpoint runs/small --images frames/ --calib calib.json --out pred.jsonl

With --images the token of each scene is the file stem and every image is taken with the
camera of --camera (default: nuScenes CAM_FRONT, see --camera). With --dataset the cameras,
camera heights and traffic sides come from the samples and the tokens are theirs, so
`bevgraph eval --gt DIR --split S --pred OUT` scores the output directly. Images of any
size are resized (bilinear) to the model's input size, the intrinsics scaled alike.
--viz DIR writes DIR/<token>.png: the camera image with the predicted lanes and objects
projected onto it, beside the predicted BEV (lanes with score > 0.3, objects with score
>= 0.3; green dots mark where a centerline starts, red dots where it ends).

The refinement net (trained by `bevgraph train --stage refine` into RUN/refine/last) runs
when the checkpoint has one: CHECKPOINT/refine.json + refine.bpk, or RUN/refine/last for a
checkpoint RUN/best or RUN/last; --refine DIR names one, --no-refine turns it off. Its
semantic map of each sample is written to OUT.semantic/<token>.png (for --out OUT.jsonl:
16-bit grey, one 196 x 200 plane per class, stacked) and referenced from the scene's
\"semantic\" field; `bevgraph eval` scores it beside the raw boxes. --engine ort runs the
main network only: no semantic maps (a note on stderr).

--calib FILE gives each image its own camera. FILE is JSON, an object from image name to
entry, or JSON Lines (.jsonl), one entry per line with its image name in \"image\":

  {\"default\": {\"fx\": 1266.4, \"fy\": 1266.4, \"cx\": 816.3, \"cy\": 491.5,
               \"width\": 1600, \"height\": 900, \"camera_height\": 1.51},
   \"frame_0007.jpg\": {\"fx\": 1000, \"fy\": 1000, \"cx\": 640, \"cy\": 360,
                      \"camera_height\": 1.6, \"left_hand_traffic\": true}}

  {\"image\": \"frame_0007.jpg\", \"fx\": 1000, \"fy\": 1000, \"cx\": 640, \"cy\": 360}

An image is looked up by its file name, then by its stem; \"default\" (optional) serves the
others, and an image with neither is an error. fx, fy, cx, cy (pixels) are required; width
and height say at which image size they are given (default: the image's own size; they are
scaled to the image otherwise); camera_height in metres (default 1.51); left_hand_traffic
(default: --left-hand-traffic). Unknown fields are errors; errors name the file, the line or
entry and the field.";

/// nuScenes CAM_FRONT intrinsics (pixels, at 1600 x 900) and camera height (metres).
pub(crate) const NUSCENES_FRONT: (Pinhole, f64) =
    (geom::NUSCENES_FRONT, geom::NUSCENES_FRONT_HEIGHT);

/// Arguments of `bevgraph predict`.
#[derive(Debug, Args)]
pub struct PredictArgs {
    /// The checkpoint directory (config.json + model.bpk).
    #[arg(long, value_name = "DIR")]
    pub checkpoint: PathBuf,
    /// Camera images (JPEG or PNG, any size), or directories: all .jpg, .jpeg and .png
    /// files in them, sorted by name. The token of a scene is the file stem.
    #[arg(long, value_name = "FILE|DIR", num_args = 1.., required_unless_present = "dataset", conflicts_with = "dataset")]
    pub images: Vec<PathBuf>,
    /// A dataset directory: its samples' images, cameras, camera heights and traffic sides
    /// (see --split); the tokens are the samples'.
    #[arg(long, value_name = "DIR")]
    pub dataset: Option<PathBuf>,
    /// With --dataset: the split to run on (train, val, unassigned or all).
    #[arg(long, default_value = "val", value_parser = ["train", "val", "unassigned", "all"], requires = "dataset")]
    pub split: String,
    /// With --images: the camera as fx,fy,cx,cy[,height] — intrinsics in pixels at the
    /// images' own size, camera height above the ground in metres (default 1.51). Without
    /// it the defaults are nuScenes CAM_FRONT's (fx = fy = 1266.417, cx = 816.267,
    /// cy = 491.507 at 1600 x 900, height 1.51 m), scaled to each image's actual size.
    #[arg(long, value_name = "FX,FY,CX,CY[,H]", value_parser = parse_camera, conflicts_with = "dataset")]
    pub camera: Option<CameraArg>,
    /// With --images: a camera per image (intrinsics, size, camera height, traffic side)
    /// from a JSON or JSON Lines file; the format is below.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["dataset", "camera"])]
    pub calib: Option<PathBuf>,
    /// With --images: the images are of left-hand traffic (the second query set).
    #[arg(long, conflicts_with = "dataset")]
    pub left_hand_traffic: bool,
    /// Images per forward pass.
    #[arg(long, value_name = "N", default_value_t = 4, value_parser = clap::value_parser!(u64).range(1..))]
    pub batch: u64,
    /// The predicted scenes, JSON Lines (written atomically).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// Also write a picture per sample into DIR (created if missing): DIR/<token>.png.
    #[arg(long, value_name = "DIR")]
    pub viz: Option<PathBuf>,
    /// Predict at most the first N images.
    #[arg(long, value_name = "N")]
    pub limit: Option<usize>,
    /// The refinement net's checkpoint (refine.json + refine.bpk; default: the one of the
    /// checkpoint, see below).
    #[arg(long, value_name = "DIR", conflicts_with = "no_refine")]
    pub refine: Option<PathBuf>,
    /// Do not run the refinement net even when the checkpoint has one.
    #[arg(long)]
    pub no_refine: bool,
    /// Where the burn engine runs the network: auto (burn's choice: CUDA, then wgpu, then
    /// the CPU, of those built in), cpu, wgpu, cuda or cuda:N (wgpu and cuda need bevgraph
    /// built with `--features wgpu` / `--features cuda`).
    #[arg(long, value_name = "DEVICE", default_value = "auto")]
    pub device: model::DeviceSpec,
    /// The inference engine and its options.
    #[command(flatten)]
    pub engine: crate::predict_engine::EngineArgs,
}

/// The refinement net of a prediction, and where its maps go.
struct Refiner {
    net: RefineNet,
    cfg: RefineConfig,
    /// The model's classes: the planes of every map.
    classes: Vec<String>,
    /// `OUT.semantic`, and its name relative to the directory of `OUT`.
    dir: PathBuf,
    rel: String,
}

/// The refine checkpoint that goes with `checkpoint`: the directory itself, or
/// `RUN/refine/last` for `RUN/<name>` (where `bevgraph train --stage refine` writes it).
fn default_refine_dir(checkpoint: &Path) -> Option<PathBuf> {
    if model::refine::exists(checkpoint) {
        return Some(checkpoint.to_path_buf());
    }
    let run = checkpoint.parent()?;
    let dir = run.join(train::refine::REFINE_DIR).join(train::run::LAST);
    model::refine::exists(&dir).then_some(dir)
}

/// The directory `OUT.semantic` beside `--out OUT.jsonl` (the file name without its
/// extension) and that name, which the scenes' references start with.
fn semantic_dir(out: &Path) -> (PathBuf, String) {
    let stem = out
        .file_stem()
        .map_or_else(|| "pred".to_owned(), |s| s.to_string_lossy().into_owned());
    let rel = format!("{stem}.semantic");
    let dir = out.parent().unwrap_or(Path::new("")).join(&rel);
    (dir, rel)
}

/// Loads the refinement net `a` asks for, if any; `None` (with a note) for the ORT engine.
fn load_refiner(
    a: &PredictArgs,
    model_cfg: &model::StsuConfig,
    burn_engine: bool,
    device: &Device,
) -> Result<Option<Refiner>> {
    if a.no_refine {
        return Ok(None);
    }
    let Some(dir) = a
        .refine
        .clone()
        .or_else(|| default_refine_dir(&a.checkpoint))
    else {
        return Ok(None);
    };
    if !burn_engine {
        eprintln!(
            "note: --engine ort runs the main network only (the refinement net {} is not exported): no semantic maps written",
            dir.display()
        );
        return Ok(None);
    }
    let (net, cfg) = model::refine::load(&dir, device)
        .with_context(|| format!("loading the refinement net {}", dir.display()))?;
    cfg.check_fits(model_cfg).map_err(|m| {
        anyhow::anyhow!(
            "{}: the refinement net does not fit the checkpoint {}: {m}",
            dir.display(),
            a.checkpoint.display()
        )
    })?;
    if cfg.grid() != scene::semantic::GRID {
        bail!(
            "{}: the refinement net's grid is {:?}, semantic maps are {:?}",
            dir.display(),
            cfg.grid(),
            scene::semantic::GRID
        );
    }
    eprintln!(
        "refine: {} (semantic maps; --no-refine turns it off)",
        dir.display()
    );
    let (out_dir, rel) = semantic_dir(&a.out);
    Ok(Some(Refiner {
        net: net.valid(),
        cfg,
        classes: model_cfg.classes.clone(),
        dir: out_dir,
        rel,
    }))
}

impl Refiner {
    /// Writes the map of sample `b` of `probs` (`[B, C + 1, R, K]`, host) as
    /// `OUT.semantic/<name>.png`, references it from `scene` and returns it.
    fn write(&self, probs: &[f32], b: usize, scene: &mut Scene, name: &str) -> Result<SemanticMap> {
        let plane = self.cfg.grid()[0] * self.cfg.grid()[1];
        let c = self.classes.len();
        let start = b * (c + 1) * plane;
        let map =
            SemanticMap::from_probabilities(self.classes.clone(), &probs[start..start + c * plane])
                .with_context(|| format!("sample {:?}", scene.token))?;
        let file = format!("{name}.png");
        map.write(&self.dir.join(&file))?;
        scene.semantic = Some(SemanticRef {
            path: format!("{}/{file}", self.rel),
            classes: self.classes.clone(),
        });
        Ok(map)
    }
}

/// The value of `--camera`: intrinsics at the image's own size and the camera height.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraArg {
    /// `fx, fy, cx, cy` in pixels.
    pub intrinsics: [f64; 4],
    /// Camera height above the ground (metres).
    pub height: f64,
}

/// Parses `fx,fy,cx,cy[,height]`.
pub fn parse_camera(s: &str) -> Result<CameraArg, String> {
    let expected = || {
        format!("expected fx,fy,cx,cy[,height], e.g. 1266.4,1266.4,816.3,491.5,1.51, found {s:?}")
    };
    let values: Vec<f64> = s
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| expected())?;
    if !(values.len() == 4 || values.len() == 5) {
        return Err(expected());
    }
    if values.iter().any(|v| !v.is_finite()) {
        return Err(format!("expected finite numbers in --camera, found {s:?}"));
    }
    if values[0] <= 0.0 || values[1] <= 0.0 {
        return Err(format!(
            "expected positive focal lengths fx, fy in --camera, found {s:?}"
        ));
    }
    let height = values.get(4).copied().unwrap_or(NUSCENES_FRONT.1);
    if height <= 0.0 {
        return Err(format!(
            "expected a positive camera height (metres) in --camera, found {s:?}"
        ));
    }
    Ok(CameraArg {
        intrinsics: [values[0], values[1], values[2], values[3]],
        height,
    })
}

/// One image to predict.
struct Job {
    token: String,
    path: PathBuf,
    /// The camera at the image's own size; `None`: the `--images` camera, known once the
    /// image is read.
    camera: Option<Pinhole>,
    height: f64,
    ground: Ground,
    left_hand_traffic: bool,
}

/// Runs the prediction.
pub fn run(a: &PredictArgs) -> Result<()> {
    let device = a.device.device()?;
    let (net, cfg) = model::checkpoint::load(&a.checkpoint, &device)
        .with_context(|| format!("loading the checkpoint {}", a.checkpoint.display()))?;
    let mut engine = crate::predict_engine::Engine::new(&a.engine, net.valid(), &cfg)?;
    let burn_engine = matches!(engine, crate::predict_engine::Engine::Burn(_));
    let refiner = load_refiner(a, &cfg, burn_engine, &device)?;
    let post = cfg
        .postprocess()
        .with_context(|| format!("the config of the checkpoint {}", a.checkpoint.display()))?;
    let roi = post.config().roi();

    let mut jobs = match &a.dataset {
        Some(dir) => dataset_jobs(dir, &a.split, &cfg.classes)?,
        None => image_jobs(a)?,
    };
    jobs.truncate(a.limit.unwrap_or(usize::MAX));
    let mut seen = HashSet::new();
    for j in &jobs {
        if !seen.insert(j.token.as_str()) {
            bail!(
                "two images have the token {:?} (the file stem), e.g. {}: scene tokens must be unique",
                j.token,
                j.path.display()
            );
        }
    }
    if let Some(dir) = &a.viz {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create the viz directory", dir.display()))?;
    }

    let bar = ProgressBar::new(jobs.len() as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} predict [{bar:30}] {pos}/{len} {per_sec} eta {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let t0 = Instant::now();
    let mut scenes = Vec::with_capacity(jobs.len());
    let mut viz_names = HashSet::new();
    let mut map_names = HashSet::new();
    let batch = usize::try_from(a.batch).unwrap_or(usize::MAX);
    let result: Result<()> = (|| {
        for chunk in jobs.chunks_mut(batch) {
            let Batch {
                scenes: mut out,
                images,
                probs,
            } = predict_batch(
                &mut engine,
                refiner.as_ref(),
                &cfg.input_size,
                cfg.input_resize,
                chunk,
                &device,
                &post,
            )?;
            let mut maps = Vec::new();
            if let (Some(r), Some(probs)) = (&refiner, &probs) {
                for (b, scene) in out.iter_mut().enumerate() {
                    let name = unique_stem(&mut map_names, &scene.token);
                    maps.push(r.write(probs, b, scene, &name)?);
                }
            }
            if let Some(dir) = &a.viz {
                for (k, ((job, scene), img)) in chunk.iter().zip(&out).zip(images).enumerate() {
                    let picture = Picture {
                        job,
                        scene,
                        semantic: maps.get(k),
                    };
                    write_picture(dir, &picture, img, &roi, &mut viz_names)?;
                }
            }
            scenes.extend(out);
            bar.inc(chunk.len() as u64);
        }
        Ok(())
    })();
    bar.finish_and_clear();
    result?;
    let secs = t0.elapsed().as_secs_f64();
    scene::write_scenes(&a.out, &scenes)
        .with_context(|| format!("writing the predictions {}", a.out.display()))?;
    crate::outln!(
        "predicted {} scene{} to {} in {secs:.1} s: {:.2} images/s (batch {}, {})",
        scenes.len(),
        if scenes.len() == 1 { "" } else { "s" },
        a.out.display(),
        scenes.len() as f64 / secs.max(1e-9),
        a.batch,
        if burn_engine {
            format!("burn on {}", model::device::describe(&device))
        } else {
            "ONNX Runtime".to_owned()
        }
    );
    if let Some(r) = &refiner {
        crate::outln!(
            "wrote {} semantic maps to {}",
            scenes.len(),
            r.dir.display()
        );
    }
    if let Some(dir) = &a.viz {
        crate::outln!("wrote {} pictures to {}", scenes.len(), dir.display());
    }
    Ok(())
}

/// The samples of a dataset's split.
fn dataset_jobs(dir: &Path, split: &str, model_classes: &[String]) -> Result<Vec<Job>> {
    let ds =
        Dataset::open(dir).with_context(|| format!("opening the dataset {}", dir.display()))?;
    if ds.classes.names() != model_classes {
        eprintln!(
            "warning: the dataset {} has the classes {:?}, the model {:?}: `bevgraph eval` may reject the predictions",
            dir.display(),
            ds.classes.names(),
            model_classes
        );
    }
    let jobs: Vec<Job> = ds
        .samples
        .iter()
        .filter(|r| split == "all" || r.split.name() == split)
        .map(|r| Job {
            token: r.token.clone(),
            path: ds.image_path(r),
            camera: Some(r.camera),
            height: r.camera_height,
            ground: Ground {
                height: r.camera_height,
                pitch: r.pitch,
                roll: r.roll,
            },
            left_hand_traffic: r.left_hand_traffic,
        })
        .collect();
    if jobs.is_empty() {
        bail!(
            "{}: no samples in split {split:?} (the dataset has {} train, {} val, {} unassigned); use --split all|train|val|unassigned",
            dir.display(),
            ds.meta.counts.train,
            ds.meta.counts.val,
            ds.meta.counts.unassigned
        );
    }
    Ok(jobs)
}

/// The image files of `--images`, in order (directories expanded, sorted).
fn image_jobs(a: &PredictArgs) -> Result<Vec<Job>> {
    let mut files = Vec::new();
    for p in &a.images {
        if p.is_dir() {
            let mut found: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("{}: cannot list the directory", p.display()))?
                .map(|e| e.map(|e| e.path()))
                .collect::<std::io::Result<_>>()
                .with_context(|| format!("{}: cannot list the directory", p.display()))?;
            found.retain(|f| {
                f.is_file()
                    && f.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                        matches!(e.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png")
                    })
            });
            if found.is_empty() {
                bail!(
                    "{}: no .jpg, .jpeg or .png files in the directory",
                    p.display()
                );
            }
            found.sort();
            files.extend(found);
        } else if p.is_file() {
            files.push(p.clone());
        } else {
            bail!("{}: no such image file or directory", p.display());
        }
    }
    let height = a.camera.map_or(NUSCENES_FRONT.1, |c| c.height);
    if let Some(path) = &a.calib {
        let calib = Calib::read(path)?;
        return files
            .into_iter()
            .map(|path| {
                let e = calib.lookup(&path)?;
                Ok(Job {
                    token: token_of(&path),
                    camera: Some(e.camera),
                    height: e.camera_height,
                    ground: Ground::level(e.camera_height),
                    left_hand_traffic: e.left_hand_traffic.unwrap_or(a.left_hand_traffic),
                    path,
                })
            })
            .collect();
    }
    Ok(files
        .into_iter()
        .map(|path| Job {
            token: token_of(&path),
            path,
            camera: None,
            height,
            ground: Ground::level(height),
            left_hand_traffic: a.left_hand_traffic,
        })
        .map(|mut j| {
            if let Some(c) = a.camera {
                // The size is filled in when the image is read.
                let [fx, fy, cx, cy] = c.intrinsics;
                j.camera = Some(Pinhole {
                    fx,
                    fy,
                    cx,
                    cy,
                    width: 0,
                    height: 0,
                });
            }
            j
        })
        .collect())
}

/// The scene token of an image file: its stem.
fn token_of(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// One camera of a `--calib` file.
#[derive(Clone, Copy, Debug, PartialEq)]
struct CalibEntry {
    /// The intrinsics; `width` / `height` 0 when not given (the image's own size).
    camera: Pinhole,
    /// Metres above the ground.
    camera_height: f64,
    /// `None`: `--left-hand-traffic` decides.
    left_hand_traffic: Option<bool>,
}

/// A `--calib` file: cameras by image name, and an optional default.
#[derive(Debug)]
struct Calib {
    path: PathBuf,
    entries: std::collections::HashMap<String, CalibEntry>,
    default: Option<CalibEntry>,
}

/// The key of the default entry of a `--calib` file.
const CALIB_DEFAULT: &str = "default";

impl Calib {
    /// Reads a `--calib` file: JSON Lines when it ends in `.jsonl`, else one JSON object.
    fn read(path: &Path) -> Result<Calib> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read the calibration file", path.display()))?;
        let jsonl = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("jsonl"));
        let mut calib = Calib {
            path: path.to_path_buf(),
            entries: std::collections::HashMap::new(),
            default: None,
        };
        let p = path.display();
        if jsonl {
            for (i, line) in text.lines().enumerate() {
                if line.trim().is_empty() {
                    continue;
                }
                let at = format!("{p} line {}", i + 1);
                let v: serde_json::Value = serde_json::from_str(line)
                    .with_context(|| format!("{at}: not a JSON object"))?;
                let serde_json::Value::Object(mut obj) = v else {
                    bail!("{at}: expected a JSON object with \"image\" and the camera fields");
                };
                let name = match obj.remove("image") {
                    Some(serde_json::Value::String(s)) if !s.is_empty() => s,
                    Some(other) => {
                        bail!("{at}: field \"image\": expected an image file name, found {other}")
                    }
                    None => bail!(
                        "{at}: field \"image\" is missing (the image file name, or \"default\")"
                    ),
                };
                let entry = parse_calib_entry(&obj, &at)?;
                calib.insert(name, entry, &at)?;
            }
        } else {
            let v: serde_json::Value =
                serde_json::from_str(&text).with_context(|| format!("{p}: not valid JSON"))?;
            let serde_json::Value::Object(obj) = v else {
                bail!("{p}: expected a JSON object from image names to cameras (or a .jsonl file)");
            };
            for (name, entry) in &obj {
                let at = format!("{p} entry {name:?}");
                let serde_json::Value::Object(fields) = entry else {
                    bail!("{at}: expected an object with fx, fy, cx, cy, ..., found {entry}");
                };
                let entry = parse_calib_entry(fields, &at)?;
                calib.insert(name.clone(), entry, &at)?;
            }
        }
        if calib.entries.is_empty() && calib.default.is_none() {
            bail!("{p}: no cameras in the calibration file");
        }
        Ok(calib)
    }

    fn insert(&mut self, name: String, entry: CalibEntry, at: &str) -> Result<()> {
        if name == CALIB_DEFAULT {
            if self.default.replace(entry).is_some() {
                bail!("{at}: a second \"default\" entry");
            }
        } else if self.entries.insert(name.clone(), entry).is_some() {
            bail!("{at}: a second entry for the image {name:?}");
        }
        Ok(())
    }

    /// The camera of `image`: by file name, by stem, or the default.
    fn lookup(&self, image: &Path) -> Result<CalibEntry> {
        let name = image.file_name().map(|n| n.to_string_lossy().into_owned());
        let stem = image.file_stem().map(|n| n.to_string_lossy().into_owned());
        [name, stem]
            .iter()
            .flatten()
            .find_map(|k| self.entries.get(k))
            .or(self.default.as_ref())
            .copied()
            .ok_or_else(|| {
                anyhow::anyhow!(
                    "{}: no camera for the image {} (no entry for its file name or stem, and no \"default\" entry)",
                    self.path.display(),
                    image.display()
                )
            })
    }
}

/// The camera of one `--calib` entry; `at` names the file and the line or entry.
fn parse_calib_entry(
    obj: &serde_json::Map<String, serde_json::Value>,
    at: &str,
) -> Result<CalibEntry> {
    const FIELDS: [&str; 8] = [
        "fx",
        "fy",
        "cx",
        "cy",
        "width",
        "height",
        "camera_height",
        "left_hand_traffic",
    ];
    if let Some(k) = obj.keys().find(|k| !FIELDS.contains(&k.as_str())) {
        bail!("{at}: unknown field {k:?} (expected {})", FIELDS.join(", "));
    }
    let number = |k: &str, required: bool| -> Result<Option<f64>> {
        match obj.get(k) {
            None if required => bail!("{at}: field {k:?} is missing (a number)"),
            None => Ok(None),
            Some(v) => match v.as_f64() {
                Some(x) if x.is_finite() => Ok(Some(x)),
                _ => bail!("{at}: field {k:?}: expected a finite number, found {v}"),
            },
        }
    };
    let positive = |k: &str, required: bool| -> Result<Option<f64>> {
        match number(k, required)? {
            Some(x) if x <= 0.0 => {
                bail!("{at}: field {k:?}: expected a positive number, found {x}")
            }
            other => Ok(other),
        }
    };
    let size = |k: &str| -> Result<u32> {
        match obj.get(k) {
            None => Ok(0),
            Some(v) => v
                .as_u64()
                .filter(|&n| n > 0)
                .and_then(|n| u32::try_from(n).ok())
                .ok_or_else(|| {
                    anyhow::anyhow!(
                        "{at}: field {k:?}: expected a positive whole number of pixels, found {v}"
                    )
                }),
        }
    };
    let (width, height) = (size("width")?, size("height")?);
    if (width == 0) != (height == 0) {
        bail!(
            "{at}: fields \"width\" and \"height\" go together (the size the intrinsics are given at)"
        );
    }
    let left_hand_traffic = match obj.get("left_hand_traffic") {
        None => None,
        Some(serde_json::Value::Bool(b)) => Some(*b),
        Some(v) => bail!("{at}: field \"left_hand_traffic\": expected true or false, found {v}"),
    };
    let req = |v: Option<f64>| v.unwrap_or_else(|| unreachable!("required fields are present"));
    Ok(CalibEntry {
        camera: Pinhole {
            fx: req(positive("fx", true)?),
            fy: req(positive("fy", true)?),
            cx: req(number("cx", true)?),
            cy: req(number("cy", true)?),
            width,
            height,
        },
        camera_height: positive("camera_height", false)?.unwrap_or(NUSCENES_FRONT.1),
        left_hand_traffic,
    })
}

/// The camera of `job` for an image of `w x h` pixels: the dataset's as is; `--camera`'s
/// intrinsics at that size; or nuScenes CAM_FRONT scaled to it.
fn camera_for(job: &Job, w: u32, h: u32) -> Pinhole {
    job.camera.unwrap_or(NUSCENES_FRONT.0).resized_to(w, h)
}

/// What one batch gave.
struct Batch {
    /// The post-processed scenes.
    scenes: Vec<Scene>,
    /// The images at their own size (for the pictures).
    images: Vec<RgbImage>,
    /// With a refinement net: its probabilities `[B, C + 1, R, K]`, host.
    probs: Option<Vec<f32>>,
}

/// `img` resized to `w x h` the way the model was trained to see it, channel-major in
/// `[0, 1]`.
pub(crate) fn network_pixels(
    img: &RgbImage,
    w: u32,
    h: u32,
    resize: model::InputResize,
) -> Vec<f32> {
    match resize {
        model::InputResize::Triangle => dataset::chw_pixels(&dataset::input_image(img, w, h)),
        model::InputResize::OpencvBilinear => dataset::opencv_bilinear_chw(img, w, h),
    }
}

/// Reads, resizes and runs one batch.
fn predict_batch(
    engine: &mut crate::predict_engine::Engine,
    refiner: Option<&Refiner>,
    input_size: &[usize; 2],
    resize: model::InputResize,
    jobs: &mut [Job],
    device: &Device,
    post: &PostProcess,
) -> Result<Batch> {
    let [h, w] = *input_size;
    let (hu, wu) = (
        u32::try_from(h).context("input height")?,
        u32::try_from(w).context("input width")?,
    );
    let mut pixels = Vec::with_capacity(jobs.len() * 3 * h * w);
    let mut cameras = Vec::with_capacity(jobs.len());
    let mut originals = Vec::with_capacity(jobs.len());
    for job in jobs.iter_mut() {
        let img = dataset::read_image(&job.path)?;
        let camera = camera_for(job, img.width(), img.height());
        job.camera = Some(camera);
        pixels.extend(network_pixels(&img, wu, hu, resize));
        cameras.push(SampleCamera {
            camera,
            height: job.height,
            left_hand_traffic: job.left_hand_traffic,
        });
        originals.push(img);
    }
    let images = Tensor::<4>::from_data(TensorData::new(pixels, [jobs.len(), 3, h, w]), device);
    let input = StsuInput::new(images, &cameras);
    let (output, probs) = match (&*engine, refiner) {
        (crate::predict_engine::Engine::Burn(net), Some(r)) => {
            let (output, maps) = net.forward_with_features(input.clone());
            let probs =
                r.net
                    .probabilities(RefineInput::new(&r.cfg, &output.objects, &maps, &input));
            let probs = probs
                .into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .map_err(|e| anyhow::anyhow!("reading the semantic maps: {e:?}"))?;
            (output, Some(probs))
        }
        _ => (engine.forward(input, device)?, None),
    };
    let tokens: Vec<&str> = jobs.iter().map(|j| j.token.as_str()).collect();
    Ok(Batch {
        scenes: post.forward(&output, &tokens),
        images: originals,
        probs,
    })
}

/// A file stem for `token` ([`crate::viz_cmd::file_stem`]) not yet in `names`: `-1`, `-2`,
/// ... appended when two tokens sanitise alike.
fn unique_stem(names: &mut HashSet<String>, token: &str) -> String {
    let stem = crate::viz_cmd::file_stem(token);
    let mut name = stem.clone();
    let mut k = 1;
    while !names.insert(name.clone()) {
        name = format!("{stem}-{k}");
        k += 1;
    }
    name
}

/// What one `--viz` picture shows.
struct Picture<'a> {
    job: &'a Job,
    scene: &'a Scene,
    /// The refined semantic map, drawn under the BEV's boxes.
    semantic: Option<&'a SemanticMap>,
}

/// Writes `DIR/<token>.png`: the image with the scene projected, beside the predicted BEV.
fn write_picture(
    dir: &Path,
    picture: &Picture<'_>,
    mut img: RgbImage,
    roi: &Roi,
    names: &mut HashSet<String>,
) -> Result<()> {
    let Picture {
        job,
        scene,
        semantic,
    } = *picture;
    let camera = camera_for(job, img.width(), img.height());
    let style = OverlayStyle {
        selection: Selection::predictions(),
        ..OverlayStyle::default()
    };
    viz::project_scene_onto_image(&mut img, scene, &camera, &job.ground, &style);
    caption(&mut img, &job.token);
    let bev_style = BevStyle {
        camera: Some(camera),
        semantic,
        ..BevStyle::predictions()
    };
    let mut bev = draw_bev(scene, roi, &bev_style);
    caption_rgba(&mut bev, "pred");
    let picture = viz::side_by_side(&img, &[bev]);
    let name = unique_stem(names, &job.token);
    crate::viz_cmd::write_png(&dir.join(format!("{name}.png")), &picture)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_syntax() {
        let c = parse_camera("1000,1001,400.5,225").expect("4 values");
        assert_eq!(c.intrinsics, [1000.0, 1001.0, 400.5, 225.0]);
        assert_eq!(c.height, 1.51);
        assert_eq!(parse_camera("1,1,0,0, 2.0").expect("5 values").height, 2.0);
        for bad in [
            "",
            "1,2,3",
            "1,2,3,4,5,6",
            "a,b,c,d",
            "0,1,2,3",
            "1,1,0,0,-1",
            "1,1,nan,0",
        ] {
            assert!(parse_camera(bad).is_err(), "{bad:?}");
        }
    }

    fn calib_file(name: &str, text: &str) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join(name);
        std::fs::write(&path, text).expect("write");
        (dir, path)
    }

    #[test]
    fn calib_json_and_jsonl() {
        let (_d, json) = calib_file(
            "calib.json",
            r#"{"default": {"fx": 1000, "fy": 1001, "cx": 400, "cy": 225, "width": 800, "height": 450},
                "b.jpg": {"fx": 500, "fy": 500, "cx": 200, "cy": 100, "camera_height": 2.0,
                          "left_hand_traffic": true},
                "c": {"fx": 10, "fy": 10, "cx": 5, "cy": 5}}"#,
        );
        let c = Calib::read(&json).expect("reads");
        let a = c.lookup(Path::new("x/a.jpg")).expect("default");
        assert_eq!(
            (a.camera.fx, a.camera.width, a.camera_height),
            (1000.0, 800, 1.51)
        );
        assert_eq!(a.left_hand_traffic, None);
        let b = c.lookup(Path::new("x/b.jpg")).expect("by file name");
        assert_eq!(
            (b.camera.fx, b.camera.width, b.camera_height),
            (500.0, 0, 2.0)
        );
        assert_eq!(b.left_hand_traffic, Some(true));
        assert_eq!(
            c.lookup(Path::new("c.png")).expect("by stem").camera.fx,
            10.0
        );

        let (_d, jsonl) = calib_file(
            "calib.jsonl",
            "{\"image\": \"a.png\", \"fx\": 7, \"fy\": 8, \"cx\": 1, \"cy\": 2}\n\n",
        );
        let c = Calib::read(&jsonl).expect("reads");
        assert_eq!(c.lookup(Path::new("a.png")).expect("found").camera.fy, 8.0);
        let err = c
            .lookup(Path::new("z.png"))
            .expect_err("no default")
            .to_string();
        assert!(
            err.contains("calib.jsonl") && err.contains("z.png"),
            "{err}"
        );
    }

    #[test]
    fn calib_errors_name_file_line_and_field() {
        for (name, text, expected) in [
            (
                "c.jsonl",
                "{\"image\": \"a.png\", \"fx\": 7, \"fy\": 8, \"cx\": 1, \"cy\": 2}\n{\"image\": \"b.png\", \"fx\": -1, \"fy\": 8, \"cx\": 1, \"cy\": 2}",
                "c.jsonl line 2: field \"fx\": expected a positive number",
            ),
            (
                "c.jsonl",
                "{\"fx\": 7}",
                "c.jsonl line 1: field \"image\" is missing",
            ),
            (
                "c.jsonl",
                "{\"image\": \"a\", \"fx\": 7",
                "c.jsonl line 1: not a JSON object",
            ),
            (
                "c.json",
                r#"{"a.png": {"fx": 1, "fy": 1, "cx": 0}}"#,
                "c.json entry \"a.png\": field \"cy\" is missing",
            ),
            (
                "c.json",
                r#"{"a.png": {"fx": 1, "fy": 1, "cx": 0, "cy": 0, "focal": 3}}"#,
                "c.json entry \"a.png\": unknown field \"focal\"",
            ),
            (
                "c.json",
                r#"{"a.png": {"fx": 1, "fy": 1, "cx": 0, "cy": 0, "width": 100}}"#,
                "go together",
            ),
            (
                "c.json",
                r#"{"a.png": {"fx": 1, "fy": 1, "cx": 0, "cy": 0, "width": 1.5, "height": 2}}"#,
                "field \"width\": expected a positive whole number",
            ),
            (
                "c.json",
                r#"{"a.png": {"fx": 1, "fy": 1, "cx": 0, "cy": 0, "left_hand_traffic": 1}}"#,
                "field \"left_hand_traffic\": expected true or false",
            ),
            (
                "c.json",
                r#"{"a.png": {"fx": "1", "fy": 1, "cx": 0, "cy": 0}}"#,
                "field \"fx\": expected a finite number, found \"1\"",
            ),
            ("c.json", "[]", "c.json: expected a JSON object"),
            ("c.json", "{}", "c.json: no cameras"),
        ] {
            let (_d, path) = calib_file(name, text);
            let err = format!("{:#}", Calib::read(&path).expect_err(expected));
            assert!(err.contains(expected), "{text}: {err}");
        }
    }

    #[test]
    fn a_sized_camera_is_scaled_to_the_image() {
        let job = Job {
            token: "t".into(),
            path: PathBuf::new(),
            camera: Some(Pinhole {
                fx: 1000.0,
                fy: 1000.0,
                cx: 800.0,
                cy: 450.0,
                width: 1600,
                height: 900,
            }),
            height: 1.51,
            ground: Ground::level(1.51),
            left_hand_traffic: false,
        };
        let c = camera_for(&job, 800, 450);
        assert_eq!((c.fx, c.cx, c.width, c.height), (500.0, 400.0, 800, 450));
        assert_eq!(camera_for(&job, 1600, 900).fx, 1000.0);
    }

    #[test]
    fn default_camera_is_scaled_to_the_image() {
        let job = Job {
            token: "t".into(),
            path: PathBuf::new(),
            camera: None,
            height: 1.51,
            ground: Ground::level(1.51),
            left_hand_traffic: false,
        };
        let c = camera_for(&job, 800, 450);
        assert!((c.fx - 1266.417 / 2.0).abs() < 1e-9);
        assert!((c.cy - 491.507 / 2.0).abs() < 1e-9);
        assert_eq!((c.width, c.height), (800, 450));
    }
}
