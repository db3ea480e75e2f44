//! Parity with the PyTorch reference of the network (`bench/stsu_torch.py`): the same
//! weights (exported by `model::torch_reference`) and the same input give the same outputs within
//! 1e-4, every output of every decoder layer, for the `tiny` preset and for `small` at a
//! reduced input size; and a torchvision-layout ResNet checkpoint written by torch loads
//! through `model::pretrained::load_resnet` and computes torch's feature maps.
//!
//! Runs when `BEVGRAPH_TORCH_PYTHON` names a Python with torch, numpy and safetensors
//! (`bench/setup.sh` makes one: `.cache/venv-torch/bin/python`); otherwise each test says
//! SKIPPED and passes. `BEVGRAPH_REQUIRE_TORCH=1` (set in CI) turns the skip into a failure.

use std::path::{Path, PathBuf};
use std::process::Command;

use burn::prelude::*;
use burn::store::{ModuleStore, SafetensorsStore};
use model::backbone::{BlockKind, ResNetConfig};
use model::{StsuConfig, pretrained, torch_reference};

fn reference_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../bench/stsu_torch.py")
}

/// Runs the reference script with `args`; panics with its output when it fails.
fn run_reference(python: &Path, args: &[&str]) -> String {
    let out = Command::new(python)
        .arg(reference_script())
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", python.display()));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success(),
        "stsu_torch.py {args:?} failed:\n{text}"
    );
    text
}

/// Exports `cfg` with seeded weights and a two-sample batch (one per traffic side) and
/// checks the reference's outputs.
fn parity(cfg: &StsuConfig, name: &str) {
    let Some(python) = testkit::python(name, testkit::Tool::Torch) else {
        return;
    };
    let dir = tempfile::tempdir().expect("temp dir");
    let dev = Device::flex();
    dev.seed(21);
    let net = cfg.init(&dev).valid();
    let input = crate::common::input(cfg, &[false, true], &dev, 22);
    let out = torch_reference::write_reference_dir(dir.path(), &net, cfg, &input).expect("export");
    assert_eq!(out.aux.len(), cfg.transformer.num_decoder_layers - 1);
    let dir_arg = dir.path().to_str().expect("utf-8 path");
    let report = run_reference(&python, &["check", dir_arg, "--tol", "1e-4"]);
    eprintln!("{name}:\n{report}");
    assert!(report.contains("parity ok"), "{report}");
}

#[test]
fn tiny_preset_matches_pytorch() {
    parity(&StsuConfig::tiny(), "tiny_preset_matches_pytorch");
}

#[test]
fn small_preset_at_reduced_size_matches_pytorch() {
    // The whole small network (MobileNetV2, ASPP 256, 2 / 3 layers, 100 + 100 queries) at
    // 96 x 160 (6 x 10 tokens): the weights are the preset's, only the input is smaller.
    parity(
        &StsuConfig::small().with_input_size([96, 160]),
        "small_preset_at_reduced_size_matches_pytorch",
    );
}

#[test]
fn output_stride_8_and_other_encodings_match_pytorch() {
    // The other code paths: a bottleneck ResNet at output stride 8 (dilated layer3 and
    // layer4, the ASPP rates doubled, the head's bilinear halving) and the image-only and
    // BEV-only (without log) positional encodings.
    use model::backbone::BackboneConfig;
    use model::position::{PositionEncodingConfig, PositionEncodingKind};
    let os8 = StsuConfig {
        backbone: BackboneConfig::ResNet(
            ResNetConfig::new(BlockKind::Bottleneck, [1, 1, 1, 1])
                .with_width(8)
                .with_output_stride(8),
        ),
        ..StsuConfig::tiny()
    };
    parity(
        &os8.clone()
            .with_position(PositionEncodingConfig::new().with_kind(PositionEncodingKind::Image)),
        "output_stride_8_image_encoding",
    );
    parity(
        &os8.with_position(
            PositionEncodingConfig::new()
                .with_kind(PositionEncodingKind::Bev)
                .with_log(false),
        ),
        "output_stride_8_bev_encoding",
    );
}

#[test]
fn decoder_started_from_the_queries_matches_pytorch() {
    let mut cfg = StsuConfig::tiny();
    cfg.transformer.query_as_target = true;
    parity(&cfg, "decoder_started_from_the_queries_matches_pytorch");
}

/// The tensor `name` of a safetensors file.
fn tensor<const D: usize>(store: &mut SafetensorsStore, name: &str, dev: &Device) -> Tensor<D> {
    let t = store
        .get_tensor(name)
        .expect("read")
        .unwrap_or_else(|| panic!("{name} in the file"));
    Tensor::<D>::from_data(burn::store::bridge::to_data(t).expect("data"), dev)
}

#[test]
fn torchvision_resnet_written_by_torch_loads() {
    let Some(python) = testkit::python(
        "torchvision_resnet_written_by_torch_loads",
        testkit::Tool::Torch,
    ) else {
        return;
    };
    let dir = tempfile::tempdir().expect("temp dir");
    let dir_arg = dir.path().to_str().expect("utf-8 path");
    for (block, kind) in [
        ("basic", BlockKind::Basic),
        ("bottleneck", BlockKind::Bottleneck),
    ] {
        run_reference(
            &python,
            &[
                "torchvision-resnet",
                dir_arg,
                "--block",
                block,
                "--layers",
                "1,2,1,1",
                "--width",
                "8",
            ],
        );
        let dev = Device::flex();
        let cfg = ResNetConfig::new(kind, [1, 2, 1, 1]).with_width(8);
        let mut net = cfg.init(&dev);
        let path = dir.path().join("resnet.pth");
        let report = pretrained::load_resnet(&mut net, &path).expect("loads");
        assert!(
            report.skipped.iter().any(|k| k == "fc.weight"),
            "{report:?}"
        );
        let mut io = SafetensorsStore::from_file(dir.path().join("resnet_io.safetensors"));
        let x = tensor::<4>(&mut io, "x", &dev);
        let f = net.forward(x);
        let d_out = crate::common::max_diff(f.out, tensor::<4>(&mut io, "out", &dev));
        let d_low = crate::common::max_diff(f.low_level, tensor::<4>(&mut io, "low_level", &dev));
        assert!(
            d_out < 1e-4 && d_low < 1e-4,
            "{block}: out {d_out}, low_level {d_low}"
        );

        // The same file into a network of another depth: the keys are listed.
        let mut deeper = ResNetConfig::new(kind, [1, 3, 1, 1])
            .with_width(8)
            .init(&dev);
        let err = pretrained::load_resnet(&mut deeper, &path).expect_err("mismatch");
        assert!(
            err.to_string()
                .contains("missing from the file: layer2.2.conv1.weight"),
            "{err}"
        );
    }
}
