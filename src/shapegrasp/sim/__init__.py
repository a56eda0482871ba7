"""The MuJoCo grasp harness (SPEC "Simulation harness"): the scene, the depth camera and the
trial protocol. See ``docs/SIMULATION.md``. Evaluation runs that drive planners through it live in
:mod:`shapegrasp.pipelines`."""

from shapegrasp._lazy import lazy_exports

_EXPORTS = {
    "CameraConfig": "camera",
    "DepthView": "camera",
    "full_cloud": "camera",
    "render_depth": "camera",
    "Scene": "scene",
    "SimConfig": "scene",
    "FAILURE_REASONS": "trial",
    "TrialConfig": "trial",
    "TrialResult": "trial",
    "run_trial": "trial",
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
