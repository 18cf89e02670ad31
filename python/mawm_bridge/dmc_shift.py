"""DMC-GB2's colour shifts for DeepMind Control (`dmc:<task>@color_easy`, `@color_hard`):
each episode the floor's checker colours, the body material and the sky take one of the 100
colour sets DMC-GB2 publishes for the mode (data/dmcgb2_colors.json, with its source), applied
by editing the suite's material and skybox assets and reloading the physics before the
episode starts. As in DMC-GB2 the first set is numpy's RandomState(seed).randint(100) for the
environment's seed, and each reset takes the next. Only what is drawn changes: the model's
bodies, joints and the task's randomness are the same, so are the rewards."""

import json
import os
import xml.etree.ElementTree as ET

import numpy as np

MODES = ("color_easy", "color_hard")
_DATA = os.path.join(os.path.dirname(__file__), "data", "dmcgb2_colors.json")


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
    def __init__(self, mode, seed):
        if mode not in MODES:
            raise ValueError(f"unknown DeepMind Control shift '{mode}'; valid: " + ", ".join(MODES))
        with open(_DATA) as f:
            data = json.load(f)
        self.mode = mode
        self.source = data["source"]
        self.colors = data[mode.split("_")[1]]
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
