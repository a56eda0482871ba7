"""Grasp planners. One entry point, :func:`plan`, and one result type, :class:`PlanResult`.

Methods: ``sgd-icp`` (thesis chapter 3), ``as-icp`` (chapter 4), and the learned and baseline
methods registered by their modules (``hybrid``, ``energy``, ``antipodal``, ``random``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from shapegrasp.errors import ConfigError, ObjectError
from shapegrasp.planners.result import Grasp, PlanResult

__all__ = ["plan", "METHODS", "register_method", "Grasp", "PlanResult"]

# name -> (runner(planning_input, gripper, config, device, seed) -> PlanResult, config builder)
_REGISTRY: dict[str, tuple[Callable, Callable[[dict | None], Any]]] = {}
_BUILTIN_LOADED = False


def register_method(name: str, runner: Callable, config_builder: Callable[[dict | None], Any]) -> None:
    """Make a planner available to :func:`plan` and the command line."""
    _REGISTRY[name] = (runner, config_builder)


def _register_builtin() -> None:
    global _BUILTIN_LOADED
    if _BUILTIN_LOADED:
        return
    _BUILTIN_LOADED = True
    from shapegrasp.planners.as_icp import plan_as_icp
    from shapegrasp.planners.config import config_from_dict
    from shapegrasp.planners.sgd_icp import plan_sgd_icp

    register_method("sgd-icp", plan_sgd_icp, lambda d: config_from_dict("sgd-icp", d))
    register_method("as-icp", plan_as_icp, lambda d: config_from_dict("as-icp", d))
    for module in ("shapegrasp.planners.hybrid", "shapegrasp.planners.baselines"):
        try:
            __import__(module)
        except ModuleNotFoundError as e:  # optional planners that are not part of this build
            if e.name != module:
                raise


def methods() -> tuple[str, ...]:
    _register_builtin()
    return tuple(_REGISTRY)


METHODS = ("sgd-icp", "as-icp", "hybrid", "energy", "antipodal", "random")  # the methods of this release


def plan(
    scene,
    gripper="franka",
    method: str = "as-icp",
    config: dict | Any | None = None,
    device: str | torch.device = "cpu",
    seed: int = 0,
    check_fit: bool = True,
) -> PlanResult:
    """Plan ranked, collision-free grasps.

    Args:
        scene: a :class:`shapegrasp.io.prepare.PlanningInput`, or an ``(N, 3)`` array of points in
            metres (the table, if any, is then found automatically).
        gripper: a built-in name, a description file, or a :class:`~shapegrasp.grippers.Gripper`.
        method: ``sgd-icp``, ``as-icp``, ``hybrid``, ``energy``, ``antipodal`` or ``random``.
        config: a config dataclass of the method, or a mapping of the fields to override.
        device: torch device (``cpu`` or ``cuda``).
        seed: seeds every random choice; seeded runs on the CPU are identical.
        check_fit: refuse an object wider than the gripper's opening in every direction when no
            grasp closes on any part of it (a rim, a handle, an edge).

    Returns:
        :class:`PlanResult` with grasps in the input cloud's frame, best first.
    """
    from shapegrasp.grippers import Gripper, load_gripper
    from shapegrasp.io.prepare import PlanningInput, prepare

    _register_builtin()
    if method not in _REGISTRY:
        raise ConfigError(f"unknown method {method!r}; choose from {', '.join(methods())}")
    g = gripper if isinstance(gripper, Gripper) else load_gripper(gripper)
    if not isinstance(scene, PlanningInput):
        scene = prepare(np.asarray(scene, dtype=np.float64), table="auto", seed=seed)
    runner, build = _REGISTRY[method]
    if config is None or isinstance(config, dict):
        config = build(config)
    dev = torch.device(device)
    result = runner(scene, g, config, dev, int(seed))
    result.stats.setdefault("narrowest_width", float(scene.narrowest_width))
    if check_fit and scene.narrowest_width > g.max_opening and not any(_closes_on_object(gr) for gr in result.grasps):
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
