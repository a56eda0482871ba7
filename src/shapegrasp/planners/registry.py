"""The planner protocol and the one registry of methods.

A planner is a config class plus a function ``plan(input, gripper, config, device, seed) ->
PlanResult``. The registry owns both: it refuses a second method of the same name, builds and
checks configs, and imports a planner's module only when the method is first run (so listing the
methods or reading a config costs no torch-heavy imports). Every method of this release is
registered below, in one place; users add theirs with :meth:`Registry.register`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from shapegrasp.errors import ConfigError
from shapegrasp.planners import config as C

if TYPE_CHECKING:  # pragma: no cover
    import torch

    from shapegrasp.grippers import Gripper
    from shapegrasp.io.prepare import PlanningInput
    from shapegrasp.planners.result import PlanResult

__all__ = ["Planner", "PlannerSpec", "Registry", "REGISTRY"]


class Planner(Protocol):
    """What a planning method is: a function of the prepared input, the gripper, the method's
    config (an instance of its config class), the torch device and the seed."""

    def __call__(
        self, planning_input: "PlanningInput", gripper: "Gripper", config: Any, device: "torch.device", seed: int
    ) -> "PlanResult": ...


@dataclass(frozen=True)
class PlannerSpec:
    """One registered method."""

    name: str  # the method's name (``--method``)
    config_class: type  # its frozen config dataclass (defaults from the thesis's tables)
    target: str  # "module:function" of its Planner, imported on first use
    summary: str  # one line for listings

    def planner(self) -> Planner:
        module, _, func = self.target.partition(":")
        return getattr(importlib.import_module(module), func)

    def config(self, data: dict[str, Any] | Any | None = None, gripper: Any = None) -> Any:
        """The method's config: an instance given as is, or built from a (partial) mapping.

        ``gripper`` (a :class:`~shapegrasp.grippers.Gripper` or its description): a mapping is
        laid over the options the gripper description gives for this method (its ``planner``
        section), so a hand can carry the defaults measured for it; what ``data`` sets wins."""
        if isinstance(data, self.config_class):
            C._validate(data)
            return data
        if data is not None and not isinstance(data, dict):
            raise ConfigError(f"{self.name}: expected a {self.config_class.__name__} or a mapping of options")
        desc = getattr(gripper, "description", gripper)
        options = dict(getattr(desc, "planner", None) or {})
        unknown = sorted(set(options) - set(REGISTRY.names()))
        if unknown:
            raise ConfigError(f"gripper {desc.name!r}: planner names unknown method(s) {unknown}; known: {', '.join(REGISTRY.names())}")
        own = options.get(self.name)
        if not own:
            return C.parse_config(self.config_class, data, self.name)
        where = f"{self.name} (with the planner options of gripper {desc.name!r}: {own})"
        return C.parse_config(self.config_class, _merged(own, data or {}), where)


def _merged(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` laid onto ``base``, nested mappings merged key by key."""
    out = dict(base)
    for k, v in over.items():
        out[k] = _merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


class Registry:
    """Methods by name; registering a name twice is a programming error."""

    def __init__(self) -> None:
        self._specs: dict[str, PlannerSpec] = {}

    def register(self, name: str, config_class: type, target: str, summary: str = "") -> PlannerSpec:
        if name in self._specs:
            raise ValueError(f"planner method {name!r} is already registered ({self._specs[name].target})")
        if ":" not in target:
            raise ValueError(f"planner target must be 'module:function', got {target!r}")
        spec = PlannerSpec(name, config_class, target, summary)
        self._specs[name] = spec
        return spec

    def get(self, name: str) -> PlannerSpec:
        if name not in self._specs:
            raise ConfigError(f"unknown method {name!r}; choose from {', '.join(self._specs)}")
        return self._specs[name]

    def names(self) -> tuple[str, ...]:
        return tuple(self._specs)

    def __contains__(self, name: object) -> bool:
        return name in self._specs


REGISTRY = Registry()
REGISTRY.register("sgd-icp", C.SGDICPConfig, "shapegrasp.planners.sgd_icp:plan_sgd_icp", "batched SGD-ICP shape matching (thesis ch. 3)")
REGISTRY.register("as-icp", C.ASICPConfig, "shapegrasp.planners.as_icp:plan_as_icp", "Annealed Stein ICP (thesis ch. 4)")
REGISTRY.register(
    "hybrid",
    C.HybridConfig,
    "shapegrasp.planners.hybrid:plan_hybrid",
    "Annealed Stein ICP with the learned energy in its updates and ranking (thesis ch. 5)",
)
REGISTRY.register("energy", C.EnergyConfig, "shapegrasp.planners.hybrid:plan_energy", "Stein updates on the learned energy alone")
REGISTRY.register("antipodal", C.AntipodalConfig, "shapegrasp.planners.baselines:plan_antipodal", "GPD-style antipodal sampling baseline")
REGISTRY.register(
    "splitpso", C.SplitPSOConfig, "shapegrasp.planners.splitpso:plan_splitpso", "SplitPSO baseline: palm and joints by particle swarms"
)
REGISTRY.register(
    "refined", C.RefinedConfig, "shapegrasp.planners.refine:plan_refined", "another planner's best grasps refined by shape matching"
)
REGISTRY.register("random", C.RandomConfig, "shapegrasp.planners.baselines:plan_random", "random collision-free poses: the floor")
REGISTRY.register(
    "sim-topdown", C.TopDownConfig, "shapegrasp.planners.topdown:plan_topdown", "the harness's top-down heuristic (tests, benchmarks)"
)
