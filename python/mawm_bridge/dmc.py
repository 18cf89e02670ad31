"""DeepMind Control (spec section 2.3): suite.load(domain, task, task_kwargs={'random': seed}),
pixels only, 64x64 from camera 0 (quadruped: 2), action repeat 2, 1000-frame episodes
(500 agent steps, truncation only), actions in [-1, 1] mapped onto the action-spec bounds."""

import os

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

TASKS = [
    "acrobot_swingup", "cartpole_balance", "cartpole_balance_sparse", "cartpole_swingup",
    "cartpole_swingup_sparse", "cheetah_run", "cup_catch", "finger_spin", "finger_turn_easy",
    "finger_turn_hard", "hopper_hop", "hopper_stand", "pendulum_swingup", "quadruped_run",
    "quadruped_walk", "reacher_easy", "reacher_hard", "walker_run", "walker_stand", "walker_walk",
]


def split_task(name: str):
    if name not in TASKS:
        domain, _, task = name.partition("_")
        from dm_control import suite

        if (("ball_in_cup" if domain == "cup" else domain), task) not in suite.ALL_TASKS:
            raise ValueError(f"unknown DeepMind Control task '{name}'; valid: " + ", ".join(TASKS))
    domain, _, task = name.partition("_")
    if domain == "cup":
        domain = "ball_in_cup"
    return domain, task


class DmcEnv:
    def __init__(self, name: str, seed: int, repeat: int = 2, size: int = 64):
        from dm_control import suite

        name, _, shift = name.partition("@")
        self.name = name
        domain, task = split_task(name)
        self.domain, self.task = domain, task
        self.shift = None
        if shift:
            from .dmc_shift import DmcShift

            self.shift = DmcShift(shift, seed)
        self.env = suite.load(domain, task, task_kwargs={"random": int(seed)})
        self.camera = 2 if domain == "quadruped" else 0
        self.repeat = repeat
        self.size = size
        spec = self.env.action_spec()
        self.low = spec.minimum.astype(np.float64)
        self.high = spec.maximum.astype(np.float64)
        self.seed = int(seed)

    def action_space(self):
        return {"kind": "continuous", "low": [-1.0] * len(self.low), "high": [1.0] * len(self.high)}

    def protocol(self):
        import dm_control
        import mujoco

        return {
            "id": f"dmc:{self.name}",
            "suite": "dmc",
            "domain": self.domain,
            "task": self.task,
            "camera": self.camera,
            "action_repeat": self.repeat,
            "episode_frames": 1000,
            "frame": [self.size, self.size, 3],
            "mujoco_gl": os.environ.get("MUJOCO_GL"),
            "dm_control": getattr(dm_control, "__version__", "unknown"),
            "mujoco": mujoco.__version__,
            **({"shift": {"name": self.shift.mode, "source": self.shift.source}} if self.shift else {}),
        }

    def _render(self):
        img = self.env.physics.render(self.size, self.size, camera_id=self.camera)
        if self.shift is not None:
            img = self.shift.frame(self.env.physics, img, self.camera)
        return np.ascontiguousarray(img, dtype=np.uint8)

    def reset(self, seed=None):
        if seed is not None:
            from dm_control import suite

            self.env = suite.load(self.domain, self.task, task_kwargs={"random": int(seed) % (2**31)})
        if self.shift is not None:
            self.shift.reset(self.env, self.domain)
        self.env.reset()
        return self._render()

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        a = self.low + (np.clip(a, -1.0, 1.0) + 1.0) * 0.5 * (self.high - self.low)
        total = 0.0
        last = False
        for _ in range(self.repeat):
            ts = self.env.step(a)
            total += float(ts.reward or 0.0)
            if ts.last():
                last = True
                break
        # DMC tasks here never terminate (discount stays 1); episodes end by truncation.
        terminated = last and ts.discount == 0.0
        return self._render(), total, bool(terminated), bool(last and not terminated)

    def close(self):
        pass
