"""Procedural household objects: the corpus the planners are judged on (SPEC "Objects and splits").

Every object is generated from a seed by the builder of its category, in its rest frame (z up,
resting on z = 0). A builder returns *solids*: watertight meshes that are either convex by
construction (boxes, cylinders, frusta, the rings of a handle, each kept as an exact convex piece)
or not (the walls of cups, mugs, bowls, plates, pitchers and pans), which go through CoACD once and
are cached (:func:`shapegrasp.data.objects.coacd_pieces`). The object's surface is the union of its
solids, a watertight mesh (manifold3d, through trimesh's boolean union).

Names are ``household/<category>_<NN>`` with ``NN`` in ``00 .. 19``. The splits are fixed by the
index within each category, for every category alike:

* ``household-train``: 00–11 (12 per category),
* ``household-val``: 12–15 (4 per category),
* ``household-test``: 16–19 (4 per category) — never used for tuning.

The seed of an object is ``SeedSequence(HOUSEHOLD_SEED, spawn_key=(crc32(category), index))``, so an
object does not change when other categories or objects are added. Sizes and masses are drawn
from ranges typical of the real objects (each category states the ranges of the whole object as it
rests: ``length`` = largest horizontal extent, ``width`` = narrowest horizontal extent, ``height``);
docs/OBJECTS.md lists them with a contact sheet.
"""

from __future__ import annotations

import math
import re
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import trimesh

from shapegrasp.data.splits import HOUSEHOLD_SPLITS
from shapegrasp.errors import ObjectError

__all__ = [
    "HOUSEHOLD_PREFIX",
    "HOUSEHOLD_SEED",
    "HOUSEHOLD_SPLITS",
    "PER_CATEGORY",
    "CATEGORIES",
    "Category",
    "Solid",
    "HouseholdShape",
    "household_names",
    "household_split",
    "parse_household_name",
    "build_household",
    "measure",
]

HOUSEHOLD_PREFIX = "household/"
HOUSEHOLD_SEED = 20261215
PER_CATEGORY = 20
_SECTIONS = 32  # polygon sides of round cross-sections (sagitta 0.2 mm at r = 4 cm)
_ROUND = 1e-7  # m: vertices are rounded to this, so that a mesh (and its cache key) is reproducible


@dataclass
class Solid:
    """One watertight piece of an object (rest frame, metres).

    ``kind``: ``"mesh"`` (``mesh`` is convex), ``"box"`` (``size`` = half extents) or ``"cylinder"``
    (``size`` = radius, half length along its z), both placed by ``T`` (4×4); or ``"decompose"`` (a
    non-convex mesh that goes through CoACD). ``density`` is relative: it splits the object's mass
    between its pieces (a hammer's steel head against its wooden handle).
    """

    kind: str
    mesh: trimesh.Trimesh
    size: tuple[float, ...] = ()
    T: np.ndarray = field(default_factory=lambda: np.eye(4))
    density: float = 1.0


@dataclass
class HouseholdShape:
    """A generated object: its solids, its surface, its mass and the parameters it was drawn with."""

    name: str
    category: str
    index: int
    split: str
    solids: list[Solid]
    mass: float  # kg
    params: dict  # the drawn dimensions (m, rad, kg/m³)

    @property
    def mesh(self) -> trimesh.Trimesh:
        """The watertight surface: the union of the solids."""
        return _surface(self.name)


@dataclass(frozen=True)
class Category:
    """A household category: what it is, the ranges it stays in, and its builder."""

    name: str
    description: str
    length: tuple[float, float]  # m, largest horizontal extent as it rests
    width: tuple[float, float]  # m, narrowest horizontal extent as it rests
    height: tuple[float, float]  # m
    mass: tuple[float, float]  # kg
    graspable: str  # where a parallel gripper can take it
    build: Callable[[np.random.Generator, int], tuple[list[Solid], dict, float]]


# ---------------------------------------------------------------------------------------------
# geometry helpers (rest frame: z up, bottom on z = 0)


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    T = np.eye(4)
    T[0, 0], T[0, 2], T[2, 0], T[2, 2] = c, s, -s, c
    return T


def _translate(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def _box(extents, T: np.ndarray, density: float = 1.0) -> Solid:
    ext = np.asarray(extents, dtype=np.float64)
    m = trimesh.creation.box(extents=ext)
    m.apply_transform(T)
    return Solid("box", m, tuple(float(v) for v in ext / 2), T.copy(), density)


def _cylinder(radius: float, length: float, T: np.ndarray, density: float = 1.0) -> Solid:
    """A cylinder along the z axis of ``T``, centred on its origin."""
    m = trimesh.creation.cylinder(radius=radius, height=length, sections=_SECTIONS)
    m.apply_transform(T)
    return Solid("cylinder", m, (float(radius), float(length) / 2), T.copy(), density)


def _ring(center: np.ndarray, u: np.ndarray, v: np.ndarray, a: float, b: float, n: int = _SECTIONS) -> np.ndarray:
    """``(n, 3)`` points of an ellipse with semi-axes ``a`` along ``u`` and ``b`` along ``v``."""
    t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    return center + a * np.cos(t)[:, None] * u + b * np.sin(t)[:, None] * v


def _hull_solid(points: np.ndarray, density: float = 1.0) -> Solid:
    return Solid("mesh", trimesh.convex.convex_hull(np.asarray(points, dtype=np.float64)), density=density)


def _frusta(stack: list[tuple[float, float, float, float]], T: np.ndarray | None = None, density: float = 1.0) -> list[Solid]:
    """A solid of revolution about z as convex frusta ``(z0, z1, r0, r1)``: each piece is the hull
    of its two rings, which is exactly the (polygonal) frustum."""
    out = []
    ez, ex, ey = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    for z0, z1, r0, r1 in stack:
        pts = np.concatenate([_ring(z0 * ez, ex, ey, r0, r0), _ring(z1 * ez, ex, ey, r1, r1)])
        if T is not None:
            pts = pts @ T[:3, :3].T + T[:3, 3]
        out.append(_hull_solid(pts, density))
    return out


def _shell(outer: list[tuple[float, float]], inner: list[tuple[float, float]], sections: int = 48) -> Solid:
    """A hollow solid of revolution: the profile goes from the bottom centre along ``outer``
    ``(r, z)`` up to the rim, then back down along ``inner`` to the axis. Non-convex: CoACD."""
    prof = np.asarray([(0.0, 0.0)] + list(outer) + list(inner) + [(0.0, inner[-1][1])], dtype=np.float64)
    m = trimesh.creation.revolve(prof, sections=sections)
    return Solid("decompose", m)


def _tube(centers: np.ndarray, a: np.ndarray | float, b: np.ndarray | float, side: np.ndarray, density: float = 1.0) -> list[Solid]:
    """A bent tube along ``centers (K, 3)`` with elliptic cross-sections (semi-axis ``a`` in the bending
    plane, ``b`` along ``side``), as ``K - 1`` convex segments (hulls of consecutive rings)."""
    K = len(centers)
    a = np.broadcast_to(np.asarray(a, dtype=np.float64), (K,))
    b = np.broadcast_to(np.asarray(b, dtype=np.float64), (K,))
    tang = np.gradient(centers, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    side = side / np.linalg.norm(side)
    rings = []
    for k in range(K):
        u = np.cross(side, tang[k])
        u /= np.linalg.norm(u)
        rings.append(_ring(centers[k], u, side, a[k], b[k], 16))
    return [_hull_solid(np.concatenate([rings[k], rings[k + 1]]), density) for k in range(K - 1)]


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _handle(
    r_wall_top: float, r_wall_bot: float, z_lo: float, z_hi: float, reach: float, thick: float, width: float, azimuth: float
) -> list[Solid]:
    """A C-shaped handle on the outside of a wall: a half ellipse in the xz plane from ``z_lo`` to
    ``z_hi`` whose ends sink 2 mm into the wall, bulging ``reach`` beyond it, then turned by
    ``azimuth`` about z."""
    zc, hb = 0.5 * (z_lo + z_hi), 0.5 * (z_hi - z_lo)
    r_mid = 0.5 * (r_wall_top + r_wall_bot)
    x0 = r_mid - 0.002
    alpha = np.linspace(-0.5 * math.pi, 0.5 * math.pi, 9)
    pts = np.stack([x0 + (reach + 0.002) * np.cos(alpha), np.zeros_like(alpha), zc + hb * np.sin(alpha)], axis=1)
    seg = _tube(pts, 0.5 * thick, 0.5 * width, np.array([0.0, 1.0, 0.0]))
    R = _rot_z(azimuth)
    for s in seg:
        s.mesh.apply_transform(R)
    return seg


# ---------------------------------------------------------------------------------------------
# builders: (rng, index) -> (solids, params, mass)


def _wall_profile(r_bot: float, r_top: float, H: float, wall: float, base: float, fillet: float):
    """Outer and inner profiles of a straight (possibly tapered) wall with a flat base."""
    outer = [(r_bot - fillet, 0.0), (r_bot, fillet), (r_top, H)]
    slope = (r_top - r_bot) / H
    inner = [(r_top - wall, H), (r_bot - wall + slope * base, base)]
    return outer, inner


def _mug(rng, i):
    D = _u(rng, 0.075, 0.095)
    H = _u(rng, 0.08, 0.11)
    wall = _u(rng, 0.003, 0.005)
    base = _u(rng, 0.005, 0.008)
    taper = _u(rng, -0.04, 0.06)
    r_bot, r_top = D / 2, D / 2 * (1 + taper)
    outer, inner = _wall_profile(r_bot, r_top, H, wall, base, 0.003)
    body = _shell(outer, inner)
    h = _u(rng, 0.045, min(0.07, H - 0.025))
    zc = _u(rng, 0.48, 0.58) * H
    z_lo, z_hi = max(zc - h / 2, 0.012), min(zc + h / 2, H - 0.008)
    reach, thick, width = _u(rng, 0.02, 0.032), _u(rng, 0.007, 0.011), _u(rng, 0.010, 0.016)
    az = _u(rng, 0.0, 2 * math.pi)
    handle = _handle(r_top, r_bot, z_lo, z_hi, reach, thick, width, az)
    rho = _u(rng, 2000.0, 2500.0)  # stoneware / porcelain
    params = dict(
        diameter=D,
        height=H,
        wall=wall,
        base=base,
        taper=taper,
        handle_height=z_hi - z_lo,
        handle_reach=reach,
        handle_thickness=thick,
        handle_width=width,
        handle_azimuth=az,
        density=rho,
    )
    return [body, *handle], params, rho


def _cup(rng, i):
    Dt = _u(rng, 0.065, 0.09)
    Db = Dt * _u(rng, 0.65, 0.9)
    H = _u(rng, 0.08, 0.125)
    wall, base = _u(rng, 0.002, 0.004), _u(rng, 0.003, 0.006)
    outer, inner = _wall_profile(Db / 2, Dt / 2, H, wall, base, 0.002)
    rho = _u(rng, 900.0, 2500.0)  # plastic to glass
    return [_shell(outer, inner)], dict(top_diameter=Dt, bottom_diameter=Db, height=H, wall=wall, base=base, density=rho), rho


def _bowl(rng, i):
    D = _u(rng, 0.12, 0.20)
    H = _u(rng, 0.045, 0.09)
    wall = _u(rng, 0.003, 0.006)
    R = D / 2
    rb = R * _u(rng, 0.3, 0.45)
    ang = np.linspace(0.0, 0.5 * math.pi, 9)
    outer = [(rb + (R - rb) * math.sin(a), H * (1 - math.cos(a))) for a in ang]
    inner = [(rb + (R - wall - rb) * math.sin(a), wall + (H - wall) * (1 - math.cos(a))) for a in ang][::-1]
    rho = _u(rng, 1000.0, 2400.0)
    return [_shell(outer, inner)], dict(diameter=D, height=H, wall=wall, base_radius=rb, density=rho), rho


def _plate(rng, i):
    D = _u(rng, 0.15, 0.23)
    h = _u(rng, 0.015, 0.03)
    wall = _u(rng, 0.003, 0.005)
    R = D / 2
    rb = R * _u(rng, 0.55, 0.7)
    foot = _u(rng, 0.002, 0.004)  # the well sits on a low foot ring
    outer = [(rb, 0.0), (rb + 0.004, foot), (R, h)]
    inner = [(R - wall * 1.2, h), (rb + 0.002, foot + wall)]
    rho = _u(rng, 1200.0, 2400.0)
    return [_shell(outer, inner, sections=64)], dict(diameter=D, height=h, wall=wall, well_radius=rb, density=rho), rho


def _bottle(rng, i):
    D = _u(rng, 0.055, 0.08)
    H = _u(rng, 0.16, 0.26)
    R = D / 2
    rn = _u(rng, 0.011, 0.016)
    cap_r = rn + _u(rng, 0.001, 0.003)
    cap_h = _u(rng, 0.012, 0.02)
    neck = _u(rng, 0.02, 0.045)
    z_shoulder = _u(rng, 0.5, 0.65) * H
    z_neck = H - cap_h - neck
    f = 0.004
    stack = [(0.0, f, R - f, R), (f, z_shoulder, R, R)]
    k = 4
    for j in range(k):  # a cosine shoulder from R down to the neck radius
        s0, s1 = j / k, (j + 1) / k
        z0, z1 = z_shoulder + s0 * (z_neck - z_shoulder), z_shoulder + s1 * (z_neck - z_shoulder)
        r0 = rn + (R - rn) * 0.5 * (1 + math.cos(math.pi * s0))
        r1 = rn + (R - rn) * 0.5 * (1 + math.cos(math.pi * s1))
        stack.append((z0, z1, r0, r1))
    stack += [(z_neck, H - cap_h, rn, rn), (H - cap_h, H, cap_r, cap_r)]
    rho = _u(rng, 350.0, 900.0)  # glass or plastic, partly filled
    params = dict(diameter=D, height=H, neck_diameter=2 * rn, neck_length=neck, cap_height=cap_h, density=rho)
    return _frusta(stack), params, rho


def _can(rng, i):
    D = _u(rng, 0.052, 0.075)
    H = _u(rng, 0.06, 0.13)
    rho = _u(rng, 500.0, 1000.0)
    return [_cylinder(D / 2, H, _translate(0, 0, H / 2))], dict(diameter=D, height=H, density=rho), rho


def _box_cat(rng, i):
    a = _u(rng, 0.03, 0.075)  # thickness: always horizontal, so a parallel hand spans it
    b = _u(rng, max(a, 0.06), 0.20)
    c = _u(rng, max(b, 0.08), 0.30)
    poses = ["upright", "side"] + (["flat"] if b <= 0.075 else [])
    pose = poses[int(rng.integers(len(poses)))]
    if pose == "upright" and c > 4.0 * a:
        pose = "side"  # too tall to stand
    ext = {"upright": (a, b, c), "side": (a, c, b), "flat": (b, c, a)}[pose]
    az = _u(rng, 0.0, math.pi)
    rho = _u(rng, 80.0, 350.0)  # cereal to tea
    return [_box(ext, _rot_z(az) @ _translate(0, 0, ext[2] / 2))], dict(dims=(a, b, c), rest=pose, azimuth=az, density=rho), rho


def _book_standing(rng, i):
    h = _u(rng, 0.15, 0.25)
    w = _u(rng, 0.11, 0.20)
    t = _u(rng, max(0.018, h / 9.0), 0.05)
    az = _u(rng, 0.0, math.pi)
    rho = _u(rng, 550.0, 800.0)
    return [_box((t, w, h), _rot_z(az) @ _translate(0, 0, h / 2))], dict(thickness=t, width=w, height=h, azimuth=az, density=rho), rho


def _book_flat(rng, i):
    w = _u(rng, 0.055, 0.075)
    length = _u(rng, 0.09, 0.16)
    t = _u(rng, 0.008, 0.03)
    az = _u(rng, 0.0, math.pi)
    rho = _u(rng, 550.0, 800.0)
    return (
        [_box((w, length, t), _rot_z(az) @ _translate(0, 0, t / 2))],
        dict(width=w, length=length, thickness=t, azimuth=az, density=rho),
        rho,
    )


def _marker(rng, i):
    d = _u(rng, 0.009, 0.02)
    L = _u(rng, 0.10, 0.145)
    cap_d = d + _u(rng, 0.001, 0.003)
    cap_L = _u(rng, 0.03, 0.05)
    tip_L = _u(rng, 0.008, 0.015)
    az = _u(rng, 0.0, math.pi)
    rc = cap_d / 2
    # along x, lying: the cap (the widest part) rests on the table
    base = _rot_z(az) @ _translate(0, 0, rc)
    along = _rot_y(0.5 * math.pi)
    body_L = L - cap_L - tip_L + 0.004
    x_body = -L / 2 + body_L / 2
    body = _cylinder(d / 2, body_L, base @ _translate(x_body, 0, 0) @ along)
    cap = _cylinder(rc, cap_L, base @ _translate(L / 2 - tip_L - cap_L / 2, 0, 0) @ along)
    tip_T = base @ _translate(L / 2 - tip_L, 0, 0) @ along
    tip = _frusta([(0.0, tip_L, 0.8 * rc, 0.35 * rc)], T=tip_T)
    rho = _u(rng, 600.0, 1000.0)
    return [body, cap, *tip], dict(diameter=d, length=L, cap_diameter=cap_d, cap_length=cap_L, azimuth=az, density=rho), rho


def _tool(rng, i):
    kind = ("hammer", "screwdriver", "spatula", "pliers")[i % 4]
    az = _u(rng, 0.0, 2 * math.pi)
    base = _rot_z(az)
    along = _rot_y(0.5 * math.pi)  # cylinder axis z -> x
    if kind == "hammer":
        hd = _u(rng, 0.024, 0.032)
        hl = _u(rng, 0.20, 0.28)
        head = (_u(rng, 0.022, 0.03), _u(rng, 0.09, 0.12), _u(rng, 0.022, 0.03))  # x y z
        z = max(hd, head[2]) / 2
        handle = _cylinder(hd / 2, hl, base @ _translate(-hl / 2 + head[0] / 2, 0, z) @ along, density=0.7)
        hb = _box(head, base @ _translate(head[0] / 2, 0, head[2] / 2), density=7.8)
        return [handle, hb], dict(kind=kind, handle_diameter=hd, handle_length=hl, head=head, azimuth=az), None
    if kind == "screwdriver":
        hd, hl = _u(rng, 0.025, 0.035), _u(rng, 0.08, 0.12)
        sd, sl = _u(rng, 0.005, 0.007), _u(rng, 0.07, 0.15)
        handle = _cylinder(hd / 2, hl, base @ _translate(-hl / 2, 0, hd / 2) @ along, density=1.2)
        shaft = _cylinder(sd / 2, sl + 0.01, base @ _translate(sl / 2 - 0.005, 0, hd / 2) @ along, density=7.8)
        return [handle, shaft], dict(kind=kind, handle_diameter=hd, handle_length=hl, shaft_diameter=sd, shaft_length=sl, azimuth=az), None
    if kind == "spatula":
        hl, hw, ht = _u(rng, 0.13, 0.18), _u(rng, 0.018, 0.025), _u(rng, 0.010, 0.015)
        bl, bw, bt = _u(rng, 0.08, 0.11), _u(rng, 0.055, 0.08), _u(rng, 0.002, 0.003)
        handle = _box((hl, hw, ht), base @ _translate(-hl / 2, 0, ht / 2), density=1.0)
        neck = _box((0.02, hw * 0.8, bt + 0.002), base @ _translate(0.005, 0, (bt + 0.002) / 2), density=1.0)
        blade = _box((bl, bw, bt), base @ _translate(0.01 + bl / 2, 0, bt / 2), density=1.0)
        return [handle, neck, blade], dict(kind=kind, handle_length=hl, handle_width=hw, blade=(bl, bw, bt), azimuth=az), None
    # pliers: two splayed handles meeting at a pivot, and the jaws
    hl, hw, ht = _u(rng, 0.09, 0.12), _u(rng, 0.012, 0.016), _u(rng, 0.009, 0.012)
    spread = math.radians(_u(rng, 8.0, 14.0))
    jl, jw = _u(rng, 0.035, 0.05), _u(rng, 0.015, 0.02)
    solids = []
    for sgn in (1.0, -1.0):
        T = base @ _rot_z(sgn * spread) @ _translate(-hl / 2, 0, ht / 2)
        solids.append(_box((hl, hw, ht), T, density=7.8))
    solids.append(_box((jl, jw, ht), base @ _translate(jl / 2 - 0.004, 0, ht / 2), density=7.8))
    solids.append(_cylinder(0.6 * jw, ht * 1.1, base @ _translate(0, 0, ht * 0.55), density=7.8))
    return solids, dict(kind=kind, handle_length=hl, handle_width=hw, thickness=ht, spread=spread, jaw_length=jl, azimuth=az), None


def _fruit(rng, i):
    kind = ("apple", "orange", "lemon", "pear", "banana")[i % 5]
    rho = _u(rng, 850.0, 1000.0)
    az = _u(rng, 0.0, 2 * math.pi)
    if kind == "banana":
        L = _u(rng, 0.15, 0.20)
        Rb = _u(rng, 0.10, 0.15)
        d = _u(rng, 0.03, 0.038)
        phi = L / Rb
        s = np.linspace(-phi / 2, phi / 2, 7)
        centers = np.stack([Rb * np.sin(s), Rb * (1 - np.cos(s)), np.full_like(s, d / 2)], axis=1)
        taper = 0.55 + 0.45 * np.cos(np.linspace(-1.2, 1.2, len(s)))
        seg = _tube(centers, 0.5 * d * taper, 0.5 * d * taper, np.array([0.0, 0.0, 1.0]))
        for p in seg:
            p.mesh.apply_transform(_rot_z(az))
        return seg, dict(kind=kind, length=L, bend_radius=Rb, diameter=d, density=rho), rho
    ico = trimesh.creation.icosphere(subdivisions=3)
    dirs = np.asarray(ico.vertices)
    if kind == "apple":
        a = _u(rng, 0.031, 0.037)
        radii = np.array([a, a, a * _u(rng, 0.85, 1.0)])
    elif kind == "orange":
        a = _u(rng, 0.03, 0.037)
        radii = np.array([a, a, a * _u(rng, 0.9, 1.0)])
    elif kind == "lemon":
        a = _u(rng, 0.025, 0.03)
        radii = np.array([_u(rng, 0.035, 0.045), a, a])  # lying on its side
    else:  # pear: an egg, wider at the bottom
        a = _u(rng, 0.029, 0.034)
        radii = np.array([a, a, _u(rng, 0.042, 0.05)])
    pts = dirs * radii
    if kind == "pear":
        pts[:, :2] *= (1.0 - 0.35 * np.clip(dirs[:, 2], 0.0, 1.0))[:, None]
    # low-frequency bumps: a few random cosine lobes on the radius
    bump = np.ones(len(dirs))
    for _ in range(4):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        bump += _u(rng, 0.0, 0.04) * np.cos(_u(rng, 1.5, 3.0) * (dirs @ d) + _u(rng, 0, 2 * math.pi))
    pts *= (bump / bump.mean())[:, None]
    if kind == "lemon":  # pointed ends along x
        pts[:, 0] *= 1.0 + 0.12 * np.abs(dirs[:, 0]) ** 4
    pts[:, 2] -= pts[:, 2].min()
    pts = pts @ _rot_z(az)[:3, :3].T
    return [_hull_solid(pts)], dict(kind=kind, radii=tuple(float(r) for r in radii), density=rho), rho


def _flat(rng, i):
    t = _u(rng, 0.002, 0.006)
    w = _u(rng, 0.025, 0.075)
    length = _u(rng, 0.08, 0.20)
    az = _u(rng, 0.0, math.pi)
    rho = _u(rng, 700.0, 2000.0)
    return (
        [_box((w, length, t), _rot_z(az) @ _translate(0, 0, t / 2))],
        dict(thickness=t, width=w, length=length, azimuth=az, density=rho),
        rho,
    )


def _pitcher(rng, i):
    D = _u(rng, 0.11, 0.15)
    H = _u(rng, 0.15, 0.21)
    wall, base = _u(rng, 0.003, 0.005), _u(rng, 0.005, 0.008)
    taper = _u(rng, -0.12, 0.0)
    r_bot, r_top = D / 2, D / 2 * (1 + taper)
    outer, inner = _wall_profile(r_bot, r_top, H, wall, base, 0.004)
    body = _shell(outer, inner)
    h = _u(rng, 0.08, 0.12)
    zc = _u(rng, 0.5, 0.6) * H
    reach, thick, width = _u(rng, 0.03, 0.04), _u(rng, 0.012, 0.016), _u(rng, 0.016, 0.022)
    az = _u(rng, 0.0, 2 * math.pi)
    handle = _handle(r_top, r_bot, max(zc - h / 2, 0.015), min(zc + h / 2, H - 0.01), reach, thick, width, az)
    rho = _u(rng, 1000.0, 1400.0)  # plastic
    params = dict(
        diameter=D,
        height=H,
        wall=wall,
        taper=taper,
        handle_height=h,
        handle_reach=reach,
        handle_thickness=thick,
        handle_azimuth=az,
        density=rho,
    )
    return [body, *handle], params, rho


def _pan(rng, i):
    D = _u(rng, 0.14, 0.20)
    H = _u(rng, 0.06, 0.10)
    wall, base = _u(rng, 0.002, 0.003), _u(rng, 0.003, 0.004)
    outer, inner = _wall_profile(D / 2, D / 2, H, wall, base, 0.005)
    body = _shell(outer, inner)
    hl, hw, ht = _u(rng, 0.12, 0.18), _u(rng, 0.022, 0.03), _u(rng, 0.010, 0.016)
    tilt = math.radians(_u(rng, 0.0, 15.0))
    z = H - _u(rng, 0.008, 0.02)
    az = _u(rng, 0.0, 2 * math.pi)
    T = _rot_z(az) @ _translate(D / 2 - 0.004, 0, z) @ _rot_y(-tilt) @ _translate(hl / 2, 0, 0)
    handle = _box((hl, hw, ht), T, density=0.6)
    rho = 2700.0  # aluminium
    params = dict(
        diameter=D,
        height=H,
        wall=wall,
        handle_length=hl,
        handle_width=hw,
        handle_thickness=ht,
        handle_tilt=tilt,
        handle_azimuth=az,
        density=rho,
    )
    return [body, handle], params, rho


def _bin(rng, i):
    L, W, H = _u(rng, 0.15, 0.26), _u(rng, 0.11, 0.20), _u(rng, 0.05, 0.12)
    wall, base = _u(rng, 0.003, 0.006), _u(rng, 0.003, 0.006)
    az = _u(rng, 0.0, math.pi)
    B = _rot_z(az)
    solids = [_box((L, W, base), B @ _translate(0, 0, base / 2))]
    zc = base + (H - base) / 2
    hz = H - base + 0.001
    solids.append(_box((wall, W, hz), B @ _translate(L / 2 - wall / 2, 0, zc - 0.0005)))
    solids.append(_box((wall, W, hz), B @ _translate(-L / 2 + wall / 2, 0, zc - 0.0005)))
    solids.append(_box((L - 2 * wall + 0.001, wall, hz), B @ _translate(0, W / 2 - wall / 2, zc - 0.0005)))
    solids.append(_box((L - 2 * wall + 0.001, wall, hz), B @ _translate(0, -W / 2 + wall / 2, zc - 0.0005)))
    rho = _u(rng, 900.0, 1200.0)
    return solids, dict(length=L, width=W, height=H, wall=wall, base=base, azimuth=az, density=rho), rho


_MASS_BY_KIND = {"hammer": (0.30, 0.55), "screwdriver": (0.05, 0.15), "spatula": (0.04, 0.10), "pliers": (0.15, 0.30)}

CATEGORIES: dict[str, Category] = {
    c.name: c
    for c in (
        Category(
            "mug",
            "mug with a C handle, hollow; the body is often wider than a parallel hand opens",
            (0.10, 0.14),
            (0.074, 0.100),
            (0.08, 0.11),
            (0.20, 0.45),
            "handle, rim, body when it fits",
            _mug,
        ),
        Category(
            "cup",
            "tapered tumbler or cup, hollow, no handle",
            (0.064, 0.091),
            (0.064, 0.091),
            (0.08, 0.125),
            (0.03, 0.30),
            "body, rim",
            _cup,
        ),
        Category(
            "bowl",
            "round bowl, hollow, wider than the hand",
            (0.12, 0.20),
            (0.12, 0.20),
            (0.045, 0.09),
            (0.10, 0.60),
            "rim (one finger inside, one outside)",
            _bowl,
        ),
        Category(
            "plate",
            "deep plate lying flat, rim 1.5-3 cm high",
            (0.15, 0.23),
            (0.15, 0.23),
            (0.015, 0.03),
            (0.10, 0.45),
            "rim pinch",
            _plate,
        ),
        Category(
            "bottle",
            "bottle with shoulder, neck and cap, standing",
            (0.054, 0.08),
            (0.054, 0.08),
            (0.16, 0.26),
            (0.10, 0.80),
            "body, neck",
            _bottle,
        ),
        Category("can", "food or drink can, standing", (0.052, 0.075), (0.052, 0.075), (0.06, 0.13), (0.06, 0.45), "body", _can),
        Category(
            "box",
            "tea box to cereal box; its thickness (3-7.5 cm) is always horizontal",
            (0.06, 0.30),
            (0.03, 0.20),
            (0.03, 0.30),
            (0.01, 0.80),
            "across its thickness",
            _box_cat,
        ),
        Category(
            "book_standing",
            "book standing upright",
            (0.11, 0.205),
            (0.018, 0.05),
            (0.15, 0.25),
            (0.10, 1.10),
            "across its thickness, from the top",
            _book_standing,
        ),
        Category(
            "book_flat",
            "pocket book or notebook lying flat (5.5-7.5 cm wide)",
            (0.09, 0.16),
            (0.055, 0.075),
            (0.008, 0.03),
            (0.02, 0.40),
            "across its width, fingertips near the table",
            _book_flat,
        ),
        Category(
            "marker",
            "marker, pen or thin cylinder lying down",
            (0.10, 0.146),
            (0.009, 0.024),
            (0.009, 0.024),
            (0.003, 0.05),
            "fingertip pinch next to the table",
            _marker,
        ),
        Category(
            "tool",
            "hammer, screwdriver, spatula or pliers lying down",
            (0.12, 0.30),
            (0.02, 0.12),
            (0.009, 0.036),
            (0.03, 0.60),
            "handle",
            _tool,
        ),
        Category(
            "fruit",
            "apple, orange, lemon, pear or banana: irregular blobs",
            (0.05, 0.21),
            (0.04, 0.08),
            (0.03, 0.11),
            (0.02, 0.30),
            "body",
            _fruit,
        ),
        Category(
            "flat",
            "thin slab 2-6 mm: ruler, card, coaster, case",
            (0.08, 0.20),
            (0.025, 0.075),
            (0.002, 0.006),
            (0.001, 0.20),
            "fingertip pinch across its width",
            _flat,
        ),
        Category(
            "pitcher",
            "pitcher with a handle, hollow, wider than the hand",
            (0.14, 0.20),
            (0.10, 0.17),
            (0.15, 0.21),
            (0.20, 0.90),
            "handle, rim",
            _pitcher,
        ),
        Category(
            "pan",
            "saucepan with a long straight handle, wider than the hand",
            (0.26, 0.38),
            (0.138, 0.21),
            (0.06, 0.125),
            (0.25, 0.80),
            "handle, rim",
            _pan,
        ),
        Category(
            "bin",
            "open rectangular container, thin walls, wider than the hand",
            (0.15, 0.27),
            (0.11, 0.21),
            (0.05, 0.12),
            (0.05, 0.60),
            "wall (rim)",
            _bin,
        ),
    )
}


# ---------------------------------------------------------------------------------------------
# names, splits, building


def household_names(split: str | None = None) -> list[str]:
    """Names of a household split (``household-train``, ``-val``, ``-test``; None: all of them)."""
    if split is None:
        lo, hi = 0, PER_CATEGORY
    elif split in HOUSEHOLD_SPLITS:
        lo, hi = HOUSEHOLD_SPLITS[split]
    else:
        raise ObjectError(f"unknown split {split!r}; use {', '.join(HOUSEHOLD_SPLITS)}")
    return [f"{HOUSEHOLD_PREFIX}{c}_{i:02d}" for c in CATEGORIES for i in range(lo, hi)]


def parse_household_name(name: str) -> tuple[str, int] | None:
    """``(category, index)`` of a household name, None when it is not one (or not a valid one)."""
    m = re.fullmatch(r"household/([a-z_]+)_(\d\d)", name)
    if not m or m.group(1) not in CATEGORIES or not 0 <= int(m.group(2)) < PER_CATEGORY:
        return None
    return m.group(1), int(m.group(2))


def household_split(index: int) -> str:
    for split, (lo, hi) in HOUSEHOLD_SPLITS.items():
        if lo <= index < hi:
            return split
    raise ObjectError(f"household index {index} out of range 0..{PER_CATEGORY - 1}")


def _rounded(m: trimesh.Trimesh) -> trimesh.Trimesh:
    return trimesh.Trimesh(np.round(np.asarray(m.vertices) / _ROUND) * _ROUND, np.asarray(m.faces), process=False)


@lru_cache(maxsize=512)
def build_household(name: str) -> HouseholdShape:
    """Generate a household object from its name (deterministic: the same name, the same object).

    Raises:
        ObjectError: not a household name.
    """
    parsed = parse_household_name(name)
    if parsed is None:
        raise ObjectError(
            f"unknown household object {name!r}; names are household/<category>_<00-{PER_CATEGORY - 1}> with a category "
            f"in {', '.join(CATEGORIES)}"
        )
    cat_name, index = parsed
    cat = CATEGORIES[cat_name]
    ss = np.random.SeedSequence(HOUSEHOLD_SEED, spawn_key=(zlib.crc32(cat_name.encode()), index))
    rng = np.random.default_rng(ss)
    solids, params, _density = cat.build(rng, index)
    for s in solids:
        s.mesh = _rounded(s.mesh)
    lo = np.min([s.mesh.bounds[0] for s in solids], axis=0)
    hi = np.max([s.mesh.bounds[1] for s in solids], axis=0)
    shift = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])  # centred, resting on z = 0
    for s in solids:
        s.mesh.apply_translation(shift)
        s.mesh = _rounded(s.mesh)
        s.T = _translate(*shift) @ s.T
    # mass: the drawn density times the volume of the surface (pieces overlap, the union does not),
    # held inside the category's range
    if cat_name == "tool":
        lo_m, hi_m = _MASS_BY_KIND[params["kind"]]
        mass = lo_m + (hi_m - lo_m) * float(rng.uniform())
    else:
        vol = float(_union([s.mesh for s in solids]).volume)
        mass = float(np.clip(params["density"] * vol, *cat.mass))
    params["mass"] = mass
    return HouseholdShape(name, cat_name, index, household_split(index), solids, mass, params)


def _union(meshes: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    if len(meshes) == 1:
        return meshes[0]
    return trimesh.boolean.union(meshes, engine="manifold")


@lru_cache(maxsize=64)
def _surface(name: str) -> trimesh.Trimesh:
    return _union([s.mesh for s in build_household(name).solids])


def measure(mesh: trimesh.Trimesh) -> dict[str, float]:
    """Size of a mesh as it rests, metres: ``width`` (its narrowest horizontal extent, exact: the
    minimum over the edge normals of the footprint's convex hull), ``length`` (its extent at right
    angles to that) and ``height``."""
    from scipy.spatial import ConvexHull

    v = np.asarray(mesh.vertices)
    xy = v[:, :2]
    hull = xy[ConvexHull(xy).vertices]  # (K, 2) counter-clockwise
    edge = np.roll(hull, -1, axis=0) - hull
    edge /= np.linalg.norm(edge, axis=1, keepdims=True)
    normal = np.stack([-edge[:, 1], edge[:, 0]], axis=1)  # (K, 2)
    widths = np.ptp(hull @ normal.T, axis=0)  # (K,) extent along each edge normal
    k = int(np.argmin(widths))
    return {"length": float(np.ptp(hull @ edge[k])), "width": float(widths[k]), "height": float(np.ptp(v[:, 2]))}
