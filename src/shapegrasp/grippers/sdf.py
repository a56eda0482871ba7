"""Signed distance fields of the hand (thesis §2.2.7, eq. 2.6: negative inside, positive outside).

Each collision part is convex (MuJoCo collides meshes as their convex hulls, primitives are convex),
so a part's exact SDF is cheap to state: inside, it is the largest signed distance to the hull's
face planes; outside, it is the distance to the closest point on the faces that the point can see.
Each distinct part shape gets one grid in its own frame; a preshape's field is the minimum over
its parts, read by transforming the query points into each part's frame.
"""

from __future__ import annotations

import numpy as np
import torch
import trimesh

from shapegrasp.geometry.grid import GridSpec, trilinear

__all__ = ["convex_sdf", "PartSDF", "part_sdf_grid", "compose_preshape_sdf", "hull_planes", "segment_hits_hull"]


def hull_planes(hull: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals ``(F, 3)`` and offsets ``(F,)`` with ``n·x <= d`` inside."""
    n = np.asarray(hull.face_normals, dtype=np.float64)
    d = np.einsum("fi,fi->f", n, hull.triangles[:, 0, :])
    return n, d


def convex_sdf(hull: trimesh.Trimesh, points: np.ndarray, chunk: int = 65536) -> np.ndarray:
    """Exact signed distance from ``points (N, 3)`` to a convex mesh, negative inside."""
    n, d = hull_planes(hull)
    tris = np.asarray(hull.triangles, dtype=np.float64)  # (F, 3, 3)
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        p = points[s : s + chunk]
        plane = p @ n.T - d  # (n, F) signed distance to each face plane
        best = plane.max(axis=1)
        res = best.copy()
        outside = np.nonzero(best > 0)[0]
        if len(outside):
            # The closest point of a convex body lies on a face whose plane has the point in front.
            pi, fi = np.nonzero(plane[outside] > 0)
            cp = trimesh.triangles.closest_point(tris[fi], p[outside][pi])
            dist = np.linalg.norm(cp - p[outside][pi], axis=1)
            dmin = np.full(len(outside), np.inf)
            np.minimum.at(dmin, pi, dist)
            res[outside] = dmin
        out[s : s + chunk] = res
    return out


class PartSDF:
    """An SDF grid of one convex part in its own frame."""

    def __init__(self, spec: GridSpec, values: np.ndarray):
        self.spec = spec
        self.values = values.astype(np.float32)  # (nz, ny, nx)


def part_sdf_grid(hull: trimesh.Trimesh, voxel: float, margin: float) -> PartSDF:
    """Sample a part's exact SDF on a grid covering its hull plus ``margin``."""
    lo, hi = hull.bounds
    spec = GridSpec.around(lo, hi, voxel, margin)
    centers = spec.cell_centers().reshape(-1, 3).numpy()
    vals = convex_sdf(hull, centers).reshape(spec.shape[2], spec.shape[1], spec.shape[0])
    return PartSDF(spec, vals)


def compose_preshape_sdf(parts: list[tuple[PartSDF, np.ndarray]], spec: GridSpec, chunk: int = 262144) -> np.ndarray:
    """Minimum over parts of each part's SDF, sampled on the preshape grid ``spec``.

    Args:
        parts: ``(part grid, T_grip_part pose (7,))`` for every part of the preshape.
        spec: the grid (in the gripper frame) to fill.

    Returns:
        ``(nz, ny, nx)`` float32 values.
    """
    from shapegrasp.geometry.transforms import inverse_transform_points

    centers = spec.cell_centers(dtype=torch.float64).reshape(-1, 3)
    out = torch.full((centers.shape[0],), float("inf"), dtype=torch.float64)
    for part, pose in parts:
        T = torch.as_tensor(pose, dtype=torch.float64)
        vals = torch.as_tensor(part.values, dtype=torch.float64)[None]
        for s in range(0, centers.shape[0], chunk):
            local = inverse_transform_points(T, centers[s : s + chunk])
            v = trilinear(vals, part.spec, local[None])[0]
            out[s : s + chunk] = torch.minimum(out[s : s + chunk], v)
    return out.reshape(spec.shape[2], spec.shape[1], spec.shape[0]).numpy().astype(np.float32)


def segment_hits_hull(hull: trimesh.Trimesh, start: np.ndarray, ends: np.ndarray, stop_before: float = 1e-3) -> np.ndarray:
    """Whether the segments ``start -> ends[i]`` pass through a convex hull before their end.

    Cyrus–Beck clipping against the face planes, vectorised over segments. The last
    ``stop_before`` metres of each segment are ignored, so a segment ending on the hull's own
    surface does not count as hitting it.
    """
    n, d = hull_planes(hull)
    v = ends - start  # (N, 3)
    length = np.linalg.norm(v, axis=1)
    t_max = np.clip(1.0 - stop_before / np.maximum(length, 1e-12), 0.0, 1.0)
    num = d[None, :] - start @ n.T  # (1, F): start inside iff all > 0
    den = v @ n.T  # (N, F)
    t_enter = np.zeros(len(ends))
    t_exit = t_max.copy()
    with np.errstate(divide="ignore", invalid="ignore"):
        t = num / den  # (N, F)
    entering = den < 0
    exiting = den > 0
    parallel_out = (den == 0) & (num < 0)
    t_enter = np.maximum(t_enter, np.where(entering, t, -np.inf).max(axis=1))
    t_exit = np.minimum(t_exit, np.where(exiting, t, np.inf).min(axis=1))
    return (t_enter < t_exit) & ~parallel_out.any(axis=1)
