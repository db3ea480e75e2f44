//! The malformed-input corpus (`tests/malformed/`, issue 10): every case of
//! `tests/malformed/manifest.json` is run with the built `bevgraph`, from inside
//! `tests/malformed/` (so messages name the files as the manifest does); the exit code must
//! be the manifest's, stderr must hold the manifest's `expect` text (the file, the line or
//! record, the field and what was expected) and equal its snapshot
//! (`snapshots/malformed__<name>.snap`). A panic (exit code 101) fails every case.
//!
//! A case may first prepare files in a scratch directory, named `{tmp}` in the manifest
//! (and `[TMP]` in the snapshots): a tiny checkpoint, the config of another preset, a
//! `bevgraph` run (e.g. `export-nuscenes`), a copy of the Argoverse 2 test log with a camera
//! image (`av2-log`), a copy, an edit (`replace`), a cut (`truncate`), a removal. Big
//! inputs are made this way instead of being committed.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

const CORPUS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/malformed");

/// One case of the manifest.
struct Case {
    name: String,
    setup: Vec<Value>,
    args: Vec<String>,
    exit: i32,
    expect: Vec<String>,
}

fn text(v: &Value, key: &str, case: &str) -> String {
    v[key]
        .as_str()
        .unwrap_or_else(|| panic!("manifest: case {case:?}: `{key}` must be a string"))
        .to_owned()
}

fn strings(v: &Value, key: &str, case: &str) -> Vec<String> {
    match &v[key] {
        Value::Null => Vec::new(),
        Value::String(s) => vec![s.clone()],
        Value::Array(a) => a
            .iter()
            .map(|x| {
                x.as_str()
                    .unwrap_or_else(|| panic!("manifest: case {case:?}: `{key}` holds strings"))
                    .to_owned()
            })
            .collect(),
        _ => panic!("manifest: case {case:?}: `{key}` must be a string or a list of strings"),
    }
}

fn manifest() -> Vec<Case> {
    let path = Path::new(CORPUS).join("manifest.json");
    let raw = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    let doc: Value =
        serde_json::from_str(&raw).unwrap_or_else(|e| panic!("{}: not JSON: {e}", path.display()));
    let cases = doc["cases"]
        .as_array()
        .unwrap_or_else(|| panic!("{}: expected {{\"cases\": [...]}}", path.display()));
    cases
        .iter()
        .map(|c| {
            let name = text(c, "name", "?");
            let exit = c["exit"]
                .as_i64()
                .and_then(|e| i32::try_from(e).ok())
                .unwrap_or_else(|| panic!("manifest: case {name:?}: `exit` must be an integer"));
            Case {
                setup: c["setup"].as_array().cloned().unwrap_or_default(),
                args: strings(c, "args", &name),
                expect: strings(c, "expect", &name),
                exit,
                name,
            }
        })
        .collect()
}

/// `{tmp}` replaced by the scratch directory.
fn at(s: &str, tmp: &Path) -> String {
    s.replace("{tmp}", tmp.to_str().expect("utf-8 temp path"))
}

fn arg<'a>(step: &'a Value, key: &str, case: &str) -> &'a str {
    step[key]
        .as_str()
        .unwrap_or_else(|| panic!("case {case:?}: setup step {step}: `{key}` must be a string"))
}

/// Runs one setup step (paths relative to the corpus or under `{tmp}`).
fn setup(step: &Value, case: &str, tmp: &Path) {
    let corpus = Path::new(CORPUS);
    let path = |key: &str| corpus.join(at(arg(step, key, case), tmp));
    let kind = arg(step, "do", case);
    match kind {
        "checkpoint" => {
            let dir = path("dir");
            if arg(step, "preset", case) != "tiny" {
                panic!("case {case:?}: only tiny checkpoints are made (others are slow)");
            }
            crate::common::tiny_checkpoint(&dir);
        }
        "config" => {
            let cfg = model::StsuConfig::preset(arg(step, "preset", case))
                .unwrap_or_else(|e| panic!("case {case:?}: {e}"));
            let json = burn::config::config_to_json(&cfg);
            std::fs::write(path("file"), json).expect("write the config");
        }
        "bevgraph" => {
            let args: Vec<String> = strings(step, "args", case)
                .iter()
                .map(|a| at(a, tmp))
                .collect();
            let out = Command::new(env!("CARGO_BIN_EXE_bevgraph"))
                .args(&args)
                .current_dir(corpus)
                .env_remove("RUST_LOG")
                .output()
                .expect("run bevgraph");
            assert!(
                out.status.success(),
                "case {case:?}: setup `bevgraph {}` failed:\n{}",
                args.join(" "),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        "copy" => {
            let (from, to) = (path("from"), path("to"));
            if let Some(parent) = to.parent() {
                std::fs::create_dir_all(parent).expect("create the copy's folder");
            }
            std::fs::copy(&from, &to)
                .unwrap_or_else(|e| panic!("case {case:?}: copy {}: {e}", from.display()));
        }
        "replace" => {
            let file = path("file");
            let (from, to) = (arg(step, "from", case), arg(step, "to", case));
            let body = std::fs::read_to_string(&file)
                .unwrap_or_else(|e| panic!("case {case:?}: read {}: {e}", file.display()));
            assert!(
                body.contains(from),
                "case {case:?}: {} does not contain {from:?}",
                file.display()
            );
            std::fs::write(&file, body.replacen(from, to, 1)).expect("write the edit");
        }
        "truncate" => {
            let file = path("file");
            let keep = step["keep"]
                .as_u64()
                .and_then(|k| usize::try_from(k).ok())
                .unwrap_or_else(|| panic!("case {case:?}: truncate needs `keep` (bytes)"));
            let mut bytes = std::fs::read(&file).expect("read the file to cut");
            assert!(keep < bytes.len(), "case {case:?}: nothing to cut");
            bytes.truncate(keep);
            std::fs::write(&file, bytes).expect("write the cut file");
        }
        "av2-log" => av2_log(&path("dir"), case),
        "remove" => {
            let p = path("path");
            std::fs::remove_file(&p)
                .unwrap_or_else(|e| panic!("case {case:?}: remove {}: {e}", p.display()));
        }
        other => panic!("case {case:?}: unknown setup step {other:?}"),
    }
}

/// The Argoverse 2 log of the test data (`testdata/av2-log`) copied
/// into `root/val/<log>/` (so that a case can edit or cut a copy), with one camera image at
/// the pose in the middle of the log (the test data has none).
fn av2_log(root: &Path, case: &str) {
    const LOG_ID: &str = "7fab2350-7eaf-3b7e-a39d-6937a4c1bede";
    let src = testkit::av2_log();
    let dir = root.join("val").join(LOG_ID);
    for sub in ["calibration", "map"] {
        std::fs::create_dir_all(dir.join(sub)).expect("mkdir");
        for entry in std::fs::read_dir(src.join(sub)).expect("read the test data") {
            let from = entry.expect("entry").path();
            let to = dir.join(sub).join(from.file_name().expect("a file name"));
            std::fs::copy(&from, &to).expect("copy the test data");
        }
    }
    for name in ["city_SE3_egovehicle.feather", "annotations.feather"] {
        std::fs::copy(src.join(name), dir.join(name)).expect("copy the test data");
    }
    let poses = sources::av2::EgoPoses::read(&src.join("city_SE3_egovehicle.feather"))
        .unwrap_or_else(|e| panic!("case {case:?}: {e}"));
    let ts = poses.timestamps[poses.timestamps.len() / 2];
    let cams = dir.join("sensors/cameras/ring_front_center");
    std::fs::create_dir_all(&cams).expect("mkdir");
    // Half the camera's 1550 x 2048, as the av2 prepare test does.
    let img = image::RgbImage::from_fn(775, 1024, |x, y| {
        image::Rgb([(x % 251) as u8, (y % 241) as u8, 80])
    });
    img.save(cams.join(format!("{ts}.jpg"))).expect("jpeg");
}

/// What one case did, or why it failed.
fn run(case: &Case) -> Result<String, String> {
    let tmp = tempfile::tempdir().expect("tempdir");
    let tmp_path: PathBuf = tmp.path().to_path_buf();
    for step in &case.setup {
        setup(step, &case.name, &tmp_path);
    }
    let args: Vec<String> = case.args.iter().map(|a| at(a, &tmp_path)).collect();
    let out = Command::new(env!("CARGO_BIN_EXE_bevgraph"))
        .args(&args)
        .current_dir(CORPUS)
        .env_remove("RUST_LOG")
        .env("NO_COLOR", "1")
        .output()
        .expect("run bevgraph");
    let tmp_str = tmp_path.to_str().expect("utf-8 temp path");
    let stderr = String::from_utf8_lossy(&out.stderr).replace(tmp_str, "[TMP]");
    let code = out.status.code();
    if code == Some(101) {
        return Err(format!("panicked (exit code 101):\n{stderr}"));
    }
    if code != Some(case.exit) {
        return Err(format!(
            "exit code {code:?}, the manifest says {}:\n{stderr}",
            case.exit
        ));
    }
    for e in &case.expect {
        if !stderr.contains(e.as_str()) {
            return Err(format!("stderr lacks {e:?}:\n{stderr}"));
        }
    }
    Ok(stderr)
}

#[test]
fn every_malformed_input_gets_its_exit_code_and_message() {
    let cases = manifest();
    assert!(cases.len() >= 20, "the corpus has {} cases", cases.len());
    let mut names = std::collections::BTreeSet::new();
    let mut failures = Vec::new();
    for case in &cases {
        assert!(names.insert(&case.name), "case {:?} twice", case.name);
        assert!(!case.expect.is_empty(), "case {:?}: no `expect`", case.name);
        match run(case) {
            Ok(stderr) => {
                insta::with_settings!({ prepend_module_to_snapshot => true, description => case.args.join(" ") }, {
                    insta::assert_snapshot!(case.name.as_str(), stderr);
                });
            }
            Err(why) => failures.push(format!("case {:?}: {why}", case.name)),
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}
