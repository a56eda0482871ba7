"""The object splits, by name and index range (no meshes are built or read here).

``random_urdfs`` objects are split by their index in ``pybullet_data``; household objects by
their seed index within each category (docs/OBJECTS.md). Fixed once: ``test`` and
``household-test`` are never used for tuning.
"""

from __future__ import annotations

__all__ = ["SPLITS", "HOUSEHOLD_SPLITS", "ALL_SPLITS"]

SPLITS: dict[str, tuple[int, int]] = {"train": (0, 600), "val": (600, 800), "test": (800, 1000)}  # [lo, hi) indices
HOUSEHOLD_SPLITS: dict[str, tuple[int, int]] = {  # [lo, hi) seed indices per category
    "household-train": (0, 12),
    "household-val": (12, 16),
    "household-test": (16, 20),
}
ALL_SPLITS = tuple(SPLITS) + tuple(HOUSEHOLD_SPLITS)  # every split name a command accepts
