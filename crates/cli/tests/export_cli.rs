//! `bevgraph export` end to end: a tiny checkpoint to an ONNX file that decodes with the
//! named inputs and outputs, the input size option, and errors that name the file. With
//! the `ort` feature and libonnxruntime: `predict --engine ort` gives the burn engine's
//! scenes; without them that test says SKIPPED (and fails when BEVGRAPH_REQUIRE_ORT=1).
//! The `ort` feature is on by default.

use crate::common::{bevgraph, ok, predict_all_args, s};
use std::path::Path;

use burn::prelude::*;
use model::StsuConfig;
use onnx::proto::ModelProto;
use prost::Message;

fn tiny_checkpoint(dir: &Path) {
    let device = Device::flex();
    device.seed(4);
    let cfg = StsuConfig::tiny();
    let net = cfg.init(&device);
    model::checkpoint::save(dir, &net, &cfg).expect("save the checkpoint");
}

fn read_model(path: &Path) -> ModelProto {
    ModelProto::decode(std::fs::read(path).expect("the file").as_slice()).expect("an ONNX model")
}

#[test]
fn checkpoint_to_onnx_file() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (ck, out) = (tmp.path().join("ck"), tmp.path().join("tiny.onnx"));
    tiny_checkpoint(&ck);
    let run = ok(bevgraph(&[
        "export",
        "--checkpoint",
        s(&ck),
        "--format",
        "onnx",
        "--out",
        s(&out),
    ]));
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        stdout.contains("ONNX opset 17, input 64x112, dynamic batch"),
        "{stdout}"
    );
    let model = read_model(&out);
    let graph = model.graph.expect("a graph");
    let inputs: Vec<_> = graph.input.iter().filter_map(|i| i.name.clone()).collect();
    let outputs: Vec<_> = graph.output.iter().filter_map(|o| o.name.clone()).collect();
    assert_eq!(inputs, onnx::INPUTS);
    assert_eq!(outputs, onnx::OUTPUTS);

    // Another input size.
    let other = tmp.path().join("tiny-96.onnx");
    ok(bevgraph(&[
        "export",
        "--checkpoint",
        s(&ck),
        "--out",
        s(&other),
        "--input-size",
        "96x160",
    ]));
    let size = read_model(&other)
        .metadata_props
        .into_iter()
        .find(|p| p.key.as_deref() == Some(onnx::META_INPUT_SIZE))
        .and_then(|p| p.value);
    assert_eq!(size.as_deref(), Some("96x160"));
}

#[test]
fn errors_name_the_problem() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let missing = tmp.path().join("nope");
    let out = tmp.path().join("x.onnx");
    let run = bevgraph(&["export", "--checkpoint", s(&missing), "--out", s(&out)]);
    assert_eq!(run.status.code(), Some(1));
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains(&missing.display().to_string()), "{err}");
    assert!(!out.exists());

    let run = bevgraph(&[
        "export",
        "--checkpoint",
        s(&missing),
        "--out",
        s(&out),
        "--format",
        "tflite",
    ]);
    assert_eq!(
        run.status.code(),
        Some(2),
        "a bad format is a command-line error"
    );

    let ck = tmp.path().join("ck");
    tiny_checkpoint(&ck);
    let bad = tmp.path().join("no-dir").join("x.onnx");
    let run = bevgraph(&["export", "--checkpoint", s(&ck), "--out", s(&bad)]);
    assert_eq!(run.status.code(), Some(1));
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains(&bad.display().to_string()), "{err}");
}

/// A 2-sample synthetic dataset in `dir`.
fn synth(dir: &Path) {
    ok(bevgraph(&[
        "synth",
        "--out",
        s(dir),
        "--samples",
        "2",
        "--size",
        "160x90",
        "--threads",
        "1",
    ]));
}

#[test]
fn predict_with_onnx_runtime_gives_the_burn_scenes() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (ck, ds) = (tmp.path().join("ck"), tmp.path().join("ds"));
    tiny_checkpoint(&ck);
    synth(&ds);
    let predict = |out: &Path, extra: &[&str]| bevgraph(&predict_all_args(&ck, &ds, out, extra));
    let burn_out = tmp.path().join("burn.jsonl");
    ok(predict(&burn_out, &[]));
    let ort_out = tmp.path().join("ort.jsonl");
    let run = predict(&ort_out, &["--engine", "ort", "--ort-threads", "2"]);
    if !cfg!(feature = "ort") {
        assert_eq!(run.status.code(), Some(1));
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(err.contains("built without ONNX Runtime"), "{err}");
        testkit::skip(
            "predict_with_onnx_runtime_gives_the_burn_scenes",
            testkit::Tool::Ort,
            "the `ort` feature is off",
        );
        // Not needless with the `ort` feature: the block below follows.
        #[allow(clippy::needless_return)]
        return;
    }
    #[cfg(feature = "ort")]
    {
        if onnx::default_library_path().is_none() {
            testkit::skip(
                "predict_with_onnx_runtime_gives_the_burn_scenes",
                testkit::Tool::Ort,
                "no libonnxruntime (run scripts/fetch-onnxruntime.sh)",
            );
            return;
        }
        ok(run);
        // The same with the exported file.
        let file = tmp.path().join("tiny.onnx");
        ok(bevgraph(&[
            "export",
            "--checkpoint",
            s(&ck),
            "--out",
            s(&file),
        ]));
        let file_out = tmp.path().join("ort-file.jsonl");
        ok(predict(&file_out, &["--engine", "ort", "--onnx", s(&file)]));

        let classes = scene::ClassList::paper();
        let read = |p: &Path| {
            scene::read_scenes(p, &scene::ReadOptions::prediction(&classes))
                .expect("valid predictions")
                .scenes
        };
        let reference = read(&burn_out);
        for other in [read(&ort_out), read(&file_out)] {
            assert_eq!(reference.len(), other.len());
            for (a, b) in reference.iter().zip(&other) {
                assert_eq!(a.token, b.token);
                assert_eq!(a.lanes.len(), b.lanes.len(), "{}", a.token);
                assert_eq!(a.lanes.edges, b.lanes.edges, "{}", a.token);
                assert_eq!(a.objects.len(), b.objects.len(), "{}", a.token);
                for (x, y) in a.lanes.lanes.iter().zip(&b.lanes.lanes) {
                    let ds = (x.score.unwrap_or(0.0) - y.score.unwrap_or(0.0)).abs();
                    assert!(ds < 1e-4, "{}: lane score {ds}", a.token);
                }
            }
        }
    }
}
