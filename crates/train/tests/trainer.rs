//! The training loop on a tiny synthetic dataset: it trains and logs finite losses, writes
//! `best` / `last` checkpoints that load, resumes at the right step with the same final
//! weights as an uninterrupted run, stops on a NaN with a clear message, and overfits one
//! small batch; frozen backbone layers stay as they were through a resume; data-parallel
//! workers give the one-pass gradient and train.

use std::path::{Path, PathBuf};

use crate::common::{
    log_lines, named_float_tensors, named_gradients, opts, overfit_config, paired_gradients,
    scale_and_error, synth, tiny_config, without_randomness,
};
use burn::prelude::*;
use train::config::{Duration, TrainConfig};
use train::trainer::{Silent, Stepper, TrainError, TrainOptions, train, train_split};

/// Every float tensor of a checkpoint (parameters and batch-norm running statistics).
fn weights(dir: &Path) -> Vec<Vec<f32>> {
    named_weights(dir).into_iter().map(|(_, v)| v).collect()
}

/// Every float tensor of a checkpoint with its parameter path (`backbone.ResNet.conv1.weight`).
fn named_weights(dir: &Path) -> Vec<(String, Vec<f32>)> {
    let (net, _) = model::checkpoint::load(dir, &Device::flex()).expect("checkpoint loads");
    named_float_tensors(&net)
}

struct Data {
    _tmp: tempfile::TempDir,
    dir: PathBuf,
}

fn dataset(n: usize) -> Data {
    let tmp = tempfile::tempdir().expect("tmp");
    let dir = tmp.path().join("data");
    synth(&dir, n, 3);
    Data { _tmp: tmp, dir }
}

/// Training reseeds the device's global random generator at every step (dropout masks
/// depend on the seed and the step), so tests that train in this binary would reseed each
/// other's generator when run in parallel: they take turns.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

#[test]
fn trains_logs_checkpoints_and_resumes() {
    let _serial = serial();
    let data = dataset(8);
    let tmp = tempfile::tempdir().expect("tmp");
    let cfg = tiny_config();

    // Uninterrupted: 6 steps.
    let full = tmp.path().join("full");
    let s = train(&cfg, &data.dir, &opts(&full, false), &mut Silent).expect("trains");
    assert_eq!(s.steps, 6);
    let lines = log_lines(&full);
    let steps: Vec<&serde_json::Value> = lines.iter().filter(|l| l["kind"] == "step").collect();
    assert_eq!(steps.len(), 6);
    for l in &steps {
        for term in [
            "total",
            "lane_class",
            "lane_control",
            "association",
            "object_class",
        ] {
            assert!(l["loss"][term].as_f64().is_some_and(f64::is_finite), "{l}");
        }
        assert!(l["grad_norm"].as_f64().is_some_and(f64::is_finite), "{l}");
        assert!(l["lr"].as_f64().is_some_and(|v| v > 0.0), "{l}");
    }
    let evals: Vec<&serde_json::Value> = lines.iter().filter(|l| l["kind"] == "eval").collect();
    assert_eq!(evals.len(), 2, "eval_every 3 of 6 steps");
    assert!(evals[0]["report"]["protocol"] == "stsu-v1", "{}", evals[0]);
    for name in ["last", "best"] {
        assert!(full.join(name).join("model.bpk").is_file(), "{name}");
    }
    assert!(full.join("train.json").is_file());
    assert_eq!(
        TrainConfig::load(&full.join("train.json"))
            .expect("resolved config reads back")
            .to_json(),
        cfg.to_json()
    );

    // Interrupted after 2 steps (not a checkpoint step), then resumed to 6.
    let part = tmp.path().join("part");
    let stopped = TrainOptions {
        stop_at: Some(2),
        ..opts(&part, false)
    };
    let s = train(&cfg, &data.dir, &stopped, &mut Silent).expect("first part");
    assert_eq!(s.steps, 2);
    let state: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(part.join("last").join("state.json")).expect("state"),
    )
    .expect("json");
    assert_eq!(state["step"], 2);
    let resumed = train(&cfg, &data.dir, &opts(&part, true), &mut Silent).expect("resumes");
    assert_eq!((resumed.first_step, resumed.steps), (2, 6));
    let steps: Vec<u64> = log_lines(&part)
        .iter()
        .filter(|l| l["kind"] == "step")
        .map(|l| l["step"].as_u64().expect("step"))
        .collect();
    assert_eq!(steps, (0..6).collect::<Vec<_>>());

    // A second uninterrupted run tells whether the backend is deterministic here.
    let again = tmp.path().join("again");
    train(&cfg, &data.dir, &opts(&again, false), &mut Silent).expect("trains again");
    let full_w = weights(&full.join("last"));
    let max_diff = |x: &[Vec<f32>], y: &[Vec<f32>]| {
        assert_eq!(x.len(), y.len());
        x.iter()
            .zip(y)
            .flat_map(|(a, b)| a.iter().zip(b).map(|(p, q)| (p - q).abs()))
            .fold(0.0f32, f32::max)
    };
    let noise = max_diff(&full_w, &weights(&again.join("last")));
    let resume_diff = max_diff(&full_w, &weights(&part.join("last")));
    eprintln!("max |w| difference: two fresh runs {noise}, fresh vs resumed {resume_diff}");
    // flex is deterministic here: two fresh runs agree bit for bit, and so does a run
    // interrupted and resumed (weights, optimizer state, batch-norm statistics, data order
    // and dropout masks all continue exactly).
    assert_eq!(noise, 0.0, "two fresh runs differ");
    assert_eq!(
        resume_diff, 0.0,
        "the resumed run differs from the uninterrupted one"
    );

    // A fresh run into a used directory is refused.
    let e = train(&cfg, &data.dir, &opts(&full, false), &mut Silent).expect_err("exists");
    assert!(e.to_string().contains("--resume"), "{e}");
}

#[test]
fn nan_guard_names_the_step_and_the_term() {
    let _serial = serial();
    let data = dataset(4);
    let tmp = tempfile::tempdir().expect("tmp");
    let mut cfg = tiny_config();
    // A learning rate this large blows the weights up within a few steps.
    cfg.optimizer.lr = 1e30;
    cfg.optimizer.backbone_lr = 1e30;
    cfg.optimizer.clip_norm = 0.0;
    cfg.schedule = train::schedule::ScheduleConfig::default();
    cfg.duration = Duration::Steps(20);
    cfg.eval_every = 0;
    let e = train(
        &cfg,
        &data.dir,
        &opts(&tmp.path().join("run"), false),
        &mut Silent,
    )
    .expect_err("diverges");
    match &e {
        TrainError::NonFinite { step, term, .. } => {
            assert!(*step > 0 && *step < 20, "{e}");
            assert!(term.starts_with("loss ") || term == "gradient norm", "{e}");
        }
        other => panic!("expected the NaN guard, got {other}"),
    }
    assert!(e.to_string().starts_with("step "), "{e}");
}

#[test]
fn missing_pretrained_weights_say_how_to_get_them() {
    let _serial = serial();
    let data = dataset(4);
    let tmp = tempfile::tempdir().expect("tmp");
    let mut cfg = tiny_config();
    cfg.pretrained = Some(tmp.path().join("absent.pth"));
    let e = train(
        &cfg,
        &data.dir,
        &opts(&tmp.path().join("run"), false),
        &mut Silent,
    )
    .expect_err("missing");
    assert!(e.to_string().contains("scripts/fetch-weights.sh"), "{e}");
}

/// The loop learns: on one fixed batch (batch = the whole train split, no augmentation,
/// no dropout) the loss falls by a large factor and the matched control points approach
/// the targets.
#[test]
fn overfits_one_small_batch() {
    let _serial = serial();
    let data = dataset(4); // 3 train samples
    let tmp = tempfile::tempdir().expect("tmp");
    let cfg = overfit_config(150);
    let run = tmp.path().join("run");
    train(&cfg, &data.dir, &opts(&run, false), &mut Silent).expect("trains");
    let losses: Vec<(f64, f64)> = log_lines(&run)
        .iter()
        .filter(|l| l["kind"] == "step")
        .map(|l| {
            (
                l["loss"]["total"].as_f64().expect("total"),
                l["loss"]["lane_control"].as_f64().expect("l1"),
            )
        })
        .collect();
    let first = losses[..5].iter().map(|l| l.0).sum::<f64>() / 5.0;
    let last = losses[losses.len() - 5..].iter().map(|l| l.0).sum::<f64>() / 5.0;
    let (l1_first, l1_last) = (losses[0].1, losses[losses.len() - 1].1);
    eprintln!("total {first:.4} -> {last:.4}, control L1 {l1_first:.4} -> {l1_last:.4}");
    assert!(last < first / 3.0, "total {first} -> {last}");
    assert!(
        l1_last < l1_first / 3.0,
        "control L1 {l1_first} -> {l1_last}"
    );
}

#[test]
fn frozen_backbone_layers_keep_their_weights_through_a_resume() {
    let _serial = serial();
    let data = dataset(8);
    let tmp = tempfile::tempdir().expect("tmp");
    let mut cfg = tiny_config();
    // The tiny ResNet's stem and layer1: frozen from the start and again after the resume.
    cfg.optimizer.frozen_backbone_layers = 2;
    let run = tmp.path().join("run");
    let stopped = TrainOptions {
        stop_at: Some(1),
        ..opts(&run, false)
    };
    train(&cfg, &data.dir, &stopped, &mut Silent).expect("first step");
    let after_one = named_weights(&run.join("last"));
    train(&cfg, &data.dir, &opts(&run, true), &mut Silent).expect("resumes");
    let after_all = named_weights(&run.join("last"));
    assert_eq!(after_one.len(), after_all.len());
    let frozen = |path: &str| {
        [
            "backbone.ResNet.conv1",
            "backbone.ResNet.bn1",
            "backbone.ResNet.layer1.",
        ]
        .iter()
        .any(|p| path.starts_with(p))
    };
    let (mut n_frozen, mut changed) = (0, Vec::new());
    for ((path, a), (path_b, b)) in after_one.iter().zip(&after_all) {
        assert_eq!(path, path_b);
        if frozen(path) {
            // Weights and the batch norms' running statistics alike.
            assert_eq!(a, b, "{path} changed although frozen");
            n_frozen += 1;
        } else if a != b {
            changed.push(path.as_str());
        }
    }
    assert!(n_frozen >= 4, "{n_frozen} frozen tensors: the paths moved?");
    assert!(
        changed
            .iter()
            .any(|p| p.starts_with("backbone.ResNet.layer2.")),
        "layer2 is trained: {changed:?}"
    );
    assert!(
        changed.iter().any(|p| !p.starts_with("backbone.")),
        "the heads are trained: {changed:?}"
    );
}

#[test]
fn two_workers_give_the_one_pass_gradient() {
    let _serial = serial();
    let data = dataset(12); // 9 train samples
    let mut cfg = without_randomness(tiny_config());
    cfg.batch_size = 5; // shards of 3 and 2 samples
    let ds = dataset::Dataset::open(&data.dir).expect("dataset");
    let (train_idx, settings) = train_split(&cfg, &ds, &data.dir).expect("split");
    let batch = train::loader::build_batch(&ds, &train_idx, &settings, 0).expect("batch");
    assert_eq!(batch.len(), 5);
    let ad = Device::flex().autodiff();
    ad.seed(1);
    let mut net = cfg.model.init(&ad);
    // Batch norms on their running statistics: in training mode each shard's batch norms
    // see the shard's statistics, not the batch's (as DistributedDataParallel), and then the
    // gradients differ by design. Everything else trains.
    net.backbone = net.backbone.freeze_leading(cfg.model.backbone.num_layers());
    net.head = net.head.freeze();
    let one = Stepper::new(&cfg, ad.clone(), 1).expect("one worker");
    let mut two_cfg = cfg.clone();
    two_cfg.workers = 2;
    let two = Stepper::new(&two_cfg, ad.clone(), 1).expect("two workers");
    let (loss_one, grads_one) = one.gradients(&net, &batch);
    let (loss_two, grads_two) = two.gradients(&net, &batch);
    for (name, a, b) in [
        ("total", loss_one.total, loss_two.total),
        ("lane_class", loss_one.lane_class, loss_two.lane_class),
        ("lane_control", loss_one.lane_control, loss_two.lane_control),
        ("association", loss_one.association, loss_two.association),
        ("object_class", loss_one.object_class, loss_two.object_class),
        ("aux_total", loss_one.aux_total, loss_two.aux_total),
    ] {
        assert!(
            (a - b).abs() <= 1e-5 * (1.0 + a.abs()),
            "{name}: {a} vs {b}"
        );
    }
    let pairs = paired_gradients(&net, &grads_one, &net, &grads_two);
    for (path, a, b) in &pairs {
        // Relative to the tensor's largest entry; some are all but zero (the first decoder
        // layer's self-attention query weights: ~1e-6).
        let (scale, worst) = scale_and_error(a, b);
        assert!(
            worst <= 1e-4 * scale + 1e-8,
            "{path}: off by {worst} (largest {scale})"
        );
    }
    // The same workers again give the same gradients bit for bit (no dropout here).
    let (_, again) = two.gradients(&net, &batch);
    let again: Vec<Vec<f32>> = named_gradients(&net, &again)
        .into_iter()
        .map(|g| g.1)
        .collect();
    assert_eq!(again, pairs.into_iter().map(|p| p.2).collect::<Vec<_>>());
}

#[test]
fn two_workers_train_their_batch_norms_and_resume() {
    let _serial = serial();
    let data = dataset(8);
    let tmp = tempfile::tempdir().expect("tmp");
    let mut cfg = tiny_config();
    cfg.workers = 2;
    let run = tmp.path().join("run");
    let stopped = TrainOptions {
        stop_at: Some(3),
        ..opts(&run, false)
    };
    train(&cfg, &data.dir, &stopped, &mut Silent).expect("three steps");
    let mid = named_weights(&run.join("last"));
    let summary = train(&cfg, &data.dir, &opts(&run, true), &mut Silent).expect("resumes");
    assert_eq!((summary.first_step, summary.steps), (3, 6));
    let end = named_weights(&run.join("last"));
    let steps: Vec<_> = log_lines(&run)
        .into_iter()
        .filter(|l| l["kind"] == "step")
        .collect();
    assert_eq!(steps.len(), 6);
    assert!(
        steps
            .iter()
            .all(|l| l["loss"]["total"].as_f64().is_some_and(f64::is_finite))
    );
    // Both the parameters and the running statistics the workers' batch norms kept moved.
    let moved = |suffix: &str| {
        mid.iter()
            .zip(&end)
            .any(|((p, a), (_, b))| p.ends_with(suffix) && a != b)
    };
    assert!(moved(".weight"), "no parameter changed");
    assert!(
        moved("running_mean"),
        "no batch norm's running mean changed"
    );
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("train.json")).expect("train.json"))
            .expect("json");
    assert_eq!(saved["workers"], 2);
}

/// `init`: a run starts from a checkpoint's network and weights, here one with the
/// reference code's lane layout (three lane logits, the endpoint head) as `bevgraph import
/// stsu` writes it. With both learning rates 0 every parameter stays the checkpoint's
/// (the batch norms' running statistics move: they are not parameters), the losses are
/// finite, and a config whose [model] is another network is refused.
#[test]
fn init_starts_from_a_checkpoint_with_the_reference_lane_layout() {
    let _serial = serial();
    let data = dataset(8);
    let tmp = tempfile::tempdir().expect("tmp");
    let ck = tmp.path().join("ck");
    let mut net_cfg = tiny_config().model;
    net_cfg.lane_head.num_logits = 3;
    net_cfg.lane_head.endpoints = true;
    let device = Device::flex();
    device.seed(11);
    model::checkpoint::save(&ck, &net_cfg.init(&device), &net_cfg).expect("save");

    // What `init = DIR` resolves to (the parsing: config.rs's tests).
    let mut cfg = tiny_config();
    cfg.init = Some(ck.clone());
    cfg.pretrained = None;
    cfg.model = model::checkpoint::read_config(&ck.join("config.json")).expect("config");
    cfg.optimizer.lr = 0.0;
    cfg.optimizer.backbone_lr = 0.0;

    let run = tmp.path().join("run");
    let summary = train(&cfg, &data.dir, &opts(&run, false), &mut Silent).expect("trains");
    assert!(summary.last_loss.is_some_and(|l| l.total.is_finite()));
    let params = |dir: &Path| -> Vec<(String, Vec<f32>)> {
        named_weights(dir)
            .into_iter()
            .filter(|(name, _)| !name.contains("running_"))
            .collect()
    };
    let (before, after) = (params(&ck), params(&run.join("last")));
    assert_eq!(before.len(), after.len());
    assert!(
        before.iter().any(|(n, _)| n.contains("endpoint")),
        "the endpoint head is there"
    );
    for ((name, a), (_, b)) in before.iter().zip(&after) {
        assert_eq!(a, b, "{name} moved with learning rate 0");
    }

    // [model] of another network beside init.
    let mut other = cfg.clone();
    other.model.lane_head.num_logits = 2;
    let err = train(
        &other,
        &data.dir,
        &opts(&tmp.path().join("other"), false),
        &mut Silent,
    )
    .expect_err("another network");
    assert!(matches!(err, TrainError::Init { .. }), "{err}");
    assert!(err.to_string().contains("leave [model] out"), "{err}");
}
