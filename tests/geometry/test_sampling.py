import math

import torch

from shapegrasp.geometry import quaternion as Q
from shapegrasp.geometry import sampling as S

EZ = torch.tensor([0.0, 0.0, 1.0])
EY = torch.tensor([0.0, 1.0, 0.0])


def test_fibonacci_sphere_is_unit_and_balanced():
    p = S.fibonacci_sphere(500)
    assert p.shape == (500, 3)
    assert torch.allclose(p.norm(dim=-1), torch.ones(500), atol=1e-6)
    assert p.mean(0).abs().max() < 0.01


def test_quarter_sphere_faces_robot_and_is_above_table():
    facing = (-1.0, 0.0, 0.0)
    p = S.fibonacci_quarter_sphere(94, facing)
    assert p.shape == (94, 3)
    assert (p[:, 2] >= 0).all()
    assert (p[:, 0] <= 1e-6).all(), "every direction must be on the robot's (-x) side"
    # area-uniform: z is uniform on the hemisphere, so its mean is about 1/2
    assert abs(float(p[:, 2].mean()) - 0.5) < 0.02
    q = S.fibonacci_quarter_sphere(50, (0.0, 1.0, 0.0))
    assert (q[:, 1] >= -1e-6).all()


def test_look_at_rotation_points_z_at_target_with_horizontal_y():
    d = torch.randn(100, 3, generator=torch.Generator().manual_seed(0))
    q = S.look_at_rotation(d)
    z = Q.rotate(q, EZ.expand(100, 3))
    y = Q.rotate(q, EY.expand(100, 3))
    assert torch.allclose(z, d / d.norm(dim=-1, keepdim=True), atol=1e-5)
    assert y[:, 2].abs().max() < 1e-5
    down = S.look_at_rotation(torch.tensor([[0.0, 0.0, -1.0]]))
    assert torch.allclose(Q.rotate(down, EZ[None]), torch.tensor([[0.0, 0.0, -1.0]]), atol=1e-6)


def test_approach_poses_put_tcp_on_sphere_and_face_centre():
    center = torch.tensor([0.1, -0.2, 0.05])
    poses = S.fibonacci_init(40, center, radius=0.1, tcp_offset=0.09)
    assert poses.shape == (40, 7)
    z = Q.rotate(poses[:, 3:], EZ.expand(40, 3))
    tcp = poses[:, :3] + 0.09 * z
    assert torch.allclose((tcp - center).norm(dim=-1), torch.full((40,), 0.1), atol=1e-5)
    to_center = (center - tcp) / (center - tcp).norm(dim=-1, keepdim=True)
    assert torch.allclose(to_center, z, atol=1e-5)
    top = poses[-6:]
    assert torch.allclose(Q.rotate(top[:, 3:], EZ.expand(6, 3)), torch.tensor([0.0, 0.0, -1.0]).expand(6, 3), atol=1e-6)
    yaws = torch.atan2(Q.rotate(top[:, 3:], EY.expand(6, 3))[:, 1], Q.rotate(top[:, 3:], EY.expand(6, 3))[:, 0])
    assert len(set((yaws * 1e3).round().tolist())) == 6


def test_gaussian_mixture_is_seeded_and_near_means():
    means = torch.cat([S.fibonacci_init(3, torch.zeros(3), 0.1, 0.1, n_top_down=0)], 0)
    a = S.gaussian_mixture_init(300, means, 0.01, math.radians(5), generator=torch.Generator().manual_seed(0))
    b = S.gaussian_mixture_init(300, means, 0.01, math.radians(5), generator=torch.Generator().manual_seed(0))
    assert torch.equal(a, b)
    assert torch.allclose(a[:, 3:].norm(dim=-1), torch.ones(300), atol=1e-5)
    for k in range(3):
        comp = a[k::3]
        assert (comp[:, :3].mean(0) - means[k, :3]).norm() < 0.004
        assert Q.geodesic_angle(comp[:, 3:], means[k, 3:].expand(100, 4)).mean() < math.radians(10)


def test_surface_init_straddles_walls_with_a_downward_approach():
    """Points on a vertical cylinder wall (normals radial): every pose sits 3 mm inside the wall,
    closes along ±normal, approaches straight down; top faces (normal up) are no anchors."""
    from shapegrasp.geometry import quaternion as Q
    from shapegrasp.geometry.sampling import surface_init

    a = torch.linspace(0, 2 * math.pi, 200, dtype=torch.float64)[:-1]
    wall = torch.stack(
        [
            0.05 * torch.cos(a),
            0.05 * torch.sin(a),
            0.02 + 0.03 * torch.rand(len(a), dtype=torch.float64, generator=torch.Generator().manual_seed(0)),
        ],
        -1,
    )
    n_wall = torch.stack([torch.cos(a), torch.sin(a), torch.zeros_like(a)], -1)
    top = torch.stack([0.02 * torch.cos(a), 0.02 * torch.sin(a), torch.full_like(a, 0.05)], -1)
    n_top = torch.zeros_like(top)
    n_top[:, 2] = 1.0
    poses = surface_init(torch.cat([wall, top]), torch.cat([n_wall, n_top]), 8, start=0)
    assert poses.shape == (8, 7)
    R = Q.to_rotmat(poses[:, 3:])
    t = poses[:, :3]
    r = t[:, :2].norm(dim=-1)
    torch.testing.assert_close(r, torch.full_like(r, 0.047), atol=1e-9, rtol=0)  # 3 mm inside the wall
    radial = torch.cat([t[:, :2] / r[:, None], torch.zeros(8, 1, dtype=torch.float64)], -1)
    torch.testing.assert_close((R[:, :, 1] * radial).sum(-1).abs(), torch.ones(8, dtype=torch.float64), atol=1e-9, rtol=0)
    torch.testing.assert_close(R[:, :, 2], torch.tensor([[0.0, 0.0, -1.0]], dtype=torch.float64).expand(8, 3), atol=1e-9, rtol=0)
    signs = (R[:, :, 1] * radial).sum(-1).sign()
    assert set(signs.tolist()) == {-1.0, 1.0}  # both closing directions
    assert torch.det(R).sub(1).abs().max() < 1e-9
    # spread around the wall: farthest-point anchors
    ang = torch.atan2(t[:, 1], t[:, 0]).sort().values
    assert ang.diff().max() < 2 * math.pi / 8 * 1.6
    assert surface_init(top, n_top, 4).shape == (0, 7)  # only tops: no anchors
