#!/usr/bin/env bash
# The Python package's speed beside the CLI (issue 28): 10,000 generated scene pairs
# (`bevgraph bench eval --write-pairs`), `bevgraph eval` against `bevgraph.eval_stsu` on the
# files and on the scenes in memory, in one run; writes docs/bench/python.json.
# Needs the package (scripts/python-package.sh) and a release build (cargo build --release).
set -euo pipefail
cd "$(dirname "$0")/.."
python=${BEVGRAPH_PY_PYTHON:-.cache/venv-py/bin/python}
bin=target/release/bevgraph
pairs=$(mktemp -d)
trap 'rm -rf "$pairs"' EXIT
"$bin" bench eval --samples 10000 --repeat 1 --write-pairs "$pairs" > /dev/null
"$python" scripts/python_bench.py "$bin" "$pairs" docs/bench/python.json 3
