//! The scene types: centerlines, the lane graph, objects, the class list.

use std::path::{Path, PathBuf};

/// One lane centerline: a Bezier curve given by its control points.
///
/// Coordinates are metres in the camera-aligned BEV frame (x to the right, z forward).
/// Traffic flows from the first control point (the start) to the last (the end).
#[derive(Clone, Debug, PartialEq)]
pub struct Centerline {
    /// Bezier control points `[x, z]`, start first. A valid lane has at least two.
    pub points: Vec<[f64; 2]>,
    /// Detection confidence in [0, 1]; predictions only (`None` in ground truth).
    pub score: Option<f64>,
}

/// A directed lane graph: centerlines and the "continues into" relation between them.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct LaneGraph {
    /// The centerlines; their indices are the lane indices used by `edges` and `association`.
    pub lanes: Vec<Centerline>,
    /// `[i, j]`: lane `j` starts where lane `i` ends (`j` is a direct successor of `i`).
    pub edges: Vec<[usize; 2]>,
    /// Predicted association probabilities, row-major N × N (N = `lanes.len()`); entry
    /// `i * N + j` is the probability that `j` follows `i`. Predictions only, optional.
    pub association: Option<Vec<f64>>,
}

impl LaneGraph {
    /// The number of lanes N.
    pub fn len(&self) -> usize {
        self.lanes.len()
    }

    /// Whether the graph has no lanes.
    pub fn is_empty(&self) -> bool {
        self.lanes.is_empty()
    }

    /// The incidence matrix from `edges`: row-major N × N, `true` at `i * N + j` iff
    /// `[i, j]` is an edge. The diagonal is always `false`; edges that name a lane outside
    /// `0..N` (possible only in a graph built by hand) are ignored.
    pub fn incidence(&self) -> Vec<bool> {
        let n = self.len();
        let mut out = vec![false; n * n];
        for &[i, j] in &self.edges {
            if i < n && j < n && i != j {
                out[i * n + j] = true;
            }
        }
        out
    }

    /// The association to evaluate: row-major N × N probabilities.
    ///
    /// This is `association` when present and of length N × N, otherwise the edges as
    /// probabilities 1.0 (edge) and 0.0 (no edge). A predicted self-edge `[i, i]` gives 1.0
    /// on the diagonal (protocol stsu-v1 scores a lane's association with itself, as the
    /// reference code does); ground truth never has one.
    pub fn association_or_edges(&self) -> Vec<f64> {
        let n = self.len();
        match &self.association {
            Some(a) if a.len() == n * n => a.clone(),
            _ => {
                // Self-edges (allowed in predictions) are kept: they are the lane's
                // association with itself.
                let mut out = vec![0.0; n * n];
                for &[i, j] in &self.edges {
                    if i < n && j < n {
                        out[i * n + j] = 1.0;
                    }
                }
                out
            }
        }
    }

    /// The direct successors of lane `i` according to `edges`, in edge order.
    ///
    /// Self-edges are skipped; an edge listed twice yields its successor twice (read files
    /// never contain duplicates).
    pub fn successors(&self, i: usize) -> impl Iterator<Item = usize> + '_ {
        self.edges
            .iter()
            .filter(move |e| e[0] == i && e[1] != i)
            .map(|e| e[1])
    }
}

/// One traffic object on the ground plane: a rotated box in the BEV frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Object {
    /// The class name; must be in the [`ClassList`] the file is read with.
    pub class: String,
    /// Box centre `[x, z]` in metres.
    pub center: [f64; 2],
    /// Extent along the heading direction (`yaw`), metres, > 0.
    pub length: f64,
    /// Extent across the heading direction, metres, > 0. It is kept as given: a width
    /// larger than the length is accepted and not swapped.
    pub width: f64,
    /// Heading of the length side in radians, in [0, pi), measured from +x towards +z
    /// (a box turned by pi is the same box).
    pub yaw: f64,
    /// Detection confidence in [0, 1]; predictions only (`None` in ground truth).
    pub score: Option<f64>,
}

impl Object {
    /// Reduces any finite heading to the stored range [0, pi): a box turned by pi is the
    /// same box. Non-finite input is returned unchanged (and fails validation).
    pub fn normalize_yaw(yaw: f64) -> f64 {
        let r = yaw.rem_euclid(std::f64::consts::PI);
        // rem_euclid may round up to exactly pi for tiny negative inputs.
        if r >= std::f64::consts::PI { 0.0 } else { r }
    }
}

/// One sample: a lane graph and the objects, identified by a token.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// Sample identifier, non-empty and unique within a file.
    pub token: String,
    /// The lane graph.
    pub lanes: LaneGraph,
    /// The objects.
    pub objects: Vec<Object>,
    /// Ground truth only: path of a 196 × 200 PNG visibility mask (nonzero = visible),
    /// relative to the directory of the file the scene was read from (or absolute).
    pub visibility: Option<String>,
    /// Predictions only: the refined semantic map (a PNG beside the file, see
    /// [`crate::semantic`]); `None` when the prediction has none.
    pub semantic: Option<crate::semantic::SemanticRef>,
}

impl Scene {
    /// An empty scene (no lanes, no objects) with the given token.
    pub fn new(token: impl Into<String>) -> Self {
        Scene {
            token: token.into(),
            lanes: LaneGraph::default(),
            objects: Vec::new(),
            visibility: None,
            semantic: None,
        }
    }

    /// The visibility mask's path resolved against the scene file it came from: a relative
    /// path is taken relative to the directory of `scenes_file`.
    pub fn visibility_path(&self, scenes_file: &Path) -> Option<PathBuf> {
        let v = Path::new(self.visibility.as_deref()?);
        if v.is_absolute() {
            return Some(v.to_path_buf());
        }
        let dir = scenes_file.parent().unwrap_or(Path::new(""));
        Some(dir.join(v))
    }
}

/// The ordered list of object class names a file is read with. The class list is data,
/// not code: datasets carry their own.
///
/// Names are non-empty, have no leading or trailing white space and are distinct.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ClassList(Vec<String>);

/// Why a list of names is not a valid [`ClassList`].
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ClassListError {
    /// A name is empty or has leading or trailing white space.
    #[error(
        "class {index}: invalid class name {name:?} (names are non-empty, without leading or trailing spaces)"
    )]
    BadName {
        /// Position in the list.
        index: usize,
        /// The offending name.
        name: String,
    },
    /// A name occurs twice.
    #[error("class {second}: duplicate class name {name:?} (first at {first})")]
    Duplicate {
        /// The name.
        name: String,
        /// Position of its first occurrence.
        first: usize,
        /// Position of the repetition.
        second: usize,
    },
}

impl ClassList {
    /// A class list from names in order (index = class id). An empty list is allowed
    /// (a lanes-only dataset).
    pub fn new(names: Vec<String>) -> Result<Self, ClassListError> {
        for (index, name) in names.iter().enumerate() {
            if name.is_empty() || name.trim() != name {
                return Err(ClassListError::BadName {
                    index,
                    name: name.clone(),
                });
            }
            if let Some(first) = names[..index].iter().position(|n| n == name) {
                return Err(ClassListError::Duplicate {
                    name: name.clone(),
                    first,
                    second: index,
                });
            }
        }
        Ok(ClassList(names))
    }

    fn from_static(names: &[&str]) -> Self {
        ClassList(names.iter().map(|s| (*s).to_owned()).collect())
    }

    /// The paper's six classes in the order of its Table 3: car, truck, bus, pedestrian,
    /// motorcycle, bicycle.
    pub fn paper() -> Self {
        Self::from_static(&["car", "truck", "bus", "pedestrian", "motorcycle", "bicycle"])
    }

    /// The reference code's eight nuScenes classes, in its order: car, truck, bus, trailer,
    /// construction_vehicle, pedestrian, motorcycle, bicycle.
    pub fn nuscenes_reference() -> Self {
        Self::from_static(&[
            "car",
            "truck",
            "bus",
            "trailer",
            "construction_vehicle",
            "pedestrian",
            "motorcycle",
            "bicycle",
        ])
    }

    /// The index (class id) of `name`, if it is in the list.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.0.iter().position(|n| n == name)
    }

    /// The names in order.
    pub fn names(&self) -> &[String] {
        &self.0
    }

    /// The number of classes.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// Whether the list has no classes.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lane(points: &[[f64; 2]]) -> Centerline {
        Centerline {
            points: points.to_vec(),
            score: None,
        }
    }

    #[test]
    fn incidence_and_successors() {
        let g = LaneGraph {
            lanes: vec![lane(&[[0.0, 0.0], [0.0, 1.0]]); 3],
            edges: vec![[0, 1], [0, 2], [1, 1], [2, 7]],
            association: None,
        };
        let inc = g.incidence();
        assert_eq!(
            inc,
            vec![false, true, true, false, false, false, false, false, false]
        );
        assert_eq!(g.successors(0).collect::<Vec<_>>(), vec![1, 2]);
        assert_eq!(g.successors(1).count(), 0);
        // The self-edge [1, 1] is the lane's association with itself; [2, 7] is out of range.
        let a = g.association_or_edges();
        assert_eq!(a, vec![0.0, 1.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn association_preferred_when_well_sized() {
        let mut g = LaneGraph {
            lanes: vec![lane(&[[0.0, 0.0], [0.0, 1.0]]); 2],
            edges: vec![[0, 1]],
            association: Some(vec![0.1, 0.2, 0.3, 0.4]),
        };
        assert_eq!(g.association_or_edges(), vec![0.1, 0.2, 0.3, 0.4]);
        g.association = Some(vec![0.5]);
        assert_eq!(g.association_or_edges(), vec![0.0, 1.0, 0.0, 0.0]);
        assert!(!g.is_empty());
        assert_eq!(g.len(), 2);
        assert!(LaneGraph::default().is_empty());
    }

    #[test]
    fn yaw_normalisation() {
        use std::f64::consts::PI;
        assert_eq!(Object::normalize_yaw(0.5), 0.5);
        assert!((Object::normalize_yaw(PI + 0.5) - 0.5).abs() < 1e-12);
        assert!((Object::normalize_yaw(-0.5) - (PI - 0.5)).abs() < 1e-12);
        assert_eq!(Object::normalize_yaw(-1e-17), 0.0);
        assert_eq!(Object::normalize_yaw(PI), 0.0);
        assert!(Object::normalize_yaw(f64::NAN).is_nan());
    }

    #[test]
    fn class_lists() {
        let p = ClassList::paper();
        assert_eq!(p.len(), 6);
        assert_eq!(p.index_of("pedestrian"), Some(3));
        assert_eq!(p.index_of("motorcycle"), Some(4));
        assert_eq!(p.index_of("bicycle"), Some(5));
        assert_eq!(p.index_of("trailer"), None);
        let r = ClassList::nuscenes_reference();
        assert_eq!(r.len(), 8);
        assert_eq!(r.names()[4], "construction_vehicle");
        assert_eq!(r.index_of("bicycle"), Some(7));
        assert!(ClassList::new(vec![]).is_ok_and(|c| c.is_empty()));
        let dup = ClassList::new(vec!["car".into(), "bus".into(), "car".into()]);
        assert_eq!(
            dup.map_err(|e| e.to_string()),
            Err("class 2: duplicate class name \"car\" (first at 0)".to_owned())
        );
        assert!(ClassList::new(vec![" car".into()]).is_err());
        assert!(ClassList::new(vec![String::new()]).is_err());
    }

    #[test]
    fn visibility_resolves_against_the_file() {
        let mut s = Scene::new("a");
        assert_eq!(s.visibility_path(Path::new("d/gt.jsonl")), None);
        s.visibility = Some("masks/a.png".into());
        assert_eq!(
            s.visibility_path(Path::new("d/gt.jsonl")),
            Some(PathBuf::from("d/masks/a.png"))
        );
        assert_eq!(
            s.visibility_path(Path::new("gt.jsonl")),
            Some(PathBuf::from("masks/a.png"))
        );
    }
}
