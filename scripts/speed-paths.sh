#!/usr/bin/env bash
# Whether each CPU speed path earns its place: for every preset and path, `mawm bench update`
# with every path on and with that one path off (`--without PATH`), run alternately in one
# sitting with the same binary, N pairs each; prints a markdown table of the medians' ratios
# (off / on: above 1 means the path makes that step faster) for the update and the acting step.
#
#   scripts/speed-paths.sh [--pairs N] [--presets tiny,small] [--paths a,b] [-- BENCH_ARGS...]
#
# A path stays if it makes some preset's update or acting ≥ 3 % faster (docs/speed.md).
set -euo pipefail
cd "$(dirname "$0")/.."
pairs=3
presets=tiny,small
paths=""
while [ $# -gt 0 ]; do
  case "$1" in
    --pairs) pairs=$2; shift 2 ;;
    --presets) presets=$2; shift 2 ;;
    --paths) paths=$2; shift 2 ;;
    --) shift; break ;;
    *) echo "usage: $0 [--pairs N] [--presets P,Q] [--paths a,b] [-- BENCH_ARGS...]" >&2; exit 2 ;;
  esac
done
cargo build --release -q -p mawm-cli
bin=target/release/mawm
if [ -z "$paths" ]; then
  # The names, from the binary's own error for an unknown one.
  # (It exits non-zero, so the pipeline tolerates that.)
  paths=$( ("$bin" bench update --without '?' 2>&1 || true) | sed -n 's/.*the paths are //p' | tr -d ' ')
  [ -n "$paths" ] || { echo "speed-paths: could not list the paths" >&2; exit 1; }
fi
out=$(mktemp -d)
echo "speed-paths: results in $out" >&2
for preset in ${presets//,/ }; do
  for path in ${paths//,/ }; do
    for i in $(seq 1 "$pairs"); do
      echo "speed-paths: $preset $path pair $i/$pairs" >&2
      "$bin" bench update --json --preset "$preset" "$@" >"$out/$preset.$path.on.$i.json"
      "$bin" bench update --json --preset "$preset" --without "$path" "$@" >"$out/$preset.$path.off.$i.json"
    done
  done
done
.venv/bin/python - "$out" "$pairs" "$presets" "$paths" "$(git rev-parse --short HEAD)" <<'PY'
import json, statistics, sys
out, pairs, presets, paths, sha = sys.argv[1], int(sys.argv[2]), sys.argv[3].split(","), sys.argv[4].split(","), sys.argv[5]
def load(p, path, k):
    return [json.load(open(f"{out}/{p}.{path}.{k}.{i}.json")) for i in range(1, pairs + 1)]
print(f"Build {sha}; {pairs} alternating pairs per row; ratio = median with the path off / median with it on")
print()
print("| path | preset | update off/on | per pair | act off/on | per pair |")
print("|---|---|---|---|---|---|")
for path in paths:
    for p in presets:
        on, off = load(p, path, "on"), load(p, path, "off")
        cells = []
        for key in ("update", "act"):
            per = [b[key]["median_s"] / a[key]["median_s"] for a, b in zip(on, off)]
            med = statistics.median(b[key]["median_s"] for b in off) / statistics.median(a[key]["median_s"] for a in on)
            cells += [f"{med:.3f}", ", ".join(f"{x:.2f}" for x in per)]
        print(f"| `{path}` | {p} | " + " | ".join(cells) + " |")
PY
