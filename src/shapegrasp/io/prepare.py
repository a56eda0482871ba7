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
from shapegrasp.geometry.sampling import fibonacci_sphere
from shapegrasp.geometry.table import plane_basis, split_table
from shapegrasp.io.clouds import validate_cloud

__all__ = [
    "PlanningInput",
    "prepare",
    "fast_voxel_downsample",
    "narrowest_width",
    "MIN_OBJECT_POINTS",
    "TABLE_MARGIN",
]

MIN_OBJECT_POINTS = 16  # fewest voxel-downsampled object points worth planning on
TABLE_MARGIN = 0.15  # metres: C always keeps the table this far around the object's footprint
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

    def to_cloud(self, points_plan: np.ndarray) -> np.ndarray:
        """Map ``(N, 3)`` planning-frame points into the input cloud's frame."""
        R = quat.to_rotmat(torch.as_tensor(self.T_cloud_plan[3:], dtype=torch.float64)).numpy()
        return np.asarray(points_plan, dtype=np.float64) @ R.T + self.T_cloud_plan[:3]


def fast_voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Average the points of each cubic voxel of edge ``voxel`` (same voxels and order as
    :func:`shapegrasp.geometry.cloud.voxel_downsample`), packing the voxel index into one int64
    so that a million points sort in a fraction of a second.

    Args:
        points: ``(N, 3)`` metres.
        voxel: edge length in metres.

    Returns:
        ``(M, 3)`` voxel centroids, sorted by voxel index (x slowest).
    """
    if len(points) == 0:
        return np.zeros((0, 3))
    ijk = np.floor(points / voxel).astype(np.int64)  # (N, 3)
    ijk -= ijk.min(axis=0)
    dims = ijk.max(axis=0) + 1  # (3,)
    if float(dims[0]) * float(dims[1]) * float(dims[2]) >= 2.0**62:
        raise CloudError(f"cloud spans too many {voxel} m voxels to downsample; crop it first")
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]  # (N,)
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    out = np.stack([np.bincount(inverse, weights=points[:, k], minlength=len(counts)) for k in range(3)], axis=1)
    return out / counts[:, None]  # (M, 3)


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


def prepare(
    points: np.ndarray,
    table: str | tuple = "auto",
    voxel: float = 0.005,
    crop: tuple | None = None,
    max_scene_points: int = 1900,
    viewpoint=None,
    seed: int = 0,
    cluster_radius: float | None = 0.02,
) -> PlanningInput:
    """Turn a user cloud into the planners' inputs.

    Args:
        points: ``(N, 3)`` cloud in metres, in its own ("cloud") frame.
        table: ``"auto"`` (detect the table by RANSAC; none found means no table), ``"z0"`` (the
            cloud is z-up with the table top at z = 0, as the simulator renders it: points with
            z <= 5 mm are table), ``"none"`` (a full object cloud, no table), or a plane
            ``(normal (3,), d)`` with ``normal · p = d`` on the table top.
        voxel: voxel edge in metres for R (thesis Table 4.1: 0.005).
        crop: optional box ``(lo (3,), hi (3,))`` in the cloud frame; points outside are dropped.
        max_scene_points: most points in C (thesis: 1100 to 1900).
        viewpoint: optional sensor position ``(3,)`` in the cloud frame (for a depth image, the
            camera's optical centre: ``PinholeIntrinsics.viewpoint``).
        seed: seed for RANSAC and the random subsampling of C; same seed, same result.
        cluster_radius: with a table, keep only the connected part of what stands on it nearest
            the scene centre (links up to this many metres); None keeps everything above it.

    Returns:
        A :class:`PlanningInput`.

    Raises:
        CloudError: an unusable cloud, or too few object points after cropping and the split.
        ConfigError: an unknown ``table`` mode or a bad parameter.
    """
    if not voxel > 0:
        raise ConfigError(f"voxel must be positive (got {voxel})")
    if max_scene_points < 1:
        raise ConfigError(f"max_scene_points must be positive (got {max_scene_points})")
    pts = validate_cloud(points)  # (N, 3)
    n_input = len(pts)
    rng = np.random.default_rng(seed)
    vp = None if viewpoint is None else np.asarray(viewpoint, dtype=np.float64).reshape(3)

    if crop is not None:
        lo, hi = (np.asarray(c, dtype=np.float64).reshape(3) for c in crop)
        pts = pts[np.all((pts >= lo) & (pts <= hi), axis=1)]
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
        obj_plan = fast_voxel_downsample(pts, voxel)
        table_plan = obj_plan[:0]
        T_cloud_plan = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
        vp_plan = vp
    else:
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
        vox = fast_voxel_downsample(local, voxel)
        vox[:, 2] -= 0.5 * voxel
        split = split_table(vox, plane=(np.array([0.0, 0.0, 1.0]), 0.0), orient=False, cluster_radius=cluster_radius)
        obj = vox[split.object_mask]
        if len(obj) < MIN_OBJECT_POINTS:
            raise CloudError(f"only {len(obj)} points ({voxel * 1000:g} mm voxels) above the table; is the object cropped out?")
        # The planning frame: the same axes, its origin under the object's centroid.
        shift = np.array([obj[:, 0].mean(), obj[:, 1].mean(), 0.0])
        origin = foot + R0 @ shift
        T_cloud_plan, R = _pose_from_frame(basis, origin)
        obj_plan = obj - shift
        table_plan = vox[split.table_mask] - shift
        vp_plan = None if vp is None else (vp - origin) @ R

    if len(obj_plan) < MIN_OBJECT_POINTS:
        raise CloudError(f"only {len(obj_plan)} object points after downsampling with {voxel} m voxels; use a smaller voxel")
    scene = _build_scene(obj_plan, table_plan, max_scene_points, voxel, rng)
    return PlanningInput(
        object_points=obj_plan,
        scene_points=scene,
        T_cloud_plan=T_cloud_plan,
        has_table=plane is not None,
        com=obj_plan.mean(axis=0),
        viewpoint=vp_plan,
        voxel=float(voxel),
        n_input=n_input,
        narrowest_width=narrowest_width(obj_plan),
        points_cloud=pts_in,
    )
