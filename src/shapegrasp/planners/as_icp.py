"""Annealed Stein ICP (thesis chapter 4, Algorithm 4.1, Table 4.1).

For ``k_stein`` iterations the particles move by Stein variational gradient descent (eq. 4.3)
driven by the SGD-ICP gradients, then ``k_max − k_stein`` SGD-ICP iterations refine each one.

SVGD, per preshape (particles of different preshapes do not interact: the thesis notes that mixing
them gives meaningless attraction and repulsion, §4.5):

    φ(θ_i) = 1/n Σ_j [ k(θ_j, θ_i) γ(k) ∇log p(θ_j) + ∇_{θ_j} k(θ_j, θ_i) ],   θ_i ← θ_i + η τ φ(θ_i)

with ``∇log p = −(N/τ) A ḡ + ∇log p₀`` (``N`` = particles per preshape, ``τ`` a temperature that
puts the squared-metre loss on the scale of the kernel, ``A`` the SGD preconditioner), a Gaussian
prior on the TCP position around the CoM and a von Mises prior on each particle's rotation around
its initial one. Translation and rotation get separate kernels: an RBF on the TCP position
(eq. 4.4) and one on ``|q·q'|`` (eq. 4.5) as ``exp(−(1 − |q·q'|)/h)``. The bare ``|q·q'|`` has a
gradient along ``q'`` only, which renormalisation removes, so it would exert no repulsion; its
exponential does, and its repulsion is taken in the tangent space of the receiving particle.
Bandwidths follow the median heuristic unless fixed. ``γ(k) = (mod(k, T/C)/(T/C))^p`` (eq. 4.6).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from shapegrasp.geometry import quaternion as Q
from shapegrasp.planners.config import ASICPConfig
from shapegrasp.planners.icp import History, SGDLoop, evaluate, lift_off_table, run_sgd
from shapegrasp.planners.problem import Problem, problem_for
from shapegrasp.planners.result import PlanResult
from shapegrasp.planners.sgd_icp import finish
from shapegrasp.planners.stats import StageTimer

__all__ = ["plan_as_icp", "anneal", "anneal_and_refine", "svgd_direction", "svgd_update"]


def anneal(k: int, total: int, cycles: int, power: float) -> float:
    """Cyclic annealing γ(k) of eq. 4.6."""
    period = max(total / max(cycles, 1), 1.0)
    return (math.fmod(k, period) / period) ** power


_UPPER: dict = {}  # (n, device) -> flat indices of an n × n matrix's upper triangle


def _median_bandwidth(d: Tensor, n: int) -> Tensor:
    """Median heuristic per block: median of the off-diagonal entries / log(n + 1).

    ``d`` is symmetric, so the upper triangle holds every off-diagonal value once instead of twice:
    its median (``n (n − 1) / 2`` entries, odd or even) is the same value as the lower middle one
    of the doubled set, read from half as many entries."""
    P = d.shape[0]
    key = (n, d.device)
    if key not in _UPPER:
        iu = torch.triu_indices(n, n, 1, device=d.device)
        _UPPER[key] = iu[0] * n + iu[1]
    med = d.reshape(P, n * n).index_select(1, _UPPER[key]).median(dim=1).values
    return (med / math.log(n + 1)).clamp_min(1e-12).view(P, 1, 1)


def svgd_direction(
    t: Tensor, q: Tensor, dlogp_t: Tensor, dlogp_q: Tensor, gamma: float, h_t: float | None, h_q: float | None
) -> tuple[Tensor, Tensor]:
    """SVGD directions ``φ`` for blocks of particles.

    Args:
        t: ``(P, n, 3)`` TCP positions; q: ``(P, n, 4)`` unit quaternions.
        dlogp_t, dlogp_q: log-posterior gradients, same shapes.
        gamma: annealing factor on the driving term.
        h_t, h_q: fixed bandwidths, or None for the median heuristic.

    Returns:
        ``(φ_t (P, n, 3), φ_q (P, n, 4))``; ``φ_q`` lies in each ``q_i``'s tangent space.
    """
    P, n, _ = t.shape
    diff = t[:, :, None, :] - t[:, None, :, :]  # (P, n, n, 3): t_i − t_j
    d2 = (diff * diff).sum(-1)
    ht = _median_bandwidth(d2, n) if h_t is None else torch.full((P, 1, 1), h_t, dtype=t.dtype, device=t.device)
    K = torch.exp(-d2 / ht)  # (P, n, n) symmetric
    # Σ_j ∇_{t_j} k(t_j, t_i) = (2/h) Σ_j k_ij (t_i − t_j): pushes t_i away from its neighbours
    phi_t = (gamma * K @ dlogp_t + (2.0 / ht) * (K[..., None] * diff).sum(2)) / n

    dots = q @ q.transpose(1, 2)  # (P, n, n)
    sign = torch.where(dots < 0, -1.0, 1.0).to(q.dtype)
    D = 1.0 - dots.abs()
    hq = _median_bandwidth(D, n) if h_q is None else torch.full((P, 1, 1), h_q, dtype=q.dtype, device=q.device)
    Kq = torch.exp(-D / hq)
    # neighbours' gradients, flipped onto the same hemisphere as q_i
    drive_q = (Kq * sign) @ dlogp_q
    # repulsion: −∇_{q_i} k(q_j, q_i) = −k/h · sign · q_j, away from q_j
    rep_q = -((Kq * sign) / hq) @ q
    phi_q = (gamma * drive_q + rep_q) / n
    phi_q = phi_q - (phi_q * q).sum(-1, keepdim=True) * q
    return phi_t, phi_q


def svgd_update(
    pb: Problem,
    theta: Tensor,
    grad: Tensor,
    gamma: float,
    cfg: ASICPConfig,
    q0: Tensor,
    dlogp_extra: Tensor | None = None,
    extra_ratio: float | None = None,
) -> Tensor:
    """One Stein step of every preshape's block.

    ``dlogp_extra (J, 7)``: a further log-posterior gradient (the hybrid's learned energy), added
    to the matching likelihood's; with ``extra_ratio`` its translation and rotation parts are each
    scaled down, per particle, to at most that multiple of the matching term's norm, so that it
    steers the matching but never drags a particle off the surface.
    """
    P, n = pb.P, pb.n
    th = theta.view(P, n, 7)
    g = grad.view(P, n, 7)
    t, q = th[..., :3], th[..., 3:]
    N = float(n)
    A = pb.precond.view(P, 1, 1)
    dlogp_t = -(N / cfg.temperature) * g[..., :3] - (t - pb.com) / (cfg.prior_sigma**2)
    mu = q0.view(P, n, 4)
    mu = mu * torch.where((mu * q).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(q.dtype)
    match_q = -(N / cfg.temperature_rotation) * A * g[..., 3:]
    dlogp_q = match_q + cfg.prior_kappa * mu
    if dlogp_extra is not None:
        extra = dlogp_extra.view(P, n, 7)
        e_t, e_q = extra[..., :3], extra[..., 3:] - (extra[..., 3:] * q).sum(-1, keepdim=True) * q
        if extra_ratio is not None:
            m_q = match_q - (match_q * q).sum(-1, keepdim=True) * q
            m_t = -(N / cfg.temperature) * g[..., :3]
            e_t = e_t * (extra_ratio * m_t.norm(dim=-1, keepdim=True) / e_t.norm(dim=-1, keepdim=True).clamp_min(1e-12)).clamp(max=1.0)
            e_q = e_q * (extra_ratio * m_q.norm(dim=-1, keepdim=True) / e_q.norm(dim=-1, keepdim=True).clamp_min(1e-12)).clamp(max=1.0)
        dlogp_t = dlogp_t + e_t
        dlogp_q = dlogp_q + e_q
    dlogp_q = dlogp_q - (dlogp_q * q).sum(-1, keepdim=True) * q
    phi_t, phi_q = svgd_direction(t, q, dlogp_t, dlogp_q, gamma, cfg.bandwidth_translation, cfg.bandwidth_rotation)
    t_new = t + cfg.svgd_step * cfg.temperature * phi_t
    q_new = Q.normalize(q + cfg.svgd_step * cfg.temperature_rotation * phi_q)
    return torch.cat([t_new, q_new], dim=-1).reshape(P * n, 7)


def anneal_and_refine(pb: Problem, cfg: ASICPConfig, hist: History, extra=None, extra_ratio: float | None = None) -> tuple[Tensor, Tensor]:
    """AS-ICP's optimisation of the problem's particles: ``svgd_iterations`` Stein steps, then
    SGD-ICP refinement; returns the particles and which converged.

    ``extra(k, theta, step)``: a further log-posterior gradient ``(J, 7)`` for Stein iteration
    ``k`` (or None), bounded by ``extra_ratio`` (:func:`svgd_update`): the hybrid's energy.
    """
    total = cfg.iterations
    ramp = max(cfg.batch_fraction * total, 1.0)
    frac = lambda k: min(k + 1, ramp) / ramp  # noqa: E731
    theta = pb.theta0
    q0 = pb.theta0[:, 3:].clone()
    for k in range(cfg.svgd_iterations):
        step = evaluate(pb, theta, frac(k), cfg.w_com, cfg.w_ct, cfg.collision_margin)
        gamma = anneal(k, total, cfg.anneal_cycles, cfg.anneal_power)
        dlogp = None if extra is None else extra(k, theta, step)
        theta = svgd_update(pb, theta, step.grad, gamma, cfg, q0, dlogp_extra=dlogp, extra_ratio=extra_ratio)
        theta = lift_off_table(pb, theta, step.min_z, cfg.table_clearance, cfg.table_step)
        hist.loss.append(float(step.loss.mean()))
        hist.colliding.append(int(step.colliding.sum()))
        hist.converged.append(0)
    return run_sgd(pb, theta, SGDLoop.of(cfg, cfg.sgd_iterations, cfg.svgd_iterations, frac), hist)


def plan_as_icp(planning_input, gripper, cfg: ASICPConfig, device: torch.device, seed: int) -> PlanResult:
    timer = StageTimer()
    pb = problem_for(planning_input, gripper, cfg, device, seed)
    timer.lap("setup")
    hist = History()
    theta, converged = anneal_and_refine(pb, cfg, hist)
    timer.lap("optimise")
    return finish("as-icp", pb, theta, converged, cfg, planning_input, timer, hist, extra_stats={"svgd_iterations": cfg.svgd_iterations})
