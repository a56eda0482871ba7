"""Hands from the wild in the harness: robosuite's Robotiq 2F-85 and 2F-140 (from their published
MJCF, through the robosuite: prefix; skipped when the optional package is not installed) plan on a
box from one depth view, execute and hold; their linkages do not fight themselves."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from shapegrasp.data.objects import make_box
from shapegrasp.geometry import quaternion as quat
from shapegrasp.grippers.description import load_description, package_dir
from shapegrasp.grippers.model import PREFIX, hand_model
from shapegrasp.io.prepare import prepare
from shapegrasp.planners import plan
from shapegrasp.sim.camera import CameraConfig, render_depth
from shapegrasp.sim.scene import Scene
from shapegrasp.sim.trial import run_trial

pytestmark = pytest.mark.skipif(
    package_dir("robosuite") is None, reason="robosuite is not installed (pip install robosuite==1.5.2 --no-deps)"
)

HANDS = {"robotiq85": (0.04, 0.06, 0.05), "robotiq140": (0.05, 0.08, 0.07)}  # a box each hand's opening fits


@pytest.mark.parametrize("name", list(HANDS))
def test_the_linkage_does_not_fight_itself_at_rest(name, sim_gripper):
    g = sim_gripper(name)
    scene = Scene(make_box(HANDS[name]), g)
    # the overlapping inner finger / inner knuckle pairs are excluded, nothing else is added
    assert scene.model.nexclude == hand_model(load_description(name)).nexclude + len(scene.self_overlaps)
    assert ("left_inner_finger", "left_inner_knuckle") in scene.self_overlaps
    pose = np.array([0.2, -0.1, 0.5, *quat.from_rotmat(np.diag([1.0, -1.0, -1.0]))])
    for p in g.preshapes:
        scene.reset(0.0)
        scene.place_hand(pose, p.joints)
        mujoco.mj_step(scene.model, scene.data, nstep=int(1.0 / scene.model.opt.timestep))
        # SPEC: at rest, fingers open and touching nothing, within 2 mm and 1 degree of the command
        hand = scene.hand_pose()
        assert np.linalg.norm(hand[:3] - pose[:3]) < 0.002
        assert math.degrees(quat.geodesic_angle(hand[3:], pose[3:])) < 1.0
        np.testing.assert_allclose(scene.data.qpos[scene.finger_qadr], scene.preshape_qpos(p.joints), atol=2e-3)
        pairs = scene.contact_pairs()[0]
        assert not any(scene.is_hand_geom[a] and scene.is_hand_geom[b] for a, b in pairs)


@pytest.mark.slow
@pytest.mark.parametrize("name", list(HANDS))
def test_plan_on_a_box_execute_and_hold(name, sim_gripper):
    g = sim_gripper(name)
    scene = Scene(make_box(HANDS[name], 0.1), g)
    for yaw in (0.0, 45.0, 90.0):
        scene.reset(yaw)
        view = render_depth(scene, CameraConfig(sensor="simple"), seed=np.random.default_rng(0))  # the view this was tuned on
        result = plan(prepare(view.points, table="z0", viewpoint=view.camera_position), g, method="as-icp", seed=0)
        best = result.grasps[0]
        r = run_trial(scene, np.asarray(best.pose), dict(best.joints), yaw)
        assert r.success, (name, yaw, r.failure, r.detail)
        assert r.finger_contact and r.object_rise > 0.15
        # the fingers that closed on the box are the hand's own, driven through the five couplings
        q = scene.data.qpos[scene.finger_qadr]
        names = scene.finger_joint_names
        assert abs(q[names.index("right_outer_knuckle_joint")]) == pytest.approx(
            abs(q[names.index("finger_joint")]), abs=0.01
        )  # armature keeps the couplings tight
        assert PREFIX + "act_finger_joint" in [scene.model.actuator(i).name for i in range(scene.model.nu)]
