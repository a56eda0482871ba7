"""examples/ros_bridge.py: the grasps written as a ROS 2 bag read back as the same poses."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from shapegrasp.data.bundled import bundled_cloud
from shapegrasp.geometry import quaternion as Q
from shapegrasp.io.prepare import prepare
from shapegrasp.planners import plan

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "ros_bridge.py"


def _example():
    spec = importlib.util.spec_from_file_location("ros_bridge", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_bag_holds_the_ranked_grasps_in_ros_conventions(tmp_path, sim_gripper, storage):
    ex = _example()
    pts, vp, _ = bundled_cloud()
    res = plan(prepare(pts, table="z0", viewpoint=vp), sim_gripper("franka"), method="antipodal")
    assert res.grasps
    out = ex.write_bag(tmp_path / "bag", res, pts, "base_link", "flange", sim_gripper("franka"), storage, 1_700_000_000_123_456_789)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    msgs = {}
    with Reader(out) as r:
        for conn, stamp, raw in r.messages():
            msgs[conn.topic] = (stamp, ts.deserialize_cdr(raw, conn.msgtype))
    assert set(msgs) == {"/grasps/poses", "/grasps/widths", "/grasps/scores", "/grasps/cloud"}
    stamp, poses = msgs["/grasps/poses"]
    assert stamp == 1_700_000_000_123_456_789 and poses.header.frame_id == "base_link"
    assert poses.header.stamp.sec == 1_700_000_000 and poses.header.stamp.nanosec == 123_456_789
    got = np.array(
        [
            [p.position.x, p.position.y, p.position.z, p.orientation.w, p.orientation.x, p.orientation.y, p.orientation.z]
            for p in poses.poses
        ]
    )
    want = np.array([g.pose for g in res.grasps])
    assert np.allclose(got[:, :3], want[:, :3], atol=1e-12)
    assert np.allclose(np.abs((Q.normalize(got[:, 3:]) * want[:, 3:]).sum(1)), 1.0, atol=1e-9)  # same rotation, xyzw on the wire
    assert np.allclose(msgs["/grasps/scores"][1].data, [g.score for g in res.grasps], rtol=1e-6)
    assert len(msgs["/grasps/widths"][1].data) == len(res.grasps) and (msgs["/grasps/widths"][1].data > 0).all()
    cloud = msgs["/grasps/cloud"][1]
    xyz = np.frombuffer(cloud.data.tobytes(), dtype=np.float32).reshape(-1, 3)
    assert cloud.width == len(pts) and np.allclose(xyz, pts, atol=1e-6)


def test_the_example_runs_from_the_command_line(tmp_path, sim_gripper):
    sim_gripper("franka")
    ex = _example()
    assert ex.main(["--out", str(tmp_path / "b"), "--method", "antipodal"]) == 0
    assert (tmp_path / "b" / "metadata.yaml").is_file()
    assert ex.main(["--out", str(tmp_path / "b"), "--method", "antipodal"]) == 2  # refuses to overwrite
