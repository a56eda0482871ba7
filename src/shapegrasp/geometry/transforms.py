"""Rigid transforms of batched clouds.

A pose is ``θ = (x, y, z, qw, qx, qy, qz)`` (translation in metres, unit quaternion scalar-first),
stored as ``(..., 7)`` tensors. A pose named ``T_a_b`` maps points from frame ``b`` into frame
``a``: ``p_a = R(q) p_b + t``.
"""

from __future__ import annotations

import torch
from jaxtyping import Float
from torch import Tensor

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
]


def make_pose(t: Float[Tensor, "... 3"], q: Float[Tensor, "... 4"]) -> Float[Tensor, "... 7"]:
    """Pack a translation and a quaternion into a pose."""
    batch = torch.broadcast_shapes(t.shape[:-1], q.shape[:-1])
    return torch.cat([t.expand(*batch, 3), q.expand(*batch, 4)], dim=-1)


def identity_pose(*batch: int, dtype=torch.float32, device=None) -> Float[Tensor, "... 7"]:
    """Identity poses of shape ``(*batch, 7)``."""
    return torch.cat(
        [torch.zeros(*batch, 3, dtype=dtype, device=device), quat.identity(*batch, dtype=dtype, device=device)], dim=-1
    )


def pose_to_matrix(pose: Float[Tensor, "... 7"]) -> Float[Tensor, "... 4 4"]:
    """Homogeneous 4x4 matrices of poses."""
    batch = pose.shape[:-1]
    T = torch.zeros(*batch, 4, 4, dtype=pose.dtype, device=pose.device)
    T[..., :3, :3] = quat.to_rotmat(pose[..., 3:])
    T[..., :3, 3] = pose[..., :3]
    T[..., 3, 3] = 1.0
    return T


def matrix_to_pose(T: Float[Tensor, "... 4 4"]) -> Float[Tensor, "... 7"]:
    """Poses (``qw >= 0``) of homogeneous 4x4 matrices (the rotation block must be orthonormal)."""
    return torch.cat([T[..., :3, 3], quat.from_rotmat(T[..., :3, :3])], dim=-1)


def invert_pose(pose: Float[Tensor, "... 7"]) -> Float[Tensor, "... 7"]:
    """``T_b_a`` from ``T_a_b``."""
    q_inv = quat.conjugate(pose[..., 3:])
    t_inv = -quat.rotate(q_inv, pose[..., :3])
    return torch.cat([t_inv, q_inv], dim=-1)


def compose_poses(T_a_b: Float[Tensor, "... 7"], T_b_c: Float[Tensor, "... 7"]) -> Float[Tensor, "... 7"]:
    """``T_a_c = T_a_b ∘ T_b_c``. Broadcasts."""
    q = quat.multiply(T_a_b[..., 3:], T_b_c[..., 3:])
    t = quat.rotate(T_a_b[..., 3:], T_b_c[..., :3]) + T_a_b[..., :3]
    return torch.cat([t, q], dim=-1)


def transform_points(T_a_b: Float[Tensor, "*B 7"], points_b: Float[Tensor, "*B N 3"]) -> Float[Tensor, "*B N 3"]:
    """Map points from frame b to frame a.

    Args:
        T_a_b: poses ``(*B, 7)``.
        points_b: clouds ``(*B, N, 3)`` or one shared cloud ``(N, 3)``.

    Returns:
        ``(*B, N, 3)`` points in frame a.
    """
    R = quat.to_rotmat(T_a_b[..., 3:])  # (*B, 3, 3)
    t = T_a_b[..., None, :3]  # (*B, 1, 3)
    return points_b @ R.transpose(-1, -2) + t


def inverse_transform_points(
    T_a_b: Float[Tensor, "*B 7"], points_a: Float[Tensor, "*B N 3"]
) -> Float[Tensor, "*B N 3"]:
    """Map points from frame a to frame b, given ``T_a_b`` (``p_b = Rᵀ (p_a - t)``)."""
    R = quat.to_rotmat(T_a_b[..., 3:])  # (*B, 3, 3)
    return (points_a - T_a_b[..., None, :3]) @ R


def translate_along_local(pose: Float[Tensor, "... 7"], offset_local: Float[Tensor, "... 3"]) -> Float[Tensor, "... 7"]:
    """Move a pose by ``offset_local`` expressed in its own frame (e.g. back along its approach axis)."""
    t = pose[..., :3] + quat.rotate(pose[..., 3:], offset_local.expand_as(pose[..., :3]))
    return torch.cat([t, pose[..., 3:]], dim=-1)
