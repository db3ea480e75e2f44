//! The exported file's structure, without running it: it decodes, declares opset 17, the
//! named inputs and outputs with a symbolic batch axis, is topologically ordered, has no
//! batch norm left, and carries the config; unsupported settings fail with their path.

use std::collections::HashSet;

use crate::common::network;
use burn::nn::PaddingConfig2d;
use burn::prelude::*;
use model::StsuConfig;
use onnx::proto::{ModelProto, ValueInfoProto};
use prost::Message;

fn dims(v: &ValueInfoProto) -> Vec<String> {
    let shape = v
        .r#type
        .as_ref()
        .and_then(|t| t.tensor_type.as_ref())
        .and_then(|t| t.shape.as_ref())
        .expect("a tensor shape");
    shape
        .dim
        .iter()
        .map(|d| match (&d.dim_value, &d.dim_param) {
            (Some(v), None) => v.to_string(),
            (None, Some(p)) => p.clone(),
            other => panic!("a dimension with both or neither value: {other:?}"),
        })
        .collect()
}

#[test]
fn tiny_graph_is_well_formed() {
    let dev = Device::flex();
    let cfg = StsuConfig::tiny();
    let net = network(&cfg, &dev, 5);
    let exported = onnx::export(&net, &cfg, &onnx::ExportOptions::default()).expect("exports");
    let model = ModelProto::decode(exported.to_bytes().as_slice()).expect("decodes");
    assert_eq!(model, exported.model);
    assert_eq!(model.opset_import.len(), 1);
    assert_eq!(model.opset_import[0].version, Some(onnx::OPSET));
    const { assert!(onnx::OPSET >= 17) };
    let graph = model.graph.as_ref().expect("a graph");

    let [h, w] = cfg.input_size;
    let names: Vec<&str> = graph
        .input
        .iter()
        .filter_map(|i| i.name.as_deref())
        .collect();
    assert_eq!(names, onnx::INPUTS);
    assert_eq!(
        dims(&graph.input[0]),
        ["batch", "3", &h.to_string(), &w.to_string()]
    );
    assert_eq!(dims(&graph.input[1]), ["batch", "4"]);
    assert_eq!(dims(&graph.input[3]), ["batch"]);
    let outs: Vec<&str> = graph
        .output
        .iter()
        .filter_map(|o| o.name.as_deref())
        .collect();
    assert_eq!(outs, onnx::OUTPUTS);
    let (n, m, c) = (
        cfg.num_lane_queries,
        cfg.num_object_queries,
        cfg.classes.len(),
    );
    let expected: [Vec<String>; 6] = [
        vec![n, 2],
        vec![n, cfg.lane_head.num_control_points, 2],
        vec![n, cfg.lane_head.assoc_dim],
        vec![n, n],
        vec![m, c + 1],
        vec![m, 5],
    ]
    .map(|d| {
        std::iter::once("batch".to_owned())
            .chain(d.iter().map(|v| v.to_string()))
            .collect()
    });
    for (o, e) in graph.output.iter().zip(&expected) {
        assert_eq!(&dims(o), e, "{:?}", o.name);
    }

    // Every node input exists before the node (inputs, initializers, earlier outputs).
    let mut known: HashSet<String> = graph.input.iter().filter_map(|i| i.name.clone()).collect();
    let mut inits = HashSet::new();
    for t in &graph.initializer {
        let name = t.name.clone().expect("named initializer");
        assert!(inits.insert(name.clone()), "initializer {name} twice");
        known.insert(name);
    }
    for node in &graph.node {
        for i in node.input.iter().filter(|i| !i.is_empty()) {
            assert!(
                known.contains(i),
                "{:?} uses {i} before it exists",
                node.name
            );
        }
        for o in &node.output {
            assert!(known.insert(o.clone()), "{o} produced twice");
        }
    }
    for o in &outs {
        assert!(known.contains(*o), "output {o} is never produced");
    }

    // Batch norms are folded: every convolution has a bias, no BatchNormalization remains.
    let ops: HashSet<&str> = graph
        .node
        .iter()
        .filter_map(|n| n.op_type.as_deref())
        .collect();
    assert!(!ops.contains("BatchNormalization"));
    let convs: Vec<_> = graph
        .node
        .iter()
        .filter(|n| n.op_type.as_deref() == Some("Conv"))
        .collect();
    // ... except the ASPP projection's columns of the pooled branch, added to the
    // projection of the spatial branches (which carries the bias).
    let pooled = |c: &onnx::proto::NodeProto| c.input[1].contains("project.conv.weight[pooled]");
    assert_eq!(convs.iter().filter(|c| pooled(c)).count(), 1);
    assert!(
        convs
            .iter()
            .filter(|c| !pooled(c))
            .all(|c| c.input.len() == 3),
        "a convolution without a (folded) bias"
    );
    // tiny: stem + 4 basic blocks (2 convs each, 3 downsamples) + ASPP 5 + the projection
    // in two parts + input_proj.
    assert_eq!(convs.len(), 1 + 4 * 2 + 3 + 5 + 2 + 1);
    assert_eq!(exported.stats.op_counts.get("Conv"), Some(&convs.len()));

    // The config travels with the file.
    let config = model
        .metadata_props
        .iter()
        .find(|p| p.key.as_deref() == Some(onnx::META_CONFIG))
        .and_then(|p| p.value.clone())
        .expect("config metadata");
    let back = StsuConfig::load_binary(config.as_bytes()).expect("a config");
    assert_eq!(
        burn::config::config_to_json(&back),
        burn::config::config_to_json(&cfg)
    );
}

#[test]
fn flops_follow_the_presets() {
    // Random weights are enough to count: the graph's shapes do not depend on them.
    let dev = Device::flex();
    let flops = |cfg: &StsuConfig, size: [usize; 2]| {
        let net = crate::common::locked(|| cfg.init(&dev));
        onnx::export(
            &net,
            cfg,
            &onnx::ExportOptions {
                input_size: Some(size),
                ..Default::default()
            },
        )
        .expect("exports")
        .stats
        .flops
    };
    let tiny = flops(&StsuConfig::tiny(), [64, 112]);
    let tiny_2x = flops(&StsuConfig::tiny(), [128, 224]);
    // Convolutions scale with the pixels, the encoder's attention faster; the decoder and
    // heads stay: between 3x and 16x for 4x the pixels.
    assert!(
        tiny_2x > 3 * tiny && tiny_2x < 16 * tiny,
        "{tiny} -> {tiny_2x}"
    );
    let small = flops(&StsuConfig::small(), [224, 400]);
    let large = flops(&StsuConfig::large(), [224, 400]);
    assert!(large > small, "{small} vs {large}");
}

#[test]
fn unsupported_settings_name_the_module() {
    let dev = Device::flex();
    let cfg = StsuConfig::tiny();
    let mut net = crate::common::locked(|| cfg.init(&dev));
    net.input_proj.padding = PaddingConfig2d::Same;
    let err = onnx::export(&net, &cfg, &onnx::ExportOptions::default()).expect_err("Same padding");
    assert_eq!(
        err.to_string(),
        "cannot export to ONNX: input_proj: `Same` padding (only explicit and valid padding are exported)"
    );

    let mut net = crate::common::locked(|| cfg.init(&dev));
    net.transformer.encoder.layers[0].self_attn.quiet_softmax = true;
    let err = onnx::export(&net, &cfg, &onnx::ExportOptions::default()).expect_err("quiet softmax");
    assert!(
        err.to_string()
            .contains("transformer.encoder.layers.0.self_attn: quiet softmax"),
        "{err}"
    );
}

#[test]
fn written_atomically_and_write_errors_name_the_file() {
    let dev = Device::flex();
    let cfg = StsuConfig::tiny();
    let net = crate::common::locked(|| cfg.init(&dev));
    let exported = onnx::export(&net, &cfg, &onnx::ExportOptions::default()).expect("exports");
    let tmp = tempfile::tempdir().expect("tempdir");
    let path = tmp.path().join("tiny.onnx");
    onnx::write_model(&path, &exported).expect("writes");
    assert_eq!(std::fs::read(&path).expect("reads"), exported.to_bytes());
    let leftovers: Vec<_> = std::fs::read_dir(tmp.path()).expect("lists").collect();
    assert_eq!(
        leftovers.len(),
        1,
        "only the file itself, no temporary file"
    );

    let bad = tmp.path().join("missing-dir").join("x.onnx");
    let err = onnx::write_model(&bad, &exported).expect_err("no such directory");
    assert!(
        err.to_string().starts_with(&bad.display().to_string()),
        "{err}"
    );
}

/// The engine reads the stored config as a checkpoint's is read: a setting it does not know
/// and a size no network has are refused by name, before the runtime is loaded (so this
/// needs no ONNX Runtime).
#[test]
fn the_engine_refuses_stored_configs_it_does_not_know() {
    let dev = Device::flex();
    let cfg = StsuConfig::tiny();
    let net = network(&cfg, &dev, 5);
    let exported = onnx::export(&net, &cfg, &onnx::ExportOptions::default()).expect("exports");
    let with_config = |edit: &dyn Fn(&mut serde_json::Value)| {
        let mut model = exported.model.clone();
        let entry = model
            .metadata_props
            .iter_mut()
            .find(|p| p.key.as_deref() == Some(onnx::META_CONFIG))
            .expect("config metadata");
        let mut json: serde_json::Value =
            serde_json::from_str(entry.value.as_deref().expect("a value")).expect("JSON");
        edit(&mut json);
        entry.value = Some(json.to_string());
        let bytes = model.encode_to_vec();
        match onnx::OrtEngine::from_bytes(&bytes, &onnx::EngineOptions::default()) {
            Ok(_) => panic!("the engine took the edited config"),
            Err(e) => e.to_string(),
        }
    };
    let e = with_config(&|j| j["transformer"]["d_modle"] = 64.into());
    assert!(
        e.contains(
            "\"bevgraph.config\": settings this bevgraph does not know: transformer.d_modle"
        ),
        "{e}"
    );
    let e = with_config(&|j| j["transformer"]["d_model"] = 1_000_000.into());
    assert!(e.contains("transformer.d_model"), "{e}");
}
