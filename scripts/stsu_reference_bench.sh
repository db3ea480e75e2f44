#!/usr/bin/env bash
# SPDX-License-Identifier: MIT OR Apache-2.0
#
# Inference speed of the STSU reference network (the stsu-reference preset) side by side at
# its input size (448 x 800), 2 threads: burn and ONNX Runtime (portable and fused
# attention) through `bevgraph bench ort --preset stsu-reference`, and the reference code's
# own model in PyTorch (scripts/stsu_reference/run_reference.py --bench-runs, from the
# checkout given). Writes one JSON with every figure and the ratios:
#   docs/bench/stsu-reference/speed.json (or --json FILE)
#
# usage: scripts/stsu_reference_bench.sh --stsu-repo DIR [--runs N] [--json FILE] [--venv DIR]
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
REPO=""
RUNS=3
JSON="$ROOT/docs/bench/stsu-reference/speed.json"
VENV="$ROOT/.cache/venv-torch"
while [[ $# -gt 0 ]]; do
    case "$1" in
        --stsu-repo) REPO="${2:?--stsu-repo needs a directory}"; shift 2 ;;
        --runs) RUNS="${2:?--runs needs a number}"; shift 2 ;;
        --json) JSON="${2:?--json needs a file}"; shift 2 ;;
        --venv) VENV="${2:?--venv needs a directory}"; shift 2 ;;
        -h | --help) sed -n '4,12p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "stsu_reference_bench.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done
if [[ -z "$REPO" || ! -f "$REPO/src/detr/detr.py" ]]; then
    echo "stsu_reference_bench.sh: --stsu-repo must name a checkout of github.com/ybarancan/STSU" >&2
    exit 2
fi
PY=$("$ROOT/bench/setup.sh" --venv "$VENV" --print)
"$PY" -m pip install --quiet -r "$ROOT/scripts/stsu_reference/requirements.txt"
cd "$ROOT"
cargo build --release -p bevgraph
[[ -f .cache/onnxruntime/libonnxruntime.so || -n "${ORT_DYLIB_PATH:-}" ]] || scripts/fetch-onnxruntime.sh
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT

target/release/bevgraph bench ort --preset stsu-reference --threads 2 --runs "$RUNS" --warmup 1 \
    --batch 8 --batch-runs 1 --json "$WORK/ort.json" --work-dir "$WORK/ort"

# The reference model: the same inputs as the parity check (its weights do not matter for
# speed), timed at batch 1 on 2 threads.
"$PY" - "$ROOT/testdata/nuscenes-frame/CAM_FRONT.jpg" "$WORK/nuscenes.png" <<'EOF'
import sys
from PIL import Image
Image.open(sys.argv[1]).convert("RGB").save(sys.argv[2])
EOF
K="1266.417203046554,1266.417203046554,816.2670197447984,491.50706579294757"
TORCH_THREADS=2 "$PY" "$ROOT/scripts/stsu_reference/run_reference.py" --stsu-repo "$REPO" \
    --out "$WORK/reference" --bench-runs "$RUNS" \
    "a=$WORK/nuscenes.png,$K,1" "b=$WORK/nuscenes.png,$K,0" >/dev/null

"$PY" - "$WORK/ort.json" "$WORK/reference/bench.json" "$JSON" <<'EOF'
import json, os, sys


def machine():
    """The CPU the figures come from (AVX-512 or not changes burn's kernels)."""
    info = open("/proc/cpuinfo").read()
    flags = next((l.split(":", 1)[1].split() for l in info.splitlines() if l.startswith("flags")), [])
    name = next((l.split(":", 1)[1].strip() for l in info.splitlines() if l.startswith("model name")), "?")
    return {"cpu": name, "cores": os.cpu_count(), "avx2": "avx2" in flags, "avx512f": "avx512f" in flags}


ort = json.load(open(sys.argv[1]))
ref = json.load(open(sys.argv[2]))
preset = ort["presets"][0]
torch_ms = ref["batch1_ms_median"]
engines = {e["engine"]: e for e in preset["engines"]}
out = {
    "input": preset["input"],
    "threads": ort["threads"],
    "runs": ort["runs"],
    "flops_per_image": preset["flops_per_image"],
    "reference_torch_batch1_ms": torch_ms,
    "engines": [
        {
            "engine": name,
            "batch1_ms": e["latency_ms"],
            "batch8_images_per_s": e["images_per_s"],
            "batch1_speedup_vs_reference_torch": torch_ms / e["latency_ms"],
        }
        for name, e in engines.items()
    ],
    "machine": machine(),
    "bench_ort": ort,
    "reference_torch": ref,
}
json.dump(out, open(sys.argv[3], "w"), indent=1)
print(f"wrote {sys.argv[3]}")
EOF
