"""Initial pose sets for the planners (thesis §4.4.1, Figure 4.3).

* Fibonacci: approach directions from a Fibonacci lattice on the quarter sphere above the table
  that faces the robot, plus a few top-down poses (Table 4.1 adds six).
* Gaussian mixture: poses drawn around user-given means.

All poses are gripper flange poses ``T_obj_grip`` (``(..., 7)``, wxyz) such that the gripper's +z
(approach) axis points at the target centre and its tool centre point (TCP) sits at ``radius`` from
that centre.
"""

from __future__ import annotations

import math

import torch
from jaxtyping import Float
from torch import Tensor

from shapegrasp.geometry import quaternion as quat

GOLDEN_RATIO = (1.0 + math.sqrt(5.0)) / 2.0

__all__ = [
    "fibonacci_sphere",
    "fibonacci_quarter_sphere",
    "look_at_rotation",
    "heuristic_means",
    "approach_poses",
    "top_down_poses",
    "fibonacci_init",
    "gaussian_mixture_init",
    "surface_init",
]


def fibonacci_sphere(n: int, dtype=torch.float32, device=None) -> Float[Tensor, "n 3"]:
    """``n`` near-uniform unit vectors on the whole sphere (spherical Fibonacci lattice)."""
    i = torch.arange(n, dtype=torch.float64, device=device)
    z = 1.0 - 2.0 * (i + 0.5) / n
    phi = 2.0 * math.pi * torch.frac(i / GOLDEN_RATIO)
    r = torch.sqrt((1.0 - z * z).clamp_min(0.0))
    return torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], dim=-1).to(dtype)


def fibonacci_quarter_sphere(
    n: int,
    facing: Float[Tensor, "3"] | tuple[float, float, float] = (-1.0, 0.0, 0.0),
    min_elevation: float = 0.0,
    dtype=torch.float32,
    device=None,
) -> Float[Tensor, "n 3"]:
    """``n`` area-uniform unit vectors on the upper half of the hemisphere that faces ``facing``.

    The region is ``z >= sin(min_elevation)`` and ``dot(p, facing_xy) >= 0``: the quarter of the
    sphere above the table on the robot's side (Figure 4.3b). Uniform in ``z`` is uniform in area
    on a sphere, so the lattice is a Fibonacci spiral over ``z`` and a half-turn of azimuth.
    """
    f = torch.as_tensor(facing, dtype=torch.float64, device=device)
    azimuth0 = math.atan2(float(f[1]), float(f[0]))
    i = torch.arange(n, dtype=torch.float64, device=device)
    z_lo = math.sin(min_elevation)
    z = z_lo + (1.0 - z_lo) * (i + 0.5) / n
    phi = azimuth0 - 0.5 * math.pi + math.pi * torch.frac(i / GOLDEN_RATIO)
    r = torch.sqrt((1.0 - z * z).clamp_min(0.0))
    return torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], dim=-1).to(dtype)


def look_at_rotation(approach: Float[Tensor, "... 3"], roll: Float[Tensor, "..."] | None = None) -> Float[Tensor, "... 4"]:
    """Rotations whose +z axis is ``approach`` (normalised) and whose +y axis is horizontal.

    ``roll`` (radians) then turns the frame about its own z axis. For a vertical approach, where
    "horizontal" is ambiguous, +y is world +y.
    """
    z = approach / approach.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    up = torch.zeros_like(z)
    up[..., 2] = 1.0
    y = torch.linalg.cross(up, z)
    y_norm = y.norm(dim=-1, keepdim=True)
    fallback = torch.zeros_like(z)
    fallback[..., 1] = 1.0
    y = torch.where(y_norm > 1e-6, y / y_norm.clamp_min(1e-12), fallback)
    x = torch.linalg.cross(y, z)
    R = torch.stack([x, y, z], dim=-1)  # columns are the frame's axes
    q = quat.from_rotmat(R)
    if roll is not None:
        zaxis = torch.zeros_like(z)
        zaxis[..., 2] = 1.0
        q = quat.multiply(q, quat.from_axis_angle(zaxis, roll))
    return q


def approach_poses(
    directions: Float[Tensor, "n 3"],
    center: Float[Tensor, "3"],
    radius: float,
    tcp_offset: float,
    roll: Float[Tensor, " n"] | None = None,
) -> Float[Tensor, "n 7"]:
    """Flange poses on a sphere around ``center``, approaching it.

    Args:
        directions: unit vectors from the centre towards each start position ``(n, 3)``.
        center: target point, e.g. the object's centre of mass ``(3,)``.
        radius: distance from the centre to the TCP (metres).
        tcp_offset: distance from the flange to the TCP along +z (metres).
        roll: rotation about the approach axis (radians), ``(n,)``.
    """
    q = look_at_rotation(-directions, roll)
    t = center + directions * (radius + tcp_offset)
    return torch.cat([t, q], dim=-1)


def top_down_poses(k: int, center: Float[Tensor, "3"], radius: float, tcp_offset: float, dtype=torch.float32) -> Float[Tensor, "k 7"]:
    """``k`` poses straight above ``center`` approaching downwards, yaws spread over 180°."""
    dirs = torch.zeros(k, 3, dtype=dtype, device=center.device)
    dirs[:, 2] = 1.0
    roll = torch.arange(k, dtype=dtype, device=center.device) * (math.pi / max(k, 1))
    return approach_poses(dirs, center, radius, tcp_offset, roll)


def fibonacci_init(
    n: int,
    center: Float[Tensor, "3"],
    radius: float,
    tcp_offset: float,
    n_top_down: int = 6,
    facing: tuple[float, float, float] = (-1.0, 0.0, 0.0),
    min_elevation: float = math.radians(10.0),
) -> Float[Tensor, "n 7"]:
    """The default initial set: ``n - n_top_down`` Fibonacci quarter-sphere poses + top-down poses.

    The roll about each approach axis alternates between 0 and 90° so that both the horizontal and
    the vertical closing directions are tried from every side.
    """
    n_fib = max(n - n_top_down, 0)
    dirs = fibonacci_quarter_sphere(n_fib, facing, min_elevation, dtype=center.dtype, device=center.device)
    roll = (torch.arange(n_fib, device=center.device) % 2).to(center.dtype) * (0.5 * math.pi)
    poses = [approach_poses(dirs, center, radius, tcp_offset, roll)]
    if n_top_down > 0:
        poses.append(top_down_poses(min(n_top_down, n), center, radius, tcp_offset, dtype=center.dtype))
    return torch.cat(poses, dim=0)[:n]


def heuristic_means(
    center: Float[Tensor, "3"],
    radius: float,
    facing: tuple[float, float, float] = (-1.0, 0.0, 0.0),
    points: Float[Tensor, "N 3"] | None = None,
    elevation: float = math.radians(30.0),
) -> Float[Tensor, "4 7"]:
    """The four heuristic Gaussian means of Figure 4.3a, as TCP poses ``radius`` from ``center``
    approaching it: two from straight above, closing across the object's narrow horizontal axis
    (the minor principal axis of ``points`` in x-y; world y without points) and across its long
    one, and two from the robot's side (``facing``, ``elevation`` above the horizontal), closing
    horizontally and vertically."""
    dt, dev = center.dtype, center.device
    minor = torch.tensor([0.0, 1.0], dtype=dt, device=dev)
    if points is not None and len(points) >= 3:
        xy = points[:, :2].to(dt) - points[:, :2].to(dt).mean(0)
        _, vecs = torch.linalg.eigh(xy.T @ xy)
        minor = vecs[:, 0]
    down = torch.tensor([[0.0, 0.0, 1.0]], dtype=dt, device=dev)
    ang = math.atan2(float(minor[1]), float(minor[0])) - 0.5 * math.pi
    want = torch.cat([minor, minor.new_zeros(1)])
    rolls = []
    for a in (ang, -ang):  # the roll that puts the closing axis (+y) on the minor axis
        q = approach_poses(down, center, radius, 0.0, torch.tensor([a], dtype=dt, device=dev))[0, 3:]
        rolls.append((abs(float(quat.rotate(q, torch.tensor([0.0, 1.0, 0.0], dtype=dt, device=dev)) @ want)), a))
    a = max(rolls)[1]
    f = torch.tensor(facing, dtype=dt, device=dev)
    f = f / f[:2].norm().clamp_min(1e-12)
    side = torch.stack([math.cos(elevation) * f[0], math.cos(elevation) * f[1], torch.tensor(math.sin(elevation), dtype=dt, device=dev)])
    dirs = torch.cat([down, down, side[None], side[None]])
    roll = torch.tensor([a, a + 0.5 * math.pi, 0.0, 0.5 * math.pi], dtype=dt, device=dev)
    return approach_poses(dirs, center, radius, 0.0, roll)


def gaussian_mixture_init(
    n: int,
    means: Float[Tensor, "M 7"],
    std_translation: float = 0.02,
    std_rotation: float = math.radians(15.0),
    generator: torch.Generator | None = None,
) -> Float[Tensor, "n 7"]:
    """``n`` poses drawn from an equal-weight mixture of Gaussians around ``means`` (Figure 4.3a).

    Translations get isotropic noise of ``std_translation`` metres; rotations are perturbed by a
    random axis and a normally distributed angle of ``std_rotation`` radians.
    """
    M = means.shape[0]
    comp = torch.arange(n, device=means.device) % M  # equal share per component, deterministic
    mu = means[comp]  # (n, 7)
    dt = torch.randn(n, 3, generator=generator, dtype=means.dtype, device=means.device) * std_translation
    axis = torch.randn(n, 3, generator=generator, dtype=means.dtype, device=means.device)
    angle = torch.randn(n, generator=generator, dtype=means.dtype, device=means.device) * std_rotation
    dq = quat.from_axis_angle(axis, angle)
    q = quat.normalize(quat.multiply(quat.normalize(mu[:, 3:]), dq))
    return torch.cat([mu[:, :3] + dt, q], dim=-1)


def surface_init(
    points: Float[Tensor, "N 3"],
    normals: Float[Tensor, "N 3"],
    n: int,
    start: int = 0,
    max_tilt: float = 0.85,
    inset: float = 0.003,
) -> Float[Tensor, "n 7"]:
    """``n`` TCP poses anchored on the object's surface: a hand straddling the surface there.

    Anchors are farthest-point samples (from ``points[start]``) of the points whose normal is at
    most ``max_tilt`` (cos) from horizontal-or-below upright, i.e. walls, rims, handles and sides
    rather than tops. At an anchor with normal ``n`` the closing axis (+y) is ``±n`` (alternating,
    for hands whose two sides differ), the approach (+z) is straight down made perpendicular to
    it, and the TCP sits ``inset`` metres inside the surface: one finger on the seen side, one
    behind it — the rim of a bowl, the handle of a mug, the side of a marker lying down. Fewer
    than ``n`` usable points give fewer poses.
    """
    ok = normals[:, 2].abs() < max_tilt
    idx_ok = ok.nonzero().squeeze(-1)
    if idx_ok.numel() == 0 or n <= 0:
        return torch.zeros(0, 7, dtype=points.dtype, device=points.device)
    from shapegrasp.geometry.cloud import farthest_point_indices

    cand = points[idx_ok]
    first = int((idx_ok == start).nonzero().squeeze(-1)[0]) if bool((idx_ok == start).any()) else 0
    pick = torch.as_tensor(farthest_point_indices(cand.detach().cpu().double().numpy(), n, first), device=points.device)
    a, nrm = cand[pick], normals[idx_ok][pick]  # (k, 3)
    sign = torch.where(torch.arange(len(pick), device=points.device) % 2 == 0, 1.0, -1.0).to(points.dtype)
    y = nrm * sign[:, None]
    down = torch.zeros_like(y)
    down[:, 2] = -1.0
    z = down - (down * y).sum(-1, keepdim=True) * y
    z = z / z.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    x = torch.linalg.cross(y, z)
    R = torch.stack([x, y, z], dim=-1)  # columns x, y, z
    q = quat.from_rotmat(R)
    return torch.cat([a - inset * nrm, q], dim=-1)
