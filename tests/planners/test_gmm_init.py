"""The Gaussian-mixture initialisation with the thesis's heuristic means (Figure 4.3a)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from shapegrasp.geometry import quaternion as Q
from shapegrasp.geometry.sampling import heuristic_means
from shapegrasp.grippers import load_gripper
from shapegrasp.io.prepare import prepare
from shapegrasp.planners import plan
from shapegrasp.planners.problem import build_problem
from shapegrasp.planners.registry import REGISTRY


def _long_box(yaw_deg: float = 30.0):
    box = trimesh.creation.box(extents=(0.12, 0.03, 0.05))
    box.apply_transform(trimesh.transformations.rotation_matrix(math.radians(yaw_deg), [0, 0, 1]))
    box.apply_translation([0.0, 0.0, 0.025])
    pts, _ = trimesh.sample.sample_surface(box, 4000, seed=0)
    return pts[pts[:, 2] > 1e-4]


def test_heuristic_means_approach_from_above_and_from_the_robot_side():
    pts = torch.as_tensor(_long_box(30.0))
    c = pts.mean(0)
    m = heuristic_means(c, 0.1, facing=(-1.0, 0.0, 0.0), points=pts)
    assert m.shape == (4, 7)
    z = Q.rotate(m[:, 3:], torch.tensor([0.0, 0.0, 1.0], dtype=m.dtype).expand(4, 3))  # approach axes
    y = Q.rotate(m[:, 3:], torch.tensor([0.0, 1.0, 0.0], dtype=m.dtype).expand(4, 3))  # closing axes
    assert torch.allclose(z[:2], torch.tensor([0.0, 0.0, -1.0], dtype=m.dtype), atol=1e-6)  # two straight down
    minor = torch.tensor([-math.sin(math.radians(30)), math.cos(math.radians(30)), 0.0], dtype=m.dtype)  # the box's narrow axis
    assert abs(float(y[0] @ minor)) > 0.99 and abs(float(y[1] @ minor)) < 0.05  # across the narrow side, then the long one
    assert torch.allclose((m[:, :3] - c).norm(dim=-1), torch.full((4,), 0.1, dtype=m.dtype), atol=1e-6)
    # the other two come from the robot side (-x), 30 degrees up, towards the centre
    d = (m[2:, :3] - c) / 0.1
    assert torch.allclose(d, torch.tensor([-math.cos(math.radians(30)), 0.0, 0.5], dtype=m.dtype).expand(2, 3), atol=1e-6)
    # closing horizontally, then in the vertical plane of the approach (which leans 30 degrees)
    assert abs(float(y[2, 2])) < 1e-6 and abs(float(y[3, 1])) < 1e-6 and abs(float(y[3, 2])) == pytest.approx(math.cos(math.radians(30)))


def test_gmm_initial_poses_follow_the_heuristic_means(sim_gripper):
    pts = _long_box(30.0)
    inp = prepare(pts, table="none")
    cfg = REGISTRY.get("as-icp").config({"init": {"method": "gmm", "per_preshape": 40, "top_down": 0, "surface": 0}})
    pb = build_problem(inp, sim_gripper("franka"), cfg.init, 64, torch.device("cpu"), seed=0)
    th = pb.theta0[: pb.n].double()
    means = heuristic_means(torch.as_tensor(inp.com), float(np.linalg.norm(inp.object_points - inp.com, axis=1).max()) + cfg.init.clearance,
                            facing=(-1.0, 0.0, 0.0), points=torch.as_tensor(inp.object_points))  # fmt: skip
    comp = torch.arange(pb.n) % 4  # an equal share per mean
    dist = (th[:, :3] - means[comp, :3]).norm(dim=-1)
    ang = Q.geodesic_angle(th[:, 3:], means[comp, 3:])
    s_t, s_r = cfg.init.gmm_std_translation, math.radians(cfg.init.gmm_std_rotation_deg)
    assert float(dist.max()) < 4.5 * s_t * math.sqrt(3) and float(ang.max()) < 4.5 * s_r * math.sqrt(3)
    assert 0.5 * s_t < float(dist.mean()) < 2.5 * s_t  # spread as the mixture says, not collapsed on the means
    # and every particle is nearest to its own mean (two means share a position: poses compare by both parts)
    d_all = (th[:, None, :3] - means[None, :, :3]).norm(dim=-1) / s_t
    d_all = d_all + Q.geodesic_angle(th[:, None, 3:].expand(-1, 4, -1), means[None, :, 3:].expand(len(th), -1, -1)) / s_r
    assert (d_all.argmin(1) == comp).float().mean() > 0.9


def test_a_plan_from_gmm_initial_poses(sim_gripper, box_input):
    res = plan(
        box_input,
        sim_gripper("franka"),
        method="as-icp",
        config={"init": {"method": "gmm", "per_preshape": 12, "top_down": 0, "surface": 0}},
        seed=0,
    )
    assert res.grasps and all(g.clearance >= 0 for g in res.grasps)
    assert res.config["init"]["method"] == "gmm"


@pytest.mark.parametrize("method", ["antipodal"])
def test_init_flag_is_refused_for_methods_without_initial_poses(tmp_path, method):
    from shapegrasp.cli.main import main
    from shapegrasp.io.clouds import write_cloud
    from tests.planners.conftest import box_scene

    pts, _ = box_scene()
    write_cloud(tmp_path / "box.ply", pts)
    assert main(["plan", "--cloud", str(tmp_path / "box.ply"), "--method", method, "--init", "gmm", "--out", str(tmp_path / "g.json")]) == 2


def test_the_gripper_decides_as_icps_particles_per_preshape_unless_the_config_does():
    """AS-ICP's default leaves init.per_preshape to the gripper description (`particles`): the KG3's
    3 preshapes start 50 each and the Barrett's 2 start 75 (the anchored ones in proportion), the
    Franka keeps Table 4.1's 30; the hybrid and SGD-ICP keep theirs, and a config's own count wins."""
    from shapegrasp.planners.config import config_from_dict
    from shapegrasp.planners.problem import effective_init

    def counts(gripper, method, data=None):
        i = effective_init(config_from_dict(method, data or {}), load_gripper(gripper))
        return i.per_preshape, i.top_down, i.surface

    assert counts("franka", "as-icp") == (30, 6, 10)
    assert counts("kg3", "as-icp") == (50, 6, 16)
    assert counts("barrett", "as-icp") == (75, 6, 25)
    assert counts("kg3", "hybrid") == counts("barrett", "hybrid") == (30, 6, 10)
    assert counts("kg3", "sgd-icp") == (16, 4, 6)
    assert counts("kg3", "as-icp", {"init": {"per_preshape": 12, "top_down": 4}}) == (12, 4, 0)
    pin = prepare(_long_box(0.0), table="z0")
    r = plan(pin, gripper="kg3", method="as-icp", config={"svgd_iterations": 2, "sgd_iterations": 2}, seed=0)
    assert r.stats["per_preshape"] == 50 and r.stats["particles"] == 150


def test_a_gripper_whose_particles_are_malformed_or_name_no_planner_gets_a_one_line_error(tmp_path):
    from types import SimpleNamespace

    import shapegrasp.grippers as grippers_pkg
    from shapegrasp.errors import ConfigError, GripperError
    from shapegrasp.grippers.description import load_description
    from shapegrasp.planners.config import config_from_dict
    from shapegrasp.planners.problem import effective_init

    text = (Path(grippers_pkg.__file__).parent / "assets" / "kg3.yaml").read_text()
    assert "particles: {as-icp: 50}" in text
    bad = tmp_path / "kg3_bad.yaml"
    bad.write_text(text.replace("particles: {as-icp: 50}", "particles: {as-icp: -3}"))
    with pytest.raises(GripperError, match="particles must map planner methods"):
        load_description(bad)
    typo = SimpleNamespace(name="kg3_typo", description=SimpleNamespace(particles={"as_icp": 50}))
    with pytest.raises(ConfigError, match=r"unknown planner method\(s\) \['as_icp'\]"):
        effective_init(config_from_dict("as-icp", {}), typo)
