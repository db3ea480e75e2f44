//! Helpers shared by the integration tests.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

use scene::{ClassList, ReadOptions, ReadOutcome, SceneError, SceneKind, read_scenes};

/// A temporary directory holding test files.
pub struct Files {
    pub dir: tempfile::TempDir,
}

impl Files {
    pub fn new() -> Self {
        Files {
            dir: tempfile::tempdir().expect("a temporary directory"),
        }
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    /// Writes `content` to `name` and returns its path.
    pub fn write(&self, name: &str, content: impl AsRef<[u8]>) -> PathBuf {
        let p = self.path(name);
        std::fs::write(&p, content).expect("write a test file");
        p
    }

    /// Reads `name` with the paper's classes.
    pub fn read(&self, name: &str, kind: SceneKind) -> Result<ReadOutcome, SceneError> {
        let classes = ClassList::paper();
        read_scenes(
            &self.path(name),
            &ReadOptions {
                kind,
                classes: &classes,
            },
        )
    }

    /// A message with the temporary directory removed, so that it starts with the file name.
    pub fn strip(&self, message: &str) -> String {
        let prefix = format!("{}/", self.dir.path().display());
        message.replace(&prefix, "")
    }

    /// Writes `content` to `name`, reads it, and returns the error message (directory
    /// stripped); panics when reading succeeds.
    pub fn error(&self, name: &str, kind: SceneKind, content: &str) -> String {
        self.write(name, content);
        match self.read(name, kind) {
            Ok(o) => panic!("{name} should not read, got {} scenes", o.scenes.len()),
            Err(e) => self.strip(&e.to_string()),
        }
    }

    /// Writes, reads (must succeed) and returns the outcome with warnings stripped.
    pub fn ok(&self, name: &str, kind: SceneKind, content: &str) -> ReadOutcome {
        self.write(name, content);
        match self.read(name, kind) {
            Ok(mut o) => {
                o.warnings = o.warnings.iter().map(|w| self.strip(w)).collect();
                o
            }
            Err(e) => panic!("{name} should read: {e}"),
        }
    }

    /// The names of the files in the directory.
    pub fn listing(&self) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(self.dir.path())
            .expect("list the directory")
            .map(|e| {
                e.expect("an entry")
                    .file_name()
                    .to_string_lossy()
                    .into_owned()
            })
            .collect();
        names.sort();
        names
    }
}

/// A valid lane with `n` control points.
pub fn lane(n: usize) -> String {
    let pts: Vec<String> = (0..n).map(|k| format!("[0.5, {}]", 1 + 10 * k)).collect();
    format!("{{\"points\": [{}]}}", pts.join(", "))
}

/// A valid ground-truth object.
pub const CAR: &str =
    r#"{"class": "car", "center": [3.5, 14.0], "length": 4.6, "width": 1.9, "yaw": 1.52}"#;

pub fn path_of(p: &Path) -> String {
    p.display().to_string()
}
