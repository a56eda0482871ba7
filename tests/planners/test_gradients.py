"""Analytic gradients (eqs. 3.5-3.7) against autograd, in float64."""

import torch

from shapegrasp.geometry import quaternion as Q
from shapegrasp.planners.matching import pair_grad, quat_grad_from_moment

torch.manual_seed(0)


def quadratic_rotmat(q):
    """R(q) = (w² − v·v) I + 2 v vᵀ + 2 w [v]×: the homogeneous form eq. 3.6 differentiates.

    It equals ``to_rotmat`` on unit quaternions; off the unit sphere the two extensions differ
    only along q itself, which the update's renormalisation removes (see the tangent test).
    """
    w, v = q[:, :1, None], q[:, 1:]
    I = torch.eye(3, dtype=q.dtype).expand(len(q), 3, 3)
    vx = torch.zeros(len(q), 3, 3, dtype=q.dtype)
    vx[:, 0, 1], vx[:, 0, 2], vx[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    vx = vx - vx.transpose(1, 2)
    return (w * w - (v * v).sum(-1)[:, None, None]) * I + 2 * v[:, :, None] * v[:, None, :] + 2 * w * vx


def half_loss(theta, s, r, w, rotmat=quadratic_rotmat):
    """½ Σ w ‖R(q) s + t − r‖²."""
    R = rotmat(theta[:, 3:])
    e = s @ R.transpose(1, 2) + theta[:, None, :3] - r
    return 0.5 * (w * (e * e).sum(-1)).sum()


def random_case(J=5, N=40, dtype=torch.float64):
    g = torch.Generator().manual_seed(1)
    q = Q.random_unit(J, generator=g, dtype=dtype)
    t = torch.randn(J, 3, generator=g, dtype=dtype) * 0.1
    theta = torch.cat([t, q], -1)
    s = torch.randn(J, N, 3, generator=g, dtype=dtype) * 0.05
    r = torch.randn(J, N, 3, generator=g, dtype=dtype) * 0.05
    w = torch.rand(J, N, generator=g, dtype=dtype)
    return theta, s, r, w / w.sum(1, keepdim=True)


def test_pair_gradient_equals_autograd():
    theta, s, r, w = random_case()
    th = theta.clone().requires_grad_()
    (auto,) = torch.autograd.grad(half_loss(th, s, r, w), th)
    R = Q.to_rotmat(theta[:, 3:])
    e = s @ R.transpose(1, 2) + theta[:, None, :3] - r
    ours = pair_grad(theta, s, e, w)
    assert torch.allclose(ours, auto, atol=1e-12, rtol=1e-10)


def test_tangent_gradient_matches_autograd_through_to_rotmat():
    theta, s, r, w = random_case()
    th = theta.clone().requires_grad_()
    (auto,) = torch.autograd.grad(half_loss(th, s, r, w, rotmat=Q.to_rotmat), th)
    R = Q.to_rotmat(theta[:, 3:])
    e = s @ R.transpose(1, 2) + theta[:, None, :3] - r
    ours = pair_grad(theta, s, e, w)
    q = theta[:, 3:]
    tangent = lambda g: g - (g * q).sum(-1, keepdim=True) * q  # noqa: E731
    assert torch.allclose(tangent(ours[:, 3:]), tangent(auto[:, 3:]), atol=1e-12)


def test_autograd_of_the_loss_passes_gradcheck():
    theta, s, r, w = random_case(J=2, N=6)
    th = theta.clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda x: half_loss(x, s, r, w), (th,))


def test_moment_formula_gradcheck_at_edge_angles():
    # rotations of 0 and almost π, where quaternion code usually breaks
    axes = torch.tensor([[1.0, 0, 0], [0, 0, 1.0], [1.0, 1.0, 0]], dtype=torch.float64)
    for angle in (0.0, 1e-6, torch.pi - 1e-6, torch.pi):
        q = Q.from_axis_angle(axes, torch.full((3,), angle, dtype=torch.float64))
        theta = torch.cat([torch.zeros(3, 3, dtype=torch.float64), q], -1)
        _, s, r, w = random_case(J=3, N=10)
        th = theta.clone().requires_grad_()
        (auto,) = torch.autograd.grad(half_loss(th, s, r, w), th)
        R = quadratic_rotmat(q)
        e = s @ R.transpose(1, 2) - r
        M = torch.einsum("jn,jna,jnb->jab", w, e, s)
        assert torch.allclose(quat_grad_from_moment(q, M), auto[:, 3:], atol=1e-12)


def test_matching_gradient_equals_autograd_with_fixed_pairs():
    from shapegrasp.planners.matching import ObjectField, matching_loss_and_grad

    theta, s, _, w = random_case(J=4, N=30)
    pts = torch.randn(300, 3, generator=torch.Generator().manual_seed(2), dtype=torch.float64) * 0.05
    field = ObjectField.build(pts.numpy(), torch.device("cpu"), torch.float64)
    com = torch.tensor([0.01, -0.02, 0.03], dtype=torch.float64)
    L, L_ct, g = matching_loss_and_grad(theta, s, w, field, com, 0.03, 0.97)
    # pairs as the field chose them, then held fixed
    R = Q.to_rotmat(theta[:, 3:])
    r = field.nearest(s @ R.transpose(1, 2) + theta[:, None, :3])
    th = theta.clone().requires_grad_()
    total = 0.97 * half_loss(th, s, r, w) + 0.03 * 0.5 * ((th[:, :3] - com) ** 2).sum()
    (auto,) = torch.autograd.grad(total, th)
    assert torch.allclose(g, auto, atol=1e-12, rtol=1e-10)
    assert torch.allclose(L, 0.03 * ((theta[:, :3] - com) ** 2).sum(-1) + 0.97 * L_ct)


def test_collision_gradient_equals_autograd_of_L_col():
    """Eq. 3.7 with the colliding points and their nearest inner-surface points held fixed."""
    from shapegrasp.grippers import load_gripper
    from shapegrasp.planners.matching import StackedField, collide

    g = load_gripper("franka")
    t = g.tensors(dtype=torch.float64)
    sdf = StackedField.of(t.sdf_grid, t.sdf)
    nn = StackedField.of(t.nn_grid, t.nn_index)
    # an object point cloud that pokes into the palm and a finger of preshape 0
    p = g.preshapes[0]
    pts_grip = torch.as_tensor(p.points_G[::7] - 0.003 * p.normals_G[::7], dtype=torch.float64)
    theta = torch.tensor([[0.01, 0.02, 0.3, 1.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    theta[:, 3:] = Q.normalize(theta[:, 3:] + 0.1)
    pre = torch.zeros(1, dtype=torch.long)
    tcp = t.tcp
    # points in the object frame: p_obj = R (p_grip − tcp) + t
    R = Q.to_rotmat(theta[:, 3:])[0]
    pts_obj = (pts_grip - tcp[0]) @ R.T + theta[0, :3]
    col = collide(theta, pre, tcp, pts_obj, sdf, nn, t.S, margin=0.0)
    assert bool(col.colliding[0]) and col.loss[0] > 0
    # autograd with the same pairs
    local = (pts_obj - theta[0, :3]) @ R + tcp[0]
    hit = sdf.lookup(local, torch.zeros(len(local), dtype=torch.long)) < 0
    s_idx = nn.lookup(local[hit], torch.zeros(int(hit.sum()), dtype=torch.long)).long()
    s_local = t.S[0, s_idx] - tcp[0]
    th = theta.clone().requires_grad_()
    Rq = quadratic_rotmat(th[:, 3:])[0]
    e = s_local @ Rq.T + th[0, :3] - pts_obj[hit]
    L = 0.5 * (e * e).sum(-1).mean()
    (auto,) = torch.autograd.grad(L, th)
    assert torch.allclose(col.grad, auto, atol=1e-12)
