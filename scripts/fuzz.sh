#!/usr/bin/env bash
# Runs bevgraph's fuzz targets (fuzz/, cargo-fuzz + libFuzzer) for a given time each.
#
#   scripts/fuzz.sh [SECONDS_PER_TARGET] [TARGET...]
#
# SECONDS_PER_TARGET defaults to 600; no TARGET means all of them. Installs cargo-fuzz when
# it is missing; needs a nightly toolchain (`rustup toolchain install nightly`). Every
# fuzzer runs under `nice -n 19` (it only takes spare CPU), FUZZ_JOBS of them at a time
# (default 1, at most 2). Each target grows its corpus in fuzz/corpus/<target> (not
# committed) from the seeds in fuzz/seeds/<target> (committed); crashing inputs land in
# fuzz/artifacts/<target>, the log in fuzz/logs/<target>.log. At the end one line per
# target: seconds run, executions, executions per second, coverage ("cov:", the edges
# reached, and "ft:", the features, from libFuzzer's last line), corpus size, and the
# crashing inputs of this run.
#
# Options through the environment: FUZZ_JOBS (1 or 2), FUZZ_RSS_MB (memory limit per
# input, default 2048: an input that needs more is reported as a crash, an "unbounded
# allocation"), FUZZ_TIMEOUT (seconds one input may take, default 10: more is a hang).
set -euo pipefail

cd "$(dirname "$0")/../fuzz"

seconds="${1:-600}"
shift || true
jobs="${FUZZ_JOBS:-1}"
rss_mb="${FUZZ_RSS_MB:-2048}"
timeout_s="${FUZZ_TIMEOUT:-10}"
all_targets=(scene_json dataset nuscenes_tables nuscenes_map av2_map av2_feather checkpoint stsu_checkpoint image)
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
    targets=("${all_targets[@]}")
fi
case "$seconds" in
    '' | *[!0-9]*) echo "fuzz.sh: SECONDS_PER_TARGET must be a whole number, got '$seconds'" >&2; exit 2 ;;
esac
case "$jobs" in
    1 | 2) ;;
    *) echo "fuzz.sh: FUZZ_JOBS must be 1 or 2, got '$jobs'" >&2; exit 2 ;;
esac
for t in "${targets[@]}"; do
    if [[ ! " ${all_targets[*]} " =~ " $t " ]]; then
        echo "fuzz.sh: unknown target '$t'; the targets are: ${all_targets[*]}" >&2
        exit 2
    fi
done

if ! cargo +nightly --version >/dev/null 2>&1; then
    echo "fuzz.sh: needs a nightly toolchain: rustup toolchain install nightly" >&2
    exit 1
fi
if ! cargo fuzz --version >/dev/null 2>&1; then
    echo "fuzz.sh: installing cargo-fuzz" >&2
    cargo install cargo-fuzz --locked
fi

# The checkpoint targets need the network (burn): a feature, so that the others build fast.
features_of() {
    case "$1" in
        checkpoint | stsu_checkpoint) echo "--features=checkpoint" ;;
    esac
}

# Extra seeds read in place (never copied): the real third-party test files (testdata/).
extra_seeds_of() {
    local testdata=../testdata
    case "$1" in
        av2_feather) [ -d "$testdata/av2-log/calibration" ] && echo "$testdata/av2-log/calibration" ;;
    esac
    return 0
}

mkdir -p logs
for t in "${targets[@]}"; do
    # shellcheck disable=SC2046
    nice -n 19 cargo +nightly fuzz build $(features_of "$t") "$t"
done

run_one() {
    local t="$1"
    mkdir -p "corpus/$t" "seeds/$t" "artifacts/$t"
    touch "logs/$t.start"
    # shellcheck disable=SC2046
    nice -n 19 cargo +nightly fuzz run $(features_of "$t") "$t" "corpus/$t" "seeds/$t" \
        $(extra_seeds_of "$t") -- \
        -max_total_time="$seconds" -rss_limit_mb="$rss_mb" -malloc_limit_mb="$rss_mb" \
        -timeout="$timeout_s" -print_final_stats=1 \
        >"logs/$t.log" 2>&1 || true
}

running=0
for t in "${targets[@]}"; do
    echo "fuzz.sh: $t for ${seconds}s (log fuzz/logs/$t.log)" >&2
    run_one "$t" &
    running=$((running + 1))
    if [ "$running" -ge "$jobs" ]; then
        wait -n || true
        running=$((running - 1))
    fi
done
wait || true

status=0
printf '%-16s %8s %12s %9s %8s %8s %7s %7s\n' target seconds execs execs/s cov ft corpus crashes
for t in "${targets[@]}"; do
    log="logs/$t.log"
    execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' | tail -1 || true)
    rate=$(grep -o 'stat::average_exec_per_sec: *[0-9]*' "$log" | grep -o '[0-9]*$' | tail -1 || true)
    run_s=$(grep -o 'Done [0-9]* runs in [0-9]* second' "$log" | grep -o 'in [0-9]*' | grep -o '[0-9]*' | tail -1 || true)
    cov=$(grep -o 'cov: [0-9]*' "$log" | grep -o '[0-9]*$' | tail -1 || true)
    ft=$(grep -o 'ft: [0-9]*' "$log" | grep -o '[0-9]*$' | tail -1 || true)
    corpus=$(find "corpus/$t" -type f | wc -l)
    crashes=$(find "artifacts/$t" -type f -newer "logs/$t.start" | wc -l)
    printf '%-16s %8s %12s %9s %8s %8s %7s %7s\n' "$t" "${run_s:--}" "${execs:--}" \
        "${rate:--}" "${cov:--}" "${ft:--}" "$corpus" "$crashes"
    if [ "$crashes" -gt 0 ]; then
        status=1
    fi
done
if [ "$status" -ne 0 ]; then
    echo "fuzz.sh: crashing inputs in fuzz/artifacts/ (reproduce: cargo +nightly fuzz run TARGET FILE)" >&2
fi
exit "$status"
