"""Synthetic scenes for the input-layer tests: a box standing on a table, seen whole or from above."""

from __future__ import annotations

import numpy as np
import pytest

BOX_CENTRE = np.array([0.05, 0.02, 0.05])  # metres, table frame (table top z = 0)
BOX_SIZE = np.array([0.06, 0.04, 0.10])


def box_surface(rng: np.random.Generator, centre: np.ndarray, size: np.ndarray, n: int) -> np.ndarray:
    """``n`` points on the five faces of a box standing on z = 0 (no bottom face), ``(n, 3)``."""
    p = rng.uniform(-0.5, 0.5, (n, 3)) * size
    axis = rng.choice([0, 0, 1, 1, 2], n)  # sides twice as likely as the top
    sign = np.where(axis == 2, 0.5, rng.choice([-0.5, 0.5], n))
    p[np.arange(n), axis] = sign * size[axis]
    return p + centre


def table_scene(
    seed: int = 0, n_table: int = 12000, n_box: int = 4000, n_outliers: int = 0, half: float = 0.25, noise: float = 0.001
) -> tuple[np.ndarray, np.ndarray]:
    """A box on a table in the table frame: ``(points (N, 3), is_box (N,))``."""
    rng = np.random.default_rng(seed)
    table = np.c_[rng.uniform(-half, half, (n_table, 2)), rng.normal(0.0, noise, n_table)]
    box = box_surface(rng, BOX_CENTRE, BOX_SIZE, n_box)
    box += rng.normal(0.0, noise, box.shape)
    outliers = rng.uniform([-half, -half, -0.2], [half, half, 0.4], (n_outliers, 3))
    pts = np.concatenate([table, box, outliers])
    is_box = np.r_[np.zeros(n_table, bool), np.ones(n_box, bool), np.zeros(n_outliers, bool)]
    return pts, is_box


def random_pose_matrix(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A random rotation ``(3, 3)`` and translation ``(3,)``."""
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q, rng.uniform(-0.5, 0.5, 3)


@pytest.fixture
def scene():
    return table_scene


@pytest.fixture
def random_pose():
    return random_pose_matrix
