"""The README's main job: `shapegrasp demo` plans, executes and reports on bundled data."""

import json

from shapegrasp.cli.main import main


def test_demo_plans_executes_and_writes_a_report_with_pictures(tmp_path, capsys):
    rc = main(["demo", "--out", str(tmp_path), "--execute", "2", "--method", "sgd-icp"])
    assert rc == 0, capsys.readouterr().err
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["object"] == "duck" and report["executed"] == 2
    assert report["grasps_planned"] > 0
    assert {"lifted", "held", "survived_shake", "failure"} <= set(report["trials"][0])
    assert "![grasps](grasps.png)" in (tmp_path / "report.md").read_text()
    for png in ("grasps.png", "outcomes.png"):
        assert (tmp_path / png).stat().st_size > 5_000
    assert (tmp_path / "grasps.json").is_file()
