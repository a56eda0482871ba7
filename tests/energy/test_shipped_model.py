"""The shipped energy models do their job: on held-out household grasps the harness labelled
(one household-val view per category, tests/energy/data/, cut by scripts/energy_test_sample.py),
the energy orders held grasps below failed ones."""

from __future__ import annotations

from pathlib import Path

import pytest

from shapegrasp.energy.checkpoint import load_checkpoint, pretrained_path
from shapegrasp.grippers import load_gripper
from shapegrasp.pipelines.dataset import load_views
from shapegrasp.pipelines.train import ranking_report

SAMPLE = Path(__file__).parent / "data" / "household_val_sample.h5"
DATA = Path(__file__).parent / "data"


def test_shipped_model_ranks_held_out_household_grasps():
    model, cfg = load_checkpoint(pretrained_path("franka"), gripper="franka")
    assert cfg["model"]["variant"] == "local"
    data = cfg["training"]["data"]
    assert data["grasps"] >= 70_000 and all("household_train" in f for f in data["files"])
    views, _ = load_views(SAMPLE)
    assert len(views) == 16 and len({v.object.rsplit("_", 1)[0] for v in views}) == 16
    rep = ranking_report(model, views, load_gripper("franka"))
    assert rep["auc_views"] == 16
    assert rep["auc"] > 0.85  # measured 0.90; the box-compound model it replaced 0.755, a random one about 0.5


@pytest.mark.parametrize(("gripper", "measured"), [("kg3", 0.844), ("barrett", 0.825)])
def test_shipped_models_of_the_other_hands_rank_held_out_household_grasps(gripper, measured):
    """Models trained on the harness's outcomes for that hand (8 064 labelled household-train
    grasps, docs/ENERGY.md), judged on grasps the harness labelled for it on household-val views."""
    model, cfg = load_checkpoint(pretrained_path(gripper), gripper=gripper)
    assert cfg["gripper"] == gripper and cfg["model"]["variant"] == "local"
    data = cfg["training"]["data"]
    assert data["grasps"] >= 8000 and data["objects"] == 192
    views, meta = load_views(DATA / f"household_val_sample_{gripper}.h5")
    assert meta["config"]["gripper"] == gripper and len(views) >= 12
    assert len({v.object.rsplit("_", 1)[0] for v in views}) == len(views)  # one view per category
    rep = ranking_report(model, views, load_gripper(gripper))
    assert rep["auc_views"] == len(views)
    assert rep["auc"] > measured - 0.05  # untrained models of the same architecture: 0.39 (kg3), 0.45 (barrett)


def test_train_cli_on_labelled_household_grasps(tmp_path, capsys):
    """`shapegrasp train` with the shipped recipe's defaults (local variant, real negatives) on the
    sample, held-out report included; a file that is not a dataset is a one-line error."""
    import json

    from shapegrasp.cli.main import main

    out = tmp_path / "m"
    code = main(["train", "--data", str(SAMPLE), "--out", str(out), "--epochs", "1", "--threads", "1", "--eval-data", str(SAMPLE)])
    assert code == 0
    text = capsys.readouterr().out
    assert "trained local model on 16 views" in text and "held-out ranking (16 views): AUC" in text
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["model"]["variant"] == "local" and cfg["training"]["config"]["pairs"]["hard_negatives"] == 1.0
    assert cfg["evaluation"]["auc_views"] == 16 and 0.0 <= cfg["evaluation"]["auc"] <= 1.0
    bad = tmp_path / "bad.h5"
    bad.write_text("not hdf5")
    assert main(["train", "--data", str(bad), "--out", str(tmp_path / "n")]) != 0
    assert "cannot open dataset" in capsys.readouterr().err
