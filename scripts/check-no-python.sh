#!/usr/bin/env bash
# The CLI without the Python bridge: `cargo build -p mawm-cli --no-default-features`
# builds with no pyo3 and no libpython, and trains, evaluates and inspects a Rust environment.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build -q -p mawm-cli --no-default-features
bin=target/debug/mawm
if ldd "$bin" | grep -q libpython; then
  echo "check-no-python: $bin links libpython" >&2
  exit 1
fi
run="$(mktemp -d)/run"
trap 'rm -rf "$(dirname "$run")"' EXIT
MAWM_THREADS=1 "$bin" train --steps 30 --out "$run" --preset tiny --device cpu \
  --set train.prefill=20 --set train.batch_size=2 --set train.batch_length=8 \
  --set train.pretrain=2 --set train.eval_episodes=1 >/dev/null 2>&1
MAWM_THREADS=1 "$bin" eval --run "$run" --episodes 1 --device cpu >/dev/null
"$bin" inspect "$run/log.mcap" >/dev/null
if "$bin" train --env atari:pong --steps 5 --out "$run-atari" 2>/dev/null; then
  echo "check-no-python: a Python environment trained without the bridge" >&2
  exit 1
fi
echo "check-no-python: mawm without the Python bridge builds, trains, evaluates and inspects dot" >&2
