"""Shared test configuration.

Derived data (gripper SDFs, decomposed objects) is cached in the pytest cache folder so that a
fresh clone builds it once per run and never touches the user's ~/.cache.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

_CACHE = Path(__file__).resolve().parent.parent / ".pytest_cache" / "shapegrasp"
os.environ.setdefault("SHAPEGRASP_CACHE", str(_CACHE))
torch.set_num_threads(min(2, os.cpu_count() or 1))


# --- sim harness fixtures (tests/sim, tests/data) -------------------------------------------
import pytest  # noqa: E402


@pytest.fixture(scope="session")
def sim_gripper():
    """``sim_gripper(name)``: a built-in gripper, loaded once per session."""
    from shapegrasp.grippers import load_gripper

    cache = {}

    def get(name: str = "franka"):
        if name not in cache:
            cache[name] = load_gripper(name)
        return cache[name]

    return get


@pytest.fixture(scope="session")
def box_scene(sim_gripper):
    """``box_scene(gripper, extents, mass)``: a harness scene with a box object (memoised)."""
    from shapegrasp.data.objects import make_box
    from shapegrasp.sim.scene import Scene

    cache = {}

    def get(gripper: str = "franka", extents=(0.05, 0.05, 0.05), mass: float = 0.1):
        key = (gripper, tuple(extents), mass)
        if key not in cache:
            cache[key] = Scene(make_box(extents, mass), sim_gripper(gripper))
        return cache[key]

    return get


# --- end of sim harness fixtures ------------------------------------------------------------
