"""Synthetic cluttered tables for the input-layer tests: boxes on a table as one depth view sees them.

Each box's five faces (no bottom) are sampled, the faces turned away from the viewpoint and the
points inside another box (where two boxes touch) are dropped: what a sensor above the -x edge of
the table sees, without ray casting.
"""

from __future__ import annotations

import numpy as np

VIEWPOINT = np.array([-0.45, 0.0, 0.45])  # metres, table frame: above the robot-side edge


def box_view(rng: np.random.Generator, centre, size, density: float = 2.5e5, viewpoint=VIEWPOINT) -> np.ndarray:
    """Points ``(N, 3)`` on the faces of a box standing on z = 0 that face ``viewpoint``."""
    centre, size = np.asarray(centre, float), np.asarray(size, float)
    out = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            if axis == 2 and sign < 0:
                continue  # the bottom stands on the table
            normal = np.zeros(3)
            normal[axis] = sign
            face_c = centre + normal * size / 2
            if normal @ (viewpoint - face_c) <= 0:
                continue  # turned away from the sensor
            other = [a for a in range(3) if a != axis]
            n = int(density * size[other[0]] * size[other[1]])
            p = np.tile(face_c, (n, 1))
            for a in other:
                p[:, a] += rng.uniform(-0.5, 0.5, n) * size[a]
            out.append(p)
    return np.concatenate(out)


def clutter_scene(boxes, seed: int = 0, half: float = 0.3, noise: float = 0.0005, n_table: int = 20000):
    """A table with ``boxes`` (list of (centre, size)) in the table frame: ``(points, labels)``
    with label -1 on the table and k on box k. Points inside another box are dropped."""
    rng = np.random.default_rng(seed)
    table = np.c_[rng.uniform(-half, half, (n_table, 2)), np.zeros(n_table)]
    inside_any = np.zeros(n_table, bool)
    for c, s in boxes:
        inside_any |= np.all(np.abs(table[:, :2] - np.asarray(c)[:2]) < np.asarray(s)[:2] / 2, axis=1)
    parts, labels = [table[~inside_any]], [np.full((~inside_any).sum(), -1)]
    for k, (c, s) in enumerate(boxes):
        p = box_view(rng, c, s)
        keep = np.ones(len(p), bool)
        for j, (c2, s2) in enumerate(boxes):
            if j != k:
                keep &= ~np.all(np.abs(p - np.asarray(c2)) < np.asarray(s2) / 2 + 1e-4, axis=1)
        parts.append(p[keep])
        labels.append(np.full(keep.sum(), k))
    pts = np.concatenate(parts)
    pts = pts + rng.normal(0.0, noise, pts.shape)
    return pts, np.concatenate(labels)
