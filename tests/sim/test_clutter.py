"""Cluttered tables: single-object scenes unchanged, layouts without overlap, neighbour collisions, sensor models."""

from __future__ import annotations

import json
import math

import mujoco
import numpy as np
import pytest

from shapegrasp.data.objects import make_box
from shapegrasp.errors import ConfigError
from shapegrasp.geometry import quaternion as quat
from shapegrasp.sim.camera import CameraConfig, depth_edges, render_depth
from shapegrasp.sim.scene import REMOVED_X, Scene, clutter_layout
from shapegrasp.sim.trial import TrialConfig, run_trial
from tests.sim._baseline import BASELINE, snapshot

FAST = TrialConfig(hold_time=0.5, shake_cycles=1)
DOWN = quat.from_rotmat(np.diag([1.0, -1.0, -1.0]))
CAM = CameraConfig(width=128, height=96, fx=116.0, fy=116.0)


def _boxes():
    return [
        make_box((0.05, 0.04, 0.05), 0.1),
        make_box((0.04, 0.04, 0.06), 0.1),
        make_box((0.06, 0.03, 0.04), 0.1),
        make_box((0.03, 0.03, 0.08), 0.05),
    ]


@pytest.fixture(scope="module")
def clutter(sim_gripper):
    objs = _boxes()
    scene = Scene(objs[0], sim_gripper("franka"), neighbours=objs[1:])
    return scene, scene.settle_clutter(3)


def _topdown_over(scene, st, k, gripper, tip=0.015):
    p = gripper.preshapes[0]
    pose = st.poses[k]
    yaw = 2.0 * math.atan2(pose[6], pose[3])  # the box's yaw: close across its local y
    q = quat.multiply(quat.yaw(yaw), DOWN)
    return np.array([pose[0], pose[1], tip + float(p.points_G[:, 2].max()), *q]), p.joints


def test_single_object_scene_trials_and_views_are_unchanged():
    """Against a snapshot taken with the code before multi-object scenes: same model, bit-identical trials and views."""
    mujoco.set_mju_user_warning(lambda msg: None)
    old = json.loads(BASELINE.read_text())
    new = snapshot()
    for k in ("harness", "sizes", "geom_names", "body_names", "model", "views"):
        assert new[k] == old[k], k
    for a, b in zip(new["trials"], old["trials"]):
        assert a.pop("neighbour_shift") == 0.0 and a.pop("neighbour_moved") is False
        assert a.pop("approach_contact") == "" and a.pop("approach_behind_seen") is None  # recorded since the approach diagnosis
        assert a == b  # every field, the final qpos and object pose exactly


def test_clutter_layout_is_seeded_and_without_overlap():
    objs = _boxes()
    a = clutter_layout(objs, seed=5)
    b = clutter_layout(objs, seed=5)
    c = clutter_layout(objs, seed=6)
    np.testing.assert_array_equal(a.positions, b.positions)
    assert not np.allclose(a.positions, c.positions)
    feet = []
    for k, o in enumerate(objs):  # every rotated object's footprint lies inside the area ...
        v = o.vertices @ quat.to_rotmat(quat.yaw(a.yaws[k])).T + a.positions[k]
        assert np.all(np.abs(v[:, :2]) <= 0.2 + 1e-9)
        np.testing.assert_allclose((v[:, :2].min(0) + v[:, :2].max(0)) / 2, a.boxes[k, :2], atol=1e-9)
        feet.append(v[:, :2])
    for i in range(len(objs)):  # ... and no two footprints (convex: boxes) overlap
        for j in range(i + 1, len(objs)):
            axes = [np.array([np.cos(t), np.sin(t)]) for t in (a.yaws[i], a.yaws[j])]
            axes += [np.array([-u[1], u[0]]) for u in axes]
            assert any((feet[i] @ u).max() <= (feet[j] @ u).min() or (feet[j] @ u).max() <= (feet[i] @ u).min() for u in axes)
    with pytest.raises(ConfigError, match="cannot fit"):
        clutter_layout([make_box((0.1, 0.1, 0.05))] * 6, seed=0, area=0.25)
    with pytest.raises(ConfigError, match="does not fit"):
        clutter_layout([make_box((0.3, 0.3, 0.05))], seed=0, area=0.25)


def test_clutter_scene_names_settles_and_is_cached(clutter):
    scene, st = clutter
    m = scene.model
    assert [m.body(b).name for b in scene.object_ids] == ["object", "neighbour_1", "neighbour_2", "neighbour_3"]
    assert m.geom(int(np.nonzero(scene.geom_object == 2)[0][0])).name == "neighbour_2/0"
    assert st.at_rest and st.stable and st.poses.shape == (4, 7)
    heights = [0.05, 0.06, 0.04, 0.08]
    np.testing.assert_allclose(st.poses[:, 2], np.array(heights) / 2, atol=2e-3)  # standing on the table
    assert scene.settle_clutter(3) is st  # cached per layout
    scene.restore(st)
    hit, _ = scene.touching("objects", "objects")
    assert not hit  # no object touches another


def test_targets_neighbours_and_removal(clutter, sim_gripper):
    scene, st = clutter
    scene.restore(st)
    scene.select_target(2)
    np.testing.assert_array_equal(scene.object_pose(), st.poses[2])
    assert scene.object is scene.objects[2] and scene.neighbours == [0, 1, 3]
    assert scene.is_object_geom.sum() == 1 and scene.is_neighbour_geom.sum() == 3
    np.testing.assert_allclose(scene.object_vertices_world(1).mean(0)[:2], st.poses[1, :2], atol=1e-9)
    scene.remove_object(2)
    assert not scene.on_table(2) and scene.object_pose(2)[0] == pytest.approx(REMOVED_X + 4.0)
    rest = scene.settle_in_place()
    assert rest.at_rest and not scene.on_table(2)
    np.testing.assert_allclose(scene.object_poses()[[0, 1, 3]], st.poses[[0, 1, 3]], atol=1e-4)  # the others did not move
    scene.select_target(0)


def test_grasp_in_clutter_holds_and_records_neighbours(clutter, sim_gripper):
    scene, st = clutter
    g = sim_gripper("franka")
    scene.select_target(0)
    r = run_trial(scene, *_topdown_over(scene, st, 0, g), config=FAST, start=st)
    assert r.success, (r.failure, r.detail)
    assert r.neighbour_shift < 0.005 and not r.neighbour_moved
    again = run_trial(scene, *_topdown_over(scene, st, 0, g), config=FAST, start=st)
    assert again.to_dict() | {"wall_time": 0, "phase_wall": {}} == r.to_dict() | {"wall_time": 0, "phase_wall": {}}


def test_hand_driven_into_a_neighbour_is_a_collision_with_neighbour(clutter, sim_gripper):
    scene, st = clutter
    g = sim_gripper("franka")
    scene.select_target(0)
    pose, joints = _topdown_over(scene, st, 1, g)  # fingertips 1.5 cm above the table ...
    y = quat.to_rotmat(pose[3:])[:, 1]
    pose[:3] -= y * 0.04  # ... one open finger (about 4 cm off the axis) coming down onto neighbour 1's top
    r = run_trial(scene, pose, joints, config=FAST, start=st)
    assert r.failure == "collision with neighbour" and not r.success, (r.failure, r.detail)
    assert r.phase in ("pregrasp", "approach", "close")
    # the pre-grasp itself inside a neighbour: that finger's tip 1 cm into its top (the grasp 15 cm lower)
    top = float(scene.object_vertices_world(1)[:, 2].max())
    pose[2] = top - 0.01 + float(g.preshapes[0].points_G[:, 2].max()) - FAST.pregrasp_distance
    r = run_trial(scene, pose, joints, config=FAST, start=st)
    assert r.failure == "collision with neighbour" and r.phase == "pregrasp", (r.failure, r.detail)


def test_clutter_view_covers_the_area_with_instances(clutter):
    scene, st = clutter
    scene.restore(st)
    v = render_depth(scene, CAM, seed=0)
    assert v.instance.dtype == np.int16 and set(np.unique(v.instance)) == {-1, 0, 1, 2, 3}
    np.testing.assert_array_equal(v.labels, (v.instance >= 0).astype(np.int8))
    for k in range(4):
        own = v.points[(v.instance == k) & ~v.flying]  # flying pixels may lie far behind their surface
        assert len(v.points_of(k)) >= len(own) > 0  # every object in view (some partly hidden behind others)
        box = scene.object_vertices_world(k)
        assert np.all(own[:, :2] > box[:, :2].min(0) - 0.02) and np.all(own[:, :2] < box[:, :2].max(0) + 0.02)
    assert v.points[:, 0].min() < -0.15 or v.points[:, 1].max() > 0.15  # the whole area, not one object's footprint
    scene.remove_object(3)
    assert 3 not in set(render_depth(scene, CAM, seed=0).instance.tolist())
    scene.restore(st)


def test_sensor_models(box_scene):
    scene = box_scene("franka")
    scene.reset(0.0)
    simple = CameraConfig(width=128, height=96, fx=116.0, fy=116.0, sensor="simple")
    ideal = render_depth(scene, CameraConfig(sensor="ideal"), seed=0)
    exact = render_depth(scene, CameraConfig(), seed=0, noise=False)
    np.testing.assert_array_equal(ideal.points, exact.points)
    assert not ideal.flying.any() and ideal.info["sensor"] == "ideal"
    # realistic: what simple does, plus edge dropout and flying pixels, deterministic per seed
    real_cfg = CameraConfig(width=128, height=96, fx=116.0, fy=116.0)
    a, b = render_depth(scene, real_cfg, seed=4), render_depth(scene, real_cfg, seed=4)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.flying, b.flying)
    assert a.flying.sum() > 5
    edge, _, _ = depth_edges(render_depth(scene, real_cfg, noise=False).depth, real_cfg.edge_threshold)
    assert edge.reshape(-1)[a.pixel[a.flying]].all()  # flying pixels only at depth edges
    s = render_depth(scene, simple, seed=4)
    assert len(a.points) < len(s.points)  # edge dropout
    no_edges = CameraConfig(width=128, height=96, fx=116.0, fy=116.0, edge_dropout=0.0, flying_pixels=0.0)
    np.testing.assert_array_equal(render_depth(scene, no_edges, seed=4).points, s.points)  # same draws as simple
    # flying points lie between the surfaces: off the box faces and off the table
    fly = a.points[a.flying]
    assert np.mean(fly[:, 2] > 0.003) > 0.5
    with pytest.raises(ConfigError):
        CameraConfig(sensor="kinect")
    with pytest.raises(ConfigError):
        CameraConfig(edge_dropout=0.7, flying_pixels=0.5)
