#!/usr/bin/env bash
# `make lint` (and the first part of `make test`): formatting, clippy on every target and the
# libraries' docs, all with warnings denied.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo fmt --all --check
cargo clippy --workspace --all-targets -- -D warnings
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --lib
