#!/usr/bin/env bash
# Same seed, same values: trains with an earlier commit's `mawm` and the working tree's, side by
# side, and compares everything the two runs logged.
#
#   scripts/same-run.sh BASE_REV [--steps N] [--threads N] [-- TRAIN_ARGS...]
#
# BASE_REV may also be the path of a `mawm` binary built earlier (kept from before a change),
# which is then used as it is.
# A speed-up that claims to compute the same function (the same kernels in another order of
# work, less dispatcher overhead, fewer copies) must leave a seeded training unchanged bit for
# bit. This script builds both binaries (scripts/build-base.sh), runs `mawm train --seed 0
# --steps N --set train.eval_every=N/3 TRAIN_ARGS` with each on one libtorch thread (both at
# once, one core each; one thread keeps a run's arithmetic independent of the machine's load),
# and compares every value of `mawm inspect --csv` but the throughput columns, and the final
# summary but its wall time. Exit 0 when all are equal, 1 (and the first differences) when not.
# Default: 1,500 steps of `dot` at `tiny` (~5 min on 2 cores), the last speed-ups' check.
# `--threads 2` checks the paths that only two intra-op threads take (the predictors and the
# acting step's large layers on two cores); the two runs then go one after the other.
# A change that alters float rounding (a new kernel, another summation order) fails here by
# design: show its equivalence with a tolerance test and re-measure the learning seeds instead.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)

[ $# -ge 1 ] || { echo "usage: $0 BASE_REV [--steps N] [--threads N] [-- TRAIN_ARGS...]" >&2; exit 2; }
base_rev=$1
shift
steps=1500
threads=1
while [ $# -ge 2 ] && { [ "$1" = "--steps" ] || [ "$1" = "--threads" ]; }; do
    case $1 in
        --steps) steps=$2 ;;
        --threads) threads=$2 ;;
    esac
    shift 2
done
[ "${1:-}" = "--" ] && shift
if [ -f "$base_rev" ] && [ -x "$base_rev" ]; then
    base_bin=$(realpath "$base_rev")
else
    base_bin=$(bash scripts/build-base.sh "$base_rev")
fi
new_bin="$root/target/release/mawm"
out=$(mktemp -d)
every=$(( steps / 3 > 0 ? steps / 3 : 1 ))
declare -A pid
# Waits for run $1 and keeps its exit status in $out/$1.status.
reap() {
    local status=0
    wait "${pid[$1]}" || status=$?
    echo "$status" >"$out/$1.status"
}
for k in base new; do
    bin_var="${k}_bin"
    echo "same-run: training with the $k binary ($steps steps, $threads thread(s))" >&2
    MAWM_THREADS=$threads OMP_NUM_THREADS=$threads "${!bin_var}" train --seed 0 --steps "$steps" --device cpu \
        --set "train.eval_every=$every" --out "$out/$k" "$@" >"$out/$k.log" 2>&1 &
    pid[$k]=$!
    # With several threads each, one run at a time (two would spin on each other's cores).
    if [ "$threads" -gt 1 ]; then reap "$k"; fi
done
fail=0
for k in base new; do
    [ -f "$out/$k.status" ] || reap "$k"
    [ "$(cat "$out/$k.status")" = 0 ] || { echo "same-run: the $k run failed (log: $out/$k.log)" >&2; fail=1; }
done
[ $fail -eq 0 ] || exit 2
"$base_bin" inspect "$out/base/log.mcap" --csv "$out/base.csv" >/dev/null
"$new_bin" inspect "$out/new/log.mcap" --csv "$out/new.csv" >/dev/null
.venv/bin/python - "$out" <<'PY'
import csv, json, sys
out = sys.argv[1]
rows = {k: list(csv.DictReader(open(f"{out}/{k}.csv"))) for k in ("base", "new")}
cols = [c for c in rows["new"][0] if c in rows["base"][0] and not c.endswith("_per_sec")]
only = sorted(set(rows["base"][0]) ^ set(rows["new"][0]))
diffs, values = [], 0
if len(rows["base"]) != len(rows["new"]):
    diffs.append(f"row count: base {len(rows['base'])}, new {len(rows['new'])}")
for b, n in zip(rows["base"], rows["new"]):
    for c in cols:
        values += b[c] != "" or n[c] != ""
        if b[c] != n[c]:
            diffs.append(f"step {n['step']}, {c}: base {b[c] or '-'}, new {n[c] or '-'}")
summary = {k: json.load(open(f"{out}/{k}/summary.json")) for k in ("base", "new")}
for s in summary.values():
    s["summary"].pop("wall_secs", None)
if summary["base"] != summary["new"]:
    diffs.append("summary.json differs (beyond wall_secs)")
if only:
    print(f"same-run: columns in one log only (not compared): {', '.join(only)}")
if diffs:
    print(f"same-run: DIFFERENT — {len(diffs)} differences; the first:")
    for d in diffs[:10]:
        print("  " + d)
    print(f"same-run: runs kept in {out}")
    sys.exit(1)
final = summary["new"]["summary"].get("final_eval") or {}
print(f"same-run: identical — {values} logged values over {len(rows['new'])} rows and the summary "
      f"(final evaluation {final.get('mean', 'none')})")
PY
rm -rf "$out"
