#!/usr/bin/env bash
# The GPU backends' tests without a GPU: the network, its training and `predict` on burn's
# wgpu backend, whose kernels are cubecl's (the CUDA backend's too), on Mesa's software
# Vulkan (llvmpipe) on the CPU, against the flex CPU backend (crates/train/tests/cubecl.rs,
# crates/cli/tests/cubecl_cli.rs), in the `cubecl` profile (its own target directory).
# Not in .ci/run yet: its own build of burn takes longer than CI allows. The `cuda` feature
# is not built here: burn's CUDA backend needs no CUDA toolkit to build (cudarc loads the
# driver at run time), but its cubecl-llvm downloads an LLVM bundle (tracel-llvm 23.1.0-4,
# from GitHub) at build time, which this project's machines cannot reach.
#
#   scripts/cubecl-tests.sh            # needs libvulkan1 + mesa-vulkan-drivers (Debian)
#   scripts/cubecl-tests.sh --install  # installs them first (apt-get, as root)
#
# A missing Vulkan driver makes the tests fail here (BEVGRAPH_REQUIRE_WGPU=1), not skip.
set -euo pipefail
cd "$(dirname "$0")/.."

case "${1:-}" in
    "") ;;
    --install)
        if ! dpkg -s mesa-vulkan-drivers libvulkan1 >/dev/null 2>&1; then
            apt-get update -q >/dev/null && apt-get install -y -q --no-install-recommends mesa-vulkan-drivers libvulkan1 >/dev/null
        fi
        ;;
    *) echo "cubecl-tests.sh: unknown argument '$1' (--install)" >&2; exit 2 ;;
esac

# The software rasteriser, even on a machine with a GPU: the same kernels everywhere.
export CUBECL_WGPU_DEFAULT_DEVICE="${CUBECL_WGPU_DEFAULT_DEVICE:-Cpu}"
export BEVGRAPH_REQUIRE_WGPU=1
features=(--features train/wgpu,bevgraph/wgpu)
# Only the cubecl tests of the two binaries: with `wgpu` built in, burn's default device is
# wgpu, which the other tests (written for the CPU) do not ask for.
cargo test --locked --profile cubecl -p train -p bevgraph "${features[@]}" --test integration -- cubecl
