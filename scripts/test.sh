#!/usr/bin/env bash
# Every test: set up (packages, ONNX Runtime, real footage), check formatting
# and lints, then run the whole test suite: every crate's unit tests, then
# the integration tests (tests/tests.rs) in two tiers, the synthetic one
# first (docs/testing.md).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo fmt --check
cargo clippy --workspace --all-targets --features fault-hooks --quiet -- -D warnings
# The fault hooks (facereel_core::fault) let the tests stop an export, a
# training run or the TUI at a chosen point; no other build has them.
cargo test --workspace --lib --bins --features fault-hooks
cargo test --test tests --features fault-hooks -- synthetic:: --skip real_footage
cargo test --test tests --features fault-hooks -- real:: real_footage
