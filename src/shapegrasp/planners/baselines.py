"""Baselines for the comparison report (thesis chapter 5 compares against GPD).

``antipodal``: our own geometric implementation of the candidate stage of Grasp Pose Detection
(ten Pas et al. 2017; thesis §5.2: "a sampling-based method that evaluates large sets of
candidate grasps"; compared in §5.4.2 and §5.5.1). Surface normals by PCA over nearest neighbours; candidate hands with the closing axis
along a sampled point's normal and several approach directions about it; each hand pushed along
its approach until it is about to touch the cloud or the table; the narrowest preshape that fits
the local width; collision rejection with the exact test of the ICP planners; ranking by an
antipodal (friction-cone) quality instead of GPD's learned classifier. ``random``: uniformly random
poses near the object, collision-filtered the same way and ranked at random: the floor.

Every candidate is one row of a batched tensor program; the formulas are in docs/BASELINES.md.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from shapegrasp.geometry import quaternion as Q
from shapegrasp.grippers.gripper import Gripper
from shapegrasp.planners.config import AntipodalConfig, InitConfig, RandomConfig
from shapegrasp.planners.contact import SYMMETRY_TOLERANCE, HandGeometry, estimate_normals, hand_geometry
from shapegrasp.planners.icp import hand_min_z
from shapegrasp.planners.problem import Problem, build_problem
from shapegrasp.planners.result import PlanResult
from shapegrasp.planners.select import Evaluation, free_in_order, matching_metrics, to_grasps
from shapegrasp.planners.stats import PlanStats, StageTimer

__all__ = [
    "HandGeometry",
    "Candidates",
    "estimate_normals",
    "hand_geometry",
    "front_height_map",
    "baseline_problem",
    "antipodal_candidates",
    "plan_antipodal",
    "plan_random",
    "SYMMETRY_TOLERANCE",
]

# ---------------------------------------------------------------------------------------------
# geometry of the object and of the hand: shapegrasp.planners.contact


def front_height_map(pb: Problem, margin: float) -> Tensor:
    """``(P, ny + 2, nx + 2)``: for every column (x, y) of the SDF grid, the largest gripper-frame
    z at which the hand, inflated by ``margin``, is present; ``-inf`` where the column is empty,
    and on a border of one column all round, so that a lookup clamped to the map reads "no hand"
    outside the grid.

    A hand moving along +z first touches a point ``(x, y, z)`` when its front in that column
    reaches ``z``: that turns GPD's "push the hand forward until it collides" into one gather per
    point instead of SDF lookups at many depths.
    """
    spec = pb.sdf.spec
    nx, ny, nz = spec.shape
    occ = pb.sdf.values.view(-1, nz, ny, nx) < margin  # (P, nz, ny, nx)
    iz = torch.arange(nz, device=occ.device, dtype=pb.dtype).view(1, nz, 1, 1)
    top = torch.where(occ, iz, torch.full_like(iz, -1.0)).amax(dim=1)  # (P, ny, nx) highest occupied cell
    z = torch.where(top >= 0, spec.origin[2] + spec.voxel * top, torch.full_like(top, -math.inf))
    return torch.nn.functional.pad(z, (1, 1, 1, 1), value=-math.inf)


# ---------------------------------------------------------------------------------------------
# antipodal candidates


@dataclass
class Candidates:
    """Every candidate of one antipodal sampling run, ``J`` rows (planning frame, metres).

    ``valid`` candidates reached the object without touching the cloud or the table in the
    approach scan (nearest-column test) and hold at least ``min_region_points`` points between the
    fingers; the exact collision test of the ICP planners runs afterwards, in score order. Rows
    that are not valid score ``-inf``; rows the push dropped (table) also carry alignment -1, no
    contacts (nan) and no region points.
    """

    theta: Tensor  # (J, 7) TCP-frame poses (x y z qw qx qy qz)
    preshape: Tensor  # (J,) preshape index
    valid: Tensor  # (J,) bool
    score: Tensor  # (J,) antipodal quality, higher is better (docs/BASELINES.md)
    alignment: Tensor  # (J, 2) contact alignment of the +y and the -y finger, cos of the angle
    force_closure: Tensor  # (J,) bool: both contacts inside the friction cone
    region_points: Tensor  # (J,) object points between the fingers
    contacts: Tensor  # (J, 2, 3) centroids of the +y and -y contact patches (nan if empty)
    width: Tensor  # (J,) local object width along the closing axis
    depth: Tensor  # (J,) how far the hand was pushed along its approach from the grasp-centre line
    seed_point: Tensor  # (J,) index into R of the sampled surface point
    has_partner: Tensor  # (J,) bool: the width came from an antipodal partner point, not the extent


def baseline_problem(planning_input, gripper: Gripper, max_inner: int, device: torch.device, seed: int) -> Problem:
    """The gripper tensors, SDFs and clouds of a :class:`Problem` (the baselines need no particles)."""
    return build_problem(planning_input, gripper, InitConfig(per_preshape=1, top_down=0), 1, device, seed, max_inner=max_inner)


def _seeds(R: np.ndarray, normals: np.ndarray, cfg: AntipodalConfig, voxel: float, rng: np.random.Generator):
    """Surface points, their antipodal partners and the local width (float64, numpy).

    The partner of ``p`` is the farthest object point inside a cylinder of radius
    ``partner_radius`` cast from ``p`` along ``-n`` (the far side of the object); without one (a
    single view never sees it) the width is the object's extent along ``-n`` from ``p``.
    """
    M = min(cfg.surface_points, len(R))
    idx = np.sort(rng.choice(len(R), size=M, replace=False))  # (M,)
    p, n = R[idx], normals[idx]  # (M, 3)
    v = R[None] - p[:, None]  # (M, N, 3)
    t_in = -np.einsum("mnk,mk->mn", v, n)  # (M, N) depth along -n, into the object
    perp2 = np.einsum("mnk,mnk->mn", v, v) - t_in**2
    on_ray = (t_in > cfg.partner_radius) & (perp2 < cfg.partner_radius**2)
    has_partner = on_ray.any(axis=1)
    t_partner = np.where(on_ray, t_in, -np.inf).max(axis=1)
    width = np.maximum(np.where(has_partner, t_partner, np.maximum(t_in.max(axis=1), 0.0)), voxel)  # (M,)
    return idx, p, n, width, has_partner


def _hand_frames(n: np.ndarray, K: int, flip: bool, rng: np.random.Generator) -> np.ndarray:
    """``(M·S·K, 3, 3)`` rotations (columns x, y, z): +y = ±n, +z rotated about it in K steps."""
    M = len(n)
    helper = np.where((np.abs(n[:, 2]) < 0.9)[:, None], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(n, e1)  # (M, 3)
    phi = rng.uniform(0.0, 2.0 * math.pi / K, size=M)[:, None] + (2.0 * math.pi / K) * np.arange(K)  # (M, K)
    a = np.cos(phi)[..., None] * e1[:, None] + np.sin(phi)[..., None] * e2[:, None]  # (M, K, 3) approach
    signs = np.array([1.0, -1.0] if flip else [1.0])
    S = len(signs)
    y = np.broadcast_to(signs.reshape(1, S, 1, 1) * n.reshape(M, 1, 1, 3), (M, S, K, 3))
    z = np.broadcast_to(a.reshape(M, 1, K, 3), (M, S, K, 3))
    return np.stack([np.cross(y, z), y, z], axis=-1).reshape(M * S * K, 3, 3)


def antipodal_candidates(pb: Problem, planning_input, cfg: AntipodalConfig, seed: int) -> tuple[Candidates, dict]:
    """Sample, place and score the GPD-style candidates (all of them as one batch).

    Returns the :class:`Candidates` and the seconds spent per stage (``normals``, ``sample``,
    ``scan``, ``score``).
    """
    t0 = time.perf_counter()
    dev, dt = pb.device, pb.dtype
    R = pb.object_points  # (N, 3)
    R_np = R.detach().cpu().numpy().astype(np.float64)
    vp = getattr(planning_input, "viewpoint", None)
    normals_np = estimate_normals(R_np, cfg.normal_neighbours, viewpoint=vp)
    nrm = torch.as_tensor(normals_np, dtype=dt, device=dev)  # (N, 3)
    t1 = time.perf_counter()

    # --- seeds, the preshape that fits them, and the hand frames -----------------------------------
    rng = np.random.default_rng(seed)
    seed_idx, p, n, width_m, partner_m = _seeds(R_np, normals_np, cfg, float(planning_input.voxel), rng)
    hand = hand_geometry(pb.gripper, dev, dt)
    opening = hand.opening.double().cpu().numpy()  # (P,)
    fits = opening[None] >= width_m[:, None] + cfg.width_margin  # (M, P)
    pre_m = np.where(fits.any(1), np.where(fits, opening[None], np.inf).argmin(1), opening.argmax())  # narrowest that fits
    flip = cfg.closing_flips == "always" or (cfg.closing_flips == "auto" and not bool(hand.symmetric.all()))
    Rm_np = _hand_frames(n, cfg.approach_rotations, flip, rng)  # (J, 3, 3)
    J = len(Rm_np)
    seed_of = np.repeat(np.arange(len(seed_idx)), J // len(seed_idx))  # (J,) seed of each candidate
    centre = torch.as_tensor(p - 0.5 * width_m[:, None] * n, dtype=dt, device=dev)[seed_of]  # (J, 3) grasp centres
    Rm = torch.as_tensor(Rm_np, dtype=dt, device=dev)
    pre = torch.as_tensor(pre_m[seed_of], device=dev)
    q = Q.from_rotmat(Rm)  # (J, 4)
    # TCP such that the middle of the opening sits on the grasp centre (depth 0)
    t_base = centre - (Rm @ hand.centre[pre][:, :, None]).squeeze(-1)  # (J, 3)
    t2 = time.perf_counter()

    # --- approach scan: push each hand along +z until it is about to touch the cloud or the table ---
    # One affine map per candidate takes R to (padded column x, padded column y, gripper z):
    # grip = Rmᵀ (r − t_base) + tcp, columns = (grip_xy − origin_xy) / voxel + 1.
    spec = pb.sdf.spec
    nx, ny, _ = spec.shape
    H = front_height_map(pb, cfg.scan_margin)  # (P, ny + 2, nx + 2)
    scale = torch.tensor([1.0 / spec.voxel, 1.0 / spec.voxel, 1.0], dtype=dt, device=dev)
    shift = torch.tensor([1.0 - spec.origin[0] / spec.voxel, 1.0 - spec.origin[1] / spec.voxel, 0.0], dtype=dt, device=dev)
    b = (pb.tcp[pre] - (t_base[:, None] @ Rm).squeeze(1)) * scale + shift  # (J, 3)
    u = torch.baddbmm(b[:, None], R.expand(J, -1, -1), Rm * scale)  # (J, N, 3)
    upper = torch.tensor([nx + 1.0, ny + 1.0], dtype=dt, device=dev)
    cols = torch.clamp(u[..., :2].round(), torch.zeros_like(upper), upper)  # (J, N, 2)
    strides = torch.tensor([1.0, nx + 2.0], dtype=dt, device=dev)
    flat = torch.addmv((pre * ((nx + 2) * (ny + 2))).to(dt)[:, None].expand(J, R.shape[0]).reshape(-1), cols.view(-1, 2), strides)
    d_touch = u[..., 2] - H.view(-1)[flat.long()].view(J, -1)  # (J, N) advance at which the hand reaches each point
    d_star = torch.minimum(d_touch.amin(dim=1), -hand.z_palm[pre])  # (J,) never past the palm
    live = torch.ones(J, dtype=torch.bool, device=dev)
    if pb.has_table:
        min_z0 = hand_min_z(pb, torch.cat([t_base, q], dim=-1), pre)  # (J,) lowest hand point at depth 0
        a_z = Rm[:, 2, 2]
        d_table = torch.where(a_z < -1e-6, (min_z0 - cfg.table_clearance) / (-a_z).clamp_min(1e-6), torch.full_like(a_z, math.inf))
        d_star = torch.minimum(d_star, d_table)
        live = min_z0 + d_star * a_z >= cfg.table_clearance - 1e-6
    live &= torch.isfinite(d_star)
    theta = torch.cat([t_base + d_star[:, None] * Rm[:, :, 2], q], dim=-1)  # (J, 7)
    t3 = time.perf_counter()

    # --- antipodal quality of the closing region, for the candidates still alive ---------------------
    L = live.nonzero().squeeze(1)  # (J',)
    RL, preL = Rm[L], pre[L]
    local = torch.baddbmm(-(theta[L, None, :3] @ RL), R.expand(len(L), -1, -1), RL)  # (J', N, 3) TCP frame
    lo = torch.stack([hand.x_lo, hand.y_minus, hand.z_palm], -1)[preL]  # (J', 3) closing-region box
    hi = torch.stack([hand.x_hi, hand.y_plus, hand.z_tip], -1)[preL]
    region = ((local - (0.5 * (lo + hi))[:, None]).abs() <= (0.5 * (hi - lo))[:, None]).all(dim=-1)  # (J', N)
    n_in = region.sum(dim=1)  # (J',)
    Kr = max(int(n_in.max()) if len(L) else 0, 1)
    inr, idx = region.to(dt).topk(Kr, dim=1)  # (J', Kr) the region's points first (order irrelevant)
    inr = inr > 0.5
    ly = local[..., 1].gather(1, idx)  # (J', Kr)
    cos_y = (nrm[idx] * RL[:, None, :, 1]).sum(-1)  # (J', Kr) normal · closing axis
    a_plus, c_plus = _patch(inr, ly, cos_y, R[idx], 1.0, cfg.contact_band)
    a_minus, c_minus = _patch(inr, ly, -cos_y, R[idx], -1.0, cfg.contact_band)
    if vp is not None and cfg.occluded_alignment > 0:
        # a single view never sees the face behind the object: the finger on the side facing away
        # from the sensor takes (a share of) the alignment of the finger on the seen side
        view = torch.as_tensor(np.asarray(vp, dtype=np.float64), dtype=dt, device=dev) - centre[L]  # (J', 3)
        away_plus = (RL[:, :, 1] * view).sum(-1) < 0
        kappa = cfg.occluded_alignment
        a_plus, a_minus = (
            torch.where(away_plus, torch.maximum(a_plus, kappa * a_minus), a_plus),
            torch.where(~away_plus, torch.maximum(a_minus, kappa * a_plus), a_minus),
        )
    align = torch.minimum(a_plus, a_minus)
    fc = align >= 1.0 / math.sqrt(1.0 + cfg.friction**2)  # cos(atan μ)
    ok = n_in >= cfg.min_region_points
    n_ref = n_in[ok].max().clamp_min(1).to(dt) if bool(ok.any()) else torch.ones((), dtype=dt, device=dev)
    com_dist = (theta[L, :3] - pb.com).norm(dim=-1)
    score_L = align + cfg.w_force_closure * fc.to(dt) + cfg.w_points * n_in.to(dt) / n_ref - cfg.w_com * com_dist

    def full(values: Tensor, fill) -> Tensor:
        out = torch.full((J, *values.shape[1:]), fill, dtype=values.dtype, device=dev)
        out[L] = values
        return out

    t4 = time.perf_counter()
    cand = Candidates(
        theta=theta,
        preshape=pre,
        valid=full(ok, False),
        score=full(torch.where(ok, score_L, torch.full_like(score_L, -math.inf)), -math.inf),
        alignment=full(torch.stack([a_plus, a_minus], dim=-1), -1.0),
        force_closure=full(fc & ok, False),
        region_points=full(n_in, 0),
        contacts=full(torch.stack([c_plus, c_minus], dim=1), math.nan),
        width=torch.as_tensor(width_m, dtype=dt, device=dev)[seed_of],
        depth=d_star,
        seed_point=torch.as_tensor(seed_idx, device=dev)[seed_of],
        has_partner=torch.as_tensor(partner_m, device=dev)[seed_of],
    )
    return cand, {"normals": t1 - t0, "sample": t2 - t1, "scan": t3 - t2, "score": t4 - t3}


def _patch(inr: Tensor, y: Tensor, cos: Tensor, pts: Tensor, side: float, band: float) -> tuple[Tensor, Tensor]:
    """Contact patch of one finger among the closing-region points ``inr (J, K)``: the points within
    ``band`` of the extreme along ``side``·y, which that finger touches first when it closes.

    Returns the median of ``cos`` over the patch, ``(J,)`` (-1 for an empty region; the median
    keeps the blended normals of a few edge points from deciding), and its centroid ``(J, 3)``.
    """
    ys = side * y
    top = torch.where(inr, ys, torch.full_like(ys, -math.inf)).amax(dim=1, keepdim=True)  # (J, 1)
    patch = inr & (ys >= top - band)  # (J, K)
    align = torch.where(patch, cos, torch.full_like(cos, math.nan)).nanmedian(dim=1).values
    align = torch.where(patch.any(dim=1), align, torch.full_like(align, -1.0))
    w = patch.to(pts.dtype)[..., None]  # (J, K, 1)
    return align, (w * pts).sum(1) / w.sum(1)  # nan centroid for an empty patch


# ---------------------------------------------------------------------------------------------
# shared: exact collision test in rank order, packaging


def _free_in_order(pb: Problem, theta: Tensor, pre: Tensor, order: Tensor, limit: int, pregrasp_above_table: bool):
    """The shared exact test (:func:`~shapegrasp.planners.select.free_in_order`), as the ICP
    planners rank their particles."""
    order, clear, _, checked = free_in_order(pb, theta, pre, order, limit, pregrasp=pregrasp_above_table)
    return order, clear, checked


def _grasps(pb, theta, pre, order, clear, score, planning_input) -> list:
    """Grasps via the shared helpers, with matching error and CoM distance as the ICP planners report them."""
    J = theta.shape[0]
    nan = torch.full((J,), float("nan"), dtype=theta.dtype, device=theta.device)
    me, cd = nan.clone(), nan.clone()
    if order.numel():
        me_o, cd_o, _ = matching_metrics(pb, theta[order], 0.0, 1.0, preshape=pre[order])
        me[order], cd[order] = me_o, cd_o
    free = torch.zeros(J, dtype=torch.bool, device=theta.device)
    free[order] = True
    ev = Evaluation(loss=-score, matching_error=me, com_distance=cd, clearance=clear, free=free)
    return to_grasps(pb, theta, order, ev, score, planning_input.T_cloud_plan, preshape=pre)


# ---------------------------------------------------------------------------------------------
# the two planners


def plan_antipodal(planning_input, gripper: Gripper, cfg: AntipodalConfig, device: torch.device, seed: int) -> PlanResult:
    """GPD-style antipodal baseline: sample, push, fit a preshape, reject collisions, rank by quality."""
    timer = StageTimer()
    pb = baseline_problem(planning_input, gripper, cfg.max_inner_points, device, seed)
    timer.lap("setup")
    cand, stages = antipodal_candidates(pb, planning_input, cfg, seed)
    timer.lap("optimise")
    # estimating the normals is set-up, not search
    timer.stages["setup"] += stages["normals"]
    timer.stages["optimise"] -= stages["normals"]
    valid_idx = cand.valid.nonzero().squeeze(1)
    order = valid_idx[torch.argsort(-cand.score[valid_idx], stable=True)]
    order, clear, checked = _free_in_order(pb, cand.theta, cand.preshape, order, cfg.max_grasps, cfg.pregrasp_above_table)
    grasps = _grasps(pb, cand.theta, cand.preshape, order, clear, cand.score, planning_input)
    timer.lap("select")
    stats = PlanStats.of_input(
        planning_input,
        pb,
        particles=int(cand.theta.shape[0]),
        preshapes=pb.P,
        collision_checked=int(checked),
        extra={
            "candidates": int(cand.theta.shape[0]),
            "surface_points": int(len(torch.unique(cand.seed_point))),
            "partners_found": float(cand.has_partner.to(torch.float64).mean()),
            "valid_after_scan": int(cand.valid.sum()),
            "force_closure": int((cand.force_closure & cand.valid).sum()),
            "stage_seconds": {"setup": timer.stages["setup"] - stages["normals"], **stages},
        },
    )
    return PlanResult.of_planner("antipodal", gripper, grasps, timer, cfg, stats, planning_input)


def plan_random(planning_input, gripper: Gripper, cfg: RandomConfig, device: torch.device, seed: int) -> PlanResult:
    """Random-pose floor: uniform rotations, TCP near a random object point, random preshape;
    collision-filtered like ``antipodal`` and ranked at random (seeded)."""
    timer = StageTimer()
    pb = baseline_problem(planning_input, gripper, cfg.max_inner_points, device, seed)
    timer.lap("setup")
    gen = torch.Generator(device="cpu").manual_seed(int(seed))
    J, N = cfg.samples, pb.object_points.shape[0]
    pick = torch.randint(N, (J,), generator=gen)
    noise = cfg.position_noise * torch.randn(J, 3, generator=gen, dtype=torch.float64)
    q = Q.random_unit(J, generator=gen, dtype=torch.float64)
    pre = torch.randint(pb.P, (J,), generator=gen).to(device)
    score = torch.rand(J, generator=gen, dtype=torch.float64).to(device=device, dtype=pb.dtype)  # the ranking: random
    t_tcp = pb.object_points[pick.to(device)] + noise.to(device=device, dtype=pb.dtype)
    theta = torch.cat([t_tcp, q.to(device=device, dtype=pb.dtype)], dim=-1)  # (J, 7)
    timer.lap("optimise")
    order = torch.argsort(-score, stable=True)
    order, clear, checked = _free_in_order(pb, theta, pre, order, cfg.max_grasps, cfg.pregrasp_above_table)
    grasps = _grasps(pb, theta, pre, order, clear, score, planning_input)
    timer.lap("select")
    stats = PlanStats.of_input(planning_input, pb, particles=J, preshapes=pb.P, collision_checked=int(checked), extra={"samples": J})
    return PlanResult.of_planner("random", gripper, grasps, timer, cfg, stats, planning_input)
