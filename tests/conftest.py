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
