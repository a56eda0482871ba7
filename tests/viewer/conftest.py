"""A viser server per test, on a free port of this machine."""

from __future__ import annotations

import socket

import pytest


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def viser_server():
    from shapegrasp.viewer import open_server

    srv = open_server("127.0.0.1", free_port())
    yield srv
    srv.stop()


@pytest.fixture(scope="session")
def bundled_plan(sim_gripper):
    """An AS-ICP plan (a small config) of the bundled duck view and its cloud."""
    from shapegrasp.data.bundled import bundled_cloud
    from shapegrasp.io.prepare import prepare
    from shapegrasp.planners import plan

    pts, vp, _ = bundled_cloud()
    cfg = {"init": {"per_preshape": 10, "top_down": 3, "surface": 3}, "svgd_iterations": 6, "sgd_iterations": 10}
    return plan(prepare(pts, table="z0", viewpoint=vp), sim_gripper("franka"), method="as-icp", config=cfg, seed=0), pts
