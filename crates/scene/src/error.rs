//! Errors: every message names the file, the line, the field and what was expected.

use std::fmt;
use std::io;
use std::path::PathBuf;

/// A place in a scene file: path, 1-based line, and where known the 1-based column (in
/// bytes) and the index of the scene in a JSON array file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Location {
    /// The file, as given to the reader.
    pub path: PathBuf,
    /// 1-based line.
    pub line: usize,
    /// 1-based byte column, where the JSON parser knows it.
    pub column: Option<usize>,
    /// Index of the scene in a JSON array file (`None` in JSON Lines and single-scene files).
    pub element: Option<usize>,
}

impl fmt::Display for Location {
    /// `path:line` or `path:line:column`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}", self.path.display(), self.line)?;
        if let Some(c) = self.column {
            write!(f, ":{c}")?;
        }
        Ok(())
    }
}

/// A broken rule in one scene, independent of any file: the field as a path
/// (`lanes[3].points[1]`, `objects[0].yaw`, empty for the whole scene) and what was
/// expected.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Violation {
    /// Path of the offending field inside the scene; empty for the scene itself.
    pub field: String,
    /// What was expected and what was found.
    pub message: String,
}

impl Violation {
    pub(crate) fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Violation {
            field: field.into(),
            message: message.into(),
        }
    }
}

impl fmt::Display for Violation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.field.is_empty() {
            f.write_str(&self.message)
        } else {
            write!(f, "{}: {}", self.field, self.message)
        }
    }
}

impl std::error::Error for Violation {}

/// The field path as shown in messages: in a JSON array file it starts with the scene's
/// index, `[3].lanes[0].points`.
pub(crate) fn qualified_field(element: Option<usize>, field: &str) -> String {
    match (element, field.is_empty()) {
        (None, _) => field.to_owned(),
        (Some(k), true) => format!("[{k}]"),
        (Some(k), false) if field.starts_with('[') => format!("[{k}]{field}"),
        (Some(k), false) => format!("[{k}].{field}"),
    }
}

fn located(location: &Location, field: &str, message: &str) -> String {
    let field = qualified_field(location.element, field);
    if field.is_empty() {
        format!("{location}: {message}")
    } else {
        format!("{location}: {field}: {message}")
    }
}

/// Everything that can go wrong reading or writing scene files.
///
/// The `Display` form is the message for the user, in the style of a compiler:
///
/// ```text
/// gt.jsonl:17:45: lanes[2].points[1][0]: expected a finite number, found NaN (NaN and Infinity are not valid JSON)
/// pred.jsonl:3: edges[4]: lane index 7 out of range (the scene has 5 lanes)
/// scenes.json:12: [3].objects[0].yaw: expected radians in [0, pi), found 3.5
/// ```
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SceneError {
    /// The file could not be opened or read.
    #[error("{}: cannot read: {error}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The operating system's error (part of the message, so not a `source`).
        error: io::Error,
    },
    /// The file could not be written (nothing was replaced).
    #[error("{}: cannot write: {error}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The operating system's error (part of the message, so not a `source`).
        error: io::Error,
    },
    /// The file is not UTF-8 text.
    #[error("{location}: invalid UTF-8 (scene files are UTF-8 text)")]
    Utf8 {
        /// Where the first invalid byte is.
        location: Location,
    },
    /// Malformed JSON, a value of the wrong type, or a value that breaks a rule.
    #[error("{}", located(location, field, message))]
    Invalid {
        /// Where: the JSON parser's line and column for syntax and type errors, the scene's
        /// first line for rules checked after parsing.
        location: Location,
        /// Path of the field inside the scene, e.g. `lanes[2].points[1][0]`; empty when
        /// the problem is the scene (or the file) itself.
        field: String,
        /// What was expected and what was found.
        message: String,
    },
    /// A scene handed to the writer breaks a rule; nothing was written.
    #[error("{}: scene {index} (token {token:?}): {violation}; nothing written", path.display())]
    Unwritable {
        /// The file that was to be written.
        path: PathBuf,
        /// Index of the scene in the slice given to the writer.
        index: usize,
        /// Its token.
        token: String,
        /// The broken rule.
        violation: Violation,
    },
}

impl SceneError {
    /// The location in the input file, for errors that have one.
    pub fn location(&self) -> Option<&Location> {
        match self {
            SceneError::Utf8 { location } | SceneError::Invalid { location, .. } => Some(location),
            _ => None,
        }
    }
}

/// Shows an `f64` the way messages quote numbers: shortest round-trip form, exponent for
/// very large or small magnitudes, and NaN / Infinity / -Infinity as JSON people write them.
pub(crate) fn num(x: f64) -> String {
    if x.is_nan() {
        "NaN".to_owned()
    } else if x.is_infinite() {
        if x > 0.0 { "Infinity" } else { "-Infinity" }.to_owned()
    } else {
        format!("{x:?}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn display_forms() {
        let loc = Location {
            path: "gt.jsonl".into(),
            line: 17,
            column: Some(45),
            element: None,
        };
        let e = SceneError::Invalid {
            location: loc.clone(),
            field: "lanes[2].points[1][0]".into(),
            message: "expected a finite number, found NaN".into(),
        };
        assert_eq!(
            e.to_string(),
            "gt.jsonl:17:45: lanes[2].points[1][0]: expected a finite number, found NaN"
        );
        assert_eq!(e.location(), Some(&loc));
        let e = SceneError::Invalid {
            location: Location {
                path: "s.json".into(),
                line: 3,
                column: None,
                element: Some(2),
            },
            field: String::new(),
            message: "m".into(),
        };
        assert_eq!(e.to_string(), "s.json:3: [2]: m");
        assert_eq!(qualified_field(Some(1), "lanes[0]"), "[1].lanes[0]");
        assert_eq!(qualified_field(Some(1), "[0]"), "[1][0]");
    }

    #[test]
    fn numbers_are_quoted_readably() {
        assert_eq!(num(3.5), "3.5");
        assert_eq!(num(3.0), "3.0");
        assert_eq!(num(1e300), "1e300");
        assert_eq!(num(f64::NAN), "NaN");
        assert_eq!(num(f64::NEG_INFINITY), "-Infinity");
    }
}
