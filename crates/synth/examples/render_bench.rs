//! Renders the two hand-built fixture worlds (a straight 2 + 2 lane road and a four-way
//! intersection) at 800 x 448 on one thread and reports the time per image.
//!
//! ```text
//! cargo run --release -p synth --example render_bench -- [--iters N] [--png DIR] [--seeds K]
//! ```
//!
//! The CPU time (this thread's run time from /proc) is the figure to quote on a shared
//! machine; the wall clock includes time other processes took.
//!
//! `--png DIR` also writes each world's first render (and a depth picture) as PNG, and
//! `--seeds K` a grid of K seeds per world, for looking at them.

use std::time::Instant;

use geom::Rng;
use image::RgbImage;
use synth::render::{RenderConfig, Rendered, encode_jpeg, fixtures, render};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut iters = 40usize;
    let mut png: Option<String> = None;
    let mut seeds = 0usize;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--iters" => iters = args.next().ok_or("--iters N")?.parse()?,
            "--png" => png = Some(args.next().ok_or("--png DIR")?),
            "--seeds" => seeds = args.next().ok_or("--seeds K")?.parse()?,
            other => return Err(format!("unknown argument {other}").into()),
        }
    }
    let (w, h) = (800, 448);
    let worlds = [
        (
            "straight",
            fixtures::straight_road(),
            fixtures::straight_road_rig(w, h),
        ),
        (
            "intersection",
            fixtures::intersection(),
            fixtures::intersection_rig(w, h),
        ),
    ];
    let cfg = RenderConfig::default();
    for (name, world, rig) in &worlds {
        // Warm up (builds the process-wide texture and tables).
        let _ = render(world, rig, &cfg, &mut Rng::new(0));
        let mut times = Vec::with_capacity(iters);
        let mut jpeg_ms = 0.0;
        let mut cpu_ms = 0.0;
        for k in 0..iters {
            let c0 = cpu_ns();
            let t = Instant::now();
            let out = render(world, rig, &cfg, &mut Rng::new(k as u64));
            times.push(t.elapsed().as_secs_f64() * 1e3);
            cpu_ms += (cpu_ns().saturating_sub(c0)) as f64 * 1e-6;
            let t = Instant::now();
            let _ = encode_jpeg(&out.image, 90)?;
            jpeg_ms += t.elapsed().as_secs_f64() * 1e3;
        }
        times.sort_by(f64::total_cmp);
        let mean = times.iter().sum::<f64>() / times.len().max(1) as f64;
        println!(
            "{name:>12}: {w}x{h} render: CPU time {:.2} ms; wall mean {mean:.2} ms, median {:.2} ms, min {:.2} ms, max {:.2} ms; jpeg q90 {:.2} ms ({iters} renders, one thread)",
            cpu_ms / iters.max(1) as f64,
            times[times.len() / 2],
            times[0],
            times[times.len() - 1],
            jpeg_ms / iters.max(1) as f64,
        );
        if let Some(dir) = &png {
            std::fs::create_dir_all(dir)?;
            let out = render(world, rig, &cfg, &mut Rng::new(1));
            out.image.save(format!("{dir}/{name}.png"))?;
            depth_picture(&out).save(format!("{dir}/{name}_depth.png"))?;
            let plain = render(world, rig, &RenderConfig::plain(), &mut Rng::new(1));
            plain.image.save(format!("{dir}/{name}_plain.png"))?;
            if seeds > 0 {
                let cols = (seeds as f64).sqrt().ceil() as u32;
                let rows = (seeds as u32).div_ceil(cols);
                let (tw, th) = (w / 2, h / 2);
                let mut grid = RgbImage::new(cols * tw, rows * th);
                for s in 0..seeds as u32 {
                    let small = fixtures::rig(tw, th);
                    let small = synth::world::CameraRig {
                        position: rig.position,
                        heading: rig.heading,
                        ..small
                    };
                    let out = render(world, &small, &cfg, &mut Rng::new(100 + u64::from(s)));
                    image::imageops::replace(
                        &mut grid,
                        &out.image,
                        i64::from((s % cols) * tw),
                        i64::from((s / cols) * th),
                    );
                }
                grid.save(format!("{dir}/{name}_grid.png"))?;
            }
        }
    }
    Ok(())
}

/// This thread's CPU time so far (ns), from /proc/thread-self/schedstat (0 elsewhere): it
/// leaves out the time other processes held the core, unlike the wall clock.
fn cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .unwrap_or(0)
}

/// Depth as grey levels: near is bright, 100 m and beyond dark, sky blue.
fn depth_picture(out: &Rendered) -> RgbImage {
    let (w, h) = out.image.dimensions();
    RgbImage::from_fn(w, h, |x, y| {
        let d = out.depth[(y * w + x) as usize];
        if d.is_infinite() {
            image::Rgb([40, 60, 140])
        } else {
            let v = (255.0 * (1.0 - (d / 100.0).min(1.0)).powf(2.0)) as u8;
            image::Rgb([v, v, v])
        }
    })
}
