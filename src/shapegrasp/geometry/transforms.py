"""Rigid transforms of batched clouds, for torch tensors and numpy arrays alike.

A pose is ``θ = (x, y, z, qw, qx, qy, qz)`` (translation in metres, unit quaternion scalar-first),
stored as ``(..., 7)`` arrays. A pose named ``T_a_b`` maps points from frame ``b`` into frame
``a``: ``p_a = R(q) p_b + t``. Every function answers in the array type it is given (see
:mod:`shapegrasp.geometry.quaternion`).
"""

from __future__ import annotations

import numpy as np
import torch
from jaxtyping import Float
from torch import Tensor

from shapegrasp.geometry import _backend as B
from shapegrasp.geometry import quaternion as quat

__all__ = [
    "make_pose",
    "identity_pose",
    "pose_to_matrix",
    "matrix_to_pose",
    "invert_pose",
    "compose_poses",
    "transform_points",
    "inverse_transform_points",
    "translate_along_local",
    "approach_axis",
    "back_off",
]

Array = Tensor | np.ndarray


def make_pose(t: Float[Tensor, "... 3"], q: Float[Tensor, "... 4"]) -> Float[Tensor, "... 7"]:
    """Pack a translation and a quaternion into a pose."""
    if B.is_np(t):
        batch = np.broadcast_shapes(t.shape[:-1], q.shape[:-1])
        return np.concatenate([np.broadcast_to(t, (*batch, 3)), np.broadcast_to(q, (*batch, 4))], axis=-1)
    batch = torch.broadcast_shapes(t.shape[:-1], q.shape[:-1])
    return torch.cat([t.expand(*batch, 3), q.expand(*batch, 4)], dim=-1)


def identity_pose(*batch: int, dtype=torch.float32, device=None) -> Float[Tensor, "... 7"]:
    """Identity poses of shape ``(*batch, 7)``."""
    return torch.cat([torch.zeros(*batch, 3, dtype=dtype, device=device), quat.identity(*batch, dtype=dtype, device=device)], dim=-1)


def pose_to_matrix(pose: Array) -> Array:
    """Homogeneous 4x4 matrices of poses."""
    T = B.eye4(pose.shape[:-1], like=pose)
    T[..., :3, :3] = quat.to_rotmat(pose[..., 3:])
    T[..., :3, 3] = pose[..., :3]
    return T


def matrix_to_pose(T: Array) -> Array:
    """Poses (``qw >= 0``) of homogeneous 4x4 matrices (the rotation block must be orthonormal)."""
    return B.cat([T[..., :3, 3], quat.from_rotmat(T[..., :3, :3])])


def invert_pose(pose: Array) -> Array:
    """``T_b_a`` from ``T_a_b``."""
    q_inv = quat.conjugate(pose[..., 3:])
    t_inv = -quat.rotate(q_inv, pose[..., :3])
    return B.cat([t_inv, q_inv])


def compose_poses(T_a_b: Array, T_b_c: Array) -> Array:
    """``T_a_c = T_a_b ∘ T_b_c``. Broadcasts."""
    q = quat.multiply(T_a_b[..., 3:], T_b_c[..., 3:])
    t = quat.rotate(T_a_b[..., 3:], T_b_c[..., :3]) + T_a_b[..., :3]
    return B.cat([t, q])


def transform_points(T_a_b: Array, points_b: Array) -> Array:
    """Map points from frame b to frame a.

    Args:
        T_a_b: poses ``(*B, 7)``.
        points_b: clouds ``(*B, N, 3)`` or one shared cloud ``(N, 3)``.

    Returns:
        ``(*B, N, 3)`` points in frame a.
    """
    R = quat.to_rotmat(T_a_b[..., 3:])  # (*B, 3, 3)
    t = T_a_b[..., None, :3]  # (*B, 1, 3)
    return points_b @ B.swap_last(R) + t


def inverse_transform_points(T_a_b: Array, points_a: Array) -> Array:
    """Map points from frame a to frame b, given ``T_a_b`` (``p_b = Rᵀ (p_a - t)``)."""
    R = quat.to_rotmat(T_a_b[..., 3:])  # (*B, 3, 3)
    return (points_a - T_a_b[..., None, :3]) @ R


def translate_along_local(pose: Array, offset_local: Array) -> Array:
    """Move a pose by ``offset_local`` expressed in its own frame (e.g. back along its approach axis)."""
    if B.is_np(pose):
        offset = np.broadcast_to(np.asarray(offset_local, dtype=pose.dtype), pose[..., :3].shape)
    else:
        offset = offset_local.expand_as(pose[..., :3])
    t = pose[..., :3] + quat.rotate(pose[..., 3:], offset)
    return B.cat([t, pose[..., 3:]])


def approach_axis(pose: Array) -> Array:
    """The gripper's +z (its approach direction) in the pose's parent frame, ``(..., 3)``."""
    return quat.to_rotmat(pose[..., 3:])[..., :, 2]


def back_off(pose: Array, distance: float) -> Array:
    """The pose moved ``distance`` back along its own approach axis (the pre-grasp waypoint)."""
    return B.cat([pose[..., :3] - distance * approach_axis(pose), pose[..., 3:]])
