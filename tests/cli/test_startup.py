"""Commands that need neither torch nor MuJoCo do not import them (they answer in a fraction of a
second instead of the 2-3 s those imports take). Checked by what is imported, not by the clock."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

HEAVY = ("torch", "mujoco", "trimesh", "scipy", "matplotlib")

PROBE = """
import json, sys
from shapegrasp.cli.main import main
try:
    rc = main({argv!r})
except SystemExit as e:
    rc = e.code
print(json.dumps({{"rc": rc, "heavy": sorted(m for m in {heavy!r} if m in sys.modules)}}), file=sys.stderr)
"""


def _probe(argv: list[str]) -> dict:
    code = PROBE.format(argv=argv, heavy=HEAVY)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=os.environ.copy(), timeout=600)
    return json.loads(out.stderr.strip().splitlines()[-1])


@pytest.mark.parametrize(
    "argv",
    [
        ["--help"],
        ["plan", "--gripper", "franka", "--cloud", "/no/such/scan.ply", "--out", "/tmp/x.json"],
        ["execute", "--grasps", "/no/such/grasps.json", "--object", "duck"],
    ],
    ids=["help", "plan-missing-file", "execute-missing-file"],
)
def test_light_commands_import_no_heavy_library(argv):
    r = _probe(argv)
    assert r["heavy"] == []
    assert r["rc"] != 0 or argv == ["--help"]


def test_grippers_list_reads_the_cached_summary(sim_gripper):
    franka = sim_gripper("franka")
    # the franka fixture has built (and cached) the gripper; listing it now needs no torch
    first = subprocess.run([sys.executable, "-m", "shapegrasp.cli.main", "grippers", "--json"], capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr
    r = _probe(["grippers", "--json"])
    assert r["rc"] == 0 and r["heavy"] == []
    rows = {row["name"]: row for row in json.loads(first.stdout)}
    assert rows["franka"]["max_opening_m"] == pytest.approx(franka.max_opening, abs=1e-4)
    assert rows["franka"]["preshapes"] == [p.name for p in franka.preshapes]
