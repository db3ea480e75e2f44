//! `bevgraph predict`: a checkpoint run on camera images (files, or a dataset's samples),
//! the outputs post-processed to scenes and written as JSON Lines; optionally a picture per
//! sample.

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use burn::prelude::*;
use clap::Args;
use data::dataset::Dataset;
use geom::{Pinhole, Roi};
use image::RgbImage;
use image::imageops::FilterType;
use indicatif::{ProgressBar, ProgressStyle};
use model::{PostProcess, SampleCamera, Stsu, StsuInput};
use scene::Scene;
use viz::{BevStyle, Ground, OverlayStyle, Selection, caption, caption_rgba, draw_bev};

pub const EXAMPLES: &str = "\
Examples:
  bevgraph predict --checkpoint runs/small --dataset data/synth-val --out pred.jsonl
  bevgraph eval --gt data/synth-val --pred pred.jsonl
  bevgraph predict --checkpoint runs/small --images photos/ --out pred.jsonl --viz viz/
  bevgraph predict --checkpoint runs/small --images a.jpg b.png \\
      --camera 1266.4,1266.4,816.3,491.5,1.51 --out pred.jsonl

With --images the token of each scene is the file stem and every image is taken with the
camera of --camera (default: nuScenes CAM_FRONT, see --camera). With --dataset the cameras,
camera heights and traffic sides come from the samples and the tokens are theirs, so
`bevgraph eval --gt DIR --split S --pred OUT` scores the output directly. Images of any
size are resized (bilinear) to the model's input size, the intrinsics scaled alike.
--viz DIR writes DIR/<token>.png: the camera image with the predicted lanes and objects
projected onto it, beside the predicted BEV (lanes with score > 0.3, objects with score
>= 0.3; green dots mark where a centerline starts, red dots where it ends).";

/// nuScenes CAM_FRONT intrinsics (pixels, at 1600 x 900) and camera height (metres).
const NUSCENES_FRONT: (Pinhole, f64) = (
    Pinhole {
        fx: 1266.417,
        fy: 1266.417,
        cx: 816.267,
        cy: 491.507,
        width: 1600,
        height: 900,
    },
    1.51,
);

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
    /// With --dataset: the split to run on (train, val or all).
    #[arg(long, default_value = "val", value_parser = ["train", "val", "all"], requires = "dataset")]
    pub split: String,
    /// With --images: the camera as fx,fy,cx,cy[,height] — intrinsics in pixels at the
    /// images' own size, camera height above the ground in metres (default 1.51). Without
    /// it the defaults are nuScenes CAM_FRONT's (fx = fy = 1266.417, cx = 816.267,
    /// cy = 491.507 at 1600 x 900, height 1.51 m), scaled to each image's actual size.
    #[arg(long, value_name = "FX,FY,CX,CY[,H]", value_parser = parse_camera, conflicts_with = "dataset")]
    pub camera: Option<CameraArg>,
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
    let device = Device::default();
    let (net, cfg) = model::checkpoint::load(&a.checkpoint, &device)
        .with_context(|| format!("loading the checkpoint {}", a.checkpoint.display()))?;
    let net = net.valid();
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
    let batch = usize::try_from(a.batch).unwrap_or(usize::MAX);
    let result: Result<()> = (|| {
        for chunk in jobs.chunks_mut(batch) {
            let (out, images) = predict_batch(&net, &cfg.input_size, chunk, &device, &post)?;
            if let Some(dir) = &a.viz {
                for ((job, scene), img) in chunk.iter().zip(&out).zip(images) {
                    write_picture(dir, job, scene, img, &roi, &mut viz_names)?;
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
        "predicted {} scene{} to {} in {secs:.1} s: {:.2} images/s (batch {})",
        scenes.len(),
        if scenes.len() == 1 { "" } else { "s" },
        a.out.display(),
        scenes.len() as f64 / secs.max(1e-9),
        a.batch
    );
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
            "{}: no samples in split {split:?} (the dataset has {} train, {} val, {} unassigned); use --split all|train|val",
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
    Ok(files
        .into_iter()
        .map(|path| Job {
            token: path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default(),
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

/// The camera of `job` for an image of `w x h` pixels: the dataset's as is; `--camera`'s
/// intrinsics at that size; or nuScenes CAM_FRONT scaled to it.
fn camera_for(job: &Job, w: u32, h: u32) -> Pinhole {
    match job.camera {
        Some(c) if c.width != 0 && c.height != 0 => c,
        Some(c) => Pinhole {
            width: w,
            height: h,
            ..c
        },
        None => {
            let k = NUSCENES_FRONT.0;
            let mut s = k.scaled(
                f64::from(w) / f64::from(k.width),
                f64::from(h) / f64::from(k.height),
            );
            s.width = w;
            s.height = h;
            s
        }
    }
}

/// Reads, resizes and runs one batch; returns its scenes and the images at their own size
/// (for the pictures).
fn predict_batch(
    net: &Stsu,
    input_size: &[usize; 2],
    jobs: &mut [Job],
    device: &Device,
    post: &PostProcess,
) -> Result<(Vec<Scene>, Vec<RgbImage>)> {
    let [h, w] = *input_size;
    let (hu, wu) = (
        u32::try_from(h).context("input height")?,
        u32::try_from(w).context("input width")?,
    );
    let mut pixels = Vec::with_capacity(jobs.len() * 3 * h * w);
    let mut cameras = Vec::with_capacity(jobs.len());
    let mut originals = Vec::with_capacity(jobs.len());
    for job in jobs.iter_mut() {
        let img = image::open(&job.path)
            .with_context(|| format!("{}: cannot read the image", job.path.display()))?
            .to_rgb8();
        let camera = camera_for(job, img.width(), img.height());
        job.camera = Some(camera);
        let resized = if img.dimensions() == (wu, hu) {
            img.clone()
        } else {
            image::imageops::resize(&img, wu, hu, FilterType::Triangle)
        };
        // HWC u8 to CHW in [0, 1].
        let raw = resized.as_raw();
        for c in 0..3 {
            pixels.extend(raw.iter().skip(c).step_by(3).map(|&v| f32::from(v) / 255.0));
        }
        cameras.push(SampleCamera {
            camera,
            height: job.height,
            left_hand_traffic: job.left_hand_traffic,
        });
        originals.push(img);
    }
    let images = Tensor::<4>::from_data(TensorData::new(pixels, [jobs.len(), 3, h, w]), device);
    let output = net.forward(StsuInput::new(images, &cameras));
    let tokens: Vec<&str> = jobs.iter().map(|j| j.token.as_str()).collect();
    Ok((post.forward(&output, &tokens), originals))
}

/// Writes `DIR/<token>.png`: the image with `scene` projected, beside the predicted BEV.
fn write_picture(
    dir: &Path,
    job: &Job,
    scene: &Scene,
    mut img: RgbImage,
    roi: &Roi,
    names: &mut HashSet<String>,
) -> Result<()> {
    let camera = camera_for(job, img.width(), img.height());
    let style = OverlayStyle {
        selection: Selection::predictions(),
        ..OverlayStyle::default()
    };
    viz::project_scene_onto_image(&mut img, scene, &camera, &job.ground, &style);
    caption(&mut img, &job.token);
    let bev_style = BevStyle {
        camera: Some(camera),
        ..BevStyle::predictions()
    };
    let mut bev = draw_bev(scene, roi, &bev_style);
    caption_rgba(&mut bev, "pred");
    let picture = viz::side_by_side(&img, &[bev]);
    let mut name = crate::viz_cmd::file_stem(&job.token);
    let mut k = 1;
    while !names.insert(name.clone()) {
        name = format!("{}-{k}", crate::viz_cmd::file_stem(&job.token));
        k += 1;
    }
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
