"""Method comparison runs: identical views for every method, complete report files, resume, methods
that cannot run, labelled entries."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
import yaml

from shapegrasp.cli.main import main
from shapegrasp.energy.checkpoint import save_checkpoint
from shapegrasp.energy.model import EnergyModel, EnergyModelConfig
from shapegrasp.errors import CheckpointError, ConfigError
from shapegrasp.pipelines.compare import run_compare
from shapegrasp.pipelines.eval import EvalConfig, read_records
from shapegrasp.reports.comparison import Comparison, view_mismatches

METHODS = ["random", "antipodal", "sgd-icp", "hybrid"]
SMALL_INIT = {"per_preshape": 8, "top_down": 2}


def _tiny_model(folder) -> str:
    torch.manual_seed(0)
    cfg = EnergyModelConfig(conv_widths=(8, 8, 8, 8, 16), feature_dim=8, mlp_widths=(16, 16, 8), object_points=64, gripper_points=32)
    save_checkpoint(EnergyModel(cfg), folder, "franka")
    return str(folder)


def _options(model: str) -> dict[str, dict]:
    # small planners: the point is the plumbing, not the grasps
    return {
        "random": {"samples": 100},
        "sgd-icp": {"iterations": 8, "init": SMALL_INIT},
        "hybrid": {"model": model, "svgd_iterations": 3, "sgd_iterations": 5, "init": SMALL_INIT},
    }


# The CLI's defaults apart from these, so that `shapegrasp compare` resumes this run.
BASE = dict(gripper="franka", objects="cube", view="partial", trials=2, yaws=(0.0,), elevations=(35.0,), seed=4)


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    root = tmp_path_factory.mktemp("compare")
    model = _tiny_model(root / "model")
    out = root / "out"
    c = run_compare(EvalConfig(**BASE), METHODS, out, planner_configs=_options(model), workers=1, progress=False, save_views=True)
    return c, out, model


def test_every_method_plans_on_the_same_views(compared):
    c, out, _ = compared
    recs = {m: {r["key"]: r for r in read_records(out / m / "trials.jsonl")} for m in METHODS}
    keys = sorted(recs["random"])
    assert len(keys) == 2 and all(sorted(recs[m]) == keys for m in METHODS)
    for k in keys:
        ref = recs["random"][k]
        for m in METHODS[1:]:
            r = recs[m][k]
            for f in ("elevation", "azimuth", "distance", "settled_pose", "seed", "n_points"):
                assert r[f] == ref[f], (m, k, f)
        name = k.replace("|", "_").replace("=", "_")
        views = {m: np.load(out / m / "views" / f"{name}.npz") for m in METHODS}
        for m in METHODS[1:]:
            for a in ("points", "labels", "viewpoint"):
                np.testing.assert_array_equal(views[m][a], views["random"][a])
    # not vacuous: the two trials of the group saw different views
    assert recs["random"][keys[0]]["azimuth"] != recs["random"][keys[1]]["azimuth"]
    assert c["identical_views"]["ok"] and c["identical_views"]["mismatched_keys"] == []
    # and the check would notice a difference
    runs = {m: {"records": list(recs[m].values())} for m in METHODS}
    runs["hybrid"]["records"][0] = {**runs["hybrid"]["records"][0], "azimuth": 1.0}
    assert view_mismatches(runs) == [runs["hybrid"]["records"][0]["key"]]


def test_report_files_are_complete(compared):
    c, out, _ = compared
    for f in ("comparison.json", "comparison.md", "success.png", "kde.png", "diversity.png", "timing.png"):
        assert (out / f).is_file(), f
    for f in ("success.png", "kde.png", "diversity.png", "timing.png"):
        data = (out / f).read_bytes()
        assert data.startswith(b"\x89PNG") and len(data) > 5000, f
    doc = json.loads((out / "comparison.json").read_text())
    assert doc["methods"] == METHODS and set(doc["results"]) == set(METHODS) and doc["not_run"] == {}
    assert isinstance(c, Comparison) and doc == c.to_dict()  # the typed document is what was written
    for m in METHODS:
        r = doc["results"][m]
        assert r["trials"] == r["expected_trials"] == 2 and r["complete"]
        assert 0.0 <= r["success_rate"] <= 1.0 and sum(r["failures"].values()) == 2
        t = r["table_5_1"]
        assert t["groups"] == 1 and {"mean", "std", ">=0.1", ">=0.5", ">=0.9"} <= set(t)
        po = r["per_object"]
        assert po["min_object"] == po["max_object"] == "cube" and po["min"] == po["max"] == r["success_rate"]
        p = r["planning_time_s"]
        assert p["n"] == 2 and p["median"] > 0 and p["p90"] >= p["median"] and len(r["plan_times_s"]) == 2
        assert "setup" in r["planning_stages_mean_s"]
        d = r["diversity"]["attempted"]
        executed = sum(1 for x in read_records(out / m / "trials.jsonl") if x.get("grasp"))
        assert d["groups"] == (1 if executed == 2 else 0)
        if d["groups"]:
            assert d["translation_m"]["median"] >= 0 and 0 <= d["rotation"]["median"] <= 1
    assert (
        doc["results"]["hybrid"]["planner_overrides"]["svgd_iterations"] == 3
        and doc["results"]["hybrid"]["planner"]["energy_weight"] == 1.0
    )
    assert doc["results"]["antipodal"]["planner_overrides"] is None and doc["results"]["antipodal"]["planner"]["surface_points"] == 60
    md = (out / "comparison.md").read_text()
    for m in METHODS:
        assert f"| {m} |" in md
    for section in ("Table 5.1", "Figure 5.9", "Figure 5.6", "Planning time", "Failure reasons", "Thesis, for reference"):
        assert section in md


def test_cli_resumes_and_reports_methods_that_cannot_run(compared, tmp_path, capsys):
    _, out, model = compared
    before = {m: (out / m / "trials.jsonl").read_bytes() for m in METHODS}
    args = ["compare", "--objects", "cube", "--trials", "2", "--yaws", "0", "--elevations", "35", "--seed", "4"]
    args += ["--out", str(out), "--workers", "1", "--no-progress"]
    for m, opts in {**_options(model), "energy": {"model": str(tmp_path / "no-model")}}.items():
        (tmp_path / f"{m}.yaml").write_text(yaml.safe_dump(opts))
        args += ["--planner-config", f"{m}={tmp_path / f'{m}.yaml'}"]
    # a method that cannot run stops everything before any trial, with one line and exit code 2
    assert main(args + ["--methods", ",".join(METHODS + ["energy"])]) == 2
    err = capsys.readouterr().err
    assert err.startswith("shapegrasp: error: method 'energy' cannot run: model folder not found") and err.count("\n") == 1
    assert not (out / "energy").exists()
    # --skip-unavailable: the others are resumed (nothing rerun) and energy is listed as not run
    assert main(args + ["--methods", ",".join(METHODS + ["energy"]), "--skip-unavailable", "--reference"]) == 0
    text = capsys.readouterr().out
    assert "energy" in text and "not run" in text and "comparison.md" in text
    assert all((out / m / "trials.jsonl").read_bytes() == before[m] for m in METHODS)
    doc = json.loads((out / "comparison.json").read_text())
    assert doc["methods"] == METHODS and "model folder not found" in doc["not_run"]["energy"]
    assert "not run: energy" in (out / "comparison.md").read_text()
    # other one-line errors
    assert main(args + ["--methods", "random,antipodal"]) == 2  # planner configs of methods not listed
    assert "not in --methods" in capsys.readouterr().err
    assert main(["compare", "--objects", "cube", "--methods", "random,nonsense", "--out", str(tmp_path / "x")]) == 2
    assert "'nonsense' cannot run: unknown method" in capsys.readouterr().err


def test_refuses_before_running_when_a_method_cannot_run(tmp_path):
    base = EvalConfig(**BASE)
    with pytest.raises(CheckpointError, match="method 'hybrid' cannot run"):
        run_compare(base, ["random", "hybrid"], tmp_path, planner_configs={"hybrid": {"model": str(tmp_path / "none")}}, progress=False)
    assert not (tmp_path / "random").exists()
    with pytest.raises(ConfigError, match="listed twice"):
        run_compare(base, ["random", "random"], tmp_path, progress=False)


def test_a_labelled_entry_runs_a_method_again_with_its_own_options(compared, tmp_path):
    c0, out, _ = compared
    runs = ["random", "random@few"]
    c = run_compare(
        EvalConfig(**BASE),
        runs,
        tmp_path,
        planner_configs={"random": {"samples": 100}, "random@few": {"samples": 20}},
        workers=1,
        progress=False,
    )
    assert c["methods"] == runs and c["identical_views"]["ok"]
    assert c["results"]["random@few"]["planner_overrides"]["samples"] == 20
    assert json.loads((tmp_path / "random@few" / "summary.json").read_text())["meta"]["method"] == "random"
    assert len(read_records(tmp_path / "random@few" / "trials.jsonl")) == 2
    # the unlabelled run is the one of the main comparison: same options, same views, same outcomes
    assert c["results"]["random"]["successes"] == c0["results"]["random"]["successes"]
    with pytest.raises(ConfigError, match="bad method entry"):
        run_compare(EvalConfig(**BASE), ["random@"], tmp_path / "bad", progress=False)


# -- diversity and KDE ----------------------------------------------------------------------------


def _pose(x=0.0, y=0.0, z=0.0, axis=(0.0, 0.0, 1.0), angle=0.0) -> list[float]:
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    return [x, y, z, math.cos(angle / 2), *(math.sin(angle / 2) * a)]
