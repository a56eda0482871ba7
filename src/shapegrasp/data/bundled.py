"""Data shipped inside the package: a partial depth view of the `duck` model on a table.

Made by ``scripts/make_bundled_view.py`` with the harness's own camera, so it is exactly what the
planners see in simulation. The cloud is in the harness frame (z up, table top at z = 0).
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import numpy as np

__all__ = ["bundled_view", "bundled_cloud", "BUNDLED_OBJECT"]

BUNDLED_OBJECT = "duck"


def _folder() -> Path:
    return Path(str(resources.files("shapegrasp.data") / "bundled"))


def bundled_view() -> tuple[np.ndarray, dict]:
    """The bundled cloud ``(N, 3)`` and its metadata (object, yaw, scale, viewpoint, camera)."""
    from shapegrasp.io.clouds import read_cloud

    meta = json.loads((_folder() / "duck_view.json").read_text())
    return read_cloud(_folder() / "duck_view.ply"), meta


def bundled_cloud() -> tuple[np.ndarray, np.ndarray, str]:
    """``(points, viewpoint, title)`` of the bundled view."""
    pts, meta = bundled_view()
    return pts, np.asarray(meta["viewpoint"], dtype=np.float64), f"bundled view of {meta['object']}"
