"""SplitPSO baseline (Kiatos et al. 2021; thesis Tables 3.2, 3.3 and 4.3): the palm pose and the
finger joints optimised separately, by particle swarms instead of gradients.

Kiatos et al. align the hand's inner surface with the object cloud by particle swarm
optimisation, splitting the search: first the palm pose with the fingers open, then the finger
joints with the palm fixed. Here the objective is the one the ICP planners descend — the matching
loss ``w_com L_com + w_ct L_ct`` of the inner surface S to the object (eq. 4.2) — plus a collision
penalty from the gripper's SDF and the table plane, so that the comparison is about the optimiser
(swarms against SGD/SVGD), not about the cost. The stages, every particle of every swarm one row
of a batched tensor program:

1. **palm**: ``init.per_preshape`` independent swarms, each of ``swarm_size`` particles around
   one initial pose of the ICP planners (Fibonacci quarter sphere, top-down and surface anchors),
   the hand in its first preshape (the widest opening of the built-in hands). A particle is a
   6-vector: TCP offset (m) and rotation vector (rad) about the swarm's initial pose. Standard
   inertia-weight PSO (Shi and Eberhart 1998; Clerc's constriction values 0.7298, 1.49618),
   velocities clipped, each swarm following its own best (no information between swarms, which
   keeps them on different sides of the object).
2. **joints**: with each swarm's best palm pose fixed (the flange, not the TCP), every preshape
   of the hand is scored and the best is kept: the joint space of a hand description is its
   discrete set of preshapes, which a swarm over it would only ever visit.
3. **palm again**: a shorter palm search with the chosen preshape, around the stage-2 pose, with
   half the spread.

The particles' personal bests are then ranked like the ICP planners' particles (the exact
collision test with the approach path and the contact ranking, :func:`~shapegrasp.planners.select.rank_particles`).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from shapegrasp.geometry import quaternion as Q
from shapegrasp.planners.config import SplitPSOConfig
from shapegrasp.planners.icp import History, hand_min_z
from shapegrasp.planners.matching import collide, matching_loss_and_grad
from shapegrasp.planners.problem import Problem, problem_for
from shapegrasp.planners.result import PlanResult
from shapegrasp.planners.stats import StageTimer

__all__ = ["plan_splitpso", "fitness", "Swarm"]


def fitness(pb: Problem, theta: Tensor, preshape: Tensor, cfg: SplitPSOConfig) -> tuple[Tensor, Tensor]:
    """Objective of TCP-frame poses ``theta (J, 7)`` with preshapes ``(J,)``: the matching loss
    (m²) of the whole inner surface, plus ``collision_penalty · (1 + depth / 1 cm)`` for a hand
    that holds object points of a fresh collision batch (``depth``: the deepest, m) or reaches
    below the table. Returns the fitness ``(J,)`` (lower is better) and the colliding mask."""
    R = Q.to_rotmat(theta[:, 3:])
    S, w = pb.S_tcp[preshape], pb.S_w[preshape]
    loss, _, _ = matching_loss_and_grad(
        theta, S, w, pb.field, pb.com, cfg.w_com, cfg.w_ct, R, pb.com_radius, pb.viewpoint_t, pb.occluded_weight, with_grad=False
    )
    near = (theta[:, :3] - pb.com).norm(dim=-1) < pb.obj_radius + pb.hand_radius[preshape] + 0.01
    col = collide(
        theta,
        preshape,
        pb.tcp,
        pb.collision_batch(),
        pb.sdf,
        pb.nn,
        pb.S_grip,
        active=near,
        margin=cfg.collision_margin,
        R_all=R,
        with_grad=False,
    )
    depth = -col.depth  # >= 0
    colliding = col.colliding
    if pb.has_table:
        below = (-hand_min_z(pb, theta, preshape, R=R)).clamp_min(0.0)
        depth = torch.maximum(depth, below)
        colliding = colliding | (below > 0)
    penalty = torch.where(colliding, cfg.collision_penalty * (1.0 + depth / 0.01), torch.zeros_like(loss))
    return loss + penalty, colliding


def _apply(anchor: Tensor, x: Tensor) -> Tensor:
    """TCP-frame poses of offsets ``x (J, 6)`` (translation, rotation vector in the anchor's own
    frame) about anchor poses ``(J, 7)``."""
    angle = x[:, 3:].norm(dim=-1)
    axis = x[:, 3:] / angle.clamp_min(1e-12)[:, None]
    dq = Q.from_axis_angle(axis, angle)
    return torch.cat([anchor[:, :3] + x[:, :3], Q.normalize(Q.multiply(anchor[:, 3:], dq))], dim=-1)


class Swarm:
    """Swarms of equal size, particle ``j`` in swarm ``j // size``; positions are offsets about
    each particle's anchor pose (:func:`_apply`)."""

    def __init__(self, pb: Problem, cfg: SplitPSOConfig, anchor: Tensor, preshape: Tensor, spread: float):
        self.pb, self.cfg = pb, cfg
        self.size = cfg.swarm_size
        self.anchor = anchor.repeat_interleave(self.size, dim=0)  # (J, 7)
        self.preshape = preshape.repeat_interleave(self.size)
        J, dev, dt = self.anchor.shape[0], pb.device, pb.dtype
        self.scale = torch.tensor([cfg.init_translation] * 3 + [math.radians(cfg.init_rotation_deg)] * 3, dtype=dt, device=dev)
        self.vmax = torch.tensor(
            [cfg.max_velocity_translation] * 3 + [math.radians(cfg.max_velocity_rotation_deg)] * 3, dtype=dt, device=dev
        )
        x = spread * self.scale * torch.randn(J, 6, generator=pb.generator, dtype=dt).to(dev)
        x.view(-1, self.size, 6)[:, 0] = 0.0  # each swarm keeps its anchor as one particle
        self.x = x
        self.v = spread * self.vmax * (2.0 * torch.rand(J, 6, generator=pb.generator, dtype=dt).to(dev) - 1.0) * 0.5
        self.best_x = x.clone()
        self.best_f = torch.full((J,), math.inf, dtype=dt, device=dev)
        self.best_free = torch.zeros(J, dtype=torch.bool, device=dev)

    def poses(self, x: Tensor | None = None) -> Tensor:
        return _apply(self.anchor, self.x if x is None else x)

    def evaluate(self) -> None:
        f, colliding = fitness(self.pb, self.poses(), self.preshape, self.cfg)
        better = f < self.best_f
        self.best_f = torch.where(better, f, self.best_f)
        self.best_x = torch.where(better[:, None], self.x, self.best_x)
        self.best_free = torch.where(better, ~colliding, self.best_free)

    def swarm_best(self) -> Tensor:
        """Index of each swarm's best particle, ``(swarms,)``."""
        k = self.best_f.view(-1, self.size).argmin(dim=1)
        return torch.arange(k.shape[0], device=k.device) * self.size + k

    def step(self) -> None:
        cfg, pb = self.cfg, self.pb
        g = self.best_x[self.swarm_best()].repeat_interleave(self.size, dim=0)
        r1 = torch.rand(self.x.shape, generator=pb.generator, dtype=self.x.dtype).to(pb.device)
        r2 = torch.rand(self.x.shape, generator=pb.generator, dtype=self.x.dtype).to(pb.device)
        v = cfg.inertia * self.v + cfg.cognitive * r1 * (self.best_x - self.x) + cfg.social * r2 * (g - self.x)
        self.v = torch.maximum(torch.minimum(v, self.vmax), -self.vmax)
        self.x = self.x + self.v

    def run(self, iterations: int, history: History | None = None) -> None:
        for _ in range(iterations):
            self.evaluate()
            if history is not None:
                history.loss.append(float(self.best_f[self.swarm_best()].mean()))
                history.colliding.append(int((~self.best_free).sum()))
            self.step()
        self.evaluate()


def _move_tcp(theta: Tensor, tcp: Tensor, src: Tensor, dst: Tensor) -> Tensor:
    """The same flange pose with another preshape: the TCP moves by ``R (tcp_dst − tcp_src)``."""
    d = tcp[dst] - tcp[src]
    return torch.cat([theta[:, :3] + Q.rotate(theta[:, 3:], d), theta[:, 3:]], dim=-1)


def plan_splitpso(planning_input, gripper, cfg: SplitPSOConfig, device: torch.device, seed: int) -> PlanResult:
    from shapegrasp.planners.sgd_icp import finish

    timer = StageTimer()
    pb = problem_for(planning_input, gripper, cfg, device, seed)
    timer.lap("setup")
    n, P = pb.n, pb.P
    hist = History()
    open_pre = torch.zeros(n, dtype=torch.long, device=pb.device)
    anchors = pb.theta0[:n]  # preshape-major: the first n are the initial poses with preshape 0's TCP
    # 1. palm pose, fingers open
    palm = Swarm(pb, cfg, anchors, open_pre, 1.0)
    palm.run(cfg.palm_iterations, hist)
    best = palm.swarm_best()
    theta1 = palm.poses(palm.best_x)[best]  # (n, 7) each swarm's best, preshape 0
    # 2. joints: every preshape at each swarm's best flange pose, the best kept
    cand_pre = torch.arange(P, device=pb.device).repeat(n)  # (n * P,) swarm-major
    cand = _move_tcp(theta1.repeat_interleave(P, dim=0), pb.tcp, open_pre.repeat_interleave(P), cand_pre)
    f, _ = fitness(pb, cand, cand_pre, cfg)
    choice = f.view(n, P).argmin(dim=1)
    rows = torch.arange(n, device=pb.device) * P + choice
    theta2, pre2 = cand[rows], choice
    # 3. palm again, with the chosen preshape
    refine = Swarm(pb, cfg, theta2, pre2, 0.5)
    refine.run(cfg.refine_iterations, hist)
    theta = refine.poses(refine.best_x)
    timer.lap("optimise")
    pb.preshape = refine.preshape
    pb.n = cfg.swarm_size
    extra = {
        "swarms": int(n),
        "swarm_size": int(cfg.swarm_size),
        "fitness_evaluations": int(n * cfg.swarm_size * (cfg.palm_iterations + cfg.refine_iterations + 2) + n * P),
        "preshapes_chosen": [int(v) for v in torch.bincount(pre2, minlength=P).cpu()],
    }
    return finish("splitpso", pb, theta, refine.best_free, cfg, planning_input, timer, hist, extra_stats=extra)
