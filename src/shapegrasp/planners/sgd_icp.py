"""Batched SGD-ICP shape matching (thesis chapter 3, Algorithm 3.1).

All particles of all preshapes advance together: transform S, pair each point with its closest
object point, mini-batch the pairs, take the analytic gradient of ``0.03 L_com + 0.97 L_ct``
(eqs. 3.2-3.6), replace it by the collision gradient (eq. 3.7) where the hand's SDF finds object
points inside it, lift hands that sink to the table, freeze converged particles, and finally
return the collision-free particles ranked by their loss.
"""

from __future__ import annotations

import time

import torch

from shapegrasp.planners.config import SGDICPConfig, config_to_dict
from shapegrasp.planners.icp import History, run_sgd
from shapegrasp.planners.problem import problem_for
from shapegrasp.planners.result import PlanResult
from shapegrasp.planners.select import rank_particles, to_grasps

__all__ = ["plan_sgd_icp"]


def plan_sgd_icp(planning_input, gripper, cfg: SGDICPConfig, device: torch.device, seed: int) -> PlanResult:
    t0 = time.perf_counter()
    pb = problem_for(planning_input, gripper, cfg, device, seed)
    t1 = time.perf_counter()
    hist = History()
    theta, converged = run_sgd(
        pb,
        pb.theta0,
        cfg.iterations,
        1,
        lambda k: min(k, cfg.batch_ramp) / cfg.batch_ramp,
        cfg.w_com,
        cfg.w_ct,
        cfg.convergence,
        cfg.lr_translation,
        cfg.lr_rotation,
        cfg.table_clearance,
        cfg.table_step,
        cfg.collision_margin,
        hist,
    )
    t2 = time.perf_counter()
    return finish("sgd-icp", pb, theta, converged, cfg, planning_input, (t0, t1, t2), hist)


def finish(method, pb, theta, converged, cfg, planning_input, times, hist, energy=None, extra_stats=None) -> PlanResult:
    """Rank the particles (lowest loss first among the collision-free ones) and package them."""
    t0, t1, t2 = times
    order, ev, checked, theta = rank_particles(
        pb, theta, cfg.w_com, cfg.w_ct, cfg.max_grasps, margin=cfg.clearance_margin, ranking=getattr(cfg, "ranking", None)
    )
    score = -ev.loss if ev.score is None else ev.score
    grasps = to_grasps(pb, theta, order, ev, score, planning_input.T_cloud_plan, energy=energy)
    t3 = time.perf_counter()
    stats = {
        "particles": pb.J,
        "preshapes": pb.P,
        "per_preshape": pb.n,
        "converged": int(converged.sum()),
        "collision_checked": int(checked),
        "returned": len(grasps),
        "object_points": int(pb.object_points.shape[0]),
        "scene_points": int(pb.scene_points.shape[0]),
        "collision_points_per_iteration": int(pb.col_count),
        "input_points": int(getattr(planning_input, "n_input", 0)),
        "voxel": float(getattr(planning_input, "voxel", 0.0)),
        "device": str(pb.device),
        "loss_history": hist.loss,
        "colliding_history": hist.colliding,
    }
    if extra_stats:
        stats.update(extra_stats)
    return PlanResult(
        method=method,
        gripper=pb.gripper.name,
        grasps=grasps,
        timing={"setup": t1 - t0, "optimise": t2 - t1, "select": t3 - t2, "total": t3 - t0},
        config=config_to_dict(cfg),
        stats=stats,
        frame={"T_cloud_plan": [float(v) for v in planning_input.T_cloud_plan], "has_table": bool(planning_input.has_table)},
    )
