"""Planner behaviour: pose recovery, collision freedom, diversity, determinism, bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from shapegrasp.errors import ConfigError, ObjectError
from shapegrasp.geometry import quaternion as Q
from shapegrasp.geometry import transforms as tf
from shapegrasp.grippers import load_gripper
from shapegrasp.grippers.sdf import convex_sdf
from shapegrasp.io.prepare import prepare
from shapegrasp.planners import plan
from shapegrasp.planners.result import PlanResult

FAST_AS = {"init": {"per_preshape": 12, "top_down": 4}}


def posed(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return tf.transform_points(torch.as_tensor(pose, dtype=torch.float64), torch.as_tensor(pts, dtype=torch.float64)).numpy()


def test_sgd_icp_recovers_the_pose_of_an_object_shaped_like_the_inner_surface():
    g = load_gripper("franka")
    p = g.preshapes[4]  # open044
    true_pose = np.array([0.02, -0.01, 0.25, *Q.normalize(torch.tensor([0.9, 0.2, -0.3, 0.1], dtype=torch.float64)).numpy()])
    # the object is the inner surface itself, 4 mm in front of it (so the true pose is free)
    obj = posed(true_pose, p.points_S + 0.004 * p.normals_S)
    inp = prepare(obj, table="none")
    # start from perturbed poses: 2 cm and 15 degrees around the truth
    cfg = {
        "init": {
            "method": "gmm",
            "gmm_means": [true_pose.tolist()],
            "per_preshape": 8,
            "top_down": 0,
            "gmm_std_translation": 0.02,
            "gmm_std_rotation_deg": 15.0,
        }
    }
    res = plan(inp, g, method="sgd-icp", config=cfg, seed=3, check_fit=False)
    assert res.grasps, "no collision-free grasp"
    best = next(gr for gr in res.grasps if gr.preshape == p.name)
    err_t = np.linalg.norm(best.pose[:3] - true_pose[:3])
    err_r = float(Q.geodesic_angle(torch.as_tensor(best.pose[3:]), torch.as_tensor(true_pose[3:])))
    assert err_t < 0.005, f"translation error {err_t * 1000:.1f} mm"
    assert math.degrees(err_r) < 5.0, f"rotation error {math.degrees(err_r):.1f} deg"


@pytest.mark.parametrize("method", ["sgd-icp", "as-icp"])
def test_returned_grasps_are_collision_free(box_input, method):
    g = load_gripper("franka")
    res = plan(box_input, g, method=method, config=FAST_AS if method == "as-icp" else None, seed=0)
    assert len(res.grasps) >= 5
    scene = posed(box_input.T_cloud_plan, box_input.scene_points)  # grasps are in the cloud frame
    for gr in res.grasps[:10]:
        assert gr.clearance >= 0
        pre = g.preshapes[gr.preshape_index]
        # independent check: the exact SDF of every convex part, at the part's pose
        T = torch.as_tensor(gr.pose, dtype=torch.float64)
        local = tf.inverse_transform_points(T, torch.as_tensor(scene, dtype=torch.float64)).numpy()
        model_parts = _parts(g, gr.preshape_index)
        d = np.min([convex_sdf(h, posed(_inv(pose), local)) for h, pose in model_parts], axis=0)
        # the planner reads a 2.5 mm grid trilinearly: allow half a voxel
        assert d.min() > -0.5 * g.description.sdf_voxel, f"{gr.preshape}: point {-d.min() * 1000:.2f} mm inside"
        assert posed(gr.pose, pre.points_G)[:, 2].min() > -1e-3, "hand below the table"


def _inv(pose):
    return tf.invert_pose(torch.as_tensor(pose, dtype=torch.float64)).numpy()


def _parts(g, k):
    from shapegrasp.grippers.model import hand_model, joint_qpos, preshape_parts

    m = hand_model(g.description)
    parts = preshape_parts(m, joint_qpos(m, g.description, g.preshapes[k].joints))
    return [(p.hull, p.pose) for p in parts]


def nearest_neighbour_spread(grasps, rot_scale: float = 0.05) -> float:
    """Mean distance from each grasp to its nearest other grasp of the same preshape.

    Pose distance = TCP distance (m) + ``rot_scale`` × rotation angle (rad). Particles that
    collapse onto the same local minimum (SGD-ICP's failure mode, §3.5) have neighbours at ~0.
    """
    t = np.stack([gr.tcp for gr in grasps])
    q = torch.as_tensor(np.stack([gr.pose[3:] for gr in grasps]))
    pre = np.array([gr.preshape_index for gr in grasps])
    d = np.linalg.norm(t[:, None] - t[None], axis=-1) + rot_scale * Q.geodesic_angle(q[:, None], q[None]).numpy()
    same = pre[:, None] == pre[None]
    np.fill_diagonal(same, False)
    nn = np.where(same, d, np.inf).min(axis=1)
    return float(nn[np.isfinite(nn)].mean())


def test_as_icp_particles_are_more_diverse_than_sgd_icp_from_the_same_start(box_input):
    """Figure 4.7's claim, measured: same initial particles, same object, all free particles."""
    init = {"per_preshape": 16, "top_down": 4}
    sgd = plan(box_input, "franka", method="sgd-icp", config={"init": init, "max_grasps": 0}, seed=0)
    asi = plan(box_input, "franka", method="as-icp", config={"init": init, "max_grasps": 0}, seed=0)
    assert len(sgd.grasps) >= 50 and len(asi.grasps) >= 50
    assert nearest_neighbour_spread(asi.grasps) > 1.1 * nearest_neighbour_spread(sgd.grasps)


def test_seeded_runs_are_identical(box_input):
    a = plan(box_input, "franka", method="as-icp", config=FAST_AS, seed=7).to_dict()
    b = plan(box_input, "franka", method="as-icp", config=FAST_AS, seed=7).to_dict()
    c = plan(box_input, "franka", method="as-icp", config=FAST_AS, seed=8).to_dict()
    for d in (a, b, c):
        d.pop("timing")
    assert json.dumps(a) == json.dumps(b)
    assert json.dumps(a["grasps"]) != json.dumps(c["grasps"])


def test_result_json_round_trip_and_pregrasp(box_input, tmp_path):
    res = plan(box_input, "franka", method="sgd-icp", seed=0)
    path = res.save(tmp_path / "g.json")
    back = PlanResult.load(path)
    assert back.to_dict() == json.loads(path.read_text())
    for gr in back.grasps[:5]:
        z = Q.rotate(torch.as_tensor(gr.pose[3:]), torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)).numpy()
        assert np.allclose(gr.pose[:3] - gr.pregrasp[:3], 0.15 * z, atol=1e-9)
        # the TCP is the preshape's TCP carried by the flange pose
        tcp = posed(gr.pose, load_gripper("franka").preshapes[gr.preshape_index].tcp[None])[0]
        assert np.allclose(tcp, gr.tcp, atol=1e-6)


def test_object_with_no_part_that_fits_is_refused():
    """A 12 cm cube seen whole: wider than the 8 cm opening everywhere, and its edges and corners
    put the contact normals 45° off the closing axis, so no part of it fits between the fingers.
    (From a single view its edges look like 2 cm plates, the occlusion shadow's thickness: the
    planner then tries them rather than refusing.)"""
    from tests.planners.conftest import box_scene

    pts, _ = box_scene(size=(0.12, 0.12, 0.12), partial=False)
    with pytest.raises(ObjectError, match="wider than the franka gripper.*no part of it fits"):
        plan(prepare(pts, table="z0"), "franka")


def test_bad_config_is_a_config_error(box_input):
    with pytest.raises(ConfigError, match="unknown option"):
        plan(box_input, "franka", method="as-icp", config={"svgd_iters": 3})
    with pytest.raises(ConfigError, match="unknown method"):
        plan(box_input, "franka", method="magic")
