//! The exported file also loads and runs in tract (Sonos' pure-Rust ONNX runtime, the
//! `tract-onnx` library as a dev-dependency): tract optimises the graph for a batch of 2 and
//! runs it; its outputs must equal the burn model's within 1e-4 (absolute plus relative),
//! and the same comparison must reject outputs moved by 1e-3.

use crate::common::{host, input, network, outputs};
use burn::prelude::*;
use model::StsuConfig;
use model::backbone::{BackboneConfig, MobileNetV2Config};
use tract_onnx::prelude::*;
// tract's, not burn's (both preludes have one).
use tract_onnx::prelude::Tensor;

/// The tolerance: `|a - b| <= ABS + REL * |b|` for every value.
const ABS: f32 = 1e-4;
const REL: f32 = 1e-4;

/// The first value of `got` outside the tolerance around `want`, as a message.
fn mismatch(name: &str, got: &[f32], want: &[f32]) -> Option<String> {
    if got.len() != want.len() {
        return Some(format!("{name}: {} values, want {}", got.len(), want.len()));
    }
    got.iter()
        .zip(want)
        .enumerate()
        .find(|(_, (a, b))| (*a - *b).abs() > ABS + REL * b.abs() || !a.is_finite())
        .map(|(i, (a, b))| format!("{name}[{i}]: tract {a}, burn {b}"))
}

#[test]
fn the_tolerance_check_is_live() {
    assert!(mismatch("x", &[1.0, 2.0], &[1.0, 2.0 + 5e-5]).is_none());
    assert!(mismatch("x", &[1.0, 2.0], &[1.0, 2.001]).is_some());
    assert!(mismatch("x", &[1.0], &[1.0, 2.0]).is_some());
    assert!(mismatch("x", &[f32::NAN], &[1.0]).is_some());
}

#[test]
fn tract_runs_the_exported_graph() {
    // The tiny preset (ResNet, DETR's zero decoder target), the demo model's layout
    // (MobileNetV2 with ReLU6, the ASPP's pooled branch, the query embeddings as target).
    let mut mnv2 = StsuConfig::tiny();
    mnv2.backbone = BackboneConfig::MobileNetV2(MobileNetV2Config::new().with_width_mult(0.25));
    mnv2.transformer.query_as_target = true;
    mnv2.input_size = [64, 112];
    // And the stsu-reference layout (Xception-65, the separable ASPP, the cumulative BEV
    // encoding with its triangular sums and boolean masks).
    for (i, cfg) in [StsuConfig::tiny(), mnv2, StsuConfig::tiny_reference()]
        .iter()
        .enumerate()
    {
        check_in_tract(cfg, 81 + 10 * i as u64);
    }
}

/// A host tensor for tract.
fn tract_f32((shape, data): (Vec<usize>, Vec<f32>)) -> TValue {
    Tensor::from_shape(&shape, &data)
        .expect("a tensor of its own shape")
        .into()
}

/// Runs `cfg`'s exported network in tract on a batch of 2 and compares with burn.
fn check_in_tract(cfg: &StsuConfig, seed: u64) {
    let dev = Device::flex();
    let net = network(cfg, &dev, seed);
    let exported = onnx::export(&net, cfg, &onnx::ExportOptions::default()).expect("exports");
    let tmp = tempfile::tempdir().expect("tempdir");
    let model_path = tmp.path().join("tiny.onnx");
    onnx::write_model(&model_path, &exported).expect("writes");

    let left_hand = [true, false];
    let batch = input(cfg.input_size, &left_hand, &dev, seed + 1);
    let images = host(batch.images.clone());
    let intrinsics = host(batch.intrinsics.clone());
    let height = host(batch.camera_height.clone());
    let facts = [images.0.clone(), intrinsics.0.clone(), height.0.clone()];
    let mut model = tract_onnx::onnx()
        .model_for_path(&model_path)
        .expect("tract reads the exported file");
    for (i, shape) in facts.iter().enumerate() {
        model
            .set_input_fact(i, f32::fact(shape).into())
            .expect("input fact");
    }
    model
        .set_input_fact(3, bool::fact([left_hand.len()]).into())
        .expect("input fact");
    let plan = model
        .into_optimized()
        .and_then(|m| m.into_runnable())
        .expect("tract optimises the graph");
    let left = Tensor::from_shape(&[left_hand.len()], &left_hand).expect("the traffic side");
    let got = plan
        .run(tvec![
            tract_f32(images),
            tract_f32(intrinsics),
            tract_f32(height),
            left.into()
        ])
        .expect("tract runs the graph");

    let reference = outputs(net.forward(batch));
    assert_eq!(
        got.len(),
        reference.len(),
        "the six outputs, and the end points if any"
    );
    let names = onnx::OUTPUTS.iter().chain([&onnx::ENDPOINTS_OUTPUT]);
    let mut moved_rejected = false;
    for ((name, (shape, want)), value) in names.zip(&reference).zip(&got) {
        let value = value.cast_to::<f32>().expect("f32 output");
        assert_eq!(value.shape(), shape.as_slice(), "{name}: shape");
        let values: Vec<f32> = value
            .to_plain_array_view::<f32>()
            .expect("f32 values")
            .iter()
            .copied()
            .collect();
        if let Some(m) = mismatch(name, &values, want) {
            panic!("tract's outputs differ from burn's: {m}");
        }
        // The comparison is live: outputs moved by 1e-3 fail it.
        let moved: Vec<f32> = want.iter().map(|x| x + 1e-3).collect();
        moved_rejected |= mismatch(name, &values, &moved).is_some();
    }
    assert!(moved_rejected, "outputs moved by 1e-3 passed the check");
}
