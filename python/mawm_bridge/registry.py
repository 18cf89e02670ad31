"""Environment ids: 'atari:pong' / 'ALE/Pong-v5', 'dmc:cheetah_run', 'gym:CartPole-v1', and
'py:<module>:<factory>' for an environment of your own (importable, e.g. via PYTHONPATH):
either an object with mawm's protocol or a gymnasium-style environment."""

import importlib

from . import atari, dmc


def make(env_id: str, seed: int):
    if env_id.startswith("atari:"):
        return atari.AtariEnv(env_id[len("atari:"):], seed)
    if env_id.startswith("ALE/"):
        return atari.AtariEnv(env_id, seed)
    if env_id.startswith("dmc:"):
        return dmc.DmcEnv(env_id[len("dmc:"):], seed)
    if env_id.startswith("gym:"):
        from .gym_env import GymEnv

        return GymEnv(env_id[len("gym:"):], seed)
    if env_id.startswith("py:"):
        module, _, cls = env_id[len("py:"):].rpartition(":")
        if not module or not cls:
            raise ValueError(f"'{env_id}': expected py:<module>:<Class>, e.g. py:my_envs:Corridor")
        try:
            factory = getattr(importlib.import_module(module), cls)
        except AttributeError:
            raise ValueError(f"'{env_id}': module '{module}' has no '{cls}'") from None
        env = factory(seed)
        # A mawm-protocol object has an action_space() method; anything else is taken as a
        # gymnasium-style environment, under gym:<id>'s frame protocol.
        if callable(getattr(env, "action_space", None)):
            return env
        from .gym_env import GymEnv

        return GymEnv(env_id, seed, env=env)
    raise ValueError(
        f"unknown environment '{env_id}'; use atari:<game> (e.g. atari:pong or ALE/Pong-v5), "
        "dmc:<domain>_<task> (e.g. dmc:cheetah_run), gym:<gymnasium id> or py:<module>:<Class>"
    )


def list_envs():
    return {
        "atari": [f"atari:{g}" for g in atari.GAMES],
        "dmc": [f"dmc:{t}" for t in dmc.TASKS],
    }


def protocol_versions():
    import importlib.metadata as md

    out = {}
    for pkg in ["ale-py", "dm-control", "mujoco", "gymnasium", "opencv-python-headless", "numpy"]:
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = None
    return out
