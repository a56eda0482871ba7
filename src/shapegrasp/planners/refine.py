"""Refining given grasps by shape matching (thesis Table 4.2, "AnyGrasp + Ours": another planner's
grasps seed the matching).

``plan(scene, gripper, method="as-icp", refine=grasps)`` (``shapegrasp plan --refine grasps.json``)
starts one particle at each given grasp — its preshape, its pose moved to that preshape's TCP —
and runs the method's SGD-ICP iterations on the cloud (``sgd_iterations`` of AS-ICP,
``iterations`` of SGD-ICP, the whole inner surface at every iteration). Each grasp then keeps
whichever of its start and its refined pose is better, and is never made worse:

* the refined pose replaces the start only when it is collision-free (the exact test with the
  approach path) **and** its matching error is no larger than the start's;
* otherwise the start is kept when it is collision-free itself, and dropped when it is not (the
  given grasp drove the hand through the cloud).

The kept grasps are ranked like a plan's (contacts ranking). ``stats["refine"]`` counts the seeds,
the ones improved, kept as given and dropped; each returned grasp's ``particle`` is the index of
the given grasp it came from. The Stein phase is not run: the seeds are already where another
planner put them, one per grasp, and SVGD needs a population per preshape (docs/PLANNERS.md).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from shapegrasp.errors import ConfigError
from shapegrasp.geometry import quaternion as Q
from shapegrasp.geometry import transforms as tf

__all__ = ["plan_refine", "plan_refined", "REFINE_METHODS"]

REFINE_METHODS = ("sgd-icp", "as-icp")


def _seeds(grasps, gripper) -> tuple[np.ndarray, np.ndarray]:
    """Flange poses ``(n, 7)`` (cloud frame) and preshape indices of the given grasps."""
    from shapegrasp.planners.result import PlanResult

    if isinstance(grasps, PlanResult):
        if grasps.gripper and grasps.gripper != gripper.name:
            raise ConfigError(f"refine: the grasps are for the {grasps.gripper} gripper, not {gripper.name}")
        grasps = grasps.grasps
    grasps = list(grasps)
    if not grasps:
        raise ConfigError("refine: no grasps to refine")
    pre = [gripper.preshape_of(g.preshape, int(getattr(g, "preshape_index", -1))).index for g in grasps]
    poses = np.asarray([np.asarray(g.pose, dtype=np.float64) for g in grasps])
    if poses.shape[1:] != (7,) or not np.isfinite(poses).all():
        raise ConfigError("refine: every grasp needs a finite pose (x y z qw qx qy qz)")
    return poses, np.asarray(pre, dtype=np.int64)


def plan_refine(method: str, planning_input, gripper, cfg, device: torch.device, seed: int, grasps):
    """Refine ``grasps`` (a PlanResult or a list of Grasps, in the input cloud's frame) with ``method``."""
    from shapegrasp.planners.icp import History, SGDLoop, run_sgd
    from shapegrasp.planners.problem import problem_with_particles
    from shapegrasp.planners.select import grasp_free, matching_metrics
    from shapegrasp.planners.sgd_icp import finish
    from shapegrasp.planners.stats import StageTimer

    if method not in REFINE_METHODS:
        raise ConfigError(f"refining grasps is done by {' and '.join(REFINE_METHODS)}, not {method}")
    flange, pre = _seeds(grasps, gripper)
    timer = StageTimer()
    T_plan_cloud = tf.invert_pose(torch.as_tensor(np.asarray(planning_input.T_cloud_plan, dtype=np.float64)))
    f_plan = tf.compose_poses(T_plan_cloud.expand(len(flange), 7), torch.as_tensor(flange))
    q = Q.normalize(f_plan[:, 3:])
    tcp = torch.as_tensor(np.asarray([gripper.preshapes[i].tcp for i in pre], dtype=np.float64))
    theta_plan = torch.cat([f_plan[:, :3] + Q.rotate(q, tcp), q], dim=-1)  # TCP-frame poses, one per given grasp
    pb = problem_with_particles(planning_input, gripper, cfg, device, seed, theta_plan, pre)
    theta0 = pb.theta0
    timer.lap("setup")
    iterations = cfg.sgd_iterations if method == "as-icp" else cfg.iterations
    hist = History()
    theta1, converged = run_sgd(pb, theta0, SGDLoop.of(cfg, iterations, 0, lambda k: 1.0), hist)
    timer.lap("optimise")
    me0, _, _ = matching_metrics(pb, theta0, cfg.w_com, cfg.w_ct)
    me1, _, _ = matching_metrics(pb, theta1, cfg.w_com, cfg.w_ct)
    _, free0 = grasp_free(pb, theta0, pb.preshape, margin=cfg.clearance_margin)
    _, free1 = grasp_free(pb, theta1, pb.preshape, margin=cfg.clearance_margin)
    better = free1 & (me1 <= me0)
    keep = better | free0
    theta = torch.where(better[:, None], theta1, theta0)
    info = {
        "seeds": len(flange),
        "improved": int(better.sum()),
        "kept_as_given": int((~better & free0).sum()),
        "dropped_colliding": int((~keep).sum()),
        "iterations": int(iterations),
        "start_matching_error": [float(v) for v in me0.cpu()],  # m², per given grasp (what no returned grasp exceeds)
    }
    idx = keep.nonzero().squeeze(-1)
    if idx.numel() == 0:  # every given grasp drove the hand through the cloud
        from shapegrasp.planners.result import PlanResult
        from shapegrasp.planners.stats import PlanStats

        timer.lap("select")
        stats = PlanStats.of_input(planning_input, pb, particles=len(flange), preshapes=pb.P, extra={"refine": info})
        return PlanResult.of_planner(method, gripper, [], timer, cfg, stats, planning_input)
    pb.preshape = pb.preshape[idx]
    converged = converged[idx]
    # every returned grasp is one of the given ones refined: no turned copies of them, whose
    # matching error could exceed the seed's
    cfg = dataclasses.replace(cfg, ranking=dataclasses.replace(cfg.ranking, roll_candidates=0))
    result = finish(method, pb, theta[idx], converged, cfg, planning_input, timer, hist, extra_stats={"refine": info}, max_grasps=0)
    seed_of = idx.cpu().tolist()
    for g in result.grasps:
        g.particle = int(seed_of[g.particle])
    result.particles = None  # one particle per seed: not a population to warm-start from
    return result


def plan_refined(planning_input, gripper, cfg, device: torch.device, seed: int):
    """The ``refined`` method (:class:`~shapegrasp.planners.config.RefinedConfig`): plan with
    ``cfg.source``, refine its best ``cfg.seeds`` grasps with ``cfg.refiner``. Timings add up both
    stages (``source_*`` and the refiner's own); ``stats["source"]`` says what the source returned."""
    from shapegrasp.planners.config import config_to_dict
    from shapegrasp.planners.registry import REGISTRY
    from shapegrasp.planners.result import PlanResult
    from shapegrasp.planners.stats import PlanStats, StageTimer

    src_spec, ref_spec = REGISTRY.get(cfg.source), REGISTRY.get(cfg.refiner)
    src_cfg, ref_cfg = src_spec.config(dict(cfg.source_config)), ref_spec.config(dict(cfg.refiner_config))
    source = src_spec.planner()(planning_input, gripper, src_cfg, device, seed)
    seeds = source.grasps[: cfg.seeds]
    if seeds:
        result = plan_refine(cfg.refiner, planning_input, gripper, ref_cfg, device, seed, seeds)
    else:  # nothing to refine: the source found no collision-free grasp
        timer = StageTimer()
        result = PlanResult.of_planner(cfg.refiner, gripper, [], timer, ref_cfg, PlanStats.of_input(planning_input), planning_input)
    result.method = "refined"
    result.timing = {**{f"source_{k}": v for k, v in source.timing.items() if k != "total"}, **result.timing}
    result.timing["total"] = float(source.timing.get("total", 0.0)) + float(result.timing.get("total", 0.0))
    result.config = {
        "source": cfg.source,
        "seeds": int(cfg.seeds),
        "refiner": cfg.refiner,
        "source_config": config_to_dict(src_cfg),
        "refiner_config": config_to_dict(ref_cfg),
    }
    result.stats.extra["source"] = {"method": cfg.source, "returned": len(source.grasps), "seeds": len(seeds)}
    return result
