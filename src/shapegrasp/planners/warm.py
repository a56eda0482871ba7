"""Online re-planning from the previous result (thesis §6.2.3: "correct the grasps online from a
new view by running a few Stein updates from the previous particles").

A plan of ``sgd-icp`` or ``as-icp`` keeps the particles it ended with (:class:`ParticleState`,
``PlanResult.particles``): their TCP-frame poses in the input cloud's frame, best first, and the
object cloud they were matched to. ``plan(new_view, ..., warm_start=previous)`` then

1. estimates the object's apparent motion between the two clouds (:func:`estimate_motion`, a
   trimmed point-to-plane ICP from the centroid shift; the object moved, or the camera did),
2. moves the best ``warm.particles`` previous particles (its grasps in their order first, then
   the rest by score, whatever their preshape: without the Stein phase nothing needs them in
   equal blocks per preshape) by it,
3. runs ``warm.sgd_iterations`` SGD-ICP iterations on the new cloud with the whole inner surface
   (no mini-batch ramp: the particles are already near their optimum),
4. ranks them as a plan from scratch does (collision test with the approach, contact ranking),
   beside the moved particles as they were (``warm.keep_previous``), each pose once, and returns
   the best ``warm.max_grasps`` (20: an update is for following an object at a high rate).

The Stein phase is not repeated. The particles of the previous plan are already spread by it, and
measured on household-val views, Stein updates from converged particles move them off the
surface: on a mug seen twice from the same place, three updates turned the best match from
6.8 mm rms into 16-41 mm whatever the driving weight γ (0 to 1), because the repulsion, scaled by
the median bandwidth of a few particles per preshape, is made for exploring from scratch.

When the two clouds do not overlap after the alignment (another object, a motion beyond
``warm.max_motion``) the plan starts from scratch instead and says so in
``stats["warm_start"]``; a state from another gripper is a :class:`ConfigError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch

from shapegrasp.errors import ConfigError
from shapegrasp.geometry import quaternion as Q
from shapegrasp.geometry import transforms as tf

__all__ = ["ParticleState", "MotionEstimate", "estimate_motion", "particle_state", "plan_warm", "WARM_METHODS"]

WARM_METHODS = ("sgd-icp", "as-icp")


@dataclass
class ParticleState:
    """The particles a plan ended with (not part of the plan JSON; the server keeps them by plan id).

    Attributes:
        method: the method that produced them.
        gripper: the gripper's name (a warm start needs the same hand).
        poses: ``(J, 7)`` TCP-frame poses in the input cloud's frame, best first (the returned
            grasps in their order, then the other particles by score).
        preshape: ``(J,)`` preshape index of each.
        object_points: ``(N, 3)`` the object cloud R they were matched to, input cloud frame.
    """

    method: str
    gripper: str
    poses: np.ndarray
    preshape: np.ndarray
    object_points: np.ndarray

    def best(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The first ``k`` particles (best first): ``(poses (k', 7), preshape (k',))``."""
        k = max(1, min(int(k), len(self.poses)))
        return self.poses[:k], self.preshape[:k]


def particle_state(method: str, pb, theta: torch.Tensor, order: torch.Tensor, score: torch.Tensor, T_cloud_plan) -> ParticleState:
    """The :class:`ParticleState` of a finished plan (``theta``: all particles, planning frame)."""
    J = theta.shape[0]
    rank = torch.full((J,), float(J), dtype=torch.float64)
    rank[order.cpu()] = torch.arange(len(order), dtype=torch.float64)
    # returned grasps first in their order, then the rest by score (stable)
    key = np.lexsort((-score.detach().cpu().double().numpy(), rank.numpy()))
    th = theta.detach().cpu().double()[torch.as_tensor(key)]
    T = torch.as_tensor(np.asarray(T_cloud_plan, dtype=np.float64)).expand(J, 7)
    poses = tf.compose_poses(T, th).numpy()
    obj = tf.transform_points(torch.as_tensor(np.asarray(T_cloud_plan, dtype=np.float64)), pb.object_points.detach().cpu().double()).numpy()
    return ParticleState(method, pb.gripper.name, poses, pb.preshape.detach().cpu().numpy()[key], obj)


@dataclass
class MotionEstimate:
    """The apparent rigid motion of the object from the previous cloud to the new one."""

    pose: np.ndarray  # (7,) T_new_prev: maps previous cloud-frame points onto the new ones
    shift: float  # m: how far the previous cloud's centroid moved (the object's displacement, whatever the frame's origin)
    residual: float  # rms point-to-plane distance of the inlier pairs after the alignment, m
    inliers: float  # share of the previous points with a new point within the trim distance
    iterations: int  # ICP iterations run

    @property
    def translation(self) -> float:
        return self.shift

    @property
    def angle_deg(self) -> float:
        return math.degrees(float(Q.geodesic_angle(self.pose[3:], np.array([1.0, 0.0, 0.0, 0.0]))))


_DAMPING = 1e-4  # of the point-to-plane steps, relative to the mean diagonal of the Gauss-Newton matrix
_STOP_STEP = 1e-4  # m: the motion estimate stops once a step moves the paired points by less than this, rms
# (pairs switching neighbours keep the steps from reaching 0; the SGD-ICP iterations that follow refine the grasps)


def _kabsch(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation minimising ``Σ |R a + t − b|²``."""
    ca, cb = a.mean(0), b.mean(0)
    H = (a - ca).T @ (b - cb)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, cb - R @ ca


def _rotation(axis_angle: np.ndarray) -> np.ndarray:
    """Rotation matrix of an axis-angle vector (Rodrigues)."""
    th = float(np.linalg.norm(axis_angle))
    if th < 1e-12:
        return np.eye(3)
    k = axis_angle / th
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(th) * K + (1.0 - math.cos(th)) * (K @ K)


def estimate_motion(
    previous: np.ndarray,
    current: np.ndarray,
    iterations: int = 20,
    trim: float = 0.01,
    normals: np.ndarray | None = None,
) -> MotionEstimate:
    """Rigid motion taking ``previous`` ``(N, 3)`` onto ``current`` ``(M, 3)`` (both one object's
    cloud, same frame; ``normals``: ``current``'s unit normals, either orientation, default PCA).

    ICP from the centroid shift: three point-to-point (Kabsch) iterations over the pairs within
    4 × ``trim`` bring the clouds together, then damped point-to-plane Gauss-Newton iterations
    over the pairs within ``trim`` (normals of ``current`` by PCA), turning about the pairs'
    centroid, refine it until a step moves the pairs by less than 0.1 mm rms. Point-to-plane is what makes
    it exact on voxel-downsampled clouds: two 5 mm voxel grids sample a face at different places,
    which pulls point-to-point pairs along the face (a box turned by 10° read as 6.8°) but not off it.
    Pairs farther apart than the gate are left out, so that the parts one view sees and the other
    does not do not drag the alignment.
    """
    from scipy.spatial import cKDTree

    from shapegrasp.planners.contact import estimate_normals

    prev = np.asarray(previous, dtype=np.float64)
    cur = np.asarray(current, dtype=np.float64)
    tree = cKDTree(cur)
    normals = estimate_normals(cur, 12) if normals is None else np.asarray(normals, dtype=np.float64)
    R = np.eye(3)
    t = cur.mean(0) - prev.mean(0)
    k = 0
    for k in range(1, iterations + 1):
        moved = prev @ R.T + t
        d, j = tree.query(moved, workers=1)
        coarse = k <= 3
        inl = d < trim * (4.0 if coarse else 1.0)
        if inl.sum() < 6:
            break
        if coarse:
            R, t = _kabsch(prev[inl], cur[j[inl]])
            continue
        p, q, n = moved[inl], cur[j[inl]], normals[j[inl]]
        c = p.mean(0)  # turn about the pairs' centroid: rotation and translation decouple
        A = np.concatenate([np.cross(p - c, n), n], axis=1)  # (K, 6): d(residual)/d(rotation, translation)
        b = ((q - p) * n).sum(1)
        H = A.T @ A
        # damped (Levenberg-Marquardt): a motion the surface does not constrain (about the axis of
        # a can or a bowl, along the plane of a plate) stays put instead of drifting on noise
        x = np.linalg.solve(H + _DAMPING * np.trace(H) / 6.0 * np.eye(6), A.T @ b)
        dR = _rotation(x[:3])
        R, t = dR @ R, dR @ (t - c) + c + x[3:]
        if np.sqrt(np.square(np.cross(x[:3], p - c) + x[3:]).sum(1).mean()) < _STOP_STEP:
            break
    moved = prev @ R.T + t
    d, j = tree.query(moved, workers=1)
    inl = d < trim
    residual = float(np.sqrt((((moved - cur[j]) * normals[j]).sum(1)[inl] ** 2).mean())) if inl.any() else float("inf")
    pose = np.concatenate([t, Q.from_rotmat(R)])
    c = prev.mean(0)
    shift = float(np.linalg.norm(R @ c + t - c))
    return MotionEstimate(pose=pose, shift=shift, residual=residual, inliers=float(inl.mean()), iterations=k)


def _check_state(state, gripper) -> ParticleState:
    from shapegrasp.planners.result import PlanResult

    if isinstance(state, PlanResult):
        if state.particles is None:
            raise ConfigError(
                "warm_start: this result carries no particles (only sgd-icp and as-icp plans of this process or of the server keep them)"
            )
        state = state.particles
    if not isinstance(state, ParticleState):
        raise ConfigError(f"warm_start: expected a PlanResult or a ParticleState, got {type(state).__name__}")
    if state.gripper != gripper.name:
        raise ConfigError(f"warm_start: the previous plan is for the {state.gripper} gripper, not {gripper.name}")
    if len(state.poses) == 0 or int(state.preshape.max()) >= len(gripper.preshapes):
        raise ConfigError("warm_start: the previous plan's particles do not match this gripper's preshapes")
    return state


def plan_warm(method: str, planning_input, gripper, cfg, device: torch.device, seed: int, warm_start):
    """A plan of ``method`` (sgd-icp or as-icp) that starts from ``warm_start``'s particles."""
    from shapegrasp.planners.icp import History, SGDLoop, run_sgd
    from shapegrasp.planners.problem import object_normals_of, problem_with_particles
    from shapegrasp.planners.registry import REGISTRY
    from shapegrasp.planners.sgd_icp import finish
    from shapegrasp.planners.stats import StageTimer

    if method not in WARM_METHODS:
        raise ConfigError(f"warm starts are supported by {' and '.join(WARM_METHODS)}, not {method}")
    state = _check_state(warm_start, gripper)
    w = cfg.warm
    timer = StageTimer()
    # the new cloud's normals, computed once: the motion's point-to-plane pairs (orientation does
    # not matter there) and the ranking's contacts (facing the sensor) both use them
    n_plan = object_normals_of(planning_input.object_points, getattr(planning_input, "viewpoint", None), planning_input.com)
    rot_cloud_plan = Q.to_rotmat(np.asarray(planning_input.T_cloud_plan, dtype=np.float64)[3:])
    current = planning_input.to_cloud(planning_input.object_points)
    motion = estimate_motion(state.object_points, current, w.motion_iterations, w.motion_trim, normals=n_plan @ rot_cloud_plan.T)
    timer.lap("motion")
    info = {
        "from_particles": int(len(state.poses)),
        "motion_translation": motion.translation,
        "motion_angle_deg": motion.angle_deg,
        "motion_residual": motion.residual,
        "motion_inliers": motion.inliers,
    }
    if motion.inliers < w.min_overlap or motion.translation > w.max_motion:
        why = (
            f"the clouds overlap by {motion.inliers:.0%} after the alignment (< {w.min_overlap:.0%})"
            if motion.inliers < w.min_overlap
            else f"apparent motion {motion.translation * 100:.1f} cm > {w.max_motion * 100:.1f} cm"
        )
        result = REGISTRY.get(method).planner()(planning_input, gripper, cfg, device, seed)
        result.stats.extra["warm_start"] = {**info, "used": False, "reason": f"planned from scratch: {why}"}
        return result

    poses, pre = state.best(w.particles)
    T_new_prev = torch.as_tensor(motion.pose)
    T_plan_cloud = tf.invert_pose(torch.as_tensor(np.asarray(planning_input.T_cloud_plan, dtype=np.float64)))
    moved = tf.compose_poses(T_new_prev.expand(len(poses), 7), torch.as_tensor(poses))
    theta_plan = tf.compose_poses(T_plan_cloud.expand(len(poses), 7), moved)

    pb = problem_with_particles(planning_input, gripper, cfg, device, seed, theta_plan, pre, normals=n_plan)
    timer.lap("setup")
    hist = History()
    theta = pb.theta0
    loop = SGDLoop.of(cfg, w.sgd_iterations, 0, lambda k: 1.0)
    theta, converged, refined = run_sgd(pb, theta, loop, hist, return_free_seen=True)
    info.update(used=True, particles=int(pb.J), sgd_iterations=int(w.sgd_iterations))
    if w.keep_previous:
        # the moved previous particles compete beside their refined versions: on a still object the
        # previous best grasp stays available, whatever the few iterations did to it (particles
        # end a plan oscillating at the surface, and their last collision-free iterate is kept).
        # A particle that collided at every iteration after its start returns that start: it is
        # its previous self already (a third to a half of them on household-val views), and is
        # not ranked twice.
        changed = ~(theta == pb.theta0).all(dim=1)
        # A refined particle that the in-loop test found in collision at every iteration
        # (``refined`` False) is no candidate (on household-val views not one of them passed the
        # exact test); its previous self, tested once at the start, stays.
        theta = torch.cat([theta[refined], pb.theta0[changed]])
        converged = torch.cat([converged[refined], torch.zeros_like(converged[changed])])
        pb.preshape = torch.cat([pb.preshape[refined], pb.preshape[changed]])
        info["previous_kept"] = int(changed.sum())
        info["refined_kept"] = int(refined.sum())
    timer.lap("optimise")
    # a few grasps wanted: test a few candidates at a time; many: the usual chunks (fewer calls)
    chunk = 16 if w.max_grasps <= 16 else 64
    ranked = replace(cfg, ranking=replace(cfg.ranking, roll_candidates=w.roll_candidates))
    return finish(
        method,
        pb,
        theta,
        converged,
        ranked,
        planning_input,
        timer,
        hist,
        extra_stats={"warm_start": info},
        max_grasps=w.max_grasps,
        chunk=chunk,
    )
