//! Times the forward pass of a preset at its input size on the default CPU backend (flex).
//!
//! `cargo run --release -p model --example forward_time [PRESET] [RUNS] [BATCH]`
//! (defaults: `small`, 5 runs, batch 1). Prints each run and the median, after one untimed
//! warm-up run. Threads: rayon's default (all cores; `RAYON_NUM_THREADS` overrides).

use std::time::Instant;

use burn::prelude::*;
use burn::tensor::Distribution;
use model::{SampleCamera, StsuConfig, StsuInput, num_trainable_params};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let preset = args.first().map_or("small", String::as_str);
    let runs: usize = args.get(1).map_or(Ok(5), |s| s.parse())?;
    let batch: usize = args.get(2).map_or(Ok(1), |s| s.parse())?;
    let cfg = StsuConfig::preset(preset)?;
    let device = Device::flex();
    device.seed(0);
    let net = cfg.init(&device);
    let [h, w] = cfg.input_size;
    let camera = geom::Pinhole {
        fx: 1266.4,
        fy: 1266.4,
        cx: 816.3,
        cy: 491.5,
        width: 1600,
        height: 900,
    };
    let cams = vec![
        SampleCamera {
            camera,
            height: 1.51,
            left_hand_traffic: false,
        };
        batch
    ];
    let images = Tensor::<4>::random([batch, 3, h, w], Distribution::Uniform(0.0, 1.0), &device);
    let input = StsuInput::new(images, &cams);
    println!(
        "preset {preset}: {} trainable parameters, input {batch} x 3 x {h} x {w}, {} threads",
        num_trainable_params(&net),
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    let run = |i: Option<usize>| -> f64 {
        let t = Instant::now();
        let out = net.forward(input.clone());
        // Reading the results back forces the computation to finish.
        let _ = out.lanes.logits.into_data();
        let _ = out.objects.boxes.into_data();
        let ms = t.elapsed().as_secs_f64() * 1e3;
        match i {
            Some(i) => println!("run {i}: {ms:.1} ms"),
            None => println!("warm-up: {ms:.1} ms"),
        }
        ms
    };
    run(None);
    let mut times: Vec<f64> = (0..runs).map(|i| run(Some(i))).collect();
    times.sort_by(f64::total_cmp);
    if let Some(median) = times.get(times.len() / 2) {
        println!(
            "median forward {median:.1} ms over {runs} runs (min {:.1} ms)",
            times[0]
        );
    }
    Ok(())
}
