#!/usr/bin/env bash
# SPDX-License-Identifier: MIT OR Apache-2.0
#
# bevgraph's evaluation (protocol stsu-v1) side by side with the STSU reference code: speed and
# exactness on the same generated scene pairs.
#
# usage: scripts/bench-eval.sh --stsu-repo DIR [--samples N] [--peer-samples M]
#                              [--peer-object-samples K] [--venv DIR] [--out DIR]
#
#   --stsu-repo DIR            a checkout of github.com/ybarancan/STSU (its src/ is imported at
#                              run time by scripts/stsu_reference_metrics.py; nothing of it is
#                              copied into this repository)
#   --samples N                generated pairs (default 10000)
#   --peer-samples M           pairs given to the reference code, the first M (default N)
#   --peer-object-samples K    pairs of the reference's lanes + objects run, the first K
#                              (default M; the objects make the reference ~5x slower)
#   --venv DIR                 Python virtual environment for the reference code (default
#                              .venv-peer in the repository; created and filled when missing)
#   --out DIR                  where pairs, reports and logs go (default bench-out/eval)
#
# Steps: (a) the venv with numpy, scipy and OpenCV; (b) cargo build --release -p bevgraph;
# (c) `bevgraph bench eval` with 1 thread and all cores, lanes + objects and lanes only, writing
# the pairs; (d) the reference harness (--time) on those pairs; (e) compare_reports.py on ours
# vs the reference on exactly the same pairs: every shared value must be bit-identical, or
# the script fails; (f) a summary table.
#
# Both sides time the metric work only: `bevgraph bench eval` scores pairs already in memory;
# the harness's --time covers the reference's matching, update and get_res_dict, not reading
# the files nor preparing its inputs (conversion, Bezier interpolation, GT masks).
#
# Environment: PYTHON (default python3) creates the venv.
set -euo pipefail

NUMPY_VERSION=2.4.6
SCIPY_VERSION=1.17.1
OPENCV_VERSION=5.1.0.95

usage() {
    sed -n '4,20p' "$0" | sed 's/^# \{0,1\}//'
}

die() {
    echo "bench-eval: $*" >&2
    exit 1
}

abspath() {
    case "$1" in
        /*) printf '%s\n' "$1" ;;
        *) printf '%s\n' "$PWD/$1" ;;
    esac
}

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
STSU=""
N=10000
M=""
K=""
VENV="$ROOT/.venv-peer"
OUT="$ROOT/bench-out/eval"

while [[ $# -gt 0 ]]; do
    case "$1" in
        --stsu-repo) STSU=$(abspath "${2:?--stsu-repo needs a directory}"); shift 2 ;;
        --samples) N="${2:?--samples needs a number}"; shift 2 ;;
        --peer-samples) M="${2:?--peer-samples needs a number}"; shift 2 ;;
        --peer-object-samples) K="${2:?--peer-object-samples needs a number}"; shift 2 ;;
        --venv) VENV=$(abspath "${2:?--venv needs a directory}"); shift 2 ;;
        --out) OUT=$(abspath "${2:?--out needs a directory}"); shift 2 ;;
        -h | --help) usage; exit 0 ;;
        *) usage >&2; die "unknown argument: $1" ;;
    esac
done

[[ -n "$STSU" ]] || { usage >&2; die "--stsu-repo DIR is required"; }
[[ -f "$STSU/src/utils/confusion.py" ]] ||
    die "$STSU does not look like a checkout of the STSU reference code (no src/utils/confusion.py)"
M="${M:-$N}"
K="${K:-$M}"
for v in N M K; do
    [[ "${!v}" =~ ^[1-9][0-9]*$ ]] || die "sample counts must be positive integers (got ${!v})"
done
((M <= N)) || die "--peer-samples ($M) exceeds --samples ($N)"
((K <= N)) || die "--peer-object-samples ($K) exceeds --samples ($N)"

cd "$ROOT"
mkdir -p "$OUT"
BIN="$ROOT/target/release/bevgraph"
HARNESS="$ROOT/scripts/stsu_reference_metrics.py"
COMPARE="$ROOT/scripts/compare_reports.py"

step() {
    echo "[$(date +%H:%M:%S)] $*"
}

# (a) The reference code's Python dependencies.
PY="$VENV/bin/python"
if ! "$PY" -c 'import numpy, scipy, cv2' 2>/dev/null; then
    step "creating the Python environment $VENV (numpy $NUMPY_VERSION, scipy $SCIPY_VERSION, opencv-python-headless $OPENCV_VERSION)"
    [[ -x "$PY" ]] || "${PYTHON:-python3}" -m venv "$VENV"
    "$PY" -m pip install --quiet --disable-pip-version-check \
        "numpy==$NUMPY_VERSION" "scipy==$SCIPY_VERSION" \
        "opencv-python-headless==$OPENCV_VERSION"
fi
PEER_VERSIONS=$("$PY" -c 'import sys, numpy, scipy, cv2; print(f"Python {sys.version.split()[0]}, numpy {numpy.__version__}, scipy {scipy.__version__}, OpenCV {cv2.__version__}")')
step "reference environment: $PEER_VERSIONS"

# (b) Our binary.
step "cargo build --release -p bevgraph"
cargo build --release --quiet -p bevgraph

# (c) Ours: metric time on the pairs in memory.
PAIRS="$OUT/pairs"
CORES=$(nproc 2>/dev/null || getconf _NPROCESSORS_ONLN)

# ours NAME ARGS...: runs bevgraph bench eval, keeps its output in OUT/NAME.log and prints
# its "metric time" line.
ours() {
    local name="$1"
    shift
    "$BIN" bench eval --samples "$N" "$@" >"$OUT/$name.log" 2>&1 ||
        { cat "$OUT/$name.log" >&2; die "bevgraph bench eval $* failed"; }
    local line
    line=$(grep '^metric time' "$OUT/$name.log") || die "no metric time line in $OUT/$name.log"
    echo "  $line"
}

# rate LOG: the samples/s of its "metric time (...): S s for N samples = R samples/s" line.
rate() {
    sed -n 's/^metric time .* = \([0-9.]*\) samples\/s$/\1/p' "$1"
}

step "bevgraph bench eval: $N pairs (only the metric work is timed, best of 3)"
ours ours-full-1t --threads 1 --write-pairs "$PAIRS" --json "$OUT/ours.json"
ours ours-full-all --threads 0 --json "$OUT/ours-all-threads.json"
ours ours-lanes-1t --threads 1 --no-objects
ours ours-lanes-all --threads 0 --no-objects
cmp -s "$OUT/ours.json" "$OUT/ours-all-threads.json" ||
    die "the reports with 1 thread and with all cores differ ($OUT/ours.json, $OUT/ours-all-threads.json)"

# pairs_of COUNT: the files with the first COUNT pairs (and ours on exactly those).
pairs_of() {
    local count="$1"
    if ((count == N)); then
        echo "$PAIRS"
        return
    fi
    local dir="$OUT/pairs-first$count"
    mkdir -p "$dir"
    head -n "$count" "$PAIRS/gt.jsonl" >"$dir/gt.jsonl"
    head -n "$count" "$PAIRS/pred.jsonl" >"$dir/pred.jsonl"
    "$BIN" eval --gt "$dir/gt.jsonl" --pred "$dir/pred.jsonl" --threads 1 --quiet >&2 \
        --json "$dir/ours.json" || die "bevgraph eval on the first $count pairs failed"
    echo "$dir"
}

ours_report() {
    if (($1 == N)); then echo "$OUT/ours.json"; else echo "$OUT/pairs-first$1/ours.json"; fi
}

# (d) The reference code on the same files, single-threaded Python.
# peer NAME COUNT ARGS...: runs the harness, keeps stderr in OUT/NAME.log and prints its time.
peer() {
    local name="$1" count="$2"
    shift 2
    local dir
    dir=$(pairs_of "$count")
    "$PY" "$HARNESS" --stsu-repo "$STSU" --gt "$dir/gt.jsonl" --pred "$dir/pred.jsonl" \
        --json "$OUT/$name.json" --time --quiet "$@" >/dev/null 2>"$OUT/$name.log" ||
        { cat "$OUT/$name.log" >&2; die "the reference harness failed ($name)"; }
    local line
    line=$(grep '^reference metric time' "$OUT/$name.log") ||
        die "no reference metric time line in $OUT/$name.log"
    echo "  $line"
}

peer_rate() {
    sed -n 's/^reference metric time: .*(\([0-9.]*\) samples\/s)$/\1/p' "$1"
}

step "reference code, lanes only: first $M pairs (only the metric work is timed)"
peer ref-lanes "$M" --no-objects
step "reference code, lanes + objects: first $K pairs (only the metric work is timed)"
peer ref-full "$K"

# (e) Exactness on the same pairs.
# check OURS REF: compare_reports.py, which fails unless every shared value is bit-identical.
check() {
    local out
    if ! out=$("$PY" "$COMPARE" "$1" "$2"); then
        echo "$out" >&2
        die "bevgraph and the reference code disagree ($1 vs $2)"
    fi
    echo "$out" | tail -n 1
}

step "exactness: compare_reports.py (ours vs reference, the same pairs)"
EXACT_LANES=$(check "$(ours_report "$M")" "$OUT/ref-lanes.json")
echo "  lanes only, $M pairs: $EXACT_LANES"
EXACT_FULL=$(check "$(ours_report "$K")" "$OUT/ref-full.json")
echo "  lanes + objects, $K pairs: $EXACT_FULL"

# (f) Summary.
R_LANES=$(peer_rate "$OUT/ref-lanes.log")
R_FULL=$(peer_rate "$OUT/ref-full.log")
O_LANES_1=$(rate "$OUT/ours-lanes-1t.log")
O_FULL_1=$(rate "$OUT/ours-full-1t.log")
O_LANES_A=$(rate "$OUT/ours-lanes-all.log")
O_FULL_A=$(rate "$OUT/ours-full-all.log")
ratio() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.0fx", a / b }'; }
row() { printf '%-33s %10s %16s   %s\n' "$1" "$2" "$3" "${4:-}" | sed 's/ *$//'; }
for v in R_LANES R_FULL O_LANES_1 O_FULL_1 O_LANES_A O_FULL_A; do
    [[ -n "${!v}" ]] || die "could not read a samples/s value ($v) from the logs in $OUT"
done
SUBSET_NOTE=""
((M == N && K == N)) || SUBSET_NOTE=": the first pairs of the same set, exactness checked on those"
CPU=$(sed -n 's/^model name[[:space:]]*: //p' /proc/cpuinfo 2>/dev/null | head -n 1)

cat <<EOF

== bench-eval summary: protocol stsu-v1, generated pairs (seed 0) ==
machine: ${CPU:-unknown CPU}, $CORES cores; reference: $PEER_VERSIONS
samples: ours $N; reference $M (lanes only), $K (lanes + objects)$SUBSET_NOTE
timed: the metric work only, on both sides. bevgraph bench eval scores pairs already in
memory (best of 3); the reference harness's --time covers matching + update + get_res_dict,
not reading the files nor preparing the reference's inputs.

$(row "" "lanes only" "lanes + objects" "(samples/s)")
$(row "reference (Python, 1 thread)" "$R_LANES" "$R_FULL")
$(row "ours, 1 thread" "$O_LANES_1" "$O_FULL_1")
$(row "ours, all $CORES cores" "$O_LANES_A" "$O_FULL_A")
$(row "ratio ours 1 thread / reference" "$(ratio "$O_LANES_1" "$R_LANES")" "$(ratio "$O_FULL_1" "$R_FULL")" "like for like: the reference is single-threaded")
$(row "ratio ours all cores / reference" "$(ratio "$O_LANES_A" "$R_LANES")" "$(ratio "$O_FULL_A" "$R_FULL")")

exactness (compare_reports.py, ours vs reference on the same pairs):
  lanes only, $M pairs: $EXACT_LANES
  lanes + objects, $K pairs: $EXACT_FULL
  ours with 1 thread and with all cores: identical reports
files: $OUT (pairs, reports *.json, logs *.log)
EOF
