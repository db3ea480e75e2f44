//! Helpers shared by the CLI integration tests: run the built `bevgraph` and check it.
#![allow(dead_code)] // each test crate uses a different subset

use std::path::Path;
use std::process::{Command, Output};

/// Runs the built `bevgraph` with `args`.
pub fn bevgraph(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bevgraph"))
        .args(args)
        .env_remove("RUST_LOG")
        .output()
        .expect("run bevgraph")
}

/// Asserts success, showing stdout and stderr otherwise.
pub fn ok(out: Output) -> Output {
    assert!(
        out.status.success(),
        "exit {:?}\nstdout:\n{}\nstderr:\n{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A path as a command-line argument.
pub fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}
