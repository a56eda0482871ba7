"""Stein energy-based grasp: the hybrid planner (thesis chapter 5, Algorithm 5.1) and the
energy-only planner.

The hybrid is Annealed Stein ICP (:mod:`shapegrasp.planners.as_icp`) with the learned energy
``E`` inside it, as Algorithm 5.1 puts it inside SVGD. Particles of every preshape start as
AS-ICP's do; each Stein iteration drives them by the matching gradient and, for the last
``energy_iterations`` (5 of 15), by the energy's too. The posterior the particles sample is the matching
likelihood times ``σ(−E)^β``, the model's probability that the grasp holds (its energy is a
log-odds: it was trained with ``softplus(E⁺ − E⁻)``), so

    ∇log p = ∇log p_match − β σ(E) ∇θE

— the energy pulls hardest where the model expects a failure and lets go where it expects a hold.
Its pull is bounded per particle by ``energy_ratio`` times the matching term's, so that it steers
the matching and never drags a particle off the surface on its own (the role of the adaptive
weight of eq. 5.9).
The SGD-ICP refinement that follows is Algorithm 5.1's decaying ICP regulariser (eq. 5.11) run to
convergence: it puts the particles back on the observed surface wherever the energy moved them.
Selection (lines 10-13): the exact collision test and AS-ICP's contact ranking find the best
``rerank_candidates`` free grasps, and they are ranked by
``select_matching · (contact score) + select_energy · (−E)``, both log-odds, keeping the contact
ranking's demotions of grasps that close on air.

``energy`` (energy only, the ablation) drops every ICP term: SVGD on ``∇θE`` alone with a fixed
RBF bandwidth and Adam (§5.3.4), collision avoidance kept, each particle takes its lowest-energy
free preshape, ranking by energy alone.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import torch
from torch import Tensor

from shapegrasp.energy.checkpoint import pretrained_path
from shapegrasp.energy.field import EnergyField, load_energy_model
from shapegrasp.geometry import quaternion as Q
from shapegrasp.planners.as_icp import anneal, anneal_and_refine, svgd_direction
from shapegrasp.planners.config import EnergyConfig, HybridConfig
from shapegrasp.planners.icp import History, evaluate, lift_off_table
from shapegrasp.planners.matching import transform
from shapegrasp.planners.problem import Problem, problem_for
from shapegrasp.planners.result import PlanResult
from shapegrasp.planners.select import Evaluation, grasp_free, to_grasps
from shapegrasp.planners.sgd_icp import finish
from shapegrasp.planners.stats import PlanStats, StageTimer

__all__ = ["HybridConfig", "EnergyConfig", "plan_hybrid", "plan_energy"]


def _model_stats(cfg, gripper, model, model_cfg) -> dict:
    return {
        "model": str(Path(cfg.model) if cfg.model else pretrained_path(gripper.name)),
        "model_variant": model.config.variant,
        "model_gripper_cloud": model.config.gripper_cloud,
        "trained_on": model_cfg.get("training", {}).get("data", {}),
    }


def plan_hybrid(planning_input, gripper, cfg: HybridConfig, device: torch.device, seed: int) -> PlanResult:
    timer = StageTimer()
    model, model_cfg, load_s = load_energy_model(cfg.model, gripper.name, device)
    timer.lap("load")
    pb = problem_for(planning_input, gripper, cfg, device, seed)
    ef = EnergyField(model, pb.object_points, pb.com, pb.gripper, seed)
    timer.lap("setup")
    hist = History()
    first = 0 if cfg.energy_iterations is None else max(cfg.svgd_iterations - cfg.energy_iterations, 0)
    t_energy = 0.0

    def energy_pull(k: int, theta: Tensor, step) -> Tensor | None:
        nonlocal t_energy
        if cfg.energy_weight <= 0 or k < first:
            return None
        s = time.perf_counter()
        E, gE = ef.energy_and_grad(theta, pb.preshape)
        t_energy += time.perf_counter() - s
        hist.energy.append(float(E.mean()))
        # ∇ β log σ(−E) = −β σ(E) ∇E; colliding particles follow the collision gradient alone
        return -cfg.energy_weight * torch.sigmoid(E)[:, None] * gE * (~step.colliding)[:, None].to(gE.dtype)

    theta, converged = anneal_and_refine(pb, cfg, hist, energy_pull, cfg.energy_ratio)
    timer.lap("optimise")

    def rerank(th: Tensor, order: Tensor, score: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        nonlocal t_energy
        energy = torch.full_like(score, float("nan"))
        if order.numel() == 0:
            return order, score, energy
        s = time.perf_counter()
        with torch.no_grad():
            E = ef.energy(th[order], pb.preshape[order]).to(score.dtype)
        t_energy += time.perf_counter() - s
        tier = torch.round(score[order] / 1e3)  # the contact ranking's demotions: −1000 per failed check
        new = cfg.select_matching * (score[order] - 1e3 * tier) - cfg.select_energy * E + 1e3 * tier
        out = score.clone()
        out[order] = new
        energy[order] = E
        return order[torch.argsort(-new, stable=True)], out, energy

    result = finish(
        "hybrid",
        pb,
        theta,
        converged,
        cfg,
        planning_input,
        timer,
        hist,
        extra_stats={"svgd_iterations": cfg.svgd_iterations, "energy_history": hist.energy, **_model_stats(cfg, gripper, model, model_cfg)},
        rerank=(cfg.rerank_candidates, rerank),
    )
    # the model was loaded once (memoised): its own load time, not the (tiny) lookup's
    stages = dict(result.timing)
    stages.pop("load", None)
    result.timing = {"model_load": load_s, **stages, "energy_gradient": t_energy}
    return result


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


def plan_energy(planning_input, gripper, cfg: EnergyConfig, device: torch.device, seed: int) -> PlanResult:
    """SVGD on the learned energy alone: particles of the widest preshape (index 0), each ending
    in its lowest-energy collision-free preshape, ranked by energy."""
    timer = StageTimer()
    model, model_cfg, load_s = load_energy_model(cfg.model, gripper.name, device)
    timer.lap("load")
    pb = problem_for(planning_input, gripper, cfg, device, seed)
    n = pb.n
    ref = torch.zeros(n, dtype=torch.long, device=device)
    pb = dataclasses.replace(pb, preshape=ref, theta0=pb.theta0[:n].clone())
    ef = EnergyField(model, pb.object_points, pb.com, pb.gripper, seed)
    timer.lap("setup")

    theta = pb.theta0.clone()
    opt_theta = theta.clone().requires_grad_(True)
    adam = torch.optim.Adam([opt_theta], lr=cfg.lr)
    K = cfg.iterations
    ramp = max(cfg.batch_fraction * K, 1.0)
    A = pb.precond[0]
    hist = History()
    t_energy = t_icp = 0.0
    for k in range(K):
        s = time.perf_counter()
        step = evaluate(pb, theta, min(k + 1, ramp) / ramp, cfg.w_com, cfg.w_ct, cfg.collision_margin)
        t_icp += time.perf_counter() - s
        s = time.perf_counter()
        E, gE = ef.energy_and_grad(theta, ref)
        t_energy += time.perf_counter() - s
        g = step.grad.clone()
        g[:, 3:] = g[:, 3:] * A
        gamma = anneal(k, K, cfg.anneal_cycles, cfg.anneal_power)
        # collision avoidance still applies: colliding particles follow the collision gradient
        drive = -torch.where(step.colliding[:, None], g * n, gE)
        t, q = theta[None, :, :3], theta[None, :, 3:]
        dq = drive[None, :, 3:] - (drive[None, :, 3:] * q).sum(-1, keepdim=True) * q
        phi_t, phi_q = svgd_direction(t, q, drive[None, :, :3], dq, gamma, cfg.bandwidth_translation, cfg.bandwidth_rotation)
        phi = torch.cat([phi_t[0], phi_q[0]], dim=-1)
        with torch.no_grad():
            opt_theta.copy_(theta)
        opt_theta.grad = -phi
        adam.step()
        new = opt_theta.detach().clone()
        new = torch.cat([new[:, :3], Q.normalize(new[:, 3:])], dim=-1)
        theta = lift_off_table(pb, new, step.min_z, cfg.table_clearance, cfg.table_step)
        hist.energy.append(float(E.mean()))
        hist.colliding.append(int(step.colliding.sum()))
    timer.lap("optimise")

    # final choice (Algorithm 5.1 lines 10-13, energy only)
    P, J = pb.P, len(theta)
    with torch.no_grad():
        e_all = torch.stack([ef.energy(theta, torch.full((J,), p, dtype=torch.long, device=device)) for p in range(P)], 1).to(theta.dtype)
    chosen, clear, free = _choose_preshapes(pb, theta, e_all, cfg.clearance_margin)
    energy = e_all.gather(1, chosen[:, None]).squeeze(1)
    me = _matching_all_preshapes(pb, theta).gather(1, chosen[:, None]).squeeze(1)
    com_distance = (theta[:, :3] - pb.com).norm(dim=-1)
    idx = free.nonzero().squeeze(-1)
    score = torch.full((J,), float("-inf"), dtype=theta.dtype, device=device)
    score[idx] = -energy[idx]
    order = idx[torch.argsort(-score[idx], stable=True)]
    if cfg.max_grasps:
        order = order[: cfg.max_grasps]
    ev = Evaluation(loss=-score, matching_error=me, com_distance=com_distance, clearance=clear, free=free)
    grasps = to_grasps(pb, theta, order, ev, score, planning_input.T_cloud_plan, energy=energy, preshape=chosen)
    timer.lap("select")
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
            "energy_history": hist.energy,
            "colliding_history": hist.colliding,
            **_model_stats(cfg, gripper, model, model_cfg),
        },
    )
    return PlanResult.of_planner("energy", gripper, grasps, timer, cfg, stats, planning_input)
