#!/usr/bin/env bash
# The datasets of studies/wm-real.toml: for each environment a random-policy training set of
# 20,000 agent steps (seed 0) in data/<env> and a held-out set of 5,000 (seed 1) in
# data/<env>-heldout; then the same held-out trajectories recorded under the visual shifts of
# the study (same seed, same actions and states, other pixels) in
# data/<env>-<shift>-heldout. Interrupted, it continues where it stopped (`mawm data record`
# resumes).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p mawm-cli
mawm=target/release/mawm
atari_shifts="palette"
dmc_shifts="color_easy color_hard moving_bg_hard color_moving_bg_hard"
for env in atari:pong atari:breakout atari:boxing atari:freeway dmc:cartpole_swingup dmc:finger_spin; do
  dir="data/${env//:/-}"
  "$mawm" data record --env "$env" --steps 20000 --seed 0 --out "$dir"
  "$mawm" data record --env "$env" --steps 5000 --seed 1 --out "$dir-heldout"
done
for env in atari:pong atari:breakout atari:boxing atari:freeway dmc:cartpole_swingup dmc:finger_spin; do
  case "$env" in atari:*) shifts=$atari_shifts ;; *) shifts=$dmc_shifts ;; esac
  for s in $shifts; do
    "$mawm" data record --env "$env@$s" --steps 5000 --seed 1 --out "data/${env//:/-}-$s-heldout"
  done
done
