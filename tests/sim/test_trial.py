"""The trial protocol: obvious grasps hold, bad ones fail for the right reason, reruns are identical."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shapegrasp.errors import ConfigError
from shapegrasp.geometry import quaternion as quat
from shapegrasp.sim.trial import FAILURE_REASONS, TrialConfig, min_jerk, run_trial

DOWN = quat.from_rotmat(np.diag([1.0, -1.0, -1.0]))  # gripper +z pointing down, closing along world ±y


def _topdown(gripper, tip_height: float, dx=0.0, dy=0.0, yaw_deg=0.0, preshape=0) -> tuple[np.ndarray, dict]:
    """A top-down flange pose with the fingertips ``tip_height`` above the table."""
    p = gripper.preshapes[preshape]
    tip_depth = float(p.points_G[:, 2].max())
    q = quat.multiply(quat.yaw(math.radians(yaw_deg)), DOWN)
    return np.array([dx, dy, tip_height + tip_depth, *q]), p.joints


def _perturbations(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield dict(dx=rng.uniform(-0.004, 0.004), dy=rng.uniform(-0.004, 0.004), yaw_deg=rng.uniform(-8, 8)), rng.uniform(0.008, 0.02)


def test_obvious_topdown_grasp_on_a_box_holds(box_scene, sim_gripper):
    scene, g = box_scene("franka"), sim_gripper("franka")
    outcomes = []
    for pert, tip in _perturbations(3):
        pose, joints = _topdown(g, tip, **pert)
        r = run_trial(scene, pose, joints, yaw_deg=0.0)
        outcomes.append(r)
    assert all(r.success for r in outcomes), [(r.failure, r.detail) for r in outcomes]
    r = outcomes[0]
    assert r.lifted and r.held and r.survived_shake and r.failure is None and r.finger_contact and r.phase == "done"
    assert r.object_rise == pytest.approx(0.2, abs=0.02)
    assert r.sim_time == pytest.approx(TrialConfig().total_time, abs=0.05)
    assert r.object_shift_approach < 0.005


@pytest.mark.parametrize("width", [0.02, 0.05])
def test_the_franka_squeezes_with_its_description_force_not_the_urdf_effort(width, box_scene, sim_gripper):
    """The Panda URDF gives its finger joint a 20 N effort, which MuJoCo applies as a joint-level
    actuator force limit; the hand's is the description's 70 N (harness version 2). Closed on a box
    2 or 5 cm thick, each finger presses with 20-30 N (the servo's 1000 N/m towards −0.03 m; with
    the URDF's cap it was 10 N)."""
    import mujoco

    from shapegrasp.sim.scene import HARNESS_VERSION

    scene, g = box_scene("franka", extents=(0.05, width, 0.05)), sim_gripper("franka")
    m, d = scene.model, scene.data
    j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "hand/panda_finger_joint1")
    assert HARNESS_VERSION >= 2 and m.jnt_actfrclimited[j] and list(m.jnt_actfrcrange[j]) == [-70.0, 70.0]
    pose, joints = _topdown(g, 0.012)
    r = run_trial(scene, pose, joints, yaw_deg=0.0)
    assert r.success, (r.failure, r.detail)
    normal = {}
    f6 = np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        bodies = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[gid]) for gid in (c.geom1, c.geom2)}
        if "object" in bodies:
            mujoco.mj_contactForce(m, d, i, f6)
            finger = next(iter(bodies - {"object"}))
            normal[finger] = normal.get(finger, 0.0) + f6[0]
    assert set(normal) >= {"hand/panda_leftfinger", "hand/panda_rightfinger"}
    for finger in ("hand/panda_leftfinger", "hand/panda_rightfinger"):
        assert 15.0 < normal[finger] < 40.0, normal


@pytest.mark.slow
def test_obvious_topdown_grasp_holds_in_nine_of_ten_perturbations(box_scene, sim_gripper):
    scene, g = box_scene("franka"), sim_gripper("franka")
    wins = 0
    for k, (pert, tip) in enumerate(_perturbations(10, seed=1)):
        pose, joints = _topdown(g, tip, **pert)
        wins += run_trial(scene, pose, joints, yaw_deg=90.0 * (k % 4)).success
    assert wins >= 9


@pytest.mark.parametrize("gripper, extents, preshape", [("kg3", (0.04, 0.03, 0.10), 0), ("barrett", (0.06, 0.03, 0.06), 0)])
def test_other_grippers_hold_a_suitable_box(gripper, extents, preshape, box_scene, sim_gripper):
    scene, g = box_scene(gripper, extents), sim_gripper(gripper)
    # Fingertips at mid-height of the box, closing across its narrow (y) side.
    pose, joints = _topdown(g, extents[2] / 2, preshape=preshape)
    r = run_trial(scene, pose, joints)
    assert r.success, (r.failure, r.detail)


def test_grasp_beside_the_object_is_an_empty_close(box_scene, sim_gripper):
    scene, g = box_scene("franka"), sim_gripper("franka")
    pose, joints = _topdown(g, 0.015, dx=0.10)
    r = run_trial(scene, pose, joints)
    assert r.failure == "empty close" and not r.success and not r.lifted
    assert r.fingers_at_limit and not r.finger_contact
    assert r.sim_time < 3.0 and r.phase == "close"  # stopped early


def test_grasp_into_the_table_is_a_collision_on_approach(box_scene, sim_gripper):
    scene, g = box_scene("franka"), sim_gripper("franka")
    pose, joints = _topdown(g, -0.03, dx=0.12)  # fingertips 3 cm under the table top, away from the box
    r = run_trial(scene, pose, joints)
    assert r.failure == "collision on approach", r.detail
    assert "blocked" in r.detail or "table" in r.detail


def test_grasp_through_the_object_is_a_collision_on_approach(box_scene, sim_gripper):
    scene, g = box_scene("franka"), sim_gripper("franka")
    pose, joints = _topdown(g, 0.02, preshape=len(g.preshapes) - 1)  # fingers 1.4 cm apart onto a 5 cm box
    r = run_trial(scene, pose, joints)
    assert r.failure == "collision on approach"


@pytest.mark.parametrize("side, behind", [(-1.0, (0.0, 0.005)), (1.0, (0.03, 0.07))])
def test_a_collision_on_approach_says_how_far_behind_the_seen_surface_the_hand_met_the_object(side, behind, box_scene, sim_gripper):
    """The camera looks from -x at a box 5 cm deep; a narrow hand driven horizontally into it from the
    camera's side meets the surface the camera sees, one driven in from the far side meets the
    box about its depth behind that surface (the unseen back a partial view leaves out)."""
    scene, g = box_scene("franka", extents=(0.05, 0.05, 0.12), mass=2.0), sim_gripper("franka")
    p = g.preshapes[len(g.preshapes) - 1]  # fingers 1.4 cm apart: they hit the face, not straddle the box
    tip = float(p.points_G[:, 2].max())
    z = np.array([-side, 0.0, 0.0])  # approach towards the box centre
    x = np.array([0.0, 0.0, 1.0])
    R = np.stack([x, np.cross(z, x), z], axis=1)
    tips = np.array([side * 0.005, 0.0, 0.08])  # fingertips 2 cm inside the box from the face they enter by, the hand clear of the table
    pose = np.array([*(tips - tip * z), *quat.from_rotmat(R)])
    camera = np.array([-0.5, 0.0, 0.3])
    r = run_trial(scene, pose, p.joints, viewpoint=camera)
    assert r.failure == "collision on approach", (r.failure, r.detail)
    assert r.approach_contact.startswith("hand/") and behind[0] <= r.approach_behind_seen <= behind[1], (r.approach_behind_seen, r.detail)
    assert "behind its seen surface" in r.detail
    d = r.to_dict()
    assert d["approach_contact"] == r.approach_contact and d["approach_behind_seen"] == pytest.approx(r.approach_behind_seen, abs=1e-6)
    again = run_trial(scene, pose, p.joints)  # no viewpoint (a full cloud): the part, not the depth
    assert again.approach_contact == r.approach_contact and again.approach_behind_seen is None
    assert again.detail.endswith(f"({r.approach_contact} met the object)")


def test_pregrasp_in_collision_is_detected(box_scene, sim_gripper):
    scene, g = box_scene("franka"), sim_gripper("franka")
    up = np.array([0.0, 0.0, -0.02, 1.0, 0.0, 0.0, 0.0])  # approach +z from under the table
    r = run_trial(scene, up, g.preshapes[0].joints)
    assert r.failure == "collision on approach" and "pre-grasp" in r.detail
    assert r.steps == 0 and r.phase == "pregrasp"


def test_trials_are_deterministic(box_scene, sim_gripper):
    from shapegrasp.data.objects import make_box
    from shapegrasp.sim.scene import Scene

    g = sim_gripper("franka")
    scene = box_scene("franka")
    pose, joints = _topdown(g, 0.012, dx=0.003, yaw_deg=5.0)
    a = run_trial(scene, pose, joints, record=True)
    run_trial(scene, *_topdown(g, 0.03, dx=0.02))  # something else in between
    b = run_trial(scene, pose, joints, record=True)
    fresh = Scene(make_box((0.05, 0.05, 0.05)), g)
    c = run_trial(fresh, pose, joints, record=True)
    for other in (b, c):
        da, do = a.to_dict(), other.to_dict()
        for k in ("wall_time", "phase_wall"):
            da.pop(k), do.pop(k)
        assert da == do
        for k in a.trajectory:
            np.testing.assert_array_equal(a.trajectory[k], other.trajectory[k])


def test_trajectory_is_recorded_and_subsampled(box_scene, sim_gripper):
    scene, g = box_scene("franka"), sim_gripper("franka")
    cfg = TrialConfig(hold_time=0.5, shake_cycles=1)
    r = run_trial(scene, *_topdown(g, 0.015), config=cfg, record=True)
    tr = r.trajectory
    assert r.success
    n = len(tr["time"])
    assert abs(n - cfg.total_time / cfg.record_interval) < 5
    assert tr["hand"].shape == (n, 7) and tr["object"].shape == (n, 7) and tr["fingers"].shape == (n, 2)
    assert set(np.unique(tr["phase"])) == {0, 1, 2, 3, 4, 5}
    # the object went up with the hand
    assert tr["object"][-1, 2] - tr["object"][0, 2] > 0.15


def test_an_exploding_simulation_is_a_failure_not_a_crash(sim_gripper):
    from shapegrasp.data.objects import make_box
    from shapegrasp.sim.scene import Scene

    g = sim_gripper("franka")
    scene = Scene(make_box((0.05, 0.05, 0.05)), g)
    scene.settle(0.0)
    scene.model.dof_damping[scene.finger_vadr] = -1e4  # negative finger damping: the fingers blow up
    r = run_trial(scene, *_topdown(g, 0.015))
    assert r.failure == "unstable simulation" and not r.success, (r.failure, r.detail)


def test_failure_reasons_and_config_validation():
    assert FAILURE_REASONS == (
        "collision on approach",
        "empty close",
        "slip on lift",
        "drop on shake",
        "unstable simulation",
        "collision with neighbour",
    )
    assert TrialConfig().total_time == pytest.approx(0.9 + 0.1 + 0.5 + 0.3 + 0.8 + 5.0 + 2.0)
    with pytest.raises(ConfigError):
        TrialConfig(approach_time=0.0)
    with pytest.raises(ConfigError):
        TrialConfig(shake_axes="xw")
    assert min_jerk(0.0) == 0.0 and min_jerk(1.0) == 1.0 and min_jerk(0.5) == pytest.approx(0.5)
