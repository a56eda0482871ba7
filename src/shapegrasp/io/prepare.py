"""The input pipeline the planners consume: a raw cloud in, R, C, CoM and frames out.

Thesis §3.3 and Table 4.1: the planners match the object cloud R (voxel size 0.005 m) and check
collisions against the object+table cloud C (1100 to 1900 points). :func:`prepare` validates the
cloud, crops it, voxel-downsamples it once (cheaply, so a million points cost little), splits off
the table (RANSAC, a known plane, or "the table is z = 0"), expresses everything in a planning
frame that is z-up with the table top at z = 0 when there is a table, and builds C so that it keeps
the table around the object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from shapegrasp.errors import CloudError, ConfigError
from shapegrasp.geometry import quaternion as quat
from shapegrasp.geometry.cloud import voxel_downsample
from shapegrasp.geometry.sampling import fibonacci_sphere
from shapegrasp.geometry.segment import (
    SEGMENT_RADIUS,
    components,
    flying_pixels,
    link_pairs,
    remove_statistical_outliers,
    segment_objects,
)
from shapegrasp.geometry.table import MIN_TABLE_HEIGHT, NOISE_FREE_CUT, adaptive_cut, largest_cluster_near, plane_basis, split_table
from shapegrasp.io.clouds import validate_cloud

__all__ = [
    "PlanningInput",
    "prepare",
    "prepare_objects",
    "fast_voxel_downsample",
    "narrowest_width",
    "MIN_OBJECT_POINTS",
    "TABLE_MARGIN",
    "TARGET_RADIUS",
]

MIN_OBJECT_POINTS = 16  # fewest voxel-downsampled object points worth planning on
TABLE_MARGIN = 0.15  # metres: C always keeps the table this far around the object's footprint
OUTLIER_DISTANCE = 3.0  # voxels: a point whose nearest neighbours lie this far on average may be a stray return
OBSTACLE_HEIGHT = 0.01  # metres: things on the table lower than this are not obstacles (table noise, a sheet of paper)
TARGET_RADIUS = 0.05  # metres: a target point selects an object with a point at most this far from it
_WIDTH_DIRECTIONS = fibonacci_sphere(64, dtype=torch.float64).numpy()  # (64, 3)


@dataclass
class PlanningInput:
    """What the planners consume (thesis Algorithm 3.1's inputs R, C and the CoM).

    Attributes:
        object_points: R ``(N, 3)``, planning frame, voxel-downsampled: matched by the planners.
        scene_points: C ``(M, 3)``, planning frame: object + table points, for collision checks.
        T_cloud_plan: ``(7,)`` pose (x y z qw qx qy qz) of the planning frame in the input frame.
        has_table: True when the planning frame has the table top at z = 0.
        com: ``(3,)`` centre-of-mass estimate (centroid of R), planning frame.
        viewpoint: ``(3,)`` sensor position in the planning frame, if known.
        voxel: voxel size used to downsample R, metres.
        n_input: number of points before any processing.
        narrowest_width: smallest extent of R over 64 directions spread on the sphere (metres).
        points_cloud: ``(K, 3)`` the input points after validation and the crop, cloud frame (not
            downsampled; for planners that look at the raw cloud, such as the harness's
            top-down heuristic).
        obstacle_points: ``(K, 3)`` planning frame: the other things on the table near the object
            (already in C, at the end).
    """

    object_points: np.ndarray
    scene_points: np.ndarray
    T_cloud_plan: np.ndarray
    has_table: bool
    com: np.ndarray
    viewpoint: np.ndarray | None
    voxel: float
    n_input: int
    narrowest_width: float
    points_cloud: np.ndarray | None = None
    obstacle_points: np.ndarray | None = None

    def to_cloud(self, points_plan: np.ndarray) -> np.ndarray:
        """Map ``(N, 3)`` planning-frame points into the input cloud's frame."""
        R = quat.to_rotmat(torch.as_tensor(self.T_cloud_plan[3:], dtype=torch.float64)).numpy()
        return np.asarray(points_plan, dtype=np.float64) @ R.T + self.T_cloud_plan[:3]


def fast_voxel_downsample(points: np.ndarray, voxel: float, return_inverse: bool = False):
    """Average the points of each cubic voxel of edge ``voxel``:
    :func:`shapegrasp.geometry.cloud.voxel_downsample` (one packed integer key per voxel, so that
    a million points sort in a fraction of a second), without normals.

    Args:
        points: ``(N, 3)`` metres.
        voxel: edge length in metres.
        return_inverse: also return the voxel ``(N,)`` of every input point.

    Returns:
        ``(M, 3)`` voxel centroids, sorted by voxel index (x slowest) (and the inverse).
    """
    out, _, inverse = voxel_downsample(points, voxel, return_inverse=True)
    return (out, inverse) if return_inverse else out


def narrowest_width(points: np.ndarray) -> float:
    """Smallest extent of ``points (N, 3)`` over 64 directions spread on the sphere, metres.

    The three coordinate axes and the cloud's three principal axes join the 64 directions, so the
    width of a box or a slab is exact whichever way it lies rather than off by the lattice's spacing.
    """
    if len(points) == 0:
        return 0.0
    dirs = [_WIDTH_DIRECTIONS, np.eye(3)]
    if len(points) >= 3:
        _, _, vt = np.linalg.svd(points - points.mean(axis=0), full_matrices=False)
        dirs.append(vt)
    proj = points @ np.concatenate(dirs).T  # (N, 70)
    return float((proj.max(axis=0) - proj.min(axis=0)).min())


def _pose_from_frame(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pose ``(7,)`` of a frame with axes ``R`` and origin ``t``, and the rotation matrix that
    pose encodes (so that points moved with it round-trip exactly through the pose)."""
    q = quat.from_rotmat(torch.as_tensor(R, dtype=torch.float64))
    R_q = quat.to_rotmat(q).numpy()
    return np.concatenate([t, q.numpy()]), R_q


def _subsample(points: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """At most ``k`` of ``points``, chosen at random, in their original order."""
    if len(points) <= k:
        return points
    return points[np.sort(rng.choice(len(points), size=max(k, 0), replace=False))]


def _table_grid(points: np.ndarray, cell: float) -> np.ndarray:
    """One point per occupied ``cell`` x ``cell`` square of a table cloud (planning frame, z up):
    the square's centre (moved inside the bounding box of the square's points, so that none lands
    beyond a table edge) at the mean height of its points. A regular lattice covers the table
    evenly, unlike voxel centroids, which bunch up along cell borders."""
    if len(points) == 0:
        return points[:0]
    ij = np.floor(points[:, :2] / cell).astype(np.int64)  # (T, 2)
    ij -= ij.min(axis=0)
    key = ij[:, 0] * (ij[:, 1].max() + 1) + ij[:, 1]  # (T,) one int per cell
    order = np.argsort(key, kind="stable")
    key_sorted = key[order]
    starts = np.flatnonzero(np.r_[True, key_sorted[1:] != key_sorted[:-1]])  # (K,) first point of each cell
    counts = np.diff(np.r_[starts, len(key)])
    sorted_pts = points[order]  # (T, 3) grouped by cell
    lo = np.minimum.reduceat(sorted_pts[:, :2], starts, axis=0)  # (K, 2)
    hi = np.maximum.reduceat(sorted_pts[:, :2], starts, axis=0)
    z = np.add.reduceat(sorted_pts[:, 2], starts) / counts  # (K,)
    centre = (np.floor(sorted_pts[starts, :2] / cell) + 0.5) * cell  # (K, 2)
    return np.c_[np.clip(centre, lo, hi), z]  # (K, 3)


def _coarsen(points: np.ndarray, budget: int, voxel: float, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """The table on the finest grid (cell >= ``voxel``) that has at most ``budget`` points."""
    if budget <= 0:
        return points[:0], voxel
    cell = voxel
    out = _table_grid(points, cell)
    for _ in range(8):
        if len(out) <= budget:
            return out, cell
        cell *= 1.02 * np.sqrt(len(out) / budget)  # the table is 2-D: count ~ area / cell²
        out = _table_grid(points, cell)
    return _subsample(out, budget, rng), cell


def _build_scene(obj: np.ndarray, table: np.ndarray, max_points: int, voxel: float, rng: np.random.Generator) -> np.ndarray:
    """C: the object (all of it that fits in three quarters of the budget), the table within
    :data:`TABLE_MARGIN` of the object's footprint on the finest grid that fits, then the rest of
    the table on the same grid as room allows. All in the planning frame, table top at z = 0."""
    if len(table) == 0:
        return _subsample(obj, max_points, rng)
    obj_c = _subsample(obj, max_points - max_points // 4, rng)
    budget = max_points - len(obj_c)
    lo = obj[:, :2].min(axis=0) - TABLE_MARGIN
    hi = obj[:, :2].max(axis=0) + TABLE_MARGIN
    near_mask = np.all((table[:, :2] >= lo) & (table[:, :2] <= hi), axis=1)
    near, cell = _coarsen(table[near_mask], budget, voxel, rng)
    far = table[~near_mask]
    if len(far) and budget > len(near):
        far = _subsample(_table_grid(far, cell), budget - len(near), rng)
    else:
        far = far[:0]
    return np.concatenate([obj_c, near, far], axis=0)


@dataclass
class _Scan:
    """The stages every selection shares: the validated, cropped cloud, its table and its voxels."""

    pts_in: np.ndarray  # (K, 3) cloud frame, after the crop
    n_input: int
    plane: tuple[np.ndarray, float] | None
    basis: np.ndarray | None  # (3, 3) table frame axes (columns), cloud frame
    foot: np.ndarray | None  # (3,) table frame origin, cloud frame
    R0: np.ndarray | None  # (3, 3) rotation of the table frame, cloud frame
    vox: np.ndarray  # (V, 3) voxel centroids, table frame (or cloud frame without a table)
    above: np.ndarray  # (V,) bool: stands on the table (every voxel without a table)
    table: np.ndarray  # (V,) bool: table top
    vox_labels: np.ndarray | None  # (V,) majority label of each voxel's points
    viewpoint: np.ndarray | None  # (3,) sensor, the voxels' frame
    viewpoint_cloud: np.ndarray | None  # (3,) sensor, cloud frame
    voxel: float = 0.005
    flying: np.ndarray | None = None  # (V,) bool: voxels made mostly of flying pixels (None: not searched)


def _voxel_labels(inverse: np.ndarray, labels: np.ndarray, n_voxels: int) -> np.ndarray:
    """The most common of ``labels (N,)`` among the points of each voxel (ties: the smaller label)."""
    values, lab = np.unique(labels, return_inverse=True)
    key = inverse.astype(np.int64) * len(values) + lab.reshape(-1)
    pairs, counts = np.unique(key, return_counts=True)
    vox, lab_of = pairs // len(values), pairs % len(values)
    order = np.lexsort((lab_of, -counts, vox))  # by voxel, most points first
    first = order[np.r_[True, vox[order][1:] != vox[order][:-1]]]
    out = np.empty(n_voxels, dtype=values.dtype)
    out[vox[first]] = values[lab_of[first]]
    return out


def _scan(points, table, voxel, crop, viewpoint, rng, cluster_radius, labels, flying=True) -> _Scan:
    if not voxel > 0:
        raise ConfigError(f"voxel must be positive (got {voxel})")
    pts = validate_cloud(points)  # (N, 3)
    n_input = len(pts)
    vp = None if viewpoint is None else np.asarray(viewpoint, dtype=np.float64).reshape(3)
    if labels is not None:
        labels = np.asarray(labels)
        if labels.ndim != 1 or len(labels) != n_input or labels.dtype.kind not in "iub":
            raise CloudError(f"labels must be one integer per point ({n_input}), got an array of shape {labels.shape} ({labels.dtype})")

    if crop is not None:
        lo, hi = (np.asarray(c, dtype=np.float64).reshape(3) for c in crop)
        inside = np.all((pts >= lo) & (pts <= hi), axis=1)
        pts = pts[inside]
        labels = None if labels is None else labels[inside]
        if len(pts) < MIN_OBJECT_POINTS:
            raise CloudError(f"the crop box keeps only {len(pts)} of {n_input} points; check its bounds (metres, cloud frame)")

    pts_in = pts
    # The table plane first: RANSAC on a cheap downsample, a known plane, or z = 0.
    plane = None
    if isinstance(table, str):
        if table == "auto":
            coarse = fast_voxel_downsample(pts, voxel)
            found = split_table(coarse, viewpoint=vp, seed=rng, cluster_radius=cluster_radius)
            if found is not None:
                plane = (found.normal, found.d)
        elif table == "z0":
            plane = (np.array([0.0, 0.0, 1.0]), 0.0)
        elif table != "none":
            raise ConfigError(f"unknown table mode {table!r}; use auto, none, z0 or a (normal, d) plane")
    else:
        try:
            normal, d = table
            normal = np.asarray(normal, dtype=np.float64).reshape(3)
            d = float(d)
        except (TypeError, ValueError):
            raise ConfigError("a table plane must be (normal (3,), d) with normal . p = d on the table") from None
        if not np.linalg.norm(normal) > 0:
            raise ConfigError("the table plane's normal is zero")
        scale = np.linalg.norm(normal)
        normal, d = normal / scale, d / scale
        if vp is not None and vp @ normal - d < 0:  # the sensor looks down at the table
            normal, d = -normal, -d
        plane = (normal, d)

    if plane is None:
        vox, inverse = fast_voxel_downsample(pts, voxel, return_inverse=True)
        n = len(vox)
        fly = _flying_voxels(pts, np.arange(len(pts)), vp, inverse, n) if flying and vp is not None else None
        return _Scan(
            pts_in, n_input, None, None, None, None, vox, np.ones(n, bool), np.zeros(n, bool),
            None if labels is None else _voxel_labels(inverse, labels, n), vp, vp,
            voxel, fly,
        )  # fmt: skip
    # Every point into a table frame (z = height above the table top), then one downsample on a
    # grid whose cells straddle the table top (z in ±voxel/2): the table's points share one
    # layer of cells and average out their noise, so a 3 mm card stands clear of it (a grid
    # with a cell border on the table top splits its noise into two layers ±0.7 mm apart).
    normal, d = plane
    basis = plane_basis(normal)  # (3, 3) columns x, y, z (up)
    foot = pts.mean(axis=0)
    foot = foot - (foot @ normal - d) * normal
    _, R0 = _pose_from_frame(basis, foot)
    local = (pts - foot) @ R0  # (N, 3) table frame
    local[:, 2] += 0.5 * voxel
    vox, inverse = fast_voxel_downsample(local, voxel, return_inverse=True)
    vox[:, 2] -= 0.5 * voxel
    split = split_table(vox, plane=(np.array([0.0, 0.0, 1.0]), 0.0), orient=False, cluster_radius=None)
    if split.object_mask.sum() < MIN_OBJECT_POINTS:
        thin = _thin_layers(local, voxel)
        if thin is not None:
            vox, inverse, split = thin
    fly = None
    if flying and vp is not None:  # the table itself has no flying pixels worth the search
        fly = _flying_voxels(pts, np.flatnonzero(local[:, 2] > MIN_TABLE_HEIGHT + 0.5 * voxel), vp, inverse, len(vox))
    return _Scan(
        pts_in, n_input, plane, basis, foot, R0, vox, split.object_mask, split.table_mask,
        None if labels is None else _voxel_labels(inverse, labels, len(vox)), None if vp is None else (vp - foot) @ R0, vp, voxel, fly,
    )  # fmt: skip


def _thin_layers(local: np.ndarray, voxel: float):
    """The table-frame points ``local`` (z shifted up by half a voxel) downsampled again with the
    points above the table's noise in cells of their own, and split: ``(voxels, inverse, split)``,
    or None when that finds no more of an object either.

    For an object thinner than half a voxel whose underside is in the cloud (a full cloud of a
    card or a ruler lying on the table): the layer of cells that straddles the table top averages
    its top face with its bottom face at z = 0, below the object/table cut, and nothing stands
    above the table. The points' own heights tell the top face from the table's noise
    (:func:`~shapegrasp.geometry.table.adaptive_cut`, from the raw points rather than the
    voxels), so those above the cut keep their height. Where the table shows no noise (a cloud
    sampled from a mesh) and the 2 mm cut leaves nothing — a 2 mm slab's top face stands at
    2 mm exactly — a last look cuts as low as :data:`~shapegrasp.geometry.table.NOISE_FREE_CUT`."""
    h = local[:, 2] - 0.5 * voxel
    cut = adaptive_cut(h, on_plane=True)
    low = adaptive_cut(h, on_plane=True, floor=NOISE_FREE_CUT)
    found = _layers_above(local, h, voxel, cut)
    if found is None and low < cut:
        found = _layers_above(local, h, voxel, low)
    return found


def _layers_above(local: np.ndarray, h: np.ndarray, voxel: float, cut: float):
    """:func:`_thin_layers` with the points above ``cut`` in cells of their own."""
    high = h > cut
    if high.all() or not high.any():
        return None
    lo_i, hi_i = np.flatnonzero(~high), np.flatnonzero(high)
    v_lo, inv_lo = fast_voxel_downsample(local[lo_i], voxel, return_inverse=True)
    v_hi, inv_hi = fast_voxel_downsample(local[hi_i], voxel, return_inverse=True)
    vox = np.concatenate([v_lo, v_hi])
    vox[:, 2] -= 0.5 * voxel
    inverse = np.empty(len(local), dtype=inv_lo.dtype)
    inverse[lo_i], inverse[hi_i] = inv_lo, inv_hi + len(v_lo)
    split = split_table(vox, plane=(np.array([0.0, 0.0, 1.0]), 0.0), height=cut, noise_filter=True, orient=False, cluster_radius=None)
    if split.object_mask.sum() < MIN_OBJECT_POINTS:
        return None  # nothing there after all: the first look's error stands
    return vox, inverse, split


def _flying_voxels(pts: np.ndarray, idx: np.ndarray, vp: np.ndarray, inverse: np.ndarray, n_voxels: int) -> np.ndarray:
    """Mask ``(V,)`` of the voxels most of whose points (of the input points ``idx`` searched) are
    flying pixels of the view from ``vp``."""
    fly = np.zeros(len(pts))
    fly[idx[flying_pixels(pts[idx], vp)]] = 1.0
    return np.bincount(inverse, weights=fly, minlength=n_voxels) > 0.5 * np.bincount(inverse, minlength=n_voxels)


def _nearest_cluster(scan: _Scan, above_idx: np.ndarray, cluster_radius: float) -> np.ndarray:
    """Mask over ``above_idx`` of the connected part nearest the scene centre (the rule of
    :func:`~shapegrasp.geometry.table.split_table`): the object when nothing says which."""
    pts = scan.vox
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    centre[2] = float(np.median(pts[above_idx, 2]))  # at the object's height
    return largest_cluster_near(pts[above_idx], cluster_radius, centre)


def _candidates(scan: _Scan, outliers: bool) -> np.ndarray:
    """Indices of the voxels that may belong to an object: above the table, flying pixels and
    stray points removed."""
    idx = np.flatnonzero(scan.above if scan.flying is None else scan.above & ~scan.flying)
    if outliers and len(idx):
        idx = idx[remove_statistical_outliers(scan.vox[idx], min_distance=OUTLIER_DISTANCE * scan.voxel)]
    return idx


def _with_edges(scan: _Scan, idx: np.ndarray, mine: np.ndarray) -> np.ndarray:
    """The object's voxels ``idx[mine]`` and the flying-pixel voxels that belong with it: each
    connected patch of them (links within :data:`SEGMENT_RADIUS`) that touches the object more
    than anything else on the table. They decide neither what the object is nor where its
    neighbours are, but the object keeps what it kept without the search (a surface seen edge-on
    that the search took for flying pixels, the veil along its own silhouette)."""
    obj = idx[mine]
    if scan.flying is None or not len(obj):
        return obj
    fly = np.flatnonzero(scan.above & scan.flying)
    if not len(fly):
        return obj
    from scipy.spatial import cKDTree

    dist, near = cKDTree(scan.vox[idx]).query(scan.vox[fly])
    touch = dist <= SEGMENT_RADIUS
    part = components(len(fly), link_pairs(scan.vox[fly], SEGMENT_RADIUS))  # (F,)
    to_obj = np.bincount(part, weights=touch & mine[near], minlength=part.max() + 1)
    to_other = np.bincount(part, weights=touch & ~mine[near], minlength=part.max() + 1)
    keep = (to_obj > 0) & (to_obj >= to_other)
    return np.sort(np.concatenate([obj, fly[keep[part]]]))


def _segments(scan: _Scan, idx: np.ndarray) -> np.ndarray:
    """Object label of every candidate voxel ``idx``."""
    return segment_objects(scan.vox[idx], viewpoint=scan.viewpoint, standing=0.01 if scan.plane is not None else None)


def _finish(scan: _Scan, obj_idx: np.ndarray, obstacle_idx: np.ndarray, voxel, max_scene_points, max_obstacle_points, rng):
    """The :class:`PlanningInput` of the object voxels ``obj_idx``, with ``obstacle_idx`` (the other
    things on the table) in its collision cloud."""
    obj = scan.vox[obj_idx]
    obstacles = scan.vox[obstacle_idx]
    if scan.plane is None:
        T_cloud_plan = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
        obj_plan, table_plan, obst_plan, vp_plan = obj, obj[:0], obstacles, scan.viewpoint
    else:
        if len(obj) < MIN_OBJECT_POINTS:
            raise CloudError(f"only {len(obj)} points ({voxel * 1000:g} mm voxels) above the table; is the object cropped out?")
        # The planning frame: the table frame's axes, its origin under the object's centroid.
        shift = np.array([obj[:, 0].mean(), obj[:, 1].mean(), 0.0])
        origin = scan.foot + scan.R0 @ shift
        T_cloud_plan, R = _pose_from_frame(scan.basis, origin)
        obj_plan = obj - shift
        table_plan = scan.vox[scan.table] - shift
        obst_plan = obstacles - shift
        vp_plan = None if scan.viewpoint_cloud is None else (scan.viewpoint_cloud - origin) @ R
    if len(obj_plan) < MIN_OBJECT_POINTS:
        raise CloudError(f"only {len(obj_plan)} object points after downsampling with {voxel} m voxels; use a smaller voxel")
    scene = _build_scene(obj_plan, table_plan, max_scene_points, voxel, rng)
    near = _near_obstacles(obj_plan, obst_plan, max_obstacle_points, voxel, scan.plane is not None)
    if len(near):
        scene = np.concatenate([scene, near])
    return PlanningInput(
        object_points=obj_plan,
        scene_points=scene,
        T_cloud_plan=T_cloud_plan,
        has_table=scan.plane is not None,
        com=obj_plan.mean(axis=0),
        viewpoint=vp_plan,
        voxel=float(voxel),
        n_input=scan.n_input,
        narrowest_width=narrowest_width(obj_plan),
        points_cloud=scan.pts_in,
        obstacle_points=near,
    )


def _near_obstacles(obj: np.ndarray, obstacles: np.ndarray, budget: int, voxel: float, has_table: bool) -> np.ndarray:
    """The obstacle points within :data:`TABLE_MARGIN` of the object's bounding box (what a hand
    reaching for it can touch), on the finest voxel grid that keeps at most ``budget`` of them."""
    if len(obstacles) == 0 or budget <= 0:
        return obstacles[:0]
    lo, hi = obj.min(axis=0) - TABLE_MARGIN, obj.max(axis=0) + TABLE_MARGIN
    near = obstacles[np.all((obstacles >= lo) & (obstacles <= hi), axis=1)]
    if has_table and len(near):
        # Specks of table noise just above the object/table cut are no obstacle: keep the parts
        # (linked within 2 cm) that rise above OBSTACLE_HEIGHT.
        part = components(len(near), link_pairs(near, 0.02))
        top = np.full(part.max() + 1, -np.inf)
        np.maximum.at(top, part, near[:, 2])
        near = near[top[part] > OBSTACLE_HEIGHT]
    cell = voxel
    while len(near) > budget:
        cell *= 1.02 * np.sqrt(len(near) / budget)  # surfaces: count ~ area / cell²
        near = fast_voxel_downsample(near, cell)
    return near


def prepare(
    points: np.ndarray,
    table: str | tuple = "auto",
    voxel: float = 0.005,
    crop: tuple | None = None,
    max_scene_points: int = 1900,
    viewpoint=None,
    seed: int = 0,
    cluster_radius: float | None = 0.02,
    target=None,
    labels=None,
    label: int | None = None,
    outliers: bool = True,
    flying: bool = True,
    max_obstacle_points: int = 800,
) -> PlanningInput:
    """Turn a user cloud into the planners' inputs.

    Which object to plan for: the one under ``target`` (a point on or near it), the points whose
    ``labels`` equal ``label`` (a segmentation), or else the connected part of what stands on the
    table nearest the scene centre. Everything else above the table (neighbours, clutter) goes
    into the collision cloud C as obstacles; :func:`prepare_objects` prepares every object at once.

    Args:
        points: ``(N, 3)`` cloud in metres, in its own ("cloud") frame.
        table: ``"auto"`` (detect the table by RANSAC; none found means no table), ``"z0"`` (the
            cloud is z-up with the table top at z = 0, as the simulator renders it: points with
            z <= 5 mm are table), ``"none"`` (a full object cloud, no table), or a plane
            ``(normal (3,), d)`` with ``normal · p = d`` on the table top.
        voxel: voxel edge in metres for R (thesis Table 4.1: 0.005).
        crop: optional box ``(lo (3,), hi (3,))`` in the cloud frame; points outside are dropped.
        max_scene_points: most points of object and table in C (thesis: 1100 to 1900).
        viewpoint: optional sensor position ``(3,)`` in the cloud frame (for a depth image, the
            camera's optical centre: ``PinholeIntrinsics.viewpoint``).
        seed: seed for RANSAC and the random subsampling of C; same seed, same result.
        cluster_radius: without ``target`` or ``labels``, the object is the connected part of what
            stands on the table nearest the scene centre (links up to this many metres); None
            takes everything above it.
        target: ``(3,)`` a point on or near the object to grasp, cloud frame: the scene is split
            into objects (:func:`~shapegrasp.geometry.segment.segment_objects`, which also
            separates objects that touch) and the one nearest this point is planned for.
        labels: ``(N,)`` integer label per input point (an instance segmentation) ...
        label: ... and the label of the object to grasp.
        outliers: drop stray points (statistical outlier removal) above the table first.
        flying: with a ``viewpoint`` (a single depth view), the voxels made of the sensor's
            flying pixels (:func:`~shapegrasp.geometry.segment.flying_pixels`) take no part in
            the segmentation and are no obstacles; those next to the chosen object stay in R.
            Without a viewpoint nothing is searched. Pass False for a cloud merged from several
            views that still carries a viewpoint.
        max_obstacle_points: most obstacle points added to C (those within reach of the object).

    Returns:
        A :class:`PlanningInput`.

    Raises:
        CloudError: an unusable cloud, too few object points after cropping and the split, no
            object near ``target``, or a ``label`` no point carries.
        ConfigError: an unknown ``table`` mode or a bad parameter.
    """
    if max_scene_points < 1:
        raise ConfigError(f"max_scene_points must be positive (got {max_scene_points})")
    if (labels is None) != (label is None):
        raise ConfigError("labels and label go together: the per-point labels and the label of the object to grasp")
    if target is not None and labels is not None:
        raise ConfigError("choose the object by target or by labels, not both")
    if target is not None:
        target = np.asarray(target, dtype=np.float64).reshape(-1)
        if target.shape != (3,) or not np.isfinite(target).all():
            raise ConfigError(f"target must be a finite point (x, y, z) in metres, got {target.tolist()}")
    rng = np.random.default_rng(seed)
    scan = _scan(points, table, voxel, crop, viewpoint, rng, cluster_radius, labels, flying)
    idx = _candidates(scan, outliers)
    if labels is not None:
        mine = scan.vox_labels[idx] == label
        if not mine.any():
            present = np.unique(scan.vox_labels[idx])
            shown = ", ".join(str(v) for v in present[:12]) + (" ..." if len(present) > 12 else "")
            raise CloudError(f"no point above the table has label {label} (labels there: {shown or 'none'})")
    elif target is not None:
        seg = _segments(scan, idx)
        t = target if scan.plane is None else (target - scan.foot) @ scan.R0
        dist = np.linalg.norm(scan.vox[idx] - t, axis=1)
        # the nearest object large enough to plan for (specks and fragments are obstacles at most)
        sizable = np.bincount(seg)[seg] >= MIN_OBJECT_POINTS
        dist = np.where(sizable, dist, np.inf)
        if not np.isfinite(dist).any() or dist.min() > TARGET_RADIUS:
            far = f"the nearest is {dist.min() * 100:.1f} cm away" if np.isfinite(dist).any() else "there are none"
            raise CloudError(
                f"no object point within {TARGET_RADIUS * 100:g} cm of the target point ({far}); is it in the cloud's frame and metres?"
            )
        mine = seg == seg[int(np.argmin(dist))]
    elif scan.plane is not None and cluster_radius is not None and len(idx) > 1:
        mine = _nearest_cluster(scan, idx, cluster_radius)
    else:
        mine = np.ones(len(idx), dtype=bool)
    return _finish(scan, _with_edges(scan, idx, mine), idx[~mine], voxel, max_scene_points, max_obstacle_points, rng)


def prepare_objects(
    points: np.ndarray,
    table: str | tuple = "auto",
    voxel: float = 0.005,
    crop: tuple | None = None,
    max_scene_points: int = 1900,
    viewpoint=None,
    seed: int = 0,
    labels=None,
    background: int | None = 0,
    outliers: bool = True,
    flying: bool = True,
    max_obstacle_points: int = 800,
    min_points: int = MIN_OBJECT_POINTS,
) -> list[PlanningInput]:
    """One :class:`PlanningInput` per object on the table, each with the others as obstacles.

    The objects are the segments of :func:`~shapegrasp.geometry.segment.segment_objects` (largest
    first), or with ``labels`` the points of each label (but ``background``), in increasing label
    order. Objects of fewer than ``min_points`` voxels are obstacles only. The arguments are those
    of :func:`prepare`.

    Raises:
        CloudError: as :func:`prepare`, and when no object has ``min_points`` voxels.
    """
    if max_scene_points < 1:
        raise ConfigError(f"max_scene_points must be positive (got {max_scene_points})")
    rng = np.random.default_rng(seed)
    scan = _scan(points, table, voxel, crop, viewpoint, rng, None, labels, flying)
    idx = _candidates(scan, outliers)
    if labels is not None:
        seg = scan.vox_labels[idx]
        ids = [v for v in np.unique(seg) if background is None or v != background]
    else:
        seg = _segments(scan, idx)
        ids = list(np.unique(seg))
    ids = [v for v in ids if (seg == v).sum() >= min_points]
    if not ids:
        raise CloudError(f"no object of at least {min_points} points ({voxel * 1000:g} mm voxels) above the table")
    out = []
    for v in ids:  # a handful of objects: one input each
        mine = seg == v
        obj = _with_edges(scan, idx, mine)
        out.append(_finish(scan, obj, idx[~mine], voxel, max_scene_points, max_obstacle_points, np.random.default_rng(seed)))
    return out
