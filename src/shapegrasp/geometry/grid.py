"""Regular 3-D grids: trilinear lookup and nearest-cell lookup, batched.

Grids store values as ``(B, nz, ny, nx)`` tensors (z slowest), sampled at cell centres
``origin + voxel * (ix, iy, iz)``. Lookups go through :func:`torch.nn.functional.grid_sample`,
which is trilinear, differentiable in the query points and the same code on CPU and CUDA.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from jaxtyping import Float, Int
from torch import Tensor

__all__ = ["GridSpec", "trilinear", "nearest_cell"]


@dataclass(frozen=True)
class GridSpec:
    """Geometry of a regular grid.

    Attributes:
        origin: centre of cell (0, 0, 0), metres.
        voxel: edge length of a cell, metres.
        shape: number of cells ``(nx, ny, nz)``.
    """

    origin: tuple[float, float, float]
    voxel: float
    shape: tuple[int, int, int]

    @staticmethod
    def around(lo: np.ndarray, hi: np.ndarray, voxel: float, margin: float) -> "GridSpec":
        """The smallest grid with cell size ``voxel`` covering ``[lo - margin, hi + margin]``."""
        lo = np.asarray(lo, dtype=np.float64) - margin
        hi = np.asarray(hi, dtype=np.float64) + margin
        n = np.maximum(np.ceil((hi - lo) / voxel).astype(int) + 1, 2)
        return GridSpec(tuple(float(v) for v in lo), float(voxel), tuple(int(v) for v in n))

    @property
    def upper(self) -> np.ndarray:
        """Centre of the last cell."""
        return np.asarray(self.origin) + self.voxel * (np.asarray(self.shape) - 1)

    def cell_centers(self, dtype=torch.float64) -> Float[Tensor, "nz ny nx 3"]:
        """Coordinates of every cell centre, laid out like the value tensors."""
        nx, ny, nz = self.shape
        xs = self.origin[0] + self.voxel * torch.arange(nx, dtype=torch.float64)
        ys = self.origin[1] + self.voxel * torch.arange(ny, dtype=torch.float64)
        zs = self.origin[2] + self.voxel * torch.arange(nz, dtype=torch.float64)
        Z, Y, X = torch.meshgrid(zs, ys, xs, indexing="ij")
        return torch.stack([X, Y, Z], dim=-1).to(dtype)

    def to_dict(self) -> dict:
        return {"origin": list(self.origin), "voxel": self.voxel, "shape": list(self.shape)}

    @staticmethod
    def from_dict(d: dict) -> "GridSpec":
        return GridSpec(tuple(float(v) for v in d["origin"]), float(d["voxel"]), tuple(int(v) for v in d["shape"]))


def _normalized(spec: GridSpec, points: Tensor) -> Tensor:
    origin = torch.as_tensor(spec.origin, dtype=points.dtype, device=points.device)
    extent = torch.as_tensor(spec.upper - np.asarray(spec.origin), dtype=points.dtype, device=points.device)
    return 2.0 * (points - origin) / extent - 1.0


def trilinear(
    values: Float[Tensor, "B nz ny nx"], spec: GridSpec, points: Float[Tensor, "B M 3"], outside_grows: bool = True
) -> Float[Tensor, "B M"]:
    """Trilinear interpolation of grid ``b`` at ``points[b]``.

    Points outside the grid read the nearest border value; with ``outside_grows`` their distance to
    the grid box is added, which keeps a signed distance field positive and increasing out there.
    """
    B, M, _ = points.shape
    g = _normalized(spec, points).reshape(B, M, 1, 1, 3)  # grid_sample wants (x, y, z) order
    out = F.grid_sample(values.unsqueeze(1).to(points.dtype), g, mode="bilinear", padding_mode="border", align_corners=True).reshape(B, M)
    if outside_grows:
        lo = torch.as_tensor(spec.origin, dtype=points.dtype, device=points.device)
        hi = torch.as_tensor(spec.upper, dtype=points.dtype, device=points.device)
        excess = (lo - points).clamp_min(0) + (points - hi).clamp_min(0)  # (B, M, 3)
        out = out + excess.norm(dim=-1)
    return out


def nearest_cell(spec: GridSpec, points: Float[Tensor, "... 3"]) -> Int[Tensor, "..."]:
    """Flat index (into a ``(nz, ny, nx)`` layout) of the cell nearest each point, clamped to the grid."""
    origin = torch.as_tensor(spec.origin, dtype=points.dtype, device=points.device)
    idx = torch.round((points - origin) / spec.voxel).long()
    nx, ny, nz = spec.shape
    ix = idx[..., 0].clamp(0, nx - 1)
    iy = idx[..., 1].clamp(0, ny - 1)
    iz = idx[..., 2].clamp(0, nz - 1)
    return (iz * ny + iy) * nx + ix
