"""``shapegrasp view``: what it opens, and its one-line errors."""

from __future__ import annotations

import argparse

from shapegrasp.cli.main import main
from shapegrasp.cli.view_cmd import build
from shapegrasp.io.clouds import write_cloud


def _args(**kw) -> argparse.Namespace:
    base = dict(target=None, cloud=None, units="m", top=10, energy_map=False, model=None, gripper=None, host="127.0.0.1", port=0)
    base.update(kw)
    return argparse.Namespace(**base)


def test_a_plan_opens_with_the_cloud_it_records(viser_server, bundled_plan, tmp_path):
    plan, pts = bundled_plan
    cloud = write_cloud(tmp_path / "scan.ply", pts)
    plan.stats.extra["input_file"] = str(cloud)
    path = plan.save(tmp_path / "grasps.json")
    view = build(viser_server, _args(target=str(path), top=3))
    assert len(view.grasps) == 3 and "cloud/object" in view.nodes and "cloud/table" in view.nodes
    cloud.unlink()  # the cloud is gone: the grasps alone
    view = build(viser_server, _args(target=str(path), top=2))
    assert len(view.grasps) == 2 and "cloud/object" not in view.nodes


def test_mistakes_are_one_line_errors(tmp_path, capsys):
    assert main(["view", str(tmp_path / "missing.json")]) == 2
    assert "not found" in capsys.readouterr().err
    (tmp_path / "bad.json").write_text("{not json")
    assert main(["view", str(tmp_path / "bad.json"), "--port", "0"]) == 2
    assert "cannot parse" in capsys.readouterr().err
    assert main(["view", "--port", "0"]) == 2
    assert "give a plan JSON" in capsys.readouterr().err
