"""Reads a TensorBoard log directory with TensorBoard's own reader and prints one JSON object:
{"scalars": {tag: [[step, value], ...]}, "images": {tag: [[step, width, height], ...]}}.
Used by tests/tensorboard.rs; run with the project venv's Python after `make setup-tensorboard`."""
import json
import sys

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

acc = EventAccumulator(sys.argv[1], size_guidance={"scalars": 0, "images": 0})
acc.Reload()
tags = acc.Tags()
out = {
    "scalars": {t: [[e.step, e.value] for e in acc.Scalars(t)] for t in tags["scalars"]},
    "images": {t: [[e.step, e.width, e.height] for e in acc.Images(t)] for t in tags["images"]},
}
print(json.dumps(out))
