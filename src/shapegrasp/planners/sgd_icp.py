"""Batched SGD-ICP shape matching (thesis chapter 3, Algorithm 3.1).

All particles of all preshapes advance together: transform S, pair each point with its closest
object point, mini-batch the pairs, take the analytic gradient of ``0.03 L_com + 0.97 L_ct``
(eqs. 3.2-3.6), replace it by the collision gradient (eq. 3.7) where the hand's SDF finds object
points inside it, lift hands that sink to the table, freeze converged particles, and finally
return the collision-free particles ranked by their loss.
"""

from __future__ import annotations

import torch

from shapegrasp.planners.config import SGDICPConfig
from shapegrasp.planners.icp import History, SGDLoop, run_sgd
from shapegrasp.planners.problem import problem_for
from shapegrasp.planners.result import PlanResult
from shapegrasp.planners.select import hold_order, rank_particles, to_grasps
from shapegrasp.planners.stats import PlanStats, StageTimer
from shapegrasp.planners.warm import WARM_METHODS, particle_state

__all__ = ["plan_sgd_icp"]


def plan_sgd_icp(planning_input, gripper, cfg: SGDICPConfig, device: torch.device, seed: int) -> PlanResult:
    timer = StageTimer()
    pb = problem_for(planning_input, gripper, cfg, device, seed)
    timer.lap("setup")
    hist = History()
    loop = SGDLoop.of(cfg, cfg.iterations, 1, lambda k: min(k, cfg.batch_ramp) / cfg.batch_ramp)
    theta, converged = run_sgd(pb, pb.theta0, loop, hist)
    timer.lap("optimise")
    return finish("sgd-icp", pb, theta, converged, cfg, planning_input, timer, hist)


def finish(
    method,
    pb,
    theta,
    converged,
    cfg,
    planning_input,
    timer: StageTimer,
    hist,
    energy=None,
    extra_stats=None,
    max_grasps=None,
    chunk=64,
    rerank=None,
) -> PlanResult:
    """Rank the particles (:func:`~shapegrasp.planners.select.rank_particles`) and package them
    (at most ``max_grasps``, default the config's).

    ``rerank``: ``(candidates, fn)``: the best ``candidates`` free particles are found and
    ``fn(theta, order, score) -> (order, score, energy)`` orders them anew (the hybrid's energy).
    """
    limit = cfg.max_grasps if max_grasps is None else max_grasps
    wanted = limit if rerank is None or not limit else max(limit, rerank[0])
    particles = pb.J  # the ranking may add candidates (turned copies of the best)
    order, ev, checked, theta = rank_particles(
        pb, theta, cfg.w_com, cfg.w_ct, wanted, margin=cfg.clearance_margin, ranking=getattr(cfg, "ranking", None), chunk=chunk
    )
    score = -ev.loss if ev.score is None else ev.score
    if rerank is not None:
        order, score, energy = rerank[1](theta, order, score)
        if limit:
            order = order[:limit]
    order, score = hold_order(pb, theta, order, ev, score, getattr(cfg, "ranking", None))
    grasps = to_grasps(pb, theta, order, ev, score, planning_input.T_cloud_plan, energy=energy)
    timer.lap("select")
    stats = PlanStats.of_input(
        planning_input,
        pb,
        particles=particles,
        preshapes=pb.P,
        collision_checked=int(checked),
        extra={
            "per_preshape": pb.n,
            "turned_candidates": int(pb.J - particles),  # the ranking's turned copies of its best (RankingConfig.roll_candidates)
            "converged": int(converged.sum()),
            "collision_points_per_iteration": int(pb.col_count),
            "loss_history": hist.loss,
            "colliding_history": hist.colliding,
            **(extra_stats or {}),
        },
    )
    result = PlanResult.of_planner(method, pb.gripper, grasps, timer, cfg, stats, planning_input)
    if method in WARM_METHODS:
        result.particles = particle_state(method, pb, theta, order, score, planning_input.T_cloud_plan)
    return result
