#!/usr/bin/env bash
# Fetches the ONNX Runtime shared library (CPU execution provider) out of the PyPI wheel
# onnxruntime==1.32.0 (ARCHITECTURE.md, Design choices: ONNX Runtime through `ort` with
# load-dynamic), checks the wheel's sha256 and unpacks libonnxruntime.so.1.32.0 (needs only
# glibc and libstdc++) as
#
#   DIR/libonnxruntime.so.1.32.0   and the link   DIR/libonnxruntime.so
#
#   scripts/fetch-onnxruntime.sh [DIR]    # DIR defaults to .cache/onnxruntime in the repository
#
# Prints the library's path. The wheel's Python tag does not matter (the library is the
# same C API); the cp311 manylinux_2_28 x86_64 file is pinned so that its hash is fixed.
set -euo pipefail

VERSION="1.32.0"
WHEEL="onnxruntime-${VERSION}-cp311-cp311-manylinux_2_28_x86_64.whl"
# Measured on the wheel downloaded from PyPI.
SHA256="5a34fc4dfeb5a7b4a74c95dcba1e773d722abda720b474edf1b0c419dc6d163d"
MEMBER="onnxruntime/capi/libonnxruntime.so.${VERSION}"
NAME="libonnxruntime.so.${VERSION}"

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
dir="${1:-$repo/.cache/onnxruntime}"
mkdir -p "$dir"
target="$dir/$NAME"

if [[ -f "$target" && -f "$dir/.wheel-sha256" && "$(cat "$dir/.wheel-sha256")" == "$SHA256" ]]; then
    ln -sfn "$NAME" "$dir/libonnxruntime.so"
    echo "$dir/libonnxruntime.so"
    exit 0
fi

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

python3 -m pip download --quiet --no-deps --only-binary=:all: \
    --python-version 3.11 --implementation cp --abi cp311 --platform manylinux_2_28_x86_64 \
    "onnxruntime==${VERSION}" -d "$tmp" >&2
wheel="$tmp/$WHEEL"
if [[ ! -f "$wheel" ]]; then
    echo "fetch-onnxruntime: pip did not bring $WHEEL (got: $(ls "$tmp"))" >&2
    exit 1
fi
got="$(python3 -c 'import hashlib, sys
h = hashlib.sha256()
with open(sys.argv[1], "rb") as f:
    for chunk in iter(lambda: f.read(1 << 20), b""):
        h.update(chunk)
print(h.hexdigest())' "$wheel")"
if [[ "$got" != "$SHA256" ]]; then
    echo "fetch-onnxruntime: sha256 mismatch for $WHEEL: expected $SHA256, got $got" >&2
    exit 1
fi
python3 - "$wheel" "$MEMBER" "$tmp/$NAME" <<'PY'
import shutil, sys, zipfile
wheel, member, out = sys.argv[1:]
with zipfile.ZipFile(wheel) as z, z.open(member) as src, open(out, "wb") as dst:
    shutil.copyfileobj(src, dst)
PY
chmod 755 "$tmp/$NAME"
# Same file system as the target, then rename: never a half-written library.
cp "$tmp/$NAME" "$target.tmp.$$"
mv -f "$target.tmp.$$" "$target"
ln -sfn "$NAME" "$dir/libonnxruntime.so"
echo "$SHA256" > "$dir/.wheel-sha256"
echo "$dir/libonnxruntime.so"
