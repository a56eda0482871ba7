"""The MuJoCo grasp harness (SPEC "Simulation harness"): scene, depth camera, trial protocol,
metrics and evaluation. See ``docs/SIMULATION.md``.

The planners never import this package; it imports them only lazily, inside
:class:`shapegrasp.sim.eval.LibraryPlanner`.
"""

from shapegrasp.sim.camera import CameraConfig, DepthView, full_cloud, render_depth
from shapegrasp.sim.eval import EvalConfig, LibraryPlanner, make_planner, read_records, run_eval
from shapegrasp.sim.metrics import summarize, table_5_1
from shapegrasp.sim.scene import Scene, SimConfig
from shapegrasp.sim.trial import FAILURE_REASONS, TrialConfig, TrialResult, run_trial

__all__ = [
    "CameraConfig",
    "DepthView",
    "EvalConfig",
    "FAILURE_REASONS",
    "LibraryPlanner",
    "Scene",
    "SimConfig",
    "TrialConfig",
    "TrialResult",
    "full_cloud",
    "make_planner",
    "read_records",
    "render_depth",
    "run_eval",
    "run_trial",
    "summarize",
    "table_5_1",
]
