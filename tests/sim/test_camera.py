"""Ray-cast depth views: geometry of a known box, noise, seeding, hand exclusion, full clouds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shapegrasp.data.objects import load_object, make_box
from shapegrasp.errors import ConfigError
from shapegrasp.geometry import quaternion as quat
from shapegrasp.geometry import transforms as tf
from shapegrasp.sim.camera import CameraConfig, camera_pose, full_cloud, render_depth
from shapegrasp.sim.scene import Scene

EXT = np.array([0.08, 0.05, 0.04])  # box side lengths, m


@pytest.fixture(scope="module")
def box(sim_gripper):
    scene = Scene(make_box(tuple(EXT)), sim_gripper("franka"))
    scene.reset(0.0)
    return scene


def _faces(scene):
    """Outward normals and offsets (n·p = d) of the settled box's six faces, world frame."""
    T = scene.object_pose()
    R = quat.to_rotmat(T[3:])
    out = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            n = sign * R[:, axis]
            out.append((n, float(n @ T[:3] + EXT[axis] / 2)))
    return out


@pytest.mark.parametrize("elevation, azimuth", [(35.0, 180.0), (60.0, 150.0), (15.0, 230.0)])
def test_depth_view_of_a_box_sees_exactly_its_visible_faces(box, elevation, azimuth):
    cfg = CameraConfig(elevation=elevation, azimuth=azimuth)
    view = render_depth(box, cfg, noise=False)
    cam = view.camera_position
    obj = view.object_points
    table = view.points[view.labels == 0]
    assert len(obj) > 300 and len(table) > 300
    faces = _faces(box)
    dist = np.stack([np.abs(obj @ n - d) for n, d in faces], axis=1)  # (N, 6)
    on_face = dist.argmin(axis=1)
    assert dist.min(axis=1).max() < 1e-6  # every object point lies on a face plane
    inside = np.all([obj @ n - d <= 1e-6 for n, d in faces], axis=0)
    assert inside.all()  # ... and within the box
    for k, (n, d) in enumerate(faces):
        facing = n @ cam - d > 0  # the camera is on the outer side of this face
        hits = int((on_face == k).sum())
        if facing:
            assert hits > 10, f"visible face {k} got only {hits} points"
        else:
            assert hits == 0, f"hidden face {k} got {hits} points"
    np.testing.assert_allclose(table[:, 2], 0.0, atol=1e-9)  # table points on z = 0
    # no table point under the box's footprint (it is hidden by the box)
    T = box.object_pose()
    local = tf.transform_points(tf.invert_pose(T), table)
    under = (np.abs(local[:, 0]) < EXT[0] / 2 - 1e-3) & (np.abs(local[:, 1]) < EXT[1] / 2 - 1e-3)
    assert not under.any()
    # cropped to a box around the object
    v = box.object_vertices_world()
    assert (table[:, :2] >= v.min(0)[:2] - cfg.crop_margin - 1e-9).all()
    assert (table[:, :2] <= v.max(0)[:2] + cfg.crop_margin + 1e-9).all()


def test_default_camera_faces_the_robot_side(box):
    view = render_depth(box, noise=False)
    assert view.camera_position[0] < -0.3 and view.camera_position[2] > 0.2
    assert view.T_world_cam.shape == (7,)
    assert view.depth.shape == (CameraConfig().height, CameraConfig().width)


def test_camera_pose_looks_at_the_target():
    target = np.array([0.1, -0.2, 0.05])
    for el, az in [(30, 180), (89.9, 0), (90, 45), (-10, 300)]:
        T = camera_pose(target, 0.6, el, az)
        R = quat.to_rotmat(T[3:])
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
        fwd = R[:, 2]
        np.testing.assert_allclose(fwd, (target - T[:3]) / np.linalg.norm(target - T[:3]), atol=1e-9)
        assert np.linalg.norm(T[:3] - target) == pytest.approx(0.6)
        if el < 89:
            assert R[2, 1] < 0  # image "down" points down in the world


def test_noise_is_seeded_and_sized(box):
    cfg = CameraConfig(dropout=0.05)
    a = render_depth(box, cfg, seed=7)
    b = render_depth(box, cfg, seed=7)
    c = render_depth(box, cfg, seed=8)
    np.testing.assert_array_equal(a.points, b.points)
    assert a.points.shape != c.points.shape or not np.array_equal(a.points, c.points)
    exact = render_depth(box, cfg, noise=False)
    assert len(a.points) < len(exact.points)  # dropout removed some
    table = a.points[a.labels == 0]
    z_cam = np.linalg.norm(table - a.camera_position, axis=1)
    sigma = cfg.noise_a + cfg.noise_b * z_cam.mean() ** 2
    sin_el = math.sin(math.radians(cfg.elevation))
    assert 0.3 * sigma * sin_el < table[:, 2].std() < 3.0 * sigma  # noise along the ray, seen in z


def test_grazing_surfaces_drop_out(box):
    base = CameraConfig(dropout=0.0, noise_a=0.0, noise_b=0.0)
    low = CameraConfig(dropout=0.0, noise_a=0.0, noise_b=0.0, elevation=3.0)
    # at 3 degrees the table is seen almost edge-on (incidence > 80 degrees): most of it drops out
    assert render_depth(box, low).info["table_points"] < 0.3 * render_depth(box, low, noise=False).info["table_points"]
    assert render_depth(box, base).info["table_points"] > 0.9 * render_depth(box, base, noise=False).info["table_points"]


def test_the_hand_is_not_in_the_view(box, sim_gripper):
    g = sim_gripper("franka")
    box.reset(0.0)
    ref = render_depth(box, noise=False)
    # put the hand right between the camera and the box
    mid = 0.5 * (ref.camera_position + box.object_pose()[:3])
    box.place_hand(np.array([*mid, 1.0, 0.0, 0.0, 0.0]), g.preshapes[0].joints)
    view = render_depth(box, noise=False)
    np.testing.assert_array_equal(view.points, ref.points)
    box.reset(0.0)


def test_full_cloud_lies_on_the_outer_surface():
    mug = load_object("mug")
    pts = full_cloud(mug, 1500, seed=1)
    assert pts.shape == (1500, 3)
    np.testing.assert_array_equal(pts, full_cloud(mug, 1500, seed=1))
    # no point strictly inside any piece (internal faces of the decomposition are removed)
    for p in mug.parts:
        n = np.asarray(p.mesh.face_normals)
        d = np.einsum("ij,ij->i", n, np.asarray(p.mesh.triangles_center))
        assert not ((pts @ n.T - d).max(axis=1) < -1e-3).any()
    pose = np.array([0.1, 0.0, 0.0, *quat.yaw(math.radians(90))])
    moved = full_cloud(mug, 1500, pose=pose, seed=1)
    np.testing.assert_allclose(moved, tf.transform_points(pose, pts), atol=1e-12)


def test_camera_config_validation():
    with pytest.raises(ConfigError):
        CameraConfig(width=1)
    with pytest.raises(ConfigError):
        CameraConfig(elevation=120.0)
    with pytest.raises(ConfigError):
        CameraConfig(dropout=1.0)
    assert CameraConfig().intrinsics()["cx"] == pytest.approx(159.5)
