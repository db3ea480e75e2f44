//! Scenes read straight from Python objects (dicts, lists, numpy arrays), without the JSON
//! text: numbers are copied as numpy's float64 bytes, so a scene holds exactly the values
//! the text reader would parse from Python's shortest float repr. Only what this reader is
//! sure of passes: a scene whose keys, types or shapes are anything else, that the
//! validator refuses or warns about, or whose token repeats, gives `None`, and the caller
//! reads the JSON text instead, whose reader says what is wrong as it says it for files.

use std::collections::HashSet;

use pyo3::prelude::*;
use pyo3::types::{PyBool, PyBytes, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};
use scene::{Centerline, ClassList, LaneGraph, Object, ReadOptions, Scene, SceneKind};

/// `Ok(None)`: not for this reader (the text reader decides).
type Maybe<T> = PyResult<Option<T>>;

/// Returns early with `Ok(None)` when `$e` is `None`.
macro_rules! some {
    ($e:expr) => {
        match $e {
            Some(v) => v,
            None => return Ok(None),
        }
    };
}

/// The scenes of `objects` (a list or tuple of scene dicts), checked as the reader checks
/// them for `kind` and `classes`; `None` when the text reader should read them.
pub fn scenes(
    py: Python<'_>,
    objects: &Bound<'_, PyAny>,
    kind: SceneKind,
    classes: &ClassList,
) -> Maybe<Vec<Scene>> {
    let numpy = py.import("numpy")?;
    let items = some!(sequence(objects));
    let opts = ReadOptions { kind, classes };
    let mut out = Vec::with_capacity(items.len());
    let mut tokens = HashSet::with_capacity(items.len());
    for item in items {
        let s = some!(one_scene(&numpy, &item, kind)?);
        if !tokens.insert(s.token.clone()) {
            return Ok(None);
        }
        match scene::validate(&s, &opts) {
            Ok(notes) if notes.is_empty() => out.push(s),
            _ => return Ok(None),
        }
    }
    Ok(Some(out))
}

/// The elements of a list or tuple.
fn sequence<'py>(obj: &Bound<'py, PyAny>) -> Option<Vec<Bound<'py, PyAny>>> {
    if let Ok(l) = obj.cast::<PyList>() {
        Some(l.iter().collect())
    } else if let Ok(t) = obj.cast::<PyTuple>() {
        Some(t.iter().collect())
    } else {
        None
    }
}

/// A dict whose keys are all strings among `known`.
fn dict<'py>(obj: &Bound<'py, PyAny>, known: &[&str]) -> PyResult<Option<Bound<'py, PyDict>>> {
    let Ok(d) = obj.cast::<PyDict>() else {
        return Ok(None);
    };
    for k in d.keys() {
        let Ok(k) = k.cast::<PyString>() else {
            return Ok(None);
        };
        if !known.contains(&&*k.to_cow()?) {
            return Ok(None);
        }
    }
    Ok(Some(d.clone()))
}

/// A Python float (numpy's float64 is one), not a bool or an int.
fn float(obj: &Bound<'_, PyAny>) -> Option<f64> {
    obj.cast::<PyFloat>().ok().map(|f| f.value())
}

/// `value` as numbers of `shape` (`None` for any length there), row-major: a numpy array of
/// integers or floats, or nested lists or tuples of Python floats and ints (not bools: JSON
/// has numbers only). `None` when it is anything else.
fn floats(
    numpy: &Bound<'_, PyModule>,
    value: &Bound<'_, PyAny>,
    shape: &[Option<usize>],
) -> Maybe<Vec<f64>> {
    let mut out = Vec::new();
    if value.is_instance(&numpy.getattr("ndarray")?)? {
        let kind: String = value.getattr("dtype")?.getattr("kind")?.extract()?;
        if !matches!(kind.as_str(), "f" | "i" | "u") {
            return Ok(None);
        }
        let dims: Vec<usize> = value.getattr("shape")?.extract()?;
        if dims.len() != shape.len()
            || dims
                .iter()
                .zip(shape)
                .any(|(d, s)| s.is_some_and(|s| s != *d))
        {
            return Ok(None);
        }
        let a = numpy.call_method1("ascontiguousarray", (value, "float64"))?;
        let bytes = a.call_method0("tobytes")?;
        let bytes = bytes.cast::<PyBytes>()?.as_bytes();
        out.extend(
            bytes
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]])),
        );
        return Ok(Some(out));
    }
    Ok(nested(value, shape, &mut out)?.then_some(out))
}

/// Appends the numbers of nested lists or tuples of `shape` to `out`; false when `value`
/// is not such.
fn nested(value: &Bound<'_, PyAny>, shape: &[Option<usize>], out: &mut Vec<f64>) -> PyResult<bool> {
    let Some((first, rest)) = shape.split_first() else {
        if value.is_instance_of::<PyBool>() {
            return Ok(false);
        }
        if let Some(x) = float(value) {
            out.push(x);
            return Ok(true);
        }
        // An int too large for a float is the text reader's to refuse.
        if let (true, Ok(x)) = (value.is_instance_of::<PyInt>(), value.extract::<f64>()) {
            out.push(x);
            return Ok(true);
        }
        return Ok(false);
    };
    let Some(items) = sequence(value) else {
        return Ok(false);
    };
    if first.is_some_and(|n| n != items.len()) {
        return Ok(false);
    }
    for item in &items {
        if !nested(item, rest, out)? {
            return Ok(false);
        }
    }
    Ok(true)
}

fn one_scene(
    numpy: &Bound<'_, PyModule>,
    item: &Bound<'_, PyAny>,
    kind: SceneKind,
) -> Maybe<Scene> {
    let gt = kind == SceneKind::GroundTruth;
    let known: &[&str] = if gt {
        &["token", "lanes", "edges", "objects"]
    } else {
        &["token", "lanes", "edges", "association", "objects"]
    };
    let d = some!(dict(item, known)?);
    let token = some!(d.get_item("token")?);
    let token: String = some!(token.cast::<PyString>().ok()).to_cow()?.into_owned();
    let mut lanes = Vec::new();
    if let Some(list) = d.get_item("lanes")? {
        for lane in some!(sequence(&list)) {
            lanes.push(some!(one_lane(numpy, &lane, gt)?));
        }
    }
    let mut edges = Vec::new();
    if let Some(list) = d.get_item("edges")? {
        for e in some!(sequence(&list)) {
            let pair = some!(sequence(&e));
            if pair.len() != 2 {
                return Ok(None);
            }
            let (Ok(i), Ok(j)) = (pair[0].extract::<usize>(), pair[1].extract::<usize>()) else {
                return Ok(None);
            };
            if pair.iter().any(|v| v.is_instance_of::<PyBool>()) {
                return Ok(None);
            }
            edges.push([i, j]);
        }
    }
    let association = match d.get_item("association")? {
        None => None,
        Some(a) if a.is_none() => None,
        Some(a) => {
            let n = lanes.len();
            Some(some!(floats(numpy, &a, &[Some(n), Some(n)])?))
        }
    };
    let mut objects = Vec::new();
    if let Some(list) = d.get_item("objects")? {
        for o in some!(sequence(&list)) {
            objects.push(some!(one_object(numpy, &o, gt)?));
        }
    }
    Ok(Some(Scene {
        token,
        lanes: LaneGraph {
            lanes,
            edges,
            association,
        },
        objects,
        visibility: None,
        semantic: None,
    }))
}

fn one_lane(numpy: &Bound<'_, PyModule>, lane: &Bound<'_, PyAny>, gt: bool) -> Maybe<Centerline> {
    let known: &[&str] = if gt {
        &["points"]
    } else {
        &["points", "score"]
    };
    let d = some!(dict(lane, known)?);
    let points = some!(d.get_item("points")?);
    let values = some!(floats(numpy, &points, &[None, Some(2)])?);
    let points = values.chunks_exact(2).map(|p| [p[0], p[1]]).collect();
    let score = match d.get_item("score")? {
        None => None,
        Some(v) if v.is_none() => None,
        Some(v) => Some(some!(float(&v))),
    };
    Ok(Some(Centerline { points, score }))
}

fn one_object(numpy: &Bound<'_, PyModule>, obj: &Bound<'_, PyAny>, gt: bool) -> Maybe<Object> {
    let known: &[&str] = if gt {
        &["class", "center", "length", "width", "yaw"]
    } else {
        &["class", "center", "length", "width", "yaw", "score"]
    };
    let d = some!(dict(obj, known)?);
    let class = some!(d.get_item("class")?);
    let class = some!(class.cast::<PyString>().ok()).to_cow()?.into_owned();
    let center = some!(d.get_item("center")?);
    let c = some!(floats(numpy, &center, &[Some(2)])?);
    let number = |key: &str| -> Maybe<f64> {
        Ok(match d.get_item(key)? {
            Some(v) => float(&v),
            None => None,
        })
    };
    let score = match d.get_item("score")? {
        None => None,
        Some(v) if v.is_none() => None,
        Some(v) => Some(some!(float(&v))),
    };
    Ok(Some(Object {
        class,
        center: [c[0], c[1]],
        length: some!(number("length")?),
        width: some!(number("width")?),
        yaw: some!(number("yaw")?),
        score,
    }))
}
