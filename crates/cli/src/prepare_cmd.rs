//! `bevgraph prepare nuscenes|av2`: a real dataset (tables, maps, images) to the one
//! dataset format, through the shared resumable driver (`sources::prepare`); and
//! `bevgraph export-nuscenes`, which writes synthetic worlds in the nuScenes format (to try
//! and test the nuScenes path end to end).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, anyhow};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use sources::{
    Av2Options, Av2Source, ExportOptions, ExportSummary, NuScenesOptions, NuScenesSource,
    PrepareOptions, PrepareSource, PrepareSummary, SUMMARY_FILE, export_synthetic, run_prepare,
};
use synth::{RenderConfig, WorldConfig};

pub const EXAMPLES: &str = "\
Examples:
  bevgraph prepare nuscenes --dataroot /data/nuscenes --version v1.0-trainval --out data/nusc
  bevgraph prepare nuscenes --dataroot /data/nuscenes --version v1.0-mini --out data/mini --threads 2
  bevgraph prepare av2 --dataroot /data/av2/sensor --out data/av2

The output is the dataset format of `bevgraph synth` (dataset.json, samples.jsonl, images/,
masks/) plus prepare-summary.json (samples, lanes, edges, objects per class, skipped samples
and why). An interrupted run continues where it stopped when started again with the same
arguments; a finished one is not redone. A directory holding a run with other options is
refused; --restart removes that run first.";

pub const EXPORT_EXAMPLES: &str = "\
Examples:
  bevgraph export-nuscenes --out /tmp/nusc-synth --samples 20 --seed 1
  bevgraph export-nuscenes --out /tmp/nusc-big --samples 50 --map-worlds 40   # 1,000+ lanes per map
  bevgraph prepare nuscenes --dataroot /tmp/nusc-synth --version v1.0-synth --out /tmp/ds

Writes v1.0-<name>/ tables, samples/CAM_FRONT/ images and maps/expansion/<location>.json
(version 1.3; lanes as arcline paths fitted within --tolerance metres) that nuscenes-devkit
loads, and export-summary.json (counts per location, the largest fit error).";

/// `bevgraph prepare` sources.
#[derive(Debug, Subcommand)]
pub enum PrepareCommand {
    /// nuScenes: CAM_FRONT key frames, map expansion lanes (arcline paths), annotations.
    /// (`--version` here names the table folder, so bevgraph's own version flag is off.)
    #[command(disable_version_flag = true)]
    Nuscenes(NuscenesArgs),
    /// Argoverse 2 sensor logs: ring_front_center frames, lane segments, annotations.
    Av2(Av2Args),
}

/// What every `prepare` source takes.
#[derive(Debug, Args)]
pub struct CommonArgs {
    /// The dataset's root directory.
    #[arg(long, value_name = "DIR")]
    pub dataroot: PathBuf,
    /// Output dataset directory (created).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Worker threads (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Samples per chunk: the unit in which an interrupted run resumes.
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u64).range(1..))]
    pub chunk_size: u64,
    /// Only read the image headers (size) instead of decoding every image.
    #[arg(long)]
    pub no_verify_images: bool,
    /// Remove a different earlier run in --out and start over.
    #[arg(long)]
    pub restart: bool,
}

/// Arguments of `bevgraph prepare nuscenes`.
#[derive(Debug, Args)]
pub struct NuscenesArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// The table folder, e.g. v1.0-trainval (default: the one v1.0-* folder of --dataroot).
    #[arg(long)]
    pub version: Option<String>,
    /// Do not use the LIDAR_TOP sweeps for the occlusion mask (FOV mask only).
    #[arg(long)]
    pub no_lidar: bool,
}

/// Arguments of `bevgraph prepare av2`.
#[derive(Debug, Args)]
pub struct Av2Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Keep bike lanes in the lane graph.
    #[arg(long)]
    pub bike_lanes: bool,
}

/// Arguments of `bevgraph export-nuscenes`.
#[derive(Debug, Args)]
pub struct ExportNuscenesArgs {
    /// Output data root (created).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Samples (one scene each).
    #[arg(long, default_value_t = 20)]
    pub samples: usize,
    /// World seed (the worlds of `bevgraph synth --seed S`).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Extra worlds in the maps without samples (about 50 lanes each).
    #[arg(long, default_value_t = 0)]
    pub map_worlds: usize,
    /// The tables go to v1.0-NAME.
    #[arg(long, default_value = "synth")]
    pub name: String,
    /// Image size, WIDTHxHEIGHT.
    #[arg(long, default_value = "800x448", value_parser = crate::synth_cmd::parse_size)]
    pub size: (u32, u32),
    /// JPEG quality (1-100).
    #[arg(long, default_value_t = 92, value_parser = clap::value_parser!(u8).range(1..=100))]
    pub quality: u8,
    /// Arcline fit tolerance, metres.
    #[arg(long, default_value_t = sources::nuscenes::from_synthetic::DEFAULT_TOLERANCE)]
    pub tolerance: f64,
    /// Worker threads (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
}

/// The summary file `export-nuscenes` writes into its output.
pub const EXPORT_SUMMARY_FILE: &str = "export-summary.json";

fn progress_bar(what: &str) -> ProgressBar {
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(&format!(
            "{{spinner}} {what} [{{bar:30}}] {{pos}}/{{len}} {{per_sec}} eta {{eta}}"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar
}

/// Runs `bevgraph prepare`.
pub fn run(cmd: &PrepareCommand) -> Result<()> {
    match cmd {
        PrepareCommand::Nuscenes(a) => {
            let options = NuScenesOptions {
                lidar_occlusion: !a.no_lidar,
                ..NuScenesOptions::default()
            };
            let t0 = Instant::now();
            let source = NuScenesSource::open(&a.common.dataroot, a.version.as_deref(), options)
                .with_context(|| format!("opening nuScenes in {}", a.common.dataroot.display()))?;
            crate::outln!(
                "nuScenes {}: {} samples, maps loaded in {:.1} s",
                source.tables().version(),
                source.sample_keys().len(),
                t0.elapsed().as_secs_f64()
            );
            warn_map_issues(&source);
            prepare(&source, &a.common)
        }
        PrepareCommand::Av2(a) => {
            let options = Av2Options {
                bike_lanes: a.bike_lanes,
                ..Av2Options::default()
            };
            let source = Av2Source::open(&a.common.dataroot, options).with_context(|| {
                format!(
                    "opening Argoverse 2 logs in {}",
                    a.common.dataroot.display()
                )
            })?;
            prepare(&source, &a.common)
        }
    }
}

/// Says on stderr what loading the maps worked around (lanes without an arcline path are
/// left out of the ground truth; unknown successors are ignored), naming the file.
fn warn_map_issues(source: &NuScenesSource) {
    let mut maps: Vec<_> = source.maps().values().collect();
    maps.sort_by(|a, b| a.path.cmp(&b.path));
    for m in maps {
        let missing = &m.issues.lanes_without_path;
        if let Some(first) = missing.first() {
            let more = match missing.len() {
                1 => String::new(),
                n => format!(" and {} more", n - 1),
            };
            eprintln!(
                "warning: {}: arcline_path_3: no entry for lane {first:?}{more}; such lanes have \
                 no points and are left out of the ground truth",
                m.path.display()
            );
        }
        if m.issues.unknown_successors > 0 {
            eprintln!(
                "warning: {}: connectivity: {} outgoing tokens name no lane or lane connector of \
                 the map; ignored",
                m.path.display(),
                m.issues.unknown_successors
            );
        }
    }
}

fn prepare(source: &dyn PrepareSource, a: &CommonArgs) -> Result<()> {
    let threads = crate::resolve_threads(a.threads);
    let options = PrepareOptions {
        threads,
        chunk_size: usize::try_from(a.chunk_size).unwrap_or(usize::MAX),
        verify_images: !a.no_verify_images,
        restart: a.restart,
    };
    let bar = progress_bar("prepare");
    let t0 = Instant::now();
    let result = run_prepare(source, &a.out, &options, &|done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    });
    bar.finish_and_clear();
    let summary =
        result.with_context(|| format!("preparing {} into {}", source.name(), a.out.display()))?;
    let secs = t0.elapsed().as_secs_f64();
    if summary.already_done {
        crate::outln!(
            "{} already holds this finished run; nothing redone",
            a.out.display()
        );
    } else {
        let fresh = summary.chunks - summary.chunks_reused;
        crate::outln!(
            "prepared {} into {} in {secs:.1} s on {threads} thread{} ({fresh} of {} chunks done now{})",
            source.name(),
            a.out.display(),
            if threads == 1 { "" } else { "s" },
            summary.chunks,
            if summary.chunks_reused > 0 {
                ", the rest resumed"
            } else {
                ""
            }
        );
    }
    crate::out!("{}", format_summary(&summary));
    crate::outln!("summary: {}", a.out.join(SUMMARY_FILE).display());
    Ok(())
}

/// The summary as printed: counts, objects per class, skips per reason.
pub fn format_summary(s: &PrepareSummary) -> String {
    let mut out = format!(
        "samples  {} (train {}, val {}, unassigned {})\nlanes    {}\nedges    {}\nmasks    {}\nobjects  {}\n",
        s.samples,
        s.splits.train,
        s.splits.val,
        s.splits.unassigned,
        s.lanes,
        s.edges,
        s.masks,
        s.objects.values().sum::<usize>()
    );
    for (class, n) in &s.objects {
        out.push_str(&format!("  {class:<20} {n}\n"));
    }
    out.push_str(&format!("skipped  {}\n", s.skipped));
    for (reason, n) in &s.skipped_by_reason {
        out.push_str(&format!("  {reason:<40} {n}\n"));
    }
    out
}

/// Runs `bevgraph export-nuscenes`.
pub fn run_export(a: &ExportNuscenesArgs) -> Result<()> {
    if !(a.tolerance.is_finite() && a.tolerance > 0.0) {
        return Err(anyhow!(
            "--tolerance: expected a positive number of metres, found {}",
            a.tolerance
        ));
    }
    let world = WorldConfig {
        image_width: a.size.0,
        image_height: a.size.1,
        ..WorldConfig::default()
    };
    world.validate().map_err(|e| anyhow!("world config: {e}"))?;
    let opts = ExportOptions {
        name: a.name.clone(),
        samples: a.samples,
        seed: a.seed,
        world,
        render: RenderConfig::default(),
        quality: a.quality,
        map_worlds: a.map_worlds,
        tolerance: a.tolerance,
        threads: crate::resolve_threads(a.threads),
    };
    let bar = progress_bar("export");
    let t0 = Instant::now();
    let result = export_synthetic(&a.out, &opts, &|done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    });
    bar.finish_and_clear();
    let summary =
        result.with_context(|| format!("exporting nuScenes files into {}", a.out.display()))?;
    write_export_summary(&a.out, &summary)?;
    crate::outln!(
        "wrote {} samples, {} annotations as nuScenes {} into {} in {:.1} s",
        summary.samples,
        summary.annotations,
        summary.version,
        a.out.display(),
        t0.elapsed().as_secs_f64()
    );
    for l in &summary.locations {
        crate::outln!(
            "  {:<20} {} worlds, {} samples, {} lanes, {} lane connectors, {} arcline paths",
            l.location,
            l.worlds,
            l.samples,
            l.lanes,
            l.lane_connectors,
            l.arcline_paths
        );
    }
    crate::outln!(
        "arcline fit: largest distance of a lane point {:.4} m (tolerance {} m)",
        summary.max_fit_error,
        a.tolerance
    );
    Ok(())
}

fn write_export_summary(dir: &Path, s: &ExportSummary) -> Result<()> {
    let path = dir.join(EXPORT_SUMMARY_FILE);
    let text = serde_json::to_string_pretty(s).context("serialising the export summary")?;
    scene::write_bytes_atomic(&path, format!("{text}\n").as_bytes())?;
    Ok(())
}
