"""The handful of array operations the geometry kernel needs, for torch tensors and numpy arrays
alike: each function looks at its first array argument and answers in kind. This is what lets
:mod:`shapegrasp.geometry.quaternion` and :mod:`shapegrasp.geometry.transforms` serve the
planners (torch, batched, on any device) and the simulator and file formats (numpy, float64)
with the same code."""

from __future__ import annotations

import numpy as np
import torch


def is_np(x) -> bool:
    return not isinstance(x, torch.Tensor)


def stack(xs, axis: int = -1):
    return np.stack(xs, axis=axis) if is_np(xs[0]) else torch.stack(xs, dim=axis)


def cat(xs, axis: int = -1):
    if any(not is_np(x) for x in xs):
        return torch.cat(xs, dim=axis)
    return np.concatenate(xs, axis=axis)


def unbind(x, axis: int = -1):
    return tuple(np.moveaxis(x, axis, 0)) if is_np(x) else x.unbind(axis)


def norm(x, keepdim: bool = False):
    """Euclidean norm over the last axis."""
    return np.linalg.norm(x, axis=-1, keepdims=keepdim) if is_np(x) else x.norm(dim=-1, keepdim=keepdim)


def sum_last(x, keepdim: bool = False):
    return x.sum(axis=-1, keepdims=keepdim) if is_np(x) else x.sum(dim=-1, keepdim=keepdim)


def clamp_min(x, v: float):
    return np.maximum(x, v) if is_np(x) else x.clamp_min(v)


def where(cond, a, b, like=None):
    ref = like if like is not None else (a if not np.isscalar(a) else b)
    if is_np(ref):
        return np.where(cond, a, b)
    if not isinstance(a, torch.Tensor):
        a = torch.as_tensor(a, dtype=ref.dtype, device=ref.device)
    if not isinstance(b, torch.Tensor):
        b = torch.as_tensor(b, dtype=ref.dtype, device=ref.device)
    return torch.where(cond, a, b)


def cross(a, b):
    return np.cross(a, b) if is_np(a) else torch.linalg.cross(a, b)


def arange(n: int, like):
    return np.arange(n) if is_np(like) else torch.arange(n, device=like.device)


def atan2(y, x):
    return np.arctan2(y, x) if is_np(y) else torch.atan2(y, x)


def cos(x):
    return np.cos(x) if is_np(x) else torch.cos(x)


def sin(x):
    return np.sin(x) if is_np(x) else torch.sin(x)


def zeros_like(x):
    return np.zeros_like(x) if is_np(x) else torch.zeros_like(x)


def eye4(batch: tuple, like):
    """Identity 4x4 matrices of shape ``(*batch, 4, 4)``."""
    if is_np(like):
        return np.broadcast_to(np.eye(4, dtype=like.dtype), (*batch, 4, 4)).copy()
    return torch.eye(4, dtype=like.dtype, device=like.device).expand(*batch, 4, 4).clone()


def swap_last(x):
    """Transpose of the last two axes."""
    return np.swapaxes(x, -1, -2) if is_np(x) else x.transpose(-1, -2)
