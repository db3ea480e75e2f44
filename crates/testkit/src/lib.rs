//! What bevgraph's tests share (a dev-dependency only; nothing of the product uses it).
//!
//! - [`testdata`]: a path in the repository's `testdata/` folder (real third-party data for
//!   tests, with its licence in `testdata/README.md`). Missing data is a failure that names
//!   the path, never a skip.
//! - [`Tool`], [`skip`] and [`python`]: a test that needs an optional outside tool (PyTorch, ONNX
//!   Runtime, nuscenes-devkit, Chromium, the ImageNet weights) either runs or says
//!   `SKIPPED <test>: <why>` on stderr. Each tool has a require switch
//!   (`BEVGRAPH_REQUIRE_<TOOL>=1`, or `BEVGRAPH_REQUIRE_ALL=1` for all) that turns its skip
//!   into a failure; CI sets them all. When `BEVGRAPH_SKIP_LOG` names a file, every skip is
//!   also appended to it as one line, so that a run can count its skips (the test harness
//!   hides the stderr of tests that pass).
//! - [`heavy`]: whether the heavy variants run (`BEVGRAPH_HEAVY_TESTS=1`,
//!   `scripts/heavy-tests.sh`).

use std::io::Write;
use std::path::{Path, PathBuf};

/// The repository's root directory.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The Argoverse 2 log excerpt, `testdata/av2-log`; panics naming the path when its poses
/// file is not there.
pub fn av2_log() -> PathBuf {
    testdata("av2-log/city_SE3_egovehicle.feather");
    testdata("av2-log")
}

/// `testdata/<rel>` of the repository; panics naming the path when it is not there.
pub fn testdata(rel: &str) -> PathBuf {
    let path = repo_root().join("testdata").join(rel);
    assert!(
        path.exists(),
        "test data missing: {} (the repository's testdata/ folder, see testdata/README.md)",
        path.display()
    );
    path
}

/// Whether the heavy variants of the tests run (`BEVGRAPH_HEAVY_TESTS=1`).
pub fn heavy() -> bool {
    std::env::var("BEVGRAPH_HEAVY_TESTS").is_ok_and(|v| v == "1")
}

/// An optional outside tool that some tests need.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tool {
    /// PyTorch with numpy and safetensors (`bench/setup.sh`; `BEVGRAPH_TORCH_PYTHON`).
    Torch,
    /// The ONNX Runtime library (`scripts/fetch-onnxruntime.sh`) and the `ort` feature.
    Ort,
    /// Python's `onnxruntime` with numpy (`BEVGRAPH_ORT_PYTHON`).
    OrtPython,
    /// nuscenes-devkit in a Python (`BEVGRAPH_PYTHON`).
    Devkit,
    /// Headless Chromium (`scripts/install-chromium.sh`).
    Chromium,
    /// torchvision's ImageNet checkpoints (`scripts/fetch-weights.sh`).
    Weights,
    /// Python's `lanelet2` (PyPI; `BEVGRAPH_LANELET2_PYTHON`).
    Lanelet2,
    /// Python's `asam-qc-opendrive` and `pyxodr` (PyPI; `BEVGRAPH_OPENDRIVE_PYTHON`).
    OpenDrive,
    /// A wgpu adapter for the tests built with `--features wgpu` (a GPU, or Mesa's software
    /// Vulkan from Debian's `mesa-vulkan-drivers`).
    Wgpu,
    /// A Python with the bevgraph package of this checkout, pytest and numpy
    /// (`scripts/python-package.sh`; `BEVGRAPH_PY_PYTHON`).
    PythonPackage,
}

impl Tool {
    /// Every tool, in a fixed order.
    pub const ALL: [Tool; 10] = [
        Tool::Torch,
        Tool::Ort,
        Tool::OrtPython,
        Tool::Devkit,
        Tool::Chromium,
        Tool::Weights,
        Tool::Lanelet2,
        Tool::OpenDrive,
        Tool::Wgpu,
        Tool::PythonPackage,
    ];

    /// The environment variable whose value `1` makes a missing tool a failure.
    pub fn require_var(self) -> &'static str {
        match self {
            Tool::Torch => "BEVGRAPH_REQUIRE_TORCH",
            Tool::Ort => "BEVGRAPH_REQUIRE_ORT",
            Tool::OrtPython => "BEVGRAPH_REQUIRE_ORT_PYTHON",
            Tool::Devkit => "BEVGRAPH_REQUIRE_DEVKIT",
            Tool::Chromium => "BEVGRAPH_REQUIRE_CHROMIUM",
            Tool::Weights => "BEVGRAPH_REQUIRE_WEIGHTS",
            Tool::Lanelet2 => "BEVGRAPH_REQUIRE_LANELET2",
            Tool::OpenDrive => "BEVGRAPH_REQUIRE_OPENDRIVE",
            Tool::Wgpu => "BEVGRAPH_REQUIRE_WGPU",
            Tool::PythonPackage => "BEVGRAPH_REQUIRE_PY",
        }
    }

    /// Whether this run requires the tool.
    pub fn required(self) -> bool {
        let on = |var: &str| std::env::var(var).is_ok_and(|v| v == "1");
        on(self.require_var()) || on("BEVGRAPH_REQUIRE_ALL")
    }

    /// For a tool that is a Python with packages: the environment variable naming that
    /// Python, and what it must have (for the skip message).
    fn python_var(self) -> Option<(&'static str, &'static str)> {
        match self {
            Tool::Torch => Some((
                "BEVGRAPH_TORCH_PYTHON",
                "a Python with torch, numpy and safetensors: bench/setup.sh installs one into \
                 .cache/venv-torch",
            )),
            Tool::OrtPython => Some(("BEVGRAPH_ORT_PYTHON", "a Python with onnxruntime and numpy")),
            Tool::Devkit => Some(("BEVGRAPH_PYTHON", "a Python with nuscenes-devkit 1.2.0")),
            Tool::Lanelet2 => Some((
                "BEVGRAPH_LANELET2_PYTHON",
                "a Python with lanelet2 1.2.3: .ci/run installs one into .cache/venv-lanelet2",
            )),
            Tool::OpenDrive => Some((
                "BEVGRAPH_OPENDRIVE_PYTHON",
                "a Python with asam-qc-opendrive 1.0.0 and pyxodr 0.1.3: .ci/run installs one \
                 into .cache/venv-opendrive",
            )),
            Tool::PythonPackage => Some((
                "BEVGRAPH_PY_PYTHON",
                "a Python with this checkout's bevgraph package, pytest and numpy: \
                 scripts/python-package.sh installs one into .cache/venv-py",
            )),
            Tool::Ort | Tool::Chromium | Tool::Weights | Tool::Wgpu => None,
        }
    }
}

/// The Python of `tool` (named by its environment variable, e.g. `BEVGRAPH_TORCH_PYTHON`),
/// or `None` after [`skip`] when the variable is unset or empty.
///
/// # Panics
/// When `tool` is not a Python tool, or (through [`skip`]) when the tool is required.
pub fn python(test: &str, tool: Tool) -> Option<PathBuf> {
    let Some((var, what)) = tool.python_var() else {
        panic!("{tool:?} is not a Python tool");
    };
    let python = std::env::var_os(var)
        .filter(|p| !p.is_empty())
        .map(PathBuf::from);
    if python.is_none() {
        skip(test, tool, &format!("{var} is not set ({what})"));
    }
    python
}

/// Says that `test` is skipped because `tool` is missing (`why`): a `SKIPPED` line on
/// stderr and in `BEVGRAPH_SKIP_LOG`; panics instead when the tool is required.
pub fn skip(test: &str, tool: Tool, why: &str) {
    assert!(
        !tool.required(),
        "{test}: {why}, and {} (or BEVGRAPH_REQUIRE_ALL) is 1",
        tool.require_var()
    );
    let line = format!("SKIPPED {test}: {why}");
    eprintln!("{line}");
    if let Some(log) = std::env::var_os("BEVGRAPH_SKIP_LOG").filter(|p| !p.is_empty()) {
        // One short line per write with O_APPEND: lines of parallel tests do not interleave.
        let written = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log)
            .and_then(|mut f| f.write_all(format!("{line}\n").as_bytes()));
        if let Err(e) = written {
            eprintln!(
                "cannot append to BEVGRAPH_SKIP_LOG {}: {e}",
                Path::new(&log).display()
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_test_data_is_in_the_repository() {
        for rel in [
            "README.md",
            "nuscenes-frame/frame.json",
            "av2-log/annotations.feather",
        ] {
            assert!(testdata(rel).is_file(), "{rel}");
        }
    }

    #[test]
    #[should_panic(expected = "test data missing")]
    fn missing_test_data_names_the_path() {
        testdata("no-such-file");
    }

    #[test]
    fn every_tool_has_its_own_switch() {
        let mut vars: Vec<_> = Tool::ALL.iter().map(|t| t.require_var()).collect();
        vars.sort_unstable();
        vars.dedup();
        assert_eq!(vars.len(), Tool::ALL.len());
    }
}
