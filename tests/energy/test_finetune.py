"""Fine-tuning (`train --init`): the thesis's Dataset-2 bootstrap starts from a trained model."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from shapegrasp.cli.main import main
from shapegrasp.energy.checkpoint import load_checkpoint, pretrained_path
from shapegrasp.energy.model import EnergyModelConfig
from shapegrasp.errors import ConfigError
from shapegrasp.pipelines.dataset import PairConfig
from shapegrasp.pipelines.train import TrainConfig, train

from .test_model import SMALL, synthetic_views

SAMPLE = Path(__file__).parent / "data" / "household_val_sample.h5"


def test_fine_tuning_starts_where_the_initial_model_ended(tmp_path, one_thread):
    views, g = synthetic_views(8)
    cfg = TrainConfig(
        epochs=3, batch_size=32, lr=3e-3, val_fraction=0.25, seed=0, model=SMALL, pairs=PairConfig(scheme="group", positives_per_group=16)
    )
    _, first = train(views, g, cfg, tmp_path / "first", progress=False)
    _, scratch = train(views, g, replace(cfg, epochs=1, seed=1), tmp_path / "scratch", progress=False)
    _, tuned = train(views, g, replace(cfg, epochs=1, seed=1, init=str(tmp_path / "first")), tmp_path / "tuned", progress=False)
    # the same first epoch (seed 1) from trained weights instead of random ones
    assert tuned[0]["train_loss"] < scratch[0]["train_loss"]
    assert tuned[0]["train_loss"] < first[0]["train_loss"]
    _, saved = load_checkpoint(tmp_path / "tuned")
    assert saved["training"]["config"]["init"] == str(tmp_path / "first")
    with pytest.raises(ConfigError, match="architecture of the initial model"):
        train(
            views,
            g,
            replace(cfg, epochs=1, init=str(tmp_path / "first"), model=replace(SMALL, variant="local")),
            tmp_path / "x",
            progress=False,
        )


def test_train_cli_fine_tunes_the_shipped_model(tmp_path, capsys):
    out = tmp_path / "m"
    args = ["train", "--data", str(SAMPLE), "--out", str(out), "--epochs", "1", "--threads", "1", "--init", "pretrained"]
    assert main(args) == 0, capsys.readouterr().err
    assert "fine-tuned local model on 16 views" in capsys.readouterr().out
    cfg = json.loads((out / "config.json").read_text())
    shipped = json.loads((pretrained_path("franka") / "config.json").read_text())
    assert EnergyModelConfig.from_dict(cfg["model"]) == EnergyModelConfig.from_dict(shipped["model"])
    assert cfg["training"]["config"]["init"] == str(pretrained_path("franka"))
    # a folder works as well; architecture options may repeat the initial model's, not change it
    again = ["train", "--data", str(SAMPLE), "--out", str(tmp_path / "n"), "--epochs", "1", "--threads", "1", "--init", str(out)]
    assert main([*again, "--variant", "local", "--encoder-width", "256"]) == 0, capsys.readouterr().err
    capsys.readouterr()
    assert main([*again, "--variant", "pose"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--variant differs from the architecture of the --init model" in err and len(err.splitlines()) == 1
    assert main([*again[:-1], str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip()
    assert "model folder not found" in err and len(err.splitlines()) == 1
