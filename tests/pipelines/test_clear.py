"""Table clearing runs: one small scene runs, resumes without repeating it, refuses another config."""

from __future__ import annotations

import json

import numpy as np
import pytest

from shapegrasp.errors import ConfigError
from shapegrasp.pipelines.clear import ClearConfig, ClusterPlan, read_records_scenes, run_clear, scene_objects
from shapegrasp.planners.topdown import top_down_grasp
from shapegrasp.sim.trial import TrialConfig

FAST = TrialConfig(hold_time=0.5, shake_cycles=1)


def highest_object_planner(points, viewpoint, gripper, seed):
    """A deterministic stand-in for prepare_objects + plan: one cluster around the highest point."""
    obj = points[points[:, 2] > 0.005]
    if len(obj) < 10:
        return []
    top = obj[np.argmax(obj[:, 2])]
    cluster = obj[np.linalg.norm(obj[:, :2] - top[None, :2], axis=1) < 0.03]
    return [ClusterPlan(points=cluster, grasps=[top_down_grasp(cluster, gripper)])]


def _cfg(**kw) -> ClearConfig:
    base = dict(objects="cube,lego,random_urdfs/601", clutter=2, scenes=1, method="sim-topdown", trial=FAST, area=0.3)
    base.update(kw)
    return ClearConfig(**base)


def test_clearing_run_resumes_and_refuses_another_config(tmp_path):
    cfg = _cfg()
    s = run_clear(cfg, tmp_path, planner=highest_object_planner, workers=1, progress=False)
    recs = read_records_scenes(tmp_path / "scenes.jsonl")
    assert len(recs) == 1 and s["scenes"] == 1
    r = recs[0]
    assert r["objects"] == scene_objects(cfg, ["cube", "lego", "random_urdfs/601"], 0)
    assert 1 <= r["n_attempts"] <= cfg.max_attempts and r["picks"] + r["objects_left"] == 2
    assert r["stop"] in ("cleared", "2 failed picks in a row", "attempt budget")
    for a in r["attempts"]:
        assert a["success"] or a["failure"]
        if a["target"] is not None:
            assert a["target_object"] == r["objects"][a["target"]]
    assert s["removed"] == r["picks"] and s["attempts"] == r["n_attempts"]
    for f in ("run.json", "summary.json", "summary.md", "clearing.png"):
        assert (tmp_path / f).is_file(), f
    assert json.loads((tmp_path / "run.json").read_text())["config"]["camera"]["sensor"] == "realistic"
    before = (tmp_path / "scenes.jsonl").read_bytes()
    run_clear(cfg, tmp_path, planner=highest_object_planner, workers=1, progress=False)
    assert (tmp_path / "scenes.jsonl").read_bytes() == before  # resumed: no scene repeated
    with pytest.raises(ConfigError, match="clutter"):
        run_clear(_cfg(clutter=3), tmp_path, planner=highest_object_planner, workers=1, progress=False)


def test_clear_config_validation():
    with pytest.raises(ConfigError):
        _cfg(clutter=1)
    with pytest.raises(ConfigError):
        _cfg(scenes=0)
    with pytest.raises(ConfigError):
        scene_objects(_cfg(objects="cube"), ["cube"], 0)
