"""Grippers: descriptions, MuJoCo models, preshapes, surface clouds and SDFs."""

from shapegrasp._lazy import lazy_exports

_EXPORTS = {
    "GripperDescription": "description",
    "builtin_names": "description",
    "load_description": "description",
    "Gripper": "gripper",
    "GripperTensors": "gripper",
    "Preshape": "gripper",
    "load_gripper": "gripper",
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
