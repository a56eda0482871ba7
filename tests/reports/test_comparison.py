"""The comparison report's measures: grasp diversity (Figure 5.6) and the KDE of Figure 5.5 in its
degenerate cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shapegrasp.reports.comparison import group_diversity, pose_diversity
from shapegrasp.reports.plots import _density


def _pose(x=0.0, y=0.0, z=0.0, axis=(0.0, 0.0, 1.0), angle=0.0) -> list[float]:
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    return [x, y, z, math.cos(angle / 2), *(math.sin(angle / 2) * a)]


def test_pose_diversity_definition():
    same = np.array([_pose(0.1, 0.2, 0.3, (1, 1, 0), 0.7)] * 4)
    assert pose_diversity(same) == pytest.approx((0.0, 0.0), abs=1e-12)
    # translation: the standard deviation of the positions (two points 2 cm apart: 1 cm)
    t, r = pose_diversity(np.array([_pose(0.0), _pose(0.02)]))
    assert t == pytest.approx(0.01) and r == pytest.approx(0.0, abs=1e-12)
    # rotation: 1 - |q.q'| at the same place; a half turn gives 1, q and -q are the same rotation
    half = np.array([_pose(angle=0.0), _pose(angle=math.pi)])
    assert pose_diversity(half) == pytest.approx((0.0, 1.0))
    flipped = np.array(half)
    flipped[1, 3:] *= -1
    assert pose_diversity(flipped)[1] == pytest.approx(1.0)
    quarter = np.array([_pose(angle=0.0), _pose(angle=math.pi / 2)])
    assert pose_diversity(quarter)[1] == pytest.approx(1 - math.cos(math.pi / 4))
    # the rotation term is weighted by closeness: exp(-d^2 / 2 l^2)
    apart = np.array([_pose(0.0, angle=0.0), _pose(0.04, angle=math.pi)])
    assert pose_diversity(apart, length=0.02)[1] == pytest.approx(math.exp(-2.0))
    # positions are TCPs: a half turn about the approach axis keeps a TCP on that axis in place
    flange = np.array([_pose(angle=0.0), _pose(angle=math.pi)])
    offs = np.array([[0.0, 0.0, 0.1], [0.0, 0.0, 0.1]])
    assert pose_diversity(flange, offs)[0] == pytest.approx(0.0, abs=1e-12)
    # ...while a half turn about x moves it by 20 cm (std 10 cm)
    fx = np.array([_pose(angle=0.0), _pose(axis=(1, 0, 0), angle=math.pi)])
    assert pose_diversity(fx, offs)[0] == pytest.approx(0.1)
    with pytest.raises(ValueError):
        pose_diversity(same[:1])


def test_group_diversity_separates_attempted_and_successful():
    def rec(t, x, ok, elev=0):
        return {
            "key": f"k{t}",
            "object": "cube",
            "yaw": 0.0,
            "elevation_index": elev,
            "trial": t,
            "success": ok,
            "grasp": {"pose": _pose(x), "preshape": "p"},
        }

    recs = [rec(0, 0.0, True), rec(1, 0.02, True), rec(2, 0.1, False), rec(3, 0.0, False, elev=1)]
    recs.append({"key": "k4", "object": "cube", "yaw": 0.0, "elevation_index": 0, "trial": 4, "success": False, "failure": "no grasp"})
    g = group_diversity(recs, {"p": np.zeros(3)})
    assert set(g) == {"cube|yaw=0|elev=0", "cube|yaw=0|elev=1"}
    a = g["cube|yaw=0|elev=0"]
    assert a["attempted"][2] == 3 and a["successful"][2] == 2
    assert a["successful"][0] == pytest.approx(0.01)
    assert g["cube|yaw=0|elev=1"] == {"attempted": None, "successful": None}


@pytest.mark.parametrize("rates", [[1.0], [0.0, 0.0, 0.0], [0.5] * 7, [0.0, 0.1, 0.5, 1.0]])
def test_kde_handles_degenerate_rates(rates):
    grid = np.linspace(-3.0, 4.0, 2801)  # wide: a density of proper mass
    d = _density(np.array(rates), grid)
    assert np.all(np.isfinite(d)) and np.all(d >= 0)
    assert (d[1:] + d[:-1]).sum() / 2 * (grid[1] - grid[0]) == pytest.approx(1.0, abs=1e-3)  # trapezoid rule
    assert grid[np.argmax(d)] == pytest.approx(np.median(rates), abs=0.3)
