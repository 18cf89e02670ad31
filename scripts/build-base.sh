#!/usr/bin/env bash
# Builds an earlier commit's release `mawm` beside the working tree, for side-by-side checks.
#
#   scripts/build-base.sh BASE_REV      # prints the base binary's path on stdout
#
# Checks BASE_REV out into a git worktree (target/bench-base/src) and builds its release `mawm`
# there (own target directory, sharing the project's .venv); then builds the working tree's
# release `mawm`. Used by bench-compare.sh (speed) and same-run.sh (values).
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)

[ $# -eq 1 ] || { echo "usage: $0 BASE_REV" >&2; exit 2; }
[ -x .venv/bin/python ] || { echo "run 'make setup' first" >&2; exit 2; }

work="$root/target/bench-base"
src="$work/src"
sha=$(git rev-parse --verify "$1^{commit}")
mkdir -p "$work"
if [ -d "$src" ]; then
    git -C "$src" checkout --quiet --detach "$sha"
else
    git worktree add --quiet --detach "$src" "$sha"
fi
ln -sfn "$root/.venv" "$src/.venv"
echo "build-base: building base $(git log -1 --format='%h %s' "$sha" | cut -c1-70)" >&2
(cd "$src" && CARGO_TARGET_DIR="$work/target" cargo build --release --quiet -p mawm-cli)
echo "build-base: building the working tree" >&2
cargo build --release --quiet -p mawm-cli
echo "$work/target/release/mawm"
