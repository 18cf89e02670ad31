"""Visual shifts for DeepMind Control, applied in the simulator (`dmc:<task>@MODE`).

`color_easy`, `color_hard` — DMC-GB2's colour shifts: each episode the floor's checker colours,
the body material and the sky take one of the 100 colour sets DMC-GB2 publishes for the mode
(data/dmcgb2_colors.json, with its source), applied by editing the suite's material and skybox
assets and reloading the physics before the episode starts. As in DMC-GB2 the first set is
numpy's RandomState(seed).randint(100) for the environment's seed, and each reset takes the next.

`moving_bg_easy`, `moving_bg_hard` — mawm's procedural moving background, a stand-in for
DMC-GB2's natural videos (not shipped here): a segmentation render finds the pixels where the
camera sees the sky (easy) or the sky and the floor (hard: every geom drawn with the suite's
`grid` material), and those pixels show a field of three drifting plane waves between two
colours; `hard` also drifts six coloured discs across it, faster. Everything is drawn per
episode from numpy's RandomState(seed), one draw per reset.

`color_moving_bg_easy`, `color_moving_bg_hard` — both: the colour set, then the background.

Only what is drawn changes: the model's bodies, joints and the task's randomness are the same,
so are the rewards."""

import json
import os
import xml.etree.ElementTree as ET

import numpy as np

MODES = (
    "color_easy",
    "color_hard",
    "moving_bg_easy",
    "moving_bg_hard",
    "color_moving_bg_easy",
    "color_moving_bg_hard",
)
_DATA = os.path.join(os.path.dirname(__file__), "data", "dmcgb2_colors.json")
_MOVING_BG_SOURCE = "mawm procedural moving background (not DMC-GB2's videos)"


def _rgb(v):
    return " ".join(f"{x:.6f}" for x in v)


def _edit(xml_bytes, edits):
    """`edits`: (tag, name, attribute, value) applied to the asset XML."""
    root = ET.fromstring(xml_bytes)
    for tag, name, attr, value in edits:
        for el in root.iter(tag):
            if el.get("name") == name:
                el.set(attr, value)
    return ET.tostring(root)


class ColorShift:
    """DMC-GB2's colour sets, one per episode."""

    def __init__(self, level, seed):
        with open(_DATA) as f:
            data = json.load(f)
        self.source = data["source"]
        self.colors = data[level]
        self.index = int(np.random.RandomState(int(seed) % (2**32)).randint(100))

    def apply(self, env, domain):
        """Reloads `env`'s physics with the next colour set."""
        from dm_control.suite import common

        c = self.colors[self.index % len(self.colors)]
        self.index += 1
        model = common.read_model(f"{domain}.xml")
        assets = dict(common.ASSETS)
        assets["./common/materials.xml"] = _edit(
            assets["./common/materials.xml"],
            [
                ("texture", "grid", "rgb1", _rgb(c["grid_rgb1"])),
                ("texture", "grid", "rgb2", _rgb(c["grid_rgb2"])),
                ("material", "self", "rgba", _rgb(c["self_rgb"]) + " 1"),
            ],
        )
        assets["./common/skybox.xml"] = _edit(
            assets["./common/skybox.xml"], [("texture", "skybox", "rgb1", _rgb(c["skybox_rgb"]))]
        )
        env.physics.reload_from_xml_string(model, assets=assets)


class MovingBackground:
    """The procedural moving background behind the sky (easy) or the sky and floor (hard)."""

    WAVES = 3
    DISCS = 6

    def __init__(self, level, seed):
        self.hard = level == "hard"
        self.rng = np.random.RandomState(int(seed) % (2**32))
        self.t = 0
        self.draw = None

    def new_episode(self):
        r = self.rng
        speed = (0.05, 0.15) if self.hard else (0.02, 0.08)
        self.draw = {
            "colours": r.uniform(0, 255, size=(2, 3)),
            "angle": r.uniform(0, 2 * np.pi, size=self.WAVES),
            "freq": r.uniform(1.0, 4.0, size=self.WAVES),
            "speed": r.uniform(*speed, size=self.WAVES),
            "phase": r.uniform(0, 2 * np.pi, size=self.WAVES),
            "disc_pos": r.uniform(0, 1, size=(self.DISCS, 2)),
            "disc_vel": r.uniform(-0.03, 0.03, size=(self.DISCS, 2)),
            "disc_radius": r.uniform(0.05, 0.12, size=self.DISCS),
            "disc_colour": r.uniform(0, 255, size=(self.DISCS, 3)),
        }
        self.t = 0

    def background(self, size):
        """The background at the current step, `size`×`size`×3 float in [0, 255]."""
        d = self.draw
        y, x = np.mgrid[0:size, 0:size] / float(size)
        w = np.zeros((size, size))
        for a, f, s, p in zip(d["angle"], d["freq"], d["speed"], d["phase"]):
            w += np.sin(2 * np.pi * (f * (x * np.cos(a) + y * np.sin(a)) - s * self.t) + p)
        w = 0.5 + 0.5 * w / self.WAVES
        img = w[..., None] * d["colours"][0] + (1 - w[..., None]) * d["colours"][1]
        if self.hard:
            centres = (d["disc_pos"] + d["disc_vel"] * self.t) % 1.0
            for (cy, cx), rad, col in zip(centres, d["disc_radius"], d["disc_colour"]):
                dy = np.minimum(abs(y - cy), 1 - abs(y - cy))
                dx = np.minimum(abs(x - cx), 1 - abs(x - cx))
                img[dy * dy + dx * dx < rad * rad] = col
        return img

    def mask(self, physics, size, camera):
        """Where the camera sees the sky (and, hard, the floor)."""
        import mujoco

        seg = physics.render(size, size, camera_id=camera, segmentation=True)
        ids, kinds = seg[..., 0], seg[..., 1]
        out = ids == -1
        if self.hard:
            model = physics.model
            grid = mujoco.mj_name2id(model.ptr, mujoco.mjtObj.mjOBJ_MATERIAL, "grid")
            geom = kinds == int(mujoco.mjtObj.mjOBJ_GEOM)
            mat = model.geom_matid[np.clip(ids, 0, model.ngeom - 1)]
            out |= geom & (mat == grid) & (grid >= 0)
        return out

    def composite(self, physics, img, camera):
        size = img.shape[0]
        m = self.mask(physics, size, camera)
        out = img.copy()
        out[m] = self.background(size)[m].astype(np.uint8)
        self.t += 1
        return out


class DmcShift:
    """A DeepMind Control shift: colours at each reset, a background on each frame, or both."""

    def __init__(self, mode, seed):
        if mode not in MODES:
            raise ValueError(f"unknown DeepMind Control shift '{mode}'; valid: " + ", ".join(MODES))
        self.mode = mode
        level = mode.rsplit("_", 1)[1]
        self.color = ColorShift(level, seed) if mode.startswith("color") else None
        self.background = MovingBackground(level, seed) if "moving_bg" in mode else None
        sources = []
        if self.color:
            sources.append(self.color.source)
        if self.background:
            sources.append(_MOVING_BG_SOURCE)
        self.source = "; ".join(sources)

    def reset(self, env, domain):
        """Before an episode: the next colour set (a physics reload) and background draw."""
        if self.color is not None:
            self.color.apply(env, domain)
        if self.background is not None:
            self.background.new_episode()

    def frame(self, physics, img, camera):
        """The frame the agent sees."""
        if self.background is None:
            return img
        return self.background.composite(physics, img, camera)
