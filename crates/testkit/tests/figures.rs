//! One source per figure: every measured figure that README.md, ARCHITECTURE.md, the docs
//! and the demo model's README quote from a benchmark is tagged with the machine-readable
//! result it comes from, and must equal it as printed.
//!
//! A tag follows its figure (an optional unit of a few characters between them):
//! `872 ms<!-- fig train/synth-small.json /runs/0/ours/ms_per_step -->`: the file under
//! `docs/bench/` that a `bevgraph bench ... --json` command wrote (`docs/bench/README.md`
//! has the commands), a JSON pointer into it, and optionally a scale (`x100` for a fraction
//! quoted in %). The figure must be the value rounded to the decimals the figure shows.
//! Markdown does not render the tags.

use std::path::{Path, PathBuf};

use serde_json::Value;

/// The documents that quote figures.
const DOCUMENTS: [&str; 4] = [
    "README.md",
    "ARCHITECTURE.md",
    "models/demo/README.md",
    "docs/bench/README.md",
];

/// One tagged figure.
#[derive(Debug, PartialEq)]
struct Figure {
    /// As printed, thousands separators removed.
    text: String,
    file: String,
    pointer: String,
    scale: f64,
    /// 1-based line of the tag.
    line: usize,
}

/// The tagged figures of a document, or an error naming the line of a malformed tag.
fn figures(doc: &str) -> Result<Vec<Figure>, String> {
    let mut out = Vec::new();
    for (i, line) in doc.lines().enumerate() {
        let mut rest = line;
        let mut offset = 0;
        while let Some(at) = rest.find("<!-- fig ") {
            let start = offset + at;
            let end = line[start..]
                .find("-->")
                .ok_or_else(|| format!("line {}: a fig tag without -->", i + 1))?;
            let body = &line[start + "<!-- fig ".len()..start + end];
            let parts: Vec<&str> = body.split_whitespace().collect();
            let (file, pointer, scale) = match parts.as_slice() {
                [f, p] => (*f, *p, 1.0),
                [f, p, s] => {
                    let scale = s
                        .strip_prefix('x')
                        .and_then(|s| s.parse::<f64>().ok())
                        .ok_or_else(|| format!("line {}: scale {s:?} is not xN", i + 1))?;
                    (*f, *p, scale)
                }
                _ => {
                    return Err(format!(
                        "line {}: want <!-- fig FILE POINTER [xN] -->",
                        i + 1
                    ));
                }
            };
            // The figure: the number that ends at most 16 characters before the tag.
            let before: Vec<char> = line[..start].chars().collect();
            let mut j = before.len();
            let mut skipped = 0;
            while j > 0 && !before[j - 1].is_ascii_digit() && skipped < 16 {
                j -= 1;
                skipped += 1;
            }
            let digits_end = j;
            while j > 0 && (before[j - 1].is_ascii_digit() || matches!(before[j - 1], '.' | ',')) {
                j -= 1;
            }
            let text: String = before[j..digits_end]
                .iter()
                .filter(|c| **c != ',')
                .collect();
            if text.is_empty() || !text.starts_with(|c: char| c.is_ascii_digit()) {
                return Err(format!("line {}: no figure before the tag", i + 1));
            }
            out.push(Figure {
                text,
                file: file.to_owned(),
                pointer: pointer.to_owned(),
                scale,
                line: i + 1,
            });
            offset = start + end + 3;
            rest = &line[offset..];
        }
    }
    Ok(out)
}

/// Whether `value` printed with the decimals of `text` is `text`.
fn printed_as(value: f64, text: &str) -> bool {
    let decimals = text.split_once('.').map_or(0, |(_, d)| d.len());
    format!("{value:.decimals$}") == text
}

fn bench_dir() -> PathBuf {
    testkit::repo_root().join("docs/bench")
}

fn read_json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: cannot read: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: not JSON: {e}", path.display()))
}

#[test]
fn every_tagged_figure_equals_its_result() {
    let mut checked = 0;
    let mut wrong = Vec::new();
    for doc in DOCUMENTS {
        let path = testkit::repo_root().join(doc);
        let text = std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("{}: cannot read: {e}", path.display()));
        let figs = figures(&text).unwrap_or_else(|e| panic!("{doc}: {e}"));
        for f in figs {
            let source = bench_dir().join(&f.file);
            let json = read_json(&source);
            let value = json
                .pointer(&f.pointer)
                .and_then(Value::as_f64)
                .unwrap_or_else(|| {
                    panic!(
                        "{doc}:{}: {} has no number at {}",
                        f.line, f.file, f.pointer
                    )
                });
            if !printed_as(value * f.scale, &f.text) {
                wrong.push(format!(
                    "{doc}:{}: {} but {} {} is {}",
                    f.line,
                    f.text,
                    f.file,
                    f.pointer,
                    value * f.scale
                ));
            }
            checked += 1;
        }
    }
    assert!(
        wrong.is_empty(),
        "figures that differ from their results:\n{}",
        wrong.join("\n")
    );
    assert!(checked > 0, "no tagged figure found");
    eprintln!("{checked} tagged figures checked");
}

#[test]
fn every_result_is_quoted_or_listed() {
    // Each file under docs/bench is named in docs/bench/README.md (with its command).
    let index =
        std::fs::read_to_string(bench_dir().join("README.md")).expect("docs/bench/README.md");
    let mut stack = vec![bench_dir()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).expect("read docs/bench") {
            let path = entry.expect("entry").path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "json") {
                let rel = path.strip_prefix(bench_dir()).expect("under docs/bench");
                let rel = rel.to_string_lossy();
                assert!(
                    index.contains(&*rel),
                    "docs/bench/README.md does not list {rel}"
                );
                read_json(&path);
            }
        }
    }
}

#[test]
fn tags_parse_and_compare_as_printed() {
    let doc = "a 1,355 ms<!-- fig t.json /a -->, **0.76**<!-- fig t.json /r -->\n\
               M-F 58.91<!-- fig e.json /m_f x100 --> x";
    let f = figures(doc).expect("parses");
    assert_eq!(f.len(), 3);
    assert_eq!((f[0].text.as_str(), f[0].pointer.as_str()), ("1355", "/a"));
    assert_eq!((f[1].text.as_str(), f[1].scale), ("0.76", 1.0));
    assert_eq!(
        (f[2].text.as_str(), f[2].scale, f[2].line),
        ("58.91", 100.0, 2)
    );
    assert!(printed_as(1355.2, "1355") && !printed_as(1356.0, "1355"));
    assert!(printed_as(0.58912 * 100.0, "58.91") && !printed_as(0.5897 * 100.0, "58.91"));
    assert!(figures("x <!-- fig a.json -->").is_err());
    assert!(figures("no number <!-- fig a.json /x -->").is_err());
}
