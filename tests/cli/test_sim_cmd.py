"""Smoke tests of ``shapegrasp objects``, ``execute`` and ``eval``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from shapegrasp.cli.main import main


def test_objects_lists_a_split_as_json(capsys):
    assert main(["objects", "--split", "val", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 200
    assert rows[0]["name"] == "random_urdfs/600" and all(r["split"] == "val" for r in rows)
    assert all(r["parts"] >= 1 and r["mass_kg"] == pytest.approx(0.1) and len(r["size_m"]) == 3 for r in rows)


def test_objects_table(capsys):
    assert main(["objects", "--split", "val"]) == 0
    out = capsys.readouterr().out
    assert "random_urdfs/799" in out and out.strip().endswith("200 objects")


def test_objects_lists_household_objects_with_category_and_size(tmp_path, capsys):
    from shapegrasp.data.household import CATEGORIES

    sheet = tmp_path / "sheet.png"
    assert main(["objects", "--split", "household-val", "--category", "tool", "--json", "--png", str(sheet)]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == [f"household/tool_{i}" for i in (12, 13, 14, 15)]
    lo, hi = CATEGORIES["tool"].mass
    assert all(r["category"] == "tool" and r["split"] == "household-val" and lo <= r["mass_kg"] <= hi for r in rows)
    assert all(0.12 <= max(r["size_m"]) <= 0.30 for r in rows)
    assert sheet.stat().st_size > 10_000  # a picture, not an empty canvas
    assert main(["objects", "--split", "household-val", "--category", "tool"]) == 0
    out = capsys.readouterr().out
    assert "household/tool_15" in out and "tool" in out and out.strip().endswith("4 objects")
    assert main(["objects", "--split", "household-val", "--category", "spoon"]) == 2
    assert "no object of category 'spoon'" in capsys.readouterr().err


@pytest.mark.slow
def test_objects_test_split_includes_named_models(capsys):
    assert main(["objects", "--split", "test", "--json"]) == 0
    names = {r["name"] for r in json.loads(capsys.readouterr().out)}
    assert {"mug", "duck", "bunny", "torus", "random_urdfs/999"} <= names


def test_eval_then_execute_its_saved_grasps(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(
        [
            "eval",
            "--gripper",
            "franka",
            "--objects",
            "cube",
            "--method",
            "sim-topdown",
            "--view",
            "full",
            "--trials",
            "2",
            "--yaws",
            "0",
            "--workers",
            "1",
            "--out",
            str(out),
            "--seed",
            "3",
            "--no-progress",
            "--save-plans",
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "2/2 trials succeeded" in text and "groups 1" in text
    lines = (out / "trials.jsonl").read_text().splitlines()
    assert len(lines) == 2
    assert (out / "summary.md").is_file() and (out / "success_by_object.png").is_file()
    plans = sorted((out / "plans").glob("*.json"))
    assert len(plans) == 2
    # execute reads the object, yaw and scale recorded in the plan file
    traj = tmp_path / "traj.npz"
    res = tmp_path / "exec.json"
    assert main(["execute", "--grasps", str(plans[0]), "--trajectory", str(traj), "--out", str(res)]) == 0
    text = capsys.readouterr().out
    assert "grasp   0" in text and "success" in text
    doc = json.loads(res.read_text())
    assert doc["object"] == "cube" and doc["successes"] == 1 and doc["results"][0]["success"]
    z = np.load(traj)
    assert z["hand"].shape[1] == 7 and z["object"].shape == z["hand"].shape and z["fingers"].shape[1] == 2
    # the same grasp ten centimetres off: an empty close
    plan = json.loads(plans[0].read_text())
    plan["grasps"][0]["pose"][0] += 0.10
    moved = tmp_path / "moved.json"
    moved.write_text(json.dumps(plan))
    assert main(["execute", "--grasps", str(moved), "--object", "cube", "--yaw", "0", "--all"]) == 0
    assert "empty close" in capsys.readouterr().out


def test_execute_errors_are_one_line(tmp_path, capsys):
    assert main(["execute", "--grasps", str(tmp_path / "none.json"), "--object", "cube"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("shapegrasp: error:") and err.count("\n") == 1
    bad = tmp_path / "g.json"
    bad.write_text(json.dumps({"schema": "shapegrasp.plan", "gripper": "franka", "grasps": []}))
    assert main(["execute", "--grasps", str(bad), "--object", "cube"]) == 2
    assert "no grasps" in capsys.readouterr().err
    assert main(["eval", "--objects", "nonsense", "--out", str(tmp_path / "x"), "--method", "sim-topdown"]) == 2
    assert "unknown object" in capsys.readouterr().err


@pytest.mark.slow
def test_eval_with_the_library_planner_if_available(tmp_path, capsys):
    pytest.importorskip("shapegrasp.io.prepare")
    planners = pytest.importorskip("shapegrasp.planners")
    if not hasattr(planners, "plan"):
        pytest.skip("planners.plan not available yet")
    rc = main(
        [
            "eval",
            "--objects",
            "cube",
            "--method",
            "sgd-icp",
            "--view",
            "partial",
            "--trials",
            "1",
            "--yaws",
            "0",
            "--elevations",
            "35",
            "--workers",
            "1",
            "--out",
            str(tmp_path / "real"),
            "--no-progress",
        ]
    )
    assert rc == 0
    rec = json.loads((tmp_path / "real" / "trials.jsonl").read_text().splitlines()[0])
    assert rec["plan_time"] > 0 and (rec["failure"] in (None, "no grasp", "planner error") or isinstance(rec["failure"], str))
