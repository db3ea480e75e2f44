#!/usr/bin/env bash
# The GPU check: the network on a GPU against the CPU, inference and training speed, one
# table. In two steps, because a GPU machine may have no Rust toolchain and no registry:
#
#   scripts/gpu-check.sh build           # here: bevgraph with `--features cuda` (release)
#                                        # into .gpu/bevgraph (ignored by git; carry it)
#   scripts/gpu-check.sh run [--device D] [--quick]
#                                        # there: the checks with .gpu/bevgraph (or $BEVGRAPH)
#
# `run` (on one H100, about 5 minutes):
#   1. parity: the tiny and small presets' outputs on D against the CPU (flex), the same
#      seeded weights and input (bench model --against cpu; fails beyond 1e-3 relative);
#   2. inference: images/s at 448 x 800, batch 1 and 8, presets small, large and
#      stsu-reference (the reference code's network);
#   3. a training step of configs/train/nuscenes-large.toml (batch 4 at 448 x 800) on a small
#      synthetic set: samples/s and the device memory the allocator reserved.
# The table goes to stdout and, with the JSON of every run, to $OUT (or bench-out/gpu).
# D is cuda by default; `--device wgpu --quick` tries the script on a machine without a GPU
# (Mesa's software Vulkan: a build with `--features wgpu`, see scripts/cubecl-tests.sh).
set -euo pipefail
cd "$(dirname "$0")/.."

cmd="${1:-}"
shift || true
case "$cmd" in
    build)
        features="${GPU_CHECK_FEATURES:-cuda}"
        cargo build --release --locked -p bevgraph --no-default-features --features "$features"
        mkdir -p .gpu
        cp target/release/bevgraph .gpu/bevgraph
        grep -qx '/.gpu/' .git/info/exclude 2>/dev/null || echo '/.gpu/' >>.git/info/exclude
        echo "built .gpu/bevgraph ($features, $(du -h .gpu/bevgraph | cut -f1)): carry .gpu to the GPU machine"
        exit 0
        ;;
    run) ;;
    *)
        echo "usage: scripts/gpu-check.sh build | run [--device D] [--quick]" >&2
        exit 2
        ;;
esac

device=cuda
quick=0
while [[ $# -gt 0 ]]; do
    case "$1" in
        --device) device="$2"; shift 2 ;;
        --quick) quick=1; shift ;;
        *) echo "gpu-check.sh run: unknown argument '$1'" >&2; exit 2 ;;
    esac
done
bin="${BEVGRAPH:-.gpu/bevgraph}"
[[ -x "$bin" ]] || { echo "$bin: no bevgraph binary (scripts/gpu-check.sh build)" >&2; exit 1; }
out="${OUT:-bench-out/gpu}"
mkdir -p "$out"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

if [[ $quick == 1 ]]; then
    # A dry run of the script: tiny sizes, few runs.
    size=200x112 runs=2 warmup=1 train_steps=2 presets=(small)
else
    size=800x448 runs=20 warmup=5 train_steps=10 presets=(small large stsu-reference)
fi
t0=$SECONDS
stamp() { echo "== [$((SECONDS - t0)) s] $*"; }

if command -v nvidia-smi >/dev/null; then
    nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader >"$out/gpu.txt"
else
    echo "no nvidia-smi (device $device)" >"$out/gpu.txt"
fi

stamp "parity against the CPU"
for preset in tiny small; do
    parity_size=()
    [[ $quick == 1 ]] && parity_size=(--size "$size")
    "$bin" bench model --preset "$preset" "${parity_size[@]}" --device "$device" --against cpu \
        --runs 1 --warmup 0 --json "$out/parity-$preset.json"
done

stamp "inference at $size"
for preset in "${presets[@]}"; do
    for batch in 1 8; do
        "$bin" bench model --preset "$preset" --size "$size" --batch "$batch" --device "$device" \
            --runs "$runs" --warmup "$warmup" --json "$out/infer-$preset-b$batch.json"
    done
done

stamp "a training step"
"$bin" synth --out "$work/synth" --samples 48 --seed 1 --size "$size" --split val=0.25 >/dev/null
train_cfg=configs/train/nuscenes-large.toml
if [[ $quick == 1 ]]; then
    printf 'seed = 0\nbatch_size = 2\nsteps = 10\npretrained = "none"\n[model]\npreset = "small"\ninput_size = [112, 200]\n' >"$work/quick.toml"
    train_cfg="$work/quick.toml"
fi
"$bin" bench train --config "$train_cfg" --data "$work/synth" --device "$device" \
    --steps "$train_steps" --warmup 2 --json "$out/train.json"

stamp "the table"
python3 - "$out" "$device" <<'PY' | tee "$out/table.md"
import json, pathlib, sys
out, device = pathlib.Path(sys.argv[1]), sys.argv[2]
gpu = (out / "gpu.txt").read_text().strip()
print(f"GPU: {gpu}; bevgraph --device {device}\n")
print("| check | result |")
print("|---|---|")
for p in sorted(out.glob("parity-*.json")):
    r = json.loads(p.read_text())["parity"]
    print(f"| parity {p.stem[7:]} vs cpu | worst relative difference {r['worst_relative']:.1e} (tolerance {r['tolerance']:.0e}) |")
for p in sorted(out.glob("infer-*.json")):
    r = json.loads(p.read_text())
    b, _, h, w = r["input"]
    ips = b / (r["ours"]["median_ms"] / 1e3)
    print(f"| inference {r['model']} {w}x{h} batch {b} | {ips:.1f} images/s (median {r['ours']['median_ms']:.1f} ms) |")
r = json.loads((out / "train.json").read_text())
mem = r.get("device_memory_reserved_bytes")
mem = f", {mem / 2**30:.1f} GiB reserved" if mem else ""
b, _, h, w = r["input"]
print(f"| training step {pathlib.Path(r['config']).stem} {w}x{h} batch {b} | {r['ours']['samples_per_s']:.1f} samples/s (median step {r['ours']['median_ms']:.0f} ms){mem} |")
PY
stamp "done"
