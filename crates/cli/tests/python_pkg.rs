//! The Python package (`python/`, issue 28): its pytest suite (`python/tests`) run by the
//! Python that `BEVGRAPH_PY_PYTHON` names (`scripts/python-package.sh` builds this checkout's
//! package into `.cache/venv-py`), against this build's `bevgraph` binary: the reports equal
//! the CLI's to the bit, in-memory scenes score as files do, bad input raises with the
//! message, scenes and datasets read back.

use testkit::Tool;

#[test]
fn the_python_package_passes_its_tests() {
    let Some(python) = testkit::python("python_pkg", Tool::PythonPackage) else {
        return;
    };
    let root = testkit::repo_root();
    let mut cmd = std::process::Command::new(&python);
    cmd.args(["-m", "pytest", "-q", "-p", "no:cacheprovider"])
        .arg(root.join("python/tests"))
        .env("BEVGRAPH_BIN", env!("CARGO_BIN_EXE_bevgraph"))
        .env_remove("BEVGRAPH_ORT_LIBRARY")
        .current_dir(std::env::temp_dir());
    // `Model(engine="ort")` against `predict --engine ort`, when there is a library.
    #[cfg(feature = "ort")]
    let library = onnx::default_library_path();
    #[cfg(not(feature = "ort"))]
    let library: Option<std::path::PathBuf> = None;
    match &library {
        Some(lib) => {
            cmd.env("BEVGRAPH_ORT_LIBRARY", lib);
        }
        None => testkit::skip(
            "the_python_package_passes_its_tests (Model on ONNX Runtime)",
            Tool::Ort,
            "no libonnxruntime (run scripts/fetch-onnxruntime.sh) or the `ort` feature is off",
        ),
    }
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", python.display()));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "pytest failed:\n{text}");
    assert!(text.contains(" passed"), "{text}");
    if library.is_some() {
        assert!(!text.contains("skipped"), "a test skipped:\n{text}");
    }
}
