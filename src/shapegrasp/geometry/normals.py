"""Surface normals of a point cloud by local PCA, oriented towards the sensor (or outwards).

Used by the input layer's object segmentation and by the planners (initial poses on the surface,
the antipodal baseline, occlusion shadows along the normals).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from shapegrasp.geometry.cloud import query_workers

__all__ = ["estimate_normals"]


def estimate_normals(
    points: np.ndarray, k: int = 12, viewpoint: np.ndarray | None = None, centroid: np.ndarray | None = None
) -> np.ndarray:
    """Unit surface normals ``(N, 3)`` of ``points (N, 3)`` by PCA over the ``k`` nearest neighbours.

    Orientation: towards ``viewpoint`` where it is known (what a single view sees faces the sensor;
    GPD's rule), except at grazing angles (|cos| < 0.1), and otherwise away from ``centroid``
    (default: the points' mean). Pass no viewpoint for clouds merged from several views.
    """
    pts = np.asarray(points, dtype=np.float64)
    k = int(min(max(k, 3), len(pts)))
    _, idx = cKDTree(pts).query(pts, k=k, workers=query_workers(len(pts), k))  # (N, k)
    nb = pts[idx]  # (N, k, 3)
    nb = nb - nb.mean(axis=1, keepdims=True)
    _, vecs = np.linalg.eigh(np.matmul(nb.transpose(0, 2, 1), nb))  # scatter matrices; ascending eigenvalues
    n = vecs[:, :, 0]  # (N, 3) direction of least spread
    c = pts.mean(axis=0) if centroid is None else np.asarray(centroid, dtype=np.float64)
    sign = np.sign(((pts - c) * n).sum(axis=1))
    if viewpoint is not None:
        to_v = np.asarray(viewpoint, dtype=np.float64) - pts
        cos_v = (to_v * n).sum(axis=1) / np.maximum(np.linalg.norm(to_v, axis=1), 1e-12)
        sign = np.where(np.abs(cos_v) >= 0.1, np.sign(cos_v), sign)
    sign[sign == 0] = 1.0
    return n * sign[:, None]
