"""Point-cloud operations shared by grippers, planners and the harness."""

from __future__ import annotations

import numpy as np

__all__ = ["voxel_downsample", "crop_box", "farthest_point_indices", "query_workers"]

PARALLEL_QUERY_WORK = 32768  # neighbours sought (queries x k) from which a k-d tree query runs on every core


def voxel_downsample(points: np.ndarray, voxel: float, normals: np.ndarray | None = None, return_inverse: bool = False):
    """Average the points (and normals) that fall in each cubic voxel of edge ``voxel`` metres.

    Deterministic: voxels come out sorted by their integer coordinates (x slowest).

    Args:
        points: ``(N, 3)``.
        voxel: edge length in metres (> 0).
        normals: optional ``(N, 3)`` unit normals, averaged and renormalised per voxel.
        return_inverse: also return the voxel ``(N,)`` of every input point.

    Returns:
        ``(M, 3)`` points and ``(M, 3)`` normals (or None), and with ``return_inverse`` the
        ``(N,)`` voxel index of every point.
    """
    if voxel <= 0:
        raise ValueError("voxel must be positive")
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0:
        empty = (points.reshape(0, 3), (None if normals is None else np.zeros((0, 3))))
        return (*empty, np.zeros(0, dtype=np.int64)) if return_inverse else empty
    keys = np.floor(points / voxel).astype(np.int64)
    ijk = keys - keys.min(axis=0)
    dims = ijk.max(axis=0) + 1
    if float(dims[0]) * float(dims[1]) * float(dims[2]) < 2.0**62:
        # one int64 per voxel, ordered as the rows (x slowest): the same voxels, order and inverse
        # as the row-wise unique below, without sorting structured rows
        _, inverse, counts = np.unique((ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2], return_inverse=True, return_counts=True)
    else:
        _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    out = np.zeros((len(counts), 3))
    np.add.at(out, inverse, points)
    out /= counts[:, None]
    out_n = None
    if normals is not None:
        out_n = np.zeros((len(counts), 3))
        np.add.at(out_n, inverse, np.asarray(normals, dtype=np.float64))
        out_n /= np.maximum(np.linalg.norm(out_n, axis=1, keepdims=True), 1e-12)
    return (out, out_n, inverse) if return_inverse else (out, out_n)


def crop_box(points: np.ndarray, lo, hi) -> np.ndarray:
    """Boolean mask of the points inside the axis-aligned box ``[lo, hi]``."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    return np.all((points >= lo) & (points <= hi), axis=1)


def farthest_point_indices(points: np.ndarray, k: int, start: int = 0) -> np.ndarray:
    """Indices (sorted) of ``k`` farthest-point samples of ``points (N, 3)``, from ``points[start]``."""
    n = len(points)
    if k >= n:
        return np.arange(n)
    chosen = np.zeros(k, dtype=np.int64)
    chosen[0] = start
    d = np.linalg.norm(points - points[start], axis=1)
    for i in range(1, k):
        chosen[i] = int(np.argmax(d))
        d = np.minimum(d, np.linalg.norm(points - points[chosen[i]], axis=1))
    return np.sort(chosen)


def query_workers(queries: int, k: int = 1) -> int:
    """``workers`` for a scipy k-d tree query of ``queries`` points and ``k`` neighbours each: one
    thread for the small queries of a plan, every core from ``PARALLEL_QUERY_WORK`` neighbours on.
    Each parallel query starts its threads afresh, and between torch operations torch's own
    threads keep the other core busy for a while: measured on two cores, a warm update's queries
    (13k points, and normals of 1-3k points) ran faster on one thread, large ones on both.
    """
    return 1 if queries * k < PARALLEL_QUERY_WORK else -1
