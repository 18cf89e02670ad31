"""Reading a dataset written by `mawm data record` into numpy arrays (numpy only).

    from mawm_bridge import dataset
    d = dataset.load("data/pong")
    d["frames"].shape      # (rows, 64, 64, 3) uint8, HWC
    d["masks"].shape       # (rows, 64, 64) uint8 in {0, 1}: the motion mask of each frame
    d["actions"], d["rewards"], d["is_first"], d["is_last"], d["is_terminal"]
    d["manifest"]          # the dataset's manifest.json (environment, seed, policy, returns...)

Row t holds o_t, m_t, a_{t-1} and r_t: an episode's first row has a zero action and reward and
an empty mask. Episode files are safetensors files (8-byte little-endian header length, a
JSON header, the raw tensors), read here with numpy alone; each file's CRC-32C is checked by
`mawm`, not here.
"""

import json
import os
import struct

import numpy as np

FORMAT = "mawm-dataset"
VERSION = 1
_DTYPES = {"U8": np.uint8, "F32": np.float32}


def _read_safetensors(path):
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(n))
        data = f.read()
    out = {}
    for name, t in header.items():
        if name == "__metadata__":
            continue
        start, end = t["data_offsets"]
        out[name] = np.frombuffer(data[start:end], dtype=_DTYPES[t["dtype"]]).reshape(t["shape"])
    return out


def manifest(path):
    """The dataset's manifest, after checking its format and version."""
    with open(os.path.join(path, "manifest.json")) as f:
        m = json.load(f)
    if m.get("format") != FORMAT:
        raise ValueError(f"{path}: not a mawm dataset")
    if m.get("version") != VERSION:
        raise ValueError(f"{path}: format version {m.get('version')}; this reader reads {VERSION}")
    return m


def load(path):
    """Every row of the dataset at `path`, concatenated over its episode files."""
    m = manifest(path)
    parts = [_read_safetensors(os.path.join(path, f["file"])) for f in m["files"]]
    cat = lambda k: np.concatenate([p[k] for p in parts]) if parts else np.zeros((0,))  # noqa: E731
    frames = cat("frames").reshape(-1, 64, 64, 3)
    masks = np.unpackbits(cat("masks"), axis=-1, bitorder="little").reshape(-1, 64, 64)
    flags = cat("flags")
    return {
        "frames": frames,
        "masks": masks,
        "actions": cat("actions"),
        "rewards": cat("rewards"),
        "is_first": (flags & 1) != 0,
        "is_terminal": (flags & 2) != 0,
        "is_last": (flags & 4) != 0,
        "manifest": m,
    }
