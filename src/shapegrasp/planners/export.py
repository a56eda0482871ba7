"""Grasps in the conventions of other stacks, and back (docs/FRAMES.md, "Exports").

Three targets, each with its inverse so that a conversion can be checked by a round trip:

* **TCP frames** (the convention of learned planners such as Contact-GraspNet): a 4 × 4 matrix
  ``T_cloud_tcp`` per grasp — the flange's rotation (approach +z, closing +y) at the tool centre
  point — and the preshape's opening width in metres.
* **graspnetAPI arrays**: ``(n, 17)`` rows ``[score, width, height, depth, R (9, row-major),
  t (3), object_id]`` as ``GraspGroup`` stores them. GraspNet's gripper frame approaches along
  +x and closes along +y, so ``R_gn = R · M`` with ``M`` taking (x, y, z) to (z, y, -x); ``t`` is
  the middle of the opening at the TCP's depth and ``depth`` the distance from there to the
  fingertips along the approach.
* **ROS poses**: a list of ``{"frame_id", "position": {x, y, z}, "orientation": {x, y, z, w}}``
  (geometry_msgs/PoseStamped without the stamp; quaternion **xyzw**, ROS's order), of the flange
  (``frame="flange"``, what MoveIt's ``Grasp.grasp_pose`` expects) or of the TCP frame.

Everything is float64 numpy through :mod:`shapegrasp.geometry` (one quaternion kernel).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from shapegrasp.errors import ConfigError
from shapegrasp.geometry import quaternion as quat
from shapegrasp.geometry import transforms as tf

__all__ = [
    "FORMATS",
    "GRASPNET_HEIGHT",
    "GN_FROM_OURS",
    "hand_offsets",
    "tcp_frames",
    "from_tcp_frames",
    "graspnet_array",
    "from_graspnet_array",
    "ros_poses",
    "from_ros_poses",
]

FORMATS = ("tcp-frames", "graspnet", "ros")
GRASPNET_HEIGHT = 0.02  # m: graspnetAPI's default gripper height (the fingers' extent along its z)
# Columns: GraspNet's (approach, closing, approach x closing) in our gripper frame: (+z, +y, -x).
GN_FROM_OURS = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])


def hand_offsets(gripper) -> dict[str, dict[str, Any]]:
    """Per preshape: its index, TCP offset (flange frame), opening, and the graspnet centre and depth.

    ``centre`` is the middle of the opening at the TCP's depth in the flange frame (the TCP itself
    for a symmetric parallel hand) and ``depth`` the distance from it to the fingertips along +z.
    """
    import torch

    from shapegrasp.planners.contact import hand_geometry

    geo = hand_geometry(gripper, torch.device("cpu"), torch.float64)
    out = {}
    for i, p in enumerate(gripper.preshapes):
        tcp = np.asarray(p.tcp, dtype=np.float64)
        out[p.name] = {
            "index": i,
            "tcp": tcp,
            "opening": float(geo.opening[i]),
            "centre": tcp + geo.centre[i].numpy(),
            "depth": float(geo.z_tip[i]),
        }
    return out


def _poses(grasps) -> np.ndarray:
    if not grasps:
        return np.zeros((0, 7))
    poses = np.stack([np.asarray(g.pose, dtype=np.float64) for g in grasps])
    poses[:, 3:] = quat.normalize(poses[:, 3:])  # poses planned in float32 are unit to ~1e-7 only
    return poses


def _offsets_of(grasps, offsets: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    for g in grasps:
        if g.preshape not in offsets:
            raise ConfigError(
                f"grasp preshape {g.preshape!r} is not a preshape of this gripper ({', '.join(offsets)}); pass the gripper that planned it"
            )
        rows.append(offsets[g.preshape])
    return rows


def tcp_frames(grasps, gripper) -> tuple[np.ndarray, np.ndarray]:
    """``(n, 4, 4)`` TCP frames ``T_cloud_tcp`` and ``(n,)`` opening widths (m)."""
    offs = _offsets_of(grasps, hand_offsets(gripper))
    poses = _poses(grasps)
    T = tf.pose_to_matrix(poses) if len(poses) else np.zeros((0, 4, 4))
    if len(poses):
        tcp_local = np.stack([o["tcp"] for o in offs])
        T[:, :3, 3] = poses[:, :3] + quat.rotate(poses[:, 3:], tcp_local)
    return T, np.array([o["opening"] for o in offs], dtype=np.float64)


def _preshape_by_width(widths: np.ndarray, offsets: dict[str, dict[str, Any]]) -> list[str]:
    names = list(offsets)
    openings = np.array([offsets[n]["opening"] for n in names])
    return [names[int(np.argmin(np.abs(openings - w)))] for w in np.atleast_1d(widths)]


def from_tcp_frames(frames: np.ndarray, widths: np.ndarray, gripper) -> tuple[np.ndarray, list[str]]:
    """Flange poses ``(n, 7)`` and preshape names (the preshape whose opening is nearest each width)."""
    offsets = hand_offsets(gripper)
    names = _preshape_by_width(widths, offsets)
    frames = np.asarray(frames, dtype=np.float64).reshape(-1, 4, 4)
    poses = tf.matrix_to_pose(frames)
    tcp_local = np.stack([offsets[n]["tcp"] for n in names]) if names else np.zeros((0, 3))
    poses[:, :3] = frames[:, :3, 3] - quat.rotate(poses[:, 3:], tcp_local)
    return poses, names


def graspnet_array(grasps, gripper, object_id: int = -1) -> np.ndarray:
    """``(n, 17)`` graspnetAPI rows (module docstring); scores are ours (higher is better)."""
    offs = _offsets_of(grasps, hand_offsets(gripper))
    poses = _poses(grasps)
    out = np.zeros((len(poses), 17))
    if not len(poses):
        return out
    R = quat.to_rotmat(poses[:, 3:]) @ GN_FROM_OURS
    centre = np.stack([o["centre"] for o in offs])
    out[:, 0] = [g.score for g in grasps]
    out[:, 1] = [o["opening"] for o in offs]
    out[:, 2] = GRASPNET_HEIGHT
    out[:, 3] = [o["depth"] for o in offs]
    out[:, 4:13] = R.reshape(-1, 9)
    out[:, 13:16] = poses[:, :3] + quat.rotate(poses[:, 3:], centre)
    out[:, 16] = object_id
    return out


def from_graspnet_array(rows: np.ndarray, gripper) -> tuple[np.ndarray, list[str]]:
    """Flange poses ``(n, 7)`` and preshape names from graspnetAPI rows (preshape by width)."""
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, 17)
    offsets = hand_offsets(gripper)
    names = _preshape_by_width(rows[:, 1], offsets)
    R = rows[:, 4:13].reshape(-1, 3, 3) @ GN_FROM_OURS.T
    q = quat.from_rotmat(R)
    centre = np.stack([offsets[n]["centre"] for n in names]) if names else np.zeros((0, 3))
    t = rows[:, 13:16] - quat.rotate(q, centre)
    return np.concatenate([t, q], axis=-1), names


def ros_poses(grasps, frame_id: str, frame: str = "flange", gripper=None) -> list[dict[str, Any]]:
    """ROS-style poses (xyzw quaternions) of the flange, or of the TCP frame (needs ``gripper``)."""
    if frame not in ("flange", "tcp"):
        raise ConfigError(f"unknown frame {frame!r}; use flange or tcp")
    poses = _poses(grasps)
    if frame == "tcp":
        if gripper is None:
            raise ConfigError("the TCP frame needs the gripper that planned the grasps")
        T, _ = tcp_frames(grasps, gripper)
        poses = np.concatenate([T[:, :3, 3], poses[:, 3:]], axis=-1) if len(poses) else poses
    out = []
    for g, p in zip(grasps, poses):
        x, y, z, w = quat.wxyz_to_xyzw(p[3:])
        out.append(
            {
                "frame_id": frame_id,
                "position": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
                "orientation": {"x": float(x), "y": float(y), "z": float(z), "w": float(w)},
                "preshape": g.preshape,
                "score": float(g.score),
            }
        )
    return out


def from_ros_poses(items: list[dict[str, Any]]) -> np.ndarray:
    """``(n, 7)`` poses (wxyz) from ROS-style pose dicts."""
    rows = []
    for d in items:
        pos, ori = d["position"], d["orientation"]
        rows.append([pos["x"], pos["y"], pos["z"], ori["w"], ori["x"], ori["y"], ori["z"]])
    return np.asarray(rows, dtype=np.float64).reshape(-1, 7)
