"""A ROS 2 bridge that needs no ROS install: plan grasps and write them as a ROS 2 bag.

    python examples/ros_bridge.py --out grasps_bag [--server localhost:5557] [--cloud scan.ply]
                                  [--frame-id base_link] [--frame flange|tcp] [--storage sqlite3|mcap]

The grasps come from a running ``shapegrasp serve`` (``--server``) or are planned in this process;
the cloud is a file (``--cloud``, metres, z up with the table at z = 0 unless ``--table auto``) or
the bundled view of the duck. The bag (written with ``rosbags``, pure Python) holds, all with the
same header (``--frame-id``, one stamp):

* ``/grasps/poses`` — ``geometry_msgs/msg/PoseArray``: the ranked grasps, best first, as flange
  poses (what MoveIt's ``moveit_msgs/Grasp.grasp_pose`` expects) or TCP frames (``--frame tcp``);
  quaternions in ROS's xyzw order (docs/FRAMES.md, "Exports");
* ``/grasps/widths`` — ``std_msgs/msg/Float32MultiArray``: each grasp's preshape opening, m;
* ``/grasps/scores`` — ``std_msgs/msg/Float32MultiArray``: each grasp's ranking score;
* ``/grasps/cloud`` — ``sensor_msgs/msg/PointCloud2``: the input cloud (x, y, z float32).

``ros2 bag play grasps_bag`` then replays them into a ROS graph (RViz shows the PoseArray over the
cloud); ``ros2 bag info`` lists them. A live node does the same with the client: build the
``PoseArray`` from ``Client.plan(...)`` in a callback and publish it instead of writing it.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def plan_grasps(args, points: np.ndarray, viewpoint):
    if args.server:
        from shapegrasp.client import Client

        with Client(args.server) as c:
            return c.plan(points, gripper=args.gripper, method=args.method, table=args.table, viewpoint=viewpoint)
    from shapegrasp.io.prepare import prepare
    from shapegrasp.planners import plan

    inp = prepare(points, table=args.table, viewpoint=viewpoint)
    return plan(inp, args.gripper, method=args.method)


def write_bag(out: Path, result, points: np.ndarray, frame_id: str, frame: str, gripper, storage: str, stamp_ns: int) -> Path:
    """Write the grasps of ``result`` and the cloud as a ROS 2 bag at ``out``."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from shapegrasp.planners.export import hand_offsets, ros_poses

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Pose, Point, Quat = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    PoseArray, F32 = T["geometry_msgs/msg/PoseArray"], T["std_msgs/msg/Float32MultiArray"]
    Layout, Dim = T["std_msgs/msg/MultiArrayLayout"], T["std_msgs/msg/MultiArrayDimension"]
    Cloud, Field = T["sensor_msgs/msg/PointCloud2"], T["sensor_msgs/msg/PointField"]

    header = Header(stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=frame_id)
    items = ros_poses(result.grasps, frame_id, frame=frame, gripper=gripper)
    poses = PoseArray(
        header=header,
        poses=[
            Pose(
                position=Point(x=d["position"]["x"], y=d["position"]["y"], z=d["position"]["z"]),
                orientation=Quat(x=d["orientation"]["x"], y=d["orientation"]["y"], z=d["orientation"]["z"], w=d["orientation"]["w"]),
            )
            for d in items
        ],
    )
    offsets = hand_offsets(gripper)

    def floats(values, label: str):
        v = np.asarray(values, dtype=np.float32)
        return F32(layout=Layout(dim=[Dim(label=label, size=len(v), stride=len(v))], data_offset=0), data=v)

    widths = floats([offsets[g.preshape]["opening"] for g in result.grasps], "grasp")
    scores = floats([g.score for g in result.grasps], "grasp")
    xyz = np.ascontiguousarray(points, dtype=np.float32)
    cloud = Cloud(
        header=header,
        height=1,
        width=len(xyz),
        fields=[Field(name=n, offset=4 * i, datatype=Field.FLOAT32, count=1) for i, n in enumerate("xyz")],
        is_bigendian=False,
        point_step=12,
        row_step=12 * len(xyz),
        data=np.frombuffer(xyz.tobytes(), dtype=np.uint8),
        is_dense=True,
    )
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(out, version=8, storage_plugin=plugin) as w:
        for topic, msg in (("/grasps/poses", poses), ("/grasps/widths", widths), ("/grasps/scores", scores), ("/grasps/cloud", cloud)):
            conn = w.add_connection(topic, msg.__msgtype__, typestore=ts)
            w.write(conn, stamp_ns, ts.serialize_cdr(msg, msg.__msgtype__))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Plan grasps and write them as a ROS 2 bag (no ROS install needed).")
    ap.add_argument("--out", required=True, help="bag folder to create")
    ap.add_argument("--server", help="host:port of a running `shapegrasp serve` (default: plan in this process)")
    ap.add_argument("--cloud", help="cloud file, metres (default: the bundled view of the duck)")
    ap.add_argument("--table", default="z0", help="auto, none or z0 (default z0: z up, table at z = 0)")
    ap.add_argument("--gripper", default="franka")
    ap.add_argument("--method", default="as-icp")
    ap.add_argument("--frame-id", default="base_link", help="header.frame_id: the frame the cloud is in")
    ap.add_argument("--frame", default="flange", choices=["flange", "tcp"], help="flange poses (MoveIt) or TCP frames")
    ap.add_argument("--storage", default="sqlite3", choices=["sqlite3", "mcap"])
    args = ap.parse_args(argv)

    from shapegrasp.grippers import load_gripper

    if args.cloud:
        from shapegrasp.io.clouds import read_cloud

        points, viewpoint = read_cloud(args.cloud), None
    else:
        from shapegrasp.data.bundled import bundled_cloud

        points, viewpoint, _ = bundled_cloud()
    out = Path(args.out)
    if out.exists():
        print(f"ros_bridge: {out} exists; give a new folder", file=sys.stderr)
        return 2
    result = plan_grasps(args, points, viewpoint)
    write_bag(out, result, points, args.frame_id, args.frame, load_gripper(args.gripper), args.storage, time.time_ns())
    print(f"wrote {len(result.grasps)} grasps ({args.frame} poses in {args.frame_id}) and {len(points)} points to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
