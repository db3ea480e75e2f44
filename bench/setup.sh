#!/usr/bin/env bash
# SPDX-License-Identifier: MIT OR Apache-2.0
#
# Installs the Python of the PyTorch reference (bench/stsu_torch.py) from PyPI into a virtual
# environment: torch, numpy, safetensors, and scipy (linear_sum_assignment, for the training
# benchmark's matcher). Prints the Python to use, e.g.
#   BEVGRAPH_TORCH_PYTHON=$(bench/setup.sh --print) cargo test -p model --test integration torch_parity::
#
# usage: bench/setup.sh [--venv DIR] [--print]
#   --venv DIR   the environment (default .cache/venv-torch in the repository)
#   --print      print only the path of its python (for $(...)); progress goes to stderr
#
# PyPI's Linux torch wheel is the CUDA build (539 MB); a CPU-only build is not on PyPI. The
# wheel imports only with the CUDA libraries it links (cudart, cupti, cublas, cufft, cufile,
# cusolver, cusparse, cusparseLt, nvrtc, nvjitlink, cudnn, nccl, nvshmem), but not with
# triton, cuda-bindings, the CCCL headers or NVTX, which a plain `pip install torch` also
# pulls. So torch goes in with --no-deps and then exactly those libraries, at the versions
# torch 2.15.0 pins: 2.7 GB to download instead of 3.0 GB, 4.4 GB on disk instead of 5.4 GB
# (measured here: 106 s for a fresh environment). CPU inference calls none of them. pip then
# reports that triton, cuda-bindings and cuda-toolkit "are not installed": expected.
#
# Environment: PYTHON (default python3) creates the venv.
set -euo pipefail

TORCH_VERSION=2.15.0
NUMPY_VERSION=2.4.6
SAFETENSORS_VERSION=0.8.0
SCIPY_VERSION=1.17.1
# The shared libraries torch 2.15.0's libtorch links (its Requires-Dist pins).
CUDA_LIBS=(
    nvidia-cuda-runtime==13.2.86
    nvidia-cuda-cupti==13.2.86
    nvidia-cuda-nvrtc==13.2.86
    nvidia-cublas==13.4.1.3
    nvidia-cufft==12.2.0.57
    nvidia-cufile==1.17.1.22
    nvidia-cusolver==12.2.0.11
    nvidia-cusparse==12.7.10.12
    nvidia-cusparselt-cu13==0.8.1
    nvidia-nvjitlink==13.5.79
    nvidia-cudnn-cu13==9.26.0.51
    nvidia-nccl-cu13==2.30.7
    nvidia-nvshmem-cu13==3.7.2
)
# torch's pure-Python dependencies.
PURE=(filelock "typing-extensions>=4.13.0" "sympy>=1.13.3" "networkx>=2.5.1" jinja2 "fsspec>=0.8.5")

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
VENV="$ROOT/.cache/venv-torch"
PRINT=0
while [[ $# -gt 0 ]]; do
    case "$1" in
        --venv) VENV="${2:?--venv needs a directory}"; shift 2 ;;
        --print) PRINT=1; shift ;;
        -h | --help) sed -n '4,20p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "setup.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done

PY="$VENV/bin/python"
check() {
    "$PY" -c "import torch, numpy, safetensors, scipy; assert torch.__version__.startswith('$TORCH_VERSION'), torch.__version__" 2>/dev/null
}
if ! check; then
    echo "bench/setup.sh: installing torch $TORCH_VERSION (CPU use), numpy, safetensors, scipy into $VENV" >&2
    [[ -x "$PY" ]] || "${PYTHON:-python3}" -m venv "$VENV"
    pip() { "$PY" -m pip install --quiet --disable-pip-version-check "$@" >&2; }
    start=$(date +%s)
    pip --no-deps "torch==$TORCH_VERSION"
    pip --no-deps "${CUDA_LIBS[@]}"
    pip "${PURE[@]}" "numpy==$NUMPY_VERSION" "safetensors==$SAFETENSORS_VERSION" "scipy==$SCIPY_VERSION"
    check || { echo "bench/setup.sh: torch does not import from $VENV" >&2; exit 1; }
    echo "bench/setup.sh: done in $(($(date +%s) - start)) s, $(du -sh "$VENV" | cut -f1) on disk" >&2
fi
if ((PRINT)); then
    echo "$PY"
else
    "$PY" -c 'import sys, torch, numpy, safetensors, scipy; print(f"{sys.executable}: Python {sys.version.split()[0]}, torch {torch.__version__}, numpy {numpy.__version__}, safetensors {safetensors.__version__}, scipy {scipy.__version__}")'
fi
