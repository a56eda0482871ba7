"""Small numpy pose helpers for the harness (wxyz quaternions, as MuJoCo).

A pose is ``(x, y, z, qw, qx, qy, qz)``; ``T_a_b`` maps points from frame ``b`` into frame ``a``.
The core's torch versions live in :mod:`shapegrasp.geometry.transforms`; the simulator works on
single poses in float64 numpy and uses MuJoCo's own quaternion routines.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

__all__ = [
    "quat_to_mat",
    "mat_to_quat",
    "quat_mul",
    "quat_conj",
    "yaw_quat",
    "compose",
    "invert",
    "transform",
    "angle_between",
    "approach_axis",
    "back_off",
]


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix of a unit quaternion (wxyz)."""
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, dtype=np.float64))
    return R.reshape(3, 3)


def mat_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (wxyz, ``qw >= 0``) of a 3x3 rotation matrix."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, dtype=np.float64).reshape(9))
    return q if q[0] >= 0 else -q


def quat_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, np.asarray(p, dtype=np.float64), np.asarray(q, dtype=np.float64))
    return out


def quat_conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]], dtype=np.float64)


def yaw_quat(yaw_rad: float) -> np.ndarray:
    """Rotation by ``yaw_rad`` about world z."""
    return np.array([math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)])


def compose(T_a_b: np.ndarray, T_b_c: np.ndarray) -> np.ndarray:
    """``T_a_c = T_a_b ∘ T_b_c``."""
    q = quat_mul(T_a_b[3:], T_b_c[3:])
    t = quat_to_mat(T_a_b[3:]) @ np.asarray(T_b_c[:3]) + T_a_b[:3]
    return np.concatenate([t, q / np.linalg.norm(q)])


def invert(T_a_b: np.ndarray) -> np.ndarray:
    """``T_b_a``."""
    qi = quat_conj(T_a_b[3:])
    return np.concatenate([-(quat_to_mat(qi) @ np.asarray(T_a_b[:3])), qi])


def transform(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Points ``(N, 3)`` from frame b into frame a."""
    return np.asarray(points_b) @ quat_to_mat(T_a_b[3:]).T + T_a_b[:3]


def angle_between(p: np.ndarray, q: np.ndarray) -> float:
    """Geodesic angle between two rotations, rad."""
    d = abs(float(np.dot(p, q)) / (np.linalg.norm(p) * np.linalg.norm(q)))
    return 2.0 * math.acos(min(1.0, d))


def approach_axis(pose: np.ndarray) -> np.ndarray:
    """The gripper's +z (approach direction) in the parent frame."""
    return quat_to_mat(pose[3:])[:, 2]


def back_off(pose: np.ndarray, distance: float) -> np.ndarray:
    """The pose moved ``distance`` back along its own approach axis (the pre-grasp waypoint)."""
    out = np.array(pose, dtype=np.float64)
    out[:3] = out[:3] - distance * approach_axis(out)
    return out
