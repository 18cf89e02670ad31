"""Several environments stepped in parallel by subprocess workers.

Each worker is a separate Python process (multiprocessing, 'spawn' start method) that owns one
environment built by `registry.make`, so every suite keeps exactly the protocol of the single
environment (Atari 100k repeat/max-pool/no-ops, DMC camera and repeat) and the workers never
share a GIL. The parent sends all commands first and then collects the replies; waiting on a
pipe releases the GIL, so the embedding Rust program is not serialised either.

ALE's own `AtariVectorEnv` (C++ threads) was considered: its preprocessing (resize, fire reset,
frame stacking) is its own, so frames would not match the single-env protocol bit for bit.
"""

import multiprocessing as mp
import traceback

import numpy as np


def _worker(conn, env_id, seed):
    # Runs in the child process.
    try:
        from .registry import make

        env = make(env_id, seed)
        conn.send(("ok", (env.action_space(), env.protocol())))
    except BaseException:  # noqa: BLE001 - reported to the parent with its traceback
        conn.send(("err", traceback.format_exc()))
        return
    while True:
        try:
            cmd, arg = conn.recv()
        except (EOFError, OSError, KeyboardInterrupt):
            break  # the parent is gone (or is shutting us down)
        if cmd == "close":
            break
        try:
            if cmd == "reset":
                out = env.reset(arg)
            elif cmd == "step":
                out = env.step(arg)
            else:
                raise ValueError(f"unknown worker command {cmd!r}")
            conn.send(("ok", out))
        except BaseException:  # noqa: BLE001
            conn.send(("err", traceback.format_exc()))
    try:
        env.close()
    except Exception:  # noqa: BLE001 - closing is best effort
        pass


class WorkerError(RuntimeError):
    """An exception inside a worker; the message carries the worker's traceback."""


class VectorEnv:
    """`n` copies of `env_id`, worker i seeded with `seed + i`.

    `python` is the interpreter the workers run (the project venv's); an embedded interpreter's
    `sys.executable` is the host program, so it must be given.
    """

    def __init__(self, env_id: str, n: int, seed: int, python: str):
        if n < 1:
            raise ValueError("a vector environment needs at least one worker")
        ctx = mp.get_context("spawn")
        ctx.set_executable(python)
        self.env_id = env_id
        self.conns, self.procs = [], []
        try:
            for i in range(n):
                parent, child = ctx.Pipe()
                p = ctx.Process(target=_worker, args=(child, env_id, int(seed) + i), daemon=True)
                p.start()
                child.close()
                self.conns.append(parent)
                self.procs.append(p)
            infos = self._collect(range(n), "creating the environment")
        except BaseException:
            self.close()
            raise
        self._space, self._protocol = infos[0]
        self._protocol = dict(self._protocol, workers=n, vectorization="subprocess")

    @property
    def num_envs(self):
        return len(self.conns)

    def action_space(self):
        return self._space

    def protocol(self):
        return self._protocol

    def _collect(self, which, what):
        outs, errors = [], []
        for i in which:
            try:
                status, payload = self.conns[i].recv()
            except EOFError:
                status, payload = "err", f"worker {i} exited unexpectedly"
            if status == "ok":
                outs.append(payload)
            else:
                errors.append(f"worker {i} ({what}):\n{payload}")
                outs.append(None)
        if errors:
            raise WorkerError("\n".join(errors))
        return outs

    def reset(self, which, seeds):
        """Resets the workers in `which` (seeds: None or int each); frames as (k, 64, 64, 3)."""
        which = list(which)
        for i, s in zip(which, seeds):
            self.conns[i].send(("reset", None if s is None else int(s)))
        return np.stack(self._collect(which, "reset"))

    def step(self, actions):
        """Steps every worker with its action; returns (frames (n, 64, 64, 3), rewards,
        terminated, truncated)."""
        if len(actions) != len(self.conns):
            raise ValueError(f"expected {len(self.conns)} actions, got {len(actions)}")
        for c, a in zip(self.conns, actions):
            c.send(("step", a))
        outs = self._collect(range(len(self.conns)), "step")
        frames = np.stack([o[0] for o in outs])
        return (
            frames,
            [float(o[1]) for o in outs],
            [bool(o[2]) for o in outs],
            [bool(o[3]) for o in outs],
        )

    def close(self):
        for c in self.conns:
            try:
                c.send(("close", None))
            except (OSError, BrokenPipeError):
                pass
        for p in self.procs:
            p.join(timeout=5)
            if p.is_alive():
                p.terminate()
        self.conns, self.procs = [], []

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass
