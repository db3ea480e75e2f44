#!/usr/bin/env bash
# The heavy variants of the tests, which `cargo test --workspace` (and CI) leave out because
# they take minutes on a 2-core machine:
#   - crates/cli/tests/kill.rs: 100 SIGKILLs per command instead of 20 (BEVGRAPH_HEAVY_TESTS=1);
#   - crates/sources/tests/consistency.rs: many more seeds of the synthetic ground truth;
#   - crates/sources/tests/av2_log.rs: every pose of the Argoverse 2 log, not every 50th;
#   - the #[ignore]d tests: nuScenes preparation with a real-size map
#     (crates/sources/tests/nuscenes_speed.rs) and the small preset's ONNX Runtime parity at
#     224 x 400 (crates/onnx/tests/parity.rs).
# By default in the test profile that `cargo test --workspace` has already built (its
# dependencies optimised); `--release` builds and runs them optimised (a build of its own),
# where the nuScenes speed bound (20 ms a sample) is also asserted. ONNX Runtime is required
# (scripts/fetch-onnxruntime.sh runs first). Prints each part's time and ends with the counts.
#
#   scripts/heavy-tests.sh [--release]
set -euo pipefail
cd "$(dirname "$0")/.."

profile=()
case "${1:-}" in
    "") ;;
    --release) profile=(--release) ;;
    *) echo "heavy-tests.sh: unknown argument '$1' (--release)" >&2; exit 2 ;;
esac
scripts/fetch-onnxruntime.sh >/dev/null
export BEVGRAPH_HEAVY_TESTS=1 BEVGRAPH_REQUIRE_ORT=1
log=$(mktemp)
part() {
    local t=$SECONDS
    echo "== $*"
    cargo test "${profile[@]}" --locked "$@" 2>&1 | tee -a "$log"
    echo "-- $((SECONDS - t)) s: $*"
}
cargo test "${profile[@]}" --locked --workspace --no-run
# --workspace everywhere (the filters pick the tests): selecting packages with -p would
# resolve other features and rebuild the dependencies.
part --workspace --test integration -- kill::
part --workspace --test integration -- consistency:: av2_log::
part --workspace --test integration -- --ignored --nocapture nuscenes_speed::
part --workspace --test integration -- --ignored parity::small_preset
sed -n 's/^test result: [a-zA-Z]*\. \([0-9]*\) passed; \([0-9]*\) failed.*/\1 \2/p' "$log" |
    awk '{p += $1; f += $2} END {printf "heavy: %d passed, %d failed\n", p, f}'
