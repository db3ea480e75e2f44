//! Writing scenes: the canonical JSON form and atomic JSON Lines files.

use std::collections::HashMap;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::Path;

use serde::ser::{Serialize, SerializeMap, SerializeSeq, Serializer};

use crate::error::SceneError;
use crate::types::{Centerline, Object, Scene};
use crate::validate::{Rules, check};

/// Canonical form: keys in the order of the format description, `lanes`, `edges` and
/// `objects` always present, `association`, `score`, `visibility` and `semantic` only when `Some`.
impl Serialize for Scene {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(None)?;
        m.serialize_entry("token", &self.token)?;
        m.serialize_entry("lanes", &self.lanes.lanes)?;
        m.serialize_entry("edges", &self.lanes.edges)?;
        if let Some(a) = &self.lanes.association {
            m.serialize_entry(
                "association",
                &Rows {
                    flat: a,
                    n: self.lanes.lanes.len(),
                },
            )?;
        }
        m.serialize_entry("objects", &self.objects)?;
        if let Some(v) = &self.visibility {
            m.serialize_entry("visibility", v)?;
        }
        if let Some(r) = &self.semantic {
            #[derive(serde::Serialize)]
            struct Semantic<'a> {
                path: &'a str,
                classes: &'a [String],
            }
            m.serialize_entry(
                "semantic",
                &Semantic {
                    path: &r.path,
                    classes: &r.classes,
                },
            )?;
        }
        m.end()
    }
}

/// A row-major matrix written as rows of `n`. A flat vector that is not `n` × `n`
/// (a hand-built graph) is written as rows of `n` with a short last row, or as one row
/// when `n` is 0, so that the reader reports the shape.
struct Rows<'a> {
    flat: &'a [f64],
    n: usize,
}

impl Serialize for Rows<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let width = if self.n == 0 {
            self.flat.len().max(1)
        } else {
            self.n
        };
        let mut seq = s.serialize_seq(None)?;
        for row in self.flat.chunks(width) {
            seq.serialize_element(row)?;
        }
        seq.end()
    }
}

impl Serialize for Centerline {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(None)?;
        m.serialize_entry("points", &self.points)?;
        if let Some(score) = self.score {
            m.serialize_entry("score", &score)?;
        }
        m.end()
    }
}

impl Serialize for Object {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(None)?;
        m.serialize_entry("class", &self.class)?;
        m.serialize_entry("center", &self.center)?;
        m.serialize_entry("length", &self.length)?;
        m.serialize_entry("width", &self.width)?;
        m.serialize_entry("yaw", &self.yaw)?;
        if let Some(score) = self.score {
            m.serialize_entry("score", &score)?;
        }
        m.end()
    }
}

/// The canonical JSON form of a scene (the `Serialize` impl): `None` fields omitted,
/// the association as N rows. Numbers are written in shortest round-trip form, so
/// reading the value back gives the same `f64`s; a non-finite number becomes `null`
/// (JSON has no NaN), which is why [`write_scenes`] refuses such scenes.
///
/// A `serde_json::Value` map orders its keys itself (alphabetically, unless serde_json's
/// `preserve_order` feature is on); files written by [`write_scenes`] and
/// `serde_json::to_string(&scene)` keep the canonical order `token, lanes, edges,
/// association, objects, visibility`.
pub fn to_json_value(scene: &Scene) -> serde_json::Value {
    // Serialising into a Value cannot fail for these types: keys are strings and
    // non-finite floats map to null.
    serde_json::to_value(scene).unwrap_or(serde_json::Value::Null)
}

/// Writes `scenes` as JSON Lines (one canonical scene per line), atomically.
///
/// Every scene is checked first against the rules that do not depend on the file kind or
/// the class list (finite numbers, lane shapes, edges, association shape and range,
/// box sizes, yaw range, scores, non-empty unique tokens): a file written here reads back
/// with [`crate::read_scenes`] given a class list that holds its classes. Nothing is
/// written when a scene fails ([`SceneError::Unwritable`]).
///
/// The data go to a temporary file in the target's directory, are flushed and synced to
/// disk, and the temporary file is then renamed over `path`: a reader sees the old file
/// or the whole new one, never a part, and a failed write leaves no temporary file.
pub fn write_scenes(path: &Path, scenes: &[Scene]) -> Result<(), SceneError> {
    let mut tokens: HashMap<&str, usize> = HashMap::with_capacity(scenes.len());
    for (index, scene) in scenes.iter().enumerate() {
        let unwritable = |violation| SceneError::Unwritable {
            path: path.to_path_buf(),
            index,
            token: scene.token.clone(),
            violation,
        };
        let rules = Rules {
            kind: None,
            classes: None,
        };
        check(scene, rules, &mut Vec::new()).map_err(unwritable)?;
        if let Some(first) = tokens.insert(&scene.token, index) {
            return Err(unwritable(crate::error::Violation::new(
                "token",
                format!("duplicate token {:?} (first in scene {first})", scene.token),
            )));
        }
    }
    write_atomic(path, |w| {
        for scene in scenes {
            serde_json::to_writer(&mut *w, scene).map_err(io::Error::other)?;
            w.write_all(b"\n")?;
        }
        Ok(())
    })
}

/// Writes `bytes` to `path` atomically (see [`write_atomic`]): every file bevgraph writes
/// goes through here or through [`write_atomic`].
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<(), SceneError> {
    write_atomic(path, |w| w.write_all(bytes))
}

/// Writes a file atomically: `fill` writes the content into a temporary file beside
/// `path`, which is synced and renamed over `path` only when `fill` succeeded. A reader sees
/// the old file or the whole new one; a failure (or a kill) leaves the old file untouched.
pub fn write_atomic(
    path: &Path,
    fill: impl FnOnce(&mut BufWriter<&File>) -> io::Result<()>,
) -> Result<(), SceneError> {
    let fail = |error| SceneError::Write {
        path: path.to_path_buf(),
        error,
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
    let prefix = format!(".{}.", name.as_deref().unwrap_or("scenes"));
    let mut builder = tempfile::Builder::new();
    builder.prefix(&prefix).suffix(".tmp");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        // Like a plain create: rw-r--r-- less the umask (tempfile's default is rw-------).
        builder.permissions(std::fs::Permissions::from_mode(0o644));
    }
    // Dropping `tmp` on any early return deletes the temporary file.
    let tmp = builder.tempfile_in(dir).map_err(fail)?;
    {
        let mut w = BufWriter::new(tmp.as_file());
        fill(&mut w).map_err(fail)?;
        w.flush().map_err(fail)?;
    }
    tmp.as_file().sync_all().map_err(fail)?;
    tmp.persist(path).map_err(|e| fail(e.error))?;
    // Make the rename itself durable. Not every platform can sync a directory; the data
    // are safe either way, so a failure here is not an error.
    #[cfg(unix)]
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn canonical_form() {
        let mut s = Scene::new("abc");
        s.lanes.lanes = vec![
            Centerline {
                points: vec![[-1.8, 2.0], [-1.5, 41.0]],
                score: Some(0.91),
            },
            Centerline {
                points: vec![[0.0, 2.0], [0.5, 41.0]],
                score: None,
            },
        ];
        s.lanes.edges = vec![[0, 1]];
        s.lanes.association = Some(vec![0.02, 0.88, 0.01, 0.03]);
        s.objects = vec![Object {
            class: "car".into(),
            center: [3.5, 14.0],
            length: 4.6,
            width: 1.9,
            yaw: 1.52,
            score: None,
        }];
        let value = to_json_value(&s);
        assert_eq!(value["association"][0][1], 0.88);
        assert_eq!(value["lanes"][1].get("score"), None);
        assert_eq!(
            serde_json::to_string(&s).unwrap_or_default(),
            r#"{"token":"abc","lanes":[{"points":[[-1.8,2.0],[-1.5,41.0]],"score":0.91},{"points":[[0.0,2.0],[0.5,41.0]]}],"edges":[[0,1]],"association":[[0.02,0.88],[0.01,0.03]],"objects":[{"class":"car","center":[3.5,14.0],"length":4.6,"width":1.9,"yaw":1.52}]}"#
        );
        let empty = Scene::new("e");
        assert_eq!(
            serde_json::to_string(&empty).unwrap_or_default(),
            r#"{"token":"e","lanes":[],"edges":[],"objects":[]}"#
        );
        assert_eq!(
            to_json_value(&empty).to_string(),
            r#"{"edges":[],"lanes":[],"objects":[],"token":"e"}"#
        );
    }

    #[test]
    fn a_write_failing_half_way_keeps_the_old_file() {
        let dir = tempfile::tempdir().map_err(|e| e.to_string());
        let Ok(dir) = dir else { return };
        let path = dir.path().join("s.jsonl");
        let ok = write_atomic(&path, |w| w.write_all(b"old\n"));
        assert!(ok.is_ok());
        let r = write_atomic(&path, |w| {
            w.write_all(&[b'x'; 100_000])?;
            Err(io::Error::other("disk full"))
        });
        let msg = r.map_err(|e| e.to_string()).err().unwrap_or_default();
        assert!(msg.ends_with("s.jsonl: cannot write: disk full"), "{msg}");
        assert_eq!(std::fs::read(&path).unwrap_or_default(), b"old\n");
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .map(|d| d.filter_map(|e| e.ok()).map(|e| e.file_name()).collect())
            .unwrap_or_default();
        assert_eq!(names, vec![std::ffi::OsString::from("s.jsonl")]);
    }

    #[test]
    fn ill_sized_association_is_written_as_is() {
        let mut s = Scene::new("x");
        s.lanes.association = Some(vec![0.5, 0.5]);
        assert_eq!(to_json_value(&s)["association"].to_string(), "[[0.5,0.5]]");
    }
}
