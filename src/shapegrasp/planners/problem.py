"""Everything a plan needs as tensors on one device: the gripper's preshapes, the object's
closest-point field, the collision points and the initial particles.

Particles are grouped by preshape: particle ``j`` uses preshape ``j // n`` and all preshapes
start from the same ``n`` poses (thesis Table 4.1: "number of initializations per preshape").
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from shapegrasp.errors import ConfigError
from shapegrasp.geometry import quaternion as Q
from shapegrasp.geometry import sampling
from shapegrasp.grippers.gripper import Gripper
from shapegrasp.planners.config import InitConfig
from shapegrasp.planners.matching import FIELD_MARGIN, ObjectField, StackedField

__all__ = ["Problem", "build_problem", "problem_for", "problem_with_particles", "initial_tcp_poses", "facing_direction", "shadow_points"]


SCREEN_STRIDE = 4  # the exact test's first read: every 4th point of C


@dataclass
class Problem:
    """Tensors of one planning problem (planning frame: z up, table at z = 0 when present)."""

    gripper: Gripper
    P: int  # preshapes
    n: int  # particles per preshape
    preshape: Tensor  # (J,) preshape index of each particle
    S_tcp: Tensor  # (P, Ns, 3) inner surface in the TCP frame, moved out by the standoff (matched)
    S_true_tcp: Tensor  # (P, Ns, 3) the inner surface itself, TCP frame (reported errors)
    S_w: Tensor  # (P, Ns) 1 = real point, 0 = padding
    S_grip: Tensor  # (P, Ns, 3) inner surface in the gripper frame
    tcp: Tensor  # (P, 3) TCP in the gripper frame
    hull_tcp: Tensor  # (P, Nh, 3) extreme points of the hand, TCP frame
    sweep_tcp: Tensor  # (P, Nw, 3) extreme points of the hand while it closes, TCP frame
    G_tcp: Tensor  # (P, Ng, 3) full surface, TCP frame
    G_w: Tensor  # (P, Ng)
    sdf: StackedField  # preshape SDFs (gripper frame)
    nn: StackedField  # nearest inner-surface point index (gripper frame)
    precond: Tensor  # (P,) rotation preconditioner A of eq. 2.26
    hand_radius: Tensor  # (P,) radius of the hand around its TCP, m
    field: ObjectField  # closest point in R
    object_points: Tensor  # (N, 3) R
    scene_points: Tensor  # (M, 3) C, for the final collision check
    col_pool: Tensor  # (Mp, 3) points of C the in-loop collision test draws from
    col_count: int  # points drawn per iteration
    com: Tensor  # (3,)
    obj_radius: float  # radius of R around the CoM, m
    has_table: bool
    theta0: Tensor  # (J, 7) initial TCP-frame poses
    generator: torch.Generator
    device: torch.device
    dtype: torch.dtype
    shadow: Tensor | None = None  # (Ms, 3) occlusion shadow behind R (single views), also part of C
    viewpoint: np.ndarray | None = None  # (3,) sensor position, planning frame
    com_radius: float | None = None  # m: the CoM term saturates beyond this (None: the thesis's quadratic)
    max_step: float | None = None  # m: longest SGD translation step (None: the thesis's unclipped step)
    max_step_rotation: float = 0.26  # rad: longest SGD rotation step, when max_step is set
    occluded_weight: float = 1.0  # weight of matching pairs behind the visible surface (single views)

    @property
    def viewpoint_t(self) -> Tensor | None:
        """The viewpoint as a tensor on the problem's device (None for clouds without one)."""
        if self.viewpoint is None:
            return None
        if "_vp" not in self.__dict__:
            self.__dict__["_vp"] = torch.as_tensor(self.viewpoint, dtype=self.dtype, device=self.device)
        return self.__dict__["_vp"]

    @property
    def J(self) -> int:
        """Particles (``P × n`` for a plan from scratch; a warm start keeps the best few of any preshape)."""
        return int(self.preshape.shape[0])

    def object_normals(self) -> Tensor:
        """``(N, 3)`` unit normals of R (PCA, facing the sensor when it is known); computed once."""
        if "_normals" not in self.__dict__:
            R = self.object_points.detach().cpu().numpy().astype(np.float64)
            n = object_normals_of(R, self.viewpoint, self.com.detach().cpu().numpy())
            self.__dict__["_normals"] = torch.as_tensor(n, dtype=self.dtype, device=self.device)
        return self.__dict__["_normals"]

    def exact_points(self, margin: float = 0.0) -> Tensor:
        """The points of C that the exact collision tests read for a clearance of ``margin``, m.

        With a table, those tests also keep the whole hand above the table plane (z = 0), so a
        point of C more than ``margin`` below it (the sensor's noise on the table, 4-15 % of C
        on household views) is farther than ``margin`` from any hand they accept and cannot change
        their answer: it is left out. Without a table: all of C.
        """
        cache = self.__dict__.setdefault("_exact_points", {})
        key = float(margin)
        if key not in cache:
            C = self.scene_points
            cache[key] = C[C[:, 2] >= -max(key, 0.0)] if self.has_table else C
        return cache[key]

    def screen_points(self, margin: float = 0.0) -> Tensor:
        """Every :data:`SCREEN_STRIDE`-th point of :meth:`exact_points`: the exact test reads
        these first and the rest only for the poses they leave free."""
        cache = self.__dict__.setdefault("_screen_points", {})
        key = float(margin)
        if key not in cache:
            cache[key] = self.exact_points(margin)[::SCREEN_STRIDE].contiguous()
        return cache[key]

    def inner_surface(self) -> tuple[Tensor, Tensor]:
        """Each particle's matched inner surface and its weights, ``(J, Ns, 3)`` and ``(J, Ns)``
        (gathered once per preshape assignment, not every iteration)."""
        if self.__dict__.get("_S_for") is not self.preshape:
            self.__dict__["_S_of"] = (self.S_tcp[self.preshape], self.S_w[self.preshape])
            self.__dict__["_S_for"] = self.preshape
        return self.__dict__["_S_of"]

    def preshape_blocks(self) -> tuple[Tensor, Tensor] | None:
        """The inner surfaces and weights of the particles' preshape blocks, ``(B, Ns, 3)`` and
        ``(B, Ns)``, when the particles come in ``B`` contiguous runs of one preshape each, all
        of the same length (a plan from scratch: preshape-major; the hybrid: one run); None
        otherwise. Computed once per preshape assignment."""
        if self.__dict__.get("_blocks_for") is not self.preshape:
            runs = self.runs_of(self.preshape)
            self.__dict__["_blocks"] = None if runs is None else (self.S_tcp[runs], self.S_w[runs])
            self.__dict__["_blocks_for"] = self.preshape
        return self.__dict__["_blocks"]

    def runs_of(self, preshape: Tensor) -> Tensor | None:
        """The preshape of each run when ``preshape`` comes in contiguous runs of one preshape, all
        of the same length (a plan from scratch, the hybrid); None otherwise. Memoised for the
        problem's own assignment."""
        own = preshape is self.preshape
        if own and self.__dict__.get("_runs_for") is preshape:
            return self.__dict__["_runs"]
        runs, counts = torch.unique_consecutive(preshape, return_counts=True)
        out = runs if len(counts) and bool((counts == counts[0]).all()) else None
        if own:
            self.__dict__["_runs"], self.__dict__["_runs_for"] = out, preshape
        return out

    def lowest(self, direction: Tensor, preshape: Tensor, points: str = "hull") -> Tensor:
        """``min_v d_j · v`` over each pose's hand points ``v`` (TCP frame; ``points``: ``"hull"``,
        :attr:`hull_tcp`, or ``"sweep"``, :attr:`sweep_tcp`) for directions ``d (J, 3)`` — with
        ``d`` the world's z axis in the hand's frame, how far the hand reaches below its TCP.

        One matrix product per run of a preshape (:meth:`runs_of`), else one against every
        preshape's points whose per-preshape minima are then picked: a batch of ``J`` products
        of an ``(Nh, 3)`` block with a 3-vector costs up to ten times as much on the CPU."""
        if points not in ("hull", "sweep"):
            raise ValueError(f"points must be 'hull' or 'sweep', got {points!r}")
        cache = self.__dict__.setdefault("_lowest_points", {})
        if points not in cache:
            V = self.hull_tcp if points == "hull" else self.sweep_tcp  # (P, Nv, 3); padding repeats a real point
            cache[points] = (V.transpose(1, 2).contiguous(), V.reshape(-1, 3).T.contiguous())
        VT, flat = cache[points]  # (P, 3, Nv), (3, P Nv)
        J, (P, _, Nv) = direction.shape[0], VT.shape
        runs = self.runs_of(preshape)
        if runs is not None:
            B = len(runs)
            return torch.bmm(direction.reshape(B, J // B, 3), VT[runs]).amin(2).reshape(J)
        return (direction @ flat).view(J, P, Nv).amin(2).gather(1, preshape[:, None]).squeeze(1)

    def collision_batch(self) -> Tensor:
        """A fresh random subset of the collision points (``col_count`` of them)."""
        if self.col_count >= len(self.col_pool):
            return self.col_pool
        idx = torch.randperm(len(self.col_pool), generator=self.generator)[: self.col_count]
        return self.col_pool[idx.to(self.device)]


def facing_direction(init: InitConfig, viewpoint: np.ndarray | None, com: np.ndarray) -> tuple[float, float, float]:
    """Horizontal direction towards the robot: configured, else towards the sensor, else -x."""
    if init.facing is not None:
        return tuple(float(v) for v in init.facing)
    if viewpoint is not None:
        d = np.asarray(viewpoint, dtype=np.float64)[:2] - np.asarray(com)[:2]
        if np.linalg.norm(d) > 1e-6:
            d = d / np.linalg.norm(d)
            return (float(d[0]), float(d[1]), 0.0)
    return (-1.0, 0.0, 0.0)


def initial_tcp_poses(
    init: InitConfig,
    com: Tensor,
    radius: float,
    facing: tuple[float, float, float],
    tcp: Tensor,
    generator: torch.Generator,
    surface: tuple[Tensor, Tensor] | None = None,
    points: Tensor | None = None,
) -> Tensor:
    """``(n, 7)`` TCP-frame start poses shared by every preshape.

    Fibonacci: TCP on a sphere of ``radius`` around the CoM, approaching it, with ``init.surface``
    of them anchored on the object instead (:func:`~shapegrasp.geometry.sampling.surface_init` on
    ``surface = (points, normals)``). Gaussian mixture: the user's means are flange poses, moved to
    the TCP of the first preshape; without any, the four heuristic means of Figure 4.3a
    (:func:`~shapegrasp.geometry.sampling.heuristic_means`, from the object ``points``).
    """
    n = init.per_preshape
    if init.method == "fibonacci":
        anchored = None
        if init.surface > 0 and surface is not None:
            anchored = sampling.surface_init(
                surface[0], surface[1], init.surface, start=int(torch.randint(len(surface[0]), (1,), generator=generator))
            )
            n = n - len(anchored)
        fib = sampling.fibonacci_init(
            n, com, radius, 0.0, n_top_down=init.top_down, facing=facing, min_elevation=math.radians(init.min_elevation_deg)
        )
        return fib if anchored is None else torch.cat([fib, anchored.to(fib.dtype)])
    if init.gmm_means:
        means = torch.as_tensor(init.gmm_means, dtype=com.dtype, device=com.device)  # (M, 7) flange poses
        means = torch.cat([means[:, :3] + Q.rotate(Q.normalize(means[:, 3:]), tcp[0].expand(len(means), 3)), Q.normalize(means[:, 3:])], -1)
    else:  # the thesis's four heuristic means (Figure 4.3a), TCP poses
        means = sampling.heuristic_means(com, radius, facing, None if points is None else points.to(com.dtype))
    return sampling.gaussian_mixture_init(n, means, init.gmm_std_translation, math.radians(init.gmm_std_rotation_deg), generator=generator)


def object_normals_of(points: np.ndarray, viewpoint, com) -> np.ndarray:
    """``(N, 3)`` unit normals of the object cloud R (PCA over 12 neighbours), facing the sensor
    where the ``viewpoint`` is known, else away from ``com``: those of :meth:`Problem.object_normals`
    (the contact analysis), of the surface-anchored initial poses, and of a warm start's motion
    estimate."""
    from shapegrasp.geometry.normals import estimate_normals

    vp = None if viewpoint is None else np.asarray(viewpoint, dtype=np.float64)
    return estimate_normals(np.asarray(points, dtype=np.float64), 12, viewpoint=vp, centroid=np.asarray(com, dtype=np.float64))


def shadow_points(points: np.ndarray, viewpoint: np.ndarray, depth: float, step: float, normals: np.ndarray | None = None) -> np.ndarray:
    """Points continuing each observed point ``depth`` metres further along its camera ray (or,
    with ``normals`` facing the sensor, straight into the surface along ``-normals``).

    A depth sensor sees only the near surface; material is certainly there at the observed
    points and plausibly just behind them. Samples every ``step`` metres, voxel-thinned. Along
    the ray, the shadow of a box's top face leans out beyond the box's unseen back face (the rays
    come in at the camera's elevation); into the surface, it stays under the face.
    """
    from shapegrasp.geometry.cloud import voxel_downsample

    if normals is not None:
        rays = -np.asarray(normals, dtype=np.float64)
    else:
        rays = points - viewpoint
    rays = rays / np.maximum(np.linalg.norm(rays, axis=1, keepdims=True), 1e-9)
    offs = np.arange(step, depth + 1e-9, step)
    behind = (points[None] + offs[:, None, None] * rays[None]).reshape(-1, 3)
    return voxel_downsample(behind, step)[0]


def _stacked(gt, key: str, spec, grids) -> StackedField:
    """The gripper's stacked grids, one :class:`StackedField` per memoised tensor set, so that what
    it derives and keeps (its border, its swept bounds) is built once per process, not per plan."""
    cache = gt.__dict__.setdefault("_stacked", {})
    if key not in cache:
        cache[key] = StackedField.of(spec, grids)
    return cache[key]


def build_problem(
    planning_input,
    gripper: Gripper,
    init: InitConfig,
    collision_points: int,
    device: torch.device,
    seed: int,
    dtype: torch.dtype = torch.float32,
    standoff: float = 0.0,
    max_inner: int | None = None,
    occlusion_depth: float = 0.0,
    com_radius: float | None = None,
    max_step: float | None = None,
    occluded_weight: float = 1.0,
    occlusion_along: str = "ray",
    normals: np.ndarray | None = None,
    field_margin: float = FIELD_MARGIN,
    particles: tuple[Tensor, Tensor] | None = None,
) -> Problem:
    """Move the inputs to ``device`` and set up the particles.

    ``normals``: the object points' unit normals (:func:`object_normals_of`), when the caller has
    them already (a warm start); otherwise computed here if the options need them, else on first
    use (:meth:`Problem.object_normals`).

    ``standoff`` (m) moves the matched copy of S out along its normals, so that matching it onto
    the object leaves that much room between the real surfaces; the collision test, which only
    ever sees the hand's true SDF, then stops flagging poses that merely touch the object.

    ``particles``: given TCP-frame poses ``(K, 7)`` in the planning frame and their preshape
    indices ``(K,)`` instead of the initial poses of ``init`` (``n`` is then 0).

    ``field_margin`` (m): how far the object's closest-point grid reaches beyond the cloud's
    bounding box (queries beyond read its border).

    ``occlusion_depth`` (m): with a known viewpoint, every object point also stands for material
    up to this far behind it along its camera ray (:func:`shadow_points`), which the collision
    tests then avoid — a partial view says nothing about what hides behind the visible surface.
    """
    gen = torch.Generator(device="cpu").manual_seed(int(seed))
    gt = gripper.tensors(device, dtype, max_inner)
    P = gt.S.shape[0]
    R_np = np.asarray(planning_input.object_points, dtype=np.float64)
    C_np = np.asarray(planning_input.scene_points, dtype=np.float64)
    com_np = np.asarray(planning_input.com, dtype=np.float64)

    tcp = gt.tcp  # (P, 3)
    S_tcp = gt.S + standoff * gt.S_n - tcp[:, None]
    G_tcp = gt.G - tcp[:, None]
    hull_tcp = gt.hull - tcp[:, None]
    # Preconditioner: a Gauss-Newton-like rotation step. For points at mean squared radius ρ²
    # about the TCP, a small rotation φ changes the quaternion by φ/2 and the loss curvature is
    # about (2/3) ρ², which gives A = 3 / (8 ρ²) on the quaternion gradient.
    rho2 = ((S_tcp**2).sum(-1) * gt.S_w).sum(1) / gt.S_w.sum(1)
    precond = 3.0 / (8.0 * rho2)
    hand_radius = torch.where(gt.G_w > 0, G_tcp.norm(dim=-1), torch.zeros_like(gt.G_w)).max(1).values

    field = ObjectField.build(R_np, device, dtype, margin=field_margin)
    obj_radius = float(np.linalg.norm(R_np - com_np, axis=1).max())
    # In-loop collision points: with a table, the plane itself is tested analytically against
    # the hand's extreme points, so the points above it are enough. Each iteration draws a fresh
    # subset (a mini-batch for the collision test); the final check uses all of C.
    viewpoint = getattr(planning_input, "viewpoint", None)
    anchored = particles is None and init.surface > 0  # initial poses on the surface need its normals
    if normals is None and (anchored or (occlusion_along == "normal" and viewpoint is not None)):
        normals = object_normals_of(R_np, viewpoint, com_np)
    shadow = None
    if occlusion_depth > 0 and viewpoint is not None:

        def behind(points: np.ndarray, along: np.ndarray | None = None) -> np.ndarray:
            s = shadow_points(points, np.asarray(viewpoint, dtype=np.float64), occlusion_depth, planning_input.voxel, normals=along)
            return s[s[:, 2] > 0.0] if planning_input.has_table else s

        shadow = behind(R_np, normals if occlusion_along == "normal" else None)
        C_np = np.concatenate([C_np, shadow])
        # The neighbours on the table (in C already, as seen) hide material behind their seen
        # surface just as the object does: without it a hand may reach the object through a
        # neighbour's unseen back, which no point of C marks.
        obstacles = getattr(planning_input, "obstacle_points", None)
        if obstacles is not None and len(obstacles):
            C_np = np.concatenate([C_np, behind(np.asarray(obstacles, dtype=np.float64))])
    pool = C_np[C_np[:, 2] > 0.002] if planning_input.has_table else C_np
    if len(pool) == 0:
        pool = C_np
    com = torch.as_tensor(com_np, dtype=dtype, device=device)
    facing = facing_direction(init, getattr(planning_input, "viewpoint", None), com_np)
    radius = obj_radius + init.clearance
    surface = None if normals is None else (torch.as_tensor(R_np), torch.as_tensor(normals))
    if particles is None:
        theta_n = initial_tcp_poses(
            init, com.cpu().to(torch.float64), radius, facing, tcp.cpu().to(torch.float64), gen, surface, torch.as_tensor(R_np)
        )
        n = theta_n.shape[0]
        theta0 = theta_n.to(device=device, dtype=dtype).repeat(P, 1)  # (P * n, 7), preshape-major
        preshape = torch.arange(P, device=device).repeat_interleave(n)
    else:
        n = 0
        theta0 = torch.as_tensor(particles[0]).to(device=device, dtype=dtype)
        preshape = torch.as_tensor(np.asarray(particles[1]), device=device, dtype=torch.long)
    pb = Problem(
        gripper=gripper,
        P=P,
        n=n,
        preshape=preshape,
        S_tcp=S_tcp,
        S_true_tcp=gt.S - tcp[:, None],
        S_w=gt.S_w,
        S_grip=gt.S,
        tcp=tcp,
        hull_tcp=hull_tcp,
        sweep_tcp=gt.sweep - tcp[:, None],
        G_tcp=G_tcp,
        G_w=gt.G_w,
        sdf=_stacked(gt, "sdf", gt.sdf_grid, gt.sdf),
        nn=_stacked(gt, "nn", gt.nn_grid, gt.nn_index),
        precond=precond,
        hand_radius=hand_radius,
        field=field,
        object_points=torch.as_tensor(R_np, dtype=dtype, device=device),
        scene_points=torch.as_tensor(C_np, dtype=dtype, device=device),
        col_pool=torch.as_tensor(pool, dtype=dtype, device=device),
        col_count=min(len(pool), max(int(collision_points), len(pool) // 8)),
        com=com,
        obj_radius=obj_radius,
        has_table=bool(planning_input.has_table),
        theta0=theta0,
        generator=gen,
        device=device,
        dtype=dtype,
        shadow=None if shadow is None else torch.as_tensor(shadow, dtype=dtype, device=device),
        viewpoint=None if viewpoint is None else np.asarray(viewpoint, dtype=np.float64),
        com_radius=com_radius,
        max_step=max_step,
        occluded_weight=occluded_weight,
    )
    if normals is not None:
        pb.__dict__["_normals"] = torch.as_tensor(normals, dtype=dtype, device=device)
    return pb


def problem_for(
    planning_input,
    gripper: Gripper,
    cfg,
    device: torch.device,
    seed: int,
    normals: np.ndarray | None = None,
    field_margin: float = FIELD_MARGIN,
    particles: tuple[Tensor, Tensor] | None = None,
) -> Problem:
    """:func:`build_problem` with the options of a planner config (SGD-ICP, AS-ICP, hybrid)."""
    return build_problem(
        planning_input,
        gripper,
        effective_init(cfg, gripper),
        cfg.collision_points,
        device,
        seed,
        standoff=cfg.standoff,
        max_inner=cfg.max_inner_points,
        occlusion_depth=cfg.occlusion_depth,
        com_radius=getattr(cfg, "com_radius", None),
        max_step=getattr(cfg, "max_step", None),
        occluded_weight=getattr(cfg, "occluded_weight", 1.0),
        occlusion_along=getattr(cfg, "occlusion_along", "ray"),
        normals=normals,
        field_margin=field_margin,
        particles=particles,
    )


def effective_init(cfg, gripper: Gripper) -> InitConfig:
    """``cfg.init`` with its ``per_preshape`` decided: a config that leaves it None (AS-ICP's and
    the hybrid's default) takes the gripper description's ``particles`` for the planner method,
    else :data:`~shapegrasp.planners.config.DEFAULT_PER_PRESHAPE` (30); the surface-anchored poses
    scale with it (10 of 30), the top-down ones stay. The KG3 (3 preshapes) and the Barrett (2)
    start 50 and 75 per preshape for AS-ICP, where 30 gave them 90 and 60 particles against the
    Franka's 300 (docs/PLANNERS.md)."""
    from shapegrasp.planners.config import DEFAULT_PER_PRESHAPE
    from shapegrasp.planners.registry import REGISTRY

    counts = gripper.description.particles
    unknown = sorted(set(counts) - set(REGISTRY.names()))
    if unknown:
        raise ConfigError(
            f"gripper {gripper.name!r}: particles names unknown planner method(s) {unknown}; known: {', '.join(REGISTRY.names())}"
        )
    init = cfg.init
    if init.per_preshape is not None:
        return init
    method = next((n for n in REGISTRY.names() if REGISTRY.get(n).config_class is type(cfg)), None)
    per = int(counts.get(method, DEFAULT_PER_PRESHAPE))
    surface = min(init.surface * per // DEFAULT_PER_PRESHAPE, max(per - init.top_down, 0))
    return dataclasses.replace(init, per_preshape=per, surface=surface)


GIVEN_FIELD_MARGIN = 0.02  # m: the closest-point grid of a problem whose particles are given (they start at the surface)


def problem_with_particles(
    planning_input, gripper: Gripper, cfg, device: torch.device, seed: int, theta: Tensor, preshape, normals: np.ndarray | None = None
) -> Problem:
    """:func:`problem_for` whose particles are given: TCP-frame poses ``theta (K, 7)`` in the
    planning frame with their preshape indices ``(K,)``, any mix of preshapes (warm starts, refined
    grasps). ``n`` is 0: the particles are not in equal blocks per preshape, so no Stein phase.

    The particles start at the object's surface, not 10-20 cm out as a plan's initial poses do,
    so the closest-point grid reaches 2 cm beyond the cloud instead of 4 (a distance transform
    of half the cells: 2-3 ms less per warm-start update)."""
    return problem_for(
        planning_input, gripper, cfg, device, seed, normals=normals, field_margin=GIVEN_FIELD_MARGIN, particles=(theta, preshape)
    )
