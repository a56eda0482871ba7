import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from shapegrasp.geometry import quaternion as Q

TOL = {torch.float32: 2e-5, torch.float64: 1e-10}

quats = st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(lambda v: sum(x * x for x in v) > 1e-3)
vecs = st.lists(st.floats(-2, 2, allow_nan=False), min_size=3, max_size=3)


def unit(v, dtype=torch.float64):
    return Q.normalize(torch.tensor(v, dtype=dtype))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@settings(max_examples=60, deadline=None)
@given(a=quats, b=quats, c=quats)
def test_multiply_is_associative_and_conjugate_inverts(dtype, a, b, c):
    p, q, r = unit(a, dtype), unit(b, dtype), unit(c, dtype)
    lhs = Q.multiply(Q.multiply(p, q), r)
    rhs = Q.multiply(p, Q.multiply(q, r))
    assert torch.allclose(lhs, rhs, atol=TOL[dtype] * 10)
    ident = Q.multiply(q, Q.conjugate(q))
    assert torch.allclose(ident, Q.identity(dtype=dtype), atol=TOL[dtype] * 10)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@settings(max_examples=60, deadline=None)
@given(a=quats, v=vecs)
def test_rotate_matches_rotation_matrix_and_scipy(dtype, a, v):
    q = unit(a, dtype)
    vt = torch.tensor(v, dtype=dtype)
    R = Q.to_rotmat(q)
    assert torch.allclose(Q.rotate(q, vt), R @ vt, atol=TOL[dtype] * 10)
    # scipy uses (x, y, z, w): the explicit conversion is the only crossing point.
    R_sp = Rotation.from_quat(Q.wxyz_to_xyzw(q.double()).numpy()).as_matrix()
    assert np.allclose(R.double().numpy(), R_sp, atol=TOL[dtype] * 10)
    assert torch.allclose(R @ R.T, torch.eye(3, dtype=dtype), atol=TOL[dtype] * 10)
    assert abs(float(torch.linalg.det(R)) - 1) < TOL[dtype] * 10


@settings(max_examples=80, deadline=None)
@given(a=quats)
def test_rotmat_round_trip_recovers_q_up_to_sign(a):
    q = unit(a)
    back = Q.from_rotmat(Q.to_rotmat(q))
    assert back[0] >= 0
    err = min(float((back - q).abs().max()), float((back + q).abs().max()))  # q and -q are one rotation
    assert err < 1e-9


@pytest.mark.parametrize("angle", [0.0, 1e-7, 1e-3, 0.5, math.pi / 2, math.pi - 1e-6, math.pi])
@pytest.mark.parametrize("axis", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, -2, 0.5)])
def test_edge_angles_axis_angle_round_trip(angle, axis):
    ax = torch.tensor(axis, dtype=torch.float64)
    q = Q.from_axis_angle(ax, torch.tensor(angle, dtype=torch.float64))
    ref = Rotation.from_rotvec(np.asarray(axis) / np.linalg.norm(axis) * angle)
    assert np.allclose(Q.to_rotmat(q).numpy(), ref.as_matrix(), atol=1e-10)
    assert np.allclose(Q.to_rotmat(Q.from_rotmat(Q.to_rotmat(q))).numpy(), ref.as_matrix(), atol=1e-9)
    _, back_angle = Q.to_axis_angle(q)
    assert abs(float(back_angle) - angle) < 1e-8
    assert abs(float(Q.geodesic_angle(q, Q.identity(dtype=torch.float64))) - angle) < 1e-8


def test_scipy_xyzw_round_trip_is_exact():
    q = Q.random_unit(50, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    assert torch.equal(Q.xyzw_to_wxyz(Q.wxyz_to_xyzw(q)), q)
    sp = Rotation.from_quat(Q.wxyz_to_xyzw(q).numpy())
    back = Q.xyzw_to_wxyz(torch.from_numpy(sp.as_quat(canonical=False)))
    assert torch.allclose(Q.canonical(back), Q.canonical(q), atol=1e-12)


def test_geodesic_angle_matches_scipy_and_ignores_sign():
    g = torch.Generator().manual_seed(1)
    p = Q.random_unit(200, generator=g, dtype=torch.float64)
    q = Q.random_unit(200, generator=g, dtype=torch.float64)
    ours = Q.geodesic_angle(p, q).numpy()
    rel = Rotation.from_quat(Q.wxyz_to_xyzw(q).numpy()).inv() * Rotation.from_quat(Q.wxyz_to_xyzw(p).numpy())
    assert np.allclose(ours, rel.magnitude(), atol=1e-9)
    assert torch.allclose(Q.geodesic_angle(-p, q), Q.geodesic_angle(p, q), atol=1e-12)


def test_random_unit_is_uniform_and_seeded():
    a = Q.random_unit(20000, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    b = Q.random_unit(20000, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    assert torch.equal(a, b)
    assert torch.allclose(a.norm(dim=-1), torch.ones(20000, dtype=torch.float64))
    # For uniform rotations every quaternion component has E[q_i^2] = 1/4 and the rotated
    # z axis is uniform on the sphere (mean ~ 0).
    assert torch.allclose((a * a).mean(0), torch.full((4,), 0.25, dtype=torch.float64), atol=0.01)
    z = Q.rotate(a, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand(20000, 3))
    assert z.mean(0).abs().max() < 0.02


def test_batched_shapes_are_kept():
    q = Q.random_unit(2, 3, 5, generator=torch.Generator().manual_seed(0))
    assert Q.to_rotmat(q).shape == (2, 3, 5, 3, 3)
    assert Q.from_rotmat(Q.to_rotmat(q)).shape == (2, 3, 5, 4)
    assert Q.multiply(q, q[:, :1]).shape == (2, 3, 5, 4)
    assert Q.rotate(q, torch.zeros(2, 3, 5, 3)).shape == (2, 3, 5, 3)


def test_to_rotmat_gradcheck():
    q = Q.random_unit(4, generator=torch.Generator().manual_seed(0), dtype=torch.float64).requires_grad_()
    assert torch.autograd.gradcheck(Q.to_rotmat, (q,))
    v = torch.randn(4, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    assert torch.autograd.gradcheck(lambda q: Q.rotate(q, v), (q,))
