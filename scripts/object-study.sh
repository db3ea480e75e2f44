#!/usr/bin/env bash
# The object-branch study of docs/model.md §2.7: the demo recipe with one change at a time,
# trained on the demo's synthetic set and scored on its validation split, plus the overfit
# check (16 training samples, scored on themselves). Writes docs/bench/object-study.json.
#
#   scripts/object-study.sh [OUT]        (default runs/object-study; about 2 hours on 2
#                                          cores: 4 runs of 500 steps, 3 of 1,900 (one at
#                                          224 x 400), 3 stopped at 950, one of 800)
#
# Interrupted runs resume. Needs the ImageNet MobileNetV2 weights (scripts/fetch-weights.sh)
# and Python >= 3.11 (standard library only).
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
out=${1:-runs/object-study}
mkdir -p "$out"
out=$(cd "$out" && pwd)

cargo build --release -p bevgraph
bin=$root/target/release/bevgraph
data=$out/data
if [[ ! -f $data/dataset.json ]]; then
  "$bin" synth --out "$data" --samples 4000 --seed 7 --size 400x224 --split val=0.075
fi

python3 scripts/object_study.py configs configs/train/synth-small.toml "$out/configs" >/dev/null
# The configs name the weights relative to the repository: run from here.
for cfg in "$out"/configs/*.toml; do
  run=$(basename "$cfg" .toml)
  if [[ -f $out/$run/done ]]; then continue; fi
  resume=()
  [[ -d $out/$run/last ]] && resume=(--resume)
  stop=()
  [[ -f ${cfg%.toml}.stop ]] && stop=(--stop-at "$(cat "${cfg%.toml}.stop")")
  "$bin" train --config "$cfg" --data "$data" --out "$out/$run" "${resume[@]}" "${stop[@]}"
  touch "$out/$run/done"
done

# The overfit check: 16 training samples, and the same 16 again as the validation split.
over=$out/overfit-data
if [[ ! -f $over/dataset.json ]]; then
  rm -rf "$over.tmp"
  "$bin" synth --out "$over.tmp" --samples 16 --seed 7 --size 400x224 --split val=0
  python3 - "$over.tmp" <<'EOF'
import json, sys
from pathlib import Path
d = Path(sys.argv[1])
train = [json.loads(l) for l in (d / "samples.jsonl").read_text().splitlines()]
val = []
for r in train:
    v = json.loads(json.dumps(r))
    v["token"] = v["scene"]["token"] = r["token"] + "-again"
    v["split"] = "val"
    val.append(v)
(d / "samples.jsonl").write_text("".join(json.dumps(r) + "\n" for r in train + val))
meta = json.loads((d / "dataset.json").read_text())
meta["counts"]["val"] = len(val)
(d / "dataset.json").write_text(json.dumps(meta, indent=2))
EOF
  mv "$over.tmp" "$over"
fi
if [[ ! -f $out/overfit/done ]]; then
  sed -e 's/^steps = .*/steps = 800/' -e 's/^eval_every = .*/eval_every = 100/' \
      -e 's/^eval_limit = .*/eval_limit = 16/' -e 's/^probability = .*/probability = 0.0/' \
      "$out/configs/demo-500.toml" > "$out/overfit.toml"
  resume=()
  [[ -d $out/overfit/last ]] && resume=(--resume)
  "$bin" train --config "$out/overfit.toml" --data "$over" --out "$out/overfit" "${resume[@]}"
  touch "$out/overfit/done"
fi

# The image-blind yardstick: needs numpy and scipy (bench/setup.sh's venv has them).
py=${BEVGRAPH_TORCH_PYTHON:-.cache/venv-torch/bin/python}
if [[ -x $py ]] && "$py" -c "import numpy, scipy" 2>/dev/null; then
  "$py" scripts/object_study.py blind "$data" > "$out/blind.json.tmp"
  mv "$out/blind.json.tmp" "$out/blind.json"
else
  echo "no Python with numpy and scipy at $py (bench/setup.sh makes one): leaving out the blind yardstick" >&2
fi

python3 scripts/object_study.py summary "$out" > "$out/object-study.json.tmp"
mkdir -p docs/bench
mv "$out/object-study.json.tmp" docs/bench/object-study.json
echo "wrote docs/bench/object-study.json"
