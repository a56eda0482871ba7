"""Scene composition: the mocap-welded hand tracks its command, fingers sit where the planner's
model puts them (no mesh re-centring drift), settling, and instability detection."""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh

from shapegrasp.data.objects import load_object, make_box
from shapegrasp.geometry import quaternion as quat
from shapegrasp.geometry import transforms as tf
from shapegrasp.grippers.model import PREFIX
from shapegrasp.sim.scene import HAND_GROUP, Scene, SimConfig

GRIPPERS = ("franka", "kg3", "barrett")


def _random_pose(rng: np.random.Generator, centre=(0.2, -0.1, 0.5)) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return np.concatenate([np.asarray(centre) + rng.uniform(-0.05, 0.05, 3), q])


@pytest.mark.parametrize("gripper", GRIPPERS)
def test_hand_tracks_its_mocap_command_at_rest(gripper, box_scene, sim_gripper):
    """SPEC pitfall: at rest, fingers open and touching nothing, within 2 mm and 1 degree."""
    scene = box_scene(gripper)
    g = sim_gripper(gripper)
    rng = np.random.default_rng(3)
    for k in range(3):
        scene.reset(0.0)
        pose = _random_pose(rng)
        preshape = g.preshapes[k % len(g.preshapes)]
        scene.place_hand(pose, preshape.joints)
        mujoco.mj_step(scene.model, scene.data, nstep=int(1.0 / scene.model.opt.timestep))
        assert not scene.touching("hand", "object")[0] and not scene.touching("hand", "table")[0]
        hand = scene.hand_pose()
        assert np.linalg.norm(hand[:3] - pose[:3]) < 0.002
        assert math.degrees(quat.geodesic_angle(hand[3:], pose[3:])) < 1.0
        # and the fingers hold their open preshape
        np.testing.assert_allclose(scene.data.qpos[scene.finger_qadr], scene.preshape_qpos(preshape.joints), atol=2e-3)


@pytest.mark.parametrize("gripper", GRIPPERS)
def test_weld_holds_the_hand_without_gravity_compensation(gripper, sim_gripper):
    """The weld itself carries the hand (its relative pose is identity, not qpos0's offset)."""
    scene = Scene(make_box((0.05, 0.05, 0.05)), sim_gripper(gripper), SimConfig(hand_gravcomp=False))
    scene.reset(0.0)
    pose = np.array([0.1, 0.2, 0.6, 1.0, 0.0, 0.0, 0.0])
    scene.place_hand(pose, sim_gripper(gripper).preshapes[0].joints)
    mujoco.mj_step(scene.model, scene.data, nstep=int(1.0 / scene.model.opt.timestep))
    assert np.linalg.norm(scene.hand_pose()[:3] - pose[:3]) < 0.008


def _geom_slots(model: mujoco.MjModel, geoms) -> dict[tuple[str, int], int]:
    """(body name, index of the geom within its body) -> geom id, for unnamed geoms too."""
    out, count = {}, {}
    for gid in geoms:
        body = model.body(int(model.geom_bodyid[gid])).name.removeprefix(PREFIX)
        k = count.get(body, 0)
        count[body] = k + 1
        out[(body, k)] = int(gid)
    return out


@pytest.mark.parametrize("gripper", GRIPPERS)
def test_finger_geoms_sit_where_the_planner_puts_them(gripper, box_scene, sim_gripper):
    from shapegrasp.grippers.model import hand_model

    g = sim_gripper(gripper)
    scene = box_scene(gripper)
    hm = hand_model(g.description)
    collide = [i for i in range(hm.ngeom) if hm.geom_contype[i] or hm.geom_conaffinity[i]]
    planner_names = {}
    for gid in collide:
        body = hm.body(int(hm.geom_bodyid[gid])).name.removeprefix(PREFIX)
        planner_names[gid] = hm.geom(gid).name.removeprefix(PREFIX) or f"{body}/{gid}"
    plan_slots = _geom_slots(hm, collide)
    scene_slots = _geom_slots(scene.model, scene.hand_geoms)
    assert set(plan_slots) == set(scene_slots)
    T = np.array([0.05, -0.02, 0.4, *quat.from_rotmat(np.diag([1.0, -1.0, -1.0]))])  # pointing down
    for pre in g.preshapes:
        scene.reset(0.0)
        scene.place_hand(T, pre.joints)
        d = scene.data
        for slot, sgid in scene_slots.items():
            part_pose = pre.part_poses[planner_names[plan_slots[slot]]]
            expected = tf.compose_poses(T, part_pose)
            got_q = quat.from_rotmat(d.geom_xmat[sgid].reshape(3, 3))
            np.testing.assert_allclose(d.geom_xpos[sgid], expected[:3], atol=1e-6)
            assert quat.geodesic_angle(got_q, expected[3:]) < 1e-5
        # The finger meshes' world vertices span the planner's full surface cloud G.
        verts = []
        for sgid in scene.hand_geoms:
            if scene.model.geom_type[sgid] == mujoco.mjtGeom.mjGEOM_MESH:
                mid = scene.model.geom_dataid[sgid]
                a, n = scene.model.mesh_vertadr[mid], scene.model.mesh_vertnum[mid]
                v = scene.model.mesh_vert[a : a + n]
                verts.append(v @ d.geom_xmat[sgid].reshape(3, 3).T + d.geom_xpos[sgid])
        if verts:
            V = tf.transform_points(tf.invert_pose(T), np.concatenate(verts))
            tol = 1.5 * g.description.full_voxel
            np.testing.assert_allclose(V.min(0), pre.points_G.min(0), atol=tol)
            np.testing.assert_allclose(V.max(0), pre.points_G.max(0), atol=tol)


def test_franka_fingers_match_the_urdf_despite_mesh_recentring(box_scene, sim_gripper):
    """Independent of the planner: finger.obj placed by the URDF joint origins equals MuJoCo's."""
    import pybullet_data

    scene = box_scene("franka")
    g = sim_gripper("franka")
    finger = trimesh.load(Path(pybullet_data.getDataPath()) / "franka_panda/meshes/collision/finger.obj", force="mesh")
    T = np.array([0.0, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0])
    for pre in (g.preshapes[0], g.preshapes[-1]):
        q = pre.joints["panda_finger_joint1"]
        scene.reset(0.0)
        scene.place_hand(T, pre.joints)
        d, m = scene.data, scene.model
        for body, y, flip in (("panda_leftfinger", q, False), ("panda_rightfinger", -q, True)):
            # URDF: joint origin (0, 0, 0.0584) in panda_hand, slides along +-y; right finger mesh turned by pi about z.
            v = np.asarray(finger.vertices) * ([-1, -1, 1] if flip else [1, 1, 1])
            expected = v + np.array([0.0, y, 0.0584]) + T[:3]
            bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, PREFIX + body)
            gid = [i for i in scene.hand_geoms if m.geom_bodyid[i] == bid][0]
            mid = m.geom_dataid[gid]
            mv = m.mesh_vert[m.mesh_vertadr[mid] : m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
            world = mv @ d.geom_xmat[gid].reshape(3, 3).T + d.geom_xpos[gid]
            np.testing.assert_allclose(world.min(0), expected.min(0), atol=1e-5)
            np.testing.assert_allclose(world.max(0), expected.max(0), atol=1e-5)


def test_scene_ids_groups_and_contact_settings(box_scene, sim_gripper):
    scene = box_scene("franka")
    m = scene.model
    assert len(scene.finger_geoms) == 2 and len(scene.hand_geoms) == 3
    assert all(m.geom_group[g] == HAND_GROUP for g in scene.hand_geoms)
    assert all(m.geom_group[g] != HAND_GROUP for g in scene.object_geoms)
    assert all(m.geom_condim[g] == 4 and m.geom_priority[g] == 1 for g in scene.hand_geoms)
    assert m.geom_friction[scene.hand_geoms[0]][0] == pytest.approx(sim_gripper("franka").description.friction)
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.body_mass[scene.object_id] == pytest.approx(0.1)


@pytest.mark.parametrize("yaw", [0.0, 90.0, 270.0])
def test_settle_rests_on_the_table_at_the_yaw(yaw, sim_gripper):
    obj = load_object("random_urdfs/003")
    scene = Scene(obj, sim_gripper("franka"))
    st = scene.settle(yaw)
    assert st.at_rest and st.stable and st.settle_time <= scene.config.settle_max_time
    scene.reset(yaw)
    v = scene.object_vertices_world()
    assert abs(v[:, 2].min()) < 1e-3  # resting on z = 0
    assert np.linalg.norm(scene.data.qvel[scene.obj_vadr : scene.obj_vadr + 6]) == 0.0
    assert scene.settle(yaw) is st  # cached


def _rocking_blob(path: Path) -> Path:
    """A rounded, irregular blob (a fruit-like scan): it has no rolling resistance to stop it, so
    without damping it rocks about its resting pose for longer than the settle's 2 s."""
    b = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    d = b.vertices / np.linalg.norm(b.vertices, axis=1, keepdims=True)
    f = 1 + 0.08 * np.sin(3 * d[:, 0] + 1) * np.cos(2 * d[:, 1] + 2) + 0.05 * d[:, 2] ** 2
    b.vertices = d * 0.04 * f[:, None]
    b.export(path)
    return path


def test_a_rocking_object_is_settled_at_rest_by_damping(tmp_path, sim_gripper):
    obj = load_object(str(_rocking_blob(tmp_path / "blob.obj")))
    plain = Scene(obj, sim_gripper("franka"), SimConfig(settle_damped_time=0.0))
    assert not plain.settle(0.0).at_rest  # the undamped settle gives up with the blob still rocking
    scene = Scene(obj, sim_gripper("franka"))
    st = scene.settle(0.0)
    assert st.at_rest and st.stable and st.settle_time > scene.config.settle_max_time
    assert not scene.model.dof_damping[scene.obj_vadr : scene.obj_vadr + 6].any()  # the damping is gone once settled
    p0 = scene.object_pose().copy()
    mujoco.mj_step(scene.model, scene.data, nstep=int(1.0 / scene.config.timestep))
    p1 = scene.object_pose()
    assert np.linalg.norm(p1[:3] - p0[:3]) < 1e-3 and math.degrees(quat.geodesic_angle(p0[3:], p1[3:])) < 1.0  # and it stays put


def test_an_object_at_rest_in_time_is_settled_without_damping(sim_gripper):
    """The damped phase only starts after ``settle_max_time``: what rests in time settles as before."""
    obj = load_object("random_urdfs/003")
    a = Scene(obj, sim_gripper("franka")).settle(90.0)
    b = Scene(obj, sim_gripper("franka"), SimConfig(settle_damped_time=0.0)).settle(90.0)
    assert a.settle_time == b.settle_time <= SimConfig().settle_max_time
    assert np.array_equal(a.state, b.state)


def test_settle_turns_a_box_by_the_yaw(sim_gripper):
    scene = Scene(make_box((0.08, 0.03, 0.02)), sim_gripper("franka"))
    for yaw in (0.0, 90.0, 180.0, 270.0):
        q = scene.settle(yaw).object_pose[3:]
        assert math.degrees(quat.geodesic_angle(q, quat.yaw(math.radians(yaw)))) < 1.0


def test_unstable_state_is_detected(box_scene):
    scene = box_scene("franka")
    scene.reset(0.0)
    assert scene.unstable() is None
    scene.data.qvel[scene.obj_vadr] = np.nan
    assert scene.unstable() is not None
    scene.reset(0.0)
    scene.data.qvel[scene.obj_vadr] = 500.0
    assert "runaway" in scene.unstable()
    scene.reset(0.0)
    assert scene.unstable() is None


@pytest.mark.parametrize("gripper", GRIPPERS)
def test_scene_excludes_no_contacts_of_the_builtin_hands(gripper, box_scene):
    """Only hand bodies that overlap at a preshape get their contacts excluded; the built-in hands
    have none, so their scenes are what they were (MuJoCo's parent-child filter and the models'
    own exclusions aside)."""
    from shapegrasp.grippers.model import hand_model

    scene = box_scene(gripper)
    assert scene.self_overlaps == []
    assert scene.model.nexclude == hand_model(scene.description).nexclude
