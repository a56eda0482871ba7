"""Exports to other stacks' conventions: every conversion round-trips to the same flange poses
within 1e-9, and each matches its documented convention (docs/FRAMES.md, "Exports")."""

from __future__ import annotations

import json

import numpy as np
import pytest

from shapegrasp.cli.main import main
from shapegrasp.geometry import quaternion as quat
from shapegrasp.planners import export, plan
from shapegrasp.planners.result import Grasp

SMALL = {"iterations": 8, "init": {"per_preshape": 4, "top_down": 2}}


@pytest.fixture(scope="module")
def franka():
    from shapegrasp.grippers import load_gripper

    return load_gripper("franka")


@pytest.fixture(scope="module")
def planned(box_input, franka):
    r = plan(box_input, franka, method="sgd-icp", config=SMALL, seed=0)
    assert len(r.grasps) >= 3
    return r


def _random_grasps(gripper, n=12, seed=0) -> list[Grasp]:
    rng = np.random.default_rng(seed)
    q = quat.normalize(rng.normal(size=(n, 4)))
    t = rng.uniform(-0.3, 0.3, size=(n, 3))
    out = []
    for i in range(n):
        p = gripper.preshapes[i % len(gripper.preshapes)]
        pose = np.r_[t[i], q[i]]
        out.append(Grasp(pose, p.name, i % len(gripper.preshapes), dict(p.joints), 0.0, 0.01, 0.0, float(n - i), pose, t[i]))
    return out


def _same_poses(a: np.ndarray, b: np.ndarray) -> None:
    # b: the poses as planned (a float32 planner's quaternions are unit to ~1e-7; exports normalise them)
    np.testing.assert_allclose(a[:, :3], b[:, :3], atol=1e-9)
    np.testing.assert_allclose(quat.canonical(a[:, 3:]), quat.canonical(quat.normalize(b[:, 3:])), atol=1e-9)


def test_tcp_frames_hold_the_recorded_tcp_and_round_trip(planned, franka):
    T, widths = export.tcp_frames(planned.grasps, franka)
    assert T.shape == (len(planned.grasps), 4, 4) and np.allclose(T[:, 3], [0, 0, 0, 1])
    # the frame's origin is the TCP the planner recorded; its rotation is the flange's
    np.testing.assert_allclose(T[:, :3, 3], np.stack([g.tcp for g in planned.grasps]), atol=1e-6)
    np.testing.assert_allclose(T[:, :3, :3], quat.to_rotmat(quat.normalize(np.stack([g.pose[3:] for g in planned.grasps]))), atol=1e-12)
    assert np.all((widths > 0.01) & (widths <= franka.max_opening + 0.003))  # pad to pad, within a few mm of the stated opening
    poses, names = export.from_tcp_frames(T, widths, franka)
    assert names == [g.preshape for g in planned.grasps]
    _same_poses(poses, np.stack([g.pose for g in planned.grasps]))


def test_graspnet_rows_follow_its_gripper_frame_and_round_trip(franka):
    grasps = _random_grasps(franka)
    rows = export.graspnet_array(grasps, franka, object_id=7)
    assert rows.shape == (len(grasps), 17) and np.all(rows[:, 16] == 7) and np.all(rows[:, 2] == export.GRASPNET_HEIGHT)
    R_ours = quat.to_rotmat(np.stack([g.pose[3:] for g in grasps]))
    R_gn = rows[:, 4:13].reshape(-1, 3, 3)
    np.testing.assert_allclose(R_gn[:, :, 0], R_ours[:, :, 2], atol=1e-12)  # GraspNet approaches along +x ...
    np.testing.assert_allclose(R_gn[:, :, 1], R_ours[:, :, 1], atol=1e-12)  # ... and closes along +y
    np.testing.assert_allclose(np.linalg.det(R_gn), 1.0, atol=1e-12)
    # the fingertips: depth ahead of the translation along the approach, where our hand's fingertips are
    offs = export.hand_offsets(franka)
    for g, row in zip(grasps, rows):
        o = offs[g.preshape]
        tip_ours = g.pose[:3] + quat.rotate(g.pose[3:], o["centre"] + np.array([0.0, 0.0, o["depth"]]))
        np.testing.assert_allclose(row[13:16] + row[3] * row[4:13].reshape(3, 3)[:, 0], tip_ours, atol=1e-12)
    poses, names = export.from_graspnet_array(rows, franka)
    assert names == [g.preshape for g in grasps]
    _same_poses(poses, np.stack([g.pose for g in grasps]))


def test_ros_poses_are_xyzw_and_round_trip(franka):
    grasps = _random_grasps(franka, seed=1)
    items = export.ros_poses(grasps, "base_link")
    assert {d["frame_id"] for d in items} == {"base_link"}
    g0 = grasps[0]
    assert items[0]["orientation"]["w"] == pytest.approx(g0.pose[3]) and items[0]["orientation"]["x"] == pytest.approx(g0.pose[4])
    _same_poses(export.from_ros_poses(json.loads(json.dumps(items))), np.stack([g.pose for g in grasps]))
    # the TCP variant is the same rotation at the TCP
    tcp = export.from_ros_poses(export.ros_poses(grasps, "base_link", frame="tcp", gripper=franka))
    T, _ = export.tcp_frames(grasps, franka)
    np.testing.assert_allclose(tcp[:, :3], T[:, :3, 3], atol=1e-12)


def test_cli_writes_each_format(planned, tmp_path, capsys):
    path = tmp_path / "plan.json"
    planned.save(path)
    assert main(["export", str(path), "--format", "ros", "--frame-id", "camera", "--top", "2", "--out", str(tmp_path / "poses.json")]) == 0
    items = json.loads((tmp_path / "poses.json").read_text())
    assert len(items) == 2 and items[0]["frame_id"] == "camera"
    assert main(["export", str(path), "--format", "graspnet", "--out", str(tmp_path / "gg")]) == 0
    rows = np.load(tmp_path / "gg.npy")
    assert rows.shape == (len(planned.grasps), 17)
    assert main(["export", str(path), "--format", "tcp-frames", "--out", str(tmp_path / "tcp.npz")]) == 0
    z = np.load(tmp_path / "tcp.npz")
    assert z["frames"].shape == (len(planned.grasps), 4, 4) and list(z["preshapes"]) == [g.preshape for g in planned.grasps]
    assert main(["export", str(tmp_path / "missing.json"), "--format", "ros"]) == 2
    assert "grasp file not found" in capsys.readouterr().err
