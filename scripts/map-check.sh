#!/usr/bin/env bash
# export-map checked by the formats' own tools on ground-truth scenes of the demo's
# synthetic set (seed 7, its validation split): the first N scenes (default 25) exported as
# Lanelet2, OpenDRIVE and GeoJSON, each Lanelet2 file through scripts/lanelet2_check.py and
# each OpenDRIVE file through scripts/opendrive_check.py. Writes docs/bench/map-check.json
# (the README quotes it).
#
#   scripts/map-check.sh [DATASET] [N]    (default: makes the seed-7 set in bench-out/)
#
# Needs the Pythons of .ci/run: .cache/venv-lanelet2 and .cache/venv-opendrive (or
# BEVGRAPH_LANELET2_PYTHON / BEVGRAPH_OPENDRIVE_PYTHON).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p bevgraph
bin=target/release/bevgraph
work=bench-out/map-check
data=${1:-$work/synth-train}
n=${2:-25}
if [[ ! -f $data/dataset.json ]]; then
  "$bin" synth --out "$data" --samples 4000 --seed 7 --size 400x224 --split val=0.075
fi
rm -rf "$work/maps"
for f in lanelet2 opendrive geojson; do
  "$bin" export-map --scenes "$data" --split val --format "$f" --out "$work/maps"
done
python3 - "$work/maps" "$n" \
  "${BEVGRAPH_LANELET2_PYTHON:-.cache/venv-lanelet2/bin/python}" \
  "${BEVGRAPH_OPENDRIVE_PYTHON:-.cache/venv-opendrive/bin/python}" > docs/bench/map-check.json.tmp <<'PY'
import glob, json, subprocess, sys
maps, n, ll2, odr = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
def run(args):
    return json.loads(subprocess.run(args, capture_output=True, text=True, check=True).stdout)
stems = sorted(p[:-5] for p in glob.glob(f"{maps}/*.xodr"))[:n]
out = {"scenes": len(stems), "lanelet2": {"lanelets": 0, "edges": 0, "missing_edges": 0,
       "extra_routing_pairs": 0, "loader_errors": 0, "max_centerline_deviation_m": 0.0},
       "opendrive": {"roads": 0, "edges": 0, "checker_issues": 0, "scenes_with_links_not_edges": 0,
       "max_reference_line_deviation_m": 0.0}}
for s in stems:
    a = run([ll2, "scripts/lanelet2_check.py", s + ".osm", s + ".geojson", "0", "0"])
    l = out["lanelet2"]
    l["lanelets"] += len(a["lanelets"])
    l["edges"] += len(a["edges_found"]) + len(a["edges_missing"])
    l["missing_edges"] += len(a["edges_missing"])
    l["extra_routing_pairs"] += len(a["extra_routing_edges"])
    l["loader_errors"] += len(a["errors"])
    l["max_centerline_deviation_m"] = max([l["max_centerline_deviation_m"], *a["centerline_deviation_m"].values()])
    b = run([odr, "scripts/opendrive_check.py", s + ".xodr", s + ".geojson"])
    o = out["opendrive"]
    o["roads"] += len(b["roads"])
    o["edges"] += len(b["geojson_edges"])
    o["checker_issues"] += len(b["issues"])
    o["scenes_with_links_not_edges"] += b["links"] != b["geojson_edges"]
    o["max_reference_line_deviation_m"] = max([o["max_reference_line_deviation_m"], *b["reference_line_deviation_m"].values()])
json.dump(out, sys.stdout, indent=1)
print()
PY
mv docs/bench/map-check.json.tmp docs/bench/map-check.json
cat docs/bench/map-check.json
