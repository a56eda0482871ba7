"""Table-plane detection and the object/table split of a scene cloud.

The thesis feeds the planners an object cloud R and an object+table cloud C (§3.3, Figure 3.1b)
but leaves the segmentation to the reader. Here: RANSAC (all hypotheses scored at once, no loop
over points), least-squares refinement on the inliers, a check that the plane really is a table
(it carries a good share of the points and reaches beyond the object's footprint), and a split
into points above it (the object, optionally its connected component nearest the scene centre)
and points on it.

A plane is ``(normal, d)`` with ``normal · p = d`` on the plane; after :func:`split_table` the
normal points to the side the object is on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "TABLE_HEIGHT",
    "TableSplit",
    "fit_plane_ransac",
    "refine_plane",
    "orient_plane",
    "plane_basis",
    "adaptive_cut",
    "NOISE_FREE_CUT",
    "split_table",
    "largest_cluster_near",
]

TABLE_HEIGHT = 0.005  # metres: points at most this far above the table top are table (thesis §3.3.4)
MIN_TABLE_HEIGHT = 0.002  # metres: the lowest object/table cut the adaptive rule uses (thin objects)
NOISE_FREE_CUT = 0.0005  # metres: the lowest cut of the second look for thin objects, for a cloud whose table shows no noise


def _rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def refine_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane ``(normal (3,), d)`` through ``points (N>=3, 3)`` (total least squares)."""
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    n = vt[-1]
    return n, float(n @ c)


def fit_plane_ransac(
    points: np.ndarray,
    threshold: float = 0.005,
    iterations: int = 256,
    seed: int | np.random.Generator | None = 0,
    max_score_points: int = 2048,
    refine_rounds: int = 3,
) -> tuple[np.ndarray, float, np.ndarray] | None:
    """The plane with the most inliers, by batched RANSAC and least-squares refinement.

    Args:
        points: ``(N, 3)`` cloud, metres.
        threshold: inlier distance in metres.
        iterations: number of 3-point hypotheses, all scored at once.
        seed: seed or ``numpy.random.Generator``; the result is deterministic for a seed.
        max_score_points: hypotheses are scored on at most this many random points (a
            subsample is as good as the whole cloud for ranking them, and much cheaper).
        refine_rounds: least-squares refits on the inliers (each round re-selects them).

    Returns:
        ``(normal (3,), d, inliers (N,) bool)`` with ``normal · p = d`` on the plane (the normal's
        sign is arbitrary, see :func:`orient_plane`), or None when fewer than 3 points or every
        hypothesis is degenerate.
    """
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    if n < 3:
        return None
    rng = _rng(seed)
    score_pts = pts if n <= max_score_points else pts[rng.choice(n, max_score_points, replace=False)]  # (S, 3)
    idx = rng.integers(0, n, size=(iterations, 3))  # (I, 3)
    a, b, c = pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]]  # (I, 3) each
    normals = np.cross(b - a, c - a)  # (I, 3)
    norms = np.linalg.norm(normals, axis=1)  # (I,)
    ok = norms > 1e-12
    if not ok.any():
        return None
    normals = normals / np.where(ok, norms, 1.0)[:, None]
    d = np.einsum("ij,ij->i", normals, a)  # (I,)
    dist = np.abs(score_pts @ normals.T - d)  # (S, I)
    scores = np.where(ok, (dist <= threshold).sum(axis=0), -1)  # (I,)
    best = int(np.argmax(scores))
    normal, offset = normals[best], float(d[best])
    inliers = np.abs(pts @ normal - offset) <= threshold  # (N,)
    for _ in range(refine_rounds):
        if inliers.sum() < 3:
            break
        normal, offset = refine_plane(pts[inliers])
        new = np.abs(pts @ normal - offset) <= threshold
        if np.array_equal(new, inliers):
            break
        inliers = new
    return normal, offset, inliers


def orient_plane(
    normal: np.ndarray, d: float, points: np.ndarray, viewpoint: np.ndarray | None = None, band: float = 0.5
) -> tuple[np.ndarray, float]:
    """Flip ``(normal, d)`` so that the object lies on its + side.

    With a ``viewpoint`` (the sensor, which looks down at the table) the sensor's side is +.
    Otherwise the side holding more of the points within ``band`` metres off the plane is +.
    """
    normal = np.asarray(normal, dtype=np.float64)
    if viewpoint is not None:
        side = float(np.asarray(viewpoint, dtype=np.float64) @ normal - d)
    else:
        h = points @ normal - d  # (N,)
        off = (np.abs(h) > TABLE_HEIGHT) & (np.abs(h) < band)
        side = float(np.sign(h[off]).sum())
    if side < 0:
        return -normal, -d
    return normal, d


def plane_basis(normal: np.ndarray, x_hint: np.ndarray | None = None) -> np.ndarray:
    """A right-handed rotation ``(3, 3)`` whose columns are ``(x, y, normal)``.

    ``x`` is the projection of ``x_hint`` (default: the input x axis, or y when x is nearly
    parallel to the normal) onto the plane, so the frame is deterministic.
    """
    z = np.asarray(normal, dtype=np.float64)
    z = z / np.linalg.norm(z)
    hints = [np.asarray(x_hint, dtype=np.float64)] if x_hint is not None else []
    hints += [np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])]
    for h in hints:
        x = h - (h @ z) * z
        nx = np.linalg.norm(x)
        if nx > 0.1 * max(np.linalg.norm(h), 1e-12):
            break
    x = x / nx
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def _span(points_2d: np.ndarray, k: int = 8, q: float = 2.0) -> float:
    """Largest extent of ``points_2d (N, 2)`` over ``k`` directions in the plane, between the
    ``q``-th and ``(100 - q)``-th percentiles (so that a few stray points do not count)."""
    if len(points_2d) == 0:
        return 0.0
    ang = np.arange(k) * (np.pi / k)
    dirs = np.stack([np.cos(ang), np.sin(ang)], axis=0)  # (2, k)
    lo, hi = np.percentile(points_2d @ dirs, [q, 100.0 - q], axis=0)  # (k,) each
    return float((hi - lo).max())


def largest_cluster_near(points: np.ndarray, radius: float, centre: np.ndarray, min_share: float = 0.1) -> np.ndarray:
    """Mask ``(N,)`` of the connected component (points linked within ``radius``) to keep.

    Components with fewer than ``min_share`` of the largest one's points are noise; of the others,
    the one whose centroid is nearest ``centre`` is kept.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = len(points)
    if n == 0:
        return np.zeros(0, dtype=bool)
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")  # (P, 2)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    k, labels = connected_components(graph, directed=False)
    if k == 1:
        return np.ones(n, dtype=bool)
    sizes = np.bincount(labels, minlength=k)  # (k,)
    centroids = np.stack([np.bincount(labels, weights=points[:, j], minlength=k) for j in range(3)], axis=1)
    centroids /= sizes[:, None]  # (k, 3)
    dist = np.linalg.norm(centroids - centre, axis=1)
    dist[sizes < min_share * sizes.max()] = np.inf
    return labels == int(np.argmin(dist))


@dataclass(frozen=True)
class TableSplit:
    """A scene split into the object above the table and the table itself.

    Attributes:
        normal: ``(3,)`` unit normal of the table, pointing to the object's side.
        d: plane offset, ``normal · p = d`` on the table top (metres).
        object_mask: ``(N,)`` points kept as the object (above the table by more than ``height``).
        table_mask: ``(N,)`` points on the table (within ``height`` of its plane).
    """

    normal: np.ndarray
    d: float
    object_mask: np.ndarray
    table_mask: np.ndarray

    def heights(self, points: np.ndarray) -> np.ndarray:
        """Signed height ``(N,)`` of ``points`` above the table, metres."""
        return points @ self.normal - self.d


def adaptive_cut(heights: np.ndarray, on_plane: bool = False, floor: float = MIN_TABLE_HEIGHT) -> float:
    """The object/table cut for points at signed ``heights (N,)`` above a table plane, metres:
    four robust standard deviations of the table's noise, between ``floor`` (default
    :data:`MIN_TABLE_HEIGHT`) and :data:`TABLE_HEIGHT` (:func:`split_table`; the latter without
    20 points to measure it on).

    Below the plane there is only table noise (objects are above it): its spread, from the median
    of the half-normal ``|h|`` of those points, is the table's noise whatever stands on it. With
    ``on_plane`` the points exactly on the plane count too: raw points of a noise-free cloud (a
    mesh's underside at z = 0) show a noise of zero."""
    h = np.asarray(heights, dtype=np.float64)
    below = -h[((h <= 0) if on_plane else (h < 0)) & (h >= -TABLE_HEIGHT)]
    sigma = 1.4826 * float(np.median(below)) if len(below) >= 20 else TABLE_HEIGHT
    return float(np.clip(4.0 * sigma, floor, TABLE_HEIGHT))


def split_table(
    points: np.ndarray,
    plane: tuple[np.ndarray, float] | None = None,
    *,
    threshold: float = 0.005,
    height: float | None = None,
    iterations: int = 256,
    min_inlier_fraction: float = 0.1,
    min_span_ratio: float = 1.2,
    cluster_radius: float | None = 0.02,
    viewpoint: np.ndarray | None = None,
    orient: bool = True,
    seed: int | np.random.Generator | None = 0,
    noise_filter: bool | None = None,
) -> TableSplit | None:
    """Split a scene into object and table.

    Args:
        points: ``(N, 3)`` scene, metres.
        plane: a known table ``(normal, d)``; None detects it with :func:`fit_plane_ransac`.
        threshold: RANSAC inlier distance, metres.
        height: points more than this above the plane are the object; points within it of the
            plane (either side) are the table; the rest (below the table) are dropped. None
            (default) adapts it to the table's own noise: four robust standard deviations of the
            heights of the points near the plane, between :data:`MIN_TABLE_HEIGHT` (2 mm, so that
            a 3 mm card or a lying pen is not taken for table) and :data:`TABLE_HEIGHT` (5 mm, the
            thesis's cut). Points above the cut with fewer than two neighbours above it within
            9 mm are table noise, not object.
        iterations: RANSAC hypotheses.
        min_inlier_fraction: a detected plane must hold at least this share of the points.
        min_span_ratio: and its inliers must reach this many times further than the object's
            footprint (so that a large face of the object is not taken for the table).
        cluster_radius: keep only the object's connected component (links up to this many
            metres) nearest the scene centre; None keeps every point above the table.
        viewpoint: optional sensor position ``(3,)``; it is on the + side of the table.
        orient: flip the normal so that the object is on its + side (a detected or given plane).
        seed: seed or generator for RANSAC.
        noise_filter: drop the points just above the cut that have fewer than two neighbours
            above it (default: with the adaptive cut only).

    Returns:
        The split, or None when no plane is given and no dominant plane is found.
    """
    pts = np.asarray(points, dtype=np.float64)
    detected = plane is None
    if detected:
        fit = fit_plane_ransac(pts, threshold=threshold, iterations=iterations, seed=seed)
        if fit is None or fit[2].sum() < min_inlier_fraction * len(pts):
            return None
        normal, d, _ = fit
    else:
        normal = np.asarray(plane[0], dtype=np.float64).reshape(3)
        scale = np.linalg.norm(normal)
        normal, d = normal / scale, float(plane[1]) / scale
    if orient:
        normal, d = orient_plane(normal, d, pts, viewpoint)
    h = pts @ normal - d  # (N,) signed heights
    if noise_filter is None:
        noise_filter = height is None
    if height is None:
        height = adaptive_cut(h)
    above = h > height
    low = above & (h <= TABLE_HEIGHT)
    if noise_filter and low.any():
        from scipy.spatial import cKDTree

        idx = np.flatnonzero(above)
        counts = cKDTree(pts[idx]).query_ball_point(pts[np.flatnonzero(low)], r=0.009, return_length=True)
        above[np.flatnonzero(low)[counts < 3]] = False  # itself and fewer than two neighbours: noise
    table = (np.abs(h) <= max(height, TABLE_HEIGHT)) & ~above
    if cluster_radius is not None and above.sum() > 1:
        idx = np.flatnonzero(above)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        centre = 0.5 * (lo + hi)
        centre = centre - ((centre @ normal - d) - float(np.median(h[idx]))) * normal  # at the object's height
        keep = largest_cluster_near(pts[idx], cluster_radius, centre)
        above = np.zeros_like(above)
        above[idx[keep]] = True
    if detected:
        basis = plane_basis(normal)[:, :2]  # (3, 2) in-plane axes
        if _span(pts[table] @ basis) < min_span_ratio * _span(pts[above] @ basis):
            return None  # the "table" is no wider than what stands on it: an object face
    return TableSplit(normal=normal, d=float(d), object_mask=above, table_mask=table)
