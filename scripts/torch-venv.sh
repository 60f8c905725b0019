#!/usr/bin/env bash
# PyTorch on the CPU, as the reference beside burn in `cargo bench --bench train`:
# a venv .cache/venv-torch with the PyPI wheel torch==2.15.0. That wheel pulls about 5 GB of
# CUDA libraries (PyPI has no CPU-only build for Linux), so it is made only for the benchmark,
# never by setup.sh or the tests. Idempotent: a complete venv with the same pin is kept.
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
CACHE=${FACEREEL_CACHE:-$ROOT/.cache}
TORCH=torch==2.15.0
VENV=$CACHE/venv-torch
MARK="$VENV/.facereel-complete"
if [ -f "$MARK" ] && [ "$(cat "$MARK")" = "$TORCH" ]; then
  exit 0
fi
echo "facereel: making $VENV with $TORCH from PyPI (about 5 GB with its CUDA wheels; once)" >&2
rm -rf "$VENV"
python3 -m venv "$VENV"
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --only-binary=:all: "$TORCH"
"$VENV/bin/python" -c 'import torch; torch.ones(1)' # fails loudly if the wheel does not load here
echo "$TORCH" > "$MARK"
