//! Checkpoints: save -> load round trip, mismatch and missing-file errors.

use burn::prelude::*;
use model::backbone::{BackboneConfig, BlockKind, MobileNetV2Config, ResNetConfig};
use model::checkpoint::{self, CONFIG_FILE, CheckpointError, WEIGHTS_FILE};
use model::{StsuConfig, StsuOutput};

fn flat(out: &StsuOutput) -> Vec<Vec<f32>> {
    let v = |t: Tensor<3>| t.into_data().try_to_vec::<f32>().expect("f32");
    let v4 = |t: Tensor<4>| t.into_data().try_to_vec::<f32>().expect("f32");
    vec![
        v(out.lanes.logits.clone()),
        v4(out.lanes.control.clone()),
        v(out.lanes.assoc_features.clone()),
        v(out.lanes.assoc_logits.clone()),
        v(out.objects.logits.clone()),
        v(out.objects.boxes.clone()),
    ]
}

#[test]
fn save_then_load_gives_bit_identical_outputs() {
    let dir = tempfile::tempdir().expect("temp dir");
    let ckpt = dir.path().join("run").join("best");
    let dev = Device::flex();
    let cfg = StsuConfig::tiny();
    dev.seed(7);
    let net = cfg.init(&dev);
    checkpoint::save(&ckpt, &net, &cfg).expect("save");
    assert!(ckpt.join(CONFIG_FILE).is_file() && ckpt.join(WEIGHTS_FILE).is_file());

    // Another seed: nothing of the loaded model may come from its own initialisation.
    dev.seed(8);
    let (loaded, loaded_cfg) = checkpoint::load(&ckpt, &dev).expect("load");
    assert_eq!(
        burn::config::config_to_json(&loaded_cfg),
        burn::config::config_to_json(&cfg)
    );
    let input = crate::common::input(&cfg, &[false, true], &dev, 3);
    let a = flat(&net.forward(input.clone()));
    let b = flat(&loaded.forward(input));
    assert_eq!(a, b, "outputs differ after save -> load");

    // Saving again over an existing checkpoint works and loads the new weights.
    dev.seed(9);
    let other = cfg.init(&dev);
    checkpoint::save(&ckpt, &other, &cfg).expect("overwrite");
    let (reloaded, _) = checkpoint::load(&ckpt, &dev).expect("reload");
    let input = crate::common::input(&cfg, &[false], &dev, 4);
    assert_eq!(
        flat(&other.forward(input.clone())),
        flat(&reloaded.forward(input))
    );
}

/// Replaces the config of the checkpoint in `dir` by `cfg` and returns the load error.
fn load_with_config(dir: &std::path::Path, cfg: &StsuConfig) -> CheckpointError {
    cfg.save(dir.join(CONFIG_FILE)).expect("write config");
    match checkpoint::load(dir, &Device::flex()) {
        Ok(_) => panic!("loading must fail"),
        Err(e) => e,
    }
}

#[test]
fn weights_of_another_width_are_listed() {
    let dir = tempfile::tempdir().expect("temp dir");
    let dev = Device::flex();
    let cfg = StsuConfig::tiny();
    checkpoint::save(dir.path(), &cfg.init(&dev), &cfg).expect("save");

    let mut wider = StsuConfig::tiny();
    wider.backbone =
        BackboneConfig::ResNet(ResNetConfig::new(BlockKind::Basic, [1, 1, 1, 1]).with_width(16));
    let err = load_with_config(dir.path(), &wider);
    let msg = err.to_string();
    let CheckpointError::Mismatch { problems, path } = err else {
        panic!("expected a mismatch, got {msg}");
    };
    assert_eq!(path, dir.path().join(WEIGHTS_FILE));
    assert!(
        problems
            .iter()
            .all(|p| p.starts_with("shape mismatch backbone.")
                || p.starts_with("shape mismatch head.aspp.")),
        "{problems:#?}"
    );
    // The stem conv: 16 output channels in the model, 8 in the file.
    assert!(
        msg.contains(
            "shape mismatch backbone.ResNet.conv1.weight: model [16, 3, 7, 7], file [8, 3, 7, 7]"
        ),
        "{msg}"
    );
    assert!(problems.len() > 20);
    assert!(
        msg.ends_with(&format!("... and {} more", problems.len() - 20)),
        "{msg}"
    );
    assert_eq!(msg.lines().count(), 1 + 20 + 1, "{msg}");
}

#[test]
fn weights_of_another_backbone_are_listed() {
    let dir = tempfile::tempdir().expect("temp dir");
    let dev = Device::flex();
    let cfg = StsuConfig::tiny();
    checkpoint::save(dir.path(), &cfg.init(&dev), &cfg).expect("save");
    let mut mobile = StsuConfig::tiny();
    mobile.backbone = BackboneConfig::MobileNetV2(MobileNetV2Config::new().with_width_mult(0.25));
    let err = load_with_config(dir.path(), &mobile);
    let CheckpointError::Mismatch { problems, .. } = &err else {
        panic!("expected a mismatch, got {err}");
    };
    let has = |prefix: &str| problems.iter().any(|p| p.starts_with(prefix));
    assert!(
        has("missing from the file: backbone.MobileNetV2.features."),
        "{err}"
    );
    assert!(has("not in the model: backbone.ResNet.layer1."), "{err}");
}

#[test]
fn missing_parts_are_named() {
    let dir = tempfile::tempdir().expect("temp dir");
    let dev = Device::flex();
    let nowhere = dir.path().join("nowhere");
    let err = checkpoint::load(&nowhere, &dev).expect_err("no dir");
    assert!(matches!(&err, CheckpointError::MissingDir(p) if *p == nowhere));
    assert!(err.to_string().contains("nowhere"), "{err}");

    let cfg = StsuConfig::tiny();
    checkpoint::save(dir.path(), &cfg.init(&dev), &cfg).expect("save");
    for name in [WEIGHTS_FILE, CONFIG_FILE] {
        let moved = dir.path().join(format!("{name}.away"));
        std::fs::rename(dir.path().join(name), &moved).expect("move");
        let err = checkpoint::load(dir.path(), &dev).expect_err("missing file");
        assert!(
            matches!(&err, CheckpointError::MissingFile(p) if *p == dir.path().join(name)),
            "{err}"
        );
        assert!(err.to_string().contains(name), "{err}");
        std::fs::rename(&moved, dir.path().join(name)).expect("move back");
    }
    checkpoint::load(dir.path(), &dev).expect("whole again");

    std::fs::write(dir.path().join(CONFIG_FILE), b"{\"backbone\": 3}").expect("write");
    let err = checkpoint::load(dir.path(), &dev).expect_err("bad config");
    assert!(matches!(err, CheckpointError::Config { .. }), "{err}");
    assert!(err.to_string().contains(CONFIG_FILE), "{err}");

    std::fs::write(
        dir.path().join(CONFIG_FILE),
        burn::config::config_to_json(&cfg),
    )
    .expect("write");
    std::fs::write(dir.path().join(WEIGHTS_FILE), b"not a burnpack").expect("write");
    let err = checkpoint::load(dir.path(), &dev).expect_err("bad weights");
    assert!(matches!(err, CheckpointError::Io { .. }), "{err}");
    assert!(err.to_string().contains(WEIGHTS_FILE), "{err}");
}

#[test]
fn unwritable_target_fails_and_keeps_the_old_checkpoint() {
    let dir = tempfile::tempdir().expect("temp dir");
    let dev = Device::flex();
    let cfg = StsuConfig::tiny();
    checkpoint::save(dir.path(), &cfg.init(&dev), &cfg).expect("save");
    let before = std::fs::read(dir.path().join(WEIGHTS_FILE)).expect("weights");

    // A directory where the config file should go: the weights are written, the config
    // cannot be renamed over a directory. (Permissions are no test here: root ignores them.)
    let blocked = tempfile::tempdir().expect("temp dir");
    std::fs::create_dir(blocked.path().join(CONFIG_FILE)).expect("dir");
    let err = checkpoint::save(blocked.path(), &cfg.init(&dev), &cfg)
        .expect_err("cannot write the config");
    assert!(matches!(&err, CheckpointError::Io { path, .. } if path.ends_with(CONFIG_FILE)));

    // A file where the checkpoint directory should be.
    let file = dir.path().join(WEIGHTS_FILE);
    let err = checkpoint::save(&file, &cfg.init(&dev), &cfg).expect_err("not a directory");
    assert!(err.to_string().contains(WEIGHTS_FILE), "{err}");
    assert_eq!(std::fs::read(&file).expect("weights"), before);
    checkpoint::load(dir.path(), &dev).expect("old checkpoint intact");
}

#[test]
fn a_config_file_reads_alone_and_its_errors_name_it() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let path = tmp.path().join("resnet.json");
    let mut cfg = StsuConfig::tiny();
    cfg.backbone = BackboneConfig::ResNet(ResNetConfig::new(BlockKind::Basic, [1, 1, 1, 1]));
    std::fs::write(&path, burn::config::config_to_json(&cfg)).expect("writes");
    let back = checkpoint::read_config(&path).expect("reads");
    assert_eq!(
        burn::config::config_to_json(&back),
        burn::config::config_to_json(&cfg)
    );

    let missing = tmp.path().join("none.json");
    let err = checkpoint::read_config(&missing).expect_err("missing");
    assert!(
        matches!(err, CheckpointError::MissingFile(ref p) if p == &missing),
        "{err}"
    );
    std::fs::write(&path, "{\"backbone\": 3}").expect("writes");
    let err = checkpoint::read_config(&path)
        .expect_err("invalid")
        .to_string();
    assert!(err.contains("resnet.json"), "{err}");

    // A setting no field reads (misspelt, or of a newer bevgraph) is refused, named with
    // its path, not silently left at its default.
    let mut v: serde_json::Value =
        serde_json::from_str(&burn::config::config_to_json(&cfg)).expect("JSON");
    v["transformer"]["dmodel"] = 8.into();
    v["dropout_everywhere"] = true.into();
    std::fs::write(&path, v.to_string()).expect("writes");
    let err = checkpoint::read_config(&path)
        .expect_err("unknown settings")
        .to_string();
    assert!(
        err.contains("resnet.json")
            && err.contains("does not know: dropout_everywhere, transformer.dmodel"),
        "{err}"
    );
    // A wrong type deep in the file names its field.
    let mut v: serde_json::Value =
        serde_json::from_str(&burn::config::config_to_json(&cfg)).expect("JSON");
    v["transformer"]["d_model"] = "wide".into();
    std::fs::write(&path, serde_json::to_string_pretty(&v).expect("JSON")).expect("writes");
    let err = checkpoint::read_config(&path)
        .expect_err("a string d_model")
        .to_string();
    assert!(err.contains("field `transformer.d_model`"), "{err}");
}
