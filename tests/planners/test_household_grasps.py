"""Planners on household shapes (train-split objects): rims of bowls wider than the hand, markers
lying on the table, mugs wider than the opening, and a ranking that prefers the better match."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from shapegrasp.data.household import build_household
from shapegrasp.data.objects import load_object
from shapegrasp.geometry import quaternion as quat
from shapegrasp.grippers import load_gripper
from shapegrasp.io.prepare import prepare
from shapegrasp.planners import plan
from shapegrasp.planners.config import config_from_dict
from shapegrasp.planners.problem import problem_for
from shapegrasp.planners.select import rank_particles, tcp_to_flange
from shapegrasp.sim.camera import CameraConfig, render_depth
from shapegrasp.sim.scene import Scene
from shapegrasp.sim.trial import run_trial


@pytest.fixture(scope="module")
def franka():
    return load_gripper("franka")


def _view(name: str, gripper, seed: int, elevation: float = 45.0):
    scene = Scene(load_object(name), gripper)
    scene.reset(0.0)
    view = render_depth(scene, CameraConfig(elevation=elevation), seed=seed)
    return scene, prepare(view.points, table="z0", viewpoint=view.camera_position)


def test_bowl_wider_than_the_gripper_gets_a_rim_grasp_that_holds(franka):
    name = "household/bowl_01"
    scene, pin = _view(name, franka, seed=0)
    p = build_household(name).params
    assert p["diameter"] > franka.max_opening + 0.04  # no grasp across the bowl exists
    res = plan(pin, franka, method="as-icp", seed=0)
    g = res.best
    # A rim grasp: the TCP at the rim, the closing axis across the wall (radial), one finger on
    # either side of it.
    centre = scene.object_pose()[:3]
    radial = g.tcp[:2] - centre[:2]
    r = float(np.linalg.norm(radial))
    assert abs(r - p["diameter"] / 2) < 0.02, f"TCP {r * 100:.1f} cm from the axis, rim at {p['diameter'] * 50:.1f}"
    assert g.tcp[2] > p["height"] - 0.04
    closing = quat.to_rotmat(g.pose[3:])[:, 1]
    assert abs(closing[:2] @ radial / r) > 0.8
    assert g.quality["region_points"] >= 4 and g.quality["touch_sides"] == 2
    t = run_trial(scene, g.pose, g.joints, 0.0)
    assert t.success, (t.failure, t.detail)


def test_marker_lying_on_the_table_gets_a_pinch_that_holds(franka):
    scene, pin = _view("household/marker_01", franka, seed=0)
    res = plan(pin, franka, method="sgd-icp", seed=0)
    g = res.best
    assert g is not None and g.quality["region_points"] >= 4
    t = run_trial(scene, g.pose, g.joints, 0.0)
    assert t.success, (t.failure, t.detail)


@pytest.mark.parametrize("name", ["household/box_03", "household/box_09"])
def test_a_tea_box_on_its_edge_gets_a_square_grasp_that_holds(franka, name):
    """Boxes 3.1-3.2 cm thick standing on a long edge, seen from one side: matching alone settles
    the pads across a corner of the top (AS-ICP's top grasp, alignment 0.14-0.32, slips on the
    lift); the ranking's turned candidates close square across the thickness, and that holds."""
    scene, pin = _view(name, franka, seed=0)
    res = plan(pin, franka, method="as-icp", seed=0)
    g = res.best
    assert g.quality["alignment"] > 0.9 and g.quality["touch_sides"] == 2
    t = run_trial(scene, g.pose, g.joints, 0.0)
    assert t.success, (t.failure, t.detail)


def test_mug_wider_than_the_opening_is_not_refused(franka):
    """A 9.3 cm mug: its view is wider than the 8 cm opening in every direction (the old rule
    refused it), but its rim and handle fit, so every planner returns grasps that close on it."""
    from shapegrasp.planners import _closes_on_object

    _, pin = _view("household/mug_09", franka, seed=1)
    assert pin.narrowest_width > franka.max_opening
    for method in ("sgd-icp", "as-icp", "antipodal"):
        res = plan(pin, franka, method=method, seed=0)  # check_fit on (the default)
        assert any(_closes_on_object(g) for g in res.grasps), method


def test_ranking_puts_the_5mm_match_before_the_40mm_one(box_input, franka):
    """Two collision-free candidates of one preshape on a 5 x 4 x 6 cm box: a top-down grasp that
    matches the box (rms about 5 mm) and the same grasp lifted 4 cm, so that only the fingertips
    reach the box's top edge (rms about 40 mm). Whatever order they come in, the 5 mm one is first."""
    cfg = config_from_dict("sgd-icp", {"init": {"per_preshape": 2, "top_down": 2}})
    pb = problem_for(box_input, franka, cfg, torch.device("cpu"), 0)
    res = plan(box_input, franka, method="sgd-icp", seed=0)
    good = next(g for g in res.grasps if np.sqrt(g.matching_error) < 0.007)
    k = good.preshape_index
    R = quat.to_rotmat(good.pose[3:])
    q = torch.as_tensor(good.pose[3:], dtype=pb.dtype)
    # flange pose (input frame) -> TCP-frame pose in the planning frame (z0: a pure shift)
    shift = np.asarray(box_input.T_cloud_plan[:3])
    t_tcp = good.pose[:3] - shift + R @ franka.preshapes[k].tcp
    lifted = t_tcp - 0.04 * R[:, 2]
    theta = pb.theta0.clone()
    theta[:, :3] += 1.0  # every other particle far away: it touches nothing
    for first, second in ((t_tcp, lifted), (lifted, t_tcp)):
        theta[2 * k, :3] = torch.as_tensor(first, dtype=pb.dtype)
        theta[2 * k + 1, :3] = torch.as_tensor(second, dtype=pb.dtype)
        theta[2 * k : 2 * k + 2, 3:] = q
        # the ranking appends its turned candidates to the problem's particles: a fresh one per order
        pb = problem_for(box_input, franka, cfg, torch.device("cpu"), 0)
        order, ev, _, _ = rank_particles(pb, theta, cfg.w_com, cfg.w_ct, 0, ranking=cfg.ranking)
        rms = ev.matching_error.sqrt()
        i_good = 2 * k if first is t_tcp else 2 * k + 1
        i_bad = 4 * k + 1 - i_good
        assert rms[i_good] < 0.008 and rms[i_bad] > 0.03, (float(rms[i_good]), float(rms[i_bad]))
        assert bool(ev.free[i_good]) and bool(ev.free[i_bad])
        assert int(order[0]) == i_good
        np.testing.assert_allclose(
            tcp_to_flange(theta[i_good : i_good + 1].double(), pb.tcp[k : k + 1].double())[0, :3].numpy() + shift, good.pose[:3], atol=1e-5
        )
