"""The fused kernels of the planners' hot loops agree with the plain computations they replace."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from shapegrasp.geometry import quaternion as Q
from shapegrasp.planners.config import ASICPConfig
from shapegrasp.planners.problem import problem_for
from tests.planners.conftest import box_scene


@pytest.fixture(scope="module")
def problem():
    from shapegrasp.grippers import load_gripper
    from shapegrasp.io.prepare import prepare

    pts, cam = box_scene()
    inp = prepare(pts, table="z0", viewpoint=cam)
    return problem_for(inp, load_gripper("franka"), ASICPConfig(), torch.device("cpu"), 0)


def _poses(pb, spread: float, seed: int = 0) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    th = pb.theta0.clone()
    th[:, :3] = pb.com + spread * torch.randn(th.shape[0], 3, generator=gen, dtype=th.dtype)
    th[:, 3:] = Q.normalize(th[:, 3:] + 0.2 * torch.randn(th.shape[0], 4, generator=gen, dtype=th.dtype))
    return th


def test_lookup_frames_reads_the_cells_of_the_transformed_points(problem):
    from shapegrasp.planners.matching import shared_points_local

    pb = problem
    th = _poses(pb, 0.03)
    R = Q.to_rotmat(th[:, 3:])
    offset = pb.tcp[pb.preshape] - (th[:, None, :3] @ R).squeeze(1)
    C = pb.scene_points
    vals, cells = pb.sdf.lookup_frames(C, R, offset, pb.preshape)
    local = shared_points_local(C, R, offset)
    assert vals.shape == (th.shape[0], len(C)) and cells.shape == (th.shape[0], len(C), 3)
    # the cell coordinates are the points in each hand's frame, in cells
    assert torch.allclose(pb.sdf.cell_to_frame(cells), local, atol=1e-6)
    # and the values are the nearest cells' (up to points within float rounding of a cell boundary)
    ref = pb.sdf.lookup(local, pb.preshape[:, None])
    assert (vals == ref).float().mean() > 0.9995
    assert bool((vals < 0).any()) and bool((vals > 0).any())  # the poses do meet the box


@pytest.mark.parametrize("margin", [0.0, 0.002, 1.0])
@pytest.mark.parametrize("distances", [[0.03, 0.06, 0.09, 0.12, 0.15], [0.0111, 0.0473, 0.0936]], ids=["whole-cells", "between-cells"])
@pytest.mark.parametrize("float_index", [True, False], ids=["float-index", "integer-index"])
def test_approach_test_equals_testing_every_distance(problem, margin, distances, float_index, monkeypatch):
    """Reading only the points that can enter the hand's grid, and those only where the swept
    field does not clear them, gives the same verdict as reading all of C at each approach
    distance (margin 1 m is above the grid's border: the full path)."""
    from shapegrasp.planners import select
    from shapegrasp.planners.icp import hand_min_z
    from shapegrasp.planners.select import _clearance_everywhere, approach_free

    if not float_index:  # the integer indices of swept fields too large for float32 ones
        monkeypatch.setattr(select, "FLOAT32_EXACT_INDEX", 0)
    pb = problem
    th = _poses(pb, 0.15, seed=1)  # many are free at the grasp and blocked on the way in
    # and hands beyond the box facing away from it: the box starts behind the hand's grid and
    # the hand sweeps through it on the way in
    away = []
    for s in (0.15, 0.17, 0.19):
        for dz in (0.0, 0.02, 0.04):
            a = torch.tensor([1.0, 0.0, 0.0], dtype=th.dtype)
            q = torch.tensor([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0], dtype=th.dtype)  # +z to +x
            away.append(torch.cat([pb.com + s * a + torch.tensor([0.0, 0.0, dz], dtype=th.dtype), q]))
    th = torch.cat([th, torch.stack(away)])
    pre = torch.cat([pb.preshape, torch.zeros(len(away), dtype=pb.preshape.dtype)])
    approach = Q.to_rotmat(th[:, 3:])[:, :, 2]
    ref = torch.ones(th.shape[0], dtype=torch.bool)
    for d in distances:
        th_d = torch.cat([th[:, :3] - d * approach, th[:, 3:]], dim=-1)
        ref &= (_clearance_everywhere(pb, th_d, pre, 64, margin) >= margin) & (hand_min_z(pb, th_d, pre) >= 0)
    got = approach_free(pb, th, pre, distances, margin)
    assert torch.equal(got, ref)
    if margin < 1.0:
        assert 0 < int(ref.sum()) < th.shape[0]  # both verdicts occur
        assert not bool(ref[-len(away) :].all())


def test_clearance_reads_the_grid_up_to_its_reach(problem):
    """Reading only the points of C inside the hand's grid gives the clearance of reading all of
    them wherever it is below the grid's reach (the border), and the reach elsewhere."""
    from shapegrasp.planners.select import _clearance_everywhere, clearance, swept_clearance

    pb = problem
    th = _poses(pb, 0.08, seed=2)
    full = _clearance_everywhere(pb, th, pb.preshape, 64, 0.0)
    reach = pb.sdf.border_min()
    assert bool((full < 0).any()) and bool(((full >= 0) & (full < reach)).any()) and bool((full >= reach).any())
    assert torch.equal(clearance(pb, th, pb.preshape), torch.clamp(full, max=reach))
    c, along = swept_clearance(pb, th, pb.preshape, [0.03, 0.06], 0.0)
    free = full >= 0
    assert torch.equal(c[free], torch.clamp(full, max=reach)[free])
    # a hand in collision at the grasp is not tested further: the screen's subset of C shows most
    # of them (its value is negative, no deeper than the exact one), the rest are read in full
    hit = ~free
    assert bool((c[hit] < 0).all()) and bool((c[hit] >= full[hit]).all())
    assert bool((c[hit] > full[hit]).any()) and bool((c[hit] == full[hit]).any())
    assert not bool(along[hit].any())
    # without the approach the clearance is read in full for every pose
    assert torch.equal(swept_clearance(pb, th, pb.preshape, [], 0.0)[0], torch.clamp(full, max=reach))
    # a margin beyond the grid's reach reads everything
    assert torch.equal(clearance(pb, th, pb.preshape, margin=1.0), _clearance_everywhere(pb, th, pb.preshape, 64, 1.0))


@pytest.mark.parametrize("margin", [0.0, 0.004])
def test_the_screen_changes_no_verdict(problem, margin, monkeypatch):
    """Reading every 4th point of C first and the rest only for the poses it leaves free gives
    the verdicts and the free poses' clearances of reading all of C for every pose (the margin
    applies along the approach; the screen's rejection is by the grasp pose's sign alone)."""
    from shapegrasp.planners.problem import Problem
    from shapegrasp.planners.select import grasp_free

    pb = problem
    th = _poses(pb, 0.06, seed=4)
    th[:, 2] = th[:, 2].clamp_min(0.015)
    pre = pb.preshape
    c, ok = grasp_free(pb, th, pre, margin=margin)
    monkeypatch.setattr(Problem, "screen_points", lambda self, m=0.0: self.exact_points(m)[:0])  # screens nothing
    c_all, ok_all = grasp_free(pb, th, pre, margin=margin)
    assert torch.equal(ok, ok_all)
    assert torch.equal(c[ok], c_all[ok])
    assert 0 < int(ok.sum()) < len(th) and int((c_all < 0).sum()) > len(th) // 4  # many are screened out


def test_swept_field_bounds_the_grid_at_every_shift(problem):
    """Each cell of the swept field is the smallest nearest-cell value the approach's shifts read
    from it (clamped as a lookup clamps), and ``step`` bounds the change between z-neighbours."""
    sdf = problem.sdf
    nx, ny, nz = sdf.spec.shape
    V = sdf.values.view(-1, nz, ny, nx)
    shifts = (5, 10, 30)
    sw = sdf.swept(shifts)
    assert sdf.swept(shifts) is sw  # memoised
    W = sw.values.view(V.shape[0], -1, ny, nx)
    assert W.shape[1] == nz + sw.below and sw.below == max(shifts) + 2
    gen = torch.Generator().manual_seed(0)
    p = torch.randint(0, V.shape[0], (500,), generator=gen)
    x, y = torch.randint(0, nx, (500,), generator=gen), torch.randint(0, ny, (500,), generator=gen)
    z = torch.randint(-sw.below, nz, (500,), generator=gen)
    ref = torch.stack([V[p, (z + s).clamp(0, nz - 1), y, x] for s in shifts]).amin(0)
    assert torch.equal(W[p, z + sw.below, y, x], ref)
    assert float((V[:, 1:] - V[:, :-1]).abs().max()) <= sw.step
    assert 0 < sw.step < 2 * sdf.spec.voxel  # a distance field: about one cell's width per cell


@pytest.mark.parametrize("margin", [0.0, 0.003])
def test_points_below_the_table_do_not_change_the_exact_test(problem, margin):
    """The exact test leaves out the points of C more than ``margin`` below the table plane: for
    hands that the plane test keeps above the table, reading all of C gives the same verdict."""
    from dataclasses import replace

    from shapegrasp.planners.problem import Problem
    from shapegrasp.planners.select import grasp_free

    # the sensor's noise on the table: its points spread 2 mm about the plane
    C = problem.scene_points.clone()
    table = C[:, 2] < 0.003
    C[table, 2] += 0.002 * torch.randn(int(table.sum()), generator=torch.Generator().manual_seed(0), dtype=C.dtype)
    pb = replace(problem, scene_points=C)
    below = C[:, 2] < -margin
    assert int(below.sum()) > 0 and len(pb.exact_points(margin)) == len(C) - int(below.sum())
    th = _poses(pb, 0.05, seed=3)
    th[:, 2] = th[:, 2].clamp_min(0.02)  # some hands down at the table, some above the box
    pre = pb.preshape
    c_new, ok_new = grasp_free(pb, th, pre, margin=margin)
    full = Problem.exact_points
    try:
        Problem.exact_points = lambda self, m=0.0: self.scene_points  # every point of C, as before
        c_all, ok_all = grasp_free(pb, th, pre, margin=margin)
    finally:
        Problem.exact_points = full
    assert torch.equal(ok_new, ok_all)
    assert 0 < int(ok_all.sum()) < len(th)  # both verdicts occur
    # the clearance reported for an accepted hand: the same, or larger where a point below the
    # table read its grid's border (the grid ends ~2 cm from the hand) instead of its distance
    assert bool((c_new[ok_all] >= c_all[ok_all]).all())
    near = ok_all & (c_new < 0.015)  # hands near the object or the table: the clearance itself
    assert int(near.sum()) > 10 and torch.allclose(c_new[near], c_all[near])


def test_contacts_match_a_direct_count(problem):
    """Closing-region counts, squeeze and alignment against a plain numpy evaluation per pose."""
    from shapegrasp.planners.contact import grasp_contacts, hand_geometry

    pb = problem
    th = _poses(pb, 0.02, seed=2)[:80]
    pre = pb.preshape[:80]
    hand = hand_geometry(pb.gripper, pb.device, pb.dtype)
    pts, nrm, shadow = pb.object_points, pb.object_normals(), pb.shadow
    got = grasp_contacts(th, pre, hand, pts, nrm, shadow, pb.com, single_view=True)
    P = torch.cat([pts, shadow]).double().numpy()
    seen = np.r_[np.ones(len(pts), bool), np.zeros(len(shadow), bool)]
    N = np.r_[nrm.double().numpy(), np.zeros((len(shadow), 3))]
    checked = 0
    for j in range(len(th)):
        R = Q.to_rotmat(th[j, 3:]).double().numpy()
        local = (P - th[j, :3].double().numpy()) @ R
        p = int(pre[j])
        lo = np.array([hand.x_lo[p], hand.y_minus[p], hand.z_palm[p]], dtype=np.float64)
        hi = np.array([hand.x_hi[p], hand.y_plus[p], hand.z_tip[p]], dtype=np.float64)
        inr = ((local >= lo - 1e-6) & (local <= hi + 1e-6)).all(1)
        inr_strict = ((local >= lo + 1e-6) & (local <= hi - 1e-6)).all(1)
        # points within float rounding of the box's faces may fall either way
        assert int(inr_strict.sum()) <= got.region_seen[j] + got.region_shadow[j] <= int(inr.sum())
        if inr.sum() != inr_strict.sum() or not inr.any():
            continue
        checked += 1
        assert got.region_seen[j] == int((inr & seen).sum())
        y = local[inr, 1]
        assert got.squeeze[j] == pytest.approx(y.max() - y.min(), abs=1e-5)
        middle = 0.5 * float(hand.y_plus[p] + hand.y_minus[p])
        assert got.offset[j] == pytest.approx(abs(0.5 * (y.max() + y.min()) - middle), abs=1e-5)
        top = y.max()
        patch = inr.copy()
        patch[inr] = y >= top - 0.004
        sp = patch & seen
        if sp.any():
            cos = N[sp] @ R[:, 1]
            a = np.sort(cos)[(len(cos) - 1) // 2]  # torch's nanmedian: the lower middle value
            if a >= 0 and got.alignment[j] >= 0:
                assert got.alignment[j] <= a + 1e-5
    assert checked >= 10


@pytest.mark.parametrize("batch", [None, 0.6], ids=["all-pairs", "mini-batch"])
@pytest.mark.parametrize("occluded_weight", [1.0, 0.3])
def test_per_preshape_matching_equals_the_per_particle_kernel(problem, batch, occluded_weight):
    from shapegrasp.planners.matching import matching_loss_and_grad, matching_loss_and_grad_blocks

    pb = problem
    th = _poses(pb, 0.03, seed=1)
    R = Q.to_rotmat(th[:, 3:])
    S_b, w_b = pb.preshape_blocks()
    assert S_b.shape[0] == pb.P  # a plan from scratch: one block per preshape
    keep = None
    if batch is not None:
        keep = torch.rand(w_b.shape[0] * pb.n, w_b.shape[1], generator=torch.Generator().manual_seed(3)) < batch
    args = (pb.field, pb.com, 0.1, 1.0, R, pb.com_radius, pb.viewpoint_t, occluded_weight)
    got = matching_loss_and_grad_blocks(th, S_b, w_b, keep, *args)
    S, w = pb.inner_surface()
    if keep is not None:
        mb = w * keep
        w = torch.where(mb.sum(1, keepdim=True) > 0, mb, w)
    want = matching_loss_and_grad(th, S, w, *args)
    for g, r in zip(got, want):
        assert torch.allclose(g, r, rtol=1e-4, atol=1e-7), float((g - r).abs().max())
    assert float(want[2].abs().max()) > 1e-3  # the poses do pull


def test_particles_in_unequal_runs_use_the_per_particle_kernel(problem):
    import dataclasses

    pb = dataclasses.replace(problem, preshape=problem.preshape[1:], theta0=problem.theta0[1:])
    assert pb.preshape_blocks() is None


@pytest.mark.parametrize("n", [2, 5, 6, 30])
def test_median_bandwidth_is_the_off_diagonal_median(n):
    from shapegrasp.planners.as_icp import _median_bandwidth

    gen = torch.Generator().manual_seed(n)
    t = torch.randn(4, n, 3, generator=gen)
    q = Q.normalize(torch.randn(4, n, 4, generator=gen))
    for d in ((t[:, :, None] - t[:, None]).pow(2).sum(-1), 1.0 - (q @ q.transpose(1, 2)).abs()):
        d = 0.5 * (d + d.transpose(1, 2))  # exactly symmetric, as the Stein step's distances are
        off = ~torch.eye(n, dtype=torch.bool)
        want = (d[:, off].reshape(4, -1).median(dim=1).values / np.log(n + 1)).clamp_min(1e-12)
        assert torch.equal(_median_bandwidth(d, n).view(4), want)


@pytest.mark.parametrize("points", ["hull", "sweep"])
@pytest.mark.parametrize("layout", ["runs", "mixed", "one"])
def test_lowest_point_is_the_minimum_over_the_hands_points(problem, points, layout):
    """The hand's lowest point from one product per run of a preshape, or from the product with
    every preshape's points, is the minimum of ``z`` over that preshape's own points."""
    from shapegrasp.planners.icp import hand_min_z

    pb = problem
    th = _poses(pb, 0.05, seed=3)
    gen = torch.Generator().manual_seed(4)
    pre = {
        "runs": pb.preshape,  # equal contiguous runs: the plan's own layout
        "mixed": torch.randint(pb.P, (th.shape[0],), generator=gen),
        "one": torch.full((th.shape[0],), pb.P - 1, dtype=pb.preshape.dtype),
    }[layout]
    V = (pb.hull_tcp if points == "hull" else pb.sweep_tcp)[pre]  # (J, Nv, 3)
    ref = (Q.rotate(th[:, None, 3:], V) + th[:, None, :3])[..., 2].amin(1)
    got = hand_min_z(pb, th, pre, points=points)
    assert got.shape == ref.shape
    assert torch.allclose(got, ref, atol=1e-6)


def test_in_box_equals_the_three_wide_test(problem):
    from shapegrasp.planners.contact import in_box
    from shapegrasp.planners.matching import shared_points_local

    pb = problem
    th = _poses(pb, 0.02, seed=5)
    R = Q.to_rotmat(th[:, 3:])
    local = shared_points_local(pb.scene_points, R, -(th[:, None, :3] @ R).squeeze(1))  # (A, M, 3)
    lo = torch.tensor([-0.01, -0.04, -0.03]).expand(th.shape[0], 3) + 0.005 * torch.rand(th.shape[0], 3)
    hi = lo + torch.tensor([0.02, 0.08, 0.05])
    ref = ((local >= lo[:, None]) & (local <= hi[:, None])).all(-1)
    got = in_box(local, lo, hi)
    assert torch.equal(got, ref) and bool(ref.any()) and not bool(ref.all())


def test_rotation_matrices_of_torch_and_numpy_agree():
    rng = np.random.default_rng(0)
    qn = rng.normal(size=(2, 32, 4))
    qn /= np.linalg.norm(qn, axis=-1, keepdims=True)
    Rn = Q.to_rotmat(qn)
    for dt, tol in ((torch.float64, 1e-14), (torch.float32, 1e-6)):
        Rt = Q.to_rotmat(torch.as_tensor(qn, dtype=dt))
        assert Rt.shape == (2, 32, 3, 3) and Rt.dtype == dt
        assert np.allclose(Rt.numpy(), Rn, atol=tol)
    assert Q.to_rotmat(torch.zeros(0, 4)).shape == (0, 3, 3)
    # differentiable (the energy model's pose gradients go through it)
    qt = torch.as_tensor(qn[0], dtype=torch.float64).requires_grad_()
    Q.to_rotmat(qt).sum().backward()
    assert qt.grad is not None and torch.isfinite(qt.grad).all()
