"""Unit quaternions, scalar first: ``q = (qw, qx, qy, qz)``.

This is the only quaternion order in shapegrasp (the same as MuJoCo's). Where data crosses to a
library that uses ``(x, y, z, w)`` (scipy), convert with :func:`wxyz_to_xyzw` / :func:`xyzw_to_wxyz`.

One kernel for both array libraries: every function takes torch tensors or numpy arrays and
returns the same kind (the planners run on torch, the simulator and the file formats on numpy;
nothing is written twice). Every function accepts any number of leading batch dimensions ``...``
and keeps them. Rotation of a vector ``v`` by ``q`` is ``q ⊗ (0, v) ⊗ q*``; the matching rotation
matrix is ``R(q)`` with ``R(q) v`` equal to that rotation.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from jaxtyping import Float
from torch import Tensor

from shapegrasp.geometry import _backend as B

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
    "yaw",
    "wxyz_to_xyzw",
    "xyzw_to_wxyz",
]

Array = Tensor | np.ndarray


def identity(*batch: int, dtype=torch.float32, device=None) -> Float[Tensor, "... 4"]:
    """Identity rotations of shape ``(*batch, 4)`` (a tensor; ``numpy.array([1, 0, 0, 0])`` for numpy)."""
    q = torch.zeros(*batch, 4, dtype=dtype, device=device)
    q[..., 0] = 1.0
    return q


def yaw(angle: float) -> np.ndarray:
    """Rotation by ``angle`` (rad) about z, ``(4,)`` float64."""
    return np.array([math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)])


def normalize(q: Array, eps: float = 1e-12) -> Array:
    """Scale ``q (...x4)`` to unit norm."""
    return q / B.clamp_min(B.norm(q, keepdim=True), eps)


def canonical(q: Array) -> Array:
    """The representative of ``±q`` with ``qw >= 0`` (q and -q are the same rotation)."""
    return q * B.where(q[..., :1] < 0, -1.0, 1.0, like=q)


def conjugate(q: Array) -> Array:
    """``q* = (w, -x, -y, -z)``: the inverse rotation of a unit quaternion."""
    return B.cat([q[..., :1], -q[..., 1:]])


def inverse(q: Array) -> Array:
    """Inverse of a (not necessarily unit) quaternion."""
    return conjugate(q) / B.sum_last(q * q, keepdim=True)


def multiply(p: Array, q: Array) -> Array:
    """Hamilton product ``p ⊗ q``: rotate by ``q`` first, then by ``p``. Broadcasts."""
    pw, px, py, pz = B.unbind(p)
    qw, qx, qy, qz = B.unbind(q)
    return B.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ]
    )


def rotate(q: Array, v: Array) -> Array:
    """Rotate vectors ``v (...x3)`` by unit quaternions ``q (...x4)``. Broadcasts."""
    w = q[..., :1]
    u = q[..., 1:]
    if isinstance(u, np.ndarray):
        u, v = np.broadcast_arrays(u, v)
    # v' = v + 2 w (u x v) + 2 u x (u x v)
    uv = B.cross(u, v)
    uuv = B.cross(u, uv)
    return v + 2.0 * (w * uv + uuv)


def _rotmat_formula(q: Array) -> Array:
    """``R(q)`` entry by entry (``...x3x3``): the one statement of the formula."""
    w, x, y, z = B.unbind(q)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    rows = [
        1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
        2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
        2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
    ]  # fmt: skip
    return B.stack(rows).reshape(*q.shape[:-1], 3, 3)


_EYE9 = np.eye(3).reshape(9)


def _outer_to_rotmat() -> np.ndarray:
    """``(16, 9)``: the entries of ``R(q) − I`` as linear combinations of the products ``q_a q_b``
    (flattened ``4 a + b``, ``a ≤ b``), read off :func:`_rotmat_formula`, a quadratic form in
    ``q``: ``f(e_a)`` gives the square terms, ``f(e_a + e_b) − f(e_a) − f(e_b)`` the cross terms."""
    f = lambda v: _rotmat_formula(v).reshape(9) - _EYE9  # noqa: E731
    E = np.eye(4)
    C = np.zeros((16, 9))
    for a in range(4):
        C[5 * a] = f(E[a])
        for b in range(a + 1, 4):
            C[4 * a + b] = f(E[a] + E[b]) - f(E[a]) - f(E[b])
    return C


_OUTER_TO_ROTMAT = _outer_to_rotmat()
_TORCH_CONSTS: dict = {}  # (dtype, device) -> the identity and the coefficients as tensors


def _torch_consts(dtype, device) -> tuple[Tensor, Tensor]:
    key = (dtype, device)
    if key not in _TORCH_CONSTS:
        _TORCH_CONSTS[key] = (
            torch.as_tensor(_EYE9, dtype=dtype, device=device),
            torch.as_tensor(_OUTER_TO_ROTMAT, dtype=dtype, device=device),
        )
    return _TORCH_CONSTS[key]


def to_rotmat(q: Array) -> Array:
    """Rotation matrices ``R (...x3x3)`` of unit quaternions ``q (...x4)``.

    For torch tensors the nine entries come from one matrix product of the 16 products
    ``q_a q_b`` with the formula's coefficients: a couple of operations instead of some 25
    small ones, which dominate the cost for the few hundred particles of a plan on the CPU."""
    if not B.is_np(q) and q.dtype in (torch.float32, torch.float64):
        eye, C = _torch_consts(q.dtype, q.device)
        qq = (q[..., :, None] * q[..., None, :]).reshape(-1, 16)
        return torch.addmm(eye, qq, C).reshape(*q.shape[:-1], 3, 3)
    return _rotmat_formula(q)


def from_rotmat(R: Array) -> Array:
    """Unit quaternions (``qw >= 0``) of rotation matrices ``R (...x3x3)``.

    Uses the numerically stable branch per element (largest diagonal term), so it is accurate for
    angles near π as well.
    """
    batch = R.shape[:-2]
    m = R.reshape(-1, 3, 3)
    m00, m11, m22 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    trace = m00 + m11 + m22
    # Four candidate quaternions (each scaled by 4 * its largest component), pick the best per row.
    cand = B.stack(
        [
            B.stack([1 + trace, m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]]),
            B.stack([m[:, 2, 1] - m[:, 1, 2], 1 + m00 - m11 - m22, m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0]]),
            B.stack([m[:, 0, 2] - m[:, 2, 0], m[:, 0, 1] + m[:, 1, 0], 1 - m00 + m11 - m22, m[:, 1, 2] + m[:, 2, 1]]),
            B.stack([m[:, 1, 0] - m[:, 0, 1], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1], 1 - m00 - m11 + m22]),
        ],
        axis=1,
    )  # (B, 4 candidates, 4)
    choice = B.stack([trace, m00, m11, m22]).argmax(-1)  # (B,)
    q = cand[B.arange(m.shape[0], like=R), choice]  # (B, 4)
    return canonical(normalize(q)).reshape(*batch, 4)


def from_axis_angle(axis: Array, angle: Array) -> Array:
    """Rotation by ``angle`` (radians) about ``axis (...x3)`` (normalised here)."""
    axis = axis / B.clamp_min(B.norm(axis, keepdim=True), 1e-12)
    half = 0.5 * angle[..., None]
    return B.cat([B.cos(half), B.sin(half) * axis])


def to_axis_angle(q: Array) -> tuple[Array, Array]:
    """Axis (unit, arbitrary for the identity) and angle in ``[0, π]`` of unit quaternions."""
    q = canonical(normalize(q))
    s = B.norm(q[..., 1:])
    angle = 2.0 * B.atan2(s, q[..., 0])
    fallback = B.zeros_like(q[..., 1:])
    fallback[..., 0] = 1.0
    axis = B.where((s > 1e-12)[..., None], q[..., 1:] / B.clamp_min(s, 1e-12)[..., None], fallback)
    return axis, angle


def random_unit(*batch: int, generator: torch.Generator | None = None, dtype=torch.float32, device=None) -> Float[Tensor, "... 4"]:
    """Uniformly distributed rotations (Shoemake's method), shape ``(*batch, 4)``."""
    u = torch.rand(*batch, 3, generator=generator, dtype=dtype, device=device)
    u1, u2, u3 = u.unbind(-1)
    a, b = torch.sqrt(1 - u1), torch.sqrt(u1)
    t2, t3 = 2 * math.pi * u2, 2 * math.pi * u3
    return torch.stack([b * torch.cos(t3), a * torch.sin(t2), a * torch.cos(t2), b * torch.sin(t3)], dim=-1)


def geodesic_angle(p: Array, q: Array) -> Array:
    """Angle in ``[0, π]`` of the rotation taking ``q`` to ``p`` (sign of either is irrelevant)."""
    r = multiply(conjugate(normalize(q)), normalize(p))
    # atan2 of the relative rotation stays accurate near 0 and π, unlike acos of a dot product.
    return 2.0 * B.atan2(B.norm(r[..., 1:]), abs(r[..., 0]))


def wxyz_to_xyzw(q: Array) -> Array:
    """Reorder to scipy's ``(x, y, z, w)``."""
    return B.cat([q[..., 1:], q[..., :1]])


def xyzw_to_wxyz(q: Array) -> Array:
    """Reorder from scipy's ``(x, y, z, w)``."""
    return B.cat([q[..., 3:], q[..., :3]])
