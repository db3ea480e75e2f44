#!/usr/bin/env bash
# Builds the bevgraph Python package (python/: PyO3, maturin) from this checkout and
# installs it into a virtual environment with pytest and numpy: .cache/venv-py by default,
# or the one given. Its tests (python/tests) then run through
# `BEVGRAPH_PY_PYTHON=.cache/venv-py/bin/python cargo test -p bevgraph --test integration python_pkg`
# (.ci/run does both). A user installs the package with `pip install ./python` instead.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=${1:-.cache/venv-py}
if ! "$venv/bin/python" -c 'import maturin, pytest, numpy' 2>/dev/null; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet maturin==1.16.0 pytest==8.4.2 numpy==2.2.6
fi
# The native module has its own lock file (it is outside the workspace); the crates it shares
# with the workspace must be the workspace's versions, or the package would decode and compute
# other numbers than the CLI (a newer JPEG decoder moved the demo model's lanes by 10 cm).
python3 - <<'PY'
import sys, tomllib
def lock(path):
    with open(path, "rb") as f:
        return {(p["name"], p["version"]) for p in tomllib.load(f)["package"]}
workspace, package = lock("Cargo.lock"), lock("python/Cargo.lock")
own = {"bevgraph-python", "pyo3", "pyo3-build-config", "pyo3-ffi", "pyo3-macros", "pyo3-macros-backend", "target-lexicon"}
other = sorted(f"{n} {v}" for n, v in package - workspace if n not in own)
if other:
    sys.exit("python/Cargo.lock has crates at other versions than Cargo.lock: " + ", ".join(other)
             + "\n(copy Cargo.lock to python/Cargo.lock and run `cargo tree --manifest-path python/Cargo.toml`)")
PY
# The native module is outside the workspace, so the workspace's rustfmt and clippy do not
# see it.
cargo fmt --manifest-path python/Cargo.toml -- --check
cargo clippy --manifest-path python/Cargo.toml --release --locked --quiet -- -D warnings
wheels=$(mktemp -d)
trap 'rm -rf "$wheels"' EXIT
"$venv/bin/maturin" build --release --locked -m python/Cargo.toml -o "$wheels" \
    -i "$venv/bin/python" --quiet
"$venv/bin/pip" install --quiet --force-reinstall --no-deps "$wheels"/bevgraph-*.whl
"$venv/bin/python" -c 'import bevgraph; print("bevgraph", bevgraph.__version__, "installed in '"$venv"'")'
