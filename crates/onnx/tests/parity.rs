//! ONNX Runtime runs the exported graph and gives the burn model's outputs (within 1e-4)
//! and, through the same post-processing, the same scenes. Needs libonnxruntime
//! (`scripts/fetch-onnxruntime.sh`) and the `ort` feature; says SKIPPED otherwise (and
//! fails when `BEVGRAPH_REQUIRE_ORT=1`).
// Without the `ort` feature only the skip paths compile.
#![cfg_attr(
    not(feature = "ort"),
    allow(unused_imports, dead_code, clippy::needless_return)
)]

use crate::common::{input, max_abs_diff, network, ort_library, outputs};
use burn::prelude::*;
use model::StsuConfig;
use model::backbone::{BackboneConfig, MobileNetV2Config, ResNetConfig};

/// Exports `cfg`'s network, runs both engines on a mixed-traffic batch of 3 at `size`, and
/// returns per output the largest difference between the engines and, as the scale a
/// wrong graph would show, the largest change of burn's output between two different
/// batches (other images, traffic sides flipped).
#[cfg(feature = "ort")]
fn parity(
    cfg: &StsuConfig,
    size: [usize; 2],
    seed: u64,
    attention: onnx::AttentionOps,
) -> Vec<(f32, f32)> {
    let dev = Device::flex();
    let net = network(cfg, &dev, seed);
    let exported = onnx::export(
        &net,
        cfg,
        &onnx::ExportOptions {
            input_size: Some(size),
            attention,
        },
    )
    .expect("exports");
    let options = onnx::EngineOptions {
        intra_threads: 2,
        ..onnx::EngineOptions::default()
    };
    let mut engine =
        onnx::OrtEngine::from_bytes(&exported.to_bytes(), &options).expect("ORT loads the file");
    let batch = input(size, &[false, true, false], &dev, seed + 1);
    let reference = outputs(net.forward(batch.clone()));
    let got = engine.run(&batch, &dev).expect("ORT runs");

    // The same post-processing gives the same scenes.
    let post = cfg.postprocess().expect("post-processing");
    let tokens = ["a", "b", "c"];
    let burn_scenes = post.forward(&net.forward(batch.clone()), &tokens);
    let ort_scenes = post.forward(&got, &tokens);
    for (a, b) in burn_scenes.iter().zip(&ort_scenes) {
        assert_eq!(a.lanes.len(), b.lanes.len(), "{}: lane count", a.token);
        assert_eq!(
            a.objects.len(),
            b.objects.len(),
            "{}: object count",
            a.token
        );
        assert_eq!(a.lanes.edges, b.lanes.edges, "{}: edges", a.token);
    }

    let got = outputs(got);
    let other = outputs(net.forward(input(size, &[true, false, true], &dev, seed + 2)));
    reference
        .iter()
        .zip(&got)
        .zip(&other)
        .zip(onnx::OUTPUTS)
        .map(|((((rs, rd), (gs, gd)), (_, od)), name)| {
            assert_eq!(rs, gs, "{name}: shape");
            (max_abs_diff(rd, gd), max_abs_diff(rd, od))
        })
        .collect()
}

/// Every output within 1e-4 of burn's, and at least 10 times closer than the change a
/// different input makes (so that a wrong graph cannot hide under the tolerance).
#[cfg(feature = "ort")]
fn check(name: &str, diffs: &[(f32, f32)]) {
    for ((d, spread), out) in diffs.iter().zip(onnx::OUTPUTS) {
        println!("{name}: {out}: max |ORT - burn| {d:.2e}, change with the input {spread:.2e}");
        assert!(*d <= 1e-4, "{name}: {out} differs by {d}");
        assert!(
            *d * 10.0 <= *spread,
            "{name}: {out} differs by {d}, the input changes it by only {spread}"
        );
    }
}

#[test]
fn tiny_preset_matches_burn() {
    if ort_library("tiny_preset_matches_burn").is_none() {
        return;
    }
    #[cfg(feature = "ort")]
    {
        let cfg = StsuConfig::tiny();
        check(
            "tiny",
            &parity(&cfg, cfg.input_size, 21, onnx::AttentionOps::Portable),
        );
    }
}

/// ONNX Runtime's fused `MultiHeadAttention` (the contrib domain is declared) computes
/// what burn's attention computes, in the encoder and in both decoder attentions.
#[test]
fn fused_attention_matches_burn() {
    let cfg = StsuConfig::tiny();
    let net = network(&cfg, &Device::flex(), 23);
    let fused = onnx::ExportOptions {
        attention: onnx::AttentionOps::OrtFused,
        ..Default::default()
    };
    let exported = onnx::export(&net, &cfg, &fused).expect("exports");
    let mha = exported.stats.op_counts.get("MultiHeadAttention").copied();
    let layers = cfg.transformer.num_encoder_layers + 2 * cfg.transformer.num_decoder_layers;
    assert_eq!(mha, Some(layers), "one fused node per attention");
    assert_eq!(exported.stats.op_counts.get("Softmax"), None);
    let domains: Vec<_> = exported
        .model
        .opset_import
        .iter()
        .filter_map(|o| o.domain.clone())
        .collect();
    assert!(domains.iter().any(|d| d == "com.microsoft"), "{domains:?}");
    let portable = onnx::export(&net, &cfg, &onnx::ExportOptions::default()).expect("exports");
    assert_eq!(
        portable.model.opset_import.len(),
        1,
        "portable: the ONNX domain only"
    );
    assert_eq!(
        exported.stats.flops, portable.stats.flops,
        "the same FLOPs counted"
    );

    if ort_library("fused_attention_matches_burn").is_none() {
        return;
    }
    #[cfg(feature = "ort")]
    check(
        "tiny, fused attention",
        &parity(&cfg, cfg.input_size, 23, onnx::AttentionOps::OrtFused),
    );
}

#[test]
fn other_backbones_and_output_stride_8_match_burn() {
    if ort_library("other_backbones_and_output_stride_8_match_burn").is_none() {
        return;
    }
    #[cfg(feature = "ort")]
    {
        // OS 8: dilated ResNet stages and the bilinear halving of the head (Resize), and a
        // 1-layer association classifier.
        let mut os8 = StsuConfig::tiny();
        os8.backbone = BackboneConfig::ResNet(
            ResNetConfig::new(model::backbone::BlockKind::Bottleneck, [1, 1, 1, 1])
                .with_width(4)
                .with_output_stride(8),
        );
        os8.lane_head.classifier_layers = 1;
        check(
            "tiny, ResNet bottleneck OS 8",
            &parity(&os8, [72, 120], 31, onnx::AttentionOps::Portable),
        );
        // MobileNetV2 (ReLU6, depthwise convolutions, inverted residuals) with the image-only
        // and BEV-only encodings.
        let mut mnv2 = StsuConfig::tiny();
        mnv2.backbone = BackboneConfig::MobileNetV2(MobileNetV2Config::new().with_width_mult(0.25));
        mnv2.position.kind = model::position::PositionEncodingKind::Bev;
        mnv2.position.log = false;
        check(
            "tiny, MobileNetV2 x0.25, BEV encoding",
            &parity(&mnv2, [64, 112], 41, onnx::AttentionOps::Portable),
        );
        let mut image = StsuConfig::tiny();
        image.position.kind = model::position::PositionEncodingKind::Image;
        check(
            "tiny, image encoding",
            &parity(&image, [64, 96], 51, onnx::AttentionOps::Portable),
        );
        // The decoder started from the query embeddings.
        let mut qtgt = StsuConfig::tiny();
        qtgt.transformer.query_as_target = true;
        check(
            "tiny, query as target",
            &parity(&qtgt, [64, 112], 61, onnx::AttentionOps::Portable),
        );
    }
}

#[test]
#[ignore = "heavy (a minute): scripts/heavy-tests.sh runs it"]
fn small_preset_at_reduced_input_matches_burn() {
    if ort_library("small_preset_at_reduced_input_matches_burn").is_none() {
        return;
    }
    #[cfg(feature = "ort")]
    check(
        "small at 224 x 400",
        &parity(
            &StsuConfig::small(),
            [224, 400],
            61,
            onnx::AttentionOps::Portable,
        ),
    );
}
