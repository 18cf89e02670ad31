#!/usr/bin/env bash
# mawm-core as a library outside this workspace (issue 14): copies examples/embed to a temporary
# directory, builds it there with only tch's libtorch settings (LIBTORCH, LIBTORCH_CXX11_ABI=1;
# no .cargo/config.toml, no path into the workspace but the dependency itself) and runs it: its
# own Env, a short training with a checkpoint, then a Policy loaded back. The binary runs without
# LD_LIBRARY_PATH (its build.rs calls mawm_build::link_libtorch). The workspace's target
# directory is shared so that the dependencies are not rebuilt (only mawm-core is, ≈ 20 s).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
cp -r "$root/examples/embed/." "$tmp/"
sed "s|@MAWM@|$root|g" "$tmp/Cargo.toml.in" > "$tmp/Cargo.toml"
rm "$tmp/Cargo.toml.in"
cp "$root/Cargo.lock" "$tmp/Cargo.lock"
cd "$tmp"
# Only the documented setting; everything else from a clean environment of cargo variables.
env -u LD_LIBRARY_PATH LIBTORCH="$root/.venv/libtorch" LIBTORCH_CXX11_ABI=1 CARGO_TARGET_DIR="$root/target" \
  cargo build -q
env -u LD_LIBRARY_PATH "$root/target/debug/embed-example"
echo "check-embed: mawm-core builds and runs outside the workspace" >&2
