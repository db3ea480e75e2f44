//! Pretrained backbone weights: torchvision's MobileNetV2 checkpoint when it has been
//! fetched (`scripts/fetch-weights.sh`), and the mismatch errors on small checkpoints that
//! the tests write.

use std::path::{Path, PathBuf};

use burn::prelude::*;
use burn::store::pytorch_reader::PytorchReader;
use burn::store::{BurnToPyTorchAdapter, ModuleSnapshot, PyTorchToBurnAdapter, SafetensorsStore};
use model::backbone::{BlockKind, MobileNetLayer, MobileNetV2, MobileNetV2Config, ResNetConfig};
use model::pretrained::{self, MOBILENET_V2_FILE, PretrainedError};

/// `$BEVGRAPH_WEIGHTS_DIR`, default `.cache/weights` in the repository.
fn weights_dir() -> PathBuf {
    match std::env::var_os("BEVGRAPH_WEIGHTS_DIR") {
        Some(d) => PathBuf::from(d),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.cache/weights"),
    }
}

/// The checkpoint's path, or `None` after [`testkit::skip`] (a failure when
/// `BEVGRAPH_REQUIRE_WEIGHTS=1`, as in CI).
fn checkpoint_or_skip(test: &str) -> Option<PathBuf> {
    let path = weights_dir().join(MOBILENET_V2_FILE);
    if path.is_file() {
        return Some(path);
    }
    let why = format!(
        "{} does not exist (run scripts/fetch-weights.sh, or set BEVGRAPH_WEIGHTS_DIR)",
        path.display()
    );
    testkit::skip(test, testkit::Tool::Weights, &why);
    None
}

/// The f32 values of a tensor of the torch file, read with the same reader.
fn torch_values(reader: &PytorchReader, key: &str) -> Vec<f32> {
    let t = reader
        .get(key)
        .unwrap_or_else(|| panic!("{key} in the file"));
    t.read()
        .expect("read")
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().expect("f32")
}

fn block(net: &MobileNetV2, i: usize) -> &model::backbone::InvertedResidual {
    match &net.features[i] {
        MobileNetLayer::InvertedResidual(b) => b,
        MobileNetLayer::Conv(_) => panic!("features.{i} is a block"),
    }
}

#[test]
fn torchvision_mobilenet_v2_loads() {
    let Some(path) = checkpoint_or_skip("torchvision_mobilenet_v2_loads") else {
        return;
    };
    let dev = Device::flex();
    let mut net = MobileNetV2Config::new().init(&dev);
    let report = pretrained::load_mobilenet_v2(&mut net, &path).expect("loads");
    // 262 tensors in the file less features.18 (conv + 4 BN) and the classifier (2).
    assert_eq!(report.applied, 262 - 5 - 2);
    assert!(report.skipped.iter().any(|k| k == "classifier.1.weight"));
    assert!(report.skipped.iter().any(|k| k == "features.18.0.weight"));

    let reader = PytorchReader::new(&path).expect("reader");
    let MobileNetLayer::Conv(stem) = &net.features[0] else {
        panic!("features.0 is the stem");
    };
    let ours = values(stem.conv.weight.val());
    let theirs = torch_values(&reader, "features.0.0.weight");
    assert_eq!(ours, theirs, "stem conv weight");
    let sum: f64 = theirs.iter().map(|&x| f64::from(x)).sum();
    let our_sum: f64 = ours.iter().map(|&x| f64::from(x)).sum();
    assert_eq!(sum, our_sum);
    assert_eq!(
        values(stem.bn.gamma.val()),
        torch_values(&reader, "features.0.1.weight")
    );
    // features.1 has no expansion: conv.{0.0, 0.1, 1, 2}.
    let b1 = block(&net, 1);
    assert!(b1.expand.is_none());
    assert_eq!(
        values(b1.project.weight.val()),
        torch_values(&reader, "features.1.conv.1.weight")
    );
    assert_eq!(
        values(b1.bn.running_var.value()),
        torch_values(&reader, "features.1.conv.2.running_var")
    );
    // An expanded block: conv.{0.0, 0.1, 1.0, 1.1, 2, 3}.
    let b17 = block(&net, 17);
    let expand = b17.expand.as_ref().expect("expansion");
    assert_eq!(
        values(expand.conv.weight.val()),
        torch_values(&reader, "features.17.conv.0.0.weight")
    );
    assert_eq!(
        values(b17.dw.bn.beta.val()),
        torch_values(&reader, "features.17.conv.1.1.bias")
    );
    assert_eq!(
        values(b17.bn.running_mean.value()),
        torch_values(&reader, "features.17.conv.3.running_mean")
    );

    let x = Tensor::<4>::ones([1, 3, 64, 96], &dev) * 0.5;
    let f = net.forward(x);
    assert_eq!(f.out.dims(), [1, 320, 4, 6]);
    assert_eq!(f.low_level.dims(), [1, 24, 16, 24]);
    let out = values(f.out);
    assert!(out.iter().all(|v| v.is_finite()));
    assert!(out.iter().any(|&v| v != 0.0));
}

#[test]
fn torchvision_mobilenet_v2_loads_into_the_small_preset() {
    let Some(path) = checkpoint_or_skip("torchvision_mobilenet_v2_loads_into_the_small_preset")
    else {
        return;
    };
    let dev = Device::flex();
    let mut net = model::StsuConfig::small().init(&dev);
    let report = pretrained::load_backbone(&mut net, &path).expect("loads");
    assert_eq!(report.applied, 255);

    // Another width: every conv and BN shape is listed, at most 20 of them.
    let mut narrow = MobileNetV2Config::new().with_width_mult(0.5).init(&dev);
    let err = pretrained::load_mobilenet_v2(&mut narrow, &path).expect_err("mismatch");
    let msg = err.to_string();
    assert!(
        msg.contains(
            "shape mismatch features.0.conv.weight: model [16, 3, 3, 3], file [32, 3, 3, 3]"
        ),
        "{msg}"
    );
    assert!(msg.contains("more"), "{msg}");
}

/// A MobileNetV2 of `width` saved as safetensors with PyTorch-style names (no enum
/// variants, BN `weight` / `bias`), in memory.
///
/// Returns the saved network too: parameters initialise lazily, so a second network built
/// from the same seed is not guaranteed to hold the same values (and other tests may reseed
/// the device concurrently); comparisons are made against the network that was saved.
fn synthetic(width: f64, dev: &Device) -> (MobileNetV2, Vec<u8>) {
    let net = MobileNetV2Config::new().with_width_mult(width).init(dev);
    let mut store = SafetensorsStore::from_bytes(None)
        .skip_enum_variants(true)
        .with_to_adapter(BurnToPyTorchAdapter);
    net.save_into(&mut store).expect("save");
    let bytes = store.get_bytes().expect("bytes");
    (net, bytes)
}

fn reader_of(bytes: Vec<u8>) -> SafetensorsStore {
    SafetensorsStore::from_bytes(Some(bytes))
        .skip_enum_variants(true)
        .with_from_adapter(PyTorchToBurnAdapter)
        .allow_partial(true)
        .validate(false)
}

#[test]
fn synthetic_checkpoint_loads_and_mismatches_are_listed() {
    let dev = Device::flex();
    let name = Path::new("synthetic.safetensors");

    // Same width: everything loads, bit for bit.
    dev.seed(1);
    let (reference, bytes) = synthetic(0.25, &dev);
    dev.seed(2);
    let mut net = MobileNetV2Config::new().with_width_mult(0.25).init(&dev);
    let report = pretrained::load_mobilenet_v2_from(&mut net, &mut reader_of(bytes.clone()), name)
        .expect("loads");
    assert_eq!(report.applied, 255);
    let x = Tensor::<4>::ones([1, 3, 32, 32], &dev);
    assert_eq!(
        values(net.forward(x.clone()).out),
        values(reference.forward(x).out)
    );

    // Deliberately wrong names: one key renamed, the extra keys torchvision has.
    let mut store = reader_of(bytes)
        .with_key_remapping(
            r"^features\.5\.project\.weight$",
            "features.5.projection.weight",
        )
        .with_key_remapping(r"^features\.17\.bn\.bias$", "features.17.bn.offset");
    let err = pretrained::load_mobilenet_v2_from(&mut net, &mut store, name).expect_err("names");
    let msg = err.to_string();
    let PretrainedError::Mismatch { problems, path } = err else {
        panic!("expected a mismatch: {msg}");
    };
    assert_eq!(path, name);
    let mut sorted = problems.clone();
    sorted.sort();
    assert_eq!(
        sorted,
        [
            "missing from the file: features.17.bn.beta",
            "missing from the file: features.5.project.weight",
            "not in the model: features.17.bn.offset",
            "not in the model: features.5.projection.weight",
        ],
        "{msg}"
    );
    assert!(msg.contains("synthetic.safetensors"), "{msg}");

    // Another width: shape mismatches, listed 20 at a time.
    let mut wide = MobileNetV2Config::new().with_width_mult(0.5).init(&dev);
    let err = pretrained::load_mobilenet_v2_from(
        &mut wide,
        &mut reader_of(synthetic(0.25, &dev).1),
        name,
    )
    .expect_err("shapes");
    let PretrainedError::Mismatch { problems, .. } = &err else {
        panic!("expected a mismatch: {err}");
    };
    assert!(
        problems.iter().all(|p| p.starts_with("shape mismatch ")),
        "{err}"
    );
    assert!(problems.len() > 20);
    let msg = err.to_string();
    assert_eq!(msg.lines().count(), 22, "{msg}");
    assert!(
        msg.contains("features.0.conv.weight: model [16, 3, 3, 3], file [8, 3, 3, 3]"),
        "{msg}"
    );
}

#[test]
fn synthetic_resnet_checkpoint_loads() {
    let dev = Device::flex();
    let cfg = ResNetConfig::new(BlockKind::Basic, [1, 1, 1, 1]).with_width(8);
    dev.seed(3);
    let src = cfg.init(&dev);
    let mut store = SafetensorsStore::from_bytes(None)
        .skip_enum_variants(true)
        .with_to_adapter(BurnToPyTorchAdapter);
    src.save_into(&mut store).expect("save");
    let bytes = store.get_bytes().expect("bytes");
    dev.seed(4);
    let mut net = cfg.init(&dev);
    let report =
        pretrained::load_resnet_from(&mut net, &mut reader_of(bytes), Path::new("r.safetensors"))
            .expect("loads");
    assert!(report.applied > 0);
    let x = Tensor::<4>::ones([1, 3, 32, 32], &dev);
    assert_eq!(
        values(net.forward(x.clone()).out),
        values(src.forward(x).out)
    );
}

#[test]
fn missing_or_unreadable_files_are_named() {
    let dev = Device::flex();
    let dir = tempfile::tempdir().expect("temp dir");
    let mut net = MobileNetV2Config::new().with_width_mult(0.25).init(&dev);
    let missing = dir.path().join(MOBILENET_V2_FILE);
    let err = pretrained::load_mobilenet_v2(&mut net, &missing).expect_err("missing");
    assert!(matches!(&err, PretrainedError::MissingFile(p) if *p == missing));
    assert!(err.to_string().contains(MOBILENET_V2_FILE), "{err}");

    let junk = dir.path().join("junk.pth");
    std::fs::write(&junk, b"not a torch file").expect("write");
    let err = pretrained::load_mobilenet_v2(&mut net, &junk).expect_err("junk");
    assert!(matches!(err, PretrainedError::Read { .. }), "{err}");
    assert!(err.to_string().contains("junk.pth"), "{err}");
}
