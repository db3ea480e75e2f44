//! The bevgraph scene: what one front-camera image is turned into, and the one contract
//! shared by data preparation, post-processing, evaluation and visualisation.
//!
//! A [`Scene`] is a directed [`LaneGraph`] (lane centerlines as Bezier control points,
//! edges "lane j starts where lane i ends", and for predictions an N × N association
//! probability matrix) plus the traffic [`Object`]s on the ground plane (class, centre,
//! length, width, heading). Everything is in metres in the camera-aligned bird's-eye-view
//! frame: x to the right, z forward (docs/protocol.md §1); the conversion to the network's
//! normalised coordinates lives elsewhere (`geom`).
//!
//! This crate owns the JSON format (docs/formats.md §1): [`read_scenes`] reads JSON
//! Lines, a single scene, or a JSON array of scenes, detected by content, and validates
//! every scene for its [`SceneKind`]; its errors name the file, the line, the field and
//! what was expected, e.g.
//! `pred.jsonl:3: edges[4]: lane index 7 out of range (the scene has 5 lanes)`.
//! [`write_scenes`] writes canonical JSON Lines atomically. [`merge_junctions`] moves
//! the end points of connected lanes onto shared junction points, for pictures.
//!
//! The object classes are data ([`ClassList`]), not code.
//!
//! A prediction may carry the refinement net's semantic map ([`semantic`]): per-class
//! probabilities on the 196 x 200 grid in a 16-bit grey PNG beside the file, referenced as
//! `"semantic": {"path": "pred.semantic/TOKEN.png", "classes": ["car", ...]}` (the path
//! relative to the scene file, one stacked plane per class in that order). The reader
//! checks the reference and the PNG's header; [`SemanticMap::read`] decodes it.
//!
//! ```
//! use scene::{ClassList, ReadOptions, read_scenes, write_scenes, merge_junctions};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let dir = tempfile::tempdir()?;
//! let path = dir.path().join("pred.jsonl");
//! std::fs::write(&path, concat!(
//!     r#"{"token": "a", "lanes": [{"points": [[0, 1], [0, 10], [0, 20]], "score": 0.9},"#,
//!     r#" {"points": [[0.4, 21], [1, 30], [2, 40]], "score": 0.8}],"#,
//!     r#" "association": [[0.01, 0.93], [0.02, 0.04]],"#,
//!     r#" "objects": [{"class": "car", "center": [3.5, 14], "length": 4.6, "width": 1.9, "yaw": 1.52, "score": 0.7}]}"#,
//!     "\n",
//! ))?;
//!
//! let classes = ClassList::paper();
//! let read = read_scenes(&path, &ReadOptions::prediction(&classes))?;
//! assert!(read.warnings.is_empty());
//! let scene = &read.scenes[0];
//! assert_eq!(scene.lanes.len(), 2);
//! assert_eq!(scene.lanes.association_or_edges()[1], 0.93); // from lane 0 to lane 1
//!
//! // For display: lane 0's end and lane 1's start meet at their mean.
//! let merged = merge_junctions(&scene.lanes, 0.5);
//! assert_eq!(merged[0].points[2], [0.2, 20.5]);
//! assert_eq!(merged[1].points[0], [0.2, 20.5]);
//!
//! // Errors say where and what.
//! std::fs::write(&path, r#"{"token": "b", "edges": [[0, 1]]}"#)?;
//! let err = read_scenes(&path, &ReadOptions::prediction(&classes)).err().ok_or("no error")?;
//! assert!(err.to_string().ends_with(
//!     "pred.jsonl:1: edges[0]: lane index 0 out of range (the scene has 0 lanes)"));
//!
//! // Writing is atomic and canonical; reading it back gives the same scenes.
//! write_scenes(&path, &read.scenes)?;
//! assert_eq!(read_scenes(&path, &ReadOptions::prediction(&classes))?.scenes, read.scenes);
//! # Ok(())
//! # }
//! ```

mod de;
mod error;
pub mod json;
mod merge;
mod read;
pub mod semantic;
mod types;
mod validate;
mod write;

pub use de::MAX_LANES;
pub use error::{Location, SceneError, Violation};
pub use json::JsonError;
pub use merge::{junctions, merge_junctions};
pub use read::{
    ReadOptions, ReadOutcome, STREAM_BATCH_BYTES, SceneBatches, SceneKind, Source, parse_scene,
    read_scenes, read_scenes_from_str, stream_scenes,
};
pub use semantic::{SemanticMap, SemanticRef};
pub use types::{Centerline, ClassList, ClassListError, LaneGraph, Object, Scene};
pub use validate::validate;
pub use write::{to_json_value, write_atomic, write_bytes_atomic, write_scenes};
