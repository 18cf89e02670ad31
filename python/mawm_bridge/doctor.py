"""Checks of `mawm doctor` that need the embedded interpreter: the venv's pins, the packages the
bridge imports, the Atari ROMs, headless DeepMind Control rendering and OpenCV's MOG2.

Each check is a dict: name, ok, detail, fix (the command that repairs it), required.
"""

import importlib
import importlib.metadata as md
import os
import sys


def _check(name, fn, fix, required=True):
    try:
        detail = fn()
        return {"name": name, "ok": True, "detail": str(detail), "fix": None, "required": required}
    except Exception as e:  # noqa: BLE001 — every failure is a finding, reported with its type
        return {"name": name, "ok": False, "detail": f"{type(e).__name__}: {e}", "fix": fix, "required": required}


def _pins(path):
    pins = []
    with open(path) as f:
        for line in f:
            line = line.split("#", 1)[0].strip()
            if "==" in line:
                name, version = line.split("==", 1)
                pins.append((name.strip(), version.strip()))
    return pins


def _compare(path):
    wrong = []
    for name, want in _pins(path):
        try:
            have = md.version(name)
        except md.PackageNotFoundError:
            have = None
        if have != want:
            wrong.append(f"{name} {have or 'missing'} (pinned {want})")
    if wrong:
        raise RuntimeError("; ".join(wrong))
    return f"{len(_pins(path))} pins match"


def _site():
    import numpy

    return os.path.dirname(os.path.dirname(numpy.__file__))


def _imports():
    found = []
    for m in ["numpy", "cv2", "gymnasium", "ale_py", "dm_control", "mujoco"]:
        mod = importlib.import_module(m)
        version = getattr(mod, "__version__", None) or md.version(m.replace("_", "-"))
        found.append(f"{m} {version}")
    return ", ".join(found)


def _atari():
    import ale_py
    import gymnasium as gym

    gym.register_envs(ale_py)
    env = gym.make("ALE/Pong-v5")
    frame, _ = env.reset(seed=0)
    env.close()
    return f"ALE/Pong-v5 resets, frame {tuple(frame.shape)}"


def _dmc():
    from dm_control import suite

    env = suite.load("cartpole", "balance", task_kwargs={"random": 0})
    env.reset()
    img = env.physics.render(64, 64, camera_id=0)
    return f"cartpole_balance renders {tuple(img.shape)} with MUJOCO_GL={os.environ.get('MUJOCO_GL', '')}"


def _mog2():
    import cv2
    import numpy as np

    sub = cv2.createBackgroundSubtractorMOG2()
    mask = sub.apply(np.zeros((64, 64, 3), np.uint8))
    return f"cv2 {cv2.__version__}: MOG2 mask {tuple(mask.shape)}"


def checks(project_root):
    py = os.path.join(project_root, "python")
    out = [
        _check("python", lambda: f"{sys.version.split()[0]} (embedded), packages from {_site()}", "make setup"),
        _check("venv pins", lambda: _compare(os.path.join(py, "requirements.txt")), "make setup"),
        _check("bridge imports", _imports, "make setup"),
        _check("Atari ROMs", _atari, "make setup (ale-py ships the ROMs)"),
        _check("DMC rendering (headless)", _dmc, "install EGL (libegl1) or set MUJOCO_GL=osmesa"),
        _check("OpenCV MOG2", _mog2, "make setup"),
    ]
    ray = os.path.join(py, "requirements-ray.txt")
    if os.path.exists(ray):
        out.append(_check("Ray pins", lambda: _compare(ray), "make setup-ray", required=False))
    return out
