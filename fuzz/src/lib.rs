//! Helpers shared by the fuzz targets: a scratch directory per process (the readers that
//! take a path read the fuzzer's bytes from a file in it) and the split of one input into
//! several files.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// A directory that lives as long as the fuzzing process (one per process: libFuzzer runs
/// the inputs one after the other, so the files in it are simply overwritten).
pub fn scratch() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        tempfile::Builder::new()
            .prefix("bevgraph-fuzz-")
            .tempdir()
            .expect("a temporary directory for the fuzz inputs")
    })
    .path()
}

/// Writes `bytes` to `dir/name` (creating the parent folders) and returns the path.
/// Harness set-up, not code under test: a failure here is a broken machine, so it panics.
pub fn put(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let path = dir.join(name);
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).expect("create the scratch folders");
    }
    std::fs::write(&path, bytes).expect("write a scratch file");
    path
}

/// The separator between the files of one input: a NUL byte, which no valid JSON text
/// holds (the JSON readers see it as an error, so inputs that keep it inside a file are
/// still valid fuzz inputs).
pub const SEPARATOR: u8 = 0;

/// Splits `data` into exactly `n` parts at the first `n - 1` [`SEPARATOR`]s; missing
/// parts are empty, the last part keeps any further separators.
pub fn split(data: &[u8], n: usize) -> Vec<&[u8]> {
    let mut parts = Vec::with_capacity(n);
    let mut rest = data;
    while parts.len() + 1 < n {
        match rest.iter().position(|&b| b == SEPARATOR) {
            Some(i) => {
                parts.push(&rest[..i]);
                rest = &rest[i + 1..];
            }
            None => {
                parts.push(rest);
                rest = &[];
            }
        }
    }
    parts.push(rest);
    parts
}

/// Joins files into one input for [`split`] (the seed generator uses it).
pub fn join(parts: &[&[u8]]) -> Vec<u8> {
    let mut out = Vec::new();
    for (k, p) in parts.iter().enumerate() {
        if k > 0 {
            out.push(SEPARATOR);
        }
        out.extend_from_slice(p);
    }
    out
}
