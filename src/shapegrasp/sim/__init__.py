"""The MuJoCo grasp harness (SPEC "Simulation harness"): the scene, the depth camera and the
trial protocol. See ``docs/SIMULATION.md``. Evaluation runs that drive planners through it live in
:mod:`shapegrasp.pipelines`."""

from shapegrasp.sim.camera import CameraConfig, DepthView, full_cloud, render_depth
from shapegrasp.sim.scene import Scene, SimConfig
from shapegrasp.sim.trial import FAILURE_REASONS, TrialConfig, TrialResult, run_trial

__all__ = [
    "CameraConfig",
    "DepthView",
    "FAILURE_REASONS",
    "Scene",
    "SimConfig",
    "TrialConfig",
    "TrialResult",
    "full_cloud",
    "render_depth",
    "run_trial",
]
