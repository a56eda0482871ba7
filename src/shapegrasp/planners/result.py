"""The one result type every planner returns (SPEC "Core planners").

A :class:`PlanResult` holds ranked :class:`Grasp` es (best first) and the time spent per stage.
Poses are flange poses ``T_cloud_grip`` in the frame of the input cloud, ``(x, y, z, qw, qx, qy,
qz)``; the JSON layout is documented in ``docs/RESULTS_SCHEMA.md``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from shapegrasp.errors import InputFileError
from shapegrasp.jsonsafe import finite as _f
from shapegrasp.jsonsafe import jsonable
from shapegrasp.planners.stats import PlanStats

__all__ = ["Grasp", "PlanResult", "SCHEMA_VERSION", "PREGRASP_DISTANCE"]

SCHEMA_VERSION = 1
PREGRASP_DISTANCE = 0.15  # metres back along the approach axis (thesis §4.4.3)


@dataclass
class Grasp:
    """One grasp candidate.

    Attributes:
        pose: flange pose ``T_cloud_grip`` (7,), metres and wxyz quaternion.
        preshape: preshape name; ``preshape_index`` its position in the gripper.
        joints: finger joint values of the preshape (rad or m).
        matching_error: mean squared distance from the inner surface S to the object cloud, m².
        clearance: smallest SDF value over the object+table cloud, m (>= 0: collision-free).
        com_distance: distance from the TCP to the object's centre of mass estimate, m.
        score: ranking value, higher is better (method-specific, see each planner).
        pregrasp: the waypoint ``PREGRASP_DISTANCE`` back along the approach axis (7,).
        tcp: tool centre point in the cloud frame (3,), m.
        energy: learned energy of the grasp (energy-based methods), else None.
        particle: index of the particle that produced the grasp.
        quality: what the fingers close on (:mod:`shapegrasp.planners.contact`): object points
            between the fingers (``region_points``, observed; ``region_shadow``, assumed behind the
            visible surface), finger sides touching observed points (``seen_sides``) or any
            material (``touch_sides``), the contact normals' alignment with the closing axis, the
            width squeezed and the preshape's opening (m), and how far the material's middle lies
            off the middle of the opening along the closing axis (``offset``, m).
    """

    pose: np.ndarray
    preshape: str
    preshape_index: int
    joints: dict[str, float]
    matching_error: float
    clearance: float
    com_distance: float
    score: float
    pregrasp: np.ndarray
    tcp: np.ndarray
    energy: float | None = None
    particle: int = -1
    quality: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "pose": [float(v) for v in self.pose],
            "pregrasp": [float(v) for v in self.pregrasp],
            "tcp": [float(v) for v in self.tcp],
            "preshape": self.preshape,
            "preshape_index": int(self.preshape_index),
            "joints": {k: float(v) for k, v in self.joints.items()},
            "matching_error": _f(self.matching_error),
            "clearance": _f(self.clearance),
            "com_distance": _f(self.com_distance),
            "score": _f(self.score),
            "energy": _f(self.energy),
            "particle": int(self.particle),
            "quality": {str(k): _f(v) for k, v in self.quality.items()},
        }

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "Grasp":
        nan = float("nan")
        return Grasp(
            pose=np.asarray(d["pose"], dtype=np.float64),
            preshape=str(d["preshape"]),
            preshape_index=int(d.get("preshape_index", -1)),
            joints={k: float(v) for k, v in d.get("joints", {}).items()},
            matching_error=nan if d.get("matching_error") is None else float(d["matching_error"]),
            clearance=nan if d.get("clearance") is None else float(d["clearance"]),
            com_distance=nan if d.get("com_distance") is None else float(d["com_distance"]),
            score=nan if d.get("score") is None else float(d["score"]),
            pregrasp=np.asarray(d.get("pregrasp", d["pose"]), dtype=np.float64),
            tcp=np.asarray(d.get("tcp", d["pose"][:3]), dtype=np.float64),
            energy=None if d.get("energy") is None else float(d["energy"]),
            particle=int(d.get("particle", -1)),
            quality={str(k): (float("nan") if v is None else float(v)) for k, v in (d.get("quality") or {}).items()},
        )


@dataclass
class PlanResult:
    """Ranked grasps (best first) and how they were found.

    Attributes:
        method: planner name (``sgd-icp``, ``as-icp``, ``hybrid``, ...).
        gripper: gripper name.
        grasps: ranked collision-free grasps, best first (may be empty).
        timing: seconds per stage, e.g. ``{"prepare": .., "optimise": .., "select": .., "total": ..}``.
        config: the planner configuration that produced the result (plain data).
        stats: counts and diagnostics (:class:`~shapegrasp.planners.stats.PlanStats`).
        frame: how the planning frame relates to the input cloud (``T_cloud_plan``, table flag).
        plan_id: the id a grasp server gave the plan (a later request's ``warm_start``), else None.
        particles: the particles the plan ended with, for ``plan(..., warm_start=result)``
            (:class:`~shapegrasp.planners.warm.ParticleState`; sgd-icp and as-icp; not in the JSON).
    """

    method: str
    gripper: str
    grasps: list[Grasp]
    timing: dict[str, float] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)
    stats: PlanStats = field(default_factory=PlanStats)
    frame: dict[str, Any] = field(default_factory=dict)
    plan_id: str | None = None
    particles: Any = field(default=None, repr=False, compare=False)

    @staticmethod
    def of_planner(method: str, gripper, grasps: list[Grasp], timer, config, stats: PlanStats, planning_input) -> "PlanResult":
        """The result of a planner run: its grasps, the timer's stages, the config it ran with and
        the frame of the prepared input (every planner assembles its result here)."""
        from shapegrasp.planners.config import config_to_dict

        stats.returned = len(grasps)
        return PlanResult(
            method=method,
            gripper=gripper.name,
            grasps=grasps,
            timing=timer.timing(),
            config=config_to_dict(config),
            stats=stats,
            frame={"T_cloud_plan": [float(v) for v in planning_input.T_cloud_plan], "has_table": bool(planning_input.has_table)},
        )

    @property
    def best(self) -> Grasp | None:
        return self.grasps[0] if self.grasps else None

    def __len__(self) -> int:
        return len(self.grasps)

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": "shapegrasp.plan",
            "schema_version": SCHEMA_VERSION,
            "method": self.method,
            "gripper": self.gripper,
            "grasps": [g.to_dict() for g in self.grasps],
            "timing": {k: float(v) for k, v in self.timing.items()},
            "config": jsonable(self.config),
            "stats": jsonable(self.stats.to_dict() if isinstance(self.stats, PlanStats) else self.stats),
            "frame": jsonable(self.frame),
            **({} if self.plan_id is None else {"plan_id": self.plan_id}),
        }

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=2))
        return path

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "PlanResult":
        if d.get("schema") != "shapegrasp.plan":
            raise InputFileError("not a shapegrasp grasp file (missing schema 'shapegrasp.plan')")
        return PlanResult(
            method=str(d.get("method", "")),
            gripper=str(d.get("gripper", "")),
            grasps=[Grasp.from_dict(g) for g in d.get("grasps", [])],
            timing=dict(d.get("timing", {})),
            config=dict(d.get("config", {})),
            stats=PlanStats.from_dict(dict(d.get("stats", {}))),
            frame=dict(d.get("frame", {})),
            plan_id=None if d.get("plan_id") is None else str(d["plan_id"]),
        )

    @staticmethod
    def load(path: str | Path) -> "PlanResult":
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError:
            raise InputFileError(f"grasp file not found: {path}") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise InputFileError(f"cannot parse grasp file {path}: {e}") from None
        try:
            return PlanResult.from_dict(d)
        except (KeyError, TypeError, ValueError) as e:
            raise InputFileError(f"malformed grasp file {path}: {e}") from None
