"""Splitting what stands on a table into objects, and cleaning stray points off a cloud.

Objects that stand apart are the connected components of the points linked within a small radius.
Objects that touch are one such component; what separates them is the crease where their
surfaces meet: seen from any side, two bodies pressed together meet in a concave fold whose
normals turn sharply over a few millimetres (the side of a box rising from the top of the book it
stands on, a can leaning on a cereal box). A single object's own surface is convex, or concave
only gently (the inside of a bowl or a mug, radius of curvature several centimetres). So every
link between neighbouring points that crosses a sharp concave fold is cut (the local convexity
criterion of LCCP, Stein et al., CVPR 2014, on voxel points instead of supervoxels), the
components of what remains are the segments, and segments too small to be an object beside the
one they were cut from (a mug's handle behind its sharp joints, the floor inside a cup) go back
to their largest neighbour.

:func:`flying_pixels` finds the mixed returns of a depth sensor at depth edges from the cloud and
its viewpoint alone, and :func:`remove_statistical_outliers` is the usual statistical filter (PCL's
``StatisticalOutlierRemoval``): a point whose mean distance to its nearest neighbours is far
beyond what is typical for the cloud is a stray return (a flying pixel between a foreground edge
and the background, a speck of sensor noise).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from shapegrasp.geometry.normals import estimate_normals

__all__ = ["SEGMENT_RADIUS", "link_pairs", "components", "segment_objects", "remove_statistical_outliers", "flying_pixels"]

SEGMENT_RADIUS = 0.0105  # m: points of one object surface link within this (two 5 mm voxels and a half)


def link_pairs(points: np.ndarray, radius: float) -> np.ndarray:
    """Index pairs ``(P, 2)`` (i < j) of the points within ``radius`` of each other."""
    if len(points) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    return cKDTree(points).query_pairs(radius, output_type="ndarray")


def components(n: int, pairs: np.ndarray) -> np.ndarray:
    """Connected-component label ``(n,)`` of every node of the graph with edges ``pairs (P, 2)``."""
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1].astype(np.int64)


def _by_size(labels: np.ndarray) -> np.ndarray:
    """``labels`` renumbered 0, 1, ... from the largest segment down (ties: lowest old label first)."""
    uniq, inverse, counts = np.unique(labels, return_inverse=True, return_counts=True)
    order = np.lexsort((uniq, -counts))
    rank = np.empty(len(uniq), dtype=np.int64)
    rank[order] = np.arange(len(uniq))
    return rank[inverse]


def segment_objects(
    points: np.ndarray,
    *,
    radius: float = SEGMENT_RADIUS,
    viewpoint: np.ndarray | None = None,
    crease_curvature: float = 60.0,
    crease_angle: float = 25.0,
    fragment_share: float = 0.3,
    min_points: int = 16,
    bridge_radius: float = 0.02,
    standing: float | None = 0.01,
    normal_neighbours: int = 10,
    dilate: int = 0,
) -> np.ndarray:
    """Object label of every point of a cloud of things on a table (the table removed).

    Args:
        points: ``(N, 3)`` points above the table, metres (voxel-downsampled: the link radius and
            the curvature are read at the voxel scale).
        radius: points link within this distance (m).
        viewpoint: sensor position ``(3,)`` (orients the normals of a single view), or None.
        crease_curvature: a link is cut where the surface folds concavely more sharply than this
            (1/m: 60 is a radius of curvature under 17 mm) ...
        crease_angle: ... and the normals at its two ends differ by more than this (deg).
        fragment_share: a piece cut off by creases, or lying within ``bridge_radius`` of another,
            that has fewer points than this share of its largest such neighbour (or fewer than
            ``min_points``) belongs to that neighbour (a handle seen apart from its mug across a
            gap, the floor inside a cup) ...
        min_points: ... unless it has at least this many points and reaches down to the table:
        bridge_radius: pieces this close (m) count as neighbours for the fragment rule.
        standing: a piece whose lowest point is at most this high (m, the points' z) stands on
            the table: it is an object of its own if it has ``min_points`` (a pen beside a box),
            unless the centre of its footprint lies within another piece's footprint (the floor
            inside a pan): then it is part of that one. None: neither rule (the points are not in
            a table frame, z up).
        normal_neighbours: neighbours of the PCA normals.
        dilate: the band of points along a fold that leaves the link graph grows by this many links.

    Returns:
        ``(N,)`` int64 labels 0, 1, ... by decreasing size: one per object.
    """
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    pairs = link_pairs(pts, radius)  # (P, 2)
    if n < 3 or len(pairs) == 0:
        return _by_size(components(n, pairs))
    table_frame = standing is not None
    normals = estimate_normals(pts, normal_neighbours, viewpoint=viewpoint)  # (N, 3)
    i, j = pairs[:, 0], pairs[:, 1]
    d = pts[j] - pts[i]  # (P, 3)
    dn = normals[j] - normals[i]
    curvature = -np.einsum("pk,pk->p", dn, d) / np.maximum(np.einsum("pk,pk->p", d, d), 1e-12)  # (P,) > 0: concave
    cos_n = np.einsum("pk,pk->p", normals[i], normals[j])
    cut = (curvature > crease_curvature) & (cos_n < math.cos(math.radians(crease_angle)))
    # The points along a fold have normals that blend the two surfaces, so a few links across it
    # escape the cut: the fold's points (the ends of cut links, and their neighbours within
    # ``dilate`` links) leave the graph, its components are the segments, and each fold point
    # then joins the segment of its nearest point off the fold.
    fold = np.zeros(n, dtype=bool)
    fold[pairs[cut].reshape(-1)] = True
    for _ in range(dilate):
        grow = fold[pairs[:, 0]] | fold[pairs[:, 1]]
        fold[pairs[grow].reshape(-1)] = True
    if fold.all():
        fold[:] = False
    off = np.flatnonzero(~fold)
    keep = ~(fold[pairs[:, 0]] | fold[pairs[:, 1]])
    remap = np.full(n, -1, dtype=np.int64)
    remap[off] = np.arange(len(off))
    seg_off = components(len(off), remap[pairs[keep]])
    seg = np.empty(n, dtype=np.int64)
    seg[off] = seg_off
    if fold.any():
        _, nearest = cKDTree(pts[off]).query(pts[fold])
        seg[fold] = seg_off[nearest]
    # Gaps too wide to link but narrow enough to bridge (a handle seen apart from its mug) join
    # the fragment rule's neighbourhoods, not the segments themselves.
    if bridge_radius > radius:
        pairs = link_pairs(pts, bridge_radius)
        pairs = pairs[seg[pairs[:, 0]] != seg[pairs[:, 1]]]
    # Merge fragments into their neighbours, smallest first, until every piece cut off by a
    # crease is large enough to be an object next to the largest piece it touches, and none lies
    # within another's footprint (the floor inside a pan or a bin is part of it).
    hulls: dict[tuple[int, int], np.ndarray | None] = {}
    while True:
        a, b = seg[pairs[:, 0]], seg[pairs[:, 1]]
        across = a != b
        sizes = np.bincount(seg)
        if not across.any() and (not table_frame or np.count_nonzero(sizes) < 2):
            break
        edges, counts = np.unique(np.stack([np.r_[a[across], b[across]], np.r_[b[across], a[across]]], axis=1), axis=0, return_counts=True)
        # edges (E, 2): (piece, neighbour), both directions; counts: links between them
        src, dst = edges[:, 0], edges[:, 1]
        biggest_nb = np.zeros(len(sizes), dtype=np.int64)
        np.maximum.at(biggest_nb, src, sizes[dst])
        small = (sizes < np.maximum(min_points, fragment_share * biggest_nb)) & (biggest_nb > 0)
        if standing is not None:
            low = np.full(len(sizes), np.inf)
            np.minimum.at(low, seg, pts[:, 2])
            small &= ~((low <= standing) & (sizes >= min_points))
        inside = None
        if table_frame:
            # any piece (neighbour or not: a pan's floor seen apart from its walls) whose footprint
            # centre lies within the footprint of a larger piece of at least min_points
            present = np.flatnonzero(sizes)
            centre = np.stack([np.bincount(seg, weights=pts[:, j], minlength=len(sizes)) for j in (0, 1)], axis=1)
            centre[present] /= sizes[present, None]
            for q in present[sizes[present] >= min_points]:
                key = (int(q), int(sizes[q]))
                if key not in hulls:
                    hulls[key] = _footprint(pts[seg == q, :2])
                eq = hulls[key]
                if eq is None:
                    continue
                cand = present[(sizes[present] < sizes[q])]
                inn = cand[(centre[cand] @ eq[:, :2].T + eq[:, 2] <= 0).all(axis=1)]
                if len(inn):
                    inside = (int(inn[np.argmin(sizes[inn])]), int(q))
                    break
        if inside is not None:
            piece, target = inside
        elif small.any():
            piece = int(np.flatnonzero(small)[np.argmin(sizes[small])])
            mine = src == piece
            target = int(dst[mine][np.lexsort((-sizes[dst[mine]], -counts[mine]))[0]])  # most links, then the larger
        else:
            break
        seg[seg == piece] = target
    return _by_size(seg)


def _footprint(xy: np.ndarray) -> np.ndarray | None:
    """The half-planes ``(F, 3)`` (``a x + b y + c <= 0`` inside) of the convex hull of ``xy (M, 2)``,
    None when the points span no area."""
    from scipy.spatial import ConvexHull, QhullError

    if len(xy) < 3:
        return None
    try:
        return ConvexHull(xy).equations
    except QhullError:  # collinear points
        return None


def remove_statistical_outliers(points: np.ndarray, k: int = 4, std_ratio: float = 3.0, min_distance: float = 0.0) -> np.ndarray:
    """Mask ``(N,)`` of the points to keep: those whose mean distance to their ``k`` nearest
    neighbours is at most the cloud's typical value of that distance plus ``std_ratio`` standard
    deviations (robust ones: median and scaled median absolute deviation, so that the outliers
    themselves do not widen the band), or at most ``min_distance`` (m; on a voxel grid every surface point has its neighbours at one
    or two cells, and the spread of that distance alone would cut the rims of thin parts).

    Clouds of fewer than ``k + 1`` points are kept whole.
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) <= k:
        return np.ones(len(pts), dtype=bool)
    dist, _ = cKDTree(pts).query(pts, k=k + 1)  # (N, k + 1): the first is the point itself
    mean = dist[:, 1:].mean(axis=1)
    centre = float(np.median(mean))
    spread = 1.4826 * float(np.median(np.abs(mean - centre)))
    return mean <= max(centre + std_ratio * spread, min_distance)


def flying_pixels(
    points: np.ndarray, viewpoint: np.ndarray, tolerance: float = 0.006, neighbours: int = 8, reach: float = 2.5, min_similar: int = 2
) -> np.ndarray:
    """Mask ``(N,)`` of the flying pixels of a single depth view: points with ``viewpoint``
    (the sensor) whose neighbours in the image lie at other depths.

    A depth sensor's mixed returns at a depth edge land between the foreground and the background,
    along their rays; no surface continues them. So each point's angular neighbours as the sensor
    sees them (the ``neighbours`` nearest ray directions, those within ``reach`` times the cloud's
    median angular spacing, i.e. the adjacent pixels) are compared in range: a point with at least
    three such neighbours of which fewer than ``min_similar`` lie within ``tolerance`` (m) of its
    own range is flying. A real surface, even one seen steeply, has neighbours at its range along
    its iso-depth direction. On 64 household-train views of the harness's realistic sensor this
    flags 85 % of the flying pixels above the table and 0.3 % of the other points.
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) <= neighbours:
        return np.zeros(len(pts), dtype=bool)
    v = pts - np.asarray(viewpoint, dtype=np.float64).reshape(3)
    r = np.linalg.norm(v, axis=1)  # (N,) range
    u = v / np.maximum(r, 1e-12)[:, None]  # (N, 3) ray directions
    d, idx = cKDTree(u).query(u, k=neighbours + 1)  # (N, k + 1): the first is the point itself
    spacing = float(np.median(d[:, 1]))
    near = d[:, 1:] <= reach * spacing  # (N, k) adjacent pixels
    similar = near & (np.abs(r[idx[:, 1:]] - r[:, None]) < tolerance)
    return (near.sum(axis=1) >= 3) & (similar.sum(axis=1) < min_similar)
