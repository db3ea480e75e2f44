//! `bevgraph synth`: the synthetic dataset — procedural road worlds, rendered from a front
//! camera, with ground truth by docs/protocol.md §4, written in the one dataset format.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, mpsc};
use std::time::Instant;

use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use dataset::groundtruth::{GtStats, ground_truth, variety};
use dataset::{
    Dataset, DatasetMeta, DatasetWriter, GeneratorMeta, Sample, SampleRecord, split_for,
};
use geom::{Parametrisation, Roi};
use image::RgbImage;
use indicatif::{ProgressBar, ProgressStyle};
use scene::ClassList;
use synth::{
    GENERATOR_VERSION, RenderConfig, RigPreset, WorldConfig, encode_jpeg, generate_world, render,
    sample_rng,
};

pub const EXAMPLES: &str = "\
Examples:
  bevgraph synth --out data/synth --samples 2000 --seed 1
  bevgraph synth --out data/synth-val --samples 200 --seed 2 --split val=1.0
  bevgraph synth --out /tmp/s --samples 16 --size 800x448 --threads 2
  bevgraph synth --out /tmp/s --samples 16 --seed 3 --preview /tmp/s/preview

--preview DIR writes DIR/<token>.png for the first --preview-count samples (the camera
image with the ground-truth lanes projected onto it, beside the BEV of the ground truth
with its visibility mask; green dots mark lane starts, red dots lane ends) and
DIR/grid.png (the first 16 in a 4 x 4 grid), all read back from the written dataset.";

/// Arguments of `bevgraph synth`.
#[derive(Debug, Args)]
pub struct SynthArgs {
    /// Output dataset directory (created; must not hold a dataset already).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Samples to generate.
    #[arg(long, default_value_t = 1000)]
    pub samples: usize,
    /// Seed: the same seed, size and options give the same bytes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Image size, WIDTHxHEIGHT (the intrinsics are scaled to it); default 800x448, or
    /// half the --rig camera's native size (nuscenes: 800x450, av2: 775x1024).
    #[arg(long, value_parser = parse_size)]
    pub size: Option<(u32, u32)>,
    /// The camera the synthetic one is made like: its field of view, image aspect,
    /// mounting height and pitch and roll variation (default; nuscenes: CAM_FRONT; av2:
    /// ring_front_center, a portrait image).
    #[arg(long, value_enum, default_value = "default")]
    pub rig: RigArg,
    /// Fraction of samples in the validation split, as `val=F` (spread evenly).
    #[arg(long, default_value = "val=0.1", value_parser = parse_split)]
    pub split: f64,
    /// JPEG quality of the images (1-100).
    #[arg(long, default_value_t = 92, value_parser = clap::value_parser!(u8).range(1..=100))]
    pub quality: u8,
    /// Worker threads (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Print the variety statistics of the generated ground truth at the end.
    #[arg(long)]
    pub stats: bool,
    /// After writing the dataset, write previews of its first samples into DIR (created if
    /// missing): <token>.png per sample and grid.png.
    #[arg(long, value_name = "DIR")]
    pub preview: Option<PathBuf>,
    /// How many samples --preview draws (the first N).
    #[arg(long, value_name = "N", default_value_t = 16, requires = "preview")]
    pub preview_count: usize,
}

/// The camera presets of `--rig` ([`RigPreset`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum RigArg {
    /// The synthetic world's own camera (nuScenes' field of view, 1.5-1.8 m up).
    Default,
    /// nuScenes CAM_FRONT (1600 x 900, 1.51 m up).
    Nuscenes,
    /// Argoverse 2 ring_front_center (1550 x 2048 portrait, 1.40 m up).
    Av2,
}

impl RigArg {
    /// The preset.
    pub fn preset(self) -> RigPreset {
        match self {
            RigArg::Default => RigPreset::Default,
            RigArg::Nuscenes => RigPreset::NuscenesFront,
            RigArg::Av2 => RigPreset::Av2FrontCenter,
        }
    }

    /// `size`, or the default size of this rig: 800 x 448 for the default one, half the
    /// native size for a real camera's.
    pub fn size(self, size: Option<(u32, u32)>) -> (u32, u32) {
        size.unwrap_or(match self {
            RigArg::Default => (800, 448),
            _ => {
                let (w, h) = self.preset().native_size();
                (w / 2, h / 2)
            }
        })
    }
}

/// Parses `WIDTHxHEIGHT`.
pub fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected WIDTHxHEIGHT, e.g. 800x448, found {s:?}"))?;
    let parse = |v: &str| {
        v.trim()
            .parse::<u32>()
            .ok()
            .filter(|&n| (16..=8192).contains(&n))
    };
    match (parse(w), parse(h)) {
        (Some(w), Some(h)) => Ok((w, h)),
        _ => Err(format!(
            "expected WIDTHxHEIGHT with sides in 16..=8192, found {s:?}"
        )),
    }
}

fn parse_split(s: &str) -> Result<f64, String> {
    let v = s
        .strip_prefix("val=")
        .ok_or_else(|| format!("expected val=FRACTION, e.g. val=0.1, found {s:?}"))?;
    match v.parse::<f64>() {
        Ok(f) if (0.0..=1.0).contains(&f) => Ok(f),
        _ => Err(format!(
            "expected a fraction in [0, 1] after val=, found {v:?}"
        )),
    }
}

/// The synthetic-data pipeline of one run: the settings every sample shares, resolved and
/// validated once (used by `synth` and `bench synth`).
pub struct Pipeline {
    /// World generator settings (image size included).
    pub world: WorldConfig,
    /// Renderer settings.
    pub render: RenderConfig,
    /// The BEV region of interest of the ground truth.
    pub roi: Roi,
    /// Object classes of the ground truth.
    pub classes: ClassList,
    /// Bezier parametrisation of the ground-truth fits.
    pub fit: Parametrisation,
}

/// One sample of the pipeline before encoding.
pub struct Generated {
    /// The world.
    pub world: synth::world::World,
    /// The ego camera in it.
    pub rig: synth::world::CameraRig,
    /// Its ground truth.
    pub gt: dataset::groundtruth::GroundTruth,
    /// Its camera image.
    pub rendered: synth::render::Rendered,
}

impl Pipeline {
    /// The default pipeline for images of `size` (width, height) seen by a camera like
    /// `rig`.
    pub fn new(size: (u32, u32), rig: RigPreset) -> Result<Pipeline> {
        let world = rig.apply(&WorldConfig::default(), size);
        world.validate().map_err(|e| anyhow!("world config: {e}"))?;
        Ok(Pipeline {
            world,
            render: RenderConfig::default(),
            roi: Roi::default(),
            classes: ClassList::paper(),
            fit: Parametrisation::ChordLength,
        })
    }

    /// Sample `index` of dataset seed `seed`: world, ground truth, image (deterministic).
    pub fn generate(&self, seed: u64, index: usize) -> Generated {
        let mut rng = sample_rng(seed, index as u64);
        let (world, rig) = generate_world(&mut rng, &self.world);
        let gt = ground_truth(&world, &rig, &self.roi, &self.classes, self.fit);
        let rendered = render(&world, &rig, &self.render, &mut rng);
        Generated {
            world,
            rig,
            gt,
            rendered,
        }
    }
}

/// One generated sample, ready to write.
struct Produced {
    sample: Sample,
    jpeg: Vec<u8>,
    visibility: geom::Mask,
    stats: GtStats,
}

/// Generates the dataset.
pub fn run(a: &SynthArgs) -> Result<()> {
    let pipeline = Pipeline::new(a.rig.size(a.size), a.rig.preset())?;
    let mut meta = DatasetMeta::new(
        "synthetic",
        "synthetic",
        &pipeline.roi,
        &pipeline.classes,
        pipeline.fit,
    );
    meta.seed = Some(a.seed);
    meta.generator = Some(GeneratorMeta {
        name: "bevgraph-worldgen".into(),
        version: GENERATOR_VERSION,
        config: serde_json::to_value(&pipeline.world).context("serialising the world config")?,
    });
    let mut writer = DatasetWriter::create(&a.out, meta)?;
    if let Some(dir) = &a.preview {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create the preview directory", dir.display()))?;
    }

    let threads = crate::resolve_threads(a.threads);
    let bar = ProgressBar::new(a.samples as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} synth [{bar:30}] {pos}/{len} {per_sec} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let t0 = Instant::now();
    let next = AtomicUsize::new(0);
    let mut all_stats = Vec::with_capacity(a.samples);
    let produce = |i: usize| -> Result<Produced> {
        let Generated {
            world,
            rig,
            gt,
            rendered,
        } = pipeline.generate(a.seed, i);
        let jpeg =
            encode_jpeg(&rendered.image, a.quality).map_err(|e| anyhow!("sample {i}: {e}"))?;
        let token = format!("synth-{:08}-{i:06}", a.seed);
        let split = split_for(i as u64, a.split);
        Ok(Produced {
            sample: Sample::from_rig(token, split, &rig, world.left_hand_traffic, gt.scene),
            jpeg,
            visibility: gt.visibility,
            stats: gt.stats,
        })
    };
    let result: Result<()> = std::thread::scope(|s| {
        let (tx, rx) = mpsc::sync_channel::<(usize, Result<Produced>)>(2 * threads);
        for _ in 0..threads {
            let tx = tx.clone();
            let (next, produce) = (&next, &produce);
            s.spawn(move || {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= a.samples {
                        break;
                    }
                    if tx.send((i, produce(i))).is_err() {
                        break; // the writer stopped
                    }
                }
            });
        }
        drop(tx);
        // Write in index order, whatever order the workers finish in.
        let mut pending = BTreeMap::new();
        let mut want = 0;
        for (i, p) in rx {
            pending.insert(i, p);
            while let Some(p) = pending.remove(&want) {
                let p = match p {
                    Ok(p) => p,
                    Err(e) => {
                        next.store(a.samples, Ordering::Relaxed);
                        return Err(e);
                    }
                };
                if let Err(e) = writer.add(p.sample, &p.jpeg, Some(&p.visibility)) {
                    next.store(a.samples, Ordering::Relaxed);
                    return Err(e.into());
                }
                all_stats.push(p.stats);
                want += 1;
                bar.inc(1);
            }
        }
        Ok(())
    });
    bar.finish_and_clear();
    result?;
    if all_stats.len() != a.samples {
        bail!(
            "only {} of {} samples were produced",
            all_stats.len(),
            a.samples
        );
    }
    let meta = writer.finish()?;
    let secs = t0.elapsed().as_secs_f64();
    crate::outln!(
        "wrote {} samples ({} train, {} val) to {} in {secs:.1} s: {:.1} samples/s on {threads} thread{}",
        a.samples,
        meta.counts.train,
        meta.counts.val,
        a.out.display(),
        a.samples as f64 / secs.max(1e-9),
        if threads == 1 { "" } else { "s" }
    );
    if let Some(dir) = &a.preview {
        match write_previews(&a.out, dir, a.preview_count, threads)? {
            0 => crate::outln!("wrote no previews (--preview-count 0)"),
            n => crate::outln!(
                "wrote {n} preview{} and grid.png to {}",
                if n == 1 { "" } else { "s" },
                dir.display()
            ),
        }
    }
    if a.stats {
        crate::outln!("\n{}", variety(&all_stats));
    }
    Ok(())
}

/// Samples in the preview grid, and its columns.
const GRID_SAMPLES: usize = 16;
const GRID_COLUMNS: usize = 4;
/// Width of one preview in the grid (pixels).
const GRID_CELL_WIDTH: u32 = 480;

/// Reads the dataset in `dataset_dir` back and writes the previews of its first `count`
/// samples into `dir` (`<token>.png`) and the grid of the first [`GRID_SAMPLES`]
/// (`grid.png`, when there is at least one). Returns the number of previews.
fn write_previews(dataset_dir: &Path, dir: &Path, count: usize, threads: usize) -> Result<usize> {
    let ds = Dataset::open(dataset_dir).with_context(|| {
        format!(
            "reading back the dataset {} for the previews",
            dataset_dir.display()
        )
    })?;
    let records = &ds.samples[..count.min(ds.samples.len())];
    let first: Mutex<Vec<Option<RgbImage>>> =
        Mutex::new(vec![None; GRID_SAMPLES.min(records.len())]);
    let next = AtomicUsize::new(0);
    let one = |i: usize, record: &SampleRecord| -> Result<()> {
        let preview = crate::viz_cmd::sample_preview(&ds, record)
            .with_context(|| format!("preview of sample {:?}", record.token))?;
        let path = dir.join(format!("{}.png", crate::viz_cmd::file_stem(&record.token)));
        crate::viz_cmd::write_png(&path, &preview)?;
        if i < GRID_SAMPLES {
            let mut first = first
                .lock()
                .map_err(|_| anyhow!("a preview worker panicked"))?;
            first[i] = Some(preview);
        }
        Ok(())
    };
    let work = || -> Result<()> {
        loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            let Some(record) = records.get(i) else {
                return Ok(());
            };
            if let Err(e) = one(i, record) {
                next.store(records.len(), Ordering::Relaxed); // the others stop too
                return Err(e);
            }
        }
    };
    std::thread::scope(|s| {
        let workers = threads.clamp(1, records.len().max(1));
        let handles: Vec<_> = (0..workers).map(|_| s.spawn(work)).collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(anyhow!("a preview worker panicked")))
            })
            .collect::<Result<Vec<()>>>()
    })?;
    let first: Vec<RgbImage> = first
        .into_inner()
        .map_err(|_| anyhow!("a preview worker panicked"))?
        .into_iter()
        .flatten()
        .collect();
    if !first.is_empty() {
        let grid = viz::grid(&first, GRID_COLUMNS, GRID_CELL_WIDTH);
        crate::viz_cmd::write_png(&dir.join("grid.png"), &grid)?;
    }
    Ok(records.len())
}
