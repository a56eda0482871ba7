"""One batched SGD-ICP iteration over all particles (Algorithm 3.1, lines 4-28).

Every step is a tensor operation over all particles of all preshapes at once; the only Python
loop is over iterations.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import Tensor

from shapegrasp.geometry import quaternion as Q
from shapegrasp.planners.matching import collide, matching_loss_and_grad, matching_loss_and_grad_blocks
from shapegrasp.planners.problem import Problem

__all__ = ["Step", "evaluate", "sgd_update", "lift_off_table", "hand_min_z", "run_sgd", "SGDLoop", "History"]


@dataclass
class Step:
    """Loss, gradient and collision state of every particle at one iteration."""

    loss: Tensor  # (J,) matching loss L
    loss_ct: Tensor  # (J,) contact term L_ct
    grad: Tensor  # (J, 7) ICP gradient, replaced by the collision gradient where colliding
    colliding: Tensor  # (J,) bool: object points inside the hand, or hand below the table
    min_z: Tensor  # (J,) lowest point of the hand above the table (inf without a table), m


@dataclass
class History:
    """Per-iteration diagnostics (means over particles)."""

    loss: list[float] = field(default_factory=list)
    colliding: list[int] = field(default_factory=list)
    converged: list[int] = field(default_factory=list)
    energy: list[float] = field(default_factory=list)  # the hybrid: mean learned energy, per iteration that used it


def hand_min_z(pb: Problem, theta: Tensor, preshape: Tensor | None = None, R: Tensor | None = None, points: str = "hull") -> Tensor:
    """Lowest z of each particle's hand, m: over its convex-hull vertices, or with ``points="sweep"``
    over those of the hand while it closes (:attr:`Problem.sweep_tcp`)."""
    pre = pb.preshape if preshape is None else preshape
    # only the z row of R matters: z = r₃ · v + t_z, and min_v (r₃ · v + t_z) = min_v (r₃ · v) + t_z
    r3 = (Q.to_rotmat(theta[:, 3:]) if R is None else R)[:, 2, :]  # (J, 3)
    return pb.lowest(r3, pre, points) + theta[:, 2]


def evaluate(pb: Problem, theta: Tensor, batch_fraction: float, w_com: float, w_ct: float, margin: float = 0.0) -> Step:
    """Loss and gradient with the collision branch (Algorithm 3.1 lines 5-17).

    The mini-batch is a random subset of the correspondence pairs of size ``batch_fraction``
    of each particle's inner-surface points (drawn from the problem's generator).
    """
    J = theta.shape[0]
    R = Q.to_rotmat(theta[:, 3:])  # (J, 3, 3), shared by every term below
    blocks = pb.preshape_blocks() if J == pb.J else None  # other poses than the problem's: per particle
    keep = None
    if batch_fraction < 1.0:
        keep = torch.rand((J, pb.S_tcp.shape[1]), generator=pb.generator).to(pb.device) < batch_fraction
    if blocks is not None:
        loss, loss_ct, grad = matching_loss_and_grad_blocks(
            theta, blocks[0], blocks[1], keep, pb.field, pb.com, w_com, w_ct, R, pb.com_radius, pb.viewpoint_t, pb.occluded_weight
        )
    else:
        S, w = pb.inner_surface()  # (J, Ns, 3), (J, Ns)
        if keep is not None:
            mb = w * keep
            w = torch.where(mb.sum(1, keepdim=True) > 0, mb, w)  # never an empty batch
        loss, loss_ct, grad = matching_loss_and_grad(
            theta, S, w, pb.field, pb.com, w_com, w_ct, R, pb.com_radius, pb.viewpoint_t, pb.occluded_weight
        )
    near = (theta[:, :3] - pb.com).norm(dim=-1) < pb.obj_radius + pb.hand_radius[pb.preshape] + 0.01
    col = collide(theta, pb.preshape, pb.tcp, pb.collision_batch(), pb.sdf, pb.nn, pb.S_grip, active=near, margin=margin, R_all=R)
    colliding = col.colliding
    grad = torch.where(colliding[:, None], col.grad, grad)
    if pb.has_table:
        min_z = hand_min_z(pb, theta, R=R)
        below = min_z < 0
        # The table is a known plane: a hand below it collides, and its gradient points straight
        # down by the depth, so the update lifts it out (the thesis finds the same from the
        # table points of C).
        table_grad = torch.zeros_like(grad)
        table_grad[:, 2] = min_z
        grad = torch.where((below & ~colliding)[:, None], table_grad, grad)
        grad[:, 2] = torch.where(below & colliding, torch.minimum(grad[:, 2], min_z), grad[:, 2])
        colliding = colliding | below
    else:
        min_z = torch.full((J,), float("inf"), dtype=theta.dtype, device=theta.device)
    return Step(loss, loss_ct, grad, colliding, min_z)


def sgd_update(pb: Problem, theta: Tensor, grad: Tensor, frozen: Tensor, lr_t: float, lr_r: float) -> Tensor:
    """``θ ← θ − η A ḡ`` (eq. 2.26) for the particles that are not frozen; q renormalised."""
    step_t = lr_t * grad[:, :3]
    step_q = (lr_r * pb.precond[pb.preshape])[:, None] * grad[:, 3:]
    if pb.max_step is not None:
        # A trust region: from far away the full ICP step lands the hand on the object in one
        # jump, deep inside it (a palm 1 cm into the top of a box), and the collision branch
        # rarely gets it out; in steps of at most a few centimetres it meets the collision test
        # on its way in.
        step_t = step_t * (pb.max_step / step_t.norm(dim=-1, keepdim=True).clamp_min(pb.max_step))
        q_max = 0.5 * pb.max_step_rotation  # a unit quaternion moves by about half the angle
        step_q = step_q * (q_max / step_q.norm(dim=-1, keepdim=True).clamp_min(q_max))
    new = torch.cat([theta[:, :3] - step_t, Q.normalize(theta[:, 3:] - step_q)], dim=-1)
    return torch.where(frozen[:, None], theta, new)


def lift_off_table(pb: Problem, theta: Tensor, min_z: Tensor, clearance: float, step: float) -> Tensor:
    """Algorithm 3.1 lines 19-21: a hand closer than ``clearance`` to the table moves up ``step``."""
    if not pb.has_table:
        return theta
    low = min_z < clearance
    theta = theta.clone()
    theta[:, 2] = theta[:, 2] + step * low.to(theta.dtype)
    return theta


@dataclass(frozen=True)
class SGDLoop:
    """The settings of one run of batched SGD-ICP iterations (Algorithm 3.1 lines 4-28)."""

    iterations: int  # how many iterations
    start: int  # index k of the first one (the mini-batch schedule depends on it)
    batch_fraction: Callable[[int], float]  # share of each particle's pairs in the mini-batch at iteration k
    w_com: float  # weight of L_com
    w_ct: float  # weight of L_ct
    tol: float  # convergence threshold on the relative loss change
    lr_t: float  # step size on translation
    lr_r: float  # step size on rotation (times the preconditioner)
    clearance: float  # m: hands lower than this above the table are lifted ...
    table_step: float  # m: ... by this much per iteration
    margin: float  # m: SDF below this counts as collision

    @staticmethod
    def of(cfg, iterations: int, start: int, batch_fraction: Callable[[int], float]) -> "SGDLoop":
        """The loop of a planner config (SGD-ICP's, or AS-ICP's refinement)."""
        return SGDLoop(
            iterations=iterations,
            start=start,
            batch_fraction=batch_fraction,
            w_com=cfg.w_com,
            w_ct=cfg.w_ct,
            tol=cfg.convergence,
            lr_t=cfg.lr_translation,
            lr_r=cfg.lr_rotation,
            clearance=cfg.table_clearance,
            table_step=cfg.table_step,
            margin=cfg.collision_margin,
        )


def run_sgd(pb: Problem, theta: Tensor, loop: SGDLoop, history: History | None = None, return_free_seen: bool = False):
    """Iterations ``loop.start .. loop.start + loop.iterations - 1`` of batched SGD-ICP.

    A particle whose relative loss change ρ falls to ``loop.tol`` while free of collisions is
    converged and stops moving; a colliding particle is never converged (lines 22-25).

    Besides the final iterate, the last iterate of each particle that the in-loop test found free
    of collisions is kept: a particle that ends oscillating at an object's surface still offers
    the free pose it had an iteration earlier.

    Returns:
        the candidate θ of each particle (its final iterate, or its last collision-free one when
        the final one collides) and the converged mask; with ``return_free_seen`` also the
        ``(J,)`` mask of the particles the in-loop test found free at least once (the others
        collided at every iteration and end colliding).
    """
    J = theta.shape[0]
    converged = torch.zeros(J, dtype=torch.bool, device=theta.device)
    last_free = theta.clone()
    had_free = torch.zeros(J, dtype=torch.bool, device=theta.device)
    prev = None
    for k in range(loop.start, loop.start + loop.iterations):
        step = evaluate(pb, theta, loop.batch_fraction(k), loop.w_com, loop.w_ct, loop.margin)
        last_free = torch.where(step.colliding[:, None], last_free, theta)
        had_free = had_free | ~step.colliding
        if prev is not None:
            rho = (step.loss - prev).abs() / prev.clamp_min(1e-12)
            converged = converged | ((rho <= loop.tol) & ~step.colliding)
        converged = converged & ~step.colliding
        theta = sgd_update(pb, theta, step.grad, converged, loop.lr_t, loop.lr_r)
        theta = lift_off_table(pb, theta, step.min_z, loop.clearance, loop.table_step)
        prev = step.loss
        if history is not None:
            history.loss.append(float(step.loss.mean()))
            history.colliding.append(int(step.colliding.sum()))
            history.converged.append(int(converged.sum()))
    use_free = step.colliding & had_free
    theta = torch.where(use_free[:, None], last_free, theta)
    return (theta, converged, had_free) if return_free_seen else (theta, converged)
