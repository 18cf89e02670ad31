#!/usr/bin/env python3
"""Writes the reference values that `mawm-core/tests/study_stats.rs` checks `mawm::stats`
against: point estimates and 95 % stratified-bootstrap confidence intervals computed by
rliable (Agarwal et al., 2021), the independent implementation of the same statistics.

rliable is not part of the project's venv. To regenerate the fixture:

    python3 -m venv /tmp/rlvenv
    /tmp/rlvenv/bin/pip install rliable==1.2.0 "pandas<3"
    /tmp/rlvenv/bin/python scripts/rliable_fixture.py > crates/mawm-core/tests/fixtures/rliable_reference.json

The bootstrap is random, so the Rust side matches the intervals up to Monte Carlo error
(the test's tolerance); the point estimates match to rounding.
"""
import json
import sys

import numpy as np
import rliable
from rliable import library as rly
from rliable import metrics

REPS = 50_000

# Score sets shaped (runs, tasks), as rliable takes them. Values are of the kind a study
# produces: final evaluation returns on two tasks, one seed that failed, ties, and a
# human-normalised Atari-like set.
CASES = {
    "dot_two_tasks": {
        "a": [[55.8, 41.0], [54.0, 38.5], [54.9, 44.2], [50.9, 12.0], [8.4, 40.1]],
        "b": [[40.3, 35.0], [52.9, 30.2], [7.0, 33.3], [53.4, 31.9], [6.0, 36.7]],
    },
    "one_task_ties": {
        "a": [[1.0], [2.0], [2.0], [3.0], [5.0], [5.0], [9.0]],
        "b": [[2.0], [2.0], [4.0], [5.0], [1.0]],
    },
    "normalised_three_games": {
        "a": [[0.1, 1.2, -0.05], [0.3, 0.9, 0.02], [0.2, 1.6, 0.0], [0.15, 1.1, 0.4]],
        "b": [[0.05, 0.8, -0.1], [0.2, 1.3, 0.01], [0.1, 0.7, 0.03], [0.12, 1.0, 0.1]],
    },
}

AGGREGATES = {
    "mean": metrics.aggregate_mean,
    "median": metrics.aggregate_median,
    "iqm": metrics.aggregate_iqm,
    "optimality_gap": metrics.aggregate_optimality_gap,
}


def main():
    out = {"rliable": rliable.__version__ if hasattr(rliable, "__version__") else "1.2.0",
           "reps": REPS, "confidence": 0.95, "cases": {}}
    for name, case in CASES.items():
        scores = {k: np.array(v, dtype=np.float64) for k, v in case.items()}
        np.random.seed(0)  # rliable draws its resamples from numpy's global generator
        point, interval = rly.get_interval_estimates(
            scores,
            lambda x: np.array([f(x) for f in AGGREGATES.values()]),
            reps=REPS,
        )
        res = {"scores": case, "aggregates": {}}
        for k in scores:
            res["aggregates"][k] = {
                m: {"point": float(point[k][i]),
                    "ci": [float(interval[k][0][i]), float(interval[k][1][i])]}
                for i, m in enumerate(AGGREGATES)
            }
        np.random.seed(1)
        p_point, p_interval = rly.get_interval_estimates(
            {"a_over_b": [scores["a"], scores["b"]]},
            lambda x, y: np.array([metrics.probability_of_improvement(x, y)]),
            reps=REPS,
        )
        res["probability_of_improvement"] = {
            "point": float(np.ravel(p_point["a_over_b"])[0]),
            "ci": [float(np.ravel(p_interval["a_over_b"][0])[0]),
                   float(np.ravel(p_interval["a_over_b"][1])[0])],
        }
        out["cases"][name] = res
    json.dump(out, sys.stdout, indent=1)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
