"""Table-plane RANSAC and the object/table split."""

from __future__ import annotations

import numpy as np
import pytest

from shapegrasp.geometry.table import fit_plane_ransac, largest_cluster_near, plane_basis, refine_plane, split_table


def _rotation(seed: int) -> np.ndarray:
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def _scene(seed: int = 0, n_outliers: int = 800) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 5 cm cube on a noisy 50 x 50 cm table, plus outliers, in the table frame (z up).
    Returns points, is_cube and is_outlier masks."""
    rng = np.random.default_rng(seed)
    table = np.c_[rng.uniform(-0.25, 0.25, (6000, 2)), rng.normal(0, 0.0015, 6000)]
    cube = rng.uniform(-0.025, 0.025, (2500, 3))
    face = rng.integers(0, 5, 2500)  # +x -x +y -y top; no bottom face
    axis = np.array([0, 0, 1, 1, 2])[face]
    cube[np.arange(2500), axis] = np.array([0.025, -0.025, 0.025, -0.025, 0.025])[face]
    cube += [0.03, -0.02, 0.025]
    out = rng.uniform([-0.25, -0.25, -0.3], [0.25, 0.25, 0.3], (n_outliers, 3))
    pts = np.concatenate([table, cube, out])
    is_cube = np.r_[np.zeros(6000, bool), np.ones(2500, bool), np.zeros(n_outliers, bool)]
    is_out = np.r_[np.zeros(8500, bool), np.ones(n_outliers, bool)]
    return pts, is_cube, is_out


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ransac_finds_a_tilted_table_with_an_object_and_outliers(seed):
    pts, _, _ = _scene(seed)
    R, t = _rotation(seed + 10), np.array([0.3, -0.1, 0.8])
    pts_c = pts @ R.T + t  # the scene as a camera sees it
    fit = fit_plane_ransac(pts_c, threshold=0.005, iterations=256, seed=seed)
    assert fit is not None
    normal, d, inliers = fit
    true_n, true_d = R[:, 2], float(R[:, 2] @ t)
    if normal @ true_n < 0:
        normal, d = -normal, -d
    assert _angle_deg(normal, true_n) < 1.0
    assert abs(d - true_d) < 0.002
    assert abs(np.linalg.norm(normal) - 1) < 1e-12
    assert inliers[:6000].mean() > 0.95 and inliers[6000:8500].mean() < 0.1


def test_ransac_is_deterministic_and_handles_degenerate_input():
    pts, _, _ = _scene(0)
    a, b = fit_plane_ransac(pts, seed=7), fit_plane_ransac(pts, seed=7)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[2], b[2])
    assert fit_plane_ransac(pts[:2]) is None
    line = np.outer(np.linspace(0, 1, 50), [1.0, 2.0, 3.0])  # collinear: every hypothesis degenerate
    assert fit_plane_ransac(line) is None


def test_refine_plane_is_exact_on_a_plane():
    rng = np.random.default_rng(0)
    p = np.c_[rng.normal(size=(100, 2)), np.zeros(100)] @ _rotation(3).T + 0.2
    n, d = refine_plane(p)
    np.testing.assert_allclose(np.abs(p @ n - d), 0, atol=1e-12)


@pytest.mark.parametrize("viewpoint", [None, "camera"])
def test_split_puts_the_object_above_and_orients_the_normal(viewpoint):
    pts, is_cube, is_out = _scene(0, n_outliers=0)
    R, t = _rotation(5), np.array([0.0, 0.1, 0.6])
    pts_c = pts @ R.T + t
    vp = None if viewpoint is None else R @ np.array([-0.3, 0.0, 0.5]) + t
    split = split_table(pts_c, viewpoint=vp, seed=0)
    assert split is not None
    assert _angle_deg(split.normal, R[:, 2]) < 1.0 and split.normal @ R[:, 2] > 0  # points up
    np.testing.assert_array_equal(split.object_mask & ~is_cube, False)  # nothing but cube points above
    assert split.object_mask[is_cube].mean() > 0.85  # all of the cube but its lowest 5 mm
    assert split.table_mask[:6000].mean() > 0.99 and not (split.table_mask & split.object_mask).any()
    h = split.heights(pts_c)
    assert (h[split.object_mask] > 0.005).all()


def test_split_with_a_given_plane_flips_a_downward_normal():
    pts, is_cube, _ = _scene(0, n_outliers=0)
    split = split_table(pts, plane=(np.array([0, 0, -2.0]), 0.0))
    np.testing.assert_allclose(split.normal, [0, 0, 1])
    assert split.object_mask[is_cube].mean() > 0.85
    kept = split_table(pts, plane=(np.array([0, 0, -1.0]), 0.0), orient=False)
    assert not kept.object_mask[is_cube].any()  # the + side is below the table: no cube there


def test_no_dominant_plane_gives_none():
    rng = np.random.default_rng(0)
    sphere = rng.normal(size=(3000, 3))
    sphere = 0.05 * sphere / np.linalg.norm(sphere, axis=1, keepdims=True)
    assert split_table(sphere) is None
    # A full box: its largest face is a plane, but no wider than the box itself.
    box = rng.uniform(-0.5, 0.5, (6000, 3))
    axis = rng.integers(0, 3, 6000)
    box[np.arange(6000), axis] = rng.choice([-0.5, 0.5], 6000)
    assert split_table(box * [0.1, 0.1, 0.02]) is None
    assert split_table(rng.uniform(-0.1, 0.1, (500, 3))) is None  # a blob of noise


def test_cluster_keeps_the_component_nearest_the_centre():
    pts, is_cube, _ = _scene(0, n_outliers=0)
    rng = np.random.default_rng(1)
    clutter = rng.uniform([0.2, 0.2, 0.01], [0.24, 0.24, 0.05], (600, 3))  # another object near a corner
    specks = rng.uniform([-0.2, 0.1, 0.2], [-0.19, 0.11, 0.21], (5, 3))  # a few flying pixels
    scene = np.concatenate([pts, clutter, specks])
    split = split_table(scene, seed=0)
    assert split.object_mask[: len(pts)][is_cube].mean() > 0.85
    assert not split.object_mask[len(pts) :].any()
    loose = split_table(scene, seed=0, cluster_radius=None)
    assert loose.object_mask[len(pts) :].all()


def test_largest_cluster_near_ignores_small_components():
    a = np.random.default_rng(0).uniform(0, 0.05, (300, 3))
    speck = np.array([[0.5, 0.5, 0.5], [0.501, 0.5, 0.5]])
    keep = largest_cluster_near(np.concatenate([a, speck]), 0.02, centre=np.array([0.5, 0.5, 0.5]))
    assert keep[:300].all() and not keep[300:].any()


def test_plane_basis_is_a_right_handed_rotation_with_x_from_the_input_x():
    n = np.array([0.2, -0.3, 0.9])
    B = plane_basis(n)
    np.testing.assert_allclose(B.T @ B, np.eye(3), atol=1e-12)
    assert np.linalg.det(B) > 0
    np.testing.assert_allclose(B[:, 2], n / np.linalg.norm(n))
    z = n / np.linalg.norm(n)
    x = np.array([1.0, 0, 0]) - z[0] * z  # the input x axis projected onto the plane
    np.testing.assert_allclose(B[:, 0], x / np.linalg.norm(x), atol=1e-12)
    np.testing.assert_allclose(plane_basis(np.array([0, 0, 1.0])), np.eye(3))
    Bx = plane_basis(np.array([1.0, 0, 0]))  # x parallel to the normal: falls back to y
    np.testing.assert_allclose(Bx[:, 0], [0, 1, 0], atol=1e-12)
