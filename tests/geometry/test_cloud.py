"""Voxel downsampling: the packed one-integer voxel key gives exactly the voxels, order and
averages of sorting the integer coordinate rows."""

from __future__ import annotations

import numpy as np
import pytest

from shapegrasp.geometry.cloud import voxel_downsample


def _rowwise(points: np.ndarray, voxel: float, normals: np.ndarray):
    keys = np.floor(points / voxel).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    out = np.zeros((len(counts), 3))
    np.add.at(out, inverse, points)
    out_n = np.zeros((len(counts), 3))
    np.add.at(out_n, inverse, normals)
    out_n /= np.maximum(np.linalg.norm(out_n, axis=1, keepdims=True), 1e-12)
    return out / counts[:, None], out_n


@pytest.mark.parametrize("seed", range(6))
def test_voxels_order_and_averages_match_the_rowwise_sort(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 20000))
    pts = rng.normal(size=(n, 3)) * rng.uniform(0.01, 1.0) + rng.normal(size=3)  # negative coordinates too
    nrm = rng.normal(size=(n, 3))
    voxel = float(rng.uniform(0.002, 0.05))
    got = voxel_downsample(pts, voxel, nrm)
    ref = _rowwise(pts, voxel, nrm)
    assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])  # bit for bit


def test_a_cloud_too_wide_for_one_integer_key_still_downsamples():
    """2^62 voxels and more (a stray point kilometres away at 0.1 mm) take the row-wise path."""
    pts = np.array([[0.0, 0.0, 0.0], [1e-5, 0.0, 0.0], [3e4, 3e4, 3e4]])
    nrm = np.eye(3)
    got = voxel_downsample(pts, 1e-4, nrm)
    ref = _rowwise(pts, 1e-4, nrm)
    assert len(got[0]) == 2 and np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
