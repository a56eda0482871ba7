"""Shape-matching terms shared by the planners (thesis chapter 3): losses, analytic gradients,
collision detection with the gripper's SDF, and the collision gradient.

Particles are poses ``θ (J, 7)`` of the **TCP frame** of their preshape: the gripper frame moved
to the preshape's tool centre point. Rotating about the TCP instead of the flange decouples the
rotation and translation gradients (a rotation no longer swings the contact surface 10 cm around
the wrist), which is what lets the SGD step size of 1 (Table 4.1) work for both. The flange pose
is recovered at the end as ``T_obj_grip = θ ∘ (−tcp, identity)``.

Eqs. 3.3-3.6: with pairs ``(s'_i, r̂_i)``, residuals ``e_i = s'_i − r̂_i`` and weights ``ŵ_i``
(summing to one), the gradient of ``½ Σ ŵ_i ‖e_i‖²`` is ``Σ ŵ_i e_i`` in translation and
``Σ ŵ_i (∂R(q)/∂q · s_i)ᵀ e_i`` in rotation. The rotation part only needs the 3x3 moment
``M = Σ ŵ_i e_i s_iᵀ``: with ``q = (w, v)``, ``c = Σ ŵ_i s_i × e_i`` and ``τ = tr M``,

    ∂/∂w = 2 (w τ + v·c),   ∂/∂v = 2 (−τ v + Mᵀ v + M v + w c).

Nearest neighbours in the object cloud come from a closest-point field (an exact Euclidean
distance transform of the voxelised cloud, :class:`ObjectField`), so every lookup is a gather
instead of a search: the SPEC measured brute-force neighbours at 0.17 s per iteration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from jaxtyping import Bool, Float, Int
from scipy import ndimage
from torch import Tensor

from shapegrasp.geometry import quaternion as Q
from shapegrasp.geometry.grid import GridSpec

__all__ = [
    "FIELD_MARGIN",
    "take_flat",
    "ObjectField",
    "StackedField",
    "SweptField",
    "transform",
    "shared_points_local",
    "quat_grad_from_moment",
    "matching_loss_and_grad",
    "matching_loss_and_grad_blocks",
    "pair_grad",
    "CollisionResult",
    "collide",
]


# ---------------------------------------------------------------------------------------------
# closest-point field of the object cloud


def take_flat(values: Tensor, index: Tensor) -> Tensor:
    """``values.reshape(-1)[index]`` for a 1-D ``values``, in the shape of ``index``.

    The same elements as ``torch.take``, by ``index_select`` on the flat axis: on the CPU that
    kernel reads a large table (a 12 MB stack of SDF grids) up to five times faster than
    ``take``, whose element-wise path dominates the collision test's cost otherwise.
    """
    return torch.index_select(values, 0, index.reshape(-1)).view(index.shape)


class _EDTGrid:
    """Nearest-point index for every cell of a grid, from an exact Euclidean distance transform."""

    def __init__(self, points: np.ndarray, spec: GridSpec):
        nx, ny, nz = spec.shape
        u = np.rint((points - np.asarray(spec.origin)) / spec.voxel).astype(np.int64)
        u = np.clip(u, 0, np.asarray(spec.shape) - 1)
        flat = (u[:, 2] * ny + u[:, 1]) * nx + u[:, 0]
        rep = np.full(nx * ny * nz, -1, dtype=np.int64)
        rep[flat] = np.arange(len(points))
        empty = (rep < 0).reshape(nz, ny, nx)
        iz, iy, ix = ndimage.distance_transform_edt(empty, return_distances=False, return_indices=True)
        self.spec = spec
        self.index = rep[((iz * ny + iy) * nx + ix).reshape(-1)]  # (cells,) point index per cell


class _Indexer:
    """Nearest-cell flat indices for a grid, in as few passes over the points as possible."""

    def __init__(self, spec: GridSpec, device: torch.device, dtype: torch.dtype):
        nx, ny, nz = spec.shape
        self.scale = torch.tensor(1.0 / spec.voxel, dtype=dtype, device=device)
        self.offset = -torch.as_tensor(spec.origin, dtype=dtype, device=device) / spec.voxel
        self.upper = torch.as_tensor([nx - 1, ny - 1, nz - 1], dtype=dtype, device=device)
        self.zero = torch.zeros(3, dtype=dtype, device=device)
        # float strides: exact for flat indices below 2**24 (float32) / 2**53 (float64)
        self.strides = torch.tensor([1.0, nx, nx * ny], dtype=dtype, device=device)
        self.stride_y, self.stride_z = float(nx), float(nx * ny)
        self.bounds = (float(nx - 1), float(ny - 1), float(nz - 1))

    def __call__(self, q: Tensor, offset: Tensor | None = None) -> Tensor:
        u = torch.addcmul(self.offset, q, self.scale).round_()
        # each coordinate clamped to its scalar bound (a clamp to per-column tensor bounds over
        # 3-wide rows costs five times as much), then x + nx y + nx ny z: exact in floating point
        # (integers), and faster than a product with the strides over 3-wide rows
        (bx, by, bz) = self.bounds
        x, y, z = u[..., 0].clamp(0.0, bx), u[..., 1].clamp(0.0, by), u[..., 2].clamp(0.0, bz)
        flat = torch.add(x, y, alpha=self.stride_y).add_(z, alpha=self.stride_z)
        if offset is not None:
            flat += offset
        return flat.long()


FIELD_MARGIN = 0.04  # m: how far the closest-point grid reaches beyond the cloud's bounding box


@dataclass
class ObjectField:
    """Approximate closest point of the object cloud R for any query point.

    Each cell of a grid around the object stores the point of R in the nearest occupied cell (an
    exact Euclidean distance transform, ``scipy.ndimage``). Queries read their nearest cell, so
    within the grid the result is the true nearest neighbour up to about one cell; queries outside
    are clamped to the grid's border, which still points them at the side of the object they face.
    """

    points: Float[Tensor, "N 3"]
    spec: GridSpec
    index: Int[Tensor, " C"]

    def __post_init__(self):
        self._indexer = _Indexer(self.spec, self.points.device, self.points.dtype)
        self._cell_points = self.points[self.index]  # (C, 3): the closest point of every cell, one gather per query

    @staticmethod
    def build(
        points: np.ndarray, device: torch.device, dtype: torch.dtype, voxel: float = 0.004, margin: float = FIELD_MARGIN
    ) -> "ObjectField":
        lo, hi = points.min(0), points.max(0)
        g = _EDTGrid(points, GridSpec.around(lo, hi, voxel, margin))
        return ObjectField(
            points=torch.as_tensor(points, dtype=dtype, device=device),
            spec=g.spec,
            index=torch.as_tensor(g.index, device=device),
        )

    def nearest_index(self, q: Float[Tensor, "... 3"]) -> Int[Tensor, "..."]:
        return take_flat(self.index, self._indexer(q))

    def nearest(self, q: Float[Tensor, "... 3"]) -> Float[Tensor, "... 3"]:
        """Closest object point of each query point."""
        flat = self._indexer(q)
        return torch.index_select(self._cell_points, 0, flat.reshape(-1)).view(*flat.shape, 3)


@dataclass
class SweptField:
    """Lower bounds of a :class:`StackedField` along an approach: cell ``(x, y, z)``, for ``z``
    from ``-below`` up (points behind the grid that the approach brings into it), holds the
    smallest nearest-cell value at ``(x, y, z + s)`` over the shifts ``s`` (clamped to the grid, as
    a lookup is). A lookup of the shifted point itself may round to the z-neighbour of that cell,
    which differs by at most ``step``: a point whose bound is ``≥ m + step`` reads ``≥ m`` at
    every shift."""

    values: Tensor  # (P * cells,) stacked like the grids, z starting at -below
    below: int  # cells the grids are extended by below z = 0
    cells: int  # cells per preshape
    step: float  # largest change between z-neighbouring cells of the grids


@dataclass
class StackedField:
    """Per-preshape grids (SDF values or nearest-S indices) stacked along one flat axis.

    The thesis spreads the preshapes' SDFs apart in space with a constant offset so that one
    lookup serves all of them (§3.3.5); stacking the grids and offsetting the flat cell index by
    ``preshape × cells`` is the same idea without the geometry.
    """

    spec: GridSpec
    values: Tensor  # (P * cells,)
    cells: int

    @staticmethod
    def of(spec: GridSpec, grids: Tensor, dtype: torch.dtype = torch.float32) -> "StackedField":
        P = grids.shape[0]
        return StackedField(spec, grids.reshape(P, -1).reshape(-1).contiguous(), int(grids[0].numel()))

    def indexer(self, dtype: torch.dtype) -> _Indexer:
        key = str(dtype)
        cache = self.__dict__.setdefault("_indexers", {})
        if key not in cache:
            cache[key] = _Indexer(self.spec, self.values.device, dtype)
        return cache[key]

    def lookup(self, points_grip: Float[Tensor, "... 3"], preshape: Int[Tensor, "..."]) -> Tensor:
        """Nearest-cell value for points in the gripper frame (clamped to the grid border)."""
        offset = (preshape * self.cells).to(points_grip.dtype)
        return take_flat(self.values, self.indexer(points_grip.dtype)(points_grip, offset))

    def lookup_frames(
        self, points: Float[Tensor, "M 3"], R: Float[Tensor, "A 3 3"], offset: Float[Tensor, "A 3"], preshape: Int[Tensor, " A"]
    ) -> tuple[Float[Tensor, "A M"], Float[Tensor, "A M 3"]]:
        """Nearest-cell values of points shared by ``A`` frames, the point ``p`` seen from frame
        ``a`` being ``p @ R[a] + offset[a]`` (the scene cloud in each hand's gripper frame).

        One matrix product ``(M, 3) @ (3, 3A)`` with the grid's scale and origin folded into it
        gives every point's cell coordinates in every frame; rounding, clamping and the flat
        index then run over that dense ``(M, 3A)`` block, never over an ``(A, M, 3)`` layout
        whose 3-wide rows defeat the CPU's vector loops. Returns the values ``(A, M)``, a view
        of ``(M, A)``-ordered memory, and the unrounded cell coordinates ``(A, M, 3)``
        (:meth:`cell_to_frame` turns picked ones back into points), a view of ``(M, 3, A)``.
        """
        A, M = R.shape[0], points.shape[0]
        nx, ny, nz = self.spec.shape
        # planar columns: each coordinate is rounded, clamped to its own bound and weighted by its
        # stride over a contiguous (M, A) block
        u = self.frame_cells(points, R, offset, planar=True)  # (M, 3A)
        cell = u.round()
        cx, cy, cz = cell[:, :A].clamp_(0, nx - 1), cell[:, A : 2 * A].clamp_(0, ny - 1), cell[:, 2 * A :].clamp_(0, nz - 1)
        flat = torch.add(cx, cy, alpha=nx).add_(cz, alpha=nx * ny).add_((preshape * self.cells).to(points.dtype))
        vals = take_flat(self.values, flat.long())
        return vals.T, u.view(M, 3, A).permute(2, 0, 1)

    def frame_cells(
        self, points: Float[Tensor, "M 3"], R: Float[Tensor, "A 3 3"], offset: Float[Tensor, "A 3"], planar: bool = False
    ) -> Float[Tensor, "M 3A"]:
        """Unrounded cell coordinates of ``points @ R[a] + offset[a]`` for every frame ``a``, as
        one ``(M, 3A)`` block: point ``m``'s coordinates in frame ``a`` at columns ``3a..3a+2``,
        or with ``planar`` at columns ``a``, ``A + a`` and ``2A + a`` (x of every frame, then y,
        then z)."""
        A = R.shape[0]
        idx = self.indexer(points.dtype)
        bias = torch.addcmul(idx.offset, offset, idx.scale)  # (A, 3): (offset − origin) / voxel
        W = R * idx.scale  # (A, 3, 3): W[a, k, i], input coordinate k to cell coordinate i
        if planar:
            return torch.addmm(bias.T.reshape(1, 3 * A), points, W.permute(1, 2, 0).reshape(3, 3 * A))
        return torch.addmm(bias.reshape(1, 3 * A), points, W.permute(1, 0, 2).reshape(3, 3 * A))

    def border_min(self) -> float:
        """Smallest value on the faces of any of the stacked grids: what a point outside the grid
        reads (it is clamped to the border), so a test ``value < m`` with ``m`` at most this
        never fires outside the grid."""
        cache = self.__dict__.setdefault("_border_min", {})
        if "v" not in cache:
            nx, ny, nz = self.spec.shape
            v = self.values.view(-1, nz, ny, nx)
            faces = [v[:, 0], v[:, -1], v[:, :, 0], v[:, :, -1], v[:, :, :, 0], v[:, :, :, -1]]
            cache["v"] = float(min(f.min() for f in faces))
        return cache["v"]

    def swept(self, shifts: tuple[int, ...]) -> "SweptField":
        """The grids as a hand moved back along its approach meets them (:class:`SweptField`;
        ``shifts``: how far back, in cells along +z of the grid; memoised)."""
        cache = self.__dict__.setdefault("_swept", {})
        if shifts not in cache:
            if not shifts or min(shifts) < 0:
                raise ValueError(f"swept fields are for shifts back along the approach (≥ 0 cells), got {shifts!r}")
            nx, ny, nz = self.spec.shape
            V = self.values.view(-1, nz, ny, nx)
            below = max(shifts) + 2  # a shift rounds by up to half a cell, the point's cell by another half
            # z from -below to nz - 1 + max(shifts), the grid's first and last layers repeated (the clamp)
            padded = torch.cat([V[:, :1].expand(-1, below, -1, -1), V, V[:, -1:].expand(-1, max(shifts), -1, -1)], dim=1)
            low = padded[:, shifts[0] : shifts[0] + nz + below].clone()
            for s in shifts[1:]:
                torch.minimum(low, padded[:, s : s + nz + below], out=low)
            step = float((V[:, 1:] - V[:, :-1]).abs().max()) if nz > 1 else 0.0
            cache[shifts] = SweptField(low.reshape(-1).contiguous(), below, int(low[0].numel()), step)
        return cache[shifts]

    def cell_to_frame(self, u: Float[Tensor, "... 3"]) -> Float[Tensor, "... 3"]:
        """Points in the grid's frame from cell coordinates (:meth:`lookup_frames`)."""
        idx = self.indexer(u.dtype)
        return (u - idx.offset) / idx.scale

    def trilinear(self, points_grip: Float[Tensor, "M 3"], preshape: Int[Tensor, " M"]) -> Float[Tensor, " M"]:
        """Trilinear value (distance fields), plus the distance to the grid box outside it."""
        dt, dev = points_grip.dtype, points_grip.device
        nx, ny, nz = self.spec.shape
        o = torch.as_tensor(self.spec.origin, dtype=dt, device=dev)
        up = torch.as_tensor(np.asarray(self.spec.shape) - 1, dtype=dt, device=dev)
        u = (points_grip - o) / self.spec.voxel
        uc = torch.minimum(torch.maximum(u, torch.zeros_like(up)), up)
        excess = (u - uc).norm(dim=-1) * self.spec.voxel
        i0 = torch.minimum(uc.floor(), up - 1).long()
        f = uc - i0.to(dt)
        base = ((i0[:, 2] * ny + i0[:, 1]) * nx + i0[:, 0]) + preshape * self.cells
        v = self.values
        fx, fy, fz = f.unbind(-1)
        sy, sz = nx, nx * ny
        t = take_flat
        c00 = torch.lerp(t(v, base), t(v, base + 1), fx)
        c01 = torch.lerp(t(v, base + sy), t(v, base + sy + 1), fx)
        c10 = torch.lerp(t(v, base + sz), t(v, base + sz + 1), fx)
        c11 = torch.lerp(t(v, base + sz + sy), t(v, base + sz + sy + 1), fx)
        return torch.lerp(torch.lerp(c00, c01, fy), torch.lerp(c10, c11, fy), fz) + excess


# ---------------------------------------------------------------------------------------------
# losses and gradients


def transform(theta: Float[Tensor, "J 7"], points: Float[Tensor, "J N 3"], R: Tensor | None = None) -> Float[Tensor, "J N 3"]:
    """``R(q) p + t`` per particle (``R (J, 3, 3)`` when already computed)."""
    R = Q.to_rotmat(theta[:, 3:]) if R is None else R
    return torch.baddbmm(theta[:, None, :3], points, R.transpose(1, 2))


def shared_points_local(points: Float[Tensor, "M 3"], R: Float[Tensor, "A 3 3"], offset: Float[Tensor, "A 3"]) -> Float[Tensor, "A M 3"]:
    """``offset[a] + points @ R[a]`` for every ``a``: points shared by all particles (the scene
    cloud seen from each hand), as one matrix product ``(M, 3) @ (3, 3A)`` — a batch of ``A``
    products with a 3 × 3 matrix is several times slower on the CPU, and so is adding a
    per-particle offset to an ``(A, M, 3)`` layout afterwards. The result is a strided view
    ``(A, M, 3)`` (memory order ``(M, A, 3)``)."""
    A = R.shape[0]
    out = torch.addmm(offset.reshape(1, 3 * A), points, R.permute(1, 0, 2).reshape(3, 3 * A))
    return out.view(points.shape[0], A, 3).permute(1, 0, 2)


def quat_grad_from_moment(q: Float[Tensor, "J 4"], M: Float[Tensor, "J 3 3"]) -> Float[Tensor, "J 4"]:
    """Rotation part of eq. 3.6 from the moment ``M = Σ ŵ e sᵀ`` (see the module docstring)."""
    w, v = q[:, :1], q[:, 1:]
    tau = M.diagonal(dim1=1, dim2=2).sum(-1, keepdim=True)  # (J, 1)
    c = torch.stack([M[:, 2, 1] - M[:, 1, 2], M[:, 0, 2] - M[:, 2, 0], M[:, 1, 0] - M[:, 0, 1]], dim=-1)
    Mv = (M @ v.unsqueeze(-1)).squeeze(-1)
    MTv = (M.transpose(1, 2) @ v.unsqueeze(-1)).squeeze(-1)
    gw = 2.0 * (w * tau + (v * c).sum(-1, keepdim=True))
    gv = 2.0 * (-tau * v + MTv + Mv + w * c)
    return torch.cat([gw, gv], dim=-1)


def pair_grad(
    theta: Float[Tensor, "J 7"], s_local: Float[Tensor, "J N 3"], e: Float[Tensor, "J N 3"], w: Float[Tensor, "J N"]
) -> Float[Tensor, "J 7"]:
    """Gradient of ``½ Σ w_i ‖e_i‖²`` for residuals ``e = R s + t − r`` (eqs. 2.27-2.28)."""
    g_t = (w.unsqueeze(-1) * e).sum(1)
    M = torch.bmm((w.unsqueeze(-1) * e).transpose(1, 2), s_local)  # Σ_n w e sᵀ
    return torch.cat([g_t, quat_grad_from_moment(theta[:, 3:], M)], dim=-1)


def _com_term(theta: Tensor, com: Tensor, com_radius: float | None) -> tuple[Tensor, Tensor]:
    """``L_com (J,)`` (eq. 3.4, saturating beyond ``com_radius``) and its gradient's half ``(J, 3)``."""
    e_com = theta[:, :3] - com  # TCP - CoM
    d2 = (e_com * e_com).sum(-1)
    if com_radius is None:
        return d2, e_com
    r2 = com_radius * com_radius
    fall = torch.exp(-d2 / r2)
    return r2 * (1.0 - fall), e_com * fall[:, None]


def matching_loss_and_grad(
    theta: Float[Tensor, "J 7"],
    S: Float[Tensor, "J N 3"],
    weights: Float[Tensor, "J N"],
    field: ObjectField,
    com: Float[Tensor, "3"],
    w_com: float,
    w_ct: float,
    R: Tensor | None = None,
    com_radius: float | None = None,
    viewpoint: Tensor | None = None,
    occluded_weight: float = 1.0,
    with_grad: bool = True,
) -> tuple[Float[Tensor, " J"], Float[Tensor, " J"], Float[Tensor, "J 7"] | None]:
    """``L = w_com L_com + w_ct L_ct`` (eq. 3.2 / 4.2) and the gradient of ``½ L`` (eqs. 3.5-3.6).

    ``S`` is each particle's inner-surface cloud in its TCP frame, so the TCP is the origin and
    ``L_com = ‖t − CoM‖²`` (eq. 3.4). ``weights`` select the mini-batch of pairs (zero = unused).

    ``com_radius`` (m) makes the CoM term saturate: ``L_com = r² (1 − exp(−‖t − CoM‖² / r²))``,
    the thesis's quadratic near the CoM, flat far from it. On an object wider than the hand the
    CoM cannot be reached, and the quadratic would drag every particle off the rim or handle it
    matches towards the middle of the object (a bowl: into the air above its bottom).

    ``viewpoint`` (3,) and ``occluded_weight``: a single view sees one side of the object, so an
    inner-surface point that lies *behind* the surface point it is paired with (farther from the
    sensor along that point's camera ray) is looking for a surface nobody saw — the back of a box
    — and its pair is the nearest visible point instead, the top edge. Those pairs count
    ``occluded_weight`` times (1: the thesis; 0: they do not pull).

    Returns:
        total loss ``(J,)``, contact loss ``L_ct (J,)``, gradient ``(J, 7)`` (None with
        ``with_grad=False``: the loss alone, for a gradient-free optimiser).
    """
    Sw = transform(theta, S, R)  # (J, N, 3) in the object frame
    r = field.nearest(Sw)  # (J, N, 3) closest object points
    e = Sw - r
    if viewpoint is not None and occluded_weight != 1.0:
        behind = (e * (r - viewpoint)).sum(-1) > 0  # (J, N): s is beyond r along r's camera ray
        weights = torch.where(behind, weights * occluded_weight, weights)
    wn = weights / weights.sum(1, keepdim=True).clamp_min(1e-12)
    L_ct = (wn * (e * e).sum(-1)).sum(1)
    L_com, g_com = _com_term(theta, com, com_radius)
    if not with_grad:
        return w_com * L_com + w_ct * L_ct, L_ct, None
    g = pair_grad(theta, S, e, wn * w_ct)
    g[:, :3] += w_com * g_com
    return w_com * L_com + w_ct * L_ct, L_ct, g


def matching_loss_and_grad_blocks(
    theta: Float[Tensor, "J 7"],
    S: Float[Tensor, "B N 3"],
    weights: Float[Tensor, "B N"],
    keep: Bool[Tensor, "J N"] | None,
    field: ObjectField,
    com: Float[Tensor, "3"],
    w_com: float,
    w_ct: float,
    R: Float[Tensor, "J 3 3"],
    com_radius: float | None = None,
    viewpoint: Tensor | None = None,
    occluded_weight: float = 1.0,
) -> tuple[Float[Tensor, " J"], Float[Tensor, " J"], Float[Tensor, "J 7"]]:
    """:func:`matching_loss_and_grad` for particles in ``B`` contiguous blocks of ``n`` that share
    their inner surface ``S[b]`` (a plan's preshapes), with the mini-batch ``keep`` (particle ×
    point, None: every pair) on top of the surface's ``weights``; the same loss and gradient.

    Each block's surface is moved by all of its particles' poses in one matrix product
    ``(N, 3) @ (3, 3n)``, and the moments ``Σ w e sᵀ`` come out of one product per block: the
    per-particle batches of 3 × 3 products that :func:`matching_loss_and_grad` runs cost ten
    times as much on the CPU. The pairs are laid out ``(B, N, n, 3)`` throughout.
    """
    J = theta.shape[0]
    B, N, _ = S.shape
    n = J // B
    # X[b, k, 3j + i] = R_j[i, k]: one product gives every particle's R s + t, (B, N, 3n)
    X = R.view(B, n, 3, 3).permute(0, 3, 1, 2).reshape(B, 3, 3 * n)
    Sw = torch.baddbmm(theta[:, :3].reshape(B, 1, 3 * n), S, X).view(B, N, n, 3)
    r = field.nearest(Sw)
    e = Sw - r
    w = weights[:, :, None].expand(B, N, n)
    if keep is not None:
        mb = w * keep.view(B, n, N).transpose(1, 2).contiguous()
        w = torch.where(mb.sum(1, keepdim=True) > 0, mb, w)  # never an empty batch
    if viewpoint is not None and occluded_weight != 1.0:
        behind = (e * (r - viewpoint)).sum(-1) > 0
        w = torch.where(behind, w * occluded_weight, w)
    wn = w / w.sum(1, keepdim=True).clamp_min(1e-12)  # (B, N, n)
    L_ct = (wn * (e * e).sum(-1)).sum(1).reshape(J)
    we = (wn * w_ct)[..., None] * e  # (B, N, n, 3)
    g_t = we.sum(1).reshape(J, 3)
    M = torch.bmm(we.view(B, N, 3 * n).transpose(1, 2), S).view(J, 3, 3)  # Σ_N w e sᵀ per particle
    g = torch.cat([g_t, quat_grad_from_moment(theta[:, 3:], M)], dim=-1)
    L_com, g_com = _com_term(theta, com, com_radius)
    g[:, :3] += w_com * g_com
    return w_com * L_com + w_ct * L_ct, L_ct, g


# ---------------------------------------------------------------------------------------------
# collisions


@dataclass
class CollisionResult:
    """Which particles collide and the gradient that moves them out (eq. 3.7)."""

    colliding: Bool[Tensor, " J"]  # any object point inside the hand
    grad: Float[Tensor, "J 7"]  # gradient of ½ L_col (zero for free particles)
    loss: Float[Tensor, " J"]  # L_col (zero for free particles)
    depth: Float[Tensor, " J"]  # most negative SDF value seen (0 when free), metres


def collide(
    theta: Float[Tensor, "J 7"],
    preshape: Int[Tensor, " J"],
    tcp: Float[Tensor, "P 3"],
    points_obj: Float[Tensor, "M 3"],
    sdf: StackedField,
    nn: StackedField,
    S: Float[Tensor, "P Ns 3"],
    active: Bool[Tensor, " J"] | None = None,
    margin: float = 0.0,
    R_all: Tensor | None = None,
    with_grad: bool = True,
) -> CollisionResult:
    """Collision test of each particle's hand against ``points_obj`` with the preshape SDFs.

    The points are inverse-transformed into each particle's gripper frame (the thesis's
    ``R'``) and read from the nearest SDF cell. For the colliding points ``r_col`` the nearest
    inner-surface points ``s'`` come from the nearest-S field, and the pairs give the gradient of
    ``L_col = 1/N_col Σ ‖r_col − s'‖²`` through eqs. 2.27-2.28.

    Args:
        active: particles worth testing (e.g. near the object); others count as free.
        margin: a point with SDF below ``margin`` (metres) counts as colliding.
        with_grad: False leaves ``grad`` and ``loss`` at zero (the test and its depth only).
    """
    J = theta.shape[0]
    dev, dt = theta.device, theta.dtype
    grad = torch.zeros(J, 7, dtype=dt, device=dev)
    loss = torch.zeros(J, dtype=dt, device=dev)
    depth = torch.zeros(J, dtype=dt, device=dev)
    colliding = torch.zeros(J, dtype=torch.bool, device=dev)
    idx = torch.arange(J, device=dev) if active is None else active.nonzero().squeeze(-1)
    if idx.numel() == 0:
        return CollisionResult(colliding, grad, loss, depth)
    th = theta[idx]
    R = Q.to_rotmat(th[:, 3:]) if R_all is None else R_all[idx]  # (A, 3, 3)
    pre = preshape[idx]
    # object points in the TCP frame, then the gripper frame: p_grip = Rᵀ (p − t) + tcp
    vals, cells = sdf.lookup_frames(points_obj, R, tcp[pre] - (th[:, None, :3] @ R).squeeze(1), pre)  # (A, M)
    # the values are a view of (M, A)-ordered memory: the tests and reductions below run in that order
    vals, cells = vals.T, cells.permute(1, 0, 2)  # (M, A) contiguous, (M, A, 3)
    # a particle collides when its smallest value is below the margin: one reduction decides it,
    # and the colliding pairs are only looked for when the gradient needs them
    low = vals.amin(0)  # (A,)
    any_hit = low < margin
    if not bool(any_hit.any()):
        return CollisionResult(colliding, grad, loss, depth)
    colliding[idx] = any_hit
    depth[idx] = torch.where(any_hit, low.clamp(max=0.0), torch.zeros_like(low))
    if not with_grad:
        return CollisionResult(colliding, grad, loss, depth)
    hit = vals < margin
    m_col, a_col = hit.nonzero(as_tuple=True)
    # nearest inner-surface point of each colliding object point, both in the gripper frame: the
    # residual e = R (s − tcp) + t − r is R (s − p_grip), so the pairs are summed in the hand's
    # frame and each particle's sums are rotated once, instead of rotating every pair
    pre_k = pre[a_col]
    p_grip = sdf.cell_to_frame(cells[m_col, a_col])  # (K, 3)
    s_idx = nn.lookup(p_grip, pre_k).long()
    Ns = S.shape[1]
    s_grip = torch.index_select(S.reshape(-1, 3), 0, pre_k * Ns + s_idx)  # (K, 3)
    e_l = s_grip - p_grip  # Rᵀ e
    s_local = s_grip - torch.index_select(tcp, 0, pre_k)  # (K, 3) in the TCP frame
    n_col = torch.bincount(a_col, minlength=len(idx)).clamp_min(1).to(dt)  # (A,) colliding points per particle
    we = e_l / torch.index_select(n_col, 0, a_col)[:, None]
    # Σ w e, Σ w e s_localᵀ and Σ w ‖e‖² of every particle in one scatter of 13 columns
    pairs = torch.cat([we, (we[:, :, None] * s_local[:, None, :]).reshape(-1, 9), (we * e_l).sum(-1, keepdim=True)], dim=1)
    A = len(idx)
    sums = torch.zeros(A, 13, dtype=dt, device=dev).index_add_(0, a_col, pairs)
    g_t = (R @ sums[:, :3, None]).squeeze(-1)  # Σ w e
    M = R @ sums[:, 3:12].reshape(A, 3, 3)  # Σ w e s_localᵀ
    grad[idx] = torch.cat([g_t, quat_grad_from_moment(th[:, 3:], M)], dim=-1)
    loss[idx] = sums[:, 12]
    return CollisionResult(colliding, grad, loss, depth)
