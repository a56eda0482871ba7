"""Planner options a gripper description carries for its hand (its `planner` section): laid under
what a planner config sets, recorded by the runs that plan with them, and checked like any other
option."""

from __future__ import annotations

from pathlib import Path

import pytest

import shapegrasp.grippers as grippers_pkg
from shapegrasp.errors import ConfigError, GripperError
from shapegrasp.grippers.description import load_description
from shapegrasp.planners.config import ASICPConfig
from shapegrasp.planners.registry import REGISTRY

ASSETS = Path(grippers_pkg.__file__).parent / "assets"


def test_the_barretts_hybrid_clips_its_sgd_steps_unless_the_config_says_otherwise():
    """The Barrett's hybrid slipped less with SGD-ICP's 2 cm / 15° steps (household-val 162 -> 184 of
    256 views); the Franka's did not gain, so only the Barrett's description sets them."""
    hybrid, as_icp = REGISTRY.get("hybrid"), REGISTRY.get("as-icp")
    barrett = load_description("barrett")
    assert barrett.planner == {"hybrid": {"max_step": 0.02}}
    assert hybrid.config(None, barrett).max_step == 0.02
    assert hybrid.config({"energy_weight": 0.5}, barrett).max_step == 0.02  # other options keep it
    assert hybrid.config({"max_step": None}, barrett).max_step is None  # the config wins
    assert hybrid.config({"max_step": 0.01}, barrett).max_step == 0.01
    assert as_icp.config(None, barrett).max_step is None  # another method's options stay its own
    for name in ("franka", "kg3"):
        assert hybrid.config(None, load_description(name)).max_step is None
    given = hybrid.config_class(max_step=None)
    assert hybrid.config(given, barrett) is given  # an instance is used as is


def test_runs_record_the_options_they_plan_with():
    from shapegrasp.pipelines.clear import ClearConfig
    from shapegrasp.pipelines.eval import EvalConfig

    ev = EvalConfig(gripper="barrett", method="hybrid", objects="household-val")
    assert ev.planner.max_step == 0.02 and ev.identity()["planner"]["max_step"] == 0.02
    assert EvalConfig(gripper="barrett", method="hybrid", planner={"max_step": None}).planner.max_step is None
    assert EvalConfig(gripper="franka", method="hybrid").identity()["planner"]["max_step"] is None
    assert ClearConfig(gripper="barrett", method="hybrid").planner.max_step == 0.02


def _franka_with(tmp_path: Path, block: str) -> Path:
    text = (ASSETS / "franka.yaml").read_text()
    path = tmp_path / "franka_options.yaml"
    path.write_text(text + "\n" + block + "\n")
    return path


def test_plan_applies_the_description_options(tmp_path, box_input):
    """The same hand (its cached data is shared: the options change none of it) with AS-ICP steps
    clipped to 1 cm in its description: plan() runs with them and says so."""
    from shapegrasp.grippers import load_gripper
    from shapegrasp.planners import plan

    franka = load_gripper("franka")  # loaded first: the process's memo must not hand its description back
    g = load_gripper(_franka_with(tmp_path, "planner: {as-icp: {max_step: 0.01, svgd_iterations: 2}}"))
    assert g.description.cache_key() == franka.description.cache_key() and g is not franka
    assert g.description.planner == {"as-icp": {"max_step": 0.01, "svgd_iterations": 2}} and franka.description.planner == {}
    assert load_gripper("franka") is franka
    r = plan(box_input, g, method="as-icp", config={"sgd_iterations": 3}, seed=0)
    assert r.config["max_step"] == 0.01 and r.config["svgd_iterations"] == 2 and r.config["sgd_iterations"] == 3
    r = plan(box_input, g, method="as-icp", config=ASICPConfig(svgd_iterations=2, sgd_iterations=3), seed=0)
    assert r.config["max_step"] is None


def test_malformed_planner_options_get_a_one_line_error(tmp_path):
    with pytest.raises(GripperError, match="planner must map planner methods"):
        load_description(_franka_with(tmp_path, "planner: {hybrid: 0.02}"))
    typo = load_description(_franka_with(tmp_path, "planner: {hybird: {max_step: 0.02}}"))
    with pytest.raises(ConfigError, match=r"unknown method\(s\) \['hybird'\]"):
        REGISTRY.get("as-icp").config(None, typo)
    wrong = load_description(_franka_with(tmp_path, "planner: {hybrid: {max_stp: 0.02}}"))
    with pytest.raises(ConfigError, match=r"gripper 'franka'.*unknown option\(s\) \['max_stp'\]"):
        REGISTRY.get("hybrid").config(None, wrong)
    bad = load_description(_franka_with(tmp_path, "planner: {hybrid: {max_step: -1}}"))
    with pytest.raises(ConfigError, match="max_step must be positive"):
        REGISTRY.get("hybrid").config(None, bad)


def test_a_config_file_is_laid_over_the_gripper_options(tmp_path):
    """What `--planner-config` / `plan --config` read is a mapping, so the CLI's runs keep the
    hand's options that the file does not set."""
    from shapegrasp.pipelines.eval import EvalConfig
    from shapegrasp.planners.config import load_config, read_config

    f = tmp_path / "hybrid.yaml"
    f.write_text("energy_weight: 0.5\n")
    data = read_config("hybrid", str(f))
    assert data == {"energy_weight": 0.5}
    cfg = EvalConfig(gripper="barrett", method="hybrid", planner=data).planner
    assert cfg.energy_weight == 0.5 and cfg.max_step == 0.02
    assert load_config("hybrid", str(f)).max_step is None  # the instance: class defaults only
    f.write_text("hybrid: {energy_wieght: 0.5}\n")
    with pytest.raises(ConfigError, match=r"unknown option\(s\) \['energy_wieght'\]"):
        read_config("hybrid", str(f))
