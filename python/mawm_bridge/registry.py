"""Environment ids: 'atari:pong' / 'ALE/Pong-v5', 'dmc:cheetah_run', 'gym:CartPole-v1'."""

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
    raise ValueError(
        f"unknown environment '{env_id}'; use atari:<game> (e.g. atari:pong or ALE/Pong-v5), "
        "dmc:<domain>_<task> (e.g. dmc:cheetah_run) or gym:<gymnasium id>"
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
