#!/usr/bin/env bash
# SPDX-License-Identifier: MIT OR Apache-2.0
#
# Inference latency of the network, side by side in one run: bevgraph (burn flex, CPU) and the
# PyTorch reference of the same network (bench/stsu_torch.py) with the same weights, the same
# input and the same thread count, at batch 1, for the small and large presets.
#
# usage: scripts/bench-model.sh [--threads "2 1"] [--presets "small large"] [--size 800x448]
#                               [--runs N] [--warmup N] [--fold-bn] [--out DIR]
#
#   --threads LIST   thread counts to run (default "2 1")
#   --presets LIST   presets (default "small large")
#   --size WxH       input size (default 800x448, the presets' own)
#   --runs N         timed runs per measurement, the median is reported (default 10)
#   --warmup N       untimed runs first (default 2)
#   --fold-bn        ours with the batch norms folded into the convolutions (the reference
#                    runs its batch norms as PyTorch's eval mode does)
#   --out DIR        reports and exported weights (default bench-out/model)
#
# Steps: bench/setup.sh (torch from PyPI into .cache/venv-torch, once); cargo build --release;
# first a parity check of the exported small network (bench/stsu_torch.py check: every output
# within 1e-4, or the script fails); then `bevgraph bench model --torch-python ...` per preset and
# thread count, which times ours, then the reference; a summary table at the end.
set -euo pipefail

THREADS="2 1"
PRESETS="small large"
SIZE=800x448
RUNS=10
WARMUP=2
FOLD=()
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
OUT="$ROOT/bench-out/model"
while [[ $# -gt 0 ]]; do
    case "$1" in
        --threads) THREADS="${2:?}"; shift 2 ;;
        --presets) PRESETS="${2:?}"; shift 2 ;;
        --size) SIZE="${2:?}"; shift 2 ;;
        --runs) RUNS="${2:?}"; shift 2 ;;
        --warmup) WARMUP="${2:?}"; shift 2 ;;
        --fold-bn) FOLD=(--fold-bn); shift ;;
        --out) OUT="${2:?}"; shift 2 ;;
        -h | --help) sed -n '4,22p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "bench-model: unknown argument $1" >&2; exit 2 ;;
    esac
done
cd "$ROOT"
mkdir -p "$OUT"
step() { echo "[$(date +%H:%M:%S)] $*"; }

step "bench/setup.sh"
PY=$(bench/setup.sh --print)
step "cargo build --release -p bevgraph"
cargo build --release --quiet -p bevgraph
BIN="$ROOT/target/release/bevgraph"

step "parity: small preset at 224x128, every output within 1e-4"
"$BIN" bench model --preset small --size 224x128 --runs 1 --warmup 0 --export "$OUT/parity-small" >/dev/null
"$PY" bench/stsu_torch.py check "$OUT/parity-small" | tail -n 1

ROWS=()
for t in $THREADS; do
    for p in $PRESETS; do
        step "$p, $t thread(s): ours, then PyTorch"
        json="$OUT/$p-$SIZE-${t}t${FOLD:+-folded}.json"
        "$BIN" bench model --preset "$p" --size "$SIZE" --threads "$t" --runs "$RUNS" \
            --warmup "$WARMUP" "${FOLD[@]}" --torch-python "$PY" \
            --export "$OUT/$p-$SIZE" --json "$json" | sed 's/^/  /'
        ROWS+=("$("$PY" - "$json" "$p" <<'PYEOF'
import json, sys
r = json.load(open(sys.argv[1]))
print("%-8s%8d%12.1f%12.1f%10.2f" % (sys.argv[2], r["threads"], r["ours"]["median_ms"],
                                      r["pytorch"]["median_ms"], r["ratio"]))
PYEOF
)")
    done
done

CPU=$(sed -n 's/^model name[[:space:]]*: //p' /proc/cpuinfo 2>/dev/null | head -n 1)
TORCH=$("$PY" -c 'import torch; print(torch.__version__)')
cat <<EOF

== bench-model summary: batch 1, $SIZE, median of $RUNS runs after $WARMUP warm-up ==
machine: ${CPU:-unknown CPU}, $(nproc) cores; ours: burn 0.22.1 flex (rayon, simd, x86-v4)${FOLD:+, batch norms folded}; reference: PyTorch $TORCH (same weights, same input)
$(printf '%-8s%8s%12s%12s%10s' preset threads "ours ms" "torch ms" "ratio")
$(printf '%s\n' "${ROWS[@]}")
files: $OUT
EOF
