"""`shapegrasp plan` end to end, and every bad input failing cleanly through it."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from shapegrasp.cli.main import main
from shapegrasp.io.clouds import write_cloud
from tests.planners.conftest import box_scene


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    pts, _ = box_scene()
    path = tmp_path_factory.mktemp("cloud") / "box.ply"
    write_cloud(path, pts)
    return path


def run(argv, capsys):
    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_plan_writes_ranked_grasps_and_a_picture(scene_file, tmp_path, capsys):
    out = tmp_path / "grasps.json"
    png = tmp_path / "grasps.png"
    rc, stdout, err = run(
        [
            "plan",
            "--gripper",
            "franka",
            "--cloud",
            str(scene_file),
            "--table",
            "z0",
            "--method",
            "sgd-icp",
            "--seed",
            "1",
            "--out",
            str(out),
            "--png",
            str(png),
        ],
        capsys,
    )
    assert rc == 0, err
    data = json.loads(out.read_text())
    assert data["schema"] == "shapegrasp.plan" and data["method"] == "sgd-icp"
    assert len(data["grasps"]) > 0
    scores = [g["score"] for g in data["grasps"]]
    assert scores == sorted(scores, reverse=True)
    assert data["config"]["iterations"] == 50 and "total" in data["timing"]
    assert png.stat().st_size > 10_000
    assert "collision-free grasp" in stdout


def test_config_file_overrides_options(scene_file, tmp_path, capsys):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("svgd_iterations: 5\nsgd_iterations: 5\ninit: {per_preshape: 6, top_down: 2}\n")
    out = tmp_path / "g.json"
    rc, _, err = run(["plan", "--cloud", str(scene_file), "--table", "z0", "--config", str(cfg), "--out", str(out)], capsys)
    assert rc == 0, err
    data = json.loads(out.read_text())
    assert data["config"]["svgd_iterations"] == 5 and data["stats"]["particles"] == 60


def _bad_files(tmp):
    rng = np.random.default_rng(0)
    files = {}
    files["empty"] = tmp / "empty.xyz"
    files["empty"].write_text("")
    files["tiny"] = tmp / "tiny.npy"
    np.save(files["tiny"], rng.normal(size=(31, 3)) * 0.05)
    nan = rng.normal(size=(500, 3)) * 0.05
    nan[3] = np.nan
    files["nan"] = tmp / "nan.npy"
    np.save(files["nan"], nan)
    inf = rng.normal(size=(500, 3)) * 0.05
    inf[7, 1] = np.inf
    files["inf"] = tmp / "inf.npy"
    np.save(files["inf"], inf)
    mm, _ = box_scene()
    files["mm"] = tmp / "mm.npy"
    np.save(files["mm"], mm * 1000.0)
    files["malformed_ply"] = tmp / "bad.ply"
    files["malformed_ply"].write_text("ply\nformat ascii 1.0\nelement vertex 10\nproperty float x\nend_header\n1 2\n")
    files["malformed_pcd"] = tmp / "bad.pcd"
    files["malformed_pcd"].write_text("VERSION .7\nFIELDS x y\nDATA ascii\n")
    files["unknown_ext"] = tmp / "cloud.abc"
    files["unknown_ext"].write_text("1 2 3\n")
    files["missing"] = tmp / "nope.ply"
    return files


@pytest.mark.parametrize(
    "case, message",
    [
        ("empty", "empty"),
        ("tiny", "31 points"),
        ("nan", "NaN"),
        ("inf", "inf"),
        ("mm", "--units mm"),
        ("malformed_ply", "bad.ply"),
        ("malformed_pcd", "bad.pcd"),
        ("unknown_ext", "cloud.abc"),
        ("missing", "nope.ply"),
    ],
)
def test_bad_clouds_fail_with_one_line_and_exit_2(tmp_path, capsys, case, message):
    f = _bad_files(tmp_path)[case]
    rc, _, err = run(["plan", "--cloud", str(f), "--out", str(tmp_path / "g.json")], capsys)
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("shapegrasp: error:"), err
    assert message.lower() in err.lower()
    assert not (tmp_path / "g.json").exists()


def test_bad_arguments_fail_cleanly(scene_file, tmp_path, capsys):
    for argv, message in [
        (["--gripper", "robotiq"], "unknown gripper"),
        (["--method", "magic"], "unknown method"),
        (["--device", "cuda:7"] if not _cuda() else ["--device", "tpu"], "device"),
        (["--table", "maybe"], "--table"),
    ]:
        rc, _, err = run(["plan", "--cloud", str(scene_file), "--out", str(tmp_path / "g.json"), *argv], capsys)
        assert rc == 2 and message in err and err.count("\n") == 1, (argv, err)


def _cuda():
    import torch

    return torch.cuda.is_available()


def test_a_million_point_cloud_plans_within_the_memory_target(tmp_path):
    """Downsampled on the way in, voxel size reported, peak RSS under 1 GB (SPEC/issue target)."""
    pts, _ = box_scene()
    rng = np.random.default_rng(0)
    big = pts[rng.integers(0, len(pts), 1_000_000)] + rng.normal(scale=0.0005, size=(1_000_000, 3))
    src = tmp_path / "big.npy"
    np.save(src, big)
    out = tmp_path / "g.json"
    code = textwrap.dedent(
        f"""
        import resource, sys
        from shapegrasp.cli.main import main
        rc = main(["plan", "--cloud", {str(src)!r}, "--table", "z0", "--method", "as-icp", "--out", {str(out)!r}])
        print(rc, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
        """
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    rc, rss_kb = proc.stdout.strip().splitlines()[-1].split()
    assert rc == "0"
    assert int(rss_kb) < 1024 * 1024, f"peak RSS {int(rss_kb) / 1024:.0f} MB"
    data = json.loads(out.read_text())
    assert data["stats"]["input_points"] == 1_000_000
    assert data["stats"]["voxel"] == pytest.approx(0.005)
    assert data["grasps"]
