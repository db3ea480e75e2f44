#!/usr/bin/env bash
# Peak memory of `bevgraph eval` on a large prediction file (issue 10: a prediction file of
# 1 GB is streamed, the memory stays bounded).
#
#   bench/eval-memory.sh [--samples N] [--lanes K] [--out DIR]
#
#   --samples N   ground-truth samples: a synthetic dataset of N samples (default 2000)
#   --lanes K     predicted centerlines per scene, each scene with its K x K association,
#                 which sets the file's size: about 6 K^2 bytes a scene (default 290: 2000
#                 scenes of 0.5 MB, about 1 GB)
#   --out DIR     where the dataset, the predictions and the results go
#                 (default bench-out/eval-memory)
#   --json FILE   also write the results as JSON (docs/bench/eval-memory.json)
#
# Steps: `bevgraph synth` makes the ground truth (tiny images: only the scenes matter);
# a Python script writes one prediction per sample (its GT lanes with scores, then copies
# shifted sideways up to K lanes, a K x K association, the GT objects) for the whole file,
# then for its first tenth; `/usr/bin/time -v bevgraph eval` on both reports the maximum
# resident set size. A bounded reader gives about the same peak for both files; a reader
# that holds the file would need more than the file's size for the big one.
#
# Environment: BEVGRAPH (the binary; default target/release/bevgraph, built when missing),
# PYTHON (default python3).
set -euo pipefail

cd "$(dirname "$0")/.."
samples=2000
lanes=290
out=bench-out/eval-memory
json=""
while [ $# -gt 0 ]; do
    case "$1" in
        --samples) samples="$2"; shift 2 ;;
        --lanes) lanes="$2"; shift 2 ;;
        --out) out="$2"; shift 2 ;;
        --json) json="$2"; shift 2 ;;
        -h | --help) sed -n '4,23p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "eval-memory.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
done
bevgraph="${BEVGRAPH:-target/release/bevgraph}"
python="${PYTHON:-python3}"
if [ ! -x "$bevgraph" ]; then
    cargo build --release -p bevgraph
fi
mkdir -p "$out"

if [ ! -f "$out/gt/dataset.json" ]; then
    rm -rf "$out/gt"
    "$bevgraph" synth --out "$out/gt" --samples "$samples" --seed 10 --size 64x36 --split val=0
fi

# One prediction line per sample; the first tenth of the lines in small.jsonl.
"$python" - "$out/gt/samples.jsonl" "$out/big.jsonl" "$out/small.jsonl" "$lanes" <<'EOF'
import json, sys

samples, big, small, k = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
records = [json.loads(line) for line in open(samples)]
row = "[" + ", ".join(["0.01"] * k) + "]"
association = "[" + ", ".join([row] * k) + "]"
tenth = max(1, len(records) // 10)
with open(big, "w") as fb, open(small, "w") as fs:
    for n, r in enumerate(records):
        scene = r["scene"]
        gt = [l["points"] for l in scene["lanes"]] or [[[0.0, 5.0], [0.0, 15.0], [0.0, 25.0]]]
        lanes = []
        while len(lanes) < k:
            shift = 0.5 * (len(lanes) // len(gt))
            base = gt[len(lanes) % len(gt)]
            pts = [[max(-25.0, min(25.0, x + shift)), z] for x, z in base]
            lanes.append('{"points": %s, "score": 0.9}' % json.dumps(pts))
        objects = [dict(o, score=0.8) for o in scene.get("objects", [])]
        line = '{"token": %s, "lanes": [%s], "association": %s, "objects": %s}\n' % (
            json.dumps(scene["token"]), ", ".join(lanes), association, json.dumps(objects))
        fb.write(line)
        if n < tenth:
            fs.write(line)
EOF

# Both runs score against the whole GT; the small file's missing predictions count as empty.
# A third run scores the big file with the openlane-v2 protocol, which reads the whole file.
printf '%-18s %12s %14s %10s\n' run bytes max_rss_kB seconds
runs=()
for run in small:stsu-v1 big:stsu-v1 big:openlane-v2; do
    name=${run%%:*} protocol=${run#*:}
    pred="$out/$name.jsonl"
    log="$out/$name-$protocol.time"
    /usr/bin/time -v "$bevgraph" eval --gt "$out/gt" --split all --pred "$pred" \
        --protocol "$protocol" --allow-missing --quiet --json "$out/$name-$protocol-metrics.json" 2>"$log"
    rss=$(grep 'Maximum resident set size' "$log" | grep -o '[0-9]*$')
    secs=$(grep 'Elapsed (wall clock)' "$log" | grep -o '[0-9:.]*$')
    bytes=$(stat -c %s "$pred")
    printf '%-18s %12s %14s %10s\n' "$name $protocol" "$bytes" "$rss" "$secs"
    runs+=("{\"file\": \"$name\", \"protocol\": \"$protocol\", \"bytes\": $bytes, \"max_rss_kb\": $rss, \"wall\": \"$secs\"}")
done
if [ -n "$json" ]; then
    joined=$(IFS=,; echo "${runs[*]}")
    printf '{"samples": %s, "lanes_per_scene": %s, "runs": [%s]}\n' "$samples" "$lanes" "$joined" |
        "$python" -c 'import json, sys; print(json.dumps(json.load(sys.stdin), indent=2))' >"$json.tmp"
    mv "$json.tmp" "$json"
fi
