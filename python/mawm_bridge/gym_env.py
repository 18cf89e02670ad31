"""Any gymnasium environment with rgb_array rendering (or image observations), resized to
64x64: a registered id (`gym:<id>`) or an environment object a user's factory returned
(`py:<module>:<factory>`)."""

import gymnasium as gym
import numpy as np

from .frames import to_64


def _is_image(space) -> bool:
    return (
        isinstance(space, gym.spaces.Box)
        and len(space.shape) == 3
        and space.shape[2] == 3
        and space.dtype == np.uint8
    )


class GymEnv:
    def __init__(self, env_id: str, seed: int, env=None):
        if env is None:
            if env_id not in gym.registry:
                raise ValueError(f"unknown gymnasium id '{env_id}'")
            env = gym.make(env_id, render_mode="rgb_array")
            self.id = f"gym:{env_id}"
        else:
            self.id = env_id
        self.env_id = env_id
        self.env = env
        # Frames: the observation itself where it is an RGB image, else the rgb_array render.
        self.image_obs = _is_image(getattr(env, "observation_space", None))
        if not self.image_obs and getattr(env, "render_mode", None) != "rgb_array":
            raise ValueError(
                f"{env_id}: neither image observations (uint8 (H, W, 3)) nor render_mode='rgb_array'; "
                "make it with render_mode='rgb_array'"
            )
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
        return {"id": self.id, "suite": "gymnasium", "frame": [64, 64, 3], "gymnasium": gym.__version__}

    def _frame(self, obs):
        return to_64(obs if self.image_obs else self.env.render())

    def reset(self, seed=None):
        s = int(seed) % (2**31) if seed is not None else (self.seed if self._first else None)
        self._first = False
        obs, _ = self.env.reset(seed=s)
        return self._frame(obs)

    def step(self, action):
        if self.kind == "discrete":
            a = int(action)
        else:
            a = self.low + (np.clip(np.asarray(action, dtype=np.float64), -1, 1) + 1) * 0.5 * (self.high - self.low)
        obs, r, term, trunc, _ = self.env.step(a)
        return self._frame(obs), float(r), bool(term), bool(trunc)

    def close(self):
        self.env.close()
