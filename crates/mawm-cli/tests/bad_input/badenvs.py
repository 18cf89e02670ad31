"""Environments of a user's own that misbehave, loaded by the bad-input corpus as `py:badenvs:<Class>`."""
import numpy as np

class Base:
    def __init__(self, seed):
        self.t = 0
    def action_space(self):
        return {"kind": "discrete", "n": 2}
    def protocol(self):
        return {"id": "py:badenvs:" + type(self).__name__}
    def reset(self, seed=None):
        self.t = 0
        return np.zeros((64, 64, 3), np.uint8)
    def step(self, action):
        self.t += 1
        return np.full((64, 64, 3), self.t % 255, np.uint8), 0.0, False, self.t >= 10

class Raises(Base):
    def step(self, action):
        if self.t >= 3:
            raise RuntimeError("simulator exploded")
        return super().step(action)

class WrongShape(Base):
    def step(self, action):
        return np.zeros((32, 32, 3), np.uint8), 0.0, False, False

class WrongDtype(Base):
    def step(self, action):
        return np.zeros((64, 64, 3), np.float32), 0.0, False, False

class NanReward(Base):
    def step(self, action):
        frame, _, term, trunc = super().step(action)
        return frame, float("nan"), term, trunc

class BadReset(Base):
    def reset(self, seed=None):
        return "not a frame"

def no_frames(seed):
    import gymnasium as gym
    return gym.make("CartPole-v1")

def cartpole(seed):
    import gymnasium as gym
    return gym.make("CartPole-v1", render_mode="rgb_array")
