#!/usr/bin/env bash
# The main job on the sample footage: set up, build, make a sample catalog
# from real footage (py-feat's WolfgangLanger_Pexels.mp4 cut into a `closed`
# and an `open` clip, plus single_face.mp4 as a second actor), decode it at
# 30 fps with the face stage (landmarks, iris, alignment, pose per frame),
# print the coverage status, export the labelled data set of aligned crops
# to .cache/sample/dataset, train and evaluate a small blink model, train the
# landmarks-to-weights network on synthetic data of the default character and score it on the
# sample's faces, list the models, retarget clips with
# both, and, on a terminal, open the TUI on the sample catalog with them. The catalog
# is rebuilt every run at .cache/sample/facereel.db; open it yourself with --db afterwards.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo build --release --quiet
# Where cargo put the build: target/, or CARGO_TARGET_DIR (taken from here if relative).
TARGET=${CARGO_TARGET_DIR:-target}
[[ $TARGET == /* ]] || TARGET=$PWD/$TARGET
BIN=$TARGET/release/facereel
DATA=$PWD/.cache/data/py-feat
OUT=$PWD/.cache/sample
rm -rf "$OUT" && mkdir -p "$OUT"
export FACEREEL_DB=$OUT/facereel.db
W=$DATA/WolfgangLanger_Pexels.mp4
"$BIN" init --min-takes 1
"$BIN" actor add pexels-woman --notes "py-feat WolfgangLanger_Pexels.mp4"
"$BIN" actor add py-feat-man --notes "py-feat single_face.mp4"
"$BIN" session add sample --date "$(date +%F)" --notes "sample catalog from py-feat test footage"
# Source frames 24-140 (eyes closed) and 156-430 (eyes open) at 23.976 fps.
"$BIN" import "$W" --actor pexels-woman --session sample --label closed --take 1 --from 1.0 --to 5.8
"$BIN" import "$W" --actor pexels-woman --session sample --label open --take 1 --from 6.5 --to 17.9
"$BIN" import "$DATA/single_face.mp4" --actor py-feat-man --session sample --label open --take 1
"$BIN" decode
"$BIN" clips
echo
"$BIN" frames 2 --from 60 --limit 5
echo
"$BIN" status
echo
# The labelled data set of aligned crops, split by actor (loads as a Hugging Face imagefolder).
"$BIN" export --out "$OUT/dataset" --force
echo
# A small blink model on the sample's eye crops (the full ResNet-18 is the default; this one is
# narrow and short so the main job stays quick), its evaluation through ONNX Runtime, and the
# retargeted weights with it. The sample's second actor lands in the validation split.
"$BIN" train blink --restart --width 16 --epochs 3 --lr 1e-3 --out "$OUT/blink.onnx"
echo
"$BIN" eval --model "$OUT/blink.onnx" --split validation
echo
# The landmarks-to-weights network of the default character: synthetic aligned landmarks with
# head poses, identities and half the expressions measured on the sample's own faces, seen
# through the neutral correction, then a short training run.
"$BIN" synth --out "$OUT/synth" --samples 30000 --seed 0 --force
"$BIN" train l2w --data "$OUT/synth" --out "$OUT/l2w.onnx" --seed 0 --epochs 8 --restart
echo
# Its landmark similarity on the sample's real faces (stored as an evaluation run), and the
# models the catalog now knows, with their kinds.
"$BIN" eval-retarget --all --l2w-model "$OUT/l2w.onnx"
echo
"$BIN" models list
echo
MODELS=(--blink-model "$OUT/blink.onnx" --l2w-model "$OUT/l2w.onnx")
"$BIN" retarget 1 "${MODELS[@]}" --format csv --out "$OUT/clip1-weights.csv"
"$BIN" retarget 2 "${MODELS[@]}" --format livelink --out "$OUT/clip2-livelink.csv"
echo "retargeted weights: $OUT/clip1-weights.csv, a Live Link Face take: $OUT/clip2-livelink.csv"
echo "sample catalog: $FACEREEL_DB  (try: $BIN --db $FACEREEL_DB clips --json)"
if [ -t 0 ] && [ -t 1 ]; then
  # The TUI: 2 for clips, enter to play, ? for every key, q to quit.
  exec "$BIN" tui "${MODELS[@]}"
fi
