"""``shapegrasp cloud show``: pictures and summaries for clouds and depth images; one-line errors."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from shapegrasp.cli.main import main
from shapegrasp.io.clouds import write_cloud
from shapegrasp.io.depth import PinholeIntrinsics, write_depth


def _png_ok(path) -> bool:
    return path.is_file() and path.stat().st_size > 1000 and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_show_a_table_scene(tmp_path, scene, capsys):
    pts, _ = scene()
    write_cloud(tmp_path / "scene.ply", pts * 1000, encoding="binary")  # millimetres
    rc = main(["cloud", "show", str(tmp_path / "scene.ply"), "--png", str(tmp_path / "out.png"), "--units", "mm"])
    out = capsys.readouterr().out
    assert rc == 0 and _png_ok(tmp_path / "out.png")
    assert f"input      {len(pts)} points" in out
    assert "table      found" in out and "narrowest" in out and "object R" in out


def test_show_with_table_none_and_z0(tmp_path, scene, capsys):
    pts, is_box = scene()
    write_cloud(tmp_path / "box.npy", pts[is_box])
    assert main(["cloud", "show", str(tmp_path / "box.npy"), "--png", str(tmp_path / "a.png"), "--table", "none"]) == 0
    assert "table      none" in capsys.readouterr().out
    write_cloud(tmp_path / "scene.xyz", pts)
    assert main(["cloud", "show", str(tmp_path / "scene.xyz"), "--png", str(tmp_path / "b.png"), "--table", "z0",
                 "--crop", "-0.1", "-0.1", "-0.1", "0.1", "0.1", "0.2"]) == 0  # fmt: skip
    assert _png_ok(tmp_path / "a.png") and _png_ok(tmp_path / "b.png")


def test_show_a_depth_image(tmp_path, capsys):
    # A camera 0.6 m above a table, looking straight down, with a 6 cm cube under it.
    cam = PinholeIntrinsics(fx=120.0, fy=120.0, cx=39.5, cy=29.5, width=80, height=60)
    depth = np.full((60, 80), 0.6)
    depth[22:38, 32:48] = 0.54
    depth[0, :] = 0.0
    write_depth(tmp_path / "d.png", depth)
    cam.to_json(tmp_path / "cam.json")
    rc = main(["cloud", "show", str(tmp_path / "d.png"), "--intrinsics", str(tmp_path / "cam.json"), "--png", str(tmp_path / "d_view.png")])
    out = capsys.readouterr().out
    assert rc == 0 and _png_ok(tmp_path / "d_view.png")
    assert f"input      {60 * 80 - 80} points" in out and "table      found" in out


def _run_error(argv, capsys) -> str:
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("shapegrasp: error: ") and err.count("\n") == 1 and "Traceback" not in err
    return err


@pytest.mark.parametrize("kind", ["missing", "malformed", "tiny", "mm", "png_without_intrinsics", "no_object"])
def test_bad_input_exits_2_with_one_line(tmp_path, scene, capsys, kind):
    png = str(tmp_path / "out.png")
    if kind == "missing":
        path = tmp_path / "nope.pcd"
    elif kind == "malformed":
        path = tmp_path / "bad.ply"
        path.write_text("ply\nformat ascii 1.0\nelement vertex 3\nend_header\n")
    elif kind == "tiny":
        path = write_cloud(tmp_path / "tiny.npy", np.zeros((5, 3)))
    elif kind == "mm":
        path = write_cloud(tmp_path / "mm.npy", scene()[0] * 1000)
    elif kind == "png_without_intrinsics":
        path = write_depth(tmp_path / "d.png", np.full((4, 4), 0.5))
    else:  # a bare table: nothing stands on it
        pts, is_box = scene()
        path = write_cloud(tmp_path / "table.npy", pts[~is_box])
    err = _run_error(["cloud", "show", str(path), "--png", png, "--table", "z0" if kind == "no_object" else "auto"], capsys)
    assert str(path) in err or kind == "no_object"
    if kind == "mm":
        assert "--units mm" in err
    if kind == "png_without_intrinsics":
        assert "--intrinsics" in err
    assert not (tmp_path / "out.png").exists()


def test_depth_size_mismatch_and_units_with_intrinsics(tmp_path, capsys):
    PinholeIntrinsics(fx=100.0, fy=100.0, cx=1.5, cy=1.5, width=4, height=4).to_json(tmp_path / "cam.json")
    write_depth(tmp_path / "d.npy", np.full((5, 4), 0.5))
    args = ["cloud", "show", str(tmp_path / "d.npy"), "--intrinsics", str(tmp_path / "cam.json"), "--png", str(tmp_path / "o.png")]
    assert "4x5" in _run_error(args, capsys)
    assert "depth_scale" in _run_error(args + ["--units", "mm"], capsys)


def test_entry_point_prints_no_traceback(tmp_path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.run(
        [sys.executable, "-m", "shapegrasp.cli.main", "cloud", "show", str(tmp_path / "x.ply"), "--png", str(tmp_path / "o.png")],
        capture_output=True, text=True, env=env, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [f"shapegrasp: error: {tmp_path / 'x.ply'}: no such file"]
