"""Gripper point clouds for the learned energy model (thesis §5.3.2: "the gripper cloud")."""

from __future__ import annotations

import numpy as np

from shapegrasp.geometry.cloud import farthest_point_indices

__all__ = ["gripper_clouds"]


def gripper_clouds(gripper, n: int) -> np.ndarray:
    """``(P, n, 3)``: each preshape's full surface G, farthest-point subsampled, in its TCP frame.

    Memoised on the gripper (the subsampling costs about 0.1 s for the Franka Hand, which every
    hybrid plan would otherwise pay again); each call returns its own copy.
    """
    cache = gripper.__dict__.setdefault("_energy_clouds", {})
    if n not in cache:
        out = []
        for p in gripper.preshapes:
            idx = farthest_point_indices(p.points_G, n)
            pts = p.points_G[idx]
            if len(pts) < n:
                pts = np.resize(pts, (n, 3))
            out.append(pts - p.tcp)
        cache[n] = np.stack(out)
    return cache[n].copy()
