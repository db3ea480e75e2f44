//! `bevgraph import stsu`: the importer's mapping against the committed manifest of the
//! reference state dict, bad checkpoints, and (ignored; run by
//! scripts/stsu_reference_parity.sh) the parity with the reference code's own outputs.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::prelude::*;
use model::import::{Transform, parameter_shapes, plan, target_shape};
use model::{SampleCamera, StsuConfig, StsuInput};
use serde_json::Value;
use testkit::Tool;

use crate::common::{bevgraph, ok, s};

/// The committed manifest: every key, dtype and shape of the reference network's state
/// dict, written by scripts/stsu_reference_parity.sh from the reference code itself.
fn manifest() -> Vec<(String, String, Vec<usize>)> {
    let path = testkit::testdata("stsu-reference/state_dict.json");
    let text = std::fs::read_to_string(&path).expect("manifest");
    let v: Vec<Value> = serde_json::from_str(&text).expect("manifest JSON");
    v.iter()
        .map(|e| {
            (
                e["key"].as_str().expect("key").to_owned(),
                e["dtype"].as_str().expect("dtype").to_owned(),
                e["shape"]
                    .as_array()
                    .expect("shape")
                    .iter()
                    .map(|d| d.as_u64().expect("dim") as usize)
                    .collect(),
            )
        })
        .collect()
}

#[test]
fn manifest_maps_onto_every_parameter_once() {
    let entries = manifest();
    assert_eq!(
        entries.len(),
        1900,
        "the reference state dict has 1900 keys"
    );
    let keys: Vec<&str> = entries.iter().map(|e| e.0.as_str()).collect();
    let shapes: BTreeMap<&str, &Vec<usize>> =
        entries.iter().map(|e| (e.0.as_str(), &e.2)).collect();
    let p = plan(&keys);
    assert!(p.unused.is_empty(), "keys no rule maps: {:?}", p.unused);
    let twins = p
        .skipped
        .iter()
        .filter(|(k, why)| {
            k.starts_with("backbone.backbone_net.") && why.starts_with("second copy")
        })
        .count();
    let counters = p
        .skipped
        .iter()
        .filter(|(k, _)| k.ends_with("num_batches_tracked"))
        .count();
    assert_eq!(twins + counters, p.skipped.len());
    assert_eq!(counters, 282, "int64 batch counters");
    // Every parameter of the preset and of its refinement decoder gets exactly one tensor,
    // of its shape.
    let dev = Device::flex();
    let config = StsuConfig::stsu_reference();
    let net = config.init(&dev);
    let refiner = model::refine::RefineConfig::stsu_reference(&config).init(&dev);
    let refine_shapes = parameter_shapes(&refiner);
    assert_eq!(p.refine.len(), 32, "the refinement decoder's tensors");
    assert!(
        p.refine
            .iter()
            .all(|t| t.source.starts_with("coord_refiner."))
    );
    let mut refine_seen = BTreeMap::new();
    for t in &p.refine {
        assert_eq!(
            refine_shapes.get(&t.path),
            Some(shapes[t.source.as_str()]),
            "{} -> {}",
            t.source,
            t.path
        );
        assert!(
            refine_seen.insert(t.path.clone(), ()).is_none(),
            "{} set twice",
            t.path
        );
    }
    assert_eq!(
        refine_seen.len(),
        refine_shapes.len(),
        "every refinement parameter set"
    );
    let expected = parameter_shapes(&net);
    let mut seen = BTreeMap::new();
    for t in &p.targets {
        let shape = target_shape(t.transform, shapes[t.source.as_str()]).expect("transform");
        assert_eq!(
            expected.get(&t.path),
            Some(&shape),
            "{} -> {} ({:?})",
            t.source,
            t.path,
            t.transform
        );
        assert!(
            seen.insert(t.path.clone(), &t.source).is_none(),
            "{} set twice",
            t.path
        );
        let dtype = &entries.iter().find(|e| e.0 == t.source).expect("entry").1;
        assert_eq!(dtype, "float32", "{}", t.source);
    }
    let missing: Vec<&String> = expected.keys().filter(|k| !seen.contains_key(*k)).collect();
    assert!(missing.is_empty(), "parameters no key sets: {missing:?}");
    // The packed attention projections are cut into three.
    let in_proj = p
        .targets
        .iter()
        .filter(|t| matches!(t.transform, Transform::InProjWeight(_)))
        .count();
    assert_eq!(
        in_proj,
        3 * (4 + 2 * 4),
        "q, k, v of 4 encoder and 8 decoder attentions"
    );
    // 56,322,005 parameters in the reference (docs/model.md §4): the network's and its
    // refinement decoder's.
    assert_eq!(
        model::num_trainable_params(&net) + model::num_trainable_params(&refiner),
        56_322_005
    );
}

/// A reference-format checkpoint written by PyTorch from `code` (Python that defines `sd`,
/// the object saved, and may use `torch`); `None` (a skip) without torch.
fn torch_file(test: &str, dir: &Path, name: &str, code: &str) -> Option<PathBuf> {
    let python = testkit::python(test, Tool::Torch)?;
    let path = dir.join(name);
    let script = format!(
        "import torch\n{code}\ntorch.save(sd, {:?})\n",
        path.to_str().expect("utf-8 path")
    );
    let out = std::process::Command::new(python)
        .args(["-c", &script])
        .output()
        .expect("python");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(path)
}

fn import_err(file: &Path, out: &Path) -> String {
    let o = bevgraph(&["import", "stsu", s(file), "--out", s(out)]);
    assert!(
        !o.status.success(),
        "the import of {} must fail",
        file.display()
    );
    assert!(!out.exists(), "a failed import writes nothing");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn bad_checkpoints_are_refused_naming_the_file_and_key() {
    let tmp = tempfile::tempdir().expect("tmp");
    let out = tmp.path().join("out");
    let t = "stsu_reference::bad_checkpoints_are_refused_naming_the_file_and_key";
    // Another architecture (a ResNet-like state dict): every parameter is missing.
    let Some(other) = torch_file(
        t,
        tmp.path(),
        "other.pth",
        "sd = {'model': {'conv1.weight': torch.zeros(64, 3, 7, 7), 'fc.weight': torch.zeros(10, 512)}}",
    ) else {
        return;
    };
    let e = import_err(&other, &out);
    assert!(
        e.contains("other.pth") && e.contains("not a complete STSU reference checkpoint"),
        "{e}"
    );
    assert!(
        e.contains("conv1.weight") && e.contains("--allow-partial"),
        "{e}"
    );
    // A tensor of the wrong shape: named.
    let wrong = torch_file(
        t,
        tmp.path(),
        "wrong.pth",
        "sd = {'model': {'input_proj.weight': torch.zeros(256, 128, 1, 1)}}",
    )
    .expect("torch");
    let e = import_err(&wrong, &out);
    assert!(
        e.contains("wrong.pth") && e.contains("input_proj.weight"),
        "{e}"
    );
    assert!(
        e.contains("[256, 128, 1, 1]") && e.contains("[256, 256, 1, 1]"),
        "{e}"
    );
    // A refinement-decoder tensor of the wrong shape: named, with both shapes.
    let refiner = torch_file(
        t,
        tmp.path(),
        "refiner.pth",
        "sd = {'model': {'coord_refiner.convFM.weight': torch.zeros(256, 100, 3, 3)}}",
    )
    .expect("torch");
    let e = import_err(&refiner, &out);
    assert!(
        e.contains("refiner.pth")
            && e.contains("coord_refiner.convFM.weight")
            && e.contains("[256, 100, 3, 3]")
            && e.contains("[256, 267, 3, 3]"),
        "{e}"
    );
    // The legacy format (PyTorch < 1.6) is read as well: the same error.
    let legacy = torch_file(
        t,
        tmp.path(),
        "legacy.pth",
        "sd = {'model': {'input_proj.weight': torch.zeros(256, 128, 1, 1)}}\n_save = torch.save\ntorch.save = lambda o, p: _save(o, p, _use_new_zipfile_serialization=False)",
    )
    .expect("torch");
    let bytes = std::fs::read(&legacy).expect("read");
    assert!(!bytes.starts_with(b"PK"), "not a zip file");
    let e = import_err(&legacy, &out);
    assert!(
        e.contains("legacy.pth")
            && e.contains("input_proj.weight")
            && e.contains("[256, 128, 1, 1]"),
        "{e}"
    );
    // Storages tagged `cuda:0` (a checkpoint saved on a GPU; CPU torch cannot write one, so
    // the tag is put into the pickle of a CPU file): read all the same.
    let gpu = torch_file(
        t,
        tmp.path(),
        "gpu.pth",
        r#"
import io, zipfile
sd = {'model': {'input_proj.weight': torch.zeros(256, 128, 1, 1)}}
_save = torch.save
def save(o, p):
    b = io.BytesIO()
    _save(o, b)
    z = zipfile.ZipFile(io.BytesIO(b.getvalue()))
    with zipfile.ZipFile(p, 'w', zipfile.ZIP_STORED) as out:
        for i in z.infolist():
            d = z.read(i.filename)
            if i.filename.endswith('data.pkl'):
                assert b'X\x03\x00\x00\x00cpu' in d
                d = d.replace(b'X\x03\x00\x00\x00cpu', b'X\x06\x00\x00\x00cuda:0')
            out.writestr(i.filename, d)
torch.save = save
"#,
    )
    .expect("torch");
    let e = import_err(&gpu, &out);
    assert!(
        e.contains("gpu.pth") && e.contains("input_proj.weight") && e.contains("[256, 128, 1, 1]"),
        "{e}"
    );
    // A pickle that is not a state dict.
    let list = torch_file(t, tmp.path(), "list.pth", "sd = [1, 2, 'three']").expect("torch");
    let e = import_err(&list, &out);
    assert!(e.contains("list.pth"), "{e}");
    // A truncated file.
    let bytes = std::fs::read(&wrong).expect("read");
    let cut = tmp.path().join("cut.pth");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
    let e = import_err(&cut, &out);
    assert!(e.contains("cut.pth"), "{e}");
    // Pickled code is never run: a checkpoint whose unpickling would call os.system.
    let marker = tmp.path().join("ran");
    let evil = torch_file(
        t,
        tmp.path(),
        "evil.pth",
        &format!(
            "import os\nclass E:\n    def __reduce__(self):\n        return (os.system, ('touch {}',))\nsd = {{'model': {{'input_proj.bias': torch.zeros(256)}}, 'optimizer': E()}}",
            marker.display()
        ),
    )
    .expect("torch");
    let e = import_err(&evil, &out);
    assert!(!marker.exists(), "the pickle's code ran");
    assert!(
        e.contains("evil.pth") && e.contains("not a complete"),
        "{e}"
    );
    // A missing file.
    let e = import_err(&tmp.path().join("absent.pth"), &out);
    assert!(
        e.contains("absent.pth") && e.contains("no such file"),
        "{e}"
    );
}

/// Max |a - b| and max |a - b| / max(1, |b|) over two equally long slices.
fn diff(a: &[f32], b: &[f32]) -> (f64, f64) {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .fold((0.0f64, 0.0f64), |(abs, rel), (&x, &y)| {
            let d = f64::from((x - y).abs());
            (abs.max(d), rel.max(d / f64::from(y.abs()).max(1.0)))
        })
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32")
}

/// The first scene of a predictions file.
fn first_scene(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).expect("predictions");
    serde_json::from_str(text.lines().next().expect("a scene")).expect("scene JSON")
}

/// The parity with the reference code (scripts/stsu_reference_parity.sh runs it with
/// BEVGRAPH_STSU_PARITY_DIR): every output tensor of the imported network within 1e-4 of
/// the reference network run in float64, or within 3 times the reference's own float32
/// error where that is larger, and `bevgraph predict` keeping the lanes and objects the
/// reference keeps, control points within 1e-4 of its.
#[test]
#[ignore = "needs the reference's outputs: scripts/stsu_reference_parity.sh --stsu-repo DIR"]
fn parity() {
    let dir =
        PathBuf::from(std::env::var("BEVGRAPH_STSU_PARITY_DIR").expect("BEVGRAPH_STSU_PARITY_DIR"));
    let reference: Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("reference/reference.json")).expect("reference.json"),
    )
    .expect("JSON");
    let inputs = std::fs::read_to_string(dir.join("reference/inputs.txt")).expect("inputs.txt");
    let dev = Device::flex();
    let (net, cfg) = model::checkpoint::load(&dir.join("imported"), &dev).expect("checkpoint");
    let (refiner, refine_cfg) =
        model::refine::load(&dir.join("imported"), &dev).expect("the imported refinement decoder");
    let [h, w] = cfg.input_size;
    let mut report = serde_json::Map::new();
    let mut worst = 0.0f64;
    for line in inputs.lines().filter(|l| !l.is_empty()) {
        let (name, rest) = line.split_once('=').expect("NAME=...");
        let f: Vec<&str> = rest.split(',').collect();
        let (png, k, left) = (f[0], &f[1..5], f[5] == "1");
        let k: Vec<f64> = k.iter().map(|v| v.parse().expect("number")).collect();
        let img = dataset::read_image(Path::new(png)).expect("image");
        let camera = geom::Pinhole {
            fx: k[0],
            fy: k[1],
            cx: k[2],
            cy: k[3],
            width: img.width(),
            height: img.height(),
        };
        let pixels = dataset::opencv_bilinear_chw(&img, w as u32, h as u32);
        let read = |file: String| -> Vec<u8> { std::fs::read(dir.join(file)).expect("tensors") };
        let (b32, b64) = (
            read(format!("reference/{name}.safetensors")),
            read(format!("reference/{name}.f64.safetensors")),
        );
        let st32 = safetensors::SafeTensors::deserialize(&b32).expect("safetensors");
        let st64 = safetensors::SafeTensors::deserialize(&b64).expect("safetensors");
        let get = |st: &safetensors::SafeTensors, n: &str| -> Option<Vec<f32>> {
            let v = st.tensor(n).ok()?;
            Some(
                v.data()
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
            )
        };
        let mut entry = serde_json::Map::new();
        // Ours and the reference's float32 outputs, each against the same network run in
        // float64 by the reference code: ours must be within 1e-4 of it, or within 3 times
        // the reference's own float32 error where that is larger (a deep random network
        // with sharpened attention amplifies rounding; two float32 implementations then
        // differ by about the sum of their errors).
        let mut check = |what: &str, ours: &[f32]| {
            let theirs = get(&st32, what).expect(what);
            let (abs, _) = diff(ours, &theirs);
            let (floor, ours64) = match get(&st64, what) {
                Some(exact) => (diff(&theirs, &exact).0, diff(ours, &exact).0),
                None => (0.0, f64::NAN),
            };
            let bound = (3.0 * floor).max(1e-4);
            let measured = if ours64.is_nan() { abs } else { ours64 };
            entry.insert(
                what.to_owned(),
                serde_json::json!({
                    "max_abs_vs_reference": abs,
                    "max_abs_vs_float64": ours64,
                    "reference_float32_error": floor,
                    "bound": bound,
                }),
            );
            worst = worst.max(measured / bound);
            eprintln!(
                "{name} {what}: max |ours - reference| {abs:.3e}; against float64: ours {ours64:.3e}, the reference's own {floor:.3e}"
            );
        };
        // The input: x / 255 * 2 - 1 of the same resize.
        let normalised: Vec<f32> = pixels.iter().map(|p| p * 2.0 - 1.0).collect();
        check("images", &normalised);
        let images = Tensor::<4>::from_data(TensorData::new(pixels, [1, 3, h, w]), &dev);
        let input = StsuInput::new(
            images,
            &[SampleCamera {
                camera,
                height: 1.51,
                left_hand_traffic: left,
            }],
        );
        let (out, maps) = net.forward_with_features(input.clone());
        check("lane_logits", &host(out.lanes.logits.clone()));
        check("lane_control", &host(out.lanes.control.clone()));
        let endpoints = out.lanes.endpoints.clone().expect("the endpoint head");
        check("lane_endpoints", &host(endpoints));
        check("assoc_features", &host(out.lanes.assoc_features.clone()));
        check(
            "assoc_all",
            &host(burn::tensor::activation::sigmoid(
                out.lanes.assoc_logits.clone(),
            )),
        );
        check("object_logits", &host(out.objects.logits.clone()));
        check("object_boxes", &host(out.objects.boxes.clone()));
        // The refinement decoder as the reference's validator runs it: on the kept objects
        // rendered at 49 x 50, only when one is kept.
        let refine_in = model::refine::RefineInput::new(&refine_cfg, &out.objects, &maps, &input);
        let boxes = host(refine_in.boxes.clone());
        let probs = host(refiner.probabilities(refine_in));
        // What the comparison would see with the camera's own height (1.51 m) instead of
        // the reference's fixed 1.7 m: it must be far outside the bound.
        let own_height = model::refine::RefineInput::new(
            &refine_cfg.clone().with_fixed_camera_height(None),
            &out.objects,
            &maps,
            &input,
        );
        let own_height = host(refiner.probabilities(own_height));
        let reference_boxes = get(&st32, "refine_boxes");
        let mut sensitivity = None;
        // The box map: the same cells covered, each with the box's probabilities (which
        // carry the object logits' float32 differences, up to a few 1e-3).
        let (cells_differing, box_values) = match &reference_boxes {
            Some(theirs) => {
                check("refine_probs", &probs);
                let cells = boxes
                    .iter()
                    .zip(theirs)
                    .filter(|(a, b)| (**a > 0.0) != (**b > 0.0))
                    .count();
                let theirs_probs = get(&st32, "refine_probs").expect("refine_probs");
                let wrong = diff(&own_height, &theirs_probs).0;
                sensitivity = Some(wrong);
                assert!(
                    wrong > 1e-3,
                    "{name}: the refinement's comparison cannot tell the camera height ({wrong})"
                );
                (cells, diff(&boxes, theirs).0)
            }
            None => (boxes.iter().filter(|&&v| v != 0.0).count(), 0.0),
        };
        entry.insert("refined".into(), reference_boxes.is_some().into());
        entry.insert("refine_box_cells_differing".into(), cells_differing.into());
        entry.insert("refine_box_values_max_abs".into(), box_values.into());
        if let Some(wrong) = sensitivity {
            entry.insert("refine_probs_with_the_cameras_height".into(), wrong.into());
        }
        assert_eq!(
            cells_differing, 0,
            "{name}: the rendered boxes cover other cells than the reference's in {cells_differing} places"
        );
        assert!(
            box_values < 2e-3,
            "{name}: rendered box values differ by {box_values}"
        );
        if reference_boxes.is_none() {
            // Nothing kept: the reference does not refine, our map is the background.
            let c1 = refine_cfg.num_classes + 1;
            let plane = probs.len() / c1;
            assert!(probs[..(c1 - 1) * plane].iter().all(|&p| p == 0.0));
            assert!(probs[(c1 - 1) * plane..].iter().all(|&p| p == 1.0));
        }
        eprintln!(
            "{name}: refinement {}",
            if reference_boxes.is_some() {
                format!("run, the boxes on the reference's cells (values within {box_values:.1e})")
            } else {
                "not run (no object kept), as the reference".to_owned()
            }
        );

        // `bevgraph predict`: the same lanes and objects kept.
        let pred = dir.join(format!("{name}.jsonl"));
        let checkpoint = dir.join("imported");
        let cam = format!("{},{},{},{}", k[0], k[1], k[2], k[3]);
        let mut args = vec![
            "predict",
            "--checkpoint",
            s(&checkpoint),
            "--images",
            png,
            "--camera",
            &cam,
            "--out",
            s(&pred),
        ];
        if left {
            args.push("--left-hand-traffic");
        }
        ok(bevgraph(&args));
        let scene = first_scene(&pred);
        let r = &reference[name];
        let lanes = scene["lanes"].as_array().expect("lanes");
        let ref_lanes = r["lanes"]["control_points"]
            .as_array()
            .expect("control points");
        assert_eq!(lanes.len(), ref_lanes.len(), "{name}: lanes kept");
        let roi = cfg.postprocess.roi();
        let mut control = 0.0f64;
        for (l, rl) in lanes.iter().zip(ref_lanes) {
            for (p, rp) in l["points"]
                .as_array()
                .expect("points")
                .iter()
                .zip(rl.as_array().expect("points"))
            {
                let uv = roi.to_normalised([p[0].as_f64().expect("x"), p[1].as_f64().expect("z")]);
                for (a, b) in uv.iter().zip(rp.as_array().expect("uv")) {
                    control = control.max((a - b.as_f64().expect("number")).abs());
                }
            }
        }
        let objects = scene["objects"].as_array().map_or(0, Vec::len);
        let ref_objects = r["objects"]["queries"].as_array().expect("objects").len();
        assert_eq!(objects, ref_objects, "{name}: objects kept");
        let names = model::StsuConfig::stsu_reference().classes;
        for (o, c) in scene["objects"]
            .as_array()
            .into_iter()
            .flatten()
            .zip(r["objects"]["classes"].as_array().expect("classes"))
        {
            assert_eq!(
                o["class"].as_str(),
                Some(names[c.as_u64().expect("class") as usize].as_str())
            );
        }
        eprintln!(
            "{name}: predict kept {} lanes and {objects} objects as the reference; control points within {control:.3e}",
            lanes.len()
        );
        entry.insert("lanes_kept".into(), lanes.len().into());
        entry.insert("objects_kept".into(), objects.into());
        entry.insert("control_points_max_abs".into(), control.into());
        assert!(
            control <= 1e-4,
            "{name}: control points differ by {control}"
        );
        report.insert(name.to_owned(), entry.into());
    }
    // ONNX: the imported network exported, run by ONNX Runtime on the first input,
    // against the burn engine's scenes.
    let first = inputs.lines().next().expect("an input");
    let (name, rest) = first.split_once('=').expect("NAME=...");
    let f: Vec<&str> = rest.split(',').collect();
    let onnx_file = dir.join("stsu.onnx");
    let checkpoint = dir.join("imported");
    ok(bevgraph(&[
        "export",
        "--checkpoint",
        s(&checkpoint),
        "--format",
        "onnx",
        "--out",
        s(&onnx_file),
    ]));
    let ort_pred = dir.join(format!("{name}.ort.jsonl"));
    let cam = f[1..5].join(",");
    let mut args = vec![
        "predict",
        "--engine",
        "ort",
        "--onnx",
        s(&onnx_file),
        "--checkpoint",
        s(&checkpoint),
        "--images",
        f[0],
        "--camera",
        &cam,
        "--out",
        s(&ort_pred),
    ];
    if f[5] == "1" {
        args.push("--left-hand-traffic");
    }
    ok(bevgraph(&args));
    let (burn_scene, ort_scene) = (
        first_scene(&dir.join(format!("{name}.jsonl"))),
        first_scene(&ort_pred),
    );
    let points = |v: &Value| -> Vec<f64> {
        v["lanes"]
            .as_array()
            .expect("lanes")
            .iter()
            .flat_map(|l| l["points"].as_array().expect("points").iter())
            .flat_map(|p| {
                p.as_array()
                    .expect("point")
                    .iter()
                    .map(|x| x.as_f64().expect("number"))
            })
            .collect()
    };
    let (pb, po) = (points(&burn_scene), points(&ort_scene));
    assert_eq!(
        pb.len(),
        po.len(),
        "ONNX Runtime keeps the lanes burn keeps"
    );
    assert_eq!(
        burn_scene["objects"].as_array().map_or(0, Vec::len),
        ort_scene["objects"].as_array().map_or(0, Vec::len),
        "ONNX Runtime keeps the objects burn keeps"
    );
    let ort_metres = pb
        .iter()
        .zip(&po)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    eprintln!("{name}: ONNX Runtime's control points within {ort_metres:.3e} m of burn's");
    assert!(
        ort_metres < 5e-3,
        "ONNX Runtime's control points differ by {ort_metres} m"
    );
    report.insert(
        "onnx_runtime_control_points_max_abs_m".into(),
        ort_metres.into(),
    );
    report.insert("worst_fraction_of_bound".into(), worst.into());
    // Per output, the largest of each figure over the inputs.
    let mut summary = serde_json::Map::new();
    for what in [
        "lane_logits",
        "lane_control",
        "lane_endpoints",
        "assoc_features",
        "assoc_all",
        "object_logits",
        "object_boxes",
        "refine_probs",
    ] {
        let mut m = serde_json::Map::new();
        for figure in [
            "max_abs_vs_reference",
            "max_abs_vs_float64",
            "reference_float32_error",
        ] {
            let v = report
                .values()
                .filter_map(|e| e.get(what)?.get(figure)?.as_f64())
                .fold(0.0, f64::max);
            m.insert(figure.into(), v.into());
        }
        summary.insert(what.into(), m.into());
    }
    let largest = |figure: &str| {
        report
            .values()
            .filter_map(|e| e.get(figure)?.as_f64())
            .fold(0.0, f64::max)
    };
    for figure in ["control_points_max_abs", "refine_box_values_max_abs"] {
        summary.insert(figure.into(), largest(figure).into());
    }
    let smallest_sensitivity = report
        .values()
        .filter_map(|e| e.get("refine_probs_with_the_cameras_height")?.as_f64())
        .fold(f64::INFINITY, f64::min);
    summary.insert(
        "refine_probs_with_the_cameras_height_min".into(),
        smallest_sensitivity.into(),
    );
    summary.insert(
        "refined_inputs".into(),
        report
            .values()
            .filter(|e| e.get("refined").and_then(Value::as_bool) == Some(true))
            .count()
            .into(),
    );
    summary.insert(
        "inputs".into(),
        inputs.lines().filter(|l| !l.is_empty()).count().into(),
    );
    report.insert("summary".into(), summary.into());
    std::fs::write(
        dir.join("parity.json"),
        serde_json::to_string_pretty(&Value::Object(report)).expect("json"),
    )
    .expect("parity.json");
    assert!(worst <= 1.0, "an output differs by {worst} times its bound");
}

/// The reference's BEV positional encoding (its `PositionEmbeddingSine` with `bev=True`,
/// `abs_bev=True` on the 28 x 50 map of an 800 x 448 input) and its post-processed boxes,
/// from the committed fixture the parity script writes with the reference code.
#[test]
fn reference_bev_encoding_and_boxes_match_the_fixture() {
    let path = testkit::testdata("stsu-reference/fixture.json");
    let fx: Value = serde_json::from_str(&std::fs::read_to_string(&path).expect("fixture"))
        .expect("fixture JSON");
    let channels: Vec<usize> = fx["channels"]
        .as_array()
        .expect("channels")
        .iter()
        .map(|c| c.as_u64().expect("channel") as usize)
        .collect();
    let cfg = StsuConfig::stsu_reference();
    let pe = cfg.position.init(cfg.transformer.d_model);
    let dev = Device::flex();
    let floats = |v: &Value| -> Vec<f32> {
        v.as_array()
            .expect("numbers")
            .iter()
            .map(|x| x.as_f64().expect("number") as f32)
            .collect()
    };
    let bev = fx["bev"].as_array().expect("bev");
    assert!(bev.len() >= 2, "encodings of at least two cameras");
    for entry in bev {
        let k = floats(&entry["intrinsics_800x448"]);
        let intrinsics = Tensor::<2>::from_data(TensorData::new(k.clone(), [1, 4]), &dev);
        // The camera height given is not 1.7 m: the preset must use 1.7 m whatever it says.
        let height = Tensor::<1>::from_floats([1.51], &dev);
        let pos = host(pe.forward([28, 50], [448, 800], intrinsics, height));
        let plane = 28 * 50;
        for (half, name) in [(128, "depth"), (192, "lateral")] {
            let theirs = floats(&entry[name]);
            let ours: Vec<f32> = channels
                .iter()
                .flat_map(|&c| pos[(half + c) * plane..(half + c + 1) * plane].to_vec())
                .collect();
            let (abs, _) = diff(&ours, &theirs);
            assert!(abs < 1e-4, "{} {name}: {abs}", entry["input"]);
        }
    }
    // Boxes: the scene's box has the centre, the side lengths and the heading of the
    // reference's corners (a parallelogram in metres; see model::reference_box).
    let roi = cfg.postprocess.roi();
    let boxes = fx["boxes"].as_array().expect("boxes");
    assert!(!boxes.is_empty());
    for b in boxes {
        let raw = floats(&b["raw"]);
        let raw: [f64; 5] = std::array::from_fn(|i| f64::from(raw[i]));
        let ours = model::reference_box(raw, &roi);
        let corners: Vec<[f64; 2]> = b["corners"]
            .as_array()
            .expect("corners")
            .iter()
            .map(|c| {
                let c = floats(c);
                roi.to_metres([f64::from(c[0]), f64::from(c[1])])
            })
            .collect();
        let centre = [0, 1].map(|i| corners.iter().map(|c| c[i]).sum::<f64>() / 4.0);
        let side = |a: usize, b: usize| {
            (corners[a][0] - corners[b][0]).hypot(corners[a][1] - corners[b][1])
        };
        let (long, short) = (side(0, 3), side(0, 1));
        let mut want = [long, short];
        want.sort_by(f64::total_cmp);
        let mut got = [ours.length, ours.width];
        got.sort_by(f64::total_cmp);
        for i in 0..2 {
            assert!(
                (ours.center[i] - centre[i]).abs() < 1e-3,
                "{b}: centre {:?} vs {centre:?}",
                ours.center
            );
            assert!(
                (got[i] - want[i]).abs() < 1e-3 * want[i].max(1.0),
                "{b}: sides {got:?} vs {want:?}"
            );
        }
    }
}

/// The reference's `deeplab.pth` layout (the bare state dict of its `SPPNet`: `encoder.*`,
/// `spp.*`, and a segmentation decoder and classifier STSU does not use) loads into an
/// Xception-65 backbone and the separable ASPP; shapes here are those of the narrowed test
/// layout, keys those of the manifest.
#[test]
fn deeplab_checkpoint_initialises_the_backbone() {
    let t = "stsu_reference::deeplab_checkpoint_initialises_the_backbone";
    let dev = Device::flex();
    let mut net = StsuConfig::tiny_reference().init(&dev);
    let expected = parameter_shapes(&net);
    let keys: Vec<String> = manifest().into_iter().map(|e| e.0).collect();
    let mut file_keys = serde_json::Map::new();
    for target in plan(&keys).targets {
        let Some(key) = target.source.strip_prefix("backbone.0.") else {
            continue;
        };
        assert_eq!(target.transform, Transform::Copy, "{key}");
        let shape = &expected[&target.path];
        file_keys.insert(key.to_owned(), serde_json::json!(shape));
    }
    let n = file_keys.len();
    file_keys.insert(
        "decoder.conv.weight".into(),
        serde_json::json!([48, 256, 1, 1]),
    );
    file_keys.insert("logits.bias".into(), serde_json::json!([19]));
    let tmp = tempfile::tempdir().expect("tmp");
    let shapes = tmp.path().join("shapes.json");
    std::fs::write(&shapes, Value::Object(file_keys).to_string()).expect("write");
    let Some(file) = torch_file(
        t,
        tmp.path(),
        "deeplab.pth",
        &format!(
            "import json\ntorch.manual_seed(0)\nsd = {{k: torch.randn(s) for k, s in json.load(open({:?})).items()}}",
            s(&shapes)
        ),
    ) else {
        return;
    };
    let report = model::pretrained::load_backbone(&mut net, &file).expect("loads");
    assert_eq!(report.applied, n, "every backbone and ASPP parameter");
    assert!(
        report.skipped.iter().any(|k| k == "logits.bias"),
        "{:?}",
        report.skipped
    );
    // Another backbone refuses it, naming the file.
    let mut other = StsuConfig::tiny().init(&dev);
    let e = model::pretrained::load_backbone(&mut other, &file).expect_err("a ResNet");
    assert!(e.to_string().contains("deeplab.pth"), "{e}");
}
