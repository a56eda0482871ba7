"""The thesis's two model options: training without the gripper cloud (§5.4, Figure 5.3, top row)
and the encoders' last width (Table 5.1, "Ours 256" / "Ours 512")."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from shapegrasp.cli.main import main
from shapegrasp.energy.checkpoint import load_checkpoint, save_checkpoint
from shapegrasp.energy.field import EnergyField
from shapegrasp.energy.model import EnergyModel, EnergyModelConfig
from shapegrasp.errors import CheckpointError, ConfigError
from shapegrasp.geometry import quaternion as Q
from shapegrasp.pipelines.dataset import PairConfig
from shapegrasp.pipelines.train import TrainConfig, train, view_energies

from .test_model import SMALL, synthetic_views

SAMPLE = Path(__file__).parent / "data" / "household_val_sample.h5"
NO_GRIP = replace(SMALL, gripper_cloud=False, local_widths=(16, 32))


def _inputs(n: int = 5, seed: int = 0) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    obj = torch.randn(n, 64, 3, generator=g) * 0.03
    grip = torch.randn(n, 32, 3, generator=g) * 0.05
    tcp = torch.randn(n, 3, generator=g) * 0.03
    return obj, grip, tcp, Q.random_unit(n, generator=g)


@pytest.mark.parametrize("variant", ["pose", "local"])
def test_without_the_gripper_cloud_the_energy_sees_object_and_pose_only(variant):
    torch.manual_seed(0)
    m = EnergyModel(replace(NO_GRIP, variant=variant)).eval()
    full = EnergyModel(replace(NO_GRIP, variant=variant, gripper_cloud=True))
    assert m.gripper_encoder is None and not any(k.startswith("gripper_encoder") for k in m.state_dict())
    n_full = sum(p.numel() for p in full.parameters())
    n_enc = sum(p.numel() for p in full.gripper_encoder.parameters())
    # no encoder, and the MLP's first layer lacks the gripper feature's feature_dim inputs
    assert sum(p.numel() for p in m.parameters()) == n_full - n_enc - SMALL.feature_dim * SMALL.mlp_widths[0]
    obj, grip, tcp, q = _inputs()
    tcp.requires_grad_(True)
    q.requires_grad_(True)
    e = m(obj, grip, tcp, q)
    gt, gq = torch.autograd.grad(e.sum(), (tcp, q))
    assert e.shape == (5,) and torch.isfinite(e).all()
    assert torch.isfinite(gt).all() and torch.isfinite(gq).all() and gt.abs().sum() > 0 and gq.abs().sum() > 0
    with torch.no_grad():
        assert torch.equal(m(obj, torch.randn_like(grip), tcp, q), e.detach())  # the gripper cloud is ignored
    with pytest.raises(ValueError, match="without the gripper cloud"):
        m.energy_from_features(m.encode_object(obj), torch.zeros(5, SMALL.feature_dim))
    # the planner's field: finite energies and pose gradients, whatever the preshape
    views, g = synthetic_views(1)
    v = views[0]
    ef = EnergyField(m, torch.as_tensor(v.object_points, dtype=torch.float32), torch.as_tensor(v.com, dtype=torch.float32), g, 0)
    theta = torch.cat([torch.as_tensor(v.com, dtype=torch.float32) + tcp.detach(), q.detach()], 1)
    E, gE = ef.energy_and_grad(theta, torch.zeros(5, dtype=torch.long))
    E1, _ = ef.energy_and_grad(theta, torch.full((5,), len(g.preshapes) - 1, dtype=torch.long))
    assert torch.isfinite(E).all() and torch.isfinite(gE).all() and gE.abs().sum() > 0
    assert torch.equal(E, E1)


def test_training_without_the_gripper_cloud_lowers_the_loss(tmp_path, one_thread):
    views, g = synthetic_views(8)
    cfg = TrainConfig(
        epochs=4,
        batch_size=32,
        lr=3e-3,
        val_fraction=0.25,
        seed=0,
        model=replace(NO_GRIP, variant="local"),
        pairs=PairConfig(scheme="group", positives_per_group=32, local_translation=0.05),
    )
    model, hist = train(views, g, cfg, tmp_path / "m", progress=False)
    assert hist[-1]["train_loss"] < 0.8 * hist[0]["train_loss"]
    assert hist[-1]["train_loss"] < np.log(2)
    back, saved = load_checkpoint(tmp_path / "m")
    assert saved["model"]["gripper_cloud"] is False and back.gripper_encoder is None
    assert np.isfinite(view_energies(back, views[0], g)).all()


@pytest.mark.parametrize(
    "config",
    [
        replace(NO_GRIP, variant="local"),
        replace(SMALL, conv_widths=(16, 16, 32, 32, 512)),
        replace(NO_GRIP, conv_widths=(16, 16, 32, 32, 512)),
    ],
    ids=["no-gripper-cloud", "width-512", "both"],
)
def test_checkpoints_of_both_options_reload_to_identical_energies(tmp_path, config):
    torch.manual_seed(0)
    m = EnergyModel(config).eval()
    folder = save_checkpoint(m, tmp_path / "ck", "franka")
    saved = json.loads((folder / "config.json").read_text())["model"]
    assert saved["gripper_cloud"] == config.gripper_cloud and saved["conv_widths"] == list(config.conv_widths)
    back, _ = load_checkpoint(folder, gripper="franka")
    assert back.config == config
    x = _inputs(4, seed=3)
    with torch.no_grad():
        assert torch.equal(m(*x), back(*x))


def test_old_checkpoints_load_with_the_gripper_cloud(tmp_path):
    torch.manual_seed(0)
    m = EnergyModel(SMALL).eval()
    folder = save_checkpoint(m, tmp_path / "ck", "franka")
    cfg = json.loads((folder / "config.json").read_text())
    del cfg["model"]["gripper_cloud"]  # written before the option existed
    (folder / "config.json").write_text(json.dumps(cfg))
    back, _ = load_checkpoint(folder)
    assert back.config.gripper_cloud is True and back.gripper_encoder is not None
    x = _inputs(4)
    with torch.no_grad():
        assert torch.equal(m(*x), back(*x))
    # a config.json that contradicts the weights, or asks for what cannot be built, is one line
    cfg["model"]["gripper_cloud"] = False
    (folder / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="do not match"):
        load_checkpoint(folder)
    cfg["model"].update(gripper_cloud=False, variant="posed")
    (folder / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="bad model config.*posed variant needs the gripper cloud"):
        load_checkpoint(folder)


def test_posed_without_the_gripper_cloud_is_refused(tmp_path, capsys):
    with pytest.raises(ConfigError, match="posed variant needs the gripper cloud"):
        EnergyModelConfig(variant="posed", gripper_cloud=False)
    with pytest.raises(ConfigError, match="true or false"):
        EnergyModelConfig(gripper_cloud="no")
    out = tmp_path / "m"
    assert main(["train", "--data", str(SAMPLE), "--out", str(out), "--variant", "posed", "--no-gripper-cloud"]) == 2
    err = capsys.readouterr().err.strip()
    assert "posed variant needs the gripper cloud" in err and len(err.splitlines()) == 1
    assert main(["train", "--data", str(SAMPLE), "--out", str(out), "--encoder-width", "4"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--encoder-width must be at least 8" in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_train_cli_without_the_gripper_cloud_and_a_narrow_encoder(tmp_path, capsys):
    out = tmp_path / "m"
    args = ["train", "--data", str(SAMPLE), "--out", str(out), "--epochs", "1", "--threads", "1"]
    code = main([*args, "--no-gripper-cloud", "--encoder-width", "32"])
    assert code == 0, capsys.readouterr().err
    assert "trained local model without the gripper cloud on 16 views" in capsys.readouterr().out
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["model"]["gripper_cloud"] is False and cfg["model"]["conv_widths"] == [64, 64, 128, 128, 32]
    assert cfg["training"]["config"]["model"]["gripper_cloud"] is False
    model, _ = load_checkpoint(out, gripper="franka")
    assert model.gripper_encoder is None and model.object_encoder.convs[-3].out_features == 32


@pytest.mark.parametrize("variant", ["pose", "local"])
def test_planners_and_energy_map_use_a_model_without_the_gripper_cloud(tmp_path, variant):
    from shapegrasp.io.prepare import prepare
    from shapegrasp.pipelines.energy_map import energy_slice
    from shapegrasp.planners import plan
    from tests.planners.conftest import box_scene

    torch.manual_seed(0)
    folder = save_checkpoint(EnergyModel(replace(NO_GRIP, variant=variant)).eval(), tmp_path / "m", "franka")
    pts, cam = box_scene()
    inp = prepare(pts, table="z0", viewpoint=cam)
    fast = {
        "hybrid": {"svgd_iterations": 6, "sgd_iterations": 10, "init": {"per_preshape": 12, "top_down": 4, "surface": 2}},
        "energy": {"iterations": 12, "init": {"per_preshape": 24, "top_down": 4}},
    }
    for method, cfg in fast.items():
        res = plan(inp, "franka", method=method, config={**cfg, "model": str(folder)}, seed=0)
        assert len(res.grasps) > 0 and all(np.isfinite(g.energy) for g in res.grasps)
        assert res.stats["model_gripper_cloud"] is False
    grid = energy_slice(inp, "franka", model=str(folder), resolution=7, extent=0.08)
    assert np.isfinite(grid["energy"]).all() and grid["energy"].std() > 0


def test_the_checkpoint_keeps_the_epoch_with_the_lowest_validation_loss(tmp_path, one_thread):
    views, g = synthetic_views(8)
    cfg = TrainConfig(
        epochs=4, batch_size=32, lr=3e-3, val_fraction=0.25, seed=0, model=SMALL, pairs=PairConfig(scheme="group", positives_per_group=16)
    )
    _, hist = train(views, g, cfg, tmp_path / "best", progress=False)
    _, saved = load_checkpoint(tmp_path / "best")
    val = [h["val_loss"] for h in hist]
    assert saved["training"]["kept_epoch"] == int(np.argmin(val)) + 1
    _, hist_last = train(views, g, replace(cfg, keep_best=False), tmp_path / "last", progress=False)
    assert load_checkpoint(tmp_path / "last")[1]["training"]["kept_epoch"] == 4
    assert [h["val_loss"] for h in hist_last] == val  # the same run; only the kept weights differ
