"""Refining given grasps (thesis Table 4.2, "AnyGrasp + Ours"): never colliding, never worse."""

from __future__ import annotations

import numpy as np
import pytest

from shapegrasp.errors import ConfigError
from shapegrasp.planners import plan
from shapegrasp.planners.result import Grasp

FAST = {"sgd_iterations": 15}


@pytest.fixture(scope="module")
def seeds(sim_gripper, box_input):
    return plan(box_input, sim_gripper("franka"), method="antipodal", seed=0)


def test_refined_grasps_are_free_and_never_worse_than_they_started(sim_gripper, box_input, seeds):
    # a given grasp that drives the hand into the box: moved to the box's centre
    bad = Grasp(**{**seeds.grasps[0].__dict__})
    c = box_input.to_cloud(box_input.object_points).mean(0)
    bad.pose = np.r_[c + (bad.pose[:3] - bad.tcp), bad.pose[3:]]
    given = [*seeds.grasps[:12], bad]
    res = plan(box_input, sim_gripper("franka"), method="as-icp", config=FAST, seed=0, refine=given)
    info = res.stats["refine"]
    assert info["seeds"] == 13 and info["improved"] >= 1
    assert info["improved"] + info["kept_as_given"] + info["dropped_colliding"] == 13
    start = info["start_matching_error"]
    assert res.grasps
    for g in res.grasps:
        assert g.clearance >= 0
        assert g.matching_error <= start[g.particle] + 1e-12  # never worse than the grasp it came from
    # refining lowers the matching error of the set on the whole
    refined = {g.particle: g.matching_error for g in res.grasps}
    assert np.mean(list(refined.values())) < np.mean([start[i] for i in refined])


def test_refine_through_the_command_line(tmp_path, seeds):
    from shapegrasp.cli.main import main
    from shapegrasp.io.clouds import write_cloud
    from shapegrasp.planners.result import PlanResult
    from tests.planners.conftest import box_scene

    pts, cam = box_scene()
    write_cloud(tmp_path / "box.ply", pts)
    seeds.save(tmp_path / "seeds.json")
    rc = main(["plan", "--cloud", str(tmp_path / "box.ply"), "--table", "z0", "--viewpoint", *map(str, cam), "--method", "sgd-icp",
               "--refine", str(tmp_path / "seeds.json"), "--out", str(tmp_path / "refined.json")])  # fmt: skip
    assert rc == 0
    out = PlanResult.load(tmp_path / "refined.json")
    assert out.grasps and out.stats["refine"]["seeds"] == len(seeds.grasps)
    assert (
        main(["plan", "--cloud", str(tmp_path / "box.ply"), "--refine", str(tmp_path / "none.json"), "--out", str(tmp_path / "x.json")])
        == 2
    )


def test_refine_mistakes_are_config_errors(sim_gripper, box_input, seeds):
    with pytest.raises(ConfigError, match="done by sgd-icp and as-icp"):
        plan(box_input, sim_gripper("franka"), method="antipodal", refine=seeds)
    with pytest.raises(ConfigError, match="franka gripper, not kg3"):
        plan(box_input, sim_gripper("kg3"), method="sgd-icp", refine=seeds)
    with pytest.raises(ConfigError, match="no grasps"):
        plan(box_input, sim_gripper("franka"), method="sgd-icp", refine=[])


def test_the_refined_method_plans_with_its_source_then_refines_the_best_seeds(sim_gripper):
    from shapegrasp.io.prepare import prepare
    from shapegrasp.planners.config import config_from_dict
    from tests.planners.conftest import box_scene

    pts, _ = box_scene(partial=False)
    inp = prepare(pts, table="z0")
    g = sim_gripper("franka")
    source = plan(inp, g, method="antipodal", seed=0)
    res = plan(inp, g, method="refined", config={"seeds": 6, "refiner_config": FAST}, seed=0)
    assert res.method == "refined" and res.stats["source"] == {"method": "antipodal", "returned": len(source.grasps), "seeds": 6}
    info = res.stats["refine"]
    assert info["seeds"] == 6 and 1 <= len(res.grasps) <= 6 and info["improved"] >= 1
    start = [source.grasps[i].matching_error for i in range(6)]
    for gr in res.grasps:
        assert gr.clearance >= 0 and gr.matching_error <= start[gr.particle] + 1e-6
    assert res.timing["total"] >= res.timing["source_optimise"] > 0
    # the recorded config is the effective one, every default of source and refiner included
    assert res.config["source_config"] == config_from_dict("refined", {}).source_config
    assert res.config["refiner_config"]["sgd_iterations"] == 15 and "svgd_iterations" in res.config["refiner_config"]
    assert config_from_dict("refined", res.config) == config_from_dict("refined", {"seeds": 6, "refiner_config": FAST})
    for bad in ({"source": "refined"}, {"source": "nope"}, {"refiner": "antipodal"}, {"seeds": 0}, {"source_config": {"nope": 1}}):
        with pytest.raises(ConfigError):
            config_from_dict("refined", bad)
