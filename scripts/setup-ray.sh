#!/usr/bin/env bash
# Adds the optional Ray executor to the project venv (python/requirements-ray.txt); run after
# scripts/setup.sh (`make setup-ray` does both). Idempotent: well under a second when done.
set -euo pipefail
cd "$(dirname "$0")/.."
venv="$(pwd)/.venv"
req="$(pwd)/python/requirements-ray.txt"
stamp="$venv/.mawm-ray-stamp"
want="$(sha256sum "$req" | cut -d' ' -f1)"
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  printf 'mawm setup-ray: Ray is installed (%s)\n' "$(grep '^ray==' "$req")" >&2
  exit 0
fi
printf 'mawm setup-ray: installing the pinned Ray packages from python/requirements-ray.txt (~90 MB)\n' >&2
"$venv/bin/python" -m pip install --disable-pip-version-check --progress-bar off -q -r "$req"
"$venv/bin/python" -c 'import ray; print("mawm setup-ray: ray", ray.__version__, "ready")' >&2
echo "$want" > "$stamp"
