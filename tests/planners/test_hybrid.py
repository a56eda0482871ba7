"""The hybrid (Algorithm 5.1 on AS-ICP) and energy-only planners, with small untrained models."""

from __future__ import annotations

import pytest
import torch

from shapegrasp.energy.checkpoint import save_checkpoint
from shapegrasp.energy.field import EnergyField
from shapegrasp.energy.model import EnergyModel, EnergyModelConfig
from shapegrasp.errors import CheckpointError
from shapegrasp.grippers import load_gripper
from shapegrasp.planners import plan
from shapegrasp.planners.config import config_from_dict
from shapegrasp.planners.problem import build_problem

SMALL = dict(conv_widths=(16, 16, 32, 32, 64), feature_dim=16, mlp_widths=(32, 32, 16), object_points=64, gripper_points=32)
FAST = {
    "hybrid": {"svgd_iterations": 6, "sgd_iterations": 10, "init": {"per_preshape": 12, "top_down": 4, "surface": 2}},
    "energy": {"iterations": 12, "init": {"per_preshape": 24, "top_down": 4}},
}


@pytest.fixture(scope="module", params=["pose", "posed", "local"])
def model_dir(request, tmp_path_factory):
    torch.manual_seed(0)
    m = EnergyModel(EnergyModelConfig(variant=request.param, local_widths=(16, 32), **SMALL)).eval()
    # non-trivial batch-norm statistics, as a trained model has
    for mod in m.modules():
        if isinstance(mod, (torch.nn.BatchNorm1d,)):
            mod.running_mean.normal_(0, 0.1)
            mod.running_var.uniform_(0.5, 1.5)
    return save_checkpoint(m, tmp_path_factory.mktemp("m") / request.param, "franka")


def test_energy_gradient_matches_finite_differences(box_input, model_dir):
    from shapegrasp.energy.checkpoint import load_checkpoint

    model, _ = load_checkpoint(model_dir)
    model = model.double()
    g = load_gripper("franka")
    cfg = config_from_dict("hybrid", FAST["hybrid"])
    pb = build_problem(box_input, g, cfg.init, 64, torch.device("cpu"), 0, dtype=torch.float64)
    ef = EnergyField(model, pb.object_points, pb.com, pb.gripper, 0)
    theta = pb.theta0[:6].clone()
    theta[:, :3] = pb.com + 0.5 * (theta[:, :3] - pb.com)
    pre = torch.zeros(6, dtype=torch.long)

    def energy(th):
        with torch.no_grad():
            return ef.energy(th, pre)

    _, auto = ef.energy_and_grad(theta, pre)  # what the planner uses
    eps = 1e-6
    fd = torch.zeros_like(theta)
    for i in range(7):
        d = torch.zeros_like(theta)
        d[:, i] = eps
        fd[:, i] = (energy(theta + d) - energy(theta - d)) / (2 * eps)
    assert torch.allclose(auto, fd, atol=1e-6, rtol=1e-4)


@pytest.mark.parametrize("method", ["hybrid", "energy"])
def test_hybrid_and_energy_return_ranked_collision_free_grasps(box_input, model_dir, method):
    res = plan(box_input, "franka", method=method, config={**FAST[method], "model": str(model_dir)}, seed=0)
    assert res.method == method and len(res.grasps) > 0
    assert all(g.clearance >= 0 and g.energy is not None for g in res.grasps)
    scores = [g.score for g in res.grasps]
    assert scores == sorted(scores, reverse=True)
    for key in ("model_load", "energy_gradient", "total"):
        assert key in res.timing
    again = plan(box_input, "franka", method=method, config={**FAST[method], "model": str(model_dir)}, seed=0)
    assert [g.pose.tolist() for g in again.grasps] == [g.pose.tolist() for g in res.grasps]
    if method == "energy":
        # energy only: the ranking is the energy's
        e = [g.energy for g in res.grasps]
        assert e == sorted(e)


def test_missing_or_foreign_model_is_a_clear_error(box_input, model_dir, tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        plan(box_input, "franka", method="hybrid", config={**FAST["hybrid"], "model": str(tmp_path / "none")})
    with pytest.raises(CheckpointError, match="trained for gripper 'franka'"):
        plan(box_input, "kg3", method="hybrid", config={**FAST["hybrid"], "model": str(model_dir)}, check_fit=False)


def _matching(res):
    import numpy as np

    rms = np.sort(np.sqrt([g.matching_error for g in res.grasps]))
    return rms[:10].mean(), int((rms < 0.015).sum())


@pytest.mark.parametrize("which", ["shipped", "untrained"])
def test_hybrid_particles_stay_on_the_surface(box_input, model_dir, which):
    """From AS-ICP's start (same particles, same seed), the energy's pull does not cost matching
    quality: the best matches are as close and about as many particles end within 15 mm rms —
    with the shipped model and with an untrained one, whose pull the matching bounds
    (``energy_ratio``). Seed to seed, both numbers vary by about 20 % on this box."""
    base = {"max_grasps": 0}
    extra = {} if which == "shipped" else {"model": str(model_dir)}
    a = plan(box_input, "franka", method="as-icp", config=base, seed=3)
    h = plan(box_input, "franka", method="hybrid", config={**base, **extra}, seed=3)
    assert h.stats["svgd_iterations"] == a.stats["svgd_iterations"] and len(h.stats["energy_history"]) > 0
    best_a, near_a = _matching(a)
    best_h, near_h = _matching(h)
    assert best_h <= 1.25 * best_a + 1e-3
    assert near_h >= 0.6 * near_a > 5


def test_without_the_energy_the_hybrid_is_as_icp(box_input, model_dir):
    base = FAST["hybrid"]
    a = plan(box_input, "franka", method="as-icp", config=base, seed=1)
    h = plan(
        box_input, "franka", method="hybrid", config={**base, "model": str(model_dir), "energy_weight": 0.0, "select_energy": 0.0}, seed=1
    )
    assert [g.pose.tolist() for g in h.grasps] == [g.pose.tolist() for g in a.grasps]


def test_hybrid_on_a_standing_box_with_its_table():
    """The 6 x 6 x 12 cm box standing on a table (about 6 400 points with the table, found
    automatically): at least 20 collision-free grasps, the best matched about as well as AS-ICP's
    from the same start (on this sampled view AS-ICP's best is 9-12 mm rms; the shipped model)."""
    import numpy as np

    from shapegrasp.io.prepare import prepare
    from tests.planners.conftest import box_scene

    pts, cam = box_scene(size=(0.06, 0.06, 0.12))
    inp = prepare(pts, table="auto", viewpoint=cam)
    res = plan(inp, "franka", method="hybrid", seed=0)
    ref = plan(inp, "franka", method="as-icp", seed=0)
    assert len(res.grasps) >= 20 and all(g.clearance >= 0 for g in res.grasps)
    best = np.sqrt(min(g.matching_error for g in res.grasps))
    assert best <= 1.25 * np.sqrt(min(g.matching_error for g in ref.grasps)) + 1e-3
