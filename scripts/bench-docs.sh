#!/usr/bin/env bash
# Remakes the machine-readable results under docs/bench/ that README.md, ARCHITECTURE.md and
# models/demo/README.md quote (each quoted figure is tagged with its file and JSON pointer;
# crates/testkit/tests/figures.rs checks that they agree). Run it on a quiet machine: the
# timings are only as good as the machine is idle. docs/bench/README.md lists the files.
#
#   scripts/bench-docs.sh [PART...]      PART: demo synth train ort eval-memory (default: all)
#
# - demo:  `bevgraph demo` (40 fresh samples, the shipped model): its timings.json and
#          metrics files -> docs/bench/demo/
# - synth: `bevgraph bench synth` (200 samples at 800 x 448) -> docs/bench/synth.json
# - train: `bevgraph bench train` of configs/train/synth-small.toml against the PyTorch
#          reference (bench/setup.sh installs it), 8 steps after 2, on 2 threads with the
#          preset's 2 workers, on 2 threads in one pass, on 1 thread -> docs/bench/train/
# - ort:   `bevgraph bench ort` of the small and large presets and the small preset on
#          ResNet-18, burn vs ONNX Runtime vs PyTorch, 2 threads -> docs/bench/ort/presets.json
# - eval-memory: bench/eval-memory.sh, the peak memory of `bevgraph eval` on a 1.1 GB
#          prediction file and on its first tenth -> docs/bench/eval-memory.json
set -euo pipefail
cd "$(dirname "$0")/.."

parts=("$@")
[[ ${#parts[@]} -gt 0 ]] || parts=(demo synth train ort eval-memory)
cargo build --release --locked -p bevgraph
bin=target/release/bevgraph
out=docs/bench
work=bench-out/docs
mkdir -p "$out" "$work"

torch_python() { bench/setup.sh --print; }

# The machine the results come from (the figures depend on it: AVX-512 or not, above all).
python3 - "$out/machine.json" <<'PY'
import json, os, platform, sys
info = {}
with open("/proc/cpuinfo") as f:
    for line in f:
        key, _, value = line.partition(":")
        info.setdefault(key.strip(), value.strip())
flags = set(info.get("flags", "").split())
machine = {
    "cpu": info.get("model name"),
    "cores": os.cpu_count(),
    "memory_gib": round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1),
    "avx2": "avx2" in flags,
    "avx512f": "avx512f" in flags,
    "kernel": platform.release(),
}
with open(sys.argv[1], "w") as f:
    json.dump(machine, f, indent=2)
    f.write("\n")
PY

for part in "${parts[@]}"; do
    echo "== $part"
    case "$part" in
        demo)
            rm -rf "$work/demo"
            "$bin" demo --out "$work/demo"
            mkdir -p "$out/demo"
            for f in timings.json metrics-stsu-v1.json metrics-openlane-v2.json; do
                cp "$work/demo/$f" "$out/demo/$f"
            done
            ;;
        synth)
            "$bin" bench synth --json "$out/synth.json"
            ;;
        train)
            py=$(torch_python)
            data="$work/synth-train"
            if [[ ! -f "$data/dataset.json" ]]; then
                "$bin" synth --out "$data" --samples 400 --seed 7 --size 400x224 --split val=0.075
            fi
            mkdir -p "$out/train"
            common=(bench train --config configs/train/synth-small.toml --data "$data" --steps 8
                --warmup 2 --torch-python "$py")
            "$bin" "${common[@]}" --threads 2 --json "$out/train/synth-small-2t-2w.json"
            "$bin" "${common[@]}" --threads 2 --workers 1 --json "$out/train/synth-small-2t-1w.json"
            "$bin" "${common[@]}" --threads 1 --workers 1 --json "$out/train/synth-small-1t-1w.json"
            ;;
        ort)
            py=$(torch_python)
            scripts/fetch-onnxruntime.sh >/dev/null
            mkdir -p "$out/ort"
            "$bin" bench ort --preset small --preset large \
                --model-config configs/model/small-resnet18.json --threads 2 --runs 7 \
                --torch-python "$py" --json "$out/ort/presets.json"
            ;;
        eval-memory)
            bench/eval-memory.sh --out "$work/eval-memory" --json "$out/eval-memory.json"
            ;;
        *)
            echo "bench-docs.sh: unknown part '$part' (demo synth train ort eval-memory)" >&2
            exit 2
            ;;
    esac
done
