//! The nuScenes speed target: preparing one sample (tables indexed, map loaded) on one
//! core with a real-size map (1,000+ lanes), made with the exporter.
//!
//! ```text
//! cargo run --release -p sources --example prepare_bench -- [--samples N] [--map-worlds K] [--rounds R]
//! ```
//!
//! Exports `N` synthetic samples plus `K` map-only worlds into a temporary directory, opens
//! it with `NuScenesSource` (timed: tables and maps), then calls `prepare` for every sample
//! `R` times on this one thread and reports the median and mean time per sample, with the
//! lane counts of the maps. The image copy of the `prepare` driver is not included (it is
//! I/O); the ground truth (lanes, objects, visibility) is.

use std::time::Instant;

use sources::nuscenes::from_synthetic::{ExportOptions, export_synthetic};
use sources::nuscenes::{NuScenesOptions, NuScenesSource};
use sources::prepare::{PrepareSource, SampleOutcome};
use synth::render::RenderConfig;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (mut samples, mut map_worlds, mut rounds) = (20usize, 30usize, 5usize);
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || -> Result<usize, Box<dyn std::error::Error>> {
            Ok(args.next().ok_or(format!("{a} N"))?.parse()?)
        };
        match a.as_str() {
            "--samples" => samples = value()?,
            "--map-worlds" => map_worlds = value()?,
            "--rounds" => rounds = value()?.max(1),
            other => return Err(format!("unknown argument {other}").into()),
        }
    }
    let tmp = tempfile::tempdir()?;
    let opts = ExportOptions {
        samples,
        map_worlds,
        render: RenderConfig::plain(),
        threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        ..ExportOptions::default()
    };
    let t = Instant::now();
    let summary = export_synthetic(tmp.path(), &opts, &|_, _| {})?;
    println!("export: {:.1} s", t.elapsed().as_secs_f64());
    for l in &summary.locations {
        println!(
            "  {:<20} {} samples, {} lanes + {} lane connectors = {} map lanes",
            l.location,
            l.samples,
            l.lanes,
            l.lane_connectors,
            l.lanes + l.lane_connectors
        );
    }
    let t = Instant::now();
    let source = NuScenesSource::open(tmp.path(), None, NuScenesOptions::default())?;
    println!(
        "open (tables indexed, maps loaded): {:.1} ms",
        t.elapsed().as_secs_f64() * 1e3
    );
    let keys = source.sample_keys();
    let mut times = Vec::with_capacity(keys.len() * rounds);
    let mut lanes = 0;
    for _ in 0..rounds {
        for k in &keys {
            let t = Instant::now();
            let out = source.prepare(k)?;
            times.push(t.elapsed().as_secs_f64() * 1e3);
            if let SampleOutcome::Ready(p) = out {
                lanes += p.scene.lanes.lanes.len();
            }
        }
    }
    times.sort_by(f64::total_cmp);
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    println!(
        "prepare one sample, one thread: median {:.2} ms, mean {mean:.2} ms, max {:.2} ms over {} calls ({:.1} lanes per sample)",
        times[times.len() / 2],
        times[times.len() - 1],
        times.len(),
        lanes as f64 / times.len() as f64
    );
    Ok(())
}
