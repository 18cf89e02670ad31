#!/usr/bin/env bash
# One-time, idempotent set-up for mawm: a project-local venv (.venv) with the pinned Python
# packages (python/requirements.txt), whose torch wheel also provides the libtorch that tch links.
# Re-running it when nothing changed takes well under a second.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
venv="$root/.venv"
req="$root/python/requirements.txt"
cons="$root/python/constraints.txt"
stamp="$venv/.mawm-setup-stamp"

say() { printf 'mawm setup: %s\n' "$*" >&2; }
pip_install() { "$venv/bin/python" -m pip install --disable-pip-version-check --progress-bar off -q "$@"; }

pick_python() {
  for cand in "${MAWM_PYTHON:-}" python3.11 python3.12 python3.10 python3; do
    [ -n "$cand" ] || continue
    if command -v "$cand" >/dev/null 2>&1 &&
       "$cand" -c 'import sys, venv; sys.exit(0 if (3, 10) <= sys.version_info[:2] <= (3, 13) else 1)' 2>/dev/null; then
      command -v "$cand"; return 0
    fi
  done
  return 1
}

# What the installed venv must match: the pins, the bridge package's metadata, the base Python.
want="$( { cat "$req" "$cons"; cat "$root/python/pyproject.toml" 2>/dev/null || true; } | sha256sum | cut -d' ' -f1)"
if [ -x "$venv/bin/python" ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && [ -e "$venv/libtorch/lib" ]; then
  say ".venv is up to date (delete .venv to rebuild it)"
  exit 0
fi

if [ ! -x "$venv/bin/python" ]; then
  py=$(pick_python) || { say "need Python 3.10-3.13 with the venv module (set MAWM_PYTHON=/path/to/python)"; exit 1; }
  say "creating .venv with $py ($("$py" --version 2>&1))"
  "$py" -m venv "$venv"
fi

# torch first, and its libtorch linked as soon as it is installed: the Rust build (which needs
# only libtorch and the interpreter) can then start while pip installs the rest (scripts/test.sh
# overlaps them). The constraints pin every version, so two installs give what one would.
# pip's byte-compiling stays on (--no-compile saved 24 s here): where PYTHONDONTWRITEBYTECODE
# is set, as on this project's machines, a module without its .pyc compiles again in every
# process that imports it (the bridge test took 32 s instead of 14).
torch_pin=$(grep -E '^torch==' "$req" || true)
[ -n "$torch_pin" ] || { say "python/requirements.txt pins no torch==VERSION"; exit 1; }
say "installing $torch_pin (first time: a large download; cached afterwards)"
pip_install "$torch_pin" -c "$cons"
# Find torch without importing it (importing costs seconds and is not needed).
torch_dir=$("$venv/bin/python" -c 'import importlib.util, os; print(os.path.dirname(importlib.util.find_spec("torch").origin))')
torch_version=$("$venv/bin/python" -c 'import importlib.metadata as m; print(m.version("torch"))')
case "$torch_version" in
  2.13.0*) ;;
  *) say "torch $torch_version is installed, but tch 0.26 needs torch 2.13.0; delete .venv and re-run"; exit 1 ;;
esac
ln -sfn "$torch_dir" "$venv/libtorch"
say "libtorch $torch_version linked at .venv/libtorch"

say "installing the other pinned packages from python/requirements.txt"
pip_install -r "$req" -c "$cons"
if [ -f "$root/python/pyproject.toml" ]; then
  say "installing the bridge package python/ (editable)"
  pip_install --no-deps --no-build-isolation -e "$root/python"
fi
echo "$want" > "$stamp"
say "done"
