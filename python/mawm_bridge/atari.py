"""Atari 100k protocol (spec section 2.2): ALE with frameskip 1 and no sticky actions, our own
action repeat 4 with a max-pool over the last two frames, 0-29 random no-ops at reset, life loss
ignored, unclipped rewards, the minimal action set, 108k-frame cap (27,000 agent steps),
64x64 RGB with area interpolation."""

import gymnasium as gym
import numpy as np

from .frames import to_64

GAMES = [
    "Alien", "Amidar", "Assault", "Asterix", "BankHeist", "BattleZone", "Boxing", "Breakout",
    "ChopperCommand", "CrazyClimber", "DemonAttack", "Freeway", "Frostbite", "Gopher", "Hero",
    "Jamesbond", "Kangaroo", "Krull", "KungFuMaster", "MsPacman", "Pong", "PrivateEye", "Qbert",
    "RoadRunner", "Seaquest", "UpNDown",
]


def canonical_game(name: str) -> str:
    """'pong', 'ms_pacman', 'MsPacman', 'ALE/Pong-v5' -> the ALE game name."""
    n = name
    if n.startswith("ALE/"):
        n = n[4:]
    if n.endswith("-v5"):
        n = n[:-3]
    key = n.replace("_", "").replace("-", "").lower()
    for g in GAMES:
        if g.lower() == key:
            return g
    # Any other ALE game is allowed if gymnasium knows it.
    camel = "".join(p.capitalize() for p in n.replace("-", "_").split("_")) if "_" in n or n.islower() else n
    env_id = f"ALE/{camel}-v5"
    if env_id in gym.registry:
        return camel
    raise ValueError(f"unknown Atari game '{name}'; the Atari 100k games are: " + ", ".join(GAMES))


class AtariEnv:
    def __init__(self, game: str, seed: int, repeat: int = 4, noops: int = 30, max_frames: int = 108_000):
        import ale_py  # noqa: F401  (registers the ALE environments)

        gym.register_envs(ale_py)
        self.game = canonical_game(game)
        self.env_id = f"ALE/{self.game}-v5"
        self.env = gym.make(
            self.env_id,
            frameskip=1,
            repeat_action_probability=0.0,
            full_action_space=False,
            obs_type="rgb",
            max_num_frames_per_episode=max_frames,
        )
        self.ale = self.env.unwrapped.ale
        self.repeat = repeat
        self.noops = noops
        self.max_steps = max_frames // repeat
        self.rng = np.random.default_rng(seed)
        self.n_actions = int(self.env.action_space.n)
        self.steps = 0
        self._seed = int(seed)
        self._seeded = False
        self._buf = [None, None]

    def action_space(self):
        return {"kind": "discrete", "n": self.n_actions}

    def protocol(self):
        import ale_py

        return {
            "id": f"atari:{self.game}",
            "gym_id": self.env_id,
            "suite": "atari100k",
            "frameskip": 1,
            "action_repeat": self.repeat,
            "max_pool_last": 2,
            "sticky_action_probability": 0.0,
            "full_action_space": False,
            "noop_max": self.noops - 1,
            "life_loss_terminal": False,
            "reward_clipping": False,
            "max_agent_steps": self.max_steps,
            "frame": [64, 64, 3],
            "resize": "cv2.INTER_AREA",
            "ale_py": ale_py.__version__,
            "gymnasium": gym.__version__,
        }

    def _screen(self):
        return self.ale.getScreenRGB()

    def reset(self, seed=None):
        if seed is not None:
            self.rng = np.random.default_rng(int(seed))
            self.env.reset(seed=int(seed) % (2**31))
            self._seeded = True
        elif not self._seeded:
            self.env.reset(seed=self._seed % (2**31))
            self._seeded = True
        else:
            self.env.reset()
        n = int(self.rng.integers(self.noops))
        for _ in range(n):
            _, _, term, trunc, _ = self.env.step(0)
            if term or trunc:
                self.env.reset()
        self.steps = 0
        return to_64(self._screen())

    def step(self, action: int):
        total = 0.0
        term = trunc = False
        frames = []
        for i in range(self.repeat):
            _, r, term, trunc, _ = self.env.step(int(action))
            total += float(r)
            if i >= self.repeat - 2:
                frames.append(self._screen())
            if term or trunc:
                break
        if not frames:
            frames.append(self._screen())
        obs = frames[0] if len(frames) == 1 else np.maximum(frames[0], frames[1])
        self.steps += 1
        truncated = bool(trunc) or (self.steps >= self.max_steps and not term)
        return to_64(obs), total, bool(term), truncated

    def close(self):
        self.env.close()
