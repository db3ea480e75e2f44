//! Reading scene files: format detection, parsing, validation, warnings.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde::de::DeserializeSeed;

use crate::de::{Ctx, SceneSeed, UnknownField};
use crate::error::{Location, SceneError, Violation};
use crate::types::{ClassList, Scene};
use crate::validate::{Note, NoteKind, Rules, check, dedup_edges};

/// Whether a file holds ground truth or predictions: the rules differ.
///
/// Ground truth has no scores and no association, and unknown fields or duplicate edges
/// are errors. Predictions may carry scores and an association; unknown fields and
/// duplicate edges are warnings (the fields ignored, the repeated edges dropped), and a
/// `visibility` field is ignored with a warning.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SceneKind {
    /// Labels: exact, complete, no scores.
    GroundTruth,
    /// Model output: scores and association probabilities allowed.
    Prediction,
}

/// How to read a scene file.
#[derive(Clone, Copy, Debug)]
pub struct ReadOptions<'a> {
    /// Ground truth or predictions.
    pub kind: SceneKind,
    /// The object classes that may appear.
    pub classes: &'a ClassList,
}

impl<'a> ReadOptions<'a> {
    /// Options for a ground-truth file.
    pub fn ground_truth(classes: &'a ClassList) -> Self {
        ReadOptions {
            kind: SceneKind::GroundTruth,
            classes,
        }
    }

    /// Options for a prediction file.
    pub fn prediction(classes: &'a ClassList) -> Self {
        ReadOptions {
            kind: SceneKind::Prediction,
            classes,
        }
    }
}

/// What [`read_scenes`] returns: the scenes in file order and the warnings.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReadOutcome {
    /// The scenes, in file order.
    pub scenes: Vec<Scene>,
    /// Warnings (predictions only), each naming the first file line where it applies and
    /// how often it occurred: one per distinct unknown field (e.g. `lanes[].conf`), one
    /// for duplicate edges, one for `visibility` fields.
    pub warnings: Vec<String>,
    /// For each scene, the 1-based file line on which it starts (for later messages about
    /// a scene, e.g. a prediction whose token the ground truth does not have).
    pub lines: Vec<usize>,
}

/// Where a piece of text comes from, for error messages.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Source {
    /// The file.
    pub path: PathBuf,
    /// 1-based line on which the text starts.
    pub line: usize,
    /// 1-based byte column at which the text starts on that line (1 for a whole line).
    pub column: usize,
    /// Index of the scene in a JSON array file, if it is one.
    pub element: Option<usize>,
}

impl Source {
    /// Text that is the whole line `line` (1-based) of `path`.
    pub fn new(path: impl Into<PathBuf>, line: usize) -> Self {
        Source {
            path: path.into(),
            line,
            column: 1,
            element: None,
        }
    }
}

/// Borrowed form of [`Source`], used per line without allocating.
#[derive(Clone, Copy)]
struct Origin<'a> {
    path: &'a Path,
    line: usize,
    column: usize,
    element: Option<usize>,
}

impl Origin<'_> {
    fn location(&self, line: usize, column: Option<usize>) -> Location {
        Location {
            path: self.path.to_path_buf(),
            line,
            column,
            element: self.element,
        }
    }

    fn invalid(&self, v: Violation) -> SceneError {
        SceneError::Invalid {
            location: self.location(self.line, None),
            field: v.field,
            message: v.message,
        }
    }
}

/// A parsed scene with its notes and unknown fields, before per-file aggregation.
struct Parsed {
    scene: Scene,
    notes: Vec<Note>,
    unknown: Vec<UnknownField>,
}

/// Parses and validates one scene from `text` (one JSON object) for `opts`, and returns
/// it with its warnings (`file:line: field: message`).
///
/// `source` says where `text` starts, so that errors name the right file, line and
/// column. Token uniqueness is a property of a file and is not checked here.
pub fn parse_scene(
    text: &str,
    source: &Source,
    opts: &ReadOptions<'_>,
) -> Result<(Scene, Vec<String>), SceneError> {
    let origin = Origin {
        path: &source.path,
        line: source.line,
        column: source.column,
        element: source.element,
    };
    let parsed = parse_item(text, origin, opts, false)?;
    let mut warnings = Vec::new();
    for u in &parsed.unknown {
        warnings.push(format!(
            "{}: {}",
            origin.location(origin.line, None),
            unknown_message(u, origin.element)
        ));
    }
    for n in &parsed.notes {
        warnings.push(format!(
            "{}: {}",
            origin.location(origin.line, None),
            Violation::new(
                crate::error::qualified_field(origin.element, &n.field),
                n.message.clone()
            )
        ));
    }
    Ok((parsed.scene, warnings))
}

fn unknown_message(u: &UnknownField, element: Option<usize>) -> String {
    format!(
        "{}: unknown field, ignored (known: {})",
        crate::error::qualified_field(element, &u.path),
        u.known
    )
}

/// The `serde_json` message without its " at line L column C" suffix.
fn bare_message(e: &serde_json::Error) -> String {
    let full = e.to_string();
    let suffix = format!(" at line {} column {}", e.line(), e.column());
    match full.strip_suffix(&suffix) {
        Some(m) => m.to_owned(),
        None => full,
    }
}

/// Byte offset in `text` of a serde_json (line, column) position (column 1-based; 0 is
/// taken as the line start).
fn offset_of(text: &str, line: usize, column: usize) -> usize {
    let mut start = 0;
    for _ in 1..line {
        match text[start..].find('\n') {
            Some(k) => start += k + 1,
            None => break,
        }
    }
    (start + column.saturating_sub(1)).min(text.len())
}

/// The word of letters, digits, signs, dots around byte `at`, e.g. `NaN`, `-Infinity`,
/// `1e999`.
fn token_around(text: &str, at: usize) -> &str {
    let b = text.as_bytes();
    let word = |c: u8| c.is_ascii_alphanumeric() || matches!(c, b'-' | b'+' | b'.');
    let mut s = at.min(b.len());
    while s > 0 && word(b[s - 1]) {
        s -= 1;
    }
    let mut e = at.min(b.len());
    while e < b.len() && word(b[e]) {
        e += 1;
    }
    // Word bytes are ASCII, so a non-empty range lies on char boundaries; `get` also
    // covers an empty range inside a multi-byte character.
    text.get(s..e).unwrap_or("")
}

/// A clearer message for numbers JSON cannot hold: bare NaN / Infinity, or out of range.
fn number_hint(text: &str, e: &serde_json::Error, message: &str) -> Option<String> {
    if e.line() == 0 {
        return None;
    }
    let at = offset_of(text, e.line(), e.column());
    // The parser stops on or just after the first bad byte: look at both.
    let tok = [
        token_around(text, at),
        token_around(text, at.saturating_sub(1)),
    ]
    .into_iter()
    .find(|t| !t.is_empty())?;
    let lower = tok.to_ascii_lowercase();
    let unsigned = lower.trim_start_matches(['-', '+']);
    if matches!(unsigned, "nan" | "inf" | "infinity") {
        return Some(format!(
            "expected a finite number, found {tok} (NaN and Infinity are not valid JSON; write finite numbers)"
        ));
    }
    if message.starts_with("number out of range") {
        return Some(format!(
            "expected a finite number, found {tok} (beyond the range of a 64-bit float)"
        ));
    }
    None
}

fn json_error(
    text: &str,
    e: &serde_json::Error,
    field: String,
    origin: Origin<'_>,
    jsonl: bool,
) -> SceneError {
    let mut message = bare_message(e);
    if let Some(hint) = number_hint(text, e, &message) {
        message = hint;
    } else if jsonl && e.classify() == serde_json::error::Category::Eof {
        message.push_str(" (the scene ends early: in JSON Lines each scene is one whole line)");
    } else if jsonl && message.starts_with("trailing characters") {
        message.push_str(" after the scene (JSON Lines hold one scene per line)");
    }
    let (line, column) = if e.line() == 0 {
        (origin.line, None)
    } else if e.line() == 1 {
        (origin.line, Some(origin.column + e.column().max(1) - 1))
    } else {
        (origin.line + e.line() - 1, Some(e.column().max(1)))
    };
    SceneError::Invalid {
        location: origin.location(line, column),
        field,
        message,
    }
}

/// Parses, shape-checks and validates one scene.
fn parse_item(
    text: &str,
    origin: Origin<'_>,
    opts: &ReadOptions<'_>,
    jsonl: bool,
) -> Result<Parsed, SceneError> {
    let mut ctx = Ctx::new(opts.kind);
    let mut de = serde_json::Deserializer::from_str(text);
    let result = SceneSeed(&mut ctx)
        .deserialize(&mut de)
        .and_then(|s| de.end().map(|()| s));
    let mut scene = match result {
        Ok(s) => s,
        Err(e) => {
            let field = ctx.take_path();
            return Err(json_error(text, &e, field, origin, jsonl));
        }
    };
    if scene.lanes.association.is_some() {
        check_rows(&ctx.assoc_rows, scene.lanes.lanes.len()).map_err(|v| origin.invalid(v))?;
    }
    let mut notes = Vec::new();
    check(
        &scene,
        Rules {
            kind: Some(opts.kind),
            classes: Some(opts.classes),
        },
        &mut notes,
    )
    .map_err(|v| origin.invalid(v))?;
    if let Some(m) = &scene.semantic {
        let path = m.resolve(origin.path);
        crate::semantic::check_file(&path, &path.display().to_string(), m.classes.len())
            .map_err(|message| origin.invalid(Violation::new("semantic.path", message)))?;
    }
    if opts.kind == SceneKind::Prediction {
        if notes.iter().any(|n| n.kind == NoteKind::DuplicateEdge) {
            dedup_edges(&mut scene.lanes.edges);
        }
        scene.visibility = None;
    }
    Ok(Parsed {
        scene,
        notes,
        unknown: ctx.unknown,
    })
}

/// The association's shape against the lane count, row by row.
fn check_rows(rows: &[usize], n: usize) -> Result<(), Violation> {
    if rows.len() != n {
        let found = match rows.len() {
            1 => "1 row".to_owned(),
            r => format!("{r} rows"),
        };
        return Err(Violation::new(
            "association",
            format!("expected {n} x {n} (one row per lane), found {found}"),
        ));
    }
    for (i, &len) in rows.iter().enumerate() {
        if len != n {
            return Err(Violation::new(
                format!("association[{i}]"),
                format!("expected {n} entries (one per lane), found {len}"),
            ));
        }
    }
    Ok(())
}

/// How the file is laid out.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Layout {
    /// One scene per line.
    Lines,
    /// One JSON value (a scene object) over possibly many lines.
    Single,
    /// A JSON array of scenes.
    Array,
}

/// Detects the layout from the content: `[` first means an array; otherwise JSON Lines
/// for `.jsonl` / `.ndjson` files and for files whose first non-blank line closes its
/// value; otherwise a single (pretty-printed) scene.
fn detect(text: &str, path: &Path) -> Layout {
    let trimmed = text.trim_start();
    if trimmed.starts_with('[') {
        return Layout::Array;
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    if matches!(ext.as_deref(), Some("jsonl" | "ndjson")) {
        return Layout::Lines;
    }
    let first = trimmed.split('\n').next().unwrap_or("");
    match value_end(first.as_bytes(), 0) {
        Scan::Open => Layout::Single,
        _ => Layout::Lines,
    }
}

/// Result of scanning one JSON value structurally.
enum Scan {
    /// The value ends just before this byte offset.
    End(usize),
    /// The text ended inside the value.
    Open,
    /// Something a value cannot contain at this point (a stray closing bracket).
    Bad,
}

/// Scans one JSON value starting at `start` (at a non-space byte) without interpreting
/// it: brackets, braces and strings only. Scalars end at `,`, `]`, `}` or white space.
fn value_end(b: &[u8], start: usize) -> Scan {
    let mut depth = 0usize;
    let mut i = start;
    let mut in_string = false;
    while i < b.len() {
        let c = b[i];
        if in_string {
            match c {
                b'\\' => i += 1,
                b'"' => {
                    in_string = false;
                    if depth == 0 {
                        return Scan::End(i + 1);
                    }
                }
                _ => {}
            }
        } else {
            match c {
                b'"' => in_string = true,
                b'{' | b'[' => depth += 1,
                b'}' | b']' => {
                    if depth == 0 {
                        return if i == start { Scan::Bad } else { Scan::End(i) };
                    }
                    depth -= 1;
                    if depth == 0 {
                        return Scan::End(i + 1);
                    }
                }
                b',' | b' ' | b'\t' | b'\r' | b'\n' if depth == 0 => {
                    return if i == start { Scan::Bad } else { Scan::End(i) };
                }
                _ => {}
            }
        }
        i += 1;
    }
    if depth == 0 && !in_string && i > start {
        Scan::End(i)
    } else {
        Scan::Open
    }
}

/// Counts lines and columns incrementally over increasing byte offsets.
struct LineCounter<'a> {
    text: &'a [u8],
    pos: usize,
    line: usize,
    line_start: usize,
}

impl<'a> LineCounter<'a> {
    fn new(text: &'a str) -> Self {
        LineCounter {
            text: text.as_bytes(),
            pos: 0,
            line: 1,
            line_start: 0,
        }
    }

    /// (line, column), both 1-based, of byte `at` (not below earlier calls).
    fn at(&mut self, at: usize) -> (usize, usize) {
        let at = at.min(self.text.len());
        while self.pos < at {
            if self.text[self.pos] == b'\n' {
                self.line += 1;
                self.line_start = self.pos + 1;
            }
            self.pos += 1;
        }
        (self.line, at.max(self.line_start) - self.line_start + 1)
    }
}

fn is_space(c: u8) -> bool {
    matches!(c, b' ' | b'\t' | b'\r' | b'\n')
}

/// The element slices of a JSON array file: (byte offset, text). `None` when the array
/// is malformed at the structural level; the caller then asks serde_json for a precise
/// message.
fn split_array(text: &str) -> Option<Vec<(usize, &str)>> {
    let b = text.as_bytes();
    let mut i = text.len() - text.trim_start().len();
    if b.get(i) != Some(&b'[') {
        return None;
    }
    i += 1;
    let skip = |mut i: usize| {
        while i < b.len() && is_space(b[i]) {
            i += 1;
        }
        i
    };
    let mut out = Vec::new();
    i = skip(i);
    if b.get(i) == Some(&b']') {
        return (skip(i + 1) == b.len()).then_some(out);
    }
    loop {
        let start = i;
        let Scan::End(end) = value_end(b, start) else {
            return None;
        };
        out.push((start, &text[start..end]));
        i = skip(end);
        match b.get(i) {
            Some(b',') => i = skip(i + 1),
            Some(b']') => return (skip(i + 1) == b.len()).then_some(out),
            _ => return None,
        }
    }
}

/// A warning counted over a file: first place, message, count.
struct Tally {
    first: String,
    count: usize,
}

#[derive(Default)]
struct Warnings {
    order: Vec<Tally>,
    index: HashMap<String, usize>,
}

impl Warnings {
    fn add(&mut self, key: String, first: impl FnOnce() -> String) {
        match self.index.get(&key) {
            Some(&k) => self.order[k].count += 1,
            None => {
                self.index.insert(key, self.order.len());
                self.order.push(Tally {
                    first: first(),
                    count: 1,
                });
            }
        }
    }

    fn finish(self) -> Vec<String> {
        self.order
            .into_iter()
            .map(|t| match t.count {
                1 => t.first,
                n => format!("{}; {n} occurrences in this file", t.first),
            })
            .collect()
    }
}

/// Reads every scene of a file and validates it for `opts`.
///
/// The layout is detected from the content: a file whose first non-space character is
/// `[` is a JSON array of scenes; otherwise a `.jsonl` / `.ndjson` file, or one whose
/// first line holds a complete value, is JSON Lines (one scene per line, blank lines
/// skipped); otherwise the file is one (pretty-printed) scene. An empty file holds zero
/// scenes. Tokens must be unique within the file.
///
/// The first problem is returned as an error naming the file, the line (and column where
/// the JSON parser knows it), the field and what was expected.
pub fn read_scenes(path: &Path, opts: &ReadOptions<'_>) -> Result<ReadOutcome, SceneError> {
    let bytes = std::fs::read(path).map_err(|error| SceneError::Read {
        path: path.to_path_buf(),
        error,
    })?;
    let text = match std::str::from_utf8(&bytes) {
        Ok(t) => t,
        Err(e) => {
            let good = &bytes[..e.valid_up_to()];
            let line = 1 + good.iter().filter(|&&c| c == b'\n').count();
            let line_start = good.iter().rposition(|&c| c == b'\n').map_or(0, |k| k + 1);
            return Err(SceneError::Utf8 {
                location: Location {
                    path: path.to_path_buf(),
                    line,
                    column: Some(e.valid_up_to() - line_start + 1),
                    element: None,
                },
            });
        }
    };
    read_text(text, path, opts)
}

/// [`read_scenes`] on text already in memory; `path` is used for messages, layout
/// detection and to find the semantic maps the scenes reference.
pub fn read_scenes_from_str(
    text: &str,
    path: &Path,
    opts: &ReadOptions<'_>,
) -> Result<ReadOutcome, SceneError> {
    read_text(text, path, opts)
}

fn read_text(text: &str, path: &Path, opts: &ReadOptions<'_>) -> Result<ReadOutcome, SceneError> {
    // A byte order mark is not JSON; tolerate it, and shift line-1 columns past it.
    let (text, bom) = match text.strip_prefix('\u{feff}') {
        Some(t) => (t, 3),
        None => (text, 0),
    };
    let mut reader = FileReader::new();
    if text.trim().is_empty() {
        return Ok(reader.finish());
    }
    let layout = detect(text, path);
    let mut items = Vec::new();
    match layout {
        Layout::Lines => {
            for (k, raw) in text.split('\n').enumerate() {
                let line = raw.strip_suffix('\r').unwrap_or(raw);
                if line.trim().is_empty() {
                    continue;
                }
                let column = if k == 0 { 1 + bom } else { 1 };
                items.push(Item {
                    text: line,
                    origin: Origin {
                        path,
                        line: k + 1,
                        column,
                        element: None,
                    },
                });
            }
        }
        Layout::Single => {
            let start = text.len() - text.trim_start().len();
            let (line, column) = LineCounter::new(text).at(start);
            items.push(Item {
                text: &text[start..],
                origin: Origin {
                    path,
                    line,
                    column: if line == 1 { column + bom } else { column },
                    element: None,
                },
            });
        }
        Layout::Array => {
            let Some(elements) = split_array(text) else {
                return Err(array_error(text, path, bom));
            };
            let mut lc = LineCounter::new(text);
            for (k, (offset, element)) in elements.into_iter().enumerate() {
                let (line, column) = lc.at(offset);
                items.push(Item {
                    text: element,
                    origin: Origin {
                        path,
                        line,
                        column: if line == 1 { column + bom } else { column },
                        element: Some(k),
                    },
                });
            }
        }
    }
    reader
        .accept_items(&items, opts, layout == Layout::Lines)
        // (one scene: no duplicate token, so an error here is its parse error)
        .map_err(|e| match layout {
            Layout::Single => single_hint(e, text),
            _ => e,
        })?;
    Ok(reader.finish())
}

/// The most scene text [`stream_scenes`] gathers before it parses a batch, whatever the
/// batch size: with large scenes (hundreds of lanes, their association) the batch is cut
/// by size, so that the memory held stays bounded.
pub const STREAM_BATCH_BYTES: usize = 32 << 20;

/// What [`stream_scenes`] hands each batch to: the scenes and the line each starts on.
pub type SceneBatches<'a, E> = dyn FnMut(Vec<Scene>, &[usize]) -> Result<(), E> + 'a;

/// Reads a scene file as [`read_scenes`] does (the same rules, errors and warnings), but
/// hands its scenes to `each` in batches of at most `batch` scenes (and about
/// [`STREAM_BATCH_BYTES`] of text), each with the 1-based line on which it starts, instead
/// of returning them all: a JSON Lines file is read line by line, so what is held in memory
/// is one batch (and the tokens seen, for the uniqueness check) whatever the size of the
/// file. A JSON array or a single-scene file is one JSON
/// value and is read whole. Returns the warnings.
///
/// # Errors
/// The first problem of the file as a [`SceneError`] (converted into `E`), or the first
/// error `each` returns; the batches before it have been handed over.
pub fn stream_scenes<E: From<SceneError>>(
    path: &Path,
    opts: &ReadOptions<'_>,
    batch: usize,
    each: &mut SceneBatches<'_, E>,
) -> Result<Vec<String>, E> {
    use std::io::BufRead;
    let read_error = |error| SceneError::Read {
        path: path.to_path_buf(),
        error,
    };
    let file = std::fs::File::open(path).map_err(read_error)?;
    let mut input = std::io::BufReader::with_capacity(1 << 20, file);
    let batch = batch.max(1);
    let mut reader = FileReader::new();
    let mut pending: Vec<(String, usize, usize)> = Vec::with_capacity(batch);
    let mut flush =
        |pending: &mut Vec<(String, usize, usize)>, reader: &mut FileReader| -> Result<(), E> {
            let items: Vec<Item<'_>> = pending
                .iter()
                .map(|(text, line, column)| Item {
                    text,
                    origin: Origin {
                        path,
                        line: *line,
                        column: *column,
                        element: None,
                    },
                })
                .collect();
            reader.accept_items(&items, opts, true).map_err(E::from)?;
            drop(items);
            pending.clear();
            let scenes = std::mem::take(&mut reader.scenes);
            let lines = std::mem::take(&mut reader.lines);
            each(scenes, &lines)
        };
    let mut raw = Vec::new();
    let (mut line, mut pending_bytes) = (0, 0);
    loop {
        raw.clear();
        if input.read_until(b'\n', &mut raw).map_err(read_error)? == 0 {
            break;
        }
        line += 1;
        let mut bytes = raw.strip_suffix(b"\n").unwrap_or(&raw);
        bytes = bytes.strip_suffix(b"\r").unwrap_or(bytes);
        // A byte order mark is not JSON; tolerate it, and shift line-1 columns past it.
        let bom = if line == 1 && bytes.starts_with(b"\xef\xbb\xbf") {
            bytes = &bytes[3..];
            3
        } else {
            0
        };
        let text = std::str::from_utf8(bytes).map_err(|e| SceneError::Utf8 {
            location: Location {
                path: path.to_path_buf(),
                line,
                column: Some(bom + e.valid_up_to() + 1),
                element: None,
            },
        })?;
        if text.trim().is_empty() {
            continue;
        }
        if reader.tokens.is_empty() && pending.is_empty() && detect(text, path) != Layout::Lines {
            // An array or one pretty-printed scene: one value, read whole.
            drop(input);
            let all = read_scenes(path, opts)?;
            for (scenes, lines) in all.scenes.chunks(batch).zip(all.lines.chunks(batch)) {
                each(scenes.to_vec(), lines)?;
            }
            return Ok(all.warnings);
        }
        pending_bytes += text.len();
        pending.push((text.to_owned(), line, 1 + bom));
        if pending.len() == batch || pending_bytes >= STREAM_BATCH_BYTES {
            flush(&mut pending, &mut reader)?;
            pending_bytes = 0;
        }
    }
    if !pending.is_empty() {
        flush(&mut pending, &mut reader)?;
    }
    Ok(reader.warnings.finish())
}

/// One scene's text and where it starts.
struct Item<'t> {
    text: &'t str,
    origin: Origin<'t>,
}

/// Below this many scenes per thread, threads cost more than they save.
const MIN_SCENES_PER_THREAD: usize = 256;

/// Parses the items in contiguous chunks, on several threads for large files. Each chunk
/// gives its scenes in order up to its first error; concatenated, the chunks give the
/// scenes before the file's first error, then that error.
fn parse_chunks(
    items: &[Item<'_>],
    opts: &ReadOptions<'_>,
    jsonl: bool,
) -> Vec<(Vec<Parsed>, Option<SceneError>)> {
    let chunk = |part: &[Item<'_>]| {
        let mut out = Vec::with_capacity(part.len());
        for item in part {
            match parse_item(item.text, item.origin, opts, jsonl) {
                Ok(p) => out.push(p),
                Err(e) => return (out, Some(e)),
            }
        }
        (out, None)
    };
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(items.len() / MIN_SCENES_PER_THREAD)
        .max(1);
    if threads == 1 {
        return vec![chunk(items)];
    }
    let size = items.len().div_ceil(threads);
    std::thread::scope(|s| {
        let handles: Vec<_> = items
            .chunks(size)
            .map(|part| s.spawn(move || chunk(part)))
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
            .collect()
    })
}

/// Adds a hint when a single-scene file goes on after its scene.
fn single_hint(mut e: SceneError, text: &str) -> SceneError {
    if let SceneError::Invalid { message, .. } = &mut e
        && message.starts_with("trailing characters")
        && text.trim_start().starts_with('{')
    {
        message.push_str(
            " (a .json file holds one scene or an array of scenes; for one scene per line use JSON Lines, .jsonl)",
        );
    }
    e
}

/// The error for an array the structural scan rejected: serde_json's own message and
/// position.
fn array_error(text: &str, path: &Path, bom: usize) -> SceneError {
    let origin = Origin {
        path,
        line: 1,
        column: 1 + bom,
        element: None,
    };
    match serde_json::from_str::<Vec<serde::de::IgnoredAny>>(text) {
        Err(e) => json_error(text, &e, String::new(), origin, false),
        Ok(_) => SceneError::Invalid {
            location: origin.location(1, None),
            field: String::new(),
            message: "expected a JSON array of scene objects".to_owned(),
        },
    }
}

/// The per-file part of reading, in file order: token uniqueness, warning counts.
struct FileReader {
    scenes: Vec<Scene>,
    lines: Vec<usize>,
    /// token -> (line, element) of its first scene.
    tokens: HashMap<String, (usize, Option<usize>)>,
    warnings: Warnings,
}

impl FileReader {
    fn new() -> Self {
        FileReader {
            scenes: Vec::new(),
            lines: Vec::new(),
            tokens: HashMap::new(),
            warnings: Warnings::default(),
        }
    }

    /// Parses `items` ([`parse_chunks`]) and accepts their scenes in file order, up to the
    /// first problem.
    fn accept_items(
        &mut self,
        items: &[Item<'_>],
        opts: &ReadOptions<'_>,
        jsonl: bool,
    ) -> Result<(), SceneError> {
        let mut done = 0;
        for (parsed, error) in parse_chunks(items, opts, jsonl) {
            for p in parsed {
                self.accept(p, items[done].origin)?;
                done += 1;
            }
            if let Some(e) = error {
                return Err(e);
            }
        }
        Ok(())
    }

    fn accept(&mut self, parsed: Parsed, origin: Origin<'_>) -> Result<(), SceneError> {
        let here = (origin.line, origin.element);
        if let Some(&(line, element)) = self.tokens.get(&parsed.scene.token) {
            let first = match element {
                None => format!("first on line {line}"),
                Some(k) => format!("first at [{k}], line {line}"),
            };
            return Err(origin.invalid(Violation::new(
                "token",
                format!("duplicate token {:?} ({first})", parsed.scene.token),
            )));
        }
        self.tokens.insert(parsed.scene.token.clone(), here);
        let loc = || origin.location(origin.line, None).to_string();
        for u in &parsed.unknown {
            self.warnings.add(format!("unknown {}", u.key), || {
                format!("{}: {}", loc(), unknown_message(u, origin.element))
            });
        }
        for n in &parsed.notes {
            self.warnings.add(format!("{:?}", n.kind), || {
                format!(
                    "{}: {}",
                    loc(),
                    Violation::new(
                        crate::error::qualified_field(origin.element, &n.field),
                        n.message.clone()
                    )
                )
            });
        }
        self.scenes.push(parsed.scene);
        self.lines.push(origin.line);
        Ok(())
    }

    fn finish(self) -> ReadOutcome {
        ReadOutcome {
            scenes: self.scenes,
            warnings: self.warnings.finish(),
            lines: self.lines,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_detection() {
        let p = Path::new("x.json");
        assert_eq!(detect("  [", p), Layout::Array);
        assert_eq!(
            detect("{\"token\": \"a\"}\n{\"token\": \"b\"}", p),
            Layout::Lines
        );
        assert_eq!(detect("{\n  \"token\": \"a\"\n}", p), Layout::Single);
        assert_eq!(detect("{\n", Path::new("x.jsonl")), Layout::Lines);
        assert_eq!(detect("[{}]", Path::new("x.jsonl")), Layout::Array);
    }

    #[test]
    fn array_splitting() {
        let t = "[ {\"a\": \"],}\"} ,\n{\"b\": [1, {\"c\": 2}]}\n]\n";
        let items = split_array(t).unwrap_or_default();
        let texts: Vec<&str> = items.iter().map(|(_, s)| *s).collect();
        assert_eq!(texts, vec!["{\"a\": \"],}\"}", "{\"b\": [1, {\"c\": 2}]}"]);
        assert_eq!(split_array("[]").map(|v| v.len()), Some(0));
        assert!(split_array("[{},]").is_none());
        assert!(split_array("[{}").is_none());
        assert!(split_array("[{}] x").is_none());
        assert!(split_array("[{\"a\": \"\\\"\"}]").is_some_and(|v| v.len() == 1));
    }

    #[test]
    fn line_counter() {
        let mut lc = LineCounter::new("ab\ncd\n\nef");
        assert_eq!(lc.at(0), (1, 1));
        assert_eq!(lc.at(4), (2, 2));
        assert_eq!(lc.at(7), (4, 1));
    }

    #[test]
    fn tokens_around_errors() {
        assert_eq!(token_around("[1, NaN]", 4), "NaN");
        assert_eq!(token_around("[-Infinity]", 3), "-Infinity");
        assert_eq!(token_around("", 0), "");
        assert_eq!(token_around("\"é", 2), "");
    }

    fn lanes_json(n: usize) -> String {
        let lane = r#"{"points": [[0.0, 5.0], [0.0, 10.0], [0.0, 20.0]], "score": 0.5}"#;
        vec![lane; n].join(", ")
    }

    /// Issue 10: a scene of 10,000 centerlines (an association of 10^8 entries) is refused
    /// while it is read, naming the field; the cap itself is accepted.
    #[test]
    fn a_scene_over_max_lanes_is_refused_while_read() {
        let classes = ClassList::paper();
        let opts = ReadOptions::prediction(&classes);
        let p = Path::new("pred.jsonl");
        use crate::MAX_LANES;
        let at_cap = format!(
            "{{\"token\": \"a\", \"lanes\": [{}]}}",
            lanes_json(MAX_LANES)
        );
        let read = read_scenes_from_str(&at_cap, p, &opts).expect("1000 lanes are accepted");
        assert_eq!(read.scenes[0].lanes.lanes.len(), MAX_LANES);
        let huge = format!("{{\"token\": \"a\", \"lanes\": [{}]}}", lanes_json(10_000));
        let e = read_scenes_from_str(&huge, p, &opts)
            .expect_err("10,000 lanes")
            .to_string();
        assert!(
            e.starts_with("pred.jsonl:1:")
                && e.contains(": lanes: a scene holds at most 1000 centerlines"),
            "{e}"
        );
        let rows = vec!["[0.5]"; MAX_LANES + 1].join(", ");
        let assoc = format!("{{\"token\": \"a\", \"association\": [{rows}]}}");
        let e = read_scenes_from_str(&assoc, p, &opts)
            .expect_err("1001 rows")
            .to_string();
        assert!(
            e.contains(": association: a scene holds at most 1000 association rows"),
            "{e}"
        );
        let row = vec!["0.5"; MAX_LANES + 1].join(", ");
        let long = format!("{{\"token\": \"a\", \"association\": [[{row}]]}}");
        let e = read_scenes_from_str(&long, p, &opts)
            .expect_err("a long row")
            .to_string();
        assert!(
            e.contains(": association[0]: a scene holds at most 1000 association entries per row"),
            "{e}"
        );
    }

    /// The streaming reader gives what `read_scenes` gives, in batches, with the same
    /// errors; arrays are read whole.
    #[test]
    fn streaming_matches_the_whole_file_reader() {
        let classes = ClassList::paper();
        let opts = ReadOptions::prediction(&classes);
        let tmp = tempfile::tempdir().expect("tempdir");
        let lines: Vec<String> = (0..7)
            .map(|i| {
                format!(
                    "{{\"token\": \"t{i}\", \"lanes\": [{}], \"conf\": 1}}",
                    lanes_json(2)
                )
            })
            .collect();
        let jsonl = tmp.path().join("p.jsonl");
        std::fs::write(&jsonl, format!("\u{feff}{}\n\n", lines.join("\r\n"))).expect("write");
        let array = tmp.path().join("p.json");
        std::fs::write(&array, format!("[{}]", lines.join(",\n"))).expect("write");
        for path in [&jsonl, &array] {
            let whole = read_scenes(path, &opts).expect("read");
            let (mut scenes, mut starts, mut batches) = (Vec::new(), Vec::new(), 0);
            let warnings = stream_scenes::<SceneError>(path, &opts, 3, &mut |s, l| {
                assert!(s.len() <= 3 && s.len() == l.len());
                scenes.extend(s);
                starts.extend_from_slice(l);
                batches += 1;
                Ok(())
            })
            .expect("stream");
            assert_eq!(scenes, whole.scenes, "{}", path.display());
            assert_eq!(starts, whole.lines);
            assert_eq!(warnings, whole.warnings);
            assert_eq!(batches, 3);
        }
        // The errors of the whole-file reader, with their lines and columns.
        let bad = tmp.path().join("bad.jsonl");
        let mut text = lines[..4].join("\n");
        text.push_str("\n{\"token\": \"t1\"}\n\u{ff}");
        std::fs::write(&bad, &text).expect("write");
        let whole = read_scenes(&bad, &opts).expect_err("duplicate").to_string();
        let streamed = stream_scenes::<SceneError>(&bad, &opts, 2, &mut |_, _| Ok(()))
            .expect_err("duplicate")
            .to_string();
        assert_eq!(streamed, whole);
        assert!(
            whole.starts_with(&format!("{}:5: token: duplicate token", bad.display())),
            "{whole}"
        );
        let full = std::fs::read(&jsonl).expect("read");
        let cut = full[..full.len() - 30].to_vec(); // line 7 cut short
        let utf8 = [&full[..], b"{\"token\": \"\xff\"}"].concat(); // line 9 not UTF-8
        for bytes in [cut, utf8] {
            std::fs::write(&bad, &bytes).expect("write");
            let whole = read_scenes(&bad, &opts).expect_err("bad").to_string();
            let streamed = stream_scenes::<SceneError>(&bad, &opts, 2, &mut |_, _| Ok(()))
                .expect_err("bad")
                .to_string();
            assert_eq!(streamed, whole);
        }
    }
}
