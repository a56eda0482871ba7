"""What every planner reports besides its grasps: typed statistics and stage timings."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields
from typing import Any

__all__ = ["PlanStats", "StageTimer"]


@dataclass
class PlanStats:
    """Counts and diagnostics of one plan (the ``stats`` of the plan JSON, docs/RESULTS_SCHEMA.md).

    The fields every planner fills are typed; what is particular to a method (its loss history,
    how many candidates it sampled, the energy model it used) goes into ``extra`` and is written
    beside them.
    """

    particles: int = 0  # candidates optimised or sampled
    preshapes: int = 0  # preshapes the candidates used
    returned: int = 0  # grasps in the result
    collision_checked: int = 0  # candidates that went through the exact freedom test
    object_points: int = 0  # points of R
    scene_points: int = 0  # points of C (with the occlusion shadow)
    input_points: int = 0  # points of the cloud given to prepare()
    voxel: float = 0.0  # voxel edge of R, m
    device: str = "cpu"  # torch device
    narrowest_width: float | None = None  # the object's narrowest extent, m (set by plan())
    extra: dict[str, Any] = field(default_factory=dict)  # method-specific

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "extra"}
        if d["narrowest_width"] is None:
            del d["narrowest_width"]
        d.update(self.extra)
        return d

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "PlanStats":
        names = {f.name for f in fields(PlanStats)} - {"extra"}
        known = {k: v for k, v in d.items() if k in names}
        return PlanStats(**known, extra={k: v for k, v in d.items() if k not in names})

    @staticmethod
    def of_input(planning_input, pb=None, **kw: Any) -> "PlanStats":
        """The counts that come from the prepared input and the planning problem."""
        s = PlanStats(
            input_points=int(getattr(planning_input, "n_input", 0)),
            voxel=float(getattr(planning_input, "voxel", 0.0)),
            **kw,
        )
        if pb is not None:
            s.object_points = int(pb.object_points.shape[0])
            s.scene_points = int(pb.scene_points.shape[0])
            s.device = str(pb.device)
        return s

    # dict-style access for the keys of the JSON form
    def __getitem__(self, key: str) -> Any:
        d = self.to_dict()
        if key not in d:
            raise KeyError(key)
        return d[key]

    def get(self, key: str, default: Any = None) -> Any:
        return self.to_dict().get(key, default)


class StageTimer:
    """Wall-clock seconds per planner stage: ``lap(name)`` closes the stage since the last lap."""

    def __init__(self) -> None:
        self.start = self._last = time.perf_counter()
        self.stages: dict[str, float] = {}

    def lap(self, name: str) -> float:
        now = time.perf_counter()
        self.stages[name] = self.stages.get(name, 0.0) + (now - self._last)
        self._last = now
        return now

    def add(self, name: str, seconds: float) -> None:
        """Time measured elsewhere (inside a loop), reported beside the stages."""
        self.stages[name] = self.stages.get(name, 0.0) + float(seconds)

    def timing(self) -> dict[str, float]:
        return {**self.stages, "total": time.perf_counter() - self.start}
