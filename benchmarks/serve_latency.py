"""The grasp server: round-trip latency over real views, and a soak test.

    python benchmarks/serve_latency.py [--views 50] [--soak 1000] [--threads 2] [--out runs/serve.json]

A ``shapegrasp serve`` process (torch threads ``--threads``) on localhost. Views: the harness's
depth views (45° elevation, objects as they are) of the first ``--views`` household-val objects.

1. Round trip: one AS-ICP request per view through :class:`shapegrasp.client.Client` (after one
   warm-up request), p50/p90 of the wall time the client waited, beside the server's own plan time.
2. Soak: ``--soak`` requests as a robot program would send them (per view a plan from scratch
   then four warm-start updates), every tenth one malformed (bad JSON, a forbidden dtype, a byte
   count that does not match, NaN points, an unknown method, a config over the budget, an unknown
   warm-start id, a wrong protocol version, a path as gripper, a missing array). Checks that every
   malformed request got an error reply and every good one a plan, that the server never went
   away, and reports its resident memory after the first tenth and at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def _views(n: int):
    from shapegrasp.data.household import household_names
    from shapegrasp.grippers import load_gripper
    from shapegrasp.pipelines.eval import prepare_object
    from shapegrasp.sim.camera import CameraConfig, render_depth
    from shapegrasp.sim.scene import Scene

    g = load_gripper("franka")
    out = []
    for i, name in enumerate(household_names("household-val")[:n]):
        obj, _, _ = prepare_object(name, g, rescale=False)
        sc = Scene(obj, g)
        sc.reset(0.0)
        v = render_depth(sc, CameraConfig(elevation=45.0), seed=i)
        out.append((name, v.points.astype(np.float32), v.camera_position, int((v.labels == 1).sum())))
    return out


def _malformed(k: int, points: np.ndarray):
    """Raw frames of the k-th kind of malformed request."""
    from shapegrasp.service.protocol import encode

    kinds = [
        lambda: [b"{not json"],
        lambda: [json.dumps({"op": "plan", "arrays": [{"name": "points", "dtype": "|O", "shape": [4, 3]}]}).encode(), b"\0" * 48],
        lambda: [json.dumps({"op": "plan", "arrays": [{"name": "points", "dtype": "<f4", "shape": [1000, 3]}]}).encode(), b"\0" * 99],
        lambda: encode({"op": "plan"}, {"points": np.full((500, 3), np.nan, dtype=np.float32)}),
        lambda: encode({"op": "plan", "method": "teleport"}, {"points": points}),
        lambda: encode({"op": "plan", "config": {"init": {"per_preshape": 100000}}}, {"points": points}),
        lambda: encode({"op": "plan", "warm_start": "feedfacefeedface"}, {"points": points}),
        lambda: [json.dumps({"op": "plan", "v": 7}).encode()],
        lambda: encode({"op": "plan", "gripper": "../../etc/passwd"}, {"points": points}),
        lambda: [json.dumps({"op": "plan", "arrays": []}).encode()],
    ]
    return kinds[k % len(kinds)]()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=50)
    ap.add_argument("--soak", type=int, default=1000)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default="runs/serve.json")
    args = ap.parse_args(argv)

    import zmq
    from tqdm import tqdm

    from shapegrasp.client import Client, ServerError
    from shapegrasp.service.protocol import decode

    views = _views(args.views)
    port = _free_port()
    exe = [sys.executable, "-m", "shapegrasp.cli.main", "serve", "--port", str(port), "--threads", str(args.threads)]
    proc = subprocess.Popen(exe, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env={**os.environ})
    try:
        assert "listening" in proc.stdout.readline()
        client = Client(f"localhost:{port}", timeout=120)
        name, pts, cam, _ = views[0]
        client.plan(pts, table="z0", viewpoint=cam, check_fit=False)  # warm-up
        rt, server_t = [], []
        for _name, pts, cam, _ in tqdm(views, desc="round trips", unit="view"):
            t0 = time.perf_counter()
            try:
                res = client.plan(pts, table="z0", viewpoint=cam)
            except ServerError:  # an object nothing fits: the refusal's round trip counts too
                res = None
            rt.append(time.perf_counter() - t0)
            if res is not None:
                server_t.append(res.timing["total"] + res.timing.get("prepare", 0.0))
        npts = [v[3] for v in views]

        ctx = zmq.Context.instance()
        raw = ctx.socket(zmq.REQ)
        raw.setsockopt(zmq.LINGER, 0)
        raw.connect(f"tcp://127.0.0.1:{port}")
        bad_ok = good_ok = 0
        bad_n = good_n = 0
        rss_early = None
        prev = None
        bar = tqdm(range(args.soak), desc="soak", unit="req")
        for i in bar:
            name, pts, cam, _ = views[(i // 5) % len(views)]
            if i % 10 == 9:
                bad_n += 1
                raw.send_multipart(_malformed(i // 10, pts))
                if not raw.poll(120_000):
                    raise SystemExit(f"request {i}: no reply, the server is gone")
                header, _ = decode(raw.recv_multipart())
                bad_ok += header.get("ok") is False and bool(header.get("error", {}).get("message"))
            else:
                good_n += 1
                try:
                    warm = prev if (i % 5 != 0 and prev is not None) else None
                    prev = client.plan(pts, table="z0", viewpoint=cam, check_fit=False, warm_start=warm)
                    good_ok += 1
                except ServerError as e:
                    prev = None
                    bar.write(f"request {i}: {e}")
            if proc.poll() is not None:
                raise SystemExit(f"the server exited with {proc.returncode} at request {i}")
            if i == args.soak // 10:
                rss_early = _rss_mb(proc.pid)
        if rss_early is None:
            rss_early = _rss_mb(proc.pid)
        rss_end = _rss_mb(proc.pid)
        status = client.status()
        client.close()
        raw.close(0)
    finally:
        proc.terminate()
        proc.wait(timeout=30)

    out = {
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "threads": args.threads},
        "views": len(views),
        "object_points": {"min": int(min(npts)), "median": float(np.median(npts)), "max": int(max(npts))},
        "round_trip_s": {"p50": float(np.percentile(rt, 50)), "p90": float(np.percentile(rt, 90))},
        "server_plan_s": {"p50": float(np.percentile(server_t, 50)), "p90": float(np.percentile(server_t, 90))},
        "soak": {
            "requests": args.soak,
            "malformed": bad_n,
            "malformed_answered_with_error": bad_ok,
            "good": good_n,
            "good_answered_with_plan": good_ok,
            "rss_mb_after_first_tenth": rss_early,
            "rss_mb_end": rss_end,
            "server_status": status,
        },
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    r, s = out["round_trip_s"], out["server_plan_s"]
    print(
        f"{len(views)} household-val views ({out['object_points']['min']}-{out['object_points']['max']} object points in the view, "
        f"median {out['object_points']['median']:.0f}); AS-ICP round trip p50 {r['p50']:.3f} s, p90 {r['p90']:.3f} s "
        f"(server's prepare + plan p50 {s['p50']:.3f} s, p90 {s['p90']:.3f} s)"
    )
    so = out["soak"]
    growth = 100.0 * (so["rss_mb_end"] - so["rss_mb_after_first_tenth"]) / so["rss_mb_after_first_tenth"]
    print(
        f"soak: {so['requests']} requests, {so['malformed_answered_with_error']}/{so['malformed']} malformed answered with an error, "
        f"{so['good_answered_with_plan']}/{so['good']} good ones with a plan; RSS {so['rss_mb_after_first_tenth']:.0f} MB after the "
        f"first tenth, {so['rss_mb_end']:.0f} MB at the end ({growth:+.1f} %); wrote {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
