#!/usr/bin/env bash
# The README's pictures of export-map: one busy ground-truth scene of the demo's synthetic
# set (seed 7, sample 613: 37 lanes, forks and merges) exported as Lanelet2 and drawn from
# the geometry the lanelet2 package reads (scripts/lanelet2_picture.py), beside
# `bevgraph viz`'s drawing of the same scene. Writes docs/demo/map-lanelet2.png and
# docs/demo/map-bev.png.
#
#   scripts/map-pictures.sh [DATASET]     (default: makes the seed-7 set in bench-out/)
#
# Needs a Python with lanelet2 and matplotlib: BEVGRAPH_LANELET2_PYTHON, else
# .cache/venv-lanelet2 (.ci/run makes it; this script adds matplotlib to it).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p bevgraph
bin=target/release/bevgraph
work=bench-out/map-pictures
mkdir -p "$work"
data=${1:-$work/synth-train}
if [[ ! -f $data/dataset.json ]]; then
  "$bin" synth --out "$data" --samples 4000 --seed 7 --size 400x224 --split val=0.075
fi
py=${BEVGRAPH_LANELET2_PYTHON:-.cache/venv-lanelet2/bin/python}
"$py" -c 'import matplotlib' 2>/dev/null || "$py" -m pip install --quiet matplotlib
token=synth-00000007-000613
"$bin" export-map --scenes "$data" --token "$token" --format lanelet2 --out "$work"
"$py" scripts/lanelet2_picture.py "$work/$token.osm" 0 0 docs/demo/map-lanelet2.png
python3 - "$data/samples.jsonl" "$token" "$work/scene.jsonl" <<'PY'
import json, sys
for line in open(sys.argv[1]):
    r = json.loads(line)
    if r["token"] == sys.argv[2]:
        scene = dict(r["scene"])
        scene.pop("visibility", None)
        open(sys.argv[3], "w").write(json.dumps(scene) + "\n")
PY
"$bin" viz --scenes "$work/scene.jsonl" --out "$work/viz"
cp "$work/viz/$token.png" docs/demo/map-bev.png
echo "wrote docs/demo/map-lanelet2.png and docs/demo/map-bev.png"
