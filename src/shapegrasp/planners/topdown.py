"""A deterministic top-down grasp heuristic for testing and benchmarking the harness.

Not a planner of the thesis: it looks at the object points above the table (z > 5 mm), centres the
hand over their centroid, turns it so that the closing direction (+y of the gripper frame) lies
along the narrowest horizontal direction of the points (principal axes in xy), takes the first
preshape (the widest of the built-in grippers), and lowers the fingertips to ``tip_clearance`` above the table (or to the middle of the
object when that is higher for a short object). It has the signature of a harness planner:
``planner(points, viewpoint, gripper, seed) -> list[Grasp]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shapegrasp.errors import CloudError
from shapegrasp.geometry import quaternion as quat
from shapegrasp.geometry import transforms as tf
from shapegrasp.grippers.gripper import Gripper
from shapegrasp.planners.config import TopDownConfig
from shapegrasp.planners.result import PREGRASP_DISTANCE, Grasp, PlanResult
from shapegrasp.planners.stats import PlanStats, StageTimer

__all__ = ["TopDownPlanner", "top_down_grasp", "plan_topdown"]


def top_down_grasp(
    points: np.ndarray,
    gripper: Gripper,
    preshape: int | None = None,
    tip_clearance: float = 0.012,
    table_z: float = 0.005,
    yaw_offset: float = 0.0,
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> Grasp:
    """One top-down grasp over the centroid of the object points.

    Args:
        points: ``(N, 3)`` cloud in the harness frame (z up, table at z = 0).
        gripper: the gripper.
        preshape: preshape index (None: the first, the widest in the built-in descriptions).
        tip_clearance: fingertip height above the table, m.
        table_z: points at or below this height are table.
        yaw_offset: extra rotation about the vertical, rad (for perturbation tests).
        offset: extra translation of the flange, m (world frame).
    """
    pts = np.asarray(points, dtype=np.float64)
    obj = pts[pts[:, 2] > table_z]
    if len(obj) < 3:
        raise CloudError(f"top-down grasp: only {len(obj)} object points above the table")
    c = obj.mean(axis=0)
    xy = obj[:, :2] - c[:2]
    w, V = np.linalg.eigh(xy.T @ xy / len(xy))
    narrow = V[:, 0]  # eigenvector of the smallest eigenvalue: narrowest horizontal direction
    p = gripper.preshapes[0 if preshape is None else preshape]
    preshape = p.index
    # Gripper axes in the world: z down (approach), y along the narrow direction, x = y × z.
    y = np.array([narrow[0], narrow[1], 0.0])
    y /= np.linalg.norm(y)
    z = np.array([0.0, 0.0, -1.0])
    x = np.cross(y, z)
    R = np.stack([x, y, z], axis=1)
    if yaw_offset:
        cz, sz = np.cos(yaw_offset), np.sin(yaw_offset)
        R = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]]) @ R
    tip_depth = float(p.points_G[:, 2].max())  # flange to fingertip along the approach axis
    top = float(obj[:, 2].max())
    tip_z = max(tip_clearance, min(0.5 * top, top - 0.015))
    pos = np.array([c[0], c[1], tip_z + tip_depth]) + np.asarray(offset)
    pose = np.concatenate([pos, quat.from_rotmat(R)])
    tcp = tf.transform_points(pose, p.tcp[None])[0]
    return Grasp(
        pose=pose,
        preshape=p.name,
        preshape_index=preshape,
        joints=dict(p.joints),
        matching_error=float("nan"),
        clearance=float("nan"),
        com_distance=float(np.linalg.norm(tcp - c)),
        score=0.0,
        pregrasp=tf.back_off(pose, PREGRASP_DISTANCE),
        tcp=tcp,
    )


@dataclass(frozen=True)
class TopDownPlanner:
    """:func:`top_down_grasp` as a harness planner (picklable, so it runs in worker processes)."""

    preshape: int | None = None  # preshape index (None: the first)
    tip_clearance: float = 0.012  # m above the table
    target_radius: float = 0.04  # m, with a target point: only the points within this horizontal distance of it

    def __call__(self, points: np.ndarray, viewpoint: np.ndarray, gripper: Gripper, seed: int, target=None) -> list[Grasp]:
        pts = np.asarray(points, dtype=np.float64)
        if target is not None:  # a cluttered table: grasp what stands around the target point
            t = np.asarray(target, dtype=np.float64)
            pts = pts[np.linalg.norm(pts[:, :2] - t[None, :2], axis=1) <= self.target_radius]
        return [top_down_grasp(pts, gripper, self.preshape, self.tip_clearance)]


def plan_topdown(planning_input, gripper: Gripper, cfg: TopDownConfig, device, seed: int) -> PlanResult:
    """:func:`top_down_grasp` as a registered method (``sim-topdown``): on the prepared input's
    points in a z-up frame with the table at z = 0 (the input frame itself for ``table="z0"``)."""
    timer = StageTimer()
    pts = planning_input.points_cloud
    if pts is None:
        raise CloudError("sim-topdown needs the input points (a PlanningInput made by prepare())")
    T = np.asarray(planning_input.T_cloud_plan, dtype=np.float64)
    shift_only = bool(np.allclose(T[3:], [1.0, 0.0, 0.0, 0.0]) and T[2] == 0.0)
    if not planning_input.has_table:
        raise CloudError("sim-topdown needs a table (it grasps from above what stands on it)")
    if shift_only:  # z up, the table at z = 0 already: the harness's own frame
        g = top_down_grasp(pts, gripper, cfg.preshape, cfg.tip_clearance)
    else:
        g = top_down_grasp(tf.inverse_transform_points(T, pts), gripper, cfg.preshape, cfg.tip_clearance)
        g.pose = tf.compose_poses(T, g.pose)
        g.pregrasp = tf.compose_poses(T, g.pregrasp)
        g.tcp = tf.transform_points(T, g.tcp[None])[0]
    timer.lap("optimise")
    stats = PlanStats.of_input(planning_input, particles=1, preshapes=1)
    return PlanResult.of_planner("sim-topdown", gripper, [g], timer, cfg, stats, planning_input)
