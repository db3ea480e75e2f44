//! Helpers shared by the crate's integration tests.

use std::path::Path;

use dataset::groundtruth::ground_truth;
use dataset::{DatasetMeta, DatasetWriter, Sample, split_for};
use geom::{Parametrisation, Roi};
use scene::ClassList;
use synth::render::{RenderConfig, encode_jpeg, render};
use synth::worldgen::{WorldConfig, generate_world, sample_rng};
use train::config::{Duration, TrainConfig};
use train::trainer::TrainOptions;

/// The synth-tiny preset (`configs/train/synth-tiny.toml`).
pub fn tiny_config() -> TrainConfig {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/train/synth-tiny.toml"
    );
    TrainConfig::load(Path::new(path)).expect("synth-tiny preset")
}

/// `cfg` without randomness in its steps: no augmentation, no dropout.
pub fn without_randomness(mut cfg: TrainConfig) -> TrainConfig {
    cfg.augment.probability = 0.0;
    cfg.model.transformer.dropout = 0.0;
    cfg.model.head.aspp.dropout = 0.0;
    cfg
}

/// The synth-tiny preset set up to fit one batch of 3 in `steps` steps: no randomness, a
/// constant learning rate of 2e-3 for the whole network, no validation, one checkpoint at
/// the end.
pub fn overfit_config(steps: u64) -> TrainConfig {
    let mut cfg = without_randomness(tiny_config());
    cfg.batch_size = 3;
    cfg.duration = Duration::Steps(steps);
    cfg.optimizer.lr = 2e-3;
    cfg.optimizer.backbone_lr = 2e-3;
    cfg.schedule = train::schedule::ScheduleConfig::default();
    cfg.eval_every = 0;
    cfg.checkpoint_every = 0;
    cfg
}

/// The options of a run in `run` (continued from `RUN/last` with `resume`), to its end.
pub fn opts(run: &Path, resume: bool) -> TrainOptions {
    TrainOptions {
        run_dir: run.to_path_buf(),
        resume,
        stop_at: None,
    }
}

/// The lines of `RUN/log.jsonl`.
pub fn log_lines(run: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join("log.jsonl"))
        .expect("log")
        .lines()
        .map(|l| serde_json::from_str(l).expect("json line"))
        .collect()
}

/// Writes a synthetic dataset of `n` samples (200 x 112 images, a quarter val) into `dir`.
pub fn synth(dir: &Path, n: usize, seed: u64) {
    let world_cfg = WorldConfig {
        image_width: 200,
        image_height: 112,
        ..WorldConfig::default()
    };
    let (roi, classes) = (Roi::default(), ClassList::paper());
    let meta = DatasetMeta::new(
        "synthetic",
        "synthetic",
        &roi,
        &classes,
        Parametrisation::ChordLength,
    );
    let mut w = DatasetWriter::create(dir, meta).expect("create dataset");
    for i in 0..n {
        let mut rng = sample_rng(seed, i as u64);
        let (world, rig) = generate_world(&mut rng, &world_cfg);
        let gt = ground_truth(&world, &rig, &roi, &classes, Parametrisation::ChordLength);
        let img = render(&world, &rig, &RenderConfig::default(), &mut rng);
        let jpeg = encode_jpeg(&img.image, 90).expect("jpeg");
        let sample = Sample::from_rig(
            format!("s{i:03}"),
            split_for(i as u64, 0.25),
            &rig,
            world.left_hand_traffic,
            gt.scene,
        );
        w.add(sample, &jpeg, Some(&gt.visibility)).expect("add");
    }
    w.finish().expect("finish");
}

/// Every float tensor of `net` (parameters and batch-norm running statistics) with its
/// parameter path (`backbone.ResNet.conv1.weight`), in visiting order.
pub fn named_float_tensors<M: burn::module::Module>(net: &M) -> Vec<(String, Vec<f32>)> {
    named_floats(net, None)
}

/// The gradient in `grads` of every parameter of `net` that has one, with its parameter
/// path, in visiting order.
#[allow(dead_code)] // each test crate compiles this module; only trainer.rs uses this one
pub fn named_gradients<M: burn::module::Module>(
    net: &M,
    grads: &burn::optim::GradientsParams,
) -> Vec<(String, Vec<f32>)> {
    named_floats(net, Some(grads))
}

/// The gradients of two copies of one network (`a` with `ga`, `b` with `gb`: another pass,
/// device or sharding), paired by parameter path: `(path, a's, b's)`. Asserts that the
/// same parameters, more than 20, have one.
#[allow(dead_code)] // each test crate compiles this module
pub fn paired_gradients<M: burn::module::Module>(
    a: &M,
    ga: &burn::optim::GradientsParams,
    b: &M,
    gb: &burn::optim::GradientsParams,
) -> Vec<(String, Vec<f32>, Vec<f32>)> {
    let (x, y) = (named_gradients(a, ga), named_gradients(b, gb));
    assert!(x.len() > 20, "{} parameters with gradients", x.len());
    assert_eq!(
        x.iter().map(|g| &g.0).collect::<Vec<_>>(),
        y.iter().map(|g| &g.0).collect::<Vec<_>>(),
        "the same parameters have gradients"
    );
    x.into_iter()
        .zip(y)
        .map(|((path, u), (_, v))| (path, u, v))
        .collect()
}

/// The largest entry of `a` in absolute value, and how far `b` is from `a` at most.
#[allow(dead_code)] // each test crate compiles this module
pub fn scale_and_error(a: &[f32], b: &[f32]) -> (f32, f32) {
    assert_eq!(a.len(), b.len());
    let scale = a.iter().fold(0f32, |m, v| m.max(v.abs()));
    let worst = a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
    (scale, worst)
}

/// The float tensors of `net`, or with `grads` their gradients, by parameter path.
fn named_floats<M: burn::module::Module>(
    net: &M,
    grads: Option<&burn::optim::GradientsParams>,
) -> Vec<(String, Vec<f32>)> {
    use burn::prelude::*;
    struct Collect<'a> {
        grads: Option<&'a burn::optim::GradientsParams>,
        path: Vec<String>,
        out: Vec<(String, Vec<f32>)>,
    }
    impl burn::module::ModuleVisitor for Collect<'_> {
        fn enter_module(&mut self, name: &str, _container: &str) {
            self.path.push(name.to_owned());
        }
        fn exit_module(&mut self, _name: &str, _container: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, p: &burn::module::Param<Tensor<D>>) {
            let tensor = match self.grads {
                None => Some(p.val()),
                Some(g) => g.get::<D>(p.id),
            };
            if let Some(t) = tensor {
                let values = t.into_data().try_to_vec::<f32>().expect("f32");
                self.out.push((self.path.join("."), values));
            }
        }
    }
    let mut c = Collect {
        grads,
        path: Vec::new(),
        out: Vec::new(),
    };
    net.visit(&mut c);
    c.out
}
