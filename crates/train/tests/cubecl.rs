//! The network and its training on a cubecl backend (burn's wgpu; in CI on Mesa's software
//! Vulkan, llvmpipe, on the CPU), against the `flex` CPU backend: the forward pass, one
//! step's gradients, a short training run whose loss falls and whose checkpoint loads on the
//! CPU with the same outputs. Built with `--features wgpu` (scripts/cubecl-tests.sh); on a
//! machine without a wgpu adapter each test says SKIPPED (BEVGRAPH_REQUIRE_WGPU=1 or
//! BEVGRAPH_REQUIRE_ALL=1 makes that a failure).
//!
//! The tolerances: the two backends sum in other orders (tiled matrix products, other
//! reductions), so float32 results differ in their last bits and grow through the layers;
//! everything is compared relative to the tensor's largest entry.

use crate::common::{
    log_lines, opts, overfit_config, paired_gradients, scale_and_error, synth, tiny_config,
    without_randomness,
};
use burn::prelude::*;
use model::{DeviceSpec, StsuOutput};
use testkit::Tool;
use train::trainer::{Silent, Stepper, train, train_split};

/// The wgpu device, or `None` after a SKIPPED line when this machine has no adapter.
fn wgpu(test: &str) -> Option<Device> {
    match DeviceSpec::Wgpu.device() {
        Ok(device) => Some(device),
        Err(e) => {
            testkit::skip(
                test,
                Tool::Wgpu,
                &format!(
                    "{e} (Mesa's software Vulkan: apt-get install mesa-vulkan-drivers libvulkan1)"
                ),
            );
            None
        }
    }
}

/// `b`'s outputs equal `a`'s within `rel` of each output's largest entry.
fn assert_outputs_close(a: StsuOutput, b: StsuOutput, rel: f32) {
    for d in a.differences(b) {
        eprintln!(
            "{}: off by {:.2e} (largest {:.3})",
            d.name, d.max_abs, d.scale
        );
        assert!(
            d.relative() <= rel,
            "{}: off by {} (largest {})",
            d.name,
            d.max_abs,
            d.scale
        );
    }
}

#[test]
fn forward_on_wgpu_equals_flex() {
    let Some(gpu) = wgpu("forward_on_wgpu_equals_flex") else {
        return;
    };
    let tmp = tempfile::tempdir().expect("tmp");
    synth(tmp.path(), 4, 5);
    let cfg = without_randomness(tiny_config());
    let ds = dataset::Dataset::open(tmp.path()).expect("dataset");
    let (train_idx, mut settings) = train_split(&cfg, &ds, tmp.path()).expect("split");
    settings.batch_size = 2;
    let batch = train::loader::build_batch(&ds, &train_idx, &settings, 0).expect("batch");
    let cpu = Device::flex();
    cpu.seed(4);
    let net = cfg.model.init(&cpu).valid();
    let on_gpu = net.clone().to_device(&gpu);
    let want = net.forward(batch.to_input(&cpu));
    let got = on_gpu.forward(batch.to_input(&gpu));
    assert_outputs_close(want, got, 1e-3);
}

#[test]
fn gradients_on_wgpu_equal_flex() {
    let Some(gpu) = wgpu("gradients_on_wgpu_equal_flex") else {
        return;
    };
    let tmp = tempfile::tempdir().expect("tmp");
    synth(tmp.path(), 4, 6);
    let mut cfg = without_randomness(tiny_config());
    cfg.batch_size = 3;
    let ds = dataset::Dataset::open(tmp.path()).expect("dataset");
    let (train_idx, settings) = train_split(&cfg, &ds, tmp.path()).expect("split");
    let batch = train::loader::build_batch(&ds, &train_idx, &settings, 0).expect("batch");
    let cpu = Device::flex().autodiff();
    cpu.seed(2);
    let mut net = cfg.model.init(&cpu);
    // The batch norms on their running statistics (the backbone and the ASPP head frozen).
    // In training mode, batches of 3 at 1/16 of 64 x 112 give a channel a few dozen values:
    // the normalisation amplifies the last-bit differences of the two backends' sums to
    // percents of the first convolution's gradient (measured: 3%), on both backends alike;
    // the kernels themselves agree to 1e-6 (`conv_and_batch_norm_backward_on_wgpu_equal_flex`).
    net.backbone = net.backbone.freeze_leading(cfg.model.backbone.num_layers());
    net.head = net.head.freeze();
    let ad = gpu.autodiff();
    // `fork`: the same values as new leaves there (`to_device` would be a differentiable
    // step away from the CPU's parameters, which would get the gradients).
    let on_gpu = net.clone().fork(&ad);
    let (loss_cpu, grads_cpu) = Stepper::new(&cfg, cpu, 1)
        .expect("stepper")
        .gradients(&net, &batch);
    let (loss_gpu, grads_gpu) = Stepper::new(&cfg, ad, 1)
        .expect("stepper")
        .gradients(&on_gpu, &batch);
    eprintln!(
        "loss {} (flex) vs {} (wgpu)",
        loss_cpu.total, loss_gpu.total
    );
    assert!(
        (loss_cpu.total - loss_gpu.total).abs() <= 1e-4 * (1.0 + loss_cpu.total.abs()),
        "loss {} vs {}",
        loss_cpu.total,
        loss_gpu.total
    );
    let pairs = paired_gradients(&net, &grads_cpu, &on_gpu, &grads_gpu);
    // Relative to the tensor's largest entry, with a floor relative to the largest gradient
    // of all: some are all but zero (the first decoder layer's cross-attention query
    // weights, ~1e-5, whose entries cancel).
    let global = pairs
        .iter()
        .flat_map(|(_, g, _)| g.iter())
        .fold(0f32, |m, v| m.max(v.abs()));
    let mut errors: Vec<(f32, &str)> = pairs
        .iter()
        .map(|(path, x, y)| {
            let (scale, worst) = scale_and_error(x, y);
            (worst / (scale + 1e-3 * global), path.as_str())
        })
        .collect();
    errors.sort_by(|p, q| q.0.total_cmp(&p.0));
    eprintln!(
        "{} gradients (largest {global:.3}); the worst, relative to the tensor's largest entry + 1e-3 of that: {:?}",
        pairs.len(),
        &errors[..5]
    );
    // Measured: 0.8% for the first decoder layer's cross-attention key and query weights
    // (whose gradients nearly cancel: that layer starts from zeros), 0.16% for input_proj,
    // under 0.1% for the other 81.
    for (rel, path) in &errors {
        assert!(*rel <= 2e-2, "{path}: off by {rel} relative");
    }
    assert!(
        errors[3].0 <= 2e-3,
        "more than three gradients off by over 0.2%: {errors:?}"
    );
}

#[test]
fn trains_on_wgpu_and_the_checkpoint_loads_on_the_cpu() {
    let Some(gpu) = wgpu("trains_on_wgpu_and_the_checkpoint_loads_on_the_cpu") else {
        return;
    };
    let tmp = tempfile::tempdir().expect("tmp");
    let data = tmp.path().join("data");
    synth(&data, 4, 3); // 3 train samples
    let mut cfg = overfit_config(20);
    cfg.device = DeviceSpec::Wgpu;
    let run = tmp.path().join("run");
    train(&cfg, &data, &opts(&run, false), &mut Silent).expect("trains on wgpu");
    let log = log_lines(&run);
    let start = log
        .iter()
        .find(|l| l["kind"] == "start")
        .expect("a start line");
    assert_eq!(start["device"], "wgpu");
    let backend = start["backend"].as_str().expect("backend");
    eprintln!("trained on {backend}");
    assert!(!backend.contains("Flex"), "{backend}");
    let losses: Vec<f64> = log
        .iter()
        .filter(|l| l["kind"] == "step")
        .map(|l| l["loss"]["total"].as_f64().expect("total"))
        .collect();
    assert_eq!(losses.len(), 20);
    assert!(losses.iter().all(|l| l.is_finite()), "{losses:?}");
    let (first, last) = (
        losses[..5].iter().sum::<f64>() / 5.0,
        losses[15..].iter().sum::<f64>() / 5.0,
    );
    eprintln!("loss {first:.4} -> {last:.4} over 20 steps");
    assert!(last < 0.8 * first, "loss {first} -> {last}: {losses:?}");
    // The checkpoint of the wgpu run on both devices: the same outputs.
    let cpu = Device::flex();
    let (on_cpu, _) = model::checkpoint::load(&run.join("last"), &cpu).expect("loads on flex");
    let (on_gpu, _) = model::checkpoint::load(&run.join("last"), &gpu).expect("loads on wgpu");
    let ds = dataset::Dataset::open(&data).expect("dataset");
    let (train_idx, settings) = train_split(&cfg, &ds, &data).expect("split");
    let batch = train::loader::build_batch(&ds, &train_idx, &settings, 0).expect("batch");
    assert_outputs_close(
        on_cpu.valid().forward(batch.to_input(&cpu)),
        on_gpu.valid().forward(batch.to_input(&gpu)),
        1e-3,
    );
}

/// The backbone's backward kernels on their own: a ResNet stem convolution (7 x 7, stride
/// 2) and a training-mode batch norm, their input and weight gradients against flex.
#[test]
fn conv_and_batch_norm_backward_on_wgpu_equal_flex() {
    use burn::tensor::Distribution::Normal;
    let Some(gpu) = wgpu("conv_and_batch_norm_backward_on_wgpu_equal_flex") else {
        return;
    };
    let cpu = Device::flex();
    cpu.seed(1);
    let x = Tensor::<4>::random([3, 3, 64, 112], Normal(0.0, 1.0), &cpu);
    let w = Tensor::<4>::random([8, 3, 7, 7], Normal(0.0, 0.1), &cpu);
    let gamma = Tensor::<1>::random([8], Normal(1.0, 0.2), &cpu);
    let upstream = Tensor::<4>::random([3, 8, 32, 56], Normal(0.0, 1.0), &cpu);
    // d/dx, d/dw and d/dgamma of <upstream, bn(conv(x, w))> on `dev`.
    let grads_on = |dev: &Device| {
        let leaf = |t: Tensor<4>| t.to_device(dev).autodiff().require_grad();
        let (x, w) = (leaf(x.clone()), leaf(w.clone()));
        let g = gamma.clone().to_device(dev).autodiff().require_grad();
        let options = burn::tensor::ops::ConvOptions::new([2, 2], [3, 3], [1, 1], 1);
        let y = burn::tensor::module::conv2d(x.clone(), w.clone(), None, options);
        let beta = Tensor::<1>::zeros([8], &dev.clone().autodiff());
        let y = burn::tensor::module::batch_norm_train(y, g.clone(), beta, 1e-5).output;
        let grads = (y * upstream.clone().to_device(dev).autodiff())
            .sum()
            .backward();
        let host = |t: Option<Tensor<4>>| floats(t.expect("a gradient"));
        (
            host(x.grad(&grads)),
            host(w.grad(&grads)),
            floats(g.grad(&grads).expect("a gradient")),
        )
    };
    let (want, got) = (grads_on(&cpu), grads_on(&gpu));
    for (name, a, b) in [
        ("input", &want.0, &got.0),
        ("conv weight", &want.1, &got.1),
        ("batch-norm gamma", &want.2, &got.2),
    ] {
        let (scale, worst) = scale_and_error(a, b);
        eprintln!("{name} gradient: off by {worst:.2e} (largest {scale:.3})");
        assert!(
            worst <= 1e-5 * scale,
            "{name}: off by {worst} (largest {scale})"
        );
    }
}

fn floats<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().expect("float tensor")
}
