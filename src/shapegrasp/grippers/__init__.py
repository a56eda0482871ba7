"""Grippers: descriptions, MuJoCo models, preshapes, surface clouds and SDFs."""

from shapegrasp.grippers.description import GripperDescription, builtin_names, load_description
from shapegrasp.grippers.gripper import Gripper, GripperTensors, Preshape, load_gripper

__all__ = [
    "Gripper",
    "GripperDescription",
    "GripperTensors",
    "Preshape",
    "builtin_names",
    "load_description",
    "load_gripper",
]
