#!/usr/bin/env bash
# The iris model's batch and int8 variants (scripts/iris_variants.py), made from the converted
# float model in a venv of their own with ONNX Runtime's quantisation tool and dlib (for the
# calibration crops' eye corners), all pinned:
#   - iris_landmark_batch.onnx: the float model taking both eyes in one inference; its bytes
#     depend only on the float model and the pins, so it is checked by SHA-256;
#   - iris_landmark_int8.onnx: quantised on calibration crops of the sample footage. Calibration
#     runs the float model, whose last bits may differ between CPUs, so this file is not pinned
#     by checksum: tests/real/face_models.rs measures it against the float model on real footage.
# Run by scripts/setup.sh, which sets CACHE and ROOT. Idempotent: finished steps are skipped.
set -euo pipefail
: "${CACHE:?run through scripts/setup.sh}" "${ROOT:?run through scripts/setup.sh}"

# shellcheck source=scripts/lib/common.sh
source "$ROOT/scripts/lib/common.sh"

MODELS=$CACHE/models
BATCH_SHA=4d6652ace6d0324b061e07968ca6743dcc3b881db437bd41701691f43286435b
QUANT_PINS="onnxruntime==1.23.2 onnx==1.24.0 numpy==2.4.6 protobuf==7.37.1 flatbuffers==26.12.11
  coloredlogs==15.0.1 humanfriendly==10.1 sympy==1.14.0 mpmath==1.3.0 packaging==26.4
  ml_dtypes==0.7.0 dlib-bin==20.0.1.post1"
VENV=$CACHE/venv-quant
INT8_META="$MODELS/iris_landmark_int8.json"
PREDICTOR=/usr/share/dlib/shape_predictor_68_face_landmarks.dat

# A model made by an earlier recipe (full-range weights) is made again.
if ok "$MODELS/iris_landmark_batch.onnx" "$BATCH_SHA" && [ -s "$MODELS/iris_landmark_int8.onnx" ] \
  && grep -q 'reduced range' "$INT8_META" 2>/dev/null; then
  exit 0
fi

MARK="$VENV/.facereel-complete"
pins=$(echo $QUANT_PINS)
if [ ! -f "$MARK" ] || [ "$(cat "$MARK")" != "$pins" ]; then
  say "making the quantisation venv ($pins)"
  rm -rf "$VENV"
  python3 -m venv "$VENV"
  # shellcheck disable=SC2086 # the pins are separate words on purpose
  "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --only-binary=:all: --no-deps $pins
  "$VENV/bin/python" -c 'import onnxruntime.quantization, onnx, numpy, dlib'
  echo "$pins" > "$MARK"
fi

say "making the iris model's batch and int8 variants"
rm -f "$MODELS/iris_landmark_int8.onnx" "$INT8_META"
"$VENV/bin/python" "$ROOT/scripts/iris_variants.py" "$MODELS/iris_landmark.onnx" "$PREDICTOR" "$MODELS" \
  "$CACHE/data/py-feat/WolfgangLanger_Pexels.mp4" "$CACHE/data/py-feat/single_face.mp4" 2>&1 \
  | grep -v -i "warning" || true
check "$MODELS/iris_landmark_batch.onnx" "$BATCH_SHA"
[ -s "$MODELS/iris_landmark_int8.onnx" ] && [ -s "$INT8_META" ] \
  || { say "the int8 iris model was not made (see the output above)"; exit 1; }
