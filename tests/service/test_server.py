"""The grasp server and its client: plans, status, limits, hostile requests, warm starts."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zmq

from shapegrasp.client import Client, ServerError
from shapegrasp.errors import ConfigError
from shapegrasp.io.depth import PinholeIntrinsics, cloud_from_depth
from shapegrasp.service.protocol import Limits, decode, encode
from shapegrasp.service.server import GraspServer
from tests.planners.conftest import box_scene

FAST = {"init": {"per_preshape": 10, "top_down": 3, "surface": 3}, "svgd_iterations": 6, "sgd_iterations": 10}


@pytest.fixture(scope="module")
def server(sim_gripper):
    sim_gripper("franka")  # built once for the session; the server's load is then a memo hit
    srv = GraspServer(port=0, limits=Limits(max_request_bytes=400_000, max_points=20_000)).start()
    yield srv
    srv.close()


@pytest.fixture(scope="module")
def box():
    return box_scene()


def _raw(server, frames, timeout_ms=20_000):
    """Send raw frames through a REQ socket and decode the reply header."""
    ctx = zmq.Context.instance()
    s = ctx.socket(zmq.REQ)
    s.setsockopt(zmq.LINGER, 0)
    s.connect(f"tcp://127.0.0.1:{server.port}")
    try:
        s.send_multipart(frames)
        assert s.poll(timeout_ms), "no reply"
        header, _ = decode(s.recv_multipart())
        return header
    finally:
        s.close(0)


def test_plan_status_and_malformed_requests(server, box):
    pts, cam = box
    with Client(f"localhost:{server.port}") as c:
        res = c.plan(pts, method="as-icp", config=FAST, table="z0", viewpoint=cam)
        assert res.grasps and res.plan_id and res.method == "as-icp"
        assert all(g.clearance >= 0 for g in res.grasps)
        st = c.status()
        assert st["served"] >= 1 and "franka" in st["grippers_loaded"] and st["kept_plans"] >= 1
        with pytest.raises(ServerError, match="only 3 points"):
            c.plan(np.zeros((3, 3)))
        with pytest.raises(ServerError, match="NaN or inf"):
            c.plan(np.r_[pts[:100], [[np.nan, 0.0, 0.0]]])
        with pytest.raises(ServerError, match="unknown method"):
            c.plan(pts, method="nope")
        with pytest.raises(ServerError, match="unknown option"):
            c.plan(pts, config={"bogus": 1})
        with pytest.raises(ServerError, match="only built-in grippers"):
            c.plan(pts, gripper="/etc/passwd")
        with pytest.raises(ServerError, match="unknown op"):
            c.request({"op": "shutdown"})
    bad = [
        [b"\xff\xfe not json"],
        [b"[1, 2]"],
        [json.dumps({"op": "plan", "arrays": [{"name": "points", "dtype": "|O", "shape": [2, 3]}]}).encode(), b"x" * 16],
        [json.dumps({"op": "plan", "arrays": [{"name": "points", "dtype": "<f4", "shape": [100, 3]}]}).encode(), b"\0" * 12],
        [json.dumps({"op": "plan", "arrays": []}).encode(), b"stray frame"],
        [json.dumps({"op": "plan", "v": 99}).encode()],
        [json.dumps({"op": "plan", "seed": -1, "arrays": []}).encode()],
    ]
    for frames in bad:
        reply = _raw(server, frames)
        assert reply["ok"] is False and reply["error"]["message"] and "\n" not in reply["error"]["message"]
    with Client(f"localhost:{server.port}") as c:
        assert c.status()["errors"] >= len(bad) + 6  # and it still answers


def test_requests_over_the_limits_are_refused(server):
    with Client(f"localhost:{server.port}") as c:
        with pytest.raises(ServerError, match="exceeds the server's limit"):
            c.plan(np.random.default_rng(0).random((40_000, 3)))  # 960 kB of float64 > 400 kB
        with pytest.raises(ServerError, match="limit of 20000 points"):
            c.plan(np.random.default_rng(0).random((25_000, 3)).astype(np.float32))  # 300 kB, 25 000 points > 20 000
        with pytest.raises(ServerError, match="candidates"):
            c.plan(np.random.default_rng(0).random((500, 3)), config={"init": {"per_preshape": 5000}})
        assert c.status()["errors"] >= 3  # refused, and still serving


def test_server_survives_a_client_that_disconnects_mid_request(server, box):
    pts, cam = box
    before = server.counts["requests"]
    ctx = zmq.Context.instance()
    s = ctx.socket(zmq.REQ)
    s.setsockopt(zmq.LINGER, 0)
    s.connect(f"tcp://127.0.0.1:{server.port}")
    s.send_multipart(encode({"op": "plan", "config": FAST, "prepare": {"table": "z0"}}, {"points": pts}))
    s.close(0)  # gone before the reply
    with Client(f"localhost:{server.port}") as c:
        st = c.status()
    assert st["requests"] >= before + 1


def test_warm_start_over_the_server(server, box):
    pts, cam = box
    with Client(f"localhost:{server.port}") as c:
        first = c.plan(pts, config=FAST, table="z0", viewpoint=cam)
        again = c.plan(pts, config=FAST, table="z0", viewpoint=cam, warm_start=first, seed=1)
        assert again.stats["warm_start"]["used"] and again.plan_id != first.plan_id
        assert again.best.score >= first.best.score - 1e-3
        with pytest.raises(ServerError, match="no kept plan"):
            c.plan(pts, warm_start="0123456789abcdef")


def test_depth_image_requests_match_their_cloud(server):
    K = PinholeIntrinsics(fx=120.0, fy=120.0, cx=39.5, cy=29.5, width=80, height=60, depth_scale=0.001)
    v, u = np.mgrid[0:60, 0:80]
    depth = np.full((60, 80), 0.5)
    depth[(np.abs(u - 40) < 6) & (np.abs(v - 30) < 5)] = 0.44  # the 4 x 3 cm top of a block 6 cm high, seen from above
    raw = np.round(depth / 0.001).astype(np.uint16)
    with Client(f"localhost:{server.port}") as c:
        opts = {"method": "sgd-icp", "config": {"iterations": 15, "init": {"per_preshape": 6, "top_down": 3, "surface": 0}}}
        a = c.plan(depth=raw, intrinsics=K, table="auto", check_fit=False, **opts)
        b = c.plan(cloud_from_depth(raw * 0.001, K), viewpoint=K.viewpoint, table="auto", check_fit=False, **opts)
    assert len(a.grasps) == len(b.grasps) > 0
    assert np.allclose([g.pose for g in a.grasps], [g.pose for g in b.grasps])


def test_token_is_required_when_set_and_beyond_localhost(box):
    with pytest.raises(ConfigError, match="needs a shared token"):
        GraspServer(host="0.0.0.0", port=0)
    with GraspServer(port=0, token="s3cret").start() as srv:
        with Client(f"localhost:{srv.port}", token="") as c, pytest.raises(ServerError, match="token"):
            c.status()
        with Client(f"localhost:{srv.port}", token="s3cret") as c:
            assert c.status()["token_required"] is True


def test_client_without_a_server_times_out_with_a_clear_error():
    with Client("localhost:1", timeout=0.3) as c, pytest.raises(ServerError, match="no reply"):
        c.status()


def test_the_client_imports_neither_torch_nor_mujoco():
    code = "import sys, shapegrasp.client; print(sorted(m for m in ('torch', 'mujoco', 'trimesh') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]"


def test_serve_cli_refuses_to_listen_beyond_localhost_without_a_token(tmp_path):
    from shapegrasp.cli.main import main

    assert main(["serve", "--host", "0.0.0.0", "--token", "", "--port", "0"]) == 2


def test_files_on_the_server_are_refused_unless_allowed(server, box):
    pts, _ = box
    with Client(f"localhost:{server.port}") as c:
        with pytest.raises(ServerError, match="--allow-files"):
            c.plan(pts, method="hybrid", config={"model": "/tmp/some/model"})
        with pytest.raises(ServerError, match="--allow-files"):
            c.plan(pts, gripper="my_hand.yaml")


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
def test_serve_command_answers_and_stops_on_interrupt(tmp_path, signame):
    """Ctrl-C and SIGTERM stop the server cleanly, also when it inherits an ignored SIGINT (a
    server started in the background by a shell)."""
    import os
    import signal
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "shapegrasp.cli.main", "serve", "--port", str(port), "--preload", ""],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    try:
        assert "listening on tcp://127.0.0.1:" in proc.stdout.readline()
        with Client(f"localhost:{port}", timeout=30) as c:
            st = c.status()
        assert st["grippers_loaded"] == [] and st["requests"] == 1
        proc.send_signal(getattr(signal, signame))
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0 and "stopped after 1 requests" in out
    finally:
        if proc.poll() is None:
            proc.kill()


def test_a_target_point_picks_the_object_over_the_server(server):
    from tests.io.clutter_scenes import VIEWPOINT, clutter_scene

    boxes = [((0.0, 0.0, 0.05), (0.06, 0.04, 0.10)), ((0.0, 0.14, 0.03), (0.05, 0.05, 0.06))]
    pts, _ = clutter_scene(boxes, n_table=6000)
    with Client(f"localhost:{server.port}") as c:
        for k, (centre, size) in enumerate(boxes):
            target = np.asarray(centre) + [0.0, 0.0, size[2] / 2]
            res = c.plan(pts, method="antipodal", table="z0", viewpoint=VIEWPOINT, target=target)
            tcp = res.grasps[0].tcp
            assert int(np.argmin([np.linalg.norm(tcp - np.asarray(c0)) for c0, _ in boxes])) == k
        with pytest.raises(ServerError, match="no object point within 5 cm"):
            c.plan(pts, method="antipodal", table="z0", viewpoint=VIEWPOINT, target=[0.25, -0.25, 0.05])
