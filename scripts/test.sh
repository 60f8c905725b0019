#!/usr/bin/env bash
# Every test: set up (packages, ONNX Runtime, real footage), check formatting
# and lints, then run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo fmt --check
cargo clippy --workspace --all-targets --quiet -- -D warnings
cargo test --workspace --lib --bins --tests
