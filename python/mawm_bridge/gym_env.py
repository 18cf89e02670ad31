"""Any gymnasium environment with rgb_array rendering, resized to 64x64."""

import gymnasium as gym
import numpy as np

from .frames import to_64


class GymEnv:
    def __init__(self, env_id: str, seed: int):
        if env_id not in gym.registry:
            raise ValueError(f"unknown gymnasium id '{env_id}'")
        self.env_id = env_id
        self.env = gym.make(env_id, render_mode="rgb_array")
        self.seed = int(seed)
        space = self.env.action_space
        if isinstance(space, gym.spaces.Discrete):
            self.kind = "discrete"
            self.n = int(space.n)
        elif isinstance(space, gym.spaces.Box):
            self.kind = "continuous"
            self.low = space.low.astype(np.float64)
            self.high = space.high.astype(np.float64)
        else:
            raise ValueError(f"{env_id}: unsupported action space {space}")
        self._first = True

    def action_space(self):
        if self.kind == "discrete":
            return {"kind": "discrete", "n": self.n}
        return {"kind": "continuous", "low": [-1.0] * len(self.low), "high": [1.0] * len(self.high)}

    def protocol(self):
        return {"id": f"gym:{self.env_id}", "suite": "gymnasium", "frame": [64, 64, 3], "gymnasium": gym.__version__}

    def reset(self, seed=None):
        s = int(seed) % (2**31) if seed is not None else (self.seed if self._first else None)
        self._first = False
        self.env.reset(seed=s)
        return to_64(self.env.render())

    def step(self, action):
        if self.kind == "discrete":
            a = int(action)
        else:
            a = self.low + (np.clip(np.asarray(action, dtype=np.float64), -1, 1) + 1) * 0.5 * (self.high - self.low)
        _, r, term, trunc, _ = self.env.step(a)
        return to_64(self.env.render()), float(r), bool(term), bool(trunc)

    def close(self):
        self.env.close()
