"""`shapegrasp plan` on a cluttered table: --target, --mask/--label, --all, and their errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from shapegrasp.cli.main import main
from shapegrasp.io.clouds import write_cloud
from tests.io.clutter_scenes import VIEWPOINT, clutter_scene

BOXES = [((0.0, 0.0, 0.05), (0.06, 0.04, 0.10)), ((0.0, 0.14, 0.03), (0.05, 0.05, 0.06))]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("clutter")
    pts, labels = clutter_scene(BOXES)
    write_cloud(d / "scene.npy", pts)
    np.save(d / "labels.npy", labels + 1)  # 0: the table (background)
    return d


def _plan(files, tmp_path, capsys, *extra):
    argv = ["plan", "--cloud", str(files / "scene.npy"), "--table", "z0", "--viewpoint", *map(str, VIEWPOINT)]
    argv += ["--method", "antipodal", "--seed", "0", *extra]
    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def _tcp_box(data) -> int:
    """Which box the best grasp's TCP is nearest (centre distance)."""
    tcp = np.asarray(data["grasps"][0]["tcp"])
    return int(np.argmin([np.linalg.norm(tcp - np.asarray(c)) for c, _ in BOXES]))


@pytest.mark.parametrize("k", [0, 1])
def test_target_and_label_choose_the_object(files, tmp_path, capsys, k):
    c, s = BOXES[k]
    out = tmp_path / f"t{k}.json"
    rc, stdout, err = _plan(files, tmp_path, capsys, "--target", str(c[0]), str(c[1]), str(c[2] + s[2] / 2), "--out", str(out))
    assert rc == 0, err
    assert _tcp_box(json.loads(out.read_text())) == k
    out2 = tmp_path / f"l{k}.json"
    rc, stdout, err = _plan(files, tmp_path, capsys, "--mask", str(files / "labels.npy"), "--label", str(k + 1), "--out", str(out2))
    assert rc == 0, err
    assert _tcp_box(json.loads(out2.read_text())) == k


def test_all_writes_one_plan_per_object(files, tmp_path, capsys):
    out = tmp_path / "all"
    png = tmp_path / "all.png"
    rc, stdout, err = _plan(files, tmp_path, capsys, "--all", "--out", str(out), "--png", str(png))
    assert rc == 0, err
    index = json.loads((out / "objects.json").read_text())
    assert len(index["objects"]) == 2 and png.stat().st_size > 10_000
    boxes = sorted(_tcp_box(json.loads((out / o["file"]).read_text())) for o in index["objects"])
    assert boxes == [0, 1]


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--target", "0.25", "-0.25", "0.05"], "no object point within 5 cm"),
        (["--mask", "labels.npy"], "--mask needs --label"),
        (["--label", "1"], "--label needs --mask"),
        (["--mask", "labels.npy", "--label", "9"], "has label 9"),
        (["--target", "0", "0", "0", "--all"], "does not go with"),
        (["--mask", "short.npy", "--label", "1"], "labels for a cloud of"),
    ],
)
def test_bad_choices_fail_in_one_line(files, tmp_path, capsys, extra, message):
    np.save(files / "short.npy", np.ones(5, dtype=int))
    extra = [str(files / e) if e.endswith(".npy") else e for e in extra]
    rc, stdout, err = _plan(files, tmp_path, capsys, *extra, "--out", str(tmp_path / "x.json"))
    assert rc == 2 and message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
