//! `Stsu::fold_batch_norm`: the folded network computes the unfolded one's outputs (within
//! 1e-4) for every backbone family, with batch-norm statistics far from the identity.

use burn::module::{Module, ModuleMapper, Param};
use burn::prelude::*;
use burn::tensor::Distribution;
use model::backbone::{Backbone, BackboneConfig, BlockKind, MobileNetLayer, ResNetConfig};
use model::{Stsu, StsuConfig, StsuOutput};

/// Replaces every batch norm's gamma, beta, running mean and variance with random values
/// (a fresh network's batch norms are the identity, which would make folding trivial).
struct RandomBatchNorms {
    path: Vec<(String, String)>,
    device: Device,
    replaced: usize,
}

impl ModuleMapper for RandomBatchNorms {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        self.path.push((name.to_owned(), container_type.to_owned()));
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let Some((name, container)) = self.path.last() else {
            return param;
        };
        if container != "Struct:BatchNorm" {
            return param;
        }
        let (lo, hi) = match name.as_str() {
            "gamma" => (0.5, 1.5),
            "beta" | "running_mean" => (-0.3, 0.3),
            "running_var" => (0.3, 2.0),
            _ => return param,
        };
        let device = self.device.clone();
        self.replaced += 1;
        param.map(|t| Tensor::random(t.dims(), Distribution::Uniform(lo, hi), &device))
    }
}

fn outputs(o: &StsuOutput) -> Vec<(&'static str, Tensor<3>)> {
    let [b, n, r, _] = o.lanes.control.dims();
    vec![
        ("lanes.logits", o.lanes.logits.clone()),
        (
            "lanes.control",
            o.lanes.control.clone().reshape([b, n, 2 * r]),
        ),
        ("lanes.assoc_features", o.lanes.assoc_features.clone()),
        ("lanes.assoc_logits", o.lanes.assoc_logits.clone()),
        ("objects.logits", o.objects.logits.clone()),
        ("objects.boxes", o.objects.boxes.clone()),
    ]
}

fn check(cfg: &StsuConfig, what: &str) {
    let dev = Device::flex();
    dev.seed(31);
    let mut mapper = RandomBatchNorms {
        path: Vec::new(),
        device: dev.clone(),
        replaced: 0,
    };
    let net: Stsu = cfg.init(&dev).map(&mut mapper).valid();
    assert!(
        mapper.replaced >= 4 * 5,
        "{what}: {} batch-norm tensors",
        mapper.replaced
    );
    let input = crate::common::input(cfg, &[false, true], &dev, 32);
    let plain = net.forward(input.clone());
    let folded = net.clone().fold_batch_norm();
    match &folded.backbone {
        Backbone::ResNet(r) => assert!(r.folded && r.conv1.bias.is_some(), "{what}"),
        Backbone::MobileNetV2(m) => {
            let MobileNetLayer::Conv(stem) = &m.features[0] else {
                panic!("features.0 is the stem")
            };
            assert!(stem.folded && stem.conv.bias.is_some(), "{what}");
        }
        Backbone::Xception65(x) => {
            assert!(x.conv1.folded && x.conv1.conv.bias.is_some(), "{what}");
        }
    }
    let fast = folded.forward(input.clone());
    for ((name, a), (_, b)) in outputs(&plain).into_iter().zip(outputs(&fast)) {
        let scale = a.clone().abs().max().into_scalar::<f32>();
        let diff = crate::common::max_diff(a, b);
        assert!(diff < 1e-4, "{what} {name}: {diff} (values up to {scale})");
    }
    // Folding twice is folding once. The same input tensor: a new one drawn from the
    // device's generator differs when other tests in this binary reseed it meanwhile.
    let twice = folded.clone().fold_batch_norm();
    let again = twice.forward(input);
    assert_eq!(
        crate::common::max_diff(again.objects.boxes, fast.objects.boxes),
        0.0,
        "{what}"
    );
}

#[test]
fn folded_resnet_basic_equals_unfolded() {
    check(&StsuConfig::tiny(), "tiny (ResNet basic, OS 16)");
}

#[test]
fn folded_resnet_bottleneck_os8_equals_unfolded() {
    let cfg = StsuConfig {
        backbone: BackboneConfig::ResNet(
            ResNetConfig::new(BlockKind::Bottleneck, [1, 2, 1, 1])
                .with_width(8)
                .with_output_stride(8),
        ),
        ..StsuConfig::tiny()
    };
    check(&cfg, "ResNet bottleneck, OS 8");
}

#[test]
fn folded_reference_layout_equals_unfolded() {
    check(
        &StsuConfig::tiny_reference(),
        "the stsu-reference layout, narrowed (Xception-65, separable ASPP)",
    );
}

#[test]
fn folded_mobilenet_small_equals_unfolded() {
    check(
        &StsuConfig::small().with_input_size([64, 112]),
        "small (MobileNetV2) at 64 x 112",
    );
}
