"""Online re-planning: warm starts from the previous plan against planning from scratch.

    python benchmarks/warm_start.py [--objects 30] [--threads 2] [--out runs/warm_start.json]

For each household-val object (Franka, objects as they are, settled at yaw 0): a depth view from
the harness camera (45° elevation) and an AS-ICP plan from scratch. Then the object is pushed
over the table — slid by 1, 2 or 3 cm in a random direction and turned by 5, 10 or 20° (and once
not moved at all) — and seen again by the same, fixed camera. On that second view AS-ICP plans
from scratch and from the first plan's particles (``warm_start``), each top-1 grasp is executed
in the harness from the moved object, and both are timed (the plan call alone, in this process,
after a warm-up; each warm update ``--repeat`` times and the median kept, as elsewhere in
BENCHMARKS.md, a plan from scratch once). Reports top-1 success and p50/p90 latency per motion.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

MOTIONS = ((0.0, 0.0), (0.01, 5.0), (0.02, 10.0), (0.03, 20.0))  # (slide m, turn deg)


def _pct(v: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(v), q)) if v else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", type=int, default=30, help="first N household-val objects (default 30)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--particles", type=int, default=None, help="warm.particles (default: the config's)")
    ap.add_argument("--sgd-iterations", type=int, default=None, help="warm.sgd_iterations (default: the config's)")
    ap.add_argument("--max-grasps", type=int, default=None, help="warm.max_grasps (default: the config's)")
    ap.add_argument(
        "--keep-previous", default=None, action=argparse.BooleanOptionalAction, help="warm.keep_previous (default: the config's)"
    )
    ap.add_argument("--roll-candidates", type=int, default=None, help="warm.roll_candidates (default: the config's)")
    ap.add_argument(
        "--repeat",
        type=int,
        default=3,
        help="time each warm update this many times and keep the median (default 3; the plan is the first call's)",
    )
    ap.add_argument("--out", default="runs/warm_start.json")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)

    from tqdm import tqdm

    from shapegrasp.data.household import household_names
    from shapegrasp.errors import ShapegraspError
    from shapegrasp.grippers import load_gripper
    from shapegrasp.io.prepare import prepare
    from shapegrasp.pipelines.eval import prepare_object
    from shapegrasp.planners import plan
    from shapegrasp.sim.camera import CameraConfig, render_depth
    from shapegrasp.sim.scene import Scene
    from shapegrasp.sim.trial import run_trial

    gripper = load_gripper("franka")
    chosen = (
        ("particles", args.particles),
        ("sgd_iterations", args.sgd_iterations),
        ("max_grasps", args.max_grasps),
        ("keep_previous", args.keep_previous),
        ("roll_candidates", args.roll_candidates),
    )
    warm_cfg = {k: v for k, v in chosen if v is not None}
    config = {"warm": warm_cfg} if warm_cfg else None
    cam = CameraConfig(elevation=45.0)
    names = household_names("household-val")[: args.objects]
    rng = np.random.default_rng(args.seed)
    rows = []
    warmed = False
    for name in tqdm(names, desc="objects", unit="obj"):
        obj, _, _ = prepare_object(name, gripper, rescale=False)
        scene = Scene(obj, gripper)
        scene.reset(0.0)
        verts = scene.object_vertices_world()
        look = (verts.min(0) + verts.max(0)) / 2.0  # the camera stays where it was
        v1 = render_depth(scene, cam, seed=rng, target=look)
        inp1 = prepare(v1.points, table="z0", viewpoint=v1.camera_position)
        try:
            first = plan(inp1, gripper, method="as-icp", seed=args.seed)
        except ShapegraspError as e:
            rows.append({"object": name, "error": str(e)})
            continue
        if not warmed:  # one warm-up of each path before anything is timed
            plan(inp1, gripper, method="as-icp", config=config, seed=args.seed, check_fit=False, warm_start=first)
            warmed = True
        for slide, turn in MOTIONS:
            a = rng.uniform(0, 2 * math.pi)
            start = scene.moved(0.0, (slide * math.cos(a), slide * math.sin(a)), turn * rng.choice([-1.0, 1.0]))
            scene.restore(start)
            v2 = render_depth(scene, cam, seed=rng, target=look)
            inp2 = prepare(v2.points, table="z0", viewpoint=v2.camera_position)
            row = {"object": name, "slide": slide, "turn": turn}
            for kind, warm in (("scratch", None), ("warm", first)):
                t0 = time.perf_counter()
                try:
                    res = plan(inp2, gripper, method="as-icp", config=config, seed=args.seed + 1, warm_start=warm)
                except ShapegraspError as e:
                    row[kind] = {"time": time.perf_counter() - t0, "success": False, "failure": f"planner error: {e}"}
                    continue
                times = [time.perf_counter() - t0]
                for _ in range(args.repeat - 1 if warm is not None else 0):  # the same call again: seeded, so the same plan
                    t0 = time.perf_counter()
                    plan(inp2, gripper, method="as-icp", config=config, seed=args.seed + 1, warm_start=warm)
                    times.append(time.perf_counter() - t0)
                out = {"time": statistics.median(times), "first_time": times[0], "grasps": len(res.grasps)}
                if kind == "warm":
                    out["warm_start"] = res.stats.get("warm_start")
                if res.best is None:
                    out.update(success=False, failure="no grasp")
                else:
                    tr = run_trial(scene, res.best.pose, dict(res.best.joints), start=start)
                    out.update(
                        success=bool(tr.success), failure=tr.failure, rms_mm=float(np.sqrt(max(res.best.matching_error, 0.0)) * 1000)
                    )
                row[kind] = out
            rows.append(row)

    summary = []
    for slide, turn in MOTIONS:
        sel = [r for r in rows if r.get("slide") == slide and r.get("turn") == turn]
        line = {"slide_cm": slide * 100, "turn_deg": turn, "views": len(sel)}
        for kind in ("scratch", "warm"):
            ok = [r[kind]["success"] for r in sel]
            t = [r[kind]["time"] for r in sel]
            line[f"{kind}_success"] = 100.0 * sum(ok) / max(len(ok), 1)
            line[f"{kind}_p50_ms"] = 1000 * _pct(t, 50)
            line[f"{kind}_p90_ms"] = 1000 * _pct(t, 90)
        used = [bool((r["warm"].get("warm_start") or {}).get("used")) for r in sel]
        line["warm_used"] = 100.0 * sum(used) / max(len(used), 1)
        summary.append(line)
    machine = {
        "warm": warm_cfg,
        "platform": platform.platform(),
        "processor": platform.processor(),
        "threads": args.threads,
        "repeat": args.repeat,
        "python": sys.version.split()[0],
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"machine": machine, "summary": summary, "rows": rows}, indent=1))
    print("| slide (cm) | turn (°) | views | scratch top-1 | warm top-1 | scratch p50 / p90 (ms) | warm p50 / p90 (ms) | warm start used |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for s in summary:
        print(
            f"| {s['slide_cm']:.0f} | {s['turn_deg']:.0f} | {s['views']} | {s['scratch_success']:.1f} % | {s['warm_success']:.1f} % | "
            f"{s['scratch_p50_ms']:.0f} / {s['scratch_p90_ms']:.0f} | {s['warm_p50_ms']:.0f} / {s['warm_p90_ms']:.0f} | {s['warm_used']:.0f} % |"
        )
    errors = [r for r in rows if "error" in r]
    if errors:
        print(f"{len(errors)} object(s) without a first plan: " + "; ".join(f"{r['object']}: {r['error']}" for r in errors))
    allw = [r["warm"]["time"] for r in rows if "warm" in r]
    once = [r["warm"]["first_time"] for r in rows if "warm" in r and "first_time" in r["warm"]]
    print(
        f"warm start over all motions (median of {args.repeat} calls each): p50 {1000 * statistics.median(allw):.0f} ms, "
        f"p90 {1000 * _pct(allw, 90):.0f} ms; first calls alone p50 {1000 * _pct(once, 50):.0f} ms, p90 {1000 * _pct(once, 90):.0f} ms; wrote {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
