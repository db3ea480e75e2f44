//! The network end to end on the tiny preset: shapes, batch consistency, traffic side.

use crate::common::{input, max_diff};
use burn::prelude::*;
use model::backbone::{BackboneConfig, MobileNetV2Config, ResNetConfig};
use model::{StsuConfig, StsuOutput};

fn check_shapes(out: &StsuOutput, cfg: &StsuConfig, b: usize) {
    let (n, m) = (cfg.num_lane_queries, cfg.num_object_queries);
    let r = cfg.lane_head.num_control_points;
    let c = cfg.classes.len();
    let heads =
        std::iter::once((&out.lanes, &out.objects)).chain(out.aux.iter().map(|(l, o)| (l, o)));
    for (lanes, objects) in heads {
        assert_eq!(lanes.logits.dims(), [b, n, 2]);
        assert_eq!(lanes.control.dims(), [b, n, r, 2]);
        assert_eq!(lanes.assoc_features.dims(), [b, n, cfg.lane_head.assoc_dim]);
        assert_eq!(lanes.assoc_logits.dims(), [b, n, n]);
        assert_eq!(objects.logits.dims(), [b, m, c + 1]);
        assert_eq!(objects.boxes.dims(), [b, m, 5]);
    }
    assert_eq!(out.aux.len(), cfg.transformer.num_decoder_layers - 1);
    assert_eq!(out.batch_size(), b);
}

#[test]
fn output_shapes_batch_1_and_2() {
    let dev = Device::flex();
    dev.seed(1);
    let cfg = StsuConfig::tiny();
    let net = cfg.init(&dev);
    for left in [vec![false], vec![false, true]] {
        let t = std::time::Instant::now();
        let out = net.forward(input(&cfg, &left, &dev, 2));
        println!("tiny forward, batch {}: {:?}", left.len(), t.elapsed());
        check_shapes(&out, &cfg, left.len());
        let boxes = out.objects.boxes;
        let angle = boxes.clone().narrow(2, 4, 1);
        assert!(angle.clone().min().into_scalar::<f32>() >= 0.0);
        assert!(angle.max().into_scalar::<f32>() <= std::f32::consts::PI);
        let unit = boxes.narrow(2, 0, 4);
        assert!(
            unit.clone().min().into_scalar::<f32>() >= 0.0
                && unit.max().into_scalar::<f32>() <= 1.0
        );
    }
}

#[test]
fn aux_outputs_per_decoder_layer() {
    let dev = Device::flex();
    dev.seed(3);
    let mut cfg = StsuConfig::tiny();
    cfg.transformer.num_decoder_layers = 3;
    let net = cfg.init(&dev);
    let out = net.forward(input(&cfg, &[false, true], &dev, 4));
    check_shapes(&out, &cfg, 2);
    assert_eq!(out.aux.len(), 2);
    let off = cfg.clone().with_aux_loss(false).init(&dev);
    assert!(off.forward(input(&cfg, &[false], &dev, 4)).aux.is_empty());
}

#[test]
fn batched_forward_equals_one_by_one() {
    let dev = Device::flex();
    dev.seed(5);
    let mut cfg = StsuConfig::tiny();
    cfg.transformer.num_decoder_layers = 2;
    let net = cfg.init(&dev);
    let batch = input(&cfg, &[false, true, false], &dev, 6);
    let all = net.forward(batch.clone());
    for i in 0..3 {
        let one = net.forward(batch.narrow(i, 1));
        let pick3 = |t: Tensor<3>| t.narrow(0, i, 1);
        let pairs = [
            (pick3(all.lanes.logits.clone()), one.lanes.logits.clone()),
            (
                pick3(all.lanes.assoc_features.clone()),
                one.lanes.assoc_features.clone(),
            ),
            (
                pick3(all.lanes.assoc_logits.clone()),
                one.lanes.assoc_logits.clone(),
            ),
            (
                pick3(all.objects.logits.clone()),
                one.objects.logits.clone(),
            ),
            (pick3(all.objects.boxes.clone()), one.objects.boxes.clone()),
            (
                pick3(all.aux[0].0.logits.clone()),
                one.aux[0].0.logits.clone(),
            ),
        ];
        for (k, (a, b)) in pairs.into_iter().enumerate() {
            let d = max_diff(a, b);
            assert!(d < 1e-5, "sample {i}, output {k}: {d}");
        }
        let d = max_diff(all.lanes.control.clone().narrow(0, i, 1), one.lanes.control);
        assert!(d < 1e-5, "sample {i}, control: {d}");
    }
}

#[test]
fn traffic_side_selects_the_query_set() {
    let dev = Device::flex();
    dev.seed(7);
    let cfg = StsuConfig::tiny();
    let net = cfg.init(&dev);
    let right = input(&cfg, &[false], &dev, 8);
    let mut left = right.clone();
    left.left_hand_traffic = left.left_hand_traffic.bool_not();
    let (a, b) = (net.forward(right.clone()), net.forward(left.clone()));
    // At initialisation the decoder output depends little on the query (DETR's zero
    // targets, near-uniform attention), but it does depend on it: the same input with the
    // same side is bit-identical (below), the other side is not.
    assert!(max_diff(a.lanes.logits.clone(), b.lanes.logits) > 1e-6);
    assert!(max_diff(a.objects.boxes.clone(), b.objects.boxes) > 1e-6);
    // The queries themselves: right-hand ones are `query_embed` then `object_embed`.
    let q = net.queries(right.left_hand_traffic.clone());
    let expect = Tensor::cat(
        vec![net.query_embed.weight.val(), net.object_embed.weight.val()],
        0,
    );
    assert_eq!(max_diff(q.squeeze_dim::<2>(0), expect), 0.0);
    let q = net.queries(left.left_hand_traffic.clone());
    let expect = Tensor::cat(
        vec![
            net.left_query_embed.weight.val(),
            net.left_object_embed.weight.val(),
        ],
        0,
    );
    assert_eq!(max_diff(q.squeeze_dim::<2>(0), expect), 0.0);
    // Same input, same side: same output.
    assert_eq!(
        max_diff(a.lanes.logits, net.forward(right).lanes.logits),
        0.0
    );
}

#[test]
fn other_backbones_run() {
    let dev = Device::flex();
    dev.seed(9);
    let resnet50_os8 = ResNetConfig::resnet50().with_width(4).with_output_stride(8);
    for backbone in [
        BackboneConfig::MobileNetV2(MobileNetV2Config::new().with_width_mult(0.25)),
        BackboneConfig::MobileNetV2(
            MobileNetV2Config::new()
                .with_width_mult(0.25)
                .with_output_stride(8),
        ),
        BackboneConfig::ResNet(resnet50_os8),
        BackboneConfig::ResNet(ResNetConfig::resnet34().with_width(4)),
    ] {
        let mut cfg = StsuConfig::tiny();
        cfg.backbone = backbone;
        let out = cfg
            .init(&dev)
            .forward(input(&cfg, &[true, false], &dev, 10));
        check_shapes(&out, &cfg, 2);
    }
}
