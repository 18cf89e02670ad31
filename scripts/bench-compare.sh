#!/usr/bin/env bash
# Side-by-side speed comparison of an earlier commit and the working tree, in one sitting.
#
#   scripts/bench-compare.sh BASE_REV [--pairs N] [-- BENCH_ARGS...]
#
# These machines drift by up to 2x from one day (or hour) to the next, so absolute times
# taken at different moments mean nothing: every speed claim is a ratio of two binaries run
# alternately on the same machine. This script
#   1. builds BASE_REV's release `mawm` in a git worktree and the working tree's
#      (scripts/build-base.sh);
#   2. runs `mawm bench update --json BENCH_ARGS` with each binary N times (default 3),
#      alternating base, new, base, new, ..., and prints the medians, the ratio base/new for
#      every step kind and each pair's own ratio;
#   3. says when the sitting was too noisy for the ratio to mean much: when one step kind's
#      pair ratios spread by more than 10 % (max/min), or the fp32 matmul rate that each run
#      measures for itself moved by more than 10 % between runs (another load on the host; the
#      same binary's medians then move by as much). Run more pairs, or again later.
# BASE_REV must have `mawm bench update` (any commit from the one that added it on); it may
# also be the path of a `mawm` binary kept from before a change, which is used as it is.
# Example: scripts/bench-compare.sh HEAD~1 --pairs 3 -- --preset small --threads 2
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)

[ $# -ge 1 ] || { echo "usage: $0 BASE_REV [--pairs N] [-- BENCH_ARGS...]" >&2; exit 2; }
base_rev=$1
shift
pairs=3
if [ "${1:-}" = "--pairs" ]; then
    pairs=$2
    shift 2
fi
[ "${1:-}" = "--" ] && shift
if [ -f "$base_rev" ] && [ -x "$base_rev" ]; then
    base_bin=$(realpath "$base_rev")
    sha=$base_bin
    cargo build --release -p mawm-cli >&2
else
    base_bin=$(bash scripts/build-base.sh "$base_rev")
    sha=$(git rev-parse --verify "$base_rev^{commit}")
    sha=${sha:0:10}
fi
new_bin="$root/target/release/mawm"
out=$(mktemp -d)
for i in $(seq 1 "$pairs"); do
    echo "bench-compare: pair $i/$pairs" >&2
    "$base_bin" bench update --json "$@" >"$out/base-$i.json"
    "$new_bin" bench update --json "$@" >"$out/new-$i.json"
done
.venv/bin/python - "$out" "$pairs" "$sha" <<'EOF'
import json, statistics, sys
out, pairs, sha = sys.argv[1], int(sys.argv[2]), sys.argv[3]
runs = {k: [json.load(open(f"{out}/{k}-{i}.json")) for i in range(1, pairs + 1)] for k in ("base", "new")}
r0 = runs["new"][0]
print(f"preset {r0['preset']}, mode {r0['mode']}, device {r0['device']}, {r0['threads']} threads, "
      f"batch {r0['batch_size']} x {r0['batch_length']}; {pairs} alternating pairs, medians (base = {sha})")
print(f"{'step':<16}{'base':>12}{'new':>12}{'base/new':>10}  per pair")
noisy = []
for key, name, unit in [("world_model", "world model", 1), ("actor_critic", "actor-critic", 1),
                        ("update", "update (both)", 1), ("act", "act (B = 1)", 1000)]:
    b = statistics.median(r[key]["median_s"] for r in runs["base"]) * unit
    n = statistics.median(r[key]["median_s"] for r in runs["new"]) * unit
    u = "ms" if unit == 1000 else "s"
    per = [rb[key]["median_s"] / rn[key]["median_s"] for rb, rn in zip(runs["base"], runs["new"])]
    print(f"{name:<16}{b:>10.4f} {u:<1}{n:>10.4f} {u:<1}{b / n:>9.2f}x  "
          + ", ".join(f"{x:.2f}" for x in per))
    if max(per) / min(per) > 1.10:
        noisy.append(f"{name} pair ratios {min(per):.2f}-{max(per):.2f}")
for k in ("base", "new"):
    mm = statistics.median(r["matmul_gflops"] for r in runs[k])
    wm = statistics.median(r["world_model_fraction_of_matmul"] for r in runs[k])
    rss = statistics.median(r["peak_rss_mib"] or 0 for r in runs[k])
    print(f"{k}: matmul {mm:.0f} GFLOP/s, world model at {wm * 100:.0f} % of it, peak RSS {rss:.0f} MiB")
rates = [r["matmul_gflops"] for k in runs for r in runs[k]]
if max(rates) / min(rates) > 1.10:
    noisy.append(f"the runs' matmul rates {min(rates):.0f}-{max(rates):.0f} GFLOP/s")
if noisy:
    print("bench-compare: a noisy sitting (" + "; ".join(noisy) + "): the ratios above are "
          "uncertain by about as much; run more pairs, or again when the machine is quiet")
EOF
rm -rf "$out"
