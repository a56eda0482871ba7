"""What a grasp will touch when the fingers close: the closing region of a hand and the contacts in it.

Shared by every planner's final ranking and by the antipodal baseline. Hands are treated as
parallel grippers closing along their +y axis (the SPEC's gripper frame): the region between the
fingers is a box in the TCP frame measured from the inner surface S (:func:`hand_geometry`), and
a finger side (the +y and the −y fingers) first touches the extreme material along ∓y inside it.

For a single depth view, the material is the observed cloud R plus the occlusion shadow (points
assumed just behind the visible surface, :func:`shadow_points`): a side whose first contact is a
shadow point closes on material nobody has seen, which is how a grasp "closes on air".

Fingers that curl (hinge joints: the KG3, the Barrett Hand) do not sweep that box the way parallel
pads do: each link turns about its joint, and a thin rim or a flat object deep between them can
lie where only one finger's path crosses it. For those hands the closing fingers are also posed
kinematically, their links as capsules (:func:`closing_capsules`), and ``closing_sides`` counts
the sides whose fingers meet material on their way closed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor

from shapegrasp.geometry import quaternion as Q
from shapegrasp.geometry.grid import GridSpec, nearest_cell
from shapegrasp.geometry.normals import estimate_normals
from shapegrasp.planners.matching import shared_points_local

__all__ = [
    "HandGeometry",
    "hand_geometry",
    "estimate_normals",
    "GraspContacts",
    "grasp_contacts",
    "roll_to_surface",
    "closing_capsules",
    "ClosingCapsules",
    "SYMMETRY_TOLERANCE",
]

SYMMETRY_TOLERANCE = 0.005  # m: mean mismatch of S under a half turn about +z below which a hand is symmetric


@dataclass
class HandGeometry:
    """The closing region of every preshape, in its TCP frame (metres), measured from S.

    The region between the fingers is the box ``x_lo..x_hi × y_minus..y_plus × z_palm..z_tip``.
    """

    opening: Tensor  # (P,) distance between the inner finger surfaces along y
    y_minus: Tensor  # (P,) inner surface of the -y finger(s)
    y_plus: Tensor  # (P,) inner surface of the +y finger(s)
    x_lo: Tensor  # (P,) extent of the finger pads along x
    x_hi: Tensor  # (P,)
    z_palm: Tensor  # (P,) palm surface along the approach axis
    z_tip: Tensor  # (P,) fingertips
    centre: Tensor  # (P, 3) middle of the opening at the TCP's depth: (x, y, 0)
    symmetric: Tensor  # (P,) bool: S looks the same after a half turn about the approach axis


def hand_geometry(gripper, device: torch.device, dtype: torch.dtype = torch.float32) -> HandGeometry:
    """Measure each preshape's opening and closing region from its inner surface S.

    The finger pads are the points of S whose normals face along ∓y (|n_y| > 0.5); the opening is
    the distance between the median y of the pads on either side of the TCP. A side without pads
    falls back to the extent of S. Three-finger hands are measured the same way: they are treated
    as parallel grippers closing along +y. A preshape is symmetric when S turned half a turn about
    the approach axis through the middle of the opening lies within ``SYMMETRY_TOLERANCE`` (mean
    nearest-neighbour distance) of itself: the Franka Hand is (about 1.5 mm), the three-finger
    hands are not (9 to 26 mm).
    """
    cache = gripper.__dict__.setdefault("_hand_geometry", {})
    key = (str(device), str(dtype))
    if key in cache:
        return cache[key]
    rows, symmetric = [], []
    for p in gripper.preshapes:
        S, n = p.points_S - p.tcp, p.normals_S  # TCP frame
        plus = (n[:, 1] < -0.5) & (S[:, 1] > 0)
        minus = (n[:, 1] > 0.5) & (S[:, 1] < 0)
        y_plus = float(np.median(S[plus, 1])) if plus.any() else float(S[:, 1].max())
        y_minus = float(np.median(S[minus, 1])) if minus.any() else float(S[:, 1].min())
        pads = plus | minus if (plus | minus).any() else np.ones(len(S), bool)
        x_lo, x_hi = np.percentile(S[pads, 0], [5.0, 95.0])
        rows.append([y_plus - y_minus, y_minus, y_plus, x_lo, x_hi, S[:, 2].min(), S[pads, 2].max()])
        mid = np.array([0.5 * (x_lo + x_hi), 0.5 * (y_plus + y_minus), 0.0])
        d, _ = cKDTree(S - mid).query((S - mid) * np.array([-1.0, -1.0, 1.0]))
        symmetric.append(bool(d.mean() <= SYMMETRY_TOLERANCE))
    a = torch.as_tensor(np.asarray(rows, dtype=np.float64), dtype=dtype, device=device)  # (P, 7)
    centre = torch.stack([0.5 * (a[:, 3] + a[:, 4]), 0.5 * (a[:, 1] + a[:, 2]), torch.zeros_like(a[:, 0])], dim=-1)
    sym = torch.as_tensor(symmetric, device=device)
    geo = HandGeometry(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], a[:, 5], a[:, 6], centre, sym)
    cache[key] = geo
    return geo


CLOSING_VOXEL = 0.0025  # m: cells of the grids that say which side's curling fingers reach a point


@dataclass
class ClosingCapsules:
    """The finger links of every preshape on their way closed, as capsules in its TCP frame
    (:class:`~shapegrasp.grippers.gripper.FingerSweep`), padded to ``M`` per preshape, and what
    they reach: ``reach (P, 2, nz, ny, nx)``, the cells of ``grid`` within ``band`` of a link of
    the +y side's fingers (index 0) or the −y side's (1)."""

    a: Tensor  # (P, M, 3) segment ends
    b: Tensor  # (P, M, 3)
    radius: Tensor  # (P, M), 0 for padding
    side: Tensor  # (P, M): +1 / −1 (the side of the opening the link's finger is on), 0 for padding
    turning: Tensor  # (P,) bool: fingers that curl (for the others the box is their sweep)
    reach: Tensor  # (P, 2, nz, ny, nx) bool
    grid: GridSpec  # TCP frame, every preshape's box between the fingers with a cell to spare


def _mark_capsule(reach: np.ndarray, spec: GridSpec, a: np.ndarray, b: np.ndarray, radius: float) -> None:
    """Set the cells of ``reach`` (``(nz, ny, nx)`` over ``spec``) whose centres lie within
    ``radius`` of the segment ``a b``: only those of its bounding box are measured."""
    origin, shape = np.asarray(spec.origin), np.asarray(spec.shape)
    i0 = np.clip(np.ceil((np.minimum(a, b) - radius - origin) / spec.voxel).astype(int), 0, shape)
    i1 = np.clip(np.floor((np.maximum(a, b) + radius - origin) / spec.voxel).astype(int) + 1, 0, shape)
    if np.any(i1 <= i0):
        return
    zs, ys, xs = (origin[k] + spec.voxel * np.arange(i0[k], i1[k]) for k in (2, 1, 0))
    c = np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), -1).transpose(2, 1, 0, 3)  # (nz, ny, nx, 3) cell centres
    ab = b - a
    t = np.clip(((c - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    d2 = (((c - a) - t[..., None] * ab) ** 2).sum(-1)
    reach[i0[2] : i1[2], i0[1] : i1[1], i0[0] : i1[0]] |= d2 <= radius * radius


def closing_capsules(gripper, device: torch.device, dtype: torch.dtype = torch.float32, band: float = 0.004) -> ClosingCapsules | None:
    """:class:`ClosingCapsules` of a hand whose fingers curl (None when no preshape's do);
    ``band``: how close to a link a point counts as reached (the contact band of
    :func:`grasp_contacts`)."""
    cache = gripper.__dict__.setdefault("_closing_capsules", {})
    key = (str(device), str(dtype), band)
    if key in cache:
        return cache[key]
    hand = hand_geometry(gripper, torch.device("cpu"), torch.float64)  # the grid is built on the host
    centre_y = [float(p.tcp[1] + c) for p, c in zip(gripper.preshapes, hand.centre[:, 1].tolist())]
    sweeps = gripper.finger_sweeps(centre_y)
    out = None
    if any(s.turning for s in sweeps):
        M = max(len(s.radius) for s in sweeps)
        P = len(sweeps)
        a = np.zeros((P, M, 3))
        b = np.zeros((P, M, 3))
        r = np.zeros((P, M))
        side = np.zeros((P, M))
        for i, (s, p) in enumerate(zip(sweeps, gripper.preshapes)):
            m = len(s.radius) if s.turning else 0
            a[i, :m], b[i, :m] = s.a[:m] - p.tcp, s.b[:m] - p.tcp
            r[i, :m], side[i, :m] = s.radius[:m], s.side[:m]
        # every preshape's box between the fingers (the points grasp_contacts reads), a cell to spare
        lo = np.stack([hand.x_lo.numpy(), hand.y_minus.numpy(), hand.z_palm.numpy()], -1).min(0) - CLOSING_VOXEL
        hi = np.stack([hand.x_hi.numpy(), hand.y_plus.numpy(), hand.z_tip.numpy()], -1).max(0) + CLOSING_VOXEL
        shape = np.ceil((hi - lo) / CLOSING_VOXEL).astype(int)
        spec = GridSpec(tuple(float(v) for v in lo + 0.5 * CLOSING_VOXEL), CLOSING_VOXEL, tuple(int(n) for n in shape))
        reach = np.zeros((P, 2, *shape[::-1]), dtype=bool)
        for i in range(P):
            for m in np.nonzero(r[i] > 0)[0]:
                _mark_capsule(reach[i, 0 if side[i, m] > 0 else 1], spec, a[i, m], b[i, m], r[i, m] + band)
        t = lambda x: torch.as_tensor(x, dtype=dtype, device=device)  # noqa: E731
        turning = torch.as_tensor([s.turning for s in sweeps], device=device)
        out = ClosingCapsules(t(a), t(b), t(r), t(side), turning, torch.as_tensor(reach, device=device), spec)
    cache[key] = out
    return out


def _closing_sides(caps: ClosingCapsules, pre: Tensor, pts: Tensor, reg: Tensor) -> Tensor:
    """``(c,)`` how many sides (0, 1, 2) have a finger link that reaches one of the points ``pts
    (c, W, 3)`` (where ``reg``: inside the box between the fingers, so inside the grid) on the way
    closed, a lookup in :attr:`ClosingCapsules.reach`."""
    cells = int(np.prod(caps.grid.shape))
    flat = nearest_cell(caps.grid, pts) + (2 * cells) * pre[:, None]  # (c, W) in the +y side's grid
    reach = caps.reach.view(-1)
    return (reach[flat] & reg).any(1).to(pts.dtype) + (reach[flat + cells] & reg).any(1).to(pts.dtype)


@dataclass
class GraspContacts:
    """What each grasp closes on, ``(J,)`` each."""

    region_seen: Tensor  # observed object points between the fingers
    region_shadow: Tensor  # occlusion-shadow points between the fingers
    seen_sides: Tensor  # 0, 1 or 2: finger sides whose first contact is an observed point
    touch_sides: Tensor  # 0, 1 or 2: finger sides with material in front of them (observed or shadow)
    alignment: Tensor  # cos of the angle between the closing axis and the observed contact normals (worst side; -1: none)
    squeeze: Tensor  # m: extent of the material between the fingers along the closing axis
    opening: Tensor  # m: the preshape's opening
    engagement: Tensor  # m: how far the material between the fingers reaches in from the fingertips
    lever: Tensor  # m: distance from the CoM estimate to the closing axis (what turns the object in the hand)
    top_down: Tensor  # cos of the angle between the approach axis and straight down
    sweep_low: Tensor  # m: lowest point of the closing hand (its sweep) above the table; +inf without a table
    offset: Tensor  # m: how far the middle of the material's extent along the closing axis lies from the middle of the opening (0: none)
    # 0, 1 or 2: sides whose curling fingers meet material on their way closed (None: touch_sides, parallel fingers)
    closing_sides: Tensor | None = None

    def as_dicts(self, order: Tensor) -> list[dict[str, float]]:
        cols = {
            "region_points": self.region_seen,
            "region_shadow": self.region_shadow,
            "seen_sides": self.seen_sides,
            "touch_sides": self.touch_sides,
            "alignment": self.alignment,
            "squeeze": self.squeeze,
            "opening": self.opening,
            "engagement": self.engagement,
            "lever": self.lever,
            "top_down": self.top_down,
            "sweep_low": self.sweep_low,
            "offset": self.offset,
            "closing_sides": self.touch_sides if self.closing_sides is None else self.closing_sides,
        }
        vals = {k: v[order].double().cpu().tolist() for k, v in cols.items()}
        return [{k: vals[k][i] for k in cols} for i in range(len(order))]

    def take(self, index: Tensor) -> "GraspContacts":
        """These grasps' rows ``index``."""
        return GraspContacts(**{f.name: None if getattr(self, f.name) is None else getattr(self, f.name)[index] for f in fields(self)})

    def cat(self, other: "GraspContacts") -> "GraspContacts":
        """These grasps followed by ``other``'s."""

        def both(name: str) -> Tensor | None:
            x, y = getattr(self, name), getattr(other, name)
            if x is None and y is None:
                return None
            return torch.cat([self.touch_sides if x is None else x, other.touch_sides if y is None else y])

        return GraspContacts(**{f.name: both(f.name) for f in fields(self)})


def in_box(local: Tensor, lo: Tensor, hi: Tensor) -> Tensor:
    """``(c, K)`` bool: whether each point of ``local`` — :func:`shared_points_local`'s ``(c, K, 3)``
    view of ``(K, c, 3)`` memory — lies in its frame's box ``lo[a] ≤ p ≤ hi[a]`` (``(c, 3)`` each).

    Compared one coordinate at a time over contiguous ``(K, c)`` planes: the same tests as
    ``((local >= lo) & (local <= hi)).all(-1)``, whose reduction over 3-wide rows costs twice as much."""
    m = local.permute(1, 0, 2)  # (K, c, 3), the memory order
    ok = (m[..., 0] >= lo[:, 0]) & (m[..., 0] <= hi[:, 0])
    for i in (1, 2):
        ok &= (m[..., i] >= lo[:, i]) & (m[..., i] <= hi[:, i])
    return ok.T.contiguous()


def grasp_contacts(
    theta: Tensor,
    preshape: Tensor,
    hand: HandGeometry,
    points: Tensor,
    normals: Tensor,
    shadow: Tensor | None,
    com: Tensor,
    band: float = 0.004,
    chunk: int = 128,
    single_view: bool = False,
    sweep_low: Tensor | None = None,
    capsules: ClosingCapsules | None = None,
) -> GraspContacts:
    """Closing-region analysis of TCP-frame poses ``theta (J, 7)`` against the object.

    Args:
        preshape: ``(J,)`` preshape index of each pose.
        hand: the hand's closing regions (:func:`hand_geometry`).
        points: ``(N, 3)`` observed object points R; normals ``(N, 3)`` their unit normals.
        shadow: ``(M, 3)`` occlusion-shadow points (or None).
        com: ``(3,)`` centre-of-mass estimate (the lever arm is measured from it).
        band: a side's contact patch is the material within this of its first contact, m.
        single_view: the normals face the sensor of one depth view (a contact whose normal
            faces away from its finger is then on the unseen back of a surface).
        sweep_low: ``(J,)`` lowest height of the closing hand above the table (reported as is).
        capsules: the closing fingers of a hand whose fingers curl (:func:`closing_capsules`):
            ``closing_sides`` then counts the sides whose links meet the material between the
            fingers on their way closed; elsewhere it is ``touch_sides``.
    """
    dev, dt = theta.device, theta.dtype
    J = theta.shape[0]
    P = points if shadow is None or len(shadow) == 0 else torch.cat([points, shadow])
    N = points.shape[0]
    seen = torch.zeros(P.shape[0], dtype=torch.bool, device=dev)
    seen[:N] = True
    Nrm = torch.cat([normals, torch.zeros(P.shape[0] - N, 3, dtype=dt, device=dev)])
    out = {k: torch.zeros(J, dtype=dt, device=dev) for k in ("rs", "rsh", "ss", "ts", "al", "sq", "en", "lv", "td", "of", "cs")}
    lo_all = torch.stack([hand.x_lo, hand.y_minus, hand.z_palm], -1)
    hi_all = torch.stack([hand.x_hi, hand.y_plus, hand.z_tip], -1)
    for s in range(0, J, chunk):
        th, pre = theta[s : s + chunk], preshape[s : s + chunk]
        c = len(th)
        R = Q.to_rotmat(th[:, 3:])  # (c, 3, 3)
        local = shared_points_local(P, R, -(th[:, None, :3] @ R).squeeze(1))  # (c, K, 3) TCP frame
        lo, hi = lo_all[pre], hi_all[pre]  # (c, 3)
        inr = in_box(local, lo, hi)  # (c, K)
        # Everything below looks only at the points between the fingers, a few hundred of the
        # K: pack them into (c, W) rows (W the fullest region) padded with masked-out slots, so
        # the per-side analysis runs over W columns instead of K. Every reduction is over the
        # same set of values as on the full rows, so the results are identical.
        a_r, k_r = inr.nonzero(as_tuple=True)  # row-major
        count = inr.sum(1)
        W = max(int(count.max()) if c else 0, 1)
        slot = torch.arange(len(a_r), device=dev) - (torch.cumsum(count, 0) - count)[a_r]
        reg = torch.zeros(c, W, dtype=torch.bool, device=dev)
        reg[a_r, slot] = True
        pts = torch.zeros(c, W, 3, dtype=dt, device=dev)
        pts[a_r, slot] = local[a_r, k_r]
        seen_r = torch.zeros(c, W, dtype=torch.bool, device=dev)
        seen_r[a_r, slot] = seen[k_r]
        cos_r = torch.zeros(c, W, dtype=dt, device=dev)
        cos_r[a_r, slot] = (Nrm @ R[:, :, 1].T).T[a_r, k_r]  # normal · closing axis
        out["rs"][s : s + chunk] = (reg & seen_r).sum(1).to(dt)
        zmin = torch.where(reg, pts[..., 2], torch.full_like(pts[..., 2], math.inf)).amin(1)
        out["en"][s : s + chunk] = torch.where(torch.isfinite(zmin), hi[:, 2] - zmin, torch.zeros_like(zmin))
        c_loc = ((com - th[:, :3])[:, None] @ R).squeeze(1)  # (c, 3) CoM in the TCP frame
        mid = 0.5 * (lo + hi)
        out["lv"][s : s + chunk] = torch.stack([c_loc[:, 0] - mid[:, 0], c_loc[:, 2] - mid[:, 2]], -1).norm(dim=-1)
        out["td"][s : s + chunk] = -R[:, 2, 2]
        out["rsh"][s : s + chunk] = (reg & ~seen_r).sum(1).to(dt)
        y = pts[..., 1]
        ss = torch.zeros(c, dtype=dt, device=dev)
        ts = torch.zeros(c, dtype=dt, device=dev)
        ext, side_align = [], []
        for side in (1.0, -1.0):
            ys = side * y
            top = torch.where(reg, ys, torch.full_like(ys, -math.inf)).amax(1, keepdim=True)  # (c, 1)
            has = torch.isfinite(top.squeeze(1))
            patch = reg & (ys >= top - band)
            seen_patch = patch & seen_r
            first_seen = seen_patch.sum(1) * 2 >= patch.sum(1).clamp_min(1)  # the patch is mostly observed
            ss += (has & first_seen).to(dt)
            ts += has.to(dt)
            # Normals of a single view face the sensor, so their sign says which side of a surface
            # was seen; without a view (a full cloud) it is a guess (away from the centroid, wrong
            # on the inside of every cup and bowl), and only |cos| is meaningful.
            c_side = side * cos_r if single_view else cos_r.abs()
            a = torch.where(seen_patch, c_side, torch.full_like(cos_r, math.nan)).nanmedian(1).values
            a = torch.where(seen_patch.any(1), a, torch.full_like(a, math.nan))
            if single_view:
                # normals face the sensor: a finger whose observed contact faces away from it
                # touches the back of that surface (the inside of a wall seen from outside),
                # which nobody saw: unobserved, like a contact in the shadow
                a = torch.where(a < 0, torch.full_like(a, math.nan), a)
            side_align.append(a)
            ext.append(torch.where(has, top.squeeze(1), torch.zeros_like(top.squeeze(1))))
        a_p, a_m = side_align
        # an unobserved side (its contact behind the object) takes the observed side's alignment
        a_p = torch.where(torch.isnan(a_p), a_m, a_p)
        a_m = torch.where(torch.isnan(a_m), a_p, a_m)
        align = torch.minimum(a_p, a_m)
        align = torch.where(torch.isnan(align), torch.full_like(align, -1.0), align)
        out["ss"][s : s + chunk] = ss
        out["ts"][s : s + chunk] = ts
        out["al"][s : s + chunk] = align
        out["sq"][s : s + chunk] = torch.where(ts > 1.5, ext[0] + ext[1], torch.zeros_like(ss))
        # the material spans y from −ext[1] to ext[0]: off the middle of the opening, one side
        # touches first and pushes it across before the other closes
        out["of"][s : s + chunk] = torch.where(ts > 1.5, (0.5 * (ext[0] - ext[1]) - hand.centre[pre, 1]).abs(), torch.zeros_like(ss))
        if capsules is not None:
            turning = capsules.turning[pre]
            out["cs"][s : s + chunk] = torch.where(turning, _closing_sides(capsules, pre, pts, reg), ts)
        else:
            out["cs"][s : s + chunk] = ts
    return GraspContacts(
        region_seen=out["rs"],
        region_shadow=out["rsh"],
        seen_sides=out["ss"],
        touch_sides=out["ts"],
        alignment=out["al"],
        squeeze=out["sq"],
        opening=hand.opening[preshape],
        engagement=out["en"],
        lever=out["lv"],
        top_down=out["td"],
        sweep_low=sweep_low if sweep_low is not None else torch.full((J,), math.inf, dtype=dt, device=dev),
        offset=out["of"],
        closing_sides=out["cs"],
    )


def roll_to_surface(
    theta: Tensor,
    preshape: Tensor,
    hand: HandGeometry,
    points: Tensor,
    normals: Tensor,
    widen: float = 0.01,
    min_anisotropy: float = 0.3,
    chunk: int = 128,
) -> tuple[Tensor, Tensor]:
    """Each TCP-frame pose turned about its approach axis so that the fingers close along the
    surface normals they face: ``(rolled poses (J, 7), roll angle (J,))``, the angle 0 where the
    pose is left as it is.

    Shape matching settles the fingers where the inner surface fits the observed points, which
    on a box seen from one side is often across a corner: the pads land on two faces at 45° and
    the object turns out of the grasp. The observed normals of the material between the fingers
    (the closing region widened by ``widen`` along the pads) are projected onto the hand's x–y
    plane; the principal axis of their orientation tensor ``Σ n nᵀ`` (sign-free, so the normals
    of a single view need no orientation) is the direction the fingers should close along. A
    pose is turned when that tensor is anisotropic enough, ``(λ₁ − λ₂) / (λ₁ + λ₂) ≥
    min_anisotropy`` (round objects and bare top faces give no direction), by the smaller of the
    two turns that align its closing axis (+y) with it, about the TCP.
    """
    dev, dt = theta.device, theta.dtype
    J = theta.shape[0]
    angle = torch.zeros(J, dtype=dt, device=dev)
    lo_all = torch.stack([hand.x_lo - widen, hand.y_minus, hand.z_palm], -1)
    hi_all = torch.stack([hand.x_hi + widen, hand.y_plus, hand.z_tip], -1)
    for s in range(0, J, chunk):
        th, pre = theta[s : s + chunk], preshape[s : s + chunk]
        c = len(th)
        R = Q.to_rotmat(th[:, 3:])  # (c, 3, 3)
        local = shared_points_local(points, R, -(th[:, None, :3] @ R).squeeze(1))  # (c, N, 3)
        inr = in_box(local, lo_all[pre], hi_all[pre]).to(dt)  # (c, N)
        n_loc = (normals @ R.permute(1, 0, 2).reshape(3, 3 * c)).view(-1, c, 3)  # (N, c, 3) normals, hand frame
        nx, ny = n_loc[..., 0].T, n_loc[..., 1].T  # (c, N)
        mxx, myy, mxy = (inr * nx * nx).sum(1), (inr * ny * ny).sum(1), (inr * nx * ny).sum(1)
        spread = torch.sqrt((mxx - myy) ** 2 + 4.0 * mxy**2)
        aniso = spread / (mxx + myy).clamp_min(1e-12)
        phi = 0.5 * torch.atan2(2.0 * mxy, mxx - myy)  # principal axis, from the hand's +x
        delta = torch.remainder(phi, math.pi) - 0.5 * math.pi  # the turn taking +y onto it (mod π), |δ| ≤ 90°
        angle[s : s + chunk] = torch.where(aniso >= min_anisotropy, delta, torch.zeros_like(delta))
    half = 0.5 * angle
    turn = torch.stack([torch.cos(half), torch.zeros_like(half), torch.zeros_like(half), torch.sin(half)], -1)  # about local z
    q = Q.normalize(Q.multiply(theta[:, 3:], turn))
    return torch.cat([theta[:, :3], q], -1), angle
