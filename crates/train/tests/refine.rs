//! The refine stage: its loss by hand, its labels against the evaluation's rasteriser, its
//! config errors, that no gradient reaches the frozen main network, a few steps end to end
//! on a tiny synthetic dataset that leave the main checkpoint untouched, and a stopped
//! stage that resumes to the uninterrupted stage's weights.

use std::path::Path;

use crate::common::synth;
use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;
use geom::{BevBox, Mask, Pinhole, Point, Roi};
use model::refine::RefineConfig;
use model::{SampleCamera, StsuConfig};
use scene::{ClassList, Object, Scene};
use train::config::TrainConfig;
use train::loader::HostBatch;
use train::refine::{
    REFINE_DIR, RefineError, RefineTargets, RefineTrainConfig, refine_loss, semantic_labels,
    train_refine, weighted_cross_entropy,
};

fn object(class: &str, center: [f64; 2], length: f64, width: f64, yaw: f64) -> Object {
    Object {
        class: class.into(),
        center,
        length,
        width,
        yaw,
        score: None,
    }
}

fn cells(b: &BevBox, roi: &Roi) -> geom::Spans {
    let px: Vec<Point> = b
        .corners()
        .iter()
        .map(|&c| roi.metres_to_pixel(c))
        .collect();
    geom::rasterise_convex(&px, roi.rows(), roi.cols())
}

#[test]
fn weighted_cross_entropy_hand_values() {
    let dev = Device::flex();
    // Two cells, three classes. Cell 0: logits (0, ln 2, 0) -> p = (1/4, 1/2, 1/4), label 1:
    // nll = ln 2. Cell 1: logits (0, 0, 0), label 2: nll = ln 3.
    let ln2 = std::f32::consts::LN_2;
    let logits = Tensor::<4>::from_floats([[[[0.0, 0.0]], [[ln2, 0.0]], [[0.0, 0.0]]]], &dev);
    let labels = Tensor::<3, Int>::from_ints([[[1, 2]]], &dev);
    let w = |a: f32, b: f32| Tensor::<3>::from_floats([[[a, b]]], &dev);
    let loss =
        |a, b| weighted_cross_entropy(logits.clone(), labels.clone(), w(a, b)).into_scalar::<f32>();
    let (l2, l3) = (2f32.ln(), 3f32.ln());
    assert!((loss(1.0, 1.0) - (l2 + l3) / 2.0).abs() < 1e-6);
    assert!((loss(3.0, 1.0) - (3.0 * l2 + l3) / 4.0).abs() < 1e-6);
    assert!(
        (loss(0.0, 5.0) - l3).abs() < 1e-6,
        "an invisible cell does not count"
    );
    assert_eq!(loss(0.0, 0.0), 0.0);
}

#[test]
fn labels_are_the_evaluation_cells_lowest_class_first_and_weights_follow_visibility() {
    let roi = Roi::default();
    let classes = ClassList::paper();
    let (rows, cols) = (roi.rows(), roi.cols());
    let car = BevBox::new([0.0, 10.0], 4.5, 1.9, 0.3);
    let bus = BevBox::new([1.5, 11.0], 10.0, 2.5, 1.2);
    let mut scene = Scene::new("t");
    scene.objects = vec![
        object("bus", bus.center, bus.length, bus.width, bus.yaw),
        object("car", car.center, car.length, car.width, car.yaw),
        object("tram", [5.0, 20.0], 10.0, 2.0, 0.0),
    ];
    let labels = semantic_labels(&scene, &classes, &roi);
    let (car_cells, bus_cells) = (cells(&car, &roi), cells(&bus, &roi));
    let mut both = 0;
    for r in 0..rows {
        for c in 0..cols {
            let want = match (car_cells.contains(r, c), bus_cells.contains(r, c)) {
                (true, b) => {
                    both += usize::from(b);
                    0
                }
                (false, true) => 2,
                (false, false) => 6,
            };
            assert_eq!(labels[r * cols + c], want, "cell ({r}, {c})");
        }
    }
    assert!(both > 0, "the boxes overlap");

    // Weights: the class weight where visible, 0 elsewhere; a missing mask sees everything.
    let mut mask = Mask::new(rows, cols);
    for c in 0..cols {
        for r in rows / 2..rows {
            mask.set(r, c, true);
        }
    }
    let w = [3.0, 5.0, 7.0, 25.0, 25.0, 25.0, 1.0];
    let t = RefineTargets::new(&[(&scene, Some(&mask)), (&scene, None)], &classes, &roi, &w);
    assert_eq!(t.labels.len(), 2 * rows * cols);
    let plane = rows * cols;
    for i in 0..plane {
        let (r, l) = (i / cols, labels[i] as usize);
        let visible = r >= rows / 2;
        assert_eq!(t.weights[i], if visible { w[l] } else { 0.0 });
        assert_eq!(t.weights[plane + i], w[l]);
    }
}

#[test]
fn config_errors_name_the_key() {
    let dir = tempfile::tempdir().expect("temp dir");
    let write = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).expect("write");
        p
    };
    let p = write("a.toml", "steps = 3\nhiden = 8\n");
    let e = RefineTrainConfig::load(&p)
        .expect_err("unknown key")
        .to_string();
    assert!(e.contains("a.toml") && e.contains("hiden"), "{e}");
    let p = write("b.toml", "min_score = 2.0\n");
    let e = RefineTrainConfig::load(&p).expect_err("range").to_string();
    assert!(e.contains("min_score"), "{e}");
    let p = write("c.toml", "[class_weights]\ncar = -1.0\n");
    let e = RefineTrainConfig::load(&p)
        .expect_err("negative")
        .to_string();
    assert!(e.contains("class_weights.car"), "{e}");
    let p = write("d.toml", "[class_weights]\ntram = 2.0\n");
    let cfg = RefineTrainConfig::load(&p).expect("parses");
    let e = cfg.weights(&ClassList::paper()).expect_err("not a class");
    assert!(e.contains("tram"), "{e}");

    let preset = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/refine/default.toml"
    );
    let cfg = RefineTrainConfig::load(Path::new(preset)).expect("default preset");
    let w = cfg.weights(&ClassList::paper()).expect("weights");
    assert_eq!(w, [3.0, 5.0, 7.0, 25.0, 25.0, 25.0, 1.0]);
    assert_eq!(cfg.hidden, 256);

    let preset = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/refine/synth-small.toml"
    );
    let cfg = RefineTrainConfig::load(Path::new(preset)).expect("synth-small preset");
    assert_eq!(cfg.weights(&ClassList::paper()).expect("weights"), w);
    assert_eq!((cfg.hidden, cfg.batch_size, cfg.eval_limit), (64, 4, 300));
}

/// Whether any float parameter of `module` has a gradient in `grads`.
/// The device's random generator is global: the tests that seed it and build networks take
/// turns, or one would reseed another's generator between its seed and its weights.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn any_grad<M: Module>(module: &M, grads: &burn::tensor::Gradients) -> (usize, usize) {
    struct Count<'a> {
        grads: &'a burn::tensor::Gradients,
        with: usize,
        total: usize,
    }
    impl ModuleVisitor for Count<'_> {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            self.total += 1;
            if p.val().grad(self.grads).is_some() {
                self.with += 1;
            }
        }
    }
    let mut c = Count {
        grads,
        with: 0,
        total: 0,
    };
    module.visit(&mut c);
    (c.with, c.total)
}

fn host_batch(cfg: &StsuConfig) -> HostBatch {
    let [h, w] = cfg.input_size;
    let camera = Pinhole {
        fx: 100.0,
        fy: 100.0,
        cx: 56.0,
        cy: 20.0,
        width: w as u32,
        height: h as u32,
    };
    let pixels: Vec<f32> = (0..3 * h * w).map(|i| (i % 251) as f32 / 251.0).collect();
    HostBatch {
        step: 0,
        indices: vec![0],
        pixels,
        cameras: vec![SampleCamera {
            camera,
            height: 1.6,
            left_hand_traffic: false,
        }],
        targets: Vec::new(),
        input_size: cfg.input_size,
    }
}

#[test]
fn gradients_do_not_reach_the_main_network() {
    let _serial = serial();
    let ad = Device::flex().autodiff();
    ad.seed(4);
    let model_cfg = StsuConfig::tiny();
    // The main network on the autodiff device, as the main stage trains it: the refine
    // loss must still not reach it.
    let main = model_cfg.init(&ad);
    let refine_cfg = RefineConfig::for_model(&model_cfg)
        .with_hidden(8)
        .with_min_score(0.0);
    let net = refine_cfg.init(&ad);
    let roi = refine_cfg.roi();
    let mut scene = Scene::new("s");
    scene.objects = vec![object("car", [1.0, 12.0], 4.5, 1.9, 0.2)];
    let weights = [3.0, 5.0, 7.0, 25.0, 25.0, 25.0, 1.0];
    let targets = RefineTargets::new(&[(&scene, None)], &ClassList::paper(), &roi, &weights);
    let batch = host_batch(&model_cfg);
    let loss = refine_loss(&main, &net, &refine_cfg, &batch, &targets);
    assert!(loss.clone().into_scalar::<f32>().is_finite());
    let grads = loss.backward();
    let (with, total) = any_grad(&main, &grads);
    assert!(total > 50);
    assert_eq!(
        with, 0,
        "{with} of {total} main-network parameters got a gradient"
    );
    let (with, total) = any_grad(&net, &grads);
    assert_eq!(with, total, "every refine parameter has a gradient");
}

/// A main run in `run`: the synth-tiny config and an untrained tiny checkpoint (seed 2) in
/// RUN/last.
fn main_run(run: &Path) {
    let main_preset = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/train/synth-tiny.toml"
    );
    let main_cfg = TrainConfig::load(Path::new(main_preset)).expect("synth-tiny");
    std::fs::create_dir_all(run).expect("run dir");
    std::fs::write(run.join(train::run::CONFIG_FILE), main_cfg.to_json()).expect("train.json");
    let dev = Device::flex();
    dev.seed(2);
    let main = main_cfg.model.init(&dev);
    model::checkpoint::save(&run.join("last"), &main, &main_cfg.model).expect("save main");
}

const REFINE_PRESET: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../configs/refine/synth-tiny.toml"
);

#[test]
fn a_few_refine_steps_train_checkpoint_and_leave_the_main_run_alone() {
    let _serial = serial();
    let tmp = tempfile::tempdir().expect("temp dir");
    let (data, run) = (tmp.path().join("data"), tmp.path().join("run"));
    synth(&data, 6, 3);
    main_run(&run);
    let weights_file = run.join("last").join(model::checkpoint::WEIGHTS_FILE);
    let before = std::fs::read(&weights_file).expect("main weights");
    let dev = Device::flex();

    let preset = Path::new(REFINE_PRESET);
    let cfg = RefineTrainConfig::load(preset).expect("refine preset");
    let mut seen = Vec::new();
    let summary = train_refine(&cfg, preset, &data, &run, false, &mut |r| seen.push(r.loss))
        .expect("refine stage");
    assert_eq!(summary.steps, cfg.steps);
    assert_eq!(seen.len() as u64, cfg.steps);
    assert!(seen.iter().all(|l| l.is_finite() && *l > 0.0), "{seen:?}");

    // The main checkpoint is untouched; the refine checkpoint loads.
    assert_eq!(std::fs::read(&weights_file).expect("main weights"), before);
    let refine_dir = run.join(REFINE_DIR);
    let (_, rcfg) = model::refine::load(&refine_dir.join("last"), &dev).expect("refine loads");
    assert_eq!(rcfg.hidden, 8);
    let log = std::fs::read_to_string(refine_dir.join("log.jsonl")).expect("log");
    let eval = summary.eval.expect("the dataset has a val split");
    assert!(eval.samples > 0);
    assert_eq!(eval.classes.len(), 6);
    for iou in [&eval.raw_iou, &eval.refined_iou, &eval.argmax_iou] {
        assert_eq!(iou.len(), 6);
        assert!(iou.iter().all(|v| (0.0..=1.0).contains(v)), "{iou:?}");
    }
    // The start line, one per step, the evaluation.
    assert_eq!(log.lines().count() as u64, cfg.steps + 2);
    assert!(
        log.lines()
            .last()
            .is_some_and(|l| l.contains("refine_eval"))
    );
    assert!(refine_dir.join("train.json").is_file());

    // A second stage into the same run is refused, naming the directory.
    let err =
        train_refine(&cfg, preset, &data, &run, false, &mut |_| {}).expect_err("refine run exists");
    assert!(matches!(err, RefineError::Exists { .. }), "{err}");
    assert!(err.to_string().contains(REFINE_DIR), "{err}");
    assert!(err.to_string().contains("--resume"), "{err}");
}

#[test]
fn a_resumed_refine_stage_ends_with_the_uninterrupted_weights() {
    let _serial = serial();
    let tmp = tempfile::tempdir().expect("temp dir");
    let data = tmp.path().join("data");
    synth(&data, 6, 3);
    let preset = Path::new(REFINE_PRESET);
    let cfg = RefineTrainConfig::load(preset).expect("refine preset");
    assert_eq!(cfg.steps, 4);
    let refine_weights = |run: &Path| {
        let last = run.join(REFINE_DIR).join("last");
        let (net, _) = model::refine::load(&last, &Device::flex()).expect("refine loads");
        crate::common::named_float_tensors(&net)
    };

    let full = tmp.path().join("full");
    main_run(&full);
    train_refine(&cfg, preset, &data, &full, false, &mut |_| {}).expect("4 steps");

    // Stopped after 2 steps (its checkpoint), then resumed with its own train.json to 4.
    let part = tmp.path().join("part");
    main_run(&part);
    let first = RefineTrainConfig {
        steps: 2,
        ..cfg.clone()
    };
    train_refine(&first, preset, &data, &part, false, &mut |_| {}).expect("2 steps");
    let own = part.join(REFINE_DIR).join(train::run::CONFIG_FILE);
    let mut again = RefineTrainConfig::load(&own).expect("the stage's train.json reads back");
    assert_eq!(again.steps, 2);
    again.steps = 4;
    let mut steps = Vec::new();
    let s = train_refine(&again, &own, &data, &part, true, &mut |r| {
        steps.push(r.step)
    })
    .expect("resumes");
    assert_eq!((s.first_step, s.steps), (2, 4));
    assert_eq!(steps, [2, 3]);
    let log = std::fs::read_to_string(part.join(REFINE_DIR).join("log.jsonl")).expect("log");
    let logged: Vec<u64> = log
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["kind"] == "refine_step")
        .map(|v| v["step"].as_u64().expect("step"))
        .collect();
    assert_eq!(
        logged,
        [0, 1, 2, 3],
        "the first part's steps are kept, once"
    );
    assert_eq!(
        log.matches("refine_eval").count(),
        1,
        "one final evaluation"
    );
    assert_eq!(
        refine_weights(&full),
        refine_weights(&part),
        "the resumed stage differs from the uninterrupted one"
    );

    // Resuming a stage that has none is refused, naming what is missing.
    let none = tmp.path().join("none");
    main_run(&none);
    let err = train_refine(&cfg, preset, &data, &none, true, &mut |_| {}).expect_err("nothing");
    assert!(err.to_string().contains("nothing to resume"), "{err}");
}
