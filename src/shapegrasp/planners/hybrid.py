"""Stein energy-based grasp: the hybrid planner (thesis chapter 5, Algorithm 5.1) and the
energy-only planner.

Particles are TCP-frame poses of one reference preshape (§5.5.1: "a single preshape"). Each
iteration computes the SGD-ICP gradient ``ḡ`` (replaced by the SDF collision gradient where the
hand collides) and the energy gradient ``∇θE`` of the learned model, and moves the particles by
SVGD (eqs. 5.4-5.10) with Adam (lr 1e-2):

    ∇log p = −γ(k) (w N ḡ + ∇θE),   w = 100 tanh(‖∇θE‖ / ‖ḡ‖)                        (5.9-5.10)
    θ ← Adam(θ, −φ̂(θ))  then  θ ← θ − (1 − k/K) A ḡ                                   (5.11)

with an RBF kernel of fixed bandwidth on the TCP position and the dot-product kernel with the
median heuristic on rotation (5.8). At the end every particle takes the preshape with the lowest
matching error that is collision-free (Algorithm 5.1 lines 10-12), and the particles are ranked by
``norm(energy) + norm(matching error)`` (line 13), optionally plus the PartialError (5.12) and
PointInGrasp (5.13) terms.

``energy`` (energy only) drops every ICP term: SVGD on ``∇θE`` alone, collision avoidance kept,
each particle takes its lowest-energy free preshape, ranking by energy.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import ConvexHull
from torch import Tensor

from shapegrasp.energy.checkpoint import pretrained_path
from shapegrasp.energy.field import EnergyField, load_energy_model
from shapegrasp.errors import CheckpointError
from shapegrasp.geometry import quaternion as Q
from shapegrasp.planners.as_icp import anneal, svgd_direction
from shapegrasp.planners.config import HybridConfig
from shapegrasp.planners.icp import History, evaluate, lift_off_table
from shapegrasp.planners.matching import transform
from shapegrasp.planners.problem import Problem, problem_for
from shapegrasp.planners.result import PlanResult
from shapegrasp.planners.select import Evaluation, grasp_free, to_grasps
from shapegrasp.planners.stats import PlanStats, StageTimer

__all__ = ["HybridConfig", "plan_hybrid", "plan_energy"]


def _norm01(x: Tensor) -> Tensor:
    lo, hi = x.min(), x.max()
    return (x - lo) / (hi - lo).clamp_min(1e-12)


def _inner_hulls(pb: Problem) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per preshape, the half-spaces of the convex hull of S (TCP frame): the closing region B."""
    out = []
    for p in range(pb.P):
        pts = pb.S_true_tcp[p][pb.S_w[p] > 0].detach().cpu().numpy().astype(np.float64)
        h = ConvexHull(pts)
        out.append((h.equations[:, :3], h.equations[:, 3]))
    return out


def _points_in_grasp(pb: Problem, theta: Tensor, preshape: Tensor, hulls) -> Tensor:
    """Number of object points inside each particle's closing region (eq. 5.13's Σ 1[p ∈ B])."""
    R = Q.to_rotmat(theta[:, 3:])
    local = (pb.object_points[None] - theta[:, None, :3]) @ R  # (J, N, 3) in the TCP frame
    counts = torch.zeros(len(theta), dtype=theta.dtype, device=theta.device)
    for p in range(pb.P):
        sel = (preshape == p).nonzero().squeeze(-1)
        if sel.numel() == 0:
            continue
        A = torch.as_tensor(hulls[p][0], dtype=theta.dtype, device=theta.device)
        b = torch.as_tensor(hulls[p][1], dtype=theta.dtype, device=theta.device)
        inside = ((local[sel] @ A.T + b) <= 0).all(-1)  # (s, N)
        counts[sel] = inside.sum(-1).to(theta.dtype)
    return counts


def _choose_preshapes(pb: Problem, theta: Tensor, key: Tensor, margin: float = 0.0) -> tuple[Tensor, Tensor, Tensor]:
    """For each particle, the preshape with the lowest ``key (J, P)`` that is collision-free.

    Returns the chosen preshape (J,), its clearance (J,), and whether any preshape was free (J,).
    """
    J, P = key.shape
    order = torch.argsort(key, dim=1, stable=True)  # (J, P)
    chosen = torch.zeros(J, dtype=torch.long, device=theta.device)
    clear = torch.full((J,), float("nan"), dtype=theta.dtype, device=theta.device)
    done = torch.zeros(J, dtype=torch.bool, device=theta.device)
    for rank in range(P):
        todo = (~done).nonzero().squeeze(-1)
        if todo.numel() == 0:
            break
        pre = order[todo, rank]
        c, ok = grasp_free(pb, theta[todo], pre, margin=margin)
        hit = todo[ok]
        chosen[hit] = pre[ok]
        clear[hit] = c[ok]
        done[hit] = True
    return chosen, clear, done


def _matching_all_preshapes(pb: Problem, theta: Tensor) -> Tensor:
    """Mean squared distance of every preshape's true S to R, for every particle: ``(J, P)``."""
    J, P = len(theta), pb.P
    S = pb.S_true_tcp  # (P, Ns, 3)
    Sw = transform(theta.repeat_interleave(P, 0), S.repeat(J, 1, 1))  # (J*P, Ns, 3)
    r = pb.field.nearest(Sw)
    w = pb.S_w.repeat(J, 1)
    d2 = ((Sw - r) ** 2).sum(-1)
    return ((d2 * w).sum(1) / w.sum(1)).view(J, P)


def _run(planning_input, gripper, cfg: HybridConfig, device: torch.device, seed: int, method: str) -> PlanResult:
    timer = StageTimer()
    model, model_cfg, load_s = load_energy_model(cfg.model, gripper.name, device)
    timer.lap("load")
    pb = problem_for(planning_input, gripper, cfg, device, seed)
    if not 0 <= cfg.reference_preshape < pb.P:
        raise CheckpointError(f"reference_preshape {cfg.reference_preshape} is not a preshape of {gripper.name}")
    n = pb.n
    ref = torch.full((n,), cfg.reference_preshape, dtype=torch.long, device=device)
    pb = dataclasses.replace(pb, P=pb.P, preshape=ref, theta0=pb.theta0[:n].clone())
    ef = EnergyField(model, pb.object_points, pb.com, pb.gripper, seed)
    timer.lap("setup")

    theta = pb.theta0.clone()
    opt_theta = theta.clone().requires_grad_(True)
    adam = torch.optim.Adam([opt_theta], lr=cfg.lr)
    K = cfg.iterations
    ramp = max(cfg.batch_fraction * K, 1.0)
    A = pb.precond[cfg.reference_preshape]
    hist = History()
    t_energy = t_icp = 0.0
    energy_only = cfg.energy_only
    for k in range(K):
        s = time.perf_counter()
        step = evaluate(pb, theta, min(k + 1, ramp) / ramp, cfg.w_com, cfg.w_ct, cfg.collision_margin)
        t_icp += time.perf_counter() - s
        s = time.perf_counter()
        E, gE = ef.energy_and_grad(theta, ref)
        t_energy += time.perf_counter() - s
        g = step.grad.clone()
        g[:, 3:] = g[:, 3:] * A  # the preconditioned ICP step, as in SGD-ICP
        gamma = anneal(k, K, cfg.anneal_cycles, cfg.anneal_power)
        if energy_only:
            # collision avoidance still applies: colliding particles follow the collision gradient
            drive = -torch.where(step.colliding[:, None], g * n, gE)
        else:
            w = cfg.match_scale * torch.tanh(gE.norm(dim=-1) / g.norm(dim=-1).clamp_min(1e-12))
            drive = -(w[:, None] * n * g + gE)
        t, q = theta[None, :, :3], theta[None, :, 3:]
        dq = drive[None, :, 3:] - (drive[None, :, 3:] * q).sum(-1, keepdim=True) * q
        phi_t, phi_q = svgd_direction(t, q, drive[None, :, :3], dq, gamma, cfg.bandwidth_translation, cfg.bandwidth_rotation)
        phi = torch.cat([phi_t[0], phi_q[0]], dim=-1)
        with torch.no_grad():
            opt_theta.copy_(theta)
        opt_theta.grad = -phi
        adam.step()
        new = opt_theta.detach().clone()
        if cfg.regularize and not energy_only:
            new = new - (1.0 - k / K) * g
        new = torch.cat([new[:, :3], Q.normalize(new[:, 3:])], dim=-1)
        theta = lift_off_table(pb, new, step.min_z, cfg.table_clearance, cfg.table_step)
        hist.loss.append(float(E.mean()))
        hist.colliding.append(int(step.colliding.sum()))
    timer.lap("optimise")

    # final choice (Algorithm 5.1 lines 10-13)
    P = pb.P
    J = len(theta)
    me_all = _matching_all_preshapes(pb, theta)  # (J, P)
    if energy_only:
        with torch.no_grad():
            e_all = torch.stack([ef.energy(theta, torch.full((J,), p, dtype=torch.long, device=device)) for p in range(P)], 1).to(
                theta.dtype
            )
        chosen, clear, free = _choose_preshapes(pb, theta, e_all, cfg.clearance_margin)
    else:
        chosen, clear, free = _choose_preshapes(pb, theta, me_all, cfg.clearance_margin)
    with torch.no_grad():
        energy = ef.energy(theta, chosen).to(theta.dtype)
    me = me_all.gather(1, chosen[:, None]).squeeze(1)
    com_distance = (theta[:, :3] - pb.com).norm(dim=-1)
    idx = free.nonzero().squeeze(-1)
    score = torch.full((J,), float("-inf"), dtype=theta.dtype, device=device)
    if idx.numel():
        cost = cfg.select_energy * _norm01(energy[idx])
        if not energy_only:
            cost = cost + cfg.select_matching * _norm01(me[idx])
        if cfg.partial_error:
            approach = Q.rotate(theta[idx, 3:], torch.tensor([0.0, 0.0, 1.0], dtype=theta.dtype, device=device).expand(len(idx), 3))
            # eq. 5.12 in a z-up frame: horizontal approaches (|a_z| small) are penalised
            cost = cost + cfg.partial_error * torch.sigmoid(10.0 * (0.5 - approach[:, 2].abs()))
        if cfg.point_in_grasp:
            counts = _points_in_grasp(pb, theta[idx], chosen[idx], _inner_hulls(pb))
            cost = cost + cfg.point_in_grasp * torch.exp(-counts / 10.0)
        score[idx] = -cost
    order = idx[torch.argsort(-score[idx], stable=True)]
    if cfg.max_grasps:
        order = order[: cfg.max_grasps]
    ev = Evaluation(loss=-score, matching_error=me, com_distance=com_distance, clearance=clear, free=free)
    grasps = to_grasps(pb, theta, order, ev, score, planning_input.T_cloud_plan, energy=energy, preshape=chosen)
    timer.lap("select")
    # the model was loaded once (memoised): its own load time, not the (tiny) lookup's
    del timer.stages["load"]
    timer.stages = {"model_load": load_s, **timer.stages, "energy_gradient": t_energy, "icp": t_icp}
    stats = PlanStats.of_input(
        planning_input,
        pb,
        particles=J,
        preshapes=P,
        collision_checked=int(free.numel()),
        extra={
            "collision_free": int(free.sum()),
            "model": str(Path(cfg.model) if cfg.model else pretrained_path(gripper.name)),
            "model_variant": model.config.variant,
            "energy_history": hist.loss,
            "colliding_history": hist.colliding,
            "trained_on": model_cfg.get("training", {}).get("data", {}),
        },
    )
    result = PlanResult.of_planner(method, gripper, grasps, timer, cfg, stats, planning_input)
    return result


def plan_hybrid(planning_input, gripper, cfg: HybridConfig, device: torch.device, seed: int) -> PlanResult:
    return _run(planning_input, gripper, cfg, device, seed, "hybrid")


def plan_energy(planning_input, gripper, cfg: HybridConfig, device: torch.device, seed: int) -> PlanResult:
    # Energy only: no ICP term, and the ranking is the energy's alone (no eq. 5.12/5.13 terms).
    cfg = dataclasses.replace(cfg, energy_only=True, select_matching=0.0, partial_error=0.0, point_in_grasp=0.0)
    return _run(planning_input, gripper, cfg, device, seed, "energy")
