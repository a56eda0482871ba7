"""Grasp planners. One entry point, :func:`plan`, one result type, :class:`PlanResult`, and one
registry of methods (:mod:`shapegrasp.planners.registry`).

Methods: ``sgd-icp`` (thesis chapter 3), ``as-icp`` (chapter 4), ``hybrid`` and ``energy``
(chapter 5), the baselines ``antipodal``, ``splitpso`` and ``random``, ``refined`` (another
planner's grasps refined by shape matching), and ``sim-topdown`` (the harness's heuristic).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from shapegrasp.errors import ConfigError, ObjectError
from shapegrasp.planners.registry import REGISTRY, Planner, PlannerSpec
from shapegrasp.planners.result import Grasp, PlanResult

__all__ = ["plan", "methods", "REGISTRY", "Planner", "PlannerSpec", "Grasp", "PlanResult", "load_plan"]


def methods() -> tuple[str, ...]:
    """The registered method names."""
    return REGISTRY.names()


def plan(
    scene,
    gripper="franka",
    method: str = "as-icp",
    config: dict | Any | None = None,
    device="cpu",
    seed: int = 0,
    check_fit: bool = True,
    warm_start: PlanResult | Any | None = None,
    refine: PlanResult | list[Grasp] | None = None,
) -> PlanResult:
    """Plan ranked, collision-free grasps.

    Args:
        scene: a :class:`shapegrasp.io.prepare.PlanningInput`, or an ``(N, 3)`` array of points in
            metres (the table, if any, is then found automatically).
        gripper: a built-in name, a description file, or a :class:`~shapegrasp.grippers.Gripper`.
        method: a registered method (:func:`methods`): ``sgd-icp``, ``as-icp``, ``hybrid``,
            ``energy``, ``antipodal``, ``splitpso``, ``random``, ``refined``, ``sim-topdown``.
        config: an instance of the method's config class (used as is), or a mapping of the fields
            to override, laid over the options the gripper description gives for the method.
        device: torch device (``cpu`` or ``cuda``).
        seed: seeds every random choice; seeded runs on the CPU are identical.
        check_fit: refuse an object wider than the gripper's opening in every direction when no
            grasp closes on any part of it (a rim, a handle, an edge).
        warm_start: a previous result of ``sgd-icp`` or ``as-icp`` (or its ``particles``) for the
            same gripper: re-plan from its particles moved by the object's apparent motion, with
            a few iterations instead of a plan from scratch (:mod:`shapegrasp.planners.warm`).
        refine: grasps to refine instead of planning from scratch (another planner's, in the
            input cloud's frame): each starts a particle, none comes back worse
            (:mod:`shapegrasp.planners.refine`; sgd-icp and as-icp).

    Returns:
        :class:`PlanResult` with grasps in the input cloud's frame, best first.
    """
    from shapegrasp.grippers import Gripper, load_gripper
    from shapegrasp.io.prepare import PlanningInput, prepare

    spec = REGISTRY.get(method)
    g = gripper if isinstance(gripper, Gripper) else load_gripper(gripper)
    config = spec.config(config, g)
    if getattr(getattr(config, "ranking", None), "hold_candidates", 0) > 0:
        from shapegrasp.planners.hold import hold_models_of

        hold_models_of(g.description)  # a missing or bad file fails here, before any planning
    if not isinstance(scene, PlanningInput):
        scene = prepare(np.asarray(scene, dtype=np.float64), table="auto", seed=seed)
    import torch

    if warm_start is not None and refine is not None:
        raise ConfigError("give warm_start or refine, not both")
    if refine is not None:
        from shapegrasp.planners.refine import plan_refine

        result = plan_refine(method, scene, g, config, torch.device(device), int(seed), refine)
    elif warm_start is not None:
        from shapegrasp.planners.warm import plan_warm

        result = plan_warm(method, scene, g, config, torch.device(device), int(seed), warm_start)
    else:
        result = spec.planner()(scene, g, config, torch.device(device), int(seed))
    if result.stats.narrowest_width is None:
        result.stats.narrowest_width = float(scene.narrowest_width)
    judged = [gr for gr in result.grasps if gr.quality]  # a heuristic without the contact analysis is not judged
    if (
        check_fit
        and scene.narrowest_width > g.max_opening
        and len(judged) == len(result.grasps)
        and not any(map(_closes_on_object, judged))
    ):
        # Wider than the opening as a whole is no reason to refuse: rims, handles and edges fit.
        # Refuse only when no grasp has any part of the object between its fingers.
        raise ObjectError(
            f"the object is {scene.narrowest_width * 100:.1f} cm across at its narrowest, wider than the "
            f"{g.name} gripper's {g.max_opening * 100:.1f} cm opening, and no part of it fits between the fingers; "
            "rescale it or choose a larger gripper"
        )
    return result


FIT_ALIGNMENT = 0.75  # cos: contact normals this close to the closing axis make a part that fits (inside a μ = 0.9 cone)


def _closes_on_object(grasp: Grasp) -> bool:
    """Whether a grasp closes on a part of the object: observed points between the fingers,
    material in front of both, an observed first contact, and contact normals along the closing
    axis (the corner of a box too big to grasp has them at 45°, a rim or a handle near 0°)."""
    q = grasp.quality or {}
    return (
        q.get("region_points", 0.0) >= 4
        and q.get("touch_sides", 0.0) >= 2
        and q.get("seen_sides", 0.0) >= 1
        and q.get("alignment", -1.0) >= FIT_ALIGNMENT
    )


def load_plan(path: str | Path) -> PlanResult:
    return PlanResult.load(path)
