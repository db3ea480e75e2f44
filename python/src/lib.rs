//! The native module of the `bevgraph` Python package (`bevgraph._bevgraph`): the same
//! library calls `bevgraph eval`, `bevgraph`'s scene readers and `dataset::Dataset::open`
//! make, with paths or JSON text in and JSON text out; the Python side
//! (`bevgraph/__init__.py`) turns that text into dicts and numpy arrays. Scenes handed over
//! as Python objects are read straight from them when they are plain (`fast`: dicts of
//! numpy arrays, lists and floats, then `scene::validate`), else as the JSON text the scene
//! reader reads, so that every error is the one a file would get.
//!
//! Errors become `bevgraph.BevgraphError` (a `ValueError`) with the Rust message (file,
//! line, field). The interpreter lock is released while Rust works.

use std::path::{Path, PathBuf};

use eval::protocol::{EmptyGt, Matching};
use eval::{EvalOptions, Protocol};
use pyo3::prelude::*;
use scene::{ReadOptions, Scene, SceneKind};

mod fast;
mod model;

pyo3::create_exception!(
    _bevgraph,
    BevgraphError,
    pyo3::exceptions::PyValueError,
    "A bevgraph error: bad input (the message names the file, the line and the field) or a failed evaluation."
);

/// A message as a `BevgraphError`.
pub(crate) fn error(message: impl std::fmt::Display) -> PyErr {
    BevgraphError::new_err(message.to_string())
}

/// Where scenes come from: a file (or, for ground truth, a dataset directory), JSON text
/// (a JSON array of scenes, from Python objects in memory; `<memory>` in messages), or
/// Python objects read directly.
enum Scenes {
    Path(PathBuf),
    Text(String),
    /// Read from Python objects by [`fast`] (they passed every check of the reader).
    Memory(Vec<Scene>),
}

impl Scenes {
    /// Scenes handed over as Python objects: read directly when [`fast::scenes`] can,
    /// else as the JSON text `bevgraph._to_json` makes of them (the reader's messages).
    fn from_objects(
        py: Python<'_>,
        objects: &Bound<'_, PyAny>,
        kind: SceneKind,
        classes: &scene::ClassList,
    ) -> PyResult<Scenes> {
        if let Some(scenes) = fast::scenes(py, objects, kind, classes)? {
            return Ok(Scenes::Memory(scenes));
        }
        let text: String = py
            .import("bevgraph")?
            .getattr("_to_json")?
            .call1((objects,))?
            .extract()?;
        Ok(Scenes::Text(text))
    }

    /// The scenes, read as `kind` with `classes`.
    fn read(&self, kind: SceneKind, classes: &scene::ClassList) -> Result<Vec<Scene>, String> {
        let opts = ReadOptions { kind, classes };
        let outcome = match self {
            Scenes::Path(p) => scene::read_scenes(p, &opts),
            Scenes::Text(t) => scene::read_scenes_from_str(t, Path::new("<memory>"), &opts),
            Scenes::Memory(scenes) => return Ok(scenes.clone()),
        }
        .map_err(|e| e.to_string())?;
        for w in &outcome.warnings {
            eprintln!("warning: {w}");
        }
        Ok(outcome.scenes)
    }
}

/// The evaluation of `bevgraph eval` (see its `--help`): the report as the JSON text
/// `bevgraph eval --json` writes (without its final newline).
#[allow(clippy::too_many_arguments)]
fn evaluate(
    gt: &Scenes,
    split: &str,
    pred: &Scenes,
    protocol: &str,
    matching: Option<&str>,
    empty_gt: Option<&str>,
    allow_missing: bool,
    threads: usize,
) -> Result<String, String> {
    let mut protocol = Protocol::resolve(protocol).map_err(|e| e.to_string())?;
    match matching {
        None => {}
        Some("mean-squared") => protocol.lanes.matching = Matching::MeanSquared,
        Some("l1") => protocol.lanes.matching = Matching::L1,
        Some(other) => {
            return Err(format!(
                "match: expected \"mean-squared\" or \"l1\", found {other:?}"
            ));
        }
    }
    match empty_gt {
        None => {}
        Some("skip") => protocol.lanes.samples_without_gt = EmptyGt::Skip,
        Some("count") => protocol.lanes.samples_without_gt = EmptyGt::Count,
        Some(other) => {
            return Err(format!(
                "empty_gt: expected \"skip\" or \"count\", found {other:?}"
            ));
        }
    }
    let classes = protocol.class_list().map_err(|e| e.to_string())?;
    let (gt_scenes, visibility) = match gt {
        Scenes::Path(p) if p.is_dir() => dataset::Dataset::open(p)
            .and_then(|d| d.split_ground_truth(split))
            .map_err(|e| e.to_string())?,
        Scenes::Path(p) => {
            let scenes = gt.read(SceneKind::GroundTruth, &classes)?;
            let masks = dataset::visibility_masks(p, &scenes).map_err(|e| e.to_string())?;
            (scenes, masks)
        }
        Scenes::Text(_) | Scenes::Memory(_) => {
            (gt.read(SceneKind::GroundTruth, &classes)?, Vec::new())
        }
    };
    if gt_scenes.is_empty() {
        return Err("no ground-truth scenes".into());
    }
    let pred_scenes = pred.read(SceneKind::Prediction, &classes)?;
    // The refined semantic maps predictions read from a file reference (relative to it).
    let maps = match pred {
        Scenes::Path(p) => Some(eval::MapSource {
            predictions: p,
            lines: &[],
        }),
        Scenes::Text(_) | Scenes::Memory(_) => None,
    };
    let opts = EvalOptions {
        allow_missing,
        threads,
    };
    eval::evaluate_with_maps(
        &gt_scenes,
        &pred_scenes,
        &visibility,
        maps,
        &protocol,
        &opts,
    )
    .map(|r| r.to_json_pretty())
    .map_err(|e| e.to_string())
}

/// `evaluate_json(gt, split, pred, protocol, matching, empty_gt, allow_missing, threads)
/// -> str`: the report JSON of `bevgraph eval --json`. `gt` and `pred` are paths (`str`)
/// or lists of scene dicts.
#[pyfunction]
#[pyo3(signature = (gt, split, pred, protocol, matching, empty_gt, allow_missing, threads))]
#[allow(clippy::too_many_arguments)]
fn evaluate_json(
    py: Python<'_>,
    gt: &Bound<'_, PyAny>,
    split: String,
    pred: &Bound<'_, PyAny>,
    protocol: String,
    matching: Option<String>,
    empty_gt: Option<String>,
    allow_missing: bool,
    threads: usize,
) -> PyResult<String> {
    let classes = Protocol::resolve(&protocol)
        .map_err(|e| e.to_string())
        .and_then(|p| p.class_list().map_err(|e| e.to_string()))
        .map_err(error)?;
    let source = |obj: &Bound<'_, PyAny>, kind| -> PyResult<Scenes> {
        match obj.extract::<String>() {
            Ok(path) => Ok(Scenes::Path(PathBuf::from(path))),
            Err(_) => Scenes::from_objects(py, obj, kind, &classes),
        }
    };
    let gt = source(gt, SceneKind::GroundTruth)?;
    let pred = source(pred, SceneKind::Prediction)?;
    py.detach(|| {
        evaluate(
            &gt,
            &split,
            &pred,
            &protocol,
            matching.as_deref(),
            empty_gt.as_deref(),
            allow_missing,
            threads,
        )
    })
    .map_err(error)
}

/// The scenes of a file as a JSON array; `kind` is "prediction" or "ground_truth",
/// `classes` the class names allowed (empty: the reference code's eight).
#[pyfunction]
fn read_scenes_json(
    py: Python<'_>,
    path: String,
    kind: String,
    classes: Vec<String>,
) -> PyResult<String> {
    py.detach(|| {
        let kind = scene_kind(&kind)?;
        let classes = class_list(classes)?;
        let scenes = Scenes::Path(PathBuf::from(&path)).read(kind, &classes)?;
        serde_json::to_string(&scenes).map_err(|e| e.to_string())
    })
    .map_err(error)
}

/// Checks the scenes of a JSON array as `read_scenes_json` would read them from a file,
/// then writes them to `path` as JSON Lines (atomically).
#[pyfunction]
fn write_scenes_json(
    py: Python<'_>,
    path: String,
    scenes_json: String,
    kind: String,
    classes: Vec<String>,
) -> PyResult<()> {
    py.detach(|| {
        let kind = scene_kind(&kind)?;
        let classes = class_list(classes)?;
        let scenes = Scenes::Text(scenes_json).read(kind, &classes)?;
        scene::write_scenes(Path::new(&path), &scenes).map_err(|e| e.to_string())
    })
    .map_err(error)
}

/// A dataset directory opened and validated as `bevgraph` opens it: `(meta, samples)` as
/// JSON text (`dataset.json`, and the records of `samples.jsonl` with absolute image paths).
#[pyfunction]
fn open_dataset_json(py: Python<'_>, path: String) -> PyResult<(String, String)> {
    py.detach(|| {
        let ds = dataset::Dataset::open(Path::new(&path)).map_err(|e| e.to_string())?;
        let meta = serde_json::to_string(&ds.meta).map_err(|e| e.to_string())?;
        let mut lines = String::from("[");
        for (k, r) in ds.samples.iter().enumerate() {
            if k > 0 {
                lines.push(',');
            }
            lines.push_str(&r.to_json_line());
        }
        lines.push(']');
        Ok::<_, String>((meta, lines))
    })
    .map_err(error)
}

/// An image file decoded as bevgraph decodes it: `(rgb bytes, width, height)`.
#[pyfunction]
fn read_image(py: Python<'_>, path: String) -> PyResult<(Py<pyo3::types::PyBytes>, u32, u32)> {
    let img = py
        .detach(|| dataset::read_image(Path::new(&path)))
        .map_err(error)?;
    let (w, h) = img.dimensions();
    Ok((pyo3::types::PyBytes::new(py, img.as_raw()).unbind(), w, h))
}

fn scene_kind(kind: &str) -> Result<SceneKind, String> {
    match kind {
        "prediction" => Ok(SceneKind::Prediction),
        "ground_truth" => Ok(SceneKind::GroundTruth),
        other => Err(format!(
            "kind: expected \"prediction\" or \"ground_truth\", found {other:?}"
        )),
    }
}

fn class_list(classes: Vec<String>) -> Result<scene::ClassList, String> {
    if classes.is_empty() {
        Ok(scene::ClassList::nuscenes_reference())
    } else {
        scene::ClassList::new(classes).map_err(|e| format!("classes: {e}"))
    }
}

#[pymodule]
fn _bevgraph(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("BevgraphError", m.py().get_type::<BevgraphError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(evaluate_json, m)?)?;
    m.add_function(wrap_pyfunction!(read_scenes_json, m)?)?;
    m.add_function(wrap_pyfunction!(write_scenes_json, m)?)?;
    m.add_function(wrap_pyfunction!(open_dataset_json, m)?)?;
    m.add_function(wrap_pyfunction!(read_image, m)?)?;
    m.add_class::<model::Model>()?;
    Ok(())
}
