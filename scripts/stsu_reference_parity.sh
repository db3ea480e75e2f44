#!/usr/bin/env bash
# SPDX-License-Identifier: MIT OR Apache-2.0
#
# Parity of `bevgraph import stsu` + the stsu-reference network with the STSU reference code
# itself (docs/model.md §4.6).
#
# 1. A virtual environment with PyTorch from PyPI (bench/setup.sh) and what the reference
#    code imports besides (opencv-python-headless, pillow, pyyaml, matplotlib).
# 2. Inputs: the real nuScenes frame of testdata/ (decoded once, by Pillow, to a PNG that
#    both sides read: JPEG decoders differ by a level here and there) and two synthetic
#    frames of `bevgraph synth`, each with the left-hand and the right-hand query set.
# 3. scripts/stsu_reference/run_reference.py: the reference network built from the checkout
#    with seeded random weights made informative, saved as its train_tr.py saves, run with
#    its forward pass and its validator's post-processing.
# 4. `bevgraph import stsu` of that checkpoint, then the ignored integration test
#    `stsu_reference::parity` (crates/cli/tests): every output tensor of bevgraph against
#    the reference's (and both against the reference network run in float64), `bevgraph
#    predict`'s scenes keeping the same lanes and objects, and the network exported to
#    ONNX and run by ONNX Runtime (`predict --engine ort`) giving burn's scenes, and the
#    imported refinement decoder against the reference's refine_obj_seg on the objects each
#    input keeps (boxes on the same cells, probabilities within float32 rounding). Its numbers
#    go to OUT/parity.json.
# 5. With --update-testdata the manifest of the reference state dict (every key, dtype,
#    shape) and the small numeric fixture (the reference's BEV positional encodings and a
#    few post-processed boxes) are copied to testdata/stsu-reference/: CI tests the
#    importer's mapping and those pieces against them.
#
# usage: scripts/stsu_reference_parity.sh --stsu-repo DIR [--out DIR] [--venv DIR]
#                                          [--update-testdata]
#   --stsu-repo DIR   a checkout of github.com/ybarancan/STSU (its src/ is what runs)
#   --out DIR         work directory (default target/stsu-parity)
#   --venv DIR        the Python environment (default .cache/venv-torch, bench/setup.sh's)
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
REPO=""
OUT="$ROOT/target/stsu-parity"
VENV="$ROOT/.cache/venv-torch"
UPDATE=0
while [[ $# -gt 0 ]]; do
    case "$1" in
        --stsu-repo) REPO="${2:?--stsu-repo needs a directory}"; shift 2 ;;
        --out) OUT="${2:?--out needs a directory}"; shift 2 ;;
        --venv) VENV="${2:?--venv needs a directory}"; shift 2 ;;
        --update-testdata) UPDATE=1; shift ;;
        -h | --help) sed -n '4,30p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "stsu_reference_parity.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done
if [[ -z "$REPO" || ! -f "$REPO/src/detr/detr.py" ]]; then
    echo "stsu_reference_parity.sh: --stsu-repo must name a checkout of github.com/ybarancan/STSU (with src/detr/detr.py)" >&2
    exit 2
fi
REPO=$(cd "$REPO" && pwd)
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)

PY=$("$ROOT/bench/setup.sh" --venv "$VENV" --print)
# What the reference code imports besides torch, numpy and scipy (pinned there).
"$PY" -m pip install --quiet -r "$ROOT/scripts/stsu_reference/requirements.txt"

cd "$ROOT"
cargo build --release -p bevgraph
# ONNX Runtime, for the exported network's check.
[[ -f .cache/onnxruntime/libonnxruntime.so || -n "${ORT_DYLIB_PATH:-}" ]] || scripts/fetch-onnxruntime.sh
BEVGRAPH="$ROOT/target/release/bevgraph"

# Inputs.
IN="$OUT/inputs"
rm -rf "$IN"
mkdir -p "$IN"
"$PY" - "$ROOT/testdata/nuscenes-frame/CAM_FRONT.jpg" "$IN/nuscenes.png" <<'EOF'
import sys
from PIL import Image
Image.open(sys.argv[1]).convert("RGB").save(sys.argv[2])
EOF
"$BEVGRAPH" synth --out "$IN/synth" --samples 2 --seed 5 --split val=1.0 --quality 100 --threads 2 >/dev/null
SPECS=("nuscenes-left=$IN/nuscenes.png,1266.417203046554,1266.417203046554,816.2670197447984,491.50706579294757,1"
       "nuscenes-right=$IN/nuscenes.png,1266.417203046554,1266.417203046554,816.2670197447984,491.50706579294757,0")
while IFS= read -r line; do SPECS+=("$line"); done < <("$PY" - "$IN" <<'EOF'
import json, sys
from PIL import Image
d = sys.argv[1]
for i, l in enumerate(open(f"{d}/synth/samples.jsonl")):
    s = json.loads(l)
    png = f"{d}/synth-{i}.png"
    Image.open(f"{d}/synth/{s['image']}").convert("RGB").save(png)
    c = s["camera"]
    side = "left" if i == 0 else "right"
    print(f"synth{i}-{side}={png},{c['fx']},{c['fy']},{c['cx']},{c['cy']},{1 if i == 0 else 0}")
EOF
)

# The reference.
rm -rf "$OUT/reference"
TORCH_THREADS=2 "$PY" "$ROOT/scripts/stsu_reference/run_reference.py" \
    --stsu-repo "$REPO" --out "$OUT/reference" "${SPECS[@]}"
printf '%s\n' "${SPECS[@]}" > "$OUT/reference/inputs.txt"

# bevgraph.
rm -rf "$OUT/imported"
"$BEVGRAPH" import stsu "$OUT/reference/transformer.pth" --out "$OUT/imported"
BEVGRAPH_STSU_PARITY_DIR="$OUT" cargo test --release -p bevgraph --test integration -- \
    --ignored --exact stsu_reference::parity --nocapture

if [[ $UPDATE -eq 1 ]]; then
    mkdir -p "$ROOT/testdata/stsu-reference"
    cp "$OUT/reference/state_dict.json" "$OUT/reference/fixture.json" "$ROOT/testdata/stsu-reference/"
    echo "updated testdata/stsu-reference/state_dict.json and fixture.json"
fi
echo "parity report: $OUT/parity.json"
