//! The exported file in Python's `onnxruntime` gives the burn model's outputs (within
//! 1e-4). Runs when `BEVGRAPH_ORT_PYTHON` names a Python with `onnxruntime` and `numpy`
//! (`.ci/run` makes one in `.cache/venv-ort`); says SKIPPED otherwise, and fails instead
//! when `BEVGRAPH_REQUIRE_ORT_PYTHON=1` (CI).

use std::process::Command;

use crate::common::{host, input, max_abs_diff, network, outputs};
use burn::prelude::*;
use model::StsuConfig;

/// Runs the model given as argv[1] on the raw inputs in argv[2] and writes each output as
/// raw little-endian f32 to argv[2]/<name>.f32; prints the providers.
const SCRIPT: &str = r#"
import sys, json, pathlib
import numpy as np
import onnxruntime as ort
model, d = sys.argv[1], pathlib.Path(sys.argv[2])
shapes = json.loads((d / "shapes.json").read_text())
feeds = {}
for name, (dtype, shape) in shapes.items():
    feeds[name] = np.fromfile(d / f"{name}.raw", dtype=dtype).reshape(shape)
s = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
names = [o.name for o in s.get_outputs()]
for name, value in zip(names, s.run(names, feeds)):
    np.ascontiguousarray(value, dtype="<f4").tofile(d / f"{name}.f32")
print("onnxruntime", ort.__version__, "outputs", names)
"#;

#[test]
fn python_onnxruntime_matches_burn() {
    let Some(python) = testkit::python("python_onnxruntime_matches_burn", testkit::Tool::OrtPython)
    else {
        return;
    };
    let dev = Device::flex();
    let cfg = StsuConfig::tiny();
    let net = network(&cfg, &dev, 71);
    let exported = onnx::export(&net, &cfg, &onnx::ExportOptions::default()).expect("exports");
    let tmp = tempfile::tempdir().expect("tempdir");
    let model_path = tmp.path().join("tiny.onnx");
    onnx::write_model(&model_path, &exported).expect("writes");

    let batch = input(cfg.input_size, &[true, false], &dev, 72);
    let (is, images) = host(batch.images.clone());
    let (ns, intr) = host(batch.intrinsics.clone());
    let (_, heights) = host(batch.camera_height.clone());
    let f32_bytes = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let dir = tmp.path();
    std::fs::write(dir.join("images.raw"), f32_bytes(&images)).expect("write");
    std::fs::write(dir.join("intrinsics.raw"), f32_bytes(&intr)).expect("write");
    std::fs::write(dir.join("camera_height.raw"), f32_bytes(&heights)).expect("write");
    std::fs::write(dir.join("left_hand_traffic.raw"), [1u8, 0]).expect("write");
    let shapes = format!(
        r#"{{"images": ["<f4", {is:?}], "intrinsics": ["<f4", {ns:?}], "camera_height": ["<f4", [2]], "left_hand_traffic": ["bool", [2]]}}"#
    );
    std::fs::write(dir.join("shapes.json"), shapes).expect("write");

    let out = Command::new(&python)
        .arg("-c")
        .arg(SCRIPT)
        .arg(&model_path)
        .arg(dir)
        .output()
        .expect("runs python");
    assert!(
        out.status.success(),
        "python failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{}", String::from_utf8_lossy(&out.stdout).trim());

    let o = net.forward(batch);
    let reference: Vec<Vec<f32>> = outputs(o).into_iter().map(|(_, d)| d).collect();
    for (name, r) in onnx::OUTPUTS.iter().zip(&reference) {
        let bytes = std::fs::read(dir.join(format!("{name}.f32"))).expect("an output file");
        let got: Vec<f32> = bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        let d = max_abs_diff(r, &got);
        println!("{name}: max |python onnxruntime - burn| {d:.2e}");
        assert!(d <= 1e-4, "{name} differs by {d}");
    }
}
