import numpy as np
import pytest
import torch

from shapegrasp.geometry import quaternion as Q
from shapegrasp.geometry import transforms as T


def random_poses(n, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    t = torch.randn(n, 3, generator=g, dtype=dtype) * 0.3
    return T.make_pose(t, Q.random_unit(n, generator=g, dtype=dtype))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_pose_matrix_round_trip(dtype):
    p = random_poses(64, dtype=dtype)
    back = T.matrix_to_pose(T.pose_to_matrix(p))
    assert torch.allclose(back[:, :3], p[:, :3], atol=1e-6)
    assert torch.allclose(Q.canonical(back[:, 3:]), Q.canonical(p[:, 3:]), atol=1e-5 if dtype == torch.float32 else 1e-10)


def test_transform_points_matches_homogeneous_matrix():
    p = random_poses(8)
    pts = torch.randn(8, 100, 3, dtype=torch.float64)
    M = T.pose_to_matrix(p)
    ref = (M[:, None, :3, :3] @ pts[..., None]).squeeze(-1) + M[:, None, :3, 3]
    assert torch.allclose(T.transform_points(p, pts), ref, atol=1e-12)
    shared = torch.randn(50, 3, dtype=torch.float64)
    assert T.transform_points(p, shared).shape == (8, 50, 3)


def test_inverse_and_compose():
    a, b = random_poses(16, 1), random_poses(16, 2)
    pts = torch.randn(16, 30, 3, dtype=torch.float64)
    assert torch.allclose(T.inverse_transform_points(a, T.transform_points(a, pts)), pts, atol=1e-12)
    assert torch.allclose(T.transform_points(T.invert_pose(a), pts), T.inverse_transform_points(a, pts), atol=1e-12)
    ab = T.compose_poses(a, b)
    assert torch.allclose(T.transform_points(ab, pts), T.transform_points(a, T.transform_points(b, pts)), atol=1e-12)
    ident = T.compose_poses(a, T.invert_pose(a))
    assert torch.allclose(ident[:, :3], torch.zeros(16, 3, dtype=torch.float64), atol=1e-12)
    assert torch.allclose(Q.canonical(ident[:, 3:]), Q.identity(16, dtype=torch.float64), atol=1e-12)


def test_translate_along_local_moves_back_along_approach():
    p = random_poses(10)
    back = T.translate_along_local(p, torch.tensor([0.0, 0.0, -0.15], dtype=torch.float64))
    z_axis = Q.rotate(p[:, 3:], torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand(10, 3))
    assert torch.allclose(back[:, :3], p[:, :3] - 0.15 * z_axis, atol=1e-12)
    assert torch.equal(back[:, 3:], p[:, 3:])
    assert np.allclose((p[:, :3] - back[:, :3]).norm(dim=-1).numpy(), 0.15)
