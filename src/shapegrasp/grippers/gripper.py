"""Grippers as data: a :class:`Gripper` made of :class:`Preshape` s (thesis §3.3.1, Figure 3.1).

For every preshape (a fixed finger configuration) the build derives, from the MuJoCo model of the
description:

* ``G`` — the full surface cloud of the hand (the outer surface of the union of its convex parts);
* ``S`` — the inner contact surface: points of ``G`` that face the grasp centre and can see it
  (palm and finger surfaces that face the grasp region);
* the TCP, the centroid of ``S``;
* the SDF grid of the hand (negative inside), and a nearest-``S`` index field used by the
  collision gradient (eq. 3.7).

The result is cached on disk keyed by a hash of the description and its files.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from shapegrasp.errors import GripperError
from shapegrasp.geometry import quaternion as quat
from shapegrasp.geometry import transforms as tf
from shapegrasp.geometry.cloud import farthest_point_indices, voxel_downsample
from shapegrasp.geometry.grid import GridSpec, trilinear
from shapegrasp.grippers.cache import BUILD_VERSION, arrays_path, build_key, read_summary, write_summary
from shapegrasp.grippers.description import GripperDescription, load_description
from shapegrasp.grippers.model import PREFIX, GeomPart, SelfContact, geom_hulls, hand_model, joint_qpos, preshape_parts, self_contacts
from shapegrasp.grippers.sdf import compose_preshape_sdf, hull_planes, part_sdf_grid, segment_hits_hull

__all__ = ["Preshape", "Gripper", "GripperTensors", "FingerSweep", "finger_sweep", "load_gripper"]

SWEEP_FRACTIONS = (0.25, 0.5, 0.75, 1.0)  # of the way from a preshape to closed, where the closing hand is posed
# Distances are exact (up to trilinear interpolation) within this band around each part; farther
# out a part's grid reads its border value plus the distance to the grid box, an overestimate that
# is still larger than the band, which is all a collision test needs.
SDF_BAND = 0.01


@dataclass
class Preshape:
    """One finger configuration with its derived geometry (gripper frame, metres)."""

    name: str
    index: int  # position in the gripper's preshape list
    joints: dict[str, float]  # finger joint values (rad or m)
    points_G: np.ndarray  # (Ng, 3) full surface
    normals_G: np.ndarray  # (Ng, 3) outward unit normals
    points_S: np.ndarray  # (Ns, 3) inner contact surface
    normals_S: np.ndarray  # (Ns, 3)
    tcp: np.ndarray  # (3,) tool centre point = centroid of S
    grasp_center: np.ndarray  # (3,) the point S was chosen to face
    hull_points: np.ndarray  # (Nh, 3) vertices of the convex hull of G (extreme points)
    sdf: np.ndarray  # (nz, ny, nx) float32 on Gripper.sdf_grid
    part_poses: dict[str, np.ndarray] = field(default_factory=dict)  # geom name -> T_grip_part (7,)
    sweep_points: np.ndarray = field(
        default_factory=lambda: np.zeros((0, 3))
    )  # (Nw, 3) hull vertices of the hand closing from here (SWEEP_FRACTIONS)
    self_contacts: list[SelfContact] = field(
        default_factory=list
    )  # bodies of the hand that overlap here (grippers.model.self_contacts); the simulator ignores their contacts


@dataclass
class GripperTensors:
    """Batched, padded tensors of all preshapes, as the planners consume them.

    ``P`` preshapes; clouds padded to the longest with zero weight.
    """

    S: torch.Tensor  # (P, Ns, 3) inner surface
    S_n: torch.Tensor  # (P, Ns, 3) its outward unit normals
    S_w: torch.Tensor  # (P, Ns) 1 for real points, 0 for padding
    G: torch.Tensor  # (P, Ng, 3) full surface
    G_w: torch.Tensor  # (P, Ng)
    hull: torch.Tensor  # (P, Nh, 3) extreme points of G (padding repeats a real vertex)
    sweep: torch.Tensor  # (P, Nw, 3) extreme points of the hand while it closes (padding repeats a real vertex)
    tcp: torch.Tensor  # (P, 3)
    sdf: torch.Tensor  # (P, nz, ny, nx)
    sdf_grid: GridSpec
    nn_index: torch.Tensor  # (P, mz, my, mx) int64: index into S of the nearest inner-surface point
    nn_grid: GridSpec


class Gripper:
    """A gripper: its description, its preshapes and their SDF grids."""

    def __init__(
        self,
        description: GripperDescription,
        preshapes: list[Preshape],
        sdf_grid: GridSpec,
        nn_grid: GridSpec,
        nn_index: np.ndarray,
        build_seconds: float = 0.0,
        from_cache: bool = False,
    ):
        self.description = description
        self.preshapes = preshapes
        self.sdf_grid = sdf_grid
        self.nn_grid = nn_grid
        self.nn_index = nn_index  # (P, mz, my, mx) int32
        self.build_seconds = build_seconds
        self.from_cache = from_cache
        self._tensors: dict[tuple, GripperTensors] = {}

    @property
    def name(self) -> str:
        return self.description.name

    def __len__(self) -> int:
        return len(self.preshapes)

    def __repr__(self) -> str:
        return f"Gripper({self.name!r}, preshapes={[p.name for p in self.preshapes]})"

    @property
    def max_opening(self) -> float:
        if self.description.max_opening is not None:
            return float(self.description.max_opening)
        return float(max(_free_width(p, self.sdf_grid) for p in self.preshapes))

    def summary(self) -> dict:
        """Name, preshapes, opening and model: what ``shapegrasp grippers`` lists."""
        return {
            "name": self.name,
            "preshapes": [p.name for p in self.preshapes],
            "max_opening_m": round(self.max_opening, 4),
            "model": self.description.model,
            "self_contacts": {p.name: [[c.body1, c.body2, round(c.depth, 5)] for c in p.self_contacts] for p in self.preshapes},
        }

    def preshape_of(self, name: str, index: int = -1) -> Preshape:
        """The preshape a grasp names: by ``index`` when that preshape has ``name``, else by name."""
        if 0 <= index < len(self.preshapes) and self.preshapes[index].name == name:
            return self.preshapes[index]
        for p in self.preshapes:
            if p.name == name:
                return p
        raise GripperError(
            f"grasp preshape {name!r} is not a preshape of gripper {self.name!r} "
            f"({', '.join(p.name for p in self.preshapes)}); use the gripper it was planned for"
        )

    def preshape_mesh(self, index: int) -> trimesh.Trimesh:
        """The hand at preshape ``index`` as one triangle mesh in the gripper frame: the convex
        collision parts of the model, posed by forward kinematics at the preshape's joints (what
        the simulator collides; for pictures and the 3D viewer). Cached per preshape."""
        cache = self.__dict__.setdefault("_preshape_meshes", {})
        if index not in cache:
            if not 0 <= index < len(self.preshapes):
                raise GripperError(f"{self.name} has no preshape {index} (it has {len(self.preshapes)})")
            model, hulls = self.kinematics()
            parts = preshape_parts(model, joint_qpos(model, self.description, dict(self.preshapes[index].joints)), hulls)
            meshes = []
            for pt in parts:
                m = pt.hull.copy()
                m.apply_transform(tf.pose_to_matrix(np.asarray(pt.pose, dtype=np.float64)))
                meshes.append(m)
            cache[index] = trimesh.util.concatenate(meshes)
        return cache[index]

    def kinematics(self):
        """The hand's MuJoCo model (no actuators) and its parts' convex hulls, built once (for
        posing the hand: pictures, the closing fingers)."""
        model = self.__dict__.get("_kin_model")
        if model is None:
            model = self.__dict__["_kin_model"] = hand_model(self.description)
            self.__dict__["_kin_hulls"] = geom_hulls(model)
        return model, self.__dict__["_kin_hulls"]

    def finger_sweeps(self, centre_y: list[float]) -> list["FingerSweep"]:
        """Each preshape's :class:`FingerSweep` (cached); ``centre_y`` the middle of each
        preshape's opening along y, gripper frame (which fingers are on which side)."""
        key = tuple(round(float(c), 6) for c in centre_y)
        cache = self.__dict__.setdefault("_finger_sweeps", {})
        if key not in cache:
            model, hulls = self.kinematics()
            cache[key] = [finger_sweep(model, self.description, dict(p.joints), c, hulls) for p, c in zip(self.preshapes, key)]
        return cache[key]

    def self_contact_pairs(self) -> set[tuple[str, str]]:
        """Body pairs (names without the ``hand/`` prefix) that overlap at some preshape."""
        return {(c.body1, c.body2) for p in self.preshapes for c in p.self_contacts}

    def tensors(
        self, device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32, max_inner: int | None = None
    ) -> GripperTensors:
        """Stacked tensors of all preshapes on ``device`` (memoised).

        ``max_inner`` caps the inner-surface points per preshape by farthest-point sampling, which
        keeps S evenly spread while bounding the work per particle.
        """
        key = (str(device), dtype, max_inner)
        if key not in self._tensors:
            self._tensors[key] = _stack(self, torch.device(device), dtype, max_inner)
        return self._tensors[key]

    def sdf(self, points_grip: torch.Tensor, preshape: torch.Tensor) -> torch.Tensor:
        """SDF (metres, negative inside) of points in the gripper frame.

        Args:
            points_grip: ``(B, N, 3)``.
            preshape: ``(B,)`` preshape index of each batch entry.
        """
        t = self.tensors(points_grip.device, points_grip.dtype)
        return trilinear(t.sdf[preshape], t.sdf_grid, points_grip)


def _free_width(p: Preshape, spec: GridSpec) -> float:
    """Largest free span along y through the TCP (a 0.5 mm scan of the SDF)."""
    ys = np.arange(-0.15, 0.15, 0.0005)
    pts = np.stack([np.full_like(ys, p.tcp[0]), ys, np.full_like(ys, p.tcp[2])], axis=1)
    vals = trilinear(torch.as_tensor(p.sdf, dtype=torch.float64)[None], spec, torch.as_tensor(pts)[None])[0].numpy()
    free = vals > 0
    # the free run that contains y = tcp_y
    i0 = int(np.argmin(np.abs(ys - p.tcp[1])))
    if not free[i0]:
        return 0.0
    lo = i0
    while lo > 0 and free[lo - 1]:
        lo -= 1
    hi = i0
    while hi < len(ys) - 1 and free[hi + 1]:
        hi += 1
    return float(ys[hi] - ys[lo])


def _stack(g: Gripper, device: torch.device, dtype: torch.dtype, max_inner: int | None = None) -> GripperTensors:
    P = len(g.preshapes)
    keep = [farthest_point_indices(p.points_S, max_inner) if max_inner else np.arange(len(p.points_S)) for p in g.preshapes]

    def pad(arrs: list[np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
        n = max(len(a) for a in arrs)
        out = np.zeros((P, n, 3))
        w = np.zeros((P, n))
        for i, a in enumerate(arrs):
            out[i, : len(a)] = a
            out[i, len(a) :] = a[0]
            w[i, : len(a)] = 1.0
        return torch.as_tensor(out, dtype=dtype, device=device), torch.as_tensor(w, dtype=dtype, device=device)

    S, S_w = pad([p.points_S[k] for p, k in zip(g.preshapes, keep)])
    S_n, _ = pad([p.normals_S[k] for p, k in zip(g.preshapes, keep)])
    G, G_w = pad([p.points_G for p in g.preshapes])
    hull, _ = pad([p.hull_points for p in g.preshapes])
    sweep, _ = pad([p.sweep_points if len(p.sweep_points) else p.hull_points for p in g.preshapes])
    return GripperTensors(
        S=S,
        S_n=S_n,
        S_w=S_w,
        G=G,
        G_w=G_w,
        hull=hull,
        sweep=sweep,
        tcp=torch.as_tensor(np.stack([p.tcp for p in g.preshapes]), dtype=dtype, device=device),
        sdf=torch.as_tensor(np.stack([p.sdf for p in g.preshapes]), dtype=dtype, device=device),
        sdf_grid=g.sdf_grid,
        nn_index=torch.as_tensor(_remap_nn(g, keep), device=device),
        nn_grid=g.nn_grid,
    )


def _remap_nn(g: Gripper, keep: list[np.ndarray]) -> np.ndarray:
    """Nearest-S indices into the kept subset of each preshape's S."""
    out = g.nn_index.astype(np.int64)
    if all(len(k) == len(p.points_S) for k, p in zip(keep, g.preshapes)):
        return out
    centers = g.nn_grid.cell_centers().reshape(-1, 3).numpy()
    return np.stack([cKDTree(p.points_S[k]).query(centers)[1].reshape(g.nn_grid.shape[::-1]) for p, k in zip(g.preshapes, keep)]).astype(
        np.int64
    )


# ---------------------------------------------------------------------------------------------
# building


def _surface(parts: list[GeomPart], voxel: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Outer surface of the union of the parts: dense samples, minus those inside another part."""
    rng = np.random.default_rng(seed)
    pts, nrm, owner = [], [], []
    for k, part in enumerate(parts):
        count = int(np.ceil(part.hull.area / (voxel * voxel) * 6)) + 16
        p, fi = trimesh.sample.sample_surface(part.hull, count, seed=int(rng.integers(1 << 31)))
        pts.append(tf.transform_points(part.pose, np.asarray(p)))
        nrm.append(np.asarray(part.hull.face_normals[fi]) @ quat.to_rotmat(part.pose[3:]).T)
        owner.append(np.full(len(p), k))
    P, N, O = np.concatenate(pts), np.concatenate(nrm), np.concatenate(owner)
    keep = np.ones(len(P), dtype=bool)
    for k, part in enumerate(parts):
        n, d = hull_planes(part.hull)
        local = tf.inverse_transform_points(part.pose, P)
        # only points within the part's bounding box can be inside it
        lo, hi = part.hull.bounds
        near = np.nonzero(np.all((local > lo) & (local < hi), axis=1) & (O != k))[0]
        inside = (local[near] @ n.T - d).max(axis=1) < -0.5e-3
        keep[near[inside]] = False
    return voxel_downsample(P[keep], voxel, N[keep])


def _segments_cross_box(start: np.ndarray, ends: np.ndarray, lo: np.ndarray, hi: np.ndarray, pad: float = 1e-6) -> np.ndarray:
    """Whether the segments ``start -> ends[i]`` meet the box ``[lo, hi]`` grown by ``pad`` (slab test)."""
    v = ends - start
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (lo - pad - start) / v
        t1 = (hi + pad - start) / v
    tmin = np.where(v == 0, np.where((start >= lo - pad) & (start <= hi + pad), -np.inf, np.inf), np.minimum(t0, t1))
    tmax = np.where(v == 0, np.where((start >= lo - pad) & (start <= hi + pad), np.inf, -np.inf), np.maximum(t0, t1))
    enter = np.maximum(tmin.max(axis=1), 0.0)
    leave = np.minimum(tmax.min(axis=1), 1.0)
    return enter <= leave


def _inner_surface(
    parts: list[GeomPart], pts: np.ndarray, nrm: np.ndarray, center: np.ndarray, cos_min: float, max_dist: float
) -> np.ndarray:
    """Mask of the surface points that face ``center`` and see it unobstructed."""
    to_c = center - pts
    dist = np.linalg.norm(to_c, axis=1)
    facing = np.einsum("ij,ij->i", nrm, to_c) > cos_min * dist
    mask = facing & (dist <= max_dist)
    for part in parts:
        local_c = tf.inverse_transform_points(part.pose, center[None])[0]
        n, d = hull_planes(part.hull)
        if (local_c @ n.T - d).max() < 0:
            raise GripperError(f"grasp centre {center.tolist()} lies inside part {part.name!r}")
        local_p = tf.inverse_transform_points(part.pose, pts[mask])
        # only segments that cross the part's bounding box can pass through the part
        idx = np.nonzero(mask)[0]
        cross = np.nonzero(_segments_cross_box(local_c, local_p, *part.hull.bounds))[0]
        hit = segment_hits_hull(part.hull, local_c, local_p[cross], stop_before=1.5e-3)
        mask[idx[cross[hit]]] = False
    return mask


def _closing_parts(model, desc: GripperDescription, joints: dict[str, float], fraction: float, hulls=None) -> list[GeomPart]:
    """The hand's parts posed ``fraction`` of the way from the preshape ``joints`` to the closed
    targets (clipped to the joint ranges; coupled joints follow, driven joints without a target hold)."""
    import mujoco

    followers = {c.joint for c in desc.couplings}
    q = {k: v for k, v in joints.items() if k not in followers}
    for j, target in desc.actuation.closed.items():
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, PREFIX + j)
        lo, hi = model.jnt_range[jid] if model.jnt_limited[jid] else (-np.inf, np.inf)
        start = joints.get(j, float(model.qpos0[model.jnt_qposadr[jid]]))
        q[j] = float(np.clip(start + fraction * (target - start), lo, hi))
    return preshape_parts(model, joint_qpos(model, desc, q), hulls)


def _closing_sweep(model, desc: GripperDescription, joints: dict[str, float], hulls=None) -> np.ndarray:
    """Extreme points of the hand as it closes from ``joints``: the hull vertices of its parts at
    each of :data:`SWEEP_FRACTIONS` of the way from the preshape to the closed targets."""
    out = []
    for f in SWEEP_FRACTIONS:
        parts = _closing_parts(model, desc, joints, f, hulls)
        out.append(np.concatenate([tf.transform_points(pt.pose, np.asarray(pt.hull.vertices)) for pt in parts]))
    # the lowest point of a posed hand is a vertex of this hull, whatever the pose
    return np.asarray(trimesh.convex.convex_hull(np.concatenate(out)).vertices)


CAPSULE_FRACTIONS = tuple(np.linspace(0.0, 1.0, 9)[1:])  # of the way to closed, where the closing fingers are posed as capsules
CAPSULE_MOVE = 1e-3  # m: a part that moves farther than this between open and closed is a finger link


@dataclass(frozen=True)
class FingerSweep:
    """The finger links of one preshape while the hand closes, each a capsule (a segment and a
    radius) in the gripper frame, at each of :data:`CAPSULE_FRACTIONS` of the way to closed.

    ``a``, ``b`` ``(M, 3)`` segment ends, ``radius`` ``(M,)``, ``side`` ``(M,)``: +1 for a link of a
    finger on the +y side of the middle of the opening, −1 on the −y side.
    ``turning``: whether a closing joint is a hinge (fingers that curl); for fingers that slide,
    the box between them is what they sweep, and the capsules add nothing."""

    a: np.ndarray
    b: np.ndarray
    radius: np.ndarray
    side: np.ndarray
    turning: bool


def _capsule(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """A capsule around a convex part's hull vertices: the segment along their principal axis and
    the 90th percentile of their distances from it, its ends pulled in by that radius."""
    c = vertices.mean(axis=0)
    _, _, vt = np.linalg.svd(vertices - c, full_matrices=False)
    u = vt[0]
    s = (vertices - c) @ u
    perp = np.linalg.norm((vertices - c) - np.outer(s, u), axis=1)
    r = float(np.percentile(perp, 90.0))
    lo, hi = float(s.min()), float(s.max())
    pull = min(r, 0.5 * (hi - lo))
    return c + (lo + pull) * u, c + (hi - pull) * u, r


def finger_sweep(model, desc: GripperDescription, joints: dict[str, float], centre_y: float, hulls=None) -> FingerSweep:
    """:class:`FingerSweep` of the preshape ``joints``: the parts that move while the hand closes,
    fitted with capsules at every fraction of the way to closed; a link's side is that of its
    centre in the open preshape relative to ``centre_y`` (the middle of the opening, gripper frame)."""
    import mujoco

    hulls = hulls if hulls is not None else geom_hulls(model)
    posed = lambda parts: [tf.transform_points(pt.pose, np.asarray(pt.hull.vertices)) for pt in parts]  # noqa: E731
    open_v = posed(_closing_parts(model, desc, joints, 0.0, hulls))
    closed_v = posed(_closing_parts(model, desc, joints, 1.0, hulls))
    links = [i for i, (v0, v1) in enumerate(zip(open_v, closed_v)) if np.linalg.norm(v0 - v1, axis=1).max() > CAPSULE_MOVE]
    sides = {i: 1.0 if open_v[i].mean(axis=0)[1] >= centre_y else -1.0 for i in links}
    a, b, r, side = [], [], [], []
    for f in CAPSULE_FRACTIONS:
        verts = posed(_closing_parts(model, desc, joints, float(f), hulls))
        for i in links:
            ai, bi, ri = _capsule(verts[i])
            a.append(ai)
            b.append(bi)
            r.append(ri)
            side.append(sides[i])
    turning = False
    for j in desc.actuation.closed:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, PREFIX + j)
        turning |= jid >= 0 and int(model.jnt_type[jid]) == int(mujoco.mjtJoint.mjJNT_HINGE)
    z = np.zeros((0, 3))
    return FingerSweep(
        a=np.asarray(a, dtype=np.float64).reshape(-1, 3) if a else z,
        b=np.asarray(b, dtype=np.float64).reshape(-1, 3) if b else z,
        radius=np.asarray(r, dtype=np.float64),
        side=np.asarray(side, dtype=np.float64),
        turning=bool(turning and links),
    )


PROGRESS_DELAY = 2.0  # s: a build that takes longer shows a progress bar on stderr


@contextmanager
def _one_torch_thread():
    """Run the build's tensor work on one thread: it is many small element-wise passes, where
    intra-op threads only add synchronisation (on a busy 2-core machine they made the SDF
    composition twenty times slower); the results are the same."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


PARALLEL_PARTS = 6  # distinct part shapes from which their SDF grids are built in parallel processes
PARALLEL_FACES = 200  # ... counting the parts whose hull has more faces than this


def _part_grid_task(vertices: np.ndarray, faces: np.ndarray, voxel: float) -> object:
    return part_sdf_grid(trimesh.Trimesh(vertices, faces, process=False), voxel, margin=SDF_BAND)


def _build_processes(n_tasks: int) -> int:
    """How many processes build part grids: one per core (at most 4) for a hand of many large
    parts, on a platform that can fork, outside a daemonic worker (which may not have children);
    else 1, in this process."""
    import multiprocessing as mp

    if n_tasks < PARALLEL_PARTS or "fork" not in mp.get_all_start_methods() or mp.current_process().daemon:
        return 1
    return max(1, min(4, os.cpu_count() or 1, n_tasks))


def _part_grids(shapes: dict[str, GeomPart], voxel: float, bar) -> dict:
    """SDF grid of every distinct part shape. The grids of a hand of many large parts are built on
    every core (each grid is one independent task; the result is the same as building them in turn)."""
    big = [k for k, p in shapes.items() if len(p.hull.faces) > PARALLEL_FACES]
    workers = _build_processes(len(big))
    grids = {}
    if workers > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("fork")) as pool:
            futures = {
                pool.submit(_part_grid_task, np.asarray(shapes[k].hull.vertices), np.asarray(shapes[k].hull.faces), voxel): k for k in big
            }
            for key, part in shapes.items():  # the small ones meanwhile, here
                if key not in big:
                    grids[key] = part_sdf_grid(part.hull, voxel, margin=SDF_BAND)
                    bar.update()
            for fut in as_completed(futures):
                grids[futures[fut]] = fut.result()
                bar.set_postfix_str(f"SDF of {shapes[futures[fut]].name}", refresh=False)
                bar.update()
        return {k: grids[k] for k in shapes}
    for key, part in shapes.items():
        bar.set_postfix_str(f"SDF of {part.name}", refresh=False)
        grids[key] = part_sdf_grid(part.hull, voxel, margin=SDF_BAND)
        bar.update()
    return grids


def _build(desc: GripperDescription, progress: bool = True) -> Gripper:
    from tqdm import tqdm

    t0 = time.perf_counter()
    model = hand_model(desc)
    hulls = geom_hulls(model)  # each part's hull once, shared by every pose
    posed: list[tuple[list[GeomPart], np.ndarray]] = []
    for spec_p in desc.preshapes:
        qpos = joint_qpos(model, desc, spec_p.joints)
        posed.append((preshape_parts(model, qpos, hulls), qpos))
    shapes: dict[str, GeomPart] = {}  # each distinct part shape, in order of appearance
    for parts, _ in posed:
        for part in parts:
            shapes.setdefault(part.key, part)
    P = len(desc.preshapes)
    bar = tqdm(
        total=len(shapes) + 2 * P,
        desc=f"building gripper {desc.name}",
        unit="step",
        delay=PROGRESS_DELAY,
        disable=not progress,
        file=sys.stderr,
        dynamic_ncols=True,
        leave=False,
    )
    with bar, _one_torch_thread():
        part_grids = _part_grids(shapes, desc.sdf_voxel, bar)

        pres: list[Preshape] = []
        all_pts = []
        for i, (spec_p, (parts, qpos)) in enumerate(zip(desc.preshapes, posed)):
            bar.set_postfix_str(f"surfaces of {spec_p.name}", refresh=False)
            G, nG = _surface(parts, desc.full_voxel, seed=i)
            Sd, nSd = _surface(parts, desc.surface_voxel, seed=100 + i)
            center = np.asarray(spec_p.grasp_center or desc.grasp_center, dtype=np.float64)
            mask = _inner_surface(parts, Sd, nSd, center, desc.inner_cos, desc.inner_max_distance)
            if mask.sum() < 8:
                raise GripperError(
                    f"gripper {desc.name!r} preshape {spec_p.name!r}: only {int(mask.sum())} inner-surface points; "
                    "check grasp_center, inner_cos and inner_max_distance"
                )
            S, nS = Sd[mask], nSd[mask]
            # extreme points of the hand: the hull of the parts' own hull vertices (exact, and far
            # fewer than the hull of the sampled cloud)
            part_verts = np.concatenate([tf.transform_points(pt.pose, np.asarray(pt.hull.vertices)) for pt in parts])
            hull_pts = np.asarray(trimesh.convex.convex_hull(part_verts).vertices)
            sweep = _closing_sweep(model, desc, spec_p.joints, hulls)
            pres.append(
                Preshape(
                    name=spec_p.name,
                    index=i,
                    joints=dict(spec_p.joints),
                    points_G=G,
                    normals_G=nG,
                    points_S=S,
                    normals_S=nS,
                    tcp=S.mean(axis=0),
                    grasp_center=center,
                    hull_points=hull_pts,
                    sdf=np.zeros(0, dtype=np.float32),
                    part_poses={p.name: p.pose for p in parts},
                    sweep_points=sweep,
                    self_contacts=self_contacts(model, qpos),
                )
            )
            all_pts.append(G)
            bar.update()
        allp = np.concatenate(all_pts)
        sdf_grid = GridSpec.around(allp.min(0), allp.max(0), desc.sdf_voxel, desc.sdf_margin)
        for p, (parts, _) in zip(pres, posed):
            bar.set_postfix_str(f"SDF of {p.name}", refresh=False)
            p.sdf = compose_preshape_sdf([(part_grids[pt.key], pt.pose) for pt in parts], sdf_grid)
            bar.update()
        # Nearest inner-surface point for the collision gradient: a coarser grid is plenty.
        nn_grid = GridSpec.around(allp.min(0), allp.max(0), 2 * desc.sdf_voxel, desc.sdf_margin)
        centers = nn_grid.cell_centers().reshape(-1, 3).numpy()
        nn = np.stack([cKDTree(p.points_S).query(centers)[1].reshape(nn_grid.shape[::-1]).astype(np.int32) for p in pres])
    return Gripper(desc, pres, sdf_grid, nn_grid, nn, build_seconds=time.perf_counter() - t0)


# ---------------------------------------------------------------------------------------------
# caching

_ARRAYS = ("points_G", "normals_G", "points_S", "normals_S", "tcp", "grasp_center", "hull_points", "sdf", "sweep_points")


def _save(g: Gripper, path: Path) -> None:
    arrays: dict[str, np.ndarray] = {"nn_index": g.nn_index}
    meta = {
        "version": BUILD_VERSION,
        "sdf_grid": g.sdf_grid.to_dict(),
        "nn_grid": g.nn_grid.to_dict(),
        "build_seconds": g.build_seconds,
        "preshapes": [],
    }
    for p in g.preshapes:
        for a in _ARRAYS:
            arrays[f"{p.index}/{a}"] = getattr(p, a)
        for k, v in p.part_poses.items():
            arrays[f"{p.index}/part/{k}"] = v
        meta["preshapes"].append(
            {
                "name": p.name,
                "joints": p.joints,
                "parts": list(p.part_poses),
                "self_contacts": [[c.body1, c.body2, c.depth] for c in p.self_contacts],
            }
        )
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


def _load(desc: GripperDescription, path: Path) -> Gripper | None:
    try:
        with np.load(path) as z:
            meta = json.loads(bytes(z["meta"]).decode())
            if meta.get("version") != BUILD_VERSION:
                return None
            pres = []
            for i, pm in enumerate(meta["preshapes"]):
                kw = {a: z[f"{i}/{a}"] for a in _ARRAYS}
                poses = {k: z[f"{i}/part/{k}"] for k in pm["parts"]}
                contacts = [SelfContact(str(a), str(b), float(d)) for a, b, d in pm["self_contacts"]]
                pres.append(Preshape(name=pm["name"], index=i, joints=pm["joints"], part_poses=poses, self_contacts=contacts, **kw))
            nn = z["nn_index"]
    except (OSError, KeyError, ValueError, TypeError):
        return None
    return Gripper(
        desc,
        pres,
        GridSpec.from_dict(meta["sdf_grid"]),
        GridSpec.from_dict(meta["nn_grid"]),
        nn,
        build_seconds=meta.get("build_seconds", 0.0),
        from_cache=True,
    )


_MEMO: dict[str, Gripper] = {}


def load_gripper(name_or_desc: str | Path | GripperDescription, use_cache: bool = True, progress: bool = True) -> Gripper:
    """Load a gripper by built-in name, description file, or description object.

    Derived data is read from the on-disk cache when present, else built (a few seconds; a build
    that takes longer than :data:`PROGRESS_DELAY` shows a progress bar on stderr unless
    ``progress`` is off) and cached.
    """
    desc = name_or_desc if isinstance(name_or_desc, GripperDescription) else load_description(name_or_desc)
    key = build_key(desc)
    # The on-disk cache is shared by descriptions that differ only in what derives nothing (ranking
    # weights, particle counts, planner options); the process's memo is not: each description gets
    # a gripper that carries it.
    memo = f"{key}-{hashlib.sha256(json.dumps(desc.to_dict(), sort_keys=True, default=str).encode()).hexdigest()[:16]}"
    if use_cache and memo in _MEMO:
        return _MEMO[memo]
    path = arrays_path(desc)
    g = _load(desc, path) if use_cache and path.is_file() else None
    if g is None:
        g = _build(desc, progress=progress)
        if use_cache:
            try:
                _save(g, path)
            except OSError:
                pass  # a read-only cache is not an error; the gripper is still usable
    if use_cache:
        _MEMO[memo] = g
        if read_summary(desc) is None:
            write_summary(desc, g.summary())
    return g
