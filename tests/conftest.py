"""Shared fixtures: scenario construction from dicts and paths to built-in scenes."""

from __future__ import annotations

import copy
import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"

BASE = {
    "name": "unit",
    "sim": {"timestep": 0.01, "control_period": 0.1, "steps": 20, "seed": 0, "plant": "linear"},
    "agents": {"count": 3, "dim": 2, "radius": 0.2, "initial": {"kind": "slots"}},
    "formation": {"shape": "circle", "radius": 1.0},
    "reference": {"kind": "straight", "velocity": [0.5, 0.0]},
    "obstacles": [],
    "controller": "lqr",
    "render": {"enabled": False},
}


def make_raw(**sections):
    raw = copy.deepcopy(BASE)
    for k, v in sections.items():
        if isinstance(v, dict) and isinstance(raw.get(k), dict) and k != "reference":
            raw[k] = {**raw[k], **v}
        else:
            raw[k] = v
    return raw


@pytest.fixture
def raw_scenario():
    return make_raw
