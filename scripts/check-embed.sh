#!/usr/bin/env bash
# mawm-core as a library outside this workspace: copies examples/embed to a temporary
# directory, builds it there with only tch's libtorch settings (LIBTORCH, LIBTORCH_CXX11_ABI=1;
# no .cargo/config.toml, no path into the workspace but the dependency itself) and runs it: its
# own Env, a short training with a checkpoint, then a Policy loaded back. The binary runs without
# LD_LIBRARY_PATH (its build.rs calls mawm_build::link_libtorch). The workspace's target
# directory is shared so that most dependencies are not compiled again.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
cp -r "$root/examples/embed/." "$tmp/"
sed "s|@MAWM@|$root|g" "$tmp/Cargo.toml.in" > "$tmp/Cargo.toml"
rm "$tmp/Cargo.toml.in"
# Feature pins (as in crates/mawm-cli/Cargo.toml): the workspace's other members ask for more
# features of these crates than mawm-core does (mcap's and prost's derive macros, numpy, mcap's
# zstdmt and png's flate2 settings, which tch's zip reaches too), and each feature set is its
# own artifact, so without them this build would compile the proc macros' syn stack, serde, zip
# and tch, and everything built on them, a second time. They add nothing to what mawm-core
# compiles to, and the example (examples/embed/Cargo.toml.in) stays without them. (mawm-core
# and mawm-build are still compiled again here: outside the workspace cargo gives these path
# dependencies other artifact names; mawm-core's fused kernels are not, their objects are reused
# from the workspace's build by crates/mawm-kernels/build/kernel_cache.rs.)
# zstd-sys on both sides of the host/target split (crates/mawm-cli/Cargo.toml says why).
zstd_pin='zstd-sys = { version = "2", default-features = false, features = ["zstdmt"] }'
sed -i '/^mawm-core = /a num-complex = "0.4"\nnum-integer = "0.1"\nnum-traits = { version = "0.2", features = ["i128"] }\nserde_core = "1"\nflate2 = { version = "1", features = ["runtime_detection"] }\nsimd-adler32 = "0.3"\n'"$zstd_pin" "$tmp/Cargo.toml"
sed -i '/^mawm-build = /a proc-macro2 = { version = "1", features = ["span-locations"] }\nsyn2 = { package = "syn", version = "2", features = ["extra-traits", "fold", "full", "visit"] }\nsyn3 = { package = "syn", version = "3", features = ["extra-traits", "full", "visit-mut"] }\n'"$zstd_pin" "$tmp/Cargo.toml"
cp "$root/Cargo.lock" "$tmp/Cargo.lock"
cd "$tmp"
# Only the documented setting; everything else from a clean environment of cargo variables.
env -u LD_LIBRARY_PATH LIBTORCH="$root/.venv/libtorch" LIBTORCH_CXX11_ABI=1 CARGO_TARGET_DIR="$root/target" \
  cargo build -q
env -u LD_LIBRARY_PATH "$root/target/debug/embed-example"
echo "check-embed: mawm-core builds and runs outside the workspace" >&2
