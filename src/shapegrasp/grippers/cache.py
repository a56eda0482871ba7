"""Where a gripper's derived data (clouds, SDFs) is cached, and its one-line summary.

Kept apart from :mod:`shapegrasp.grippers.gripper` so that reading a summary (``shapegrasp
grippers``) needs neither torch nor MuJoCo. The summary is written beside the arrays whenever a
gripper is built or loaded from the cache, so it always describes the cached build.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from shapegrasp.grippers.description import GripperDescription
from shapegrasp.paths import cache_dir

__all__ = ["BUILD_VERSION", "build_key", "arrays_path", "summary_path", "read_summary", "write_summary"]

BUILD_VERSION = 8  # bump when the derived data changes meaning (8: self-contacts at each preshape)


def build_key(desc: GripperDescription) -> str:
    """Name, hash of the description and its files, and build version."""
    return f"{desc.name}-{desc.cache_key()}-v{BUILD_VERSION}"


def arrays_path(desc: GripperDescription) -> Path:
    return cache_dir() / "grippers" / f"{build_key(desc)}.npz"


def summary_path(desc: GripperDescription) -> Path:
    return cache_dir() / "grippers" / f"{build_key(desc)}.json"


def read_summary(desc: GripperDescription) -> dict[str, Any] | None:
    """The cached build's summary (name, preshapes, opening, model), or None when not built yet."""
    try:
        s = json.loads(summary_path(desc).read_text())
    except (OSError, ValueError):
        return None
    return s if isinstance(s, dict) and s.get("version") == BUILD_VERSION else None


def write_summary(desc: GripperDescription, summary: dict[str, Any]) -> None:
    path = summary_path(desc)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps({"version": BUILD_VERSION, **summary}, indent=2) + "\n")
        os.replace(tmp, path)
    except OSError:
        pass  # a read-only cache is not an error
