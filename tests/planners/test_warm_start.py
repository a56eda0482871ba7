"""Warm starts: re-planning from the previous plan's particles (shapegrasp.planners.warm)."""

from __future__ import annotations

import numpy as np
import pytest

from shapegrasp.errors import ConfigError
from shapegrasp.geometry import quaternion as Q
from shapegrasp.io.prepare import prepare
from shapegrasp.planners import plan
from shapegrasp.planners.warm import ParticleState, estimate_motion
from tests.planners.conftest import box_scene

FAST = {"init": {"per_preshape": 12, "top_down": 3, "surface": 4}, "svgd_iterations": 8, "sgd_iterations": 12}


def _moved(points: np.ndarray, angle_deg: float, shift) -> np.ndarray:
    """The box's points (z > 0) turned about the vertical through their centre and slid; the table stays."""
    out = points.copy()
    obj = out[:, 2] > 1e-4
    c = out[obj].mean(0) * np.array([1.0, 1.0, 0.0])
    R = Q.to_rotmat(Q.yaw(np.radians(angle_deg)))
    out[obj] = (out[obj] - c) @ R.T + c + np.asarray(shift)
    return out


@pytest.fixture(scope="module")
def first(sim_gripper, box_input):
    return plan(box_input, sim_gripper("franka"), method="as-icp", config=FAST, seed=0)


def test_motion_estimate_recovers_a_known_motion():
    pts, _ = box_scene(partial=False)
    obj = pts[pts[:, 2] > 1e-4]
    moved = _moved(obj, 10.0, (0.02, -0.01, 0.0))
    m = estimate_motion(obj, moved)
    assert abs(m.angle_deg - 10.0) < 0.5
    R = Q.to_rotmat(m.pose[3:])
    assert np.abs(obj @ R.T + m.pose[:3] - moved).max() < 1e-3
    assert m.inliers > 0.95 and m.residual < 1e-3
    assert abs(m.translation - np.hypot(0.02, 0.01)) < 1e-3
    # the object's displacement does not depend on where the frame's origin is (a camera 60 cm away)
    T = np.r_[0.1, -0.2, 0.6]
    R = Q.to_rotmat(Q.normalize(np.array([0.8, 0.3, -0.4, 0.2])))
    far = estimate_motion(obj @ R.T + T, moved @ R.T + T)
    assert abs(far.translation - m.translation) < 1e-3 and abs(far.angle_deg - m.angle_deg) < 0.1


def test_plans_keep_their_particles_best_first(first, box_input):
    st = first.particles
    assert isinstance(st, ParticleState) and st.gripper == "franka"
    assert len(st.poses) == first.stats["particles"] + first.stats["turned_candidates"]  # the ranking's candidates
    # the first particle is the best grasp: its TCP, in the cloud frame
    assert np.allclose(st.poses[0, :3], first.best.tcp, atol=1e-6)
    assert np.allclose(st.object_points, box_input.to_cloud(box_input.object_points))


def test_warm_start_on_the_same_view_is_at_least_as_good(sim_gripper, box_input, first):
    again = plan(box_input, sim_gripper("franka"), method="as-icp", config=FAST, seed=1, warm_start=first)
    ws = again.stats["warm_start"]
    assert ws["used"] and ws["motion_translation"] < 1e-4
    assert again.grasps and all(g.clearance >= 0 for g in again.grasps)
    assert again.best.score >= first.best.score - 1e-3
    assert again.best.matching_error <= first.best.matching_error * 1.05 + 1e-7
    assert again.stats["warm_start"]["particles"] < first.stats["particles"]  # a few particles per preshape, not a new plan


def test_the_previous_particles_compete_with_their_refined_versions(sim_gripper, box_input, first):
    """With ``keep_previous`` the previous best grasp stays a candidate: on the same view the
    updated top grasp matches at least as well as the previous one; without, the few iterations
    may move it (the particles end a plan oscillating at the surface)."""
    kept = plan(box_input, sim_gripper("franka"), method="as-icp", config=FAST, seed=1, warm_start=first)
    alone = plan(
        box_input, sim_gripper("franka"), method="as-icp", config={**FAST, "warm": {"keep_previous": False}}, seed=1, warm_start=first
    )
    n = alone.stats["warm_start"]["particles"]
    ws = kept.stats["warm_start"]
    assert alone.stats["particles"] == n
    # the refined particles that were free at some iteration, and the previous ones that moved
    assert kept.stats["particles"] == ws["refined_kept"] + ws["previous_kept"] and n < kept.stats["particles"] < 2 * n
    assert kept.best.matching_error <= first.best.matching_error + 1e-7
    assert kept.best.score >= alone.best.score - 1e-6


def test_an_update_returns_no_grasp_twice(sim_gripper, box_input, first):
    """A particle that collided at every iteration after its start returns that start, which is
    its previous self: it is ranked once, so no pose comes back twice."""
    again = plan(box_input, sim_gripper("franka"), method="as-icp", config=FAST, seed=1, warm_start=first)
    poses = np.array([g.pose for g in again.grasps])
    assert len(poses) > 5
    d = np.abs(poses[:, None] - poses[None]).max(-1) + np.eye(len(poses))
    assert d.min() > 0
    assert again.stats["warm_start"]["previous_kept"] < again.stats["warm_start"]["particles"]


def test_motion_estimate_does_not_spin_a_symmetric_object():
    """A can slid without turning: about its axis nothing constrains the alignment, and the damped
    steps leave it unturned instead of drifting there on the sampling noise."""
    rng = np.random.default_rng(3)

    def side_of_can() -> np.ndarray:  # one side, as a single view sees it, sampled afresh
        a, z = rng.uniform(0, 2 * np.pi, 900), rng.uniform(0.0, 0.12, 900)
        pts = np.c_[0.033 * np.cos(a), 0.033 * np.sin(a), z]
        return pts[pts[:, 0] < 0.01]

    can = side_of_can()
    again = side_of_can() + np.r_[0.01, 0.005, 0.0]  # another view, slid
    m = estimate_motion(can, again)
    assert m.angle_deg < 1.5  # undamped Gauss-Newton steps: 2.0° after all 20 iterations
    assert abs(m.translation - np.hypot(0.01, 0.005)) < 2e-3
    assert m.iterations < 20  # it stops once the steps are below 0.1 mm


def test_warm_start_follows_the_object(sim_gripper, first):
    pts, cam = box_scene()
    moved = prepare(_moved(pts, 10.0, (0.02, 0.01, 0.0)), table="z0", viewpoint=cam)
    res = plan(moved, sim_gripper("franka"), method="as-icp", config=FAST, seed=1, warm_start=first)
    ws = res.stats["warm_start"]
    assert ws["used"] and abs(ws["motion_angle_deg"] - 10.0) < 3.0 and abs(ws["motion_translation"] - 0.0224) < 0.01
    # the best grasp holds the moved box: its TCP within the box's footprint, matched closely
    c = moved.to_cloud(moved.object_points).mean(0)
    assert np.linalg.norm(res.best.tcp[:2] - c[:2]) < 0.035
    assert np.sqrt(res.best.matching_error) < 0.012
    assert all(g.clearance >= 0 for g in res.grasps)


def test_a_cloud_that_does_not_overlap_plans_from_scratch(sim_gripper, first):
    pts, cam = box_scene(size=(0.03, 0.03, 0.10))
    other = prepare(pts + np.array([0.3, 0.0, 0.0]), table="z0", viewpoint=cam + np.array([0.3, 0.0, 0.0]))
    res = plan(other, sim_gripper("franka"), method="as-icp", config=FAST, seed=1, warm_start=first)
    ws = res.stats["warm_start"]
    assert ws["used"] is False and "from scratch" in ws["reason"]
    assert res.stats["particles"] == first.stats["particles"]


def test_warm_start_mistakes_are_config_errors(sim_gripper, box_input, first):
    with pytest.raises(ConfigError, match="franka gripper, not kg3"):
        plan(box_input, sim_gripper("kg3"), method="sgd-icp", seed=0, warm_start=first)
    with pytest.raises(ConfigError, match="supported by sgd-icp and as-icp"):
        plan(box_input, sim_gripper("franka"), method="antipodal", seed=0, warm_start=first)
    base = plan(box_input, sim_gripper("franka"), method="antipodal", seed=0)
    assert base.particles is None
    with pytest.raises(ConfigError, match="carries no particles"):
        plan(box_input, sim_gripper("franka"), method="as-icp", seed=0, warm_start=base)


def test_a_problem_with_given_particles_starts_from_them(sim_gripper, box_input):
    """Given particles are the problem's particles (no initial poses), any mix of preshapes; the
    closest-point grid reaches 2 cm beyond the cloud instead of a plan's 4 cm, and agrees with it
    near the object."""
    import torch

    from shapegrasp.planners.config import ASICPConfig
    from shapegrasp.planners.problem import problem_for, problem_with_particles

    g, cfg, dev = sim_gripper("franka"), ASICPConfig(), torch.device("cpu")
    full = problem_for(box_input, g, cfg, dev, 0)
    theta = full.theta0[::37].clone()
    pre = full.preshape[::37].flip(0).clone()  # preshapes in no particular order
    pb = problem_with_particles(box_input, g, cfg, dev, 0, theta, pre.numpy())
    assert pb.n == 0 and pb.J == len(theta)
    assert torch.equal(pb.theta0, theta) and torch.equal(pb.preshape, pre)
    assert pb.field.index.numel() < 0.7 * full.field.index.numel()
    near = pb.object_points + 0.01 * torch.randn(pb.object_points.shape, generator=torch.Generator().manual_seed(0))
    assert torch.equal(pb.field.nearest(near), full.field.nearest(near))
