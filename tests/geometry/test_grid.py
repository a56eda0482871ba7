import numpy as np
import torch

from shapegrasp.geometry.grid import GridSpec, nearest_cell, trilinear


def test_trilinear_is_exact_for_linear_fields_and_grows_outside():
    spec = GridSpec.around(np.array([-0.1, -0.05, 0.0]), np.array([0.1, 0.05, 0.2]), 0.01, 0.0)
    c = spec.cell_centers()
    vals = (2 * c[..., 0] - 3 * c[..., 1] + 0.5 * c[..., 2] + 1)[None]
    pts = torch.rand(1, 500, 3, dtype=torch.float64) * torch.tensor([0.2, 0.1, 0.2], dtype=torch.float64) + torch.tensor(
        [-0.1, -0.05, 0.0], dtype=torch.float64
    )
    ref = 2 * pts[..., 0] - 3 * pts[..., 1] + 0.5 * pts[..., 2] + 1
    inside = torch.all((pts >= torch.tensor(spec.origin)) & (pts <= torch.tensor(spec.upper)), dim=-1)
    out = trilinear(vals, spec, pts, outside_grows=False)
    assert torch.allclose(out[inside], ref[inside], atol=1e-9)
    far = torch.tensor([[[1.0, 0.0, 0.1]]], dtype=torch.float64)
    border = trilinear(vals, spec, torch.tensor([[[spec.upper[0], 0.0, 0.1]]], dtype=torch.float64))
    assert torch.allclose(trilinear(vals, spec, far) - border, torch.tensor([[1.0 - spec.upper[0]]], dtype=torch.float64))


def test_nearest_cell_index_layout():
    spec = GridSpec((0.0, 0.0, 0.0), 0.1, (3, 4, 5))
    p = torch.tensor([[0.21, 0.09, 0.38], [-5.0, 9.0, 0.0]])
    idx = nearest_cell(spec, p)
    assert idx.tolist() == [(4 * 4 + 1) * 3 + 2, (0 * 4 + 3) * 3 + 0]
