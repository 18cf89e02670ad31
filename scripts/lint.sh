#!/usr/bin/env bash
# `make lint` (and the first part of `make test`): formatting, clippy on every target and the
# libraries' docs, all with warnings denied, no function over 80 lines outside tests; and no
# dated note or issue number in the sources (measurements live in docs/, history in git log).
set -euo pipefail
cd "$(dirname "$0")/.."
if grep -rnE '\b(19|20)[0-9]{2}-[01][0-9]-[0-3][0-9]\b|\b[Ii]ssues? #?[0-9]+\b' crates/*/src; then
  echo "lint: the lines above carry a date or an issue number; say what and why in the code," >&2
  echo "      put measurements in docs/ and history in the commit message" >&2
  exit 1
fi
cargo fmt --all --check
# No function over 80 lines outside tests (clippy.toml sets the threshold; it counts code
# lines, not comments or blank lines); the tests' and benches' own lints below.
cargo clippy --workspace --lib --bins --examples -- -D warnings -D clippy::too_many_lines
cargo clippy --workspace --tests --benches -- -D warnings
# mawm-core without its fused kernels (everything on ATen) builds too.
cargo clippy -p mawm-core --no-default-features --lib -- -D warnings
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --lib
