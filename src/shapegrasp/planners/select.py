"""Final evaluation and ranking of the particles (Algorithm 3.1 line 32, Algorithm 4.1 line 21).

The in-loop test reads the nearest SDF cell for a subset of the collision points; here every
particle is checked against the whole object+table cloud C with trilinear SDF values near the
surface, and the matching error is recomputed with exact nearest neighbours over all of S.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor

from shapegrasp.geometry import quaternion as Q
from shapegrasp.geometry import transforms as tf
from shapegrasp.geometry.cloud import query_workers
from shapegrasp.planners.icp import hand_min_z
from shapegrasp.planners.matching import take_flat, transform
from shapegrasp.planners.problem import Problem
from shapegrasp.planners.result import PREGRASP_DISTANCE, Grasp

__all__ = [
    "Evaluation",
    "matching_metrics",
    "grasp_free",
    "free_in_order",
    "rank_particles",
    "clearance",
    "swept_clearance",
    "tcp_to_flange",
    "to_grasps",
]


@dataclass
class Evaluation:
    """Exact per-particle metrics, each of shape (J,)."""

    loss: Tensor  # w_com · com_distance² + w_ct · matching_error
    matching_error: Tensor  # mean squared distance from S to R, m²
    com_distance: Tensor  # |TCP − CoM|, m
    clearance: Tensor  # smallest SDF over C (and height above the table), m
    free: Tensor  # bool: no point of C inside the hand and the hand above the table
    score: Tensor | None = None  # ranking value, higher is better (None: minus the loss)
    contacts: object | None = None  # the GraspContacts of every particle at its final pose (None: not computed)
    hold: Tensor | None = None  # the hold model's probability that the grasp holds (nan: not predicted; None: no model)


def clearance(pb: Problem, theta: Tensor, preshape: Tensor, chunk: int = 64, margin: float = 0.0) -> Tensor:
    """Smallest SDF value over C for each particle (m), up to the reach of the hand's SDF grid
    (:meth:`~shapegrasp.planners.matching.StackedField.border_min`, ~2 cm for the Franka Hand:
    a hand with no point of C in its grid reads that), for a hand that is also kept above the
    table: the points of C the table test already keeps ``margin`` away are not read
    (:meth:`~shapegrasp.planners.problem.Problem.exact_points`). A ``margin`` beyond the grid's
    reach reads every point of C, the clearance uncapped."""
    return swept_clearance(pb, theta, preshape, [], margin, chunk=chunk)[0]


def _clearance_everywhere(pb: Problem, theta: Tensor, preshape: Tensor, chunk: int, margin: float) -> Tensor:
    """:func:`clearance` reading every point of C, also those outside the grid (they read its
    border): for margins beyond the grid's reach."""
    J = theta.shape[0]
    out = torch.empty(J, dtype=theta.dtype, device=theta.device)
    C = pb.exact_points(margin)
    for s in range(0, J, chunk):
        th = theta[s : s + chunk]
        pre = preshape[s : s + chunk]
        R = Q.to_rotmat(th[:, 3:])
        vals, cells = pb.sdf.lookup_frames(
            C, R, pb.tcp[pre] - (th[:, None, :3] @ R).squeeze(1), pre
        )  # (c, M) nearest cell: within a cell diagonal
        near = vals < 2.0 * pb.sdf.spec.voxel
        a, m = near.nonzero(as_tuple=True)
        if a.numel():
            vals = vals.clone()
            vals[a, m] = pb.sdf.trilinear(pb.sdf.cell_to_frame(cells[a, m]), pre[a])
        out[s : s + chunk] = vals.min(dim=1).values
    return out


FLOAT32_EXACT_INDEX = 2**24  # float32 flat indices are exact below this many cells (larger swept fields: integer indices)


def swept_clearance(
    pb: Problem,
    theta: Tensor,
    preshape: Tensor,
    distances: list[float],
    margin: float = 0.0,
    gate: Tensor | None = None,
    from_free: bool = True,
    chunk: int = 64,
) -> tuple[Tensor, Tensor]:
    """The exact collision test of TCP-frame poses at the grasp and back along the approach, in
    one pass over C: ``(clearance (J,), along (J,) bool)``.

    ``clearance`` is the smallest SDF value over C at each pose (trilinear near the surface, the
    nearest cell elsewhere), up to the grid's reach (``border_min``). With ``distances`` and
    ``from_free``, every :data:`~shapegrasp.planners.problem.SCREEN_STRIDE`-th point of C is read
    first, and a pose that already holds one of them is not read further: its clearance is that
    subset's, negative and no smaller than the exact one (nothing reads a colliding pose's value
    beyond its sign). ``along`` whether the hand,
    moved back by every one of ``distances`` along its approach axis (−z), keeps C ``margin``
    away, for the poses in ``gate`` (default all) that are free at the grasp (clearance ≥ 0; any
    with ``from_free`` False); the others are False (True for all when ``distances`` is empty).

    Moving the hand back by ``d`` moves every point of C by ``+d`` along z in the hand's frame, so
    C is transformed once per pose, and only the points that land inside the SDF grid at the grasp
    or at some distance are read at all: the others would read the grid's border, beyond
    ``margin`` and beyond the reach the clearance is reported to. A ``margin`` beyond the border
    reads every point of C at the grasp and at each distance instead (the clearance uncapped).
    """
    J = theta.shape[0]
    sdf = pb.sdf
    reach = sdf.border_min()
    if margin > reach:
        return _swept_everywhere(pb, theta, preshape, distances, margin, gate, from_free, chunk)
    clear = torch.full((J,), reach, dtype=theta.dtype, device=theta.device)
    along = torch.full((J,), not distances, dtype=torch.bool, device=theta.device)
    C = pb.exact_points(margin)
    nx, ny, nz = sdf.spec.shape
    shift = [d / sdf.spec.voxel for d in distances]  # cells along +z
    back = max(shift, default=0.0)
    idx = sdf.indexer(theta.dtype)
    if shift:
        # one read of the swept grid bounds a pair's values at every distance: only the pairs it
        # does not clear (near the hand at some distance: a few %) are read distance by distance
        swept = sdf.swept(tuple(int(round(x)) for x in shift))
        bound_ok = max(margin, 2.0 * sdf.spec.voxel) + swept.step  # nearest cells ≥ this: free, no trilinear
        lo = torch.tensor([0.0, 0.0, -swept.below], dtype=theta.dtype, device=theta.device)
        w_base = float(swept.below * nx * ny)
        float_index = theta.dtype == torch.float64 or swept.values.numel() < FLOAT32_EXACT_INDEX
    screen = pb.screen_points(margin) if from_free and shift else None
    for s in range(0, J, chunk):
        ids = torch.arange(s, min(s + chunk, J), device=theta.device)
        if screen is not None:
            # most of the best-scored candidates hold points of C inside the hand: a read of every
            # SCREEN_STRIDE-th point finds them, and only the others are read in full (a pose
            # with a point of the subset inside it has one in C: the same answer, for less)
            _, _, _, _, sub = _grasp_reads(pb, idx, screen, theta[ids], preshape[ids], clear[ids], 0.0)
            clear[ids] = sub
            live = sub >= 0
            if gate is not None:
                live &= gate[ids]
            ids = ids[live]
            if ids.numel() == 0:
                continue
        a_i, uk, pre_k, base, c = _grasp_reads(
            pb, idx, C, theta[ids], preshape[ids], torch.full((len(ids),), reach, dtype=theta.dtype, device=theta.device), back
        )
        A = len(ids)
        clear[ids] = c
        if not shift:
            continue
        tested = c >= 0 if from_free else torch.ones(A, dtype=torch.bool, device=theta.device)
        if gate is not None:
            tested &= gate[ids]
        cell = uk.round().clamp_(lo, idx.upper)
        if float_index:
            flat = (cell @ idx.strides + (w_base + (pre_k * swept.cells).to(theta.dtype))).long()
        else:
            ci = cell.long()
            flat = ci[:, 0] + nx * (ci[:, 1] + ny * (ci[:, 2] + swept.below)) + pre_k.long() * swept.cells
        bound = take_flat(swept.values, flat)
        keep = ((bound < bound_ok) & tested[a_i]).nonzero().squeeze(-1)
        uk, pre_k, base, a_k = uk[keep], pre_k[keep], base[keep], a_i[keep]
        blocked = ~tested
        for dz in shift:
            vals = _read(sdf, idx, uk + torch.tensor([0.0, 0.0, dz], dtype=uk.dtype, device=uk.device), pre_k, base)
            blocked[a_k[vals < margin]] = True
        along[ids] = ~blocked
    return clear, along


def _grasp_reads(pb: Problem, idx, points: Tensor, theta: Tensor, preshape: Tensor, start: Tensor, back: float):
    """The points that land inside the hand's SDF grid at each pose, or within ``back`` cells
    below it (the approach moves them up into it), and each pose's smallest value over them.

    Returns the pairs' pose indices ``(K,)``, cell coordinates ``(K, 3)``, preshapes, flat grid
    offsets, and the values ``start.scatter_reduce(amin)`` of each pose (``start``: a pose
    with no point in the grid reads that)."""
    sdf = pb.sdf
    nx, ny, nz = sdf.spec.shape
    A = theta.shape[0]
    R = Q.to_rotmat(theta[:, 3:])
    u = sdf.frame_cells(points, R, pb.tcp[preshape] - (theta[:, None, :3] @ R).squeeze(1)).view(-1, A, 3)  # (M, A, 3) at the grasp
    ux, uy, uz = u.unbind(-1)
    inside = (ux > -1) & (ux < nx) & (uy > -1) & (uy < ny) & (uz > -1 - back) & (uz < nz)
    pair = inside.view(-1).nonzero().squeeze(-1)  # m * A + a
    a_i = pair % A
    uk = u.view(-1, 3).index_select(0, pair)  # (K, 3)
    pre_k = preshape[a_i]
    base = (pre_k * sdf.cells).to(theta.dtype)
    return a_i, uk, pre_k, base, start.scatter_reduce(0, a_i, _read(sdf, idx, uk, pre_k, base), "amin")


def _swept_everywhere(pb: Problem, theta, preshape, distances, margin: float, gate, from_free: bool, chunk: int) -> tuple[Tensor, Tensor]:
    """:func:`swept_clearance` reading all of C at the grasp and at each distance: for margins
    beyond the grid's border, which every point outside the grid would fail."""
    c = _clearance_everywhere(pb, theta, preshape, chunk, margin)
    along = c >= 0 if from_free else torch.ones(theta.shape[0], dtype=torch.bool, device=theta.device)
    if gate is not None:
        along &= gate
    if not distances:
        return c, torch.ones_like(along)
    approach = Q.to_rotmat(theta[:, 3:])[:, :, 2]
    for d in distances:
        live = along.nonzero().squeeze(-1)
        if live.numel() == 0:
            break
        th_d = torch.cat([theta[live, :3] - d * approach[live], theta[live, 3:]], dim=-1)
        along[live] = _clearance_everywhere(pb, th_d, preshape[live], chunk, margin) >= margin
    return c, along


def _read(sdf, idx, u: Tensor, pre: Tensor, base: Tensor) -> Tensor:
    """SDF values at cell coordinates ``u`` ``(K, 3)`` of grids ``pre`` (flat offsets ``base``):
    the nearest cell, trilinear within two cells of the surface."""
    cell = u.round().clamp_(idx.zero, idx.upper)
    vals = take_flat(sdf.values, (cell @ idx.strides + base).long())
    near = (vals < 2.0 * sdf.spec.voxel).nonzero().squeeze(-1)
    if near.numel():
        vals[near] = sdf.trilinear(sdf.cell_to_frame(u[near]), pre[near])
    return vals


def matching_metrics(
    pb: Problem, theta: Tensor, w_com: float, w_ct: float, preshape: Tensor | None = None
) -> tuple[Tensor, Tensor, Tensor]:
    """Exact matching error of the true inner surface S against all of R (m²), |TCP − CoM| (m),
    and the loss ``w_com · |TCP − CoM|² + w_ct · matching error`` (``preshape``: of each row of
    ``theta``, default the problem's particles)."""
    pre = pb.preshape if preshape is None else preshape
    w = pb.S_w[pre]
    Sw = transform(theta, pb.S_true_tcp[pre])  # (J, Ns, 3)
    # an unbalanced tree with larger leaves: built as fast, and queried about 15 % faster for the
    # hand-sized clouds of a plan (the distances are exact either way)
    tree = cKDTree(pb.object_points.detach().cpu().numpy().astype(np.float64), leafsize=32, balanced_tree=False, compact_nodes=False)
    real = w > 0  # the padding of preshapes with fewer points of S weighs nothing: not searched
    queries = Sw[real].detach().cpu().numpy().astype(np.float64)
    d, _ = tree.query(queries, workers=query_workers(len(queries)))
    d2 = torch.zeros(w.shape, dtype=theta.dtype, device=theta.device)
    d2[real] = torch.as_tensor(d**2, dtype=theta.dtype, device=theta.device)
    matching_error = (d2 * w).sum(1) / w.sum(1)
    com_distance = (theta[:, :3] - pb.com).norm(dim=-1)
    return matching_error, com_distance, w_com * com_distance**2 + w_ct * matching_error


APPROACH_SAMPLES = 6  # poses tested along the approach, from the pre-grasp waypoint to the grasp


def grasp_free(pb: Problem, theta: Tensor, preshape: Tensor, pregrasp: bool = True, margin: float = 0.0) -> tuple[Tensor, Tensor]:
    """Exact freedom test of TCP-frame poses: ``(clearance (J,), free (J,))``.

    Free means no point of C inside the hand and the hand above the table at the grasp pose
    and — with ``pregrasp`` — all along the straight approach from the pre-grasp waypoint 15 cm
    back along +z (clearance ≥ ``margin`` there), which is how the grasp is executed (the
    harness, a real arm): a grasp whose approach sweeps the hand through the observed object or
    the table cannot be reached. ``clearance`` is the grasp pose's (:func:`clearance`).
    """
    distances = []
    if pregrasp:
        distances = torch.linspace(PREGRASP_DISTANCE / (APPROACH_SAMPLES - 1), PREGRASP_DISTANCE, APPROACH_SAMPLES - 1).tolist()
    above = None
    if pb.has_table:
        z = hand_min_z(pb, theta, preshape)
        above = z >= 0
    c, along = swept_clearance(pb, theta, preshape, distances, margin, gate=above)
    ok = (c >= 0) & along
    if above is not None:
        c = torch.minimum(c, z)
        ok &= above
    if distances:
        live = ok.nonzero().squeeze(-1)  # only poses free at the grasp need the approach
        if live.numel():
            ok[live] = _approach_above_table(pb, theta[live], preshape[live], distances)
    return c, ok


def approach_free(pb: Problem, theta: Tensor, preshape: Tensor, distances: list[float], margin: float = 0.0, chunk: int = 64) -> Tensor:
    """Whether each TCP-frame pose, moved back by every one of ``distances`` along its approach
    axis (−z), keeps C out of the hand (clearance ≥ ``margin``, trilinear near the surface as
    :func:`clearance`) and the hand above the table: ``(J,)`` bool (:func:`swept_clearance`)."""
    _, ok = swept_clearance(pb, theta, preshape, distances, margin, from_free=False, chunk=chunk)
    return ok & _approach_above_table(pb, theta, preshape, distances)


def _approach_above_table(pb: Problem, theta: Tensor, preshape: Tensor, distances: list[float]) -> Tensor:
    """Whether the hand stays above the table at every approach distance."""
    ok = torch.ones(theta.shape[0], dtype=torch.bool, device=theta.device)
    if not pb.has_table:
        return ok
    R = Q.to_rotmat(theta[:, 3:])
    low = pb.lowest(R[:, 2, :], preshape)  # the hand's reach below its TCP: the same at every distance
    for d in distances:
        ok &= low + (theta[:, 2] - d * R[:, 2, 2]) >= 0
    return ok


def free_in_order(
    pb: Problem,
    theta: Tensor,
    preshape: Tensor,
    order: Tensor,
    limit: int | None,
    pregrasp: bool = True,
    margin: float = 0.0,
    chunk: int = 64,
) -> tuple[Tensor, Tensor, Tensor, int]:
    """Test candidates in ``order`` a chunk at a time until ``limit`` free ones are found.

    Returns the free ones in order (at most ``limit``; 0 or None: all), the clearance and freedom
    of every candidate (nan/False where unchecked) and how many were checked.
    """
    J = theta.shape[0]
    clear = torch.full((J,), float("nan"), dtype=theta.dtype, device=theta.device)
    free = torch.zeros(J, dtype=torch.bool, device=theta.device)
    limit = len(order) if not limit else int(limit)
    checked = 0
    for s in range(0, len(order), chunk):
        idx = order[s : s + chunk]
        c, ok = grasp_free(pb, theta[idx], preshape[idx], pregrasp, margin)
        clear[idx] = c
        free[idx] = ok
        checked += len(idx)
        if int(free.sum()) >= limit:
            break
    return order[:checked][free[order[:checked]]][:limit], clear, free, checked


REFERENCE_HAND_SCALE = 0.02406  # m: the Franka Hand's median rms radius of S about the TCP (the ranking's weights were fit on it)


def hand_scale(gripper) -> float:
    """The hand's size for the ranking: the median over preshapes of the rms distance of the inner
    surface S from the TCP, m (Franka 2.4 cm, KG3 4.9 cm, Barrett 5.7 cm)."""
    return float(np.median([np.sqrt(((p.points_S - p.tcp) ** 2).sum(1).mean()) for p in gripper.preshapes]))


def ranking_features(matching_error: Tensor, com_distance: Tensor, contacts, scale: float = 1.0) -> dict[str, Tensor]:
    """The ranking's features (:data:`~shapegrasp.planners.config.RANKING_FEATURES`), ``(J,)``
    each. ``scale`` is the hand's size relative to the Franka's (:func:`hand_scale` over
    :data:`REFERENCE_HAND_SCALE`): a larger hand's inner surface lies farther from any object it
    holds (median rms of successful grasps on household-val: Franka 12 mm, KG3 23 mm, Barrett
    32 mm), so the rms error and the opening margin are measured in units of the hand."""
    c = contacts
    dt = matching_error.dtype
    return {
        "rms": matching_error.clamp_min(0.0).sqrt() / scale * 100.0,
        "top_down": c.top_down,
        "com": com_distance * 100.0,
        "points": torch.log1p(c.region_seen),
        "shadow": torch.log1p(c.region_shadow),
        "alignment": c.alignment,
        "touch": (c.touch_sides >= 2).to(dt),
        "seen_both": (c.seen_sides >= 2).to(dt),
        "lever": c.lever * 100.0,
        "engagement": c.engagement * 100.0,
        "margin": (c.opening - c.squeeze) / scale * 100.0,
        "sweep": c.sweep_low.clamp(-0.01, 0.02) * 100.0,
        "offset": c.offset / scale * 100.0,
    }


def ranking_score(
    ranking, loss: Tensor, matching_error: Tensor, com_distance: Tensor, contacts, scale: float = 1.0, weights: dict | None = None
) -> Tensor:
    """Ranking value of candidates (higher is better) under a :class:`RankingConfig`.

    ``loss``: minus the loss. ``contacts``: ``Σ w_f · f`` over :func:`ranking_features` with the
    effective ``weights`` (:meth:`RankingConfig.weights`), each failed check demoting a candidate
    by one tier (1000), so that a plan still returns its best guesses when no candidate passes
    everything.
    """
    if ranking is None or ranking.method == "loss":
        return -loss
    dt = loss.dtype
    w = ranking.weights() if weights is None else weights
    f = ranking_features(matching_error, com_distance, contacts, scale)
    score = sum(w[f"w_{k}"] * v for k, v in f.items() if w.get(f"w_{k}", 0.0) != 0.0)
    c = contacts
    fails = (
        (f["rms"] > ranking.max_rms * 100.0).to(dt)
        + (c.region_seen < ranking.min_region_points).to(dt)
        + (c.seen_sides < ranking.min_seen_sides).to(dt)
        + (c.sweep_low < -ranking.max_sweep_depth).to(dt)
    )
    if c.closing_sides is not None and ranking.min_closing_sides > 0:
        fails = fails + (c.closing_sides < ranking.min_closing_sides).to(dt)
    return score - 1e3 * fails


def advance_along_approach(
    pb: Problem, theta: Tensor, preshape: Tensor, distance: float, step: float, table_clearance: float, margin: float = 0.0
) -> Tensor:
    """Each TCP-frame pose pushed forward along its approach axis (+z), ``step`` by ``step`` up to
    ``distance`` metres, as far as the hand stays free of C (clearance ≥ ``margin``) and
    ``table_clearance`` above the table — GPD's "push the hand in until it touches", after the
    matching. A single view shows little of an object's lower half, so the matched fingers stop
    short of the table beside a marker or a handle lying on it, and pinch its upper half; pushed in,
    they reach its sides. A pose that is not free to begin with stays where it is."""
    if distance <= 0 or theta.shape[0] == 0:
        return theta
    approach = Q.to_rotmat(theta[:, 3:])[:, :, 2]  # (K, 3)
    reached = torch.zeros(theta.shape[0], dtype=theta.dtype, device=theta.device)
    alive = torch.ones(theta.shape[0], dtype=torch.bool, device=theta.device)
    n = int(round(distance / step))
    for k in range(1, n + 1):
        idx = alive.nonzero().squeeze(-1)
        if idx.numel() == 0:
            break
        d = k * step
        th = torch.cat([theta[idx, :3] + d * approach[idx], theta[idx, 3:]], dim=-1)
        ok = clearance(pb, th, preshape[idx], margin=margin) >= margin
        if pb.has_table:
            ok = ok & (hand_min_z(pb, th, preshape[idx]) >= table_clearance)
        alive[idx] = ok
        reached[idx[ok]] = d
    return torch.cat([theta[:, :3] + reached[:, None] * approach, theta[:, 3:]], dim=-1)


def rank_particles(
    pb: Problem,
    theta: Tensor,
    w_com: float,
    w_ct: float,
    max_grasps: int | None,
    pregrasp: bool = True,
    margin: float = 0.0,
    ranking=None,
    chunk: int = 64,
) -> tuple[Tensor, Evaluation, int, Tensor]:
    """Collision-free particles, best first, at most ``max_grasps`` of them (the exact test runs
    ``chunk`` candidates at a time in score order and stops once enough are free).

    Candidates are ordered by :func:`ranking_score` (the thesis: increasing loss); with
    ``ranking.roll_candidates`` the best ones' copies turned about their approach axis onto the
    normals their fingers face join them (appended to the poses and to ``pb.preshape``); with
    ``ranking.advance`` the best ``ranking.advance_candidates`` are first pushed in along their
    approach (:func:`advance_along_approach`) and scored again. The exact test
    (:func:`grasp_free`) then runs lazily in score order until enough free particles are found.

    Returns:
        particle indices (best first), the :class:`Evaluation` of all particles (clearance and
        freedom are valid for the checked ones), how many were checked, and the particles' poses
        (``theta`` with the advanced ones moved).
    """
    me, cd, loss = matching_metrics(pb, theta, w_com, w_ct)
    contacts = None if ranking is None or ranking.method == "loss" else contacts_of(pb, theta, pb.preshape)
    scale = hand_scale(pb.gripper) / REFERENCE_HAND_SCALE
    weights = None if contacts is None else ranking.weights(pb.gripper.description.ranking)
    score = ranking_score(ranking, loss, me, cd, contacts, scale, weights)
    if contacts is not None and ranking.roll_candidates > 0:
        theta, me, cd, loss, score, contacts = _add_rolled(pb, theta, me, cd, loss, score, contacts, ranking, w_com, w_ct, scale, weights)
    final_contacts = contacts
    if contacts is not None and ranking.advance > 0 and ranking.advance_candidates > 0:
        final_contacts = None  # the advanced ones moved
        top = torch.argsort(-score, stable=True)[: ranking.advance_candidates]
        pre = pb.preshape[top]
        moved = advance_along_approach(pb, theta[top], pre, ranking.advance, ranking.advance_step, ranking.advance_table, margin)
        theta = theta.clone()
        theta[top] = moved
        me_t, cd_t, loss_t = matching_metrics(pb, moved, w_com, w_ct, preshape=pre)
        me, cd, loss = me.clone(), cd.clone(), loss.clone()
        me[top], cd[top], loss[top] = me_t, cd_t, loss_t
        score = score.clone()
        score[top] = ranking_score(ranking, loss_t, me_t, cd_t, contacts_of(pb, moved, pre), scale, weights)
    by_score = torch.argsort(-score, stable=True)
    order, clear, free, checked = free_in_order(pb, theta, pb.preshape, by_score, max_grasps, pregrasp, margin, chunk=chunk)
    return order, Evaluation(loss, me, cd, clear, free, score, final_contacts), checked, theta


def hold_order(pb: Problem, theta: Tensor, order: Tensor, ev: Evaluation, score: Tensor, ranking) -> tuple[Tensor, Tensor]:
    """``order`` (a plan's free grasps, best first) with its first ``ranking.hold_candidates``
    sorted by the gripper's hold model (:mod:`shapegrasp.planners.hold`), each keeping its tier
    of the contact ranking's demotions (``score``: −1000 per failed check), and the scores with
    those grasps' values handed out again in the new order, so that they still fall along the
    list; ``ev.hold`` gets the predicted probabilities (nan elsewhere). Unchanged for a gripper
    without a model, the loss ranking, a kind of cloud the model did not learn from (``views``: a
    single view has a viewpoint, a full cloud none) or ``0``."""
    k = 0 if ranking is None or ranking.method == "loss" else int(ranking.hold_candidates)
    if k <= 0 or order.numel() < 2:
        return order, score
    from shapegrasp.planners.hold import hold_model_of

    model = hold_model_of(pb.gripper.description, "partial" if pb.viewpoint is not None else "full")
    if model is None:
        return order, score
    top = order[:k]
    c = ev.contacts.take(top) if ev.contacts is not None else contacts_of(pb, theta[top], pb.preshape[top])
    scale = hand_scale(pb.gripper) / REFERENCE_HAND_SCALE
    logit = model.of_features(ranking_features(ev.matching_error[top], ev.com_distance[top], c, scale))
    tier = torch.round(score[top] / 1e3)
    new = top[torch.argsort(-(1e3 * tier + logit.clamp(-100.0, 100.0)), stable=True)]
    ev.hold = torch.full_like(score, float("nan"))
    ev.hold[top] = torch.sigmoid(logit).to(score.dtype)
    score = score.clone()
    score[new] = torch.sort(score[top], descending=True).values  # tier by tier, as the order runs
    return torch.cat([new, order[k:]]), score


def _add_rolled(pb: Problem, theta, me, cd, loss, score, contacts, ranking, w_com, w_ct, scale, weights):
    """The best ``ranking.roll_candidates`` candidates turned about their approach axis onto the
    normals their fingers face (:func:`~shapegrasp.planners.contact.roll_to_surface`), appended
    as new candidates (to ``theta`` and ``pb.preshape``) with their metrics, contacts and scores;
    the originals stay, so the ranking chooses."""
    from shapegrasp.planners.contact import hand_geometry, roll_to_surface

    top = torch.argsort(-score, stable=True)[: ranking.roll_candidates]
    hand = hand_geometry(pb.gripper, pb.device, pb.dtype)
    rolled, angle = roll_to_surface(theta[top], pb.preshape[top], hand, pb.object_points, pb.object_normals())
    keep = angle.abs() >= math.radians(ranking.roll_min_angle)
    if not bool(keep.any()):
        return theta, me, cd, loss, score, contacts
    new, pre = rolled[keep], pb.preshape[top[keep]]
    me_n, cd_n, loss_n = matching_metrics(pb, new, w_com, w_ct, preshape=pre)
    ct_n = contacts_of(pb, new, pre)
    score_n = ranking_score(ranking, loss_n, me_n, cd_n, ct_n, scale, weights)
    pb.preshape = torch.cat([pb.preshape, pre])
    return (
        torch.cat([theta, new]),
        torch.cat([me, me_n]),
        torch.cat([cd, cd_n]),
        torch.cat([loss, loss_n]),
        torch.cat([score, score_n]),
        contacts.cat(ct_n),
    )


def contacts_of(pb: Problem, theta: Tensor, preshape: Tensor):
    """:func:`~shapegrasp.planners.contact.grasp_contacts` of TCP-frame poses against R and its shadow."""
    from shapegrasp.planners.contact import closing_capsules, grasp_contacts, hand_geometry

    hand = hand_geometry(pb.gripper, pb.device, pb.dtype)
    low = None
    if pb.has_table:
        low = hand_min_z(pb, theta, preshape, points="sweep")
    return grasp_contacts(
        theta,
        preshape,
        hand,
        pb.object_points,
        pb.object_normals(),
        pb.shadow,
        pb.com,
        single_view=pb.viewpoint is not None,
        sweep_low=low,
        capsules=closing_capsules(pb.gripper, pb.device, pb.dtype),
    )


def tcp_to_flange(theta_tcp: Tensor, tcp: Tensor) -> Tensor:
    """Flange pose ``T_obj_grip`` from a TCP-frame pose: ``t_flange = t − R(q) tcp``."""
    t = theta_tcp[:, :3] - Q.rotate(theta_tcp[:, 3:], tcp)
    return torch.cat([t, theta_tcp[:, 3:]], dim=-1)


def to_grasps(
    pb: Problem,
    theta: Tensor,
    order: Tensor,
    ev: Evaluation,
    score: Tensor,
    T_cloud_plan: np.ndarray,
    energy: Tensor | None = None,
    preshape: Tensor | None = None,
) -> list[Grasp]:
    """Ranked :class:`Grasp` es, in the input cloud's frame, for the particles in ``order``."""
    if order.numel() == 0:
        return []
    pre = (pb.preshape if preshape is None else preshape)[order]
    th = theta[order].to(torch.float64).cpu()
    T_cp = torch.as_tensor(np.asarray(T_cloud_plan, dtype=np.float64)).expand(len(order), 7)
    flange = tf.compose_poses(T_cp, tcp_to_flange(th, pb.tcp[pre].to(torch.float64).cpu()))
    back = torch.tensor([0.0, 0.0, -PREGRASP_DISTANCE], dtype=torch.float64)
    pregrasp = tf.translate_along_local(flange, back)
    tcp_cloud = Q.rotate(T_cp[:, 3:], th[:, :3]) + T_cp[:, :3]
    if ev.contacts is not None:
        quality = ev.contacts.as_dicts(order)  # computed by the ranking for every particle
    else:
        quality = contacts_of(pb, theta[order], pre).as_dicts(torch.arange(len(order), device=theta.device))
    if ev.hold is not None:
        for q, p in zip(quality, ev.hold[order].tolist()):
            if p == p:  # predicted for the best few only
                q["hold"] = float(p)
    out = []
    for i, j in enumerate(order.tolist()):
        p = pb.gripper.preshapes[int(pre[i])]
        out.append(
            Grasp(
                pose=flange[i].numpy(),
                preshape=p.name,
                preshape_index=p.index,
                joints=dict(p.joints),
                matching_error=float(ev.matching_error[j]),
                clearance=float(ev.clearance[j]),
                com_distance=float(ev.com_distance[j]),
                score=float(score[j]),
                pregrasp=pregrasp[i].numpy(),
                tcp=tcp_cloud[i].numpy(),
                energy=None if energy is None else float(energy[j]),
                particle=j,
                quality=quality[i],
            )
        )
    return out
