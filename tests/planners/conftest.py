"""Synthetic scenes for the planner tests."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from shapegrasp.io.prepare import prepare


def box_scene(size=(0.05, 0.04, 0.06), partial=True, seed=0, table_half=0.15):
    """Points of a box standing on a table at z = 0 (only the faces a camera at -x, +z sees)."""
    box = trimesh.creation.box(extents=size)
    box.apply_translation([0.0, 0.0, size[2] / 2])
    pts, fi = trimesh.sample.sample_surface(box, 6000, seed=seed)
    n = box.face_normals[fi]
    cam = np.array([-0.5, -0.1, 0.45])
    keep = ((cam - pts) * n).sum(1) > 0 if partial else np.ones(len(pts), bool)
    pts = pts[keep & (pts[:, 2] > 1e-4)]
    g = np.mgrid[-table_half:table_half:0.005, -table_half:table_half:0.005].reshape(2, -1).T
    table = np.c_[g, np.zeros(len(g))]
    inside = (np.abs(table[:, 0]) < size[0] / 2) & (np.abs(table[:, 1]) < size[1] / 2)
    return np.r_[pts, table[~inside]], cam


@pytest.fixture(scope="session")
def box_input():
    pts, cam = box_scene()
    return prepare(pts, table="z0", viewpoint=cam)
