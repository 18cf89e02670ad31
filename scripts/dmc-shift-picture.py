"""Draws docs/shifts-dmc.png: frames of DeepMind Control tasks clean and under every shift
(rows: cartpole_swingup and finger_spin, each at two steps; columns: clean, then each mode).

    .venv/bin/python scripts/dmc-shift-picture.py [OUT.png]
"""

import os
import sys

import cv2
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "python"))
from mawm_bridge.dmc import DmcEnv  # noqa: E402
from mawm_bridge.dmc_shift import MODES  # noqa: E402

TASKS = ("cartpole_swingup", "finger_spin")
STEPS = (5, 25)
SCALE = 3


def frames(task, mode, seed=3):
    env = DmcEnv(task + (f"@{mode}" if mode else ""), seed)
    rng = np.random.RandomState(0)
    out = {0: env.reset()}
    for t in range(1, max(STEPS) + 1):
        out[t] = env.step(rng.uniform(-1, 1, size=len(env.low)))[0]
    return [out[t] for t in STEPS]


def main():
    path = sys.argv[1] if len(sys.argv) > 1 else "docs/shifts-dmc.png"
    modes = (None,) + MODES
    rows = []
    for task in TASKS:
        cols = [frames(task, m) for m in modes]
        for k in range(len(STEPS)):
            rows.append(np.concatenate([np.pad(c[k], ((2, 2), (2, 2), (0, 0)), constant_values=255) for c in cols], axis=1))
    grid = np.concatenate(rows, axis=0)
    grid = np.kron(grid, np.ones((SCALE, SCALE, 1), dtype=np.uint8))
    cv2.imwrite(path, cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))
    print(f"{path}: columns clean, " + ", ".join(MODES) + f"; rows {TASKS} at steps {STEPS}")


if __name__ == "__main__":
    main()
