#!/usr/bin/env bash
# `make test`: lints, the whole test suite, the build without the Python bridge and the build as
# a dependency outside the workspace — arranged so that a 2-core machine is kept busy.
#
# The `dot` learning test (crates/mawm-core/tests/learning.rs, 4,551 updates: the longest test by far) runs in
# the background while everything else runs beside it, every process on one libtorch thread: a
# training on two threads gains only ~1.5x from the second core, and two-thread OpenMP regions
# on a core that another process holds wait for each other, so one thread each finishes
# soonest. Its output is kept in a log and printed at the end; any failure fails the script.
# The Ray and TensorBoard extras (needed only to run tests) install while its binary builds.
set -euo pipefail
cd "$(dirname "$0")/.."
# The fused CPU kernels are part of what is tested: a build or CPU without them fails the
# build script and every kernel test, naming the kernel (elsewhere those tests skip, saying so).
export MAWM_REQUIRE_KERNELS=1
logs="$(mktemp -d)"
# An interrupted run does not leave the background jobs training.
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$logs"' EXIT
elapsed() { echo "test.sh: $1 ($(( $(date +%s) - start )) s)" >&2; }
start=$(date +%s)

# On a fresh clone set-up takes minutes (~5 GB of wheels unpacked and installed) and keeps about
# one core busy; meanwhile the other compiles, at low priority, the dot test's build below
# (`cargo build` of the same target builds the same artifacts). Set-up installs torch first and
# links its libtorch at once; until then the rustc wrapper holds back the crates that need it
# (MAWM_SETUP_RUNNING: it waits while this marker exists) and the other crates compile. After
# set-up the build goes on at normal priority. --keep-going and a log only: the build below
# repeats any error. Where set-up has already run there is nothing to overlap.
prebuild=""
if [ ! -e .venv/libtorch/lib/libtorch_cpu.so ]; then
  touch "$logs/setup-running"
  MAWM_SETUP_RUNNING="$logs/setup-running" nice -n 10 \
    cargo build --workspace --test learning --keep-going >"$logs/prebuild" 2>&1 &
  prebuild=$!
fi
bash scripts/setup.sh
rm -f "$logs/setup-running"
elapsed "set-up done"
if [ -n "$prebuild" ]; then
  # Best effort (lowering a nice value needs the privilege to): cargo and its compilers back at
  # normal priority for the part of the build that now runs alone.
  renice -n 0 -p "$prebuild" $(pgrep -P "$prebuild" 2>/dev/null) >/dev/null 2>&1 || true
  wait "$prebuild" || true
  elapsed "the build that overlapped set-up stopped"
fi
cargo fmt --all --check
(bash scripts/setup-extra.sh ray && bash scripts/setup-extra.sh tensorboard) >"$logs/extras" 2>&1 &
extras=$!

# The dot test's binary first, so that it starts as soon as possible; the lints, the rest of the
# test build and the suite follow on the other core while it trains. `--workspace` makes it the
# very binary that `cargo test --workspace` builds (`-p mawm` alone would unify the
# dependencies' features differently and compile much of the tree a second time).
cargo test --workspace --no-run --test learning --message-format=json-render-diagnostics >"$logs/build.json"
learning=$(grep -o '"executable":"[^"]*/deps/learning-[^"]*"' "$logs/build.json" |
  sed 's/"executable":"\(.*\)"/\1/' | tail -n 1)
[ -x "$learning" ] || { echo "test.sh: could not find the learning test binary" >&2; exit 1; }
# One libtorch thread for every test (MAWM_THREADS for mawm's own choice, OMP_NUM_THREADS for
# libtorch's default), unless the caller chose.
export MAWM_THREADS="${MAWM_THREADS:-1}" OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
elapsed "the dot learning test built; it runs in the background (its log at the end)"
"$learning" --exact learns_the_dot_task --nocapture >"$logs/dot" 2>&1 &
dot=$!
# The dot test is the critical path: everything started from here on (cargo's two compiler jobs,
# the suite's test threads) runs at a lower priority, so that they share the other core instead
# of taking turns with the dot test on both. Raising one's own nice value needs no privilege.
renice -n 10 -p $$ >/dev/null 2>&1 || true

bash scripts/lint.sh
elapsed "lints passed"
if ! wait "$extras"; then
  cat "$logs/extras" >&2
  echo "test.sh: installing the Ray and TensorBoard extras failed (above)" >&2
  exit 1
fi
cat "$logs/extras" >&2

export MAWM_REQUIRE_RAY=1 MAWM_REQUIRE_TENSORBOARD=1
cargo test --workspace --no-run
elapsed "the rest of the tests built"
status=0
cargo test --workspace -- --skip learns_the_dot_task || status=1
elapsed "the suite but the dot test finished"
bash scripts/check-no-python.sh || status=1
elapsed "check-no-python finished"
bash scripts/check-embed.sh || status=1
elapsed "the rest of the suite finished; waiting for the dot learning test"

dot_status=0
wait "$dot" || dot_status=1
echo "---- the dot learning test (crates/mawm-core/tests/learning.rs, one libtorch thread) ----" >&2
cat "$logs/dot" >&2
if [ "$dot_status" -ne 0 ]; then
  echo "test.sh: the dot learning test failed (above)" >&2
  status=1
fi
[ "$status" -eq 0 ] || { echo "test.sh: FAILED" >&2; exit 1; }
elapsed "all passed"
