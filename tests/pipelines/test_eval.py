"""Evaluation runs: records, resume after a kill, determinism across workers, summaries, metrics."""

from __future__ import annotations

import json

import numpy as np
import pytest

from shapegrasp.errors import CloudError, ConfigError, ObjectError
from shapegrasp.grippers import load_gripper
from shapegrasp.jsonsafe import dumps
from shapegrasp.pipelines.eval import EvalConfig, read_records, run_eval, trial_specs
from shapegrasp.planners.config import REFERENCE_RANKING
from shapegrasp.planners.result import PlanResult
from shapegrasp.planners.topdown import TopDownPlanner
from shapegrasp.reports.summary import EvalSummary, group_success, summarize, table_5_1
from shapegrasp.sim.trial import TrialConfig

FAST = TrialConfig(hold_time=1.0, shake_cycles=1)  # short simulations for the tests


def _cfg(**kw) -> EvalConfig:
    base = dict(objects="cube", method="sim-topdown", view="full", trials=2, yaws=(0.0, 90.0), trial=FAST, full_points=600)
    base.update(kw)
    return EvalConfig(**base)


def _strip(rec: dict) -> dict:
    rec = dict(rec)
    for k in ("wall_time", "plan_time", "plan_timing"):
        rec.pop(k, None)
    if "sim" in rec:
        rec["sim"] = {k: v for k, v in rec["sim"].items() if k not in ("wall_time", "phase_wall")}
    return rec


def test_small_run_writes_records_and_summaries(tmp_path):
    s = run_eval(_cfg(), tmp_path, planner=TopDownPlanner(), workers=1, progress=False)
    recs = read_records(tmp_path / "trials.jsonl")
    assert len(recs) == 4 and s["trials"] == 4
    assert len({r["key"] for r in recs}) == 4
    r = recs[0]
    for k in (
        "object",
        "yaw",
        "trial",
        "seed",
        "scale",
        "fits_unscaled",
        "mass",
        "plan_time",
        "n_grasps",
        "grasp",
        "success",
        "lifted",
        "held",
        "survived_shake",
        "failure",
        "sim",
        "settle_time",
        "settled_at_rest",
    ):
        assert k in r, k
    assert all(r["settled_at_rest"] for r in recs)  # its objects rest in time
    assert r["scale"] == 1.0 and r["fits_unscaled"] is True and r["mass"] == pytest.approx(0.1)
    assert s["success_rate"] == 1.0  # top-down on a 5 cm cube from its full cloud
    assert s["table_5_1"]["groups"] == 2 and s["table_5_1"]["mean"] == 1.0
    for f in ("summary.json", "summary.md", "success_by_object.png", "run.json"):
        assert (tmp_path / f).is_file(), f
    md = (tmp_path / "summary.md").read_text()
    assert "Table 5.1" in md and "| cube |" in md
    assert json.loads((tmp_path / "summary.json").read_text())["per_object"]["cube"]["trials"] == 4


def test_resume_after_a_kill_keeps_finished_trials_and_repeats_none(tmp_path):
    cfg = _cfg(trials=3)
    run_eval(cfg, tmp_path, planner=TopDownPlanner(), workers=1, progress=False, max_new_trials=2)
    path = tmp_path / "trials.jsonl"
    before = path.read_bytes()
    assert len(read_records(path)) == 2
    # a kill in the middle of writing the third line
    with open(path, "ab") as f:
        f.write(b'{"key": "cube|yaw=0|elev=-|t=2", "object": "cu')
    assert len(read_records(path)) == 2  # the partial line is ignored
    s = run_eval(cfg, tmp_path, planner=TopDownPlanner(), workers=1, progress=False)
    after = path.read_bytes()
    assert after.startswith(before)  # finished trials untouched
    recs = read_records(path)
    keys = [r["key"] for r in recs]
    assert len(keys) == 6 and len(set(keys)) == 6 and s["trials"] == 6
    assert set(keys) == {t.key for t in trial_specs(cfg, ["cube"])}
    assert all(line.startswith(b"{") for line in after.splitlines())
    # a third run has nothing left to do
    run_eval(cfg, tmp_path, planner=TopDownPlanner(), workers=1, progress=False)
    assert path.read_bytes() == after


def test_resume_refuses_a_different_run(tmp_path):
    run_eval(_cfg(trials=1, yaws=(0.0,)), tmp_path, planner=TopDownPlanner(), workers=1, progress=False)
    with pytest.raises(ConfigError, match="different run.*trials"):
        run_eval(_cfg(trials=2, yaws=(0.0,)), tmp_path, planner=TopDownPlanner(), workers=1, progress=False)


def test_resume_refuses_a_run_made_with_other_planner_defaults(tmp_path):
    cfg = _cfg(trials=1, yaws=(0.0,), method="as-icp")
    run_eval(cfg, tmp_path, planner=TopDownPlanner(), workers=1, progress=False)
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["config"]["planner"]["occlusion_depth"] == 0.02  # defaults are recorded
    run["config"]["planner"]["occlusion_depth"] = 0.0  # as an older version's default
    (tmp_path / "run.json").write_text(json.dumps(run))
    with pytest.raises(ConfigError, match="different run.*planner"):
        run_eval(cfg, tmp_path, planner=TopDownPlanner(), workers=1, progress=False)


def test_resume_refuses_a_run_made_with_other_gripper_ranking_weights(tmp_path):
    """The hand's fitted ranking weights live in its description, not in the planner config: a
    run records the effective ones and is not resumed once they change."""
    cfg = _cfg(trials=1, yaws=(0.0,), gripper="kg3")
    run_eval(cfg, tmp_path, planner=TopDownPlanner(), workers=1, progress=False)
    run = json.loads((tmp_path / "run.json").read_text())
    own = load_gripper("kg3").description.ranking["w_top_down"]
    assert own != REFERENCE_RANKING["w_top_down"]
    assert run["config"]["gripper_ranking"]["w_top_down"] == own  # kg3.yaml's, not the reference
    run["config"]["gripper_ranking"]["w_top_down"] = 2.0  # as before the KG3 had weights of its own
    (tmp_path / "run.json").write_text(json.dumps(run))
    with pytest.raises(ConfigError, match="different run.*gripper_ranking"):
        run_eval(cfg, tmp_path, planner=TopDownPlanner(), workers=1, progress=False)


def test_same_seed_same_records_in_process_and_in_workers(tmp_path):
    cfg = _cfg(view="partial", elevations=(30.0,), yaws=(0.0, 180.0))
    run_eval(cfg, tmp_path / "a", planner=TopDownPlanner(), workers=1, progress=False)
    run_eval(cfg, tmp_path / "b", planner=TopDownPlanner(), workers=2, progress=False)
    a = {r["key"]: _strip(r) for r in read_records(tmp_path / "a" / "trials.jsonl")}
    b = {r["key"]: _strip(r) for r in read_records(tmp_path / "b" / "trials.jsonl")}
    assert a == b and len(a) == 4
    # views differ between trials of a group (fresh seeded view per trial)
    e = [a[k]["elevation"] for k in sorted(a)]
    assert len(set(e)) == 4


def _no_grasps(points, viewpoint, gripper, seed):
    return PlanResult(method="none", gripper=gripper.name, grasps=[])


def _refuses(points, viewpoint, gripper, seed):
    raise CloudError("too few points")


def test_planner_outcomes_without_a_grasp_are_recorded(tmp_path):
    s = run_eval(_cfg(trials=1, yaws=(0.0,)), tmp_path / "none", planner=_no_grasps, workers=1, progress=False)
    assert s["failures"] == {"no grasp": 1}
    s = run_eval(_cfg(trials=1, yaws=(0.0,)), tmp_path / "err", planner=_refuses, workers=1, progress=False)
    assert s["failures"] == {"planner error": 1}
    assert read_records(tmp_path / "err" / "trials.jsonl")[0]["detail"] == "too few points"


def test_trial_specs_cover_groups():
    cfg = EvalConfig(objects="mug", trials=3, yaws=(0.0, 90.0, 180.0, 270.0), elevations=(20.0, 50.0))
    specs = trial_specs(cfg, ["mug", "duck"])
    assert len(specs) == 2 * 4 * 2 * 3 and len({s.key for s in specs}) == len(specs)
    full = trial_specs(EvalConfig(view="full", trials=3), ["mug"])
    assert len(full) == 4 * 3 and all(s.elevation_index is None for s in full)
    with pytest.raises(ConfigError):
        EvalConfig(view="sideways")


# -- metrics ------------------------------------------------------------------------------------


def test_table_5_1_statistics():
    t = table_5_1([0.0, 0.2, 0.5, 1.0])
    assert t["groups"] == 4
    assert t["mean"] == pytest.approx(0.425)
    assert t["std"] == pytest.approx(np.std([0.0, 0.2, 0.5, 1.0]))
    assert (t[">=0.1"], t[">=0.5"], t[">=0.9"]) == (0.75, 0.5, 0.25)
    assert table_5_1([0.1])[">=0.1"] == 1.0  # inclusive thresholds


def _rec(obj, yaw, e, t, ok, failure=None, plan_time=1.0):
    return {
        "key": f"{obj}|{yaw}|{e}|{t}",
        "object": obj,
        "yaw": yaw,
        "elevation_index": e,
        "trial": t,
        "success": ok,
        "lifted": ok,
        "held": ok,
        "failure": None if ok else failure,
        "plan_time": plan_time,
        "scale": 1.0,
        "fits_unscaled": True,
    }


def test_groups_and_summary():
    recs = [
        _rec("a", 0, 0, 0, True),
        _rec("a", 0, 0, 1, False, "slip on lift"),
        _rec("a", 0, 1, 0, True),
        _rec("b", 90, 0, 0, False, "empty close", 3.0),
    ]
    g = group_success(recs)
    assert g == {"a|yaw=0|elev=0": 0.5, "a|yaw=0|elev=1": 1.0, "b|yaw=90|elev=0": 0.0}
    one_elev = group_success([r for r in recs if r["elevation_index"] == 0])
    assert set(one_elev) == {"a|yaw=0", "b|yaw=90"}
    s = summarize(recs)
    assert s["success_rate"] == 0.5 and s["per_object"]["a"]["success_rate"] == pytest.approx(2 / 3)
    assert s["failures"] == {"success": 2, "slip on lift": 1, "empty close": 1}
    assert s["planning_time_s"]["mean"] == pytest.approx(1.5) and s["planning_time_s"]["max"] == 3.0
    # typed, and written as the same keys it reads by
    assert isinstance(s, EvalSummary) and s.success_rate == s["success_rate"]
    assert json.loads(dumps(s)) == s.to_dict() and list(s.to_dict()) == list(s)
    with pytest.raises(KeyError):
        s["no such statistic"]
    assert s["not_at_rest"] == {}
    recs[3]["settled_at_rest"] = False  # a trial whose object was still moving: counted and shown
    s = summarize(recs)
    assert s["not_at_rest"] == {"b": 1}
    from shapegrasp.reports.markdown import eval_markdown

    assert "1 trial started with the object still moving" in eval_markdown(s)


def test_broken_objects_are_skipped_and_reported(tmp_path):
    bad = tmp_path / "broken.obj"
    bad.write_text("v nan nan nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    s = run_eval(_cfg(objects=f"cube,{bad}", trials=1, yaws=(0.0,)), tmp_path / "out", planner=TopDownPlanner(), workers=1, progress=False)
    assert s["trials"] == 1 and set(s["per_object"]) == {"cube"}
    assert str(bad) in s["meta"]["skipped_objects"]
    assert "skipped" in (tmp_path / "out" / "summary.md").read_text()
    # nothing left to run is an error that says why, not an empty run
    with pytest.raises(ObjectError, match="none of the 1 objects can be loaded .*NaN"):
        run_eval(_cfg(objects=str(bad), trials=1, yaws=(0.0,)), tmp_path / "none", planner=TopDownPlanner(), workers=1, progress=False)


# --- cluttered tables --------------------------------------------------------------------------


def test_clutter_eval_writes_records_with_targets_and_resumes(tmp_path):
    from shapegrasp.pipelines.eval import clutter_scenes

    cfg = _cfg(
        objects="cube,lego,random_urdfs/601",
        scene="clutter",
        clutter=2,
        view="partial",
        trials=1,
        yaws=(0.0,),
        elevations=(50.0,),
    )
    scenes = clutter_scenes(cfg, ["cube", "lego", "random_urdfs/601"])
    assert len(scenes) == 2 and all(len(s) == 2 and len(set(s)) == 2 for s in scenes)  # the last one topped up
    s = run_eval(cfg, tmp_path, planner=TopDownPlanner(), workers=1, progress=False, save_plans=True)
    recs = read_records(tmp_path / "trials.jsonl")
    assert len(recs) == 4 and {(r["scene"], r["target"]) for r in recs} == {(0, 0), (0, 1), (1, 0), (1, 1)}
    # execute replays a saved clutter plan on the same table: the same outcome as in the run
    from shapegrasp.cli.main import main
    from shapegrasp.pipelines.eval import key_filename

    r0 = next(r for r in recs if r.get("grasp"))
    plan_file = tmp_path / "plans" / f"{key_filename(r0['key'])}.json"
    assert main(["execute", "--grasps", str(plan_file), "--out", str(tmp_path / "x.json")]) == 0
    replay = json.loads((tmp_path / "x.json").read_text())["results"][0]
    assert replay["success"] == r0["success"] and replay["failure"] == r0["failure"]
    for r in recs:
        assert r["object"] == r["scene_objects"][r["target"]]
        assert r["failure"] in (None, "collision with neighbour", "empty close", "slip on lift", "drop on shake", "collision on approach")
        assert len(r["target_point"]) == 3 and r["n_object_points"] > 0 and r["n_scene_object_points"] >= r["n_object_points"]
        assert "neighbour_shift" in r and "neighbour_moved" in r and "layout_seed" in r
    assert s["clutter"]["trials"] == 4 and s["clutter"]["scenes"] == 2
    assert "Cluttered tables" in (tmp_path / "summary.md").read_text()
    # the run identity holds the scene settings: a single-object rerun into the same folder is refused
    with pytest.raises(ConfigError, match="scene"):
        run_eval(
            _cfg(objects="cube,lego,random_urdfs/601", view="partial", trials=1, yaws=(0.0,), elevations=(50.0,)),
            tmp_path,
            planner=TopDownPlanner(),
            workers=1,
            progress=False,
        )
    # resumed: nothing repeated, identical records
    run_eval(cfg, tmp_path, planner=TopDownPlanner(), workers=1, progress=False)
    assert len(read_records(tmp_path / "trials.jsonl")) == 4


def test_clutter_settings_are_validated():
    with pytest.raises(ConfigError):
        _cfg(scene="clutter", clutter=7, view="partial")
    with pytest.raises(ConfigError):
        _cfg(scene="clutter", view="full")
    with pytest.raises(ConfigError):
        _cfg(scene="cluttered")
