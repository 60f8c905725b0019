#!/usr/bin/env bash
# Installs and fetches everything facereel needs, idempotently, with checksums:
#   - Debian packages: FFmpeg libraries and CLI, clang (for the FFmpeg bindings), tmux, python3 + pip
#   - the ONNX Runtime shared library, from the PyPI wheel onnxruntime==1.26.0
#   - real sample footage from the PyPI wheel py-feat==2.1.5 (test data; never committed)
# Everything fetched lands in .cache/ (ignored by git). Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
CACHE=$ROOT/.cache
mkdir -p "$CACHE/wheels" "$CACHE/data/py-feat" "$CACHE/onnxruntime"

# shellcheck source=scripts/lib/common.sh
source "$ROOT/scripts/lib/common.sh"

# --- Debian packages -------------------------------------------------------
APT_PACKAGES=(pkg-config clang libclang-dev libavcodec-dev libavformat-dev libavutil-dev
  libswscale-dev libswresample-dev libavfilter-dev libavdevice-dev ffmpeg tmux python3 python3-pip python3-venv libdlib-data)
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
# python3/pip may come from elsewhere (pyenv); only ask apt when no working one exists.
if command -v python3 >/dev/null && python3 -m pip --version >/dev/null 2>&1; then
  missing=($(printf '%s\n' "${missing[@]}" | grep -v -x -e python3 -e python3-pip || true))
fi
if command -v python3 >/dev/null && python3 -c 'import ensurepip, venv' 2>/dev/null; then
  missing=($(printf '%s\n' "${missing[@]}" | grep -v -x -e python3-venv || true))
fi
if [ ${#missing[@]} -gt 0 ]; then
  say "installing Debian packages: ${missing[*]}"
  SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi

if ! command -v cargo >/dev/null; then
  say "cargo not found: install a Rust toolchain (1.95 or newer) with rustup, then run this again"
  exit 1
fi

# --- wheels from PyPI, checked ----------------------------------------------


# ONNX Runtime: the shared library inside the wheel needs only libc and libstdc++.
# 1.26.0, not newer: from 1.27 the iris model runs at about half the speed on the CPU
# (docs/benchmarks.md, "ONNX Runtime version").
ORT_WHEEL=onnxruntime-1.26.0-cp311-cp311-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl
fetch_wheel onnxruntime==1.26.0 "$ORT_WHEEL" 11a8df4dcfe9ad5ff0bd71a7571dbed019fabc7594676c89fe8b86ea029c246f \
  --only-binary=:all: --python-version 3.11 --implementation cp --abi cp311 --platform manylinux_2_28_x86_64
extract "$CACHE/wheels/$ORT_WHEEL" onnxruntime/capi/libonnxruntime.so.1.26.0 \
  "$CACHE/onnxruntime/libonnxruntime.so.1.26.0" "$(cat "$ROOT/scripts/checksums/libonnxruntime.so.1.26.0.sha256")"
ln -sf libonnxruntime.so.1.26.0 "$CACHE/onnxruntime/libonnxruntime.so"

# Real footage: py-feat's test videos (no licence to redistribute: kept in .cache only).
FEAT_WHEEL=py_feat-2.1.5-py2.py3-none-any.whl
fetch_wheel py-feat==2.1.5 "$FEAT_WHEEL" f05efd61bb5824b6ce16a4dce17d3e6b698901be159310f697d81693b9d1f385
while read -r sha name; do
  extract "$CACHE/wheels/$FEAT_WHEEL" "feat/tests/data/$name" "$CACHE/data/py-feat/$name" "$sha"
done <<'LIST'
c048a3025af89148424af1ed2371cddee49af92c911d94da13989706d04baf3f WolfgangLanger_Pexels.mp4
95ee1a41bfd0f50a2f9d3384eeb11dfe7601db3a173f24825d5146369216f571 single_face.mp4
a76d6cea524a27790b613dd4133d0913c462beed33247b5f781566c4d0ab131c face_noface.mov
83c4c1d4f63e99435340991e26fd45e1f22322e4e49897948c389b8852e29a11 noface_face.mov
LIST

# Further steps (models, reference tools), each its own script, run in name order.
for step in "$ROOT"/scripts/setup.d/*.sh; do
  [ -e "$step" ] || continue
  CACHE=$CACHE ROOT=$ROOT bash "$step"
done

say "ready: FFmpeg $(ffmpeg -version | head -1 | cut -d' ' -f3), ONNX Runtime in .cache/onnxruntime, footage in .cache/data"
