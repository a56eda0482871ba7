"""The hybrid (Algorithm 5.1) and energy-only planners, with a small untrained model."""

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
FAST = {"iterations": 12, "init": {"per_preshape": 24, "top_down": 4}}


@pytest.fixture(scope="module", params=["pose", "posed"])
def model_dir(request, tmp_path_factory):
    torch.manual_seed(0)
    m = EnergyModel(EnergyModelConfig(variant=request.param, **SMALL)).eval()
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
    cfg = config_from_dict("hybrid", FAST)
    pb = build_problem(box_input, g, cfg.init, 64, torch.device("cpu"), 0, dtype=torch.float64)
    ef = EnergyField(model, pb.object_points, pb.com, pb.gripper, 0)
    theta = pb.theta0[:6].clone()
    theta[:, :3] = pb.com + 0.5 * (theta[:, :3] - pb.com)
    pre = torch.zeros(6, dtype=torch.long)

    def energy(th):
        return ef.model.energy_from_features(*_features(ef, th, pre))

    _, auto = ef.energy_and_grad(theta, pre)  # what the planner uses
    eps = 1e-6
    fd = torch.zeros_like(theta)
    for i in range(7):
        d = torch.zeros_like(theta)
        d[:, i] = eps
        fd[:, i] = (energy(theta + d) - energy(theta - d)) / (2 * eps)
    assert torch.allclose(auto, fd, atol=1e-6, rtol=1e-4)


def _features(ef, th, pre):
    from shapegrasp.energy.model import pose_features
    from shapegrasp.geometry import quaternion as Q

    cfg = ef.model.config
    tcp_rel = th[:, :3] - ef.com
    f_obj = ef.f_obj.expand(len(th), -1)
    if cfg.variant == "pose":
        return f_obj, ef.f_grip[pre], pose_features(tcp_rel, th[:, 3:], cfg.length_scale)
    posed = Q.rotate(th[:, None, 3:], ef.grip[pre]) + tcp_rel[:, None, :]
    return f_obj, ef.model.encode_gripper(posed)


@pytest.mark.parametrize("method", ["hybrid", "energy"])
def test_hybrid_and_energy_return_ranked_collision_free_grasps(box_input, model_dir, method):
    res = plan(box_input, "franka", method=method, config={**FAST, "model": str(model_dir)}, seed=0)
    assert res.method == method and len(res.grasps) > 0
    assert all(g.clearance >= 0 and g.energy is not None for g in res.grasps)
    scores = [g.score for g in res.grasps]
    assert scores == sorted(scores, reverse=True)
    for key in ("model_load", "energy_gradient", "icp", "total"):
        assert key in res.timing
    again = plan(box_input, "franka", method=method, config={**FAST, "model": str(model_dir)}, seed=0)
    assert [g.pose.tolist() for g in again.grasps] == [g.pose.tolist() for g in res.grasps]
    if method == "energy":
        # energy only: the ranking is the energy's
        e = [g.energy for g in res.grasps]
        assert e == sorted(e)


def test_missing_or_foreign_model_is_a_clear_error(box_input, model_dir, tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        plan(box_input, "franka", method="hybrid", config={**FAST, "model": str(tmp_path / "none")})
    with pytest.raises(CheckpointError, match="trained for gripper 'franka'"):
        plan(box_input, "kg3", method="hybrid", config={**FAST, "model": str(model_dir)}, check_fit=False)
