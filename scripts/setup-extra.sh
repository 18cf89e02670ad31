#!/usr/bin/env bash
# Adds an optional extra to the project venv: `ray` (python/requirements-ray.txt, the Ray
# executor of `mawm study run`) or `tensorboard` (python/requirements-tensorboard.txt, the reader
# the TensorBoard test checks our event files with). Run after scripts/setup.sh (`make setup-ray`
# / `make setup-tensorboard` do both). Idempotent: well under a second when done.
set -euo pipefail
cd "$(dirname "$0")/.."
extra="${1:?usage: setup-extra.sh ray|tensorboard}"
case "$extra" in
  ray) module=ray; size="~90 MB" ;;
  tensorboard) module=tensorboard; size="~60 MB" ;;
  *) echo "setup-extra.sh: unknown extra \`$extra\` (expected ray or tensorboard)" >&2; exit 2 ;;
esac
venv="$(pwd)/.venv"
req="$(pwd)/python/requirements-$extra.txt"
cons="$(pwd)/python/constraints.txt"
stamp="$venv/.mawm-$extra-stamp"
want="$(cat "$req" "$cons" | sha256sum | cut -d' ' -f1)"
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  printf 'mawm setup-%s: installed (%s)\n' "$extra" "$(grep "^$module==" "$req")" >&2
  exit 0
fi
printf 'mawm setup-%s: installing the pinned packages of python/requirements-%s.txt (%s)\n' "$extra" "$extra" "$size" >&2
"$venv/bin/python" -m pip install --disable-pip-version-check --progress-bar off -q -r "$req" -c "$cons"
"$venv/bin/python" -c "import $module; print('mawm setup-$extra:', '$module', $module.__version__, 'ready')" >&2
echo "$want" > "$stamp"
