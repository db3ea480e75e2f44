#!/usr/bin/env bash
# The demo model on the real nuScenes frame of testdata/nuscenes-frame: runs the test that
# prepares the frame (its 69 annotated boxes by `prepare`'s rules; the frame has no map, so
# no lanes), predicts it with models/demo and scores the objects, keeping its output; then
# writes docs/bench/real-frame.json (the scores the README quotes and the test compares
# with) and the report's pictures into docs/demo/real-{camera.jpg,gt.png,pred.png}.
#
#   scripts/real-frame.sh                 after a new models/demo: rewrite the two
#   scripts/real-frame.sh CHECKPOINT OUT  another checkpoint, its files into OUT only
set -euo pipefail
cd "$(dirname "$0")/.."

if [[ $# -eq 2 ]]; then
  checkpoint=$(cd "$1" && pwd)
  mkdir -p "$2"
  out=$(cd "$2" && pwd)
  BEVGRAPH_REAL_FRAME_CHECKPOINT=$checkpoint BEVGRAPH_REAL_FRAME_OUT=$out \
    cargo test --workspace --test integration -- --exact \
    real_frame::the_demo_model_on_the_real_nuscenes_frame
  cat "$out/real-frame.json"
  exit 0
fi
[[ $# -eq 0 ]] || { sed -n 2,9p "$0"; exit 2; }

out=bench-out/real-frame
rm -rf "$out"
mkdir -p "$out"
out=$(cd "$out" && pwd)
# The comparison with the committed file fails when the model changed: that is why this
# script runs. The output is kept either way.
BEVGRAPH_REAL_FRAME_OUT=$out \
  cargo test --workspace --test integration -- --exact \
  real_frame::the_demo_model_on_the_real_nuscenes_frame || true
[[ -f $out/real-frame.json ]] || { echo "the test wrote no $out/real-frame.json" >&2; exit 1; }
mkdir -p docs/bench docs/demo
cp "$out/real-frame.json" docs/bench/real-frame.json.tmp
mv docs/bench/real-frame.json.tmp docs/bench/real-frame.json
for name in camera.jpg gt.png pred.png; do
  cp "$out/report/img/sample-00000-$name" "docs/demo/real-$name"
done
# Now it must pass as committed.
cargo test --workspace --test integration -- --exact real_frame::the_demo_model_on_the_real_nuscenes_frame
echo "wrote docs/bench/real-frame.json and docs/demo/real-{camera.jpg,gt.png,pred.png}"
