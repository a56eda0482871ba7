"""Unit quaternions, scalar first: ``q = (qw, qx, qy, qz)``.

This is the only quaternion order in shapegrasp (the same as MuJoCo's). Where data crosses to a
library that uses ``(x, y, z, w)`` (scipy), convert with :func:`wxyz_to_xyzw` / :func:`xyzw_to_wxyz`.

Every function accepts any number of leading batch dimensions ``...`` and keeps them.
Rotation of a vector ``v`` by ``q`` is ``q ⊗ (0, v) ⊗ q*``; the matching rotation matrix is
``R(q)`` with ``R(q) v`` equal to that rotation.
"""

from __future__ import annotations

import math

import torch
from jaxtyping import Float
from torch import Tensor

__all__ = [
    "normalize",
    "multiply",
    "conjugate",
    "inverse",
    "rotate",
    "to_rotmat",
    "from_rotmat",
    "from_axis_angle",
    "to_axis_angle",
    "random_unit",
    "geodesic_angle",
    "identity",
    "canonical",
    "wxyz_to_xyzw",
    "xyzw_to_wxyz",
]


def identity(*batch: int, dtype=torch.float32, device=None) -> Float[Tensor, "... 4"]:
    """Identity rotations of shape ``(*batch, 4)``."""
    q = torch.zeros(*batch, 4, dtype=dtype, device=device)
    q[..., 0] = 1.0
    return q


def normalize(q: Float[Tensor, "... 4"], eps: float = 1e-12) -> Float[Tensor, "... 4"]:
    """Scale ``q (...x4)`` to unit norm."""
    return q / q.norm(dim=-1, keepdim=True).clamp_min(eps)


def canonical(q: Float[Tensor, "... 4"]) -> Float[Tensor, "... 4"]:
    """The representative of ``±q`` with ``qw >= 0`` (q and -q are the same rotation)."""
    sign = torch.where(q[..., :1] < 0, -1.0, 1.0).to(q.dtype)
    return q * sign


def conjugate(q: Float[Tensor, "... 4"]) -> Float[Tensor, "... 4"]:
    """``q* = (w, -x, -y, -z)``: the inverse rotation of a unit quaternion."""
    return torch.cat([q[..., :1], -q[..., 1:]], dim=-1)


def inverse(q: Float[Tensor, "... 4"]) -> Float[Tensor, "... 4"]:
    """Inverse of a (not necessarily unit) quaternion."""
    return conjugate(q) / (q * q).sum(dim=-1, keepdim=True)


def multiply(p: Float[Tensor, "... 4"], q: Float[Tensor, "... 4"]) -> Float[Tensor, "... 4"]:
    """Hamilton product ``p ⊗ q``: rotate by ``q`` first, then by ``p``. Broadcasts."""
    pw, px, py, pz = p.unbind(-1)
    qw, qx, qy, qz = q.unbind(-1)
    return torch.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        dim=-1,
    )


def rotate(q: Float[Tensor, "... 4"], v: Float[Tensor, "... 3"]) -> Float[Tensor, "... 3"]:
    """Rotate vectors ``v (...x3)`` by unit quaternions ``q (...x4)``. Broadcasts."""
    w = q[..., :1]
    u = q[..., 1:]
    # v' = v + 2 w (u x v) + 2 u x (u x v)
    uv = torch.linalg.cross(u, v)
    uuv = torch.linalg.cross(u, uv)
    return v + 2.0 * (w * uv + uuv)


def to_rotmat(q: Float[Tensor, "... 4"]) -> Float[Tensor, "... 3 3"]:
    """Rotation matrices ``R (...x3x3)`` of unit quaternions ``q (...x4)``."""
    w, x, y, z = q.unbind(-1)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    rows = [
        1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
        2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
        2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(*q.shape[:-1], 3, 3)


def from_rotmat(R: Float[Tensor, "... 3 3"]) -> Float[Tensor, "... 4"]:
    """Unit quaternions (``qw >= 0``) of rotation matrices ``R (...x3x3)``.

    Uses the numerically stable branch per element (largest diagonal term), so it is accurate for
    angles near π as well.
    """
    batch = R.shape[:-2]
    m = R.reshape(-1, 3, 3)
    m00, m11, m22 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    trace = m00 + m11 + m22
    # Four candidate quaternions (each scaled by 4 * its largest component), pick the best per row.
    cand = torch.stack(
        [
            torch.stack([1 + trace, m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]], -1),
            torch.stack([m[:, 2, 1] - m[:, 1, 2], 1 + m00 - m11 - m22, m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0]], -1),
            torch.stack([m[:, 0, 2] - m[:, 2, 0], m[:, 0, 1] + m[:, 1, 0], 1 - m00 + m11 - m22, m[:, 1, 2] + m[:, 2, 1]], -1),
            torch.stack([m[:, 1, 0] - m[:, 0, 1], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1], 1 - m00 - m11 + m22], -1),
        ],
        dim=1,
    )  # (B, 4 candidates, 4)
    choice = torch.stack([trace, m00, m11, m22], dim=-1).argmax(dim=-1)  # (B,)
    q = cand[torch.arange(m.shape[0], device=R.device), choice]  # (B, 4)
    return canonical(normalize(q)).reshape(*batch, 4)


def from_axis_angle(axis: Float[Tensor, "... 3"], angle: Float[Tensor, "..."]) -> Float[Tensor, "... 4"]:
    """Rotation by ``angle`` (radians) about ``axis (...x3)`` (normalised here)."""
    axis = axis / axis.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    half = 0.5 * angle.unsqueeze(-1)
    return torch.cat([torch.cos(half), torch.sin(half) * axis], dim=-1)


def to_axis_angle(q: Float[Tensor, "... 4"]) -> tuple[Float[Tensor, "... 3"], Float[Tensor, "..."]]:
    """Axis (unit, arbitrary for the identity) and angle in ``[0, π]`` of unit quaternions."""
    q = canonical(normalize(q))
    s = q[..., 1:].norm(dim=-1)
    angle = 2.0 * torch.atan2(s, q[..., 0])
    fallback = torch.zeros_like(q[..., 1:])
    fallback[..., 0] = 1.0
    axis = torch.where((s > 1e-12).unsqueeze(-1), q[..., 1:] / s.clamp_min(1e-12).unsqueeze(-1), fallback)
    return axis, angle


def random_unit(
    *batch: int, generator: torch.Generator | None = None, dtype=torch.float32, device=None
) -> Float[Tensor, "... 4"]:
    """Uniformly distributed rotations (Shoemake's method), shape ``(*batch, 4)``."""
    u = torch.rand(*batch, 3, generator=generator, dtype=dtype, device=device)
    u1, u2, u3 = u.unbind(-1)
    a, b = torch.sqrt(1 - u1), torch.sqrt(u1)
    t2, t3 = 2 * math.pi * u2, 2 * math.pi * u3
    return torch.stack([b * torch.cos(t3), a * torch.sin(t2), a * torch.cos(t2), b * torch.sin(t3)], dim=-1)


def geodesic_angle(p: Float[Tensor, "... 4"], q: Float[Tensor, "... 4"]) -> Float[Tensor, "..."]:
    """Angle in ``[0, π]`` of the rotation taking ``q`` to ``p`` (sign of either is irrelevant)."""
    r = multiply(conjugate(normalize(q)), normalize(p))
    # atan2 of the relative rotation stays accurate near 0 and π, unlike acos of a dot product.
    return 2.0 * torch.atan2(r[..., 1:].norm(dim=-1), r[..., 0].abs())


def wxyz_to_xyzw(q: Float[Tensor, "... 4"]) -> Float[Tensor, "... 4"]:
    """Reorder to scipy's ``(x, y, z, w)``."""
    return torch.cat([q[..., 1:], q[..., :1]], dim=-1)


def xyzw_to_wxyz(q: Float[Tensor, "... 4"]) -> Float[Tensor, "... 4"]:
    """Reorder from scipy's ``(x, y, z, w)``."""
    return torch.cat([q[..., 3:], q[..., :3]], dim=-1)
