//! The field path at a position of a JSON text, for messages about JSON errors that
//! serde_json reports only with a line and a column (a wrong type, a truncated file):
//! `[3].timestamp`, `grid.rows`, `scene.lanes[0].points[1]`.

use std::io::{self, BufRead};

/// One open container while scanning.
enum Frame {
    Array(usize),
    /// The object's current key (`None` before the first one and after a comma).
    Object(Option<String>),
}

/// Formats the open containers (outermost first) as `a.b[2].c`.
fn render(stack: &[Frame]) -> String {
    let mut out = String::new();
    for f in stack {
        match f {
            Frame::Array(i) => {
                out.push('[');
                out.push_str(&i.to_string());
                out.push(']');
            }
            Frame::Object(Some(k)) => {
                if !out.is_empty() {
                    out.push('.');
                }
                out.push_str(k);
            }
            Frame::Object(None) => {}
        }
    }
    out
}

/// The path of the value being read at `line` and `column` (1-based, counted in bytes as
/// serde_json counts them) of the JSON text read from `reader`: the keys and array indices
/// of the containers open there, e.g. `[3].timestamp`. Empty at the top level. Only the
/// text up to that position is read, so it is cheap to call on the error of a big file.
///
/// # Errors
/// The reader's.
pub fn json_path_at(reader: impl BufRead, line: usize, column: usize) -> io::Result<String> {
    Ok(render(&frames_at(reader, line, column)?))
}

/// The path of a serde_json error in `text`, as [`json_path_at`] gives it, except for a
/// missing field: serde_json reports it at the end of its object, after the last key read,
/// so the path names the missing field in that object instead (`lanes.7.successors`, not
/// the object's last key).
pub fn json_error_path(text: &str, e: &serde_json::Error) -> String {
    // Reading from a slice cannot fail.
    let mut stack = frames_at(text.as_bytes(), e.line(), e.column()).unwrap_or_default();
    let message = e.to_string();
    let missing = message
        .strip_prefix("missing field `")
        .and_then(|rest| rest.split_once('`'))
        .map(|(field, _)| field.to_owned());
    if let (Some(field), Some(Frame::Object(key))) = (missing, stack.last_mut()) {
        *key = Some(field);
    }
    render(&stack)
}

/// The containers open at `line` and `column` of the text read from `reader`.
fn frames_at(mut reader: impl BufRead, line: usize, column: usize) -> io::Result<Vec<Frame>> {
    let mut stack: Vec<Frame> = Vec::new();
    // In a string: the key being read (`Some`) or a value string (`None`).
    let mut string: Option<Option<Vec<u8>>> = None;
    let mut escaped = false;
    let (mut at_line, mut at_col) = (1usize, 0usize);
    loop {
        let buf = reader.fill_buf()?;
        if buf.is_empty() {
            return Ok(stack);
        }
        let n = buf.len();
        for &b in buf {
            if b == b'\n' {
                at_line += 1;
                at_col = 0;
            } else {
                at_col += 1;
            }
            if at_line > line || (at_line == line && at_col >= column) {
                return Ok(stack);
            }
            if let Some(key) = &mut string {
                if escaped {
                    escaped = false;
                } else if b == b'\\' {
                    escaped = true;
                } else if b == b'"' {
                    if let (Some(k), Some(Frame::Object(slot))) = (key.take(), stack.last_mut()) {
                        *slot = Some(String::from_utf8_lossy(&k).into_owned());
                    }
                    string = None;
                    continue;
                }
                if let Some(k) = key {
                    k.push(b);
                }
                continue;
            }
            match b {
                b'"' => {
                    let is_key = matches!(stack.last(), Some(Frame::Object(None)));
                    string = Some(is_key.then(Vec::new));
                }
                b'{' => stack.push(Frame::Object(None)),
                b'[' => stack.push(Frame::Array(0)),
                b'}' | b']' => {
                    stack.pop();
                }
                b',' => match stack.last_mut() {
                    Some(Frame::Array(i)) => *i += 1,
                    Some(Frame::Object(k)) => *k = None,
                    None => {}
                },
                _ => {}
            }
        }
        reader.consume(n);
    }
}

/// [`json_path_at`] on text in memory.
pub fn json_path_at_str(text: &str, line: usize, column: usize) -> String {
    // Reading from a slice cannot fail.
    json_path_at(text.as_bytes(), line, column).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The path where serde_json reports the error of parsing `text` as `T`.
    fn at_error<T: serde::de::DeserializeOwned + std::fmt::Debug>(text: &str) -> String {
        let e = serde_json::from_str::<T>(text).expect_err("an error");
        json_path_at_str(text, e.line(), e.column())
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
        assert_eq!(at_error::<Vec<Rec>>(text), "[1].timestamp");
        let text = r#"[{"token": "a", "timestamp": 1, "size": [1, "x"]}]"#;
        assert_eq!(at_error::<Vec<Rec>>(text), "[0].size[1]");
    }

    #[test]
    fn a_missing_field_is_named_in_its_object() {
        let text = r#"{"a": {"x": {"token": "t", "size": [1]}}}"#;
        let e = serde_json::from_str::<
            std::collections::BTreeMap<String, std::collections::BTreeMap<String, Rec>>,
        >(text)
        .expect_err("no timestamp");
        assert_eq!(json_path_at_str(text, e.line(), e.column()), "a.x.size");
        assert_eq!(json_error_path(text, &e), "a.x.timestamp");
    }

    #[test]
    fn a_cut_file_names_the_open_containers() {
        let text = "{\"grid\": {\"rows\": 3, \"cols\":";
        assert_eq!(at_error::<serde_json::Value>(text), "grid.cols");
        assert_eq!(at_error::<serde_json::Value>("[1, 2, [3, "), "[2][1]");
        assert_eq!(at_error::<serde_json::Value>(""), "");
    }

    #[test]
    fn keys_after_a_comma_and_escapes_are_tracked() {
        let text = "{\"a\": {\"b\\\"c\": 1}, \"d\": [0, {\"e\": nul}]}";
        assert_eq!(at_error::<serde_json::Value>(text), "d[1].e");
        // Multi-line: the position is a line and a column.
        let text = "{\n  \"x\": 1,\n  \"y\": tru\n}";
        assert_eq!(at_error::<serde_json::Value>(text), "y");
    }
}
