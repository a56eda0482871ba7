"""The energy model: permutation invariance, learning on separable data, checkpoints."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from shapegrasp.energy.checkpoint import load_checkpoint, save_checkpoint
from shapegrasp.energy.model import EnergyModel, EnergyModelConfig
from shapegrasp.errors import CheckpointError
from shapegrasp.geometry import quaternion as Q
from shapegrasp.grippers import load_gripper
from shapegrasp.pipelines.dataset import PairConfig, View, make_pairs
from shapegrasp.pipelines.train import TrainConfig, train

SMALL = EnergyModelConfig(conv_widths=(16, 16, 32, 32, 64), feature_dim=16, mlp_widths=(32, 32, 16), object_points=64, gripper_points=32)


@pytest.mark.parametrize("variant", ["pose", "posed", "local"])
def test_energy_is_invariant_to_point_order(variant):
    torch.manual_seed(0)
    m = EnergyModel(
        EnergyModelConfig(**{**SMALL.to_dict(), "variant": variant, "conv_widths": SMALL.conv_widths, "mlp_widths": SMALL.mlp_widths})
    ).eval()
    obj = torch.randn(4, 64, 3) * 0.03
    grip = torch.randn(4, 32, 3) * 0.05
    tcp = torch.randn(4, 3) * 0.05
    q = Q.random_unit(4, generator=torch.Generator().manual_seed(1))
    e = m(obj, grip, tcp, q)
    e2 = m(obj[:, torch.randperm(64)], grip[:, torch.randperm(32)], tcp, q)
    assert torch.allclose(e, e2, atol=1e-5)
    assert not torch.allclose(e, m(obj, grip, tcp + 0.05, q), atol=1e-4)


def synthetic_views(n_views=12, seed=0):
    """Views of a small blob; positive grasps approach from above with the TCP at the CoM,
    negatives are the same grasps 6 cm off to the side. Separable by the TCP offset."""
    rng = np.random.default_rng(seed)
    g = load_gripper("franka")
    tcp = g.preshapes[0].tcp
    views = []
    down = np.array([0.0, 1.0, 0.0, 0.0])  # 180 deg about x: approach (+z) points down
    for v in range(n_views):
        pts = rng.normal(size=(300, 3)) * [0.02, 0.015, 0.01] + [0, 0, 0.03]
        com = pts.mean(0)
        n = 20
        yaw = rng.uniform(0, np.pi, n)
        q = (
            Q.multiply(
                Q.from_axis_angle(torch.tensor([0.0, 0, 1]).expand(n, 3), torch.as_tensor(yaw, dtype=torch.float32)),
                torch.as_tensor(down, dtype=torch.float32).expand(n, 4),
            )
            .double()
            .numpy()
        )
        good_tcp = com + rng.normal(scale=0.004, size=(n, 3))
        bad_tcp = com + rng.normal(scale=0.004, size=(n, 3)) + [0.06, 0.0, 0.0]
        tcps_world = np.r_[good_tcp, bad_tcp]
        qq = np.r_[q, q]
        flange = tcps_world - Q.rotate(torch.as_tensor(qq), torch.as_tensor(tcp).expand(2 * n, 3)).numpy()
        views.append(
            View(
                f"blob/{v}",
                "blob",
                pts,
                com,
                np.c_[flange, qq],
                np.zeros(2 * n, dtype=np.int64),
                np.r_[np.ones(n, bool), np.zeros(n, bool)],
            )
        )
    return views, g


@pytest.mark.parametrize(("scheme", "variant"), [("balanced", "pose"), ("group", "pose"), ("group", "local")])
def test_loss_decreases_on_separable_data(tmp_path, scheme, variant):
    views, g = synthetic_views()
    cfg = TrainConfig(
        epochs=10,
        batch_size=32,
        lr=3e-3,
        val_fraction=0.25,
        seed=0,
        model=EnergyModelConfig(**{**SMALL.__dict__, "variant": variant, "local_widths": (16, 32)}),
        pairs=PairConfig(scheme=scheme, positives_per_group=32, local_translation=0.05),
    )
    model, hist = train(views, g, cfg, tmp_path / "m", progress=False)
    assert hist[-1]["train_loss"] < 0.6 * hist[0]["train_loss"]
    assert hist[-1]["train_loss"] < np.log(2)
    assert hist[-1]["val_gap"] > 0
    assert (tmp_path / "m" / "log.csv").read_text().count("\n") == 11
    assert (tmp_path / "m" / "training.png").stat().st_size > 5000
    # held-out views of new blobs: the labelled positives rank above the labelled negatives
    held, _ = synthetic_views(4, seed=7)
    from shapegrasp.energy.field import EnergyField

    wins = []
    for v in held:
        ef = EnergyField(model, torch.as_tensor(v.object_points, dtype=torch.float32), torch.as_tensor(v.com, dtype=torch.float32), g, 0)
        tcp = torch.as_tensor(
            v.poses[:, :3] + Q.rotate(torch.as_tensor(v.poses[:, 3:]), torch.as_tensor(g.preshapes[0].tcp).expand(len(v.poses), 3)).numpy()
        )
        with torch.no_grad():
            e = ef.energy(torch.cat([tcp, torch.as_tensor(v.poses[:, 3:])], 1).float(), torch.as_tensor(v.preshape)).numpy()
        wins.append((e[v.success][:, None] < e[~v.success][None, :]).mean())
    assert np.mean(wins) > 0.9


def test_pairs_follow_each_scheme():
    views, g = synthetic_views(4)
    tcps = np.stack([p.tcp for p in g.preshapes])
    n_pos = sum(int(v.success.sum()) for v in views)
    n_neg = sum(int((~v.success).sum()) for v in views)
    assert len(make_pairs(views, tcps, PairConfig(scheme="raw"))) == n_neg
    bal = make_pairs(views, tcps, PairConfig(scheme="balanced"))
    assert len(bal) == n_pos
    grp = make_pairs(views, tcps, PairConfig(scheme="group", positives_per_group=7))
    assert len(grp) == 7 * len(views)
    assert np.array_equal(grp.view, grp.neg_view)
    d = np.linalg.norm(grp.neg_pose[:, :3] - grp.pos_pose[:, :3], axis=1)
    assert (d > 0).all()
    again = make_pairs(views, tcps, PairConfig(scheme="group", positives_per_group=7), seed=0)
    assert np.array_equal(again.neg_pose, grp.neg_pose)
    hard = make_pairs(views, tcps, PairConfig(scheme="group", positives_per_group=7, hard_negatives=1.0))
    fails = {tuple(np.round(p, 6)) for v in views for p in v.poses[~v.success]}
    assert all(tuple(np.round(p, 6)) in fails for p in hard.neg_pose)


def test_checkpoint_round_trips_exactly(tmp_path):
    torch.manual_seed(0)
    m = EnergyModel(SMALL).eval()
    save_checkpoint(m, tmp_path / "ck", "franka", {"note": "test"})
    back, cfg = load_checkpoint(tmp_path / "ck", gripper="franka")
    assert cfg["note"] == "test" and back.config == SMALL
    for (k, a), (_, b) in zip(m.state_dict().items(), back.state_dict().items()):
        assert torch.equal(a, b), k
    x = (torch.randn(3, 64, 3) * 0.03, torch.randn(3, 32, 3) * 0.03, torch.randn(3, 3) * 0.03, Q.random_unit(3))
    assert torch.equal(m(*x), back(*x))
    # subnormal weights (what weight decay leaves on dead units; slow on CPUs) come back as 0
    w = next(p for p in m.parameters() if p.ndim > 1)
    with torch.no_grad():
        w.view(-1)[:3] = torch.tensor([1e-40, -3e-39, 2e-38])
    save_checkpoint(m, tmp_path / "ck2", "franka")
    back, _ = load_checkpoint(tmp_path / "ck2")
    w2 = next(p for p in back.parameters() if p.ndim > 1)
    assert w2.view(-1)[:3].tolist() == [0.0, 0.0, pytest.approx(2e-38)]
    assert torch.equal(w2.view(-1)[3:], w.view(-1)[3:])


def test_corrupt_or_mismatched_checkpoints_fail_clearly(tmp_path):
    m = EnergyModel(SMALL).eval()
    folder = save_checkpoint(m, tmp_path / "ck", "franka")
    with pytest.raises(CheckpointError, match="trained for gripper 'franka', not 'kg3'"):
        load_checkpoint(folder, gripper="kg3")
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "nowhere")
    # weights that do not match the architecture in the config
    cfg = json.loads((folder / "config.json").read_text())
    cfg["model"]["feature_dim"] = 32
    (folder / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="do not match"):
        load_checkpoint(folder)
    # truncated weights file
    folder2 = save_checkpoint(m, tmp_path / "ck2", "franka")
    data = (folder2 / "model.safetensors").read_bytes()
    (folder2 / "model.safetensors").write_bytes(data[: len(data) // 3])
    with pytest.raises(CheckpointError, match="corrupt weights"):
        load_checkpoint(folder2)
    (folder2 / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(folder2)
