"""Where shapegrasp keeps derived data: gripper SDFs and clouds, convex decompositions."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["cache_dir"]


def cache_dir() -> Path:
    """The cache root: ``$SHAPEGRASP_CACHE``, else ``~/.cache/shapegrasp``."""
    root = os.environ.get("SHAPEGRASP_CACHE")
    return Path(root).expanduser() if root else Path.home() / ".cache" / "shapegrasp"
