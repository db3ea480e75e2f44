#!/usr/bin/env bash
# Builds Sonos' `tract` command line (crate tract-cli, pinned) from crates.io into
# .cache/tract/bin, for crates/onnx/tests/tract_cli.rs (the exported graph runs in tract).
# Does nothing when it is already there. About 10 minutes of compilation on 2 idle cores
# (277 crates); it is a separate program, not a dependency of bevgraph.
#
#   scripts/install-tract.sh
set -euo pipefail
cd "$(dirname "$0")/.."

version=0.23.9
bin=.cache/tract/bin/tract
if [[ -x "$bin" ]] && "$bin" --version 2>/dev/null | grep -q "tract-cli $version"; then
    "$bin" --version
    exit 0
fi
# cargo install builds in a temporary directory of its own (not the workspace's target/).
cargo install tract-cli --version "$version" --locked --root .cache/tract --quiet
"$bin" --version
