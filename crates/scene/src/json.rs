//! JSON reading with the field path of an error (`[3].timestamp`, `grid.rows`,
//! `scene.lanes[0].points[1]`): serde_json deserialises, `serde_path_to_error` tracks where
//! it is, so a wrong type, a missing field or a truncated file is reported with its line,
//! its column and its field.

use std::fmt;

use serde::de::{DeserializeOwned, DeserializeSeed};
use serde_path_to_error::{Path, Segment, Track};

/// A JSON error: where serde_json stopped and why.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct JsonError {
    /// 1-based line (0 when serde_json gives none, e.g. an I/O error).
    pub line: usize,
    /// 1-based column in bytes (0 when none).
    pub column: usize,
    /// The field path, `a.b[2].c` (empty at the top level; a missing field is named in its
    /// object; a cut text names the value it ends in).
    pub field: String,
    /// serde_json's message without its " at line L column C".
    pub message: String,
    /// The text is not JSON (a syntax error, or it ends early), rather than JSON holding a
    /// value of the wrong type or range.
    pub syntax: bool,
}

impl JsonError {
    /// From serde_json's error `e` met at `path`.
    pub fn new(e: &serde_json::Error, path: &Path) -> Self {
        let full = e.to_string();
        let suffix = format!(" at line {} column {}", e.line(), e.column());
        let message = full
            .strip_suffix(&suffix)
            .map_or(full.clone(), str::to_owned);
        JsonError {
            line: e.line(),
            column: e.column(),
            field: field_path(path, &message),
            message,
            syntax: matches!(
                e.classify(),
                serde_json::error::Category::Syntax | serde_json::error::Category::Eof
            ),
        }
    }

    /// serde_json's message with its position, as serde_json prints it.
    pub fn with_position(&self) -> String {
        if self.line == 0 {
            self.message.clone()
        } else {
            format!(
                "{} at line {} column {}",
                self.message, self.line, self.column
            )
        }
    }
}

impl fmt::Display for JsonError {
    /// `line 8, column 2, field `transformer`: EOF while parsing a value`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "line {}, column {}", self.line, self.column)?;
        if !self.field.is_empty() {
            write!(f, ", field `{}`", self.field)?;
        }
        write!(f, ": {}", self.message)
    }
}

impl std::error::Error for JsonError {}

/// `path` as `a.b[2].c` (empty at the top level). serde reports a missing field at the
/// end of its object, so for the message "missing field `x`" the path names `x` in that
/// object (`lanes[7].successors`). A text that ends early names the value it ends in (the
/// array or object cut, not an element after its last).
fn field_path(path: &Path, message: &str) -> String {
    let mut out = String::new();
    let key = |out: &mut String, k: &str| {
        if !out.is_empty() {
            out.push('.');
        }
        out.push_str(k);
    };
    for segment in path {
        match segment {
            Segment::Seq { index } => {
                out.push('[');
                out.push_str(&index.to_string());
                out.push(']');
            }
            Segment::Map { key: k } => key(&mut out, k),
            Segment::Enum { variant } => key(&mut out, variant),
            // A key not read yet (the text ends before it).
            Segment::Unknown => {}
        }
    }
    if let Some((missing, _)) = message
        .strip_prefix("missing field `")
        .and_then(|rest| rest.split_once('`'))
    {
        key(&mut out, missing);
    }
    out
}

/// Deserialises `seed` from `de`, tracking the path for an error; `de.end()` is checked
/// (trailing characters are an error). Tracking costs time (1.3 to 1.8 times serde_json's
/// own on a table of records): the readers below parse without it and track only to
/// explain an error.
///
/// # Errors
/// The [`JsonError`] of the first problem.
fn deserialize_seed_tracked<'de, R, S>(
    mut de: serde_json::Deserializer<R>,
    seed: S,
) -> Result<S::Value, JsonError>
where
    R: serde_json::de::Read<'de>,
    S: DeserializeSeed<'de>,
{
    let mut track = Track::new();
    let value = seed
        .deserialize(serde_path_to_error::Deserializer::new(&mut de, &mut track))
        .map_err(|e| JsonError::new(&e, &track.path()))?;
    de.end()
        .map_err(|e| JsonError::new(&e, &Track::new().path()))?;
    Ok(value)
}

/// Deserialises `seed` from `de` without tracking (checking `de.end()`).
fn deserialize_seed_plain<'de, R, S>(
    mut de: serde_json::Deserializer<R>,
    seed: S,
) -> Result<S::Value, serde_json::Error>
where
    R: serde_json::de::Read<'de>,
    S: DeserializeSeed<'de>,
{
    let value = seed.deserialize(&mut de)?;
    de.end()?;
    Ok(value)
}

/// The error of a parse that failed without tracking: the tracked parse of the same input
/// (`retry`) finds its field; should that one not fail, the first error without a field.
fn explain<V>(
    first: &serde_json::Error,
    retry: impl FnOnce() -> Result<V, JsonError>,
) -> JsonError {
    match retry() {
        Err(e) => e,
        Ok(_) => JsonError::new(first, &Track::new().path()),
    }
}

/// `T` from JSON text.
///
/// # Errors
/// The [`JsonError`] of the first problem.
pub fn from_str<T: DeserializeOwned>(text: &str) -> Result<T, JsonError> {
    let seed = std::marker::PhantomData::<T>;
    deserialize_seed_plain(serde_json::Deserializer::from_str(text), seed).map_err(|e| {
        explain(&e, || {
            deserialize_seed_tracked(serde_json::Deserializer::from_str(text), seed)
        })
    })
}

/// A file's JSON through `make_seed` (called once, and again to explain an error: the file
/// is then read a second time with the path tracked). `Ok(Err(..))` is a JSON error;
/// `Err(..)` the file could not be opened.
///
/// # Errors
/// The open error of the file.
pub fn seed_from_file<S, V>(
    path: &std::path::Path,
    mut make_seed: impl FnMut() -> S,
) -> std::io::Result<Result<V, JsonError>>
where
    S: for<'de> DeserializeSeed<'de, Value = V>,
{
    let reader = || -> std::io::Result<_> {
        let file = std::fs::File::open(path)?;
        Ok(serde_json::Deserializer::from_reader(
            std::io::BufReader::with_capacity(1 << 20, file),
        ))
    };
    let first = match deserialize_seed_plain(reader()?, make_seed()) {
        Ok(v) => return Ok(Ok(v)),
        Err(e) => e,
    };
    Ok(Err(explain(&first, || match reader() {
        Ok(de) => deserialize_seed_tracked(de, make_seed()),
        // The file went away between the reads: the first error, without its field.
        Err(_) => Err(JsonError::new(&first, &Track::new().path())),
    })))
}

/// `T` from a JSON file ([`seed_from_file`]).
///
/// # Errors
/// The open error of the file.
pub fn from_file<T: DeserializeOwned>(
    path: &std::path::Path,
) -> std::io::Result<Result<T, JsonError>> {
    seed_from_file(path, || std::marker::PhantomData::<T>)
}

/// `T` from a JSON `value`, and the keys of `value` that `T` does not read, as dotted paths
/// under `prefix` (`matcher.cost_klass`; `serde_ignored` finds them, so a key under a
/// setting whose default is absent is found too). The keys are reported even when the
/// value does not deserialise (a misspelt key often explains the error).
pub fn from_value_reporting_unknown<T: DeserializeOwned>(
    value: serde_json::Value,
    prefix: &str,
) -> (Result<T, serde_json::Error>, Vec<String>) {
    let mut unknown = Vec::new();
    let result = serde_ignored::deserialize(value, |path| {
        let mut out = prefix.to_owned();
        render_ignored(&path, &mut out);
        unknown.push(out);
    });
    (result, unknown)
}

/// `T` from JSON bytes with both: the field path of an error ([`JsonError`]) and the keys
/// `T` does not read ([`from_value_reporting_unknown`]'s). For small files (a config):
/// the path is tracked on every read.
pub fn from_slice_reporting_unknown<T: DeserializeOwned>(
    bytes: &[u8],
    prefix: &str,
) -> (Result<T, JsonError>, Vec<String>) {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let mut track = Track::new();
    let mut unknown = Vec::new();
    let result = serde_ignored::deserialize(
        serde_path_to_error::Deserializer::new(&mut de, &mut track),
        |path| {
            let mut out = prefix.to_owned();
            render_ignored(&path, &mut out);
            unknown.push(out);
        },
    )
    .map_err(|e| JsonError::new(&e, &track.path()))
    .and_then(|v| {
        de.end()
            .map_err(|e| JsonError::new(&e, &Track::new().path()))?;
        Ok(v)
    });
    (result, unknown)
}

/// Appends `path` to `out` as `.a.b[2]` (no leading dot on an empty `out`).
fn render_ignored(path: &serde_ignored::Path<'_>, out: &mut String) {
    use serde_ignored::Path as P;
    match path {
        P::Root => {}
        P::Seq { parent, index } => {
            render_ignored(parent, out);
            out.push_str(&format!("[{index}]"));
        }
        P::Map { parent, key } => {
            render_ignored(parent, out);
            if !out.is_empty() {
                out.push('.');
            }
            out.push_str(key);
        }
        P::Some { parent } | P::NewtypeStruct { parent } | P::NewtypeVariant { parent } => {
            render_ignored(parent, out);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field_of<T: DeserializeOwned + fmt::Debug>(text: &str) -> String {
        from_str::<T>(text).expect_err("an error").field
    }

    #[derive(Debug, serde::Deserialize)]
    #[allow(dead_code)]
    struct Rec {
        token: String,
        timestamp: i64,
        size: Vec<f64>,
    }

    #[test]
    fn a_wrong_type_is_found_in_its_record_and_field() {
        let text = "[\n {\"token\": \"a\", \"timestamp\": 1, \"size\": [1, 2]},\n \
                    {\"token\": \"b,\\\"]}\", \"timestamp\": \"soon\", \"size\": []}\n]";
        let e = from_str::<Vec<Rec>>(text).expect_err("a string timestamp");
        assert_eq!(e.field, "[1].timestamp");
        assert_eq!(e.line, 3);
        assert!(
            e.message.starts_with("invalid type: string \"soon\""),
            "{}",
            e.message
        );
        assert!(!e.message.contains(" at line "), "{}", e.message);
        let text = r#"[{"token": "a", "timestamp": 1, "size": [1, "x"]}]"#;
        assert_eq!(field_of::<Vec<Rec>>(text), "[0].size[1]");
    }

    #[test]
    fn a_missing_field_is_named_in_its_object() {
        let text = r#"{"a": {"x": {"token": "t", "size": [1]}}}"#;
        type Nested = std::collections::BTreeMap<String, std::collections::BTreeMap<String, Rec>>;
        let e = from_str::<Nested>(text).expect_err("no timestamp");
        assert_eq!(e.field, "a.x.timestamp");
        assert_eq!(e.message, "missing field `timestamp`");
    }

    #[test]
    fn unknown_keys_are_reported_with_their_paths() {
        #[derive(Debug, serde::Deserialize)]
        #[allow(dead_code)]
        struct Inner {
            rows: u32,
        }
        #[derive(Debug, serde::Deserialize)]
        #[allow(dead_code)]
        struct Outer {
            grid: Option<Inner>,
            list: Vec<Inner>,
        }
        let v = serde_json::json!({
            "grid": {"rows": 3, "colz": 4},
            "list": [{"rows": 1}, {"rows": 2, "x": 0}],
            "extra": true
        });
        let (r, unknown) = from_value_reporting_unknown::<Outer>(v, "t");
        assert!(r.is_ok());
        assert_eq!(unknown, ["t.extra", "t.grid.colz", "t.list[1].x"]);
        // Reported even when the value does not deserialise.
        let v = serde_json::json!({"gird": {"rows": 3}, "list": 5});
        let (r, unknown) = from_value_reporting_unknown::<Outer>(v, "");
        assert!(r.is_err());
        assert_eq!(unknown, ["gird"]);
        // From text, with the error's field path too.
        let text = br#"{"grid": {"rows": 3, "colz": 4}, "list": [{"rows": "two"}]}"#;
        let (r, unknown) = from_slice_reporting_unknown::<Outer>(text, "");
        assert_eq!(unknown, ["grid.colz"]);
        let e = r.expect_err("a string");
        assert_eq!(e.field, "list[0].rows");
        let (r, unknown) = from_slice_reporting_unknown::<Outer>(br#"{"list": []} x"#, "");
        assert!(unknown.is_empty());
        assert_eq!(r.expect_err("trailing").message, "trailing characters");
    }

    #[test]
    fn a_cut_file_names_the_open_containers() {
        let text = "{\"grid\": {\"rows\": 3, \"cols\":";
        assert_eq!(field_of::<serde_json::Value>(text), "grid.cols");
        assert_eq!(
            field_of::<serde_json::Value>("{\"grid\": {\"rows\": 3, "),
            "grid"
        );
        assert_eq!(field_of::<serde_json::Value>("[1, 2, [3, "), "[2]");
        assert_eq!(field_of::<serde_json::Value>("[1, 2, [3, tru"), "[2][1]");
        assert_eq!(field_of::<serde_json::Value>(""), "");
    }

    #[test]
    fn keys_with_escapes_and_positions() {
        let text = "{\"a\": {\"b\\\"c\": 1}, \"d\": [0, {\"e\": nul}]}";
        assert_eq!(field_of::<serde_json::Value>(text), "d[1].e");
        let text = "{\n  \"x\": 1,\n  \"y\": tru\n}";
        let e = from_str::<serde_json::Value>(text).expect_err("tru");
        assert_eq!(e.field, "y");
        assert_eq!(
            e.to_string(),
            format!(
                "line {}, column {}, field `y`: {}",
                e.line, e.column, e.message
            )
        );
        assert_eq!(
            e.with_position(),
            format!("{} at line {} column {}", e.message, e.line, e.column)
        );
        // Trailing characters after the value.
        let e = from_str::<serde_json::Value>("{} x").expect_err("trailing");
        assert_eq!(e.message, "trailing characters");
        // From a file, the same.
        let dir = tempfile::tempdir().expect("temp dir");
        let file = dir.path().join("t.json");
        std::fs::write(&file, b"[{\"token\": 1}]").expect("write");
        let e = from_file::<Vec<Rec>>(&file)
            .expect("opens")
            .expect_err("number token");
        assert_eq!(e.field, "[0].token");
        assert!(from_file::<Vec<Rec>>(&dir.path().join("absent.json")).is_err());
    }
}
