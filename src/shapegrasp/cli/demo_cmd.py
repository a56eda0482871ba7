"""``shapegrasp demo``: the main job on bundled data.

Plans grasps for the bundled partial view of a shipped object, executes the best of them in the
MuJoCo harness on the same object, and writes a report (Markdown + JSON) with pictures.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from shapegrasp.cli.common import add_device, resolve_device
from shapegrasp.jsonsafe import dumps


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="plan grasps for a bundled object view, execute them in the simulator, write a report",
    )
    p.add_argument("--out", default="demo", help="output folder (default demo/)")
    p.add_argument("--method", default="as-icp", help="planner method (default as-icp)")
    p.add_argument("--gripper", default="franka")
    p.add_argument("--execute", type=int, default=5, help="how many of the ranked grasps to execute (default 5)")
    p.add_argument("--seed", type=int, default=0)
    add_device(p)
    p.set_defaults(func=cmd_demo)


def cmd_demo(args: argparse.Namespace) -> int:
    from shapegrasp.data.bundled import bundled_view
    from shapegrasp.grippers import load_gripper
    from shapegrasp.io.prepare import prepare
    from shapegrasp.pipelines.eval import prepare_object
    from shapegrasp.planners import plan
    from shapegrasp.reports import plots as viz
    from shapegrasp.sim.scene import Scene
    from shapegrasp.sim.trial import run_trial

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    device = resolve_device(args.device)
    gripper = load_gripper(args.gripper)
    points, meta = bundled_view()
    viewpoint = np.asarray(meta["viewpoint"])
    inp = prepare(points, table="z0", viewpoint=viewpoint, seed=args.seed)
    result = plan(inp, gripper, method=args.method, device=device, seed=args.seed)
    result.save(out / "grasps.json")
    table = points[points[:, 2] <= 0.002]
    viz.draw_grasps(
        points[points[:, 2] > 0.002],
        result.grasps,
        gripper,
        out / "grasps.png",
        table=table,
        top=5,
        title=f"{args.method} on the bundled view of {meta['object']} ({gripper.name})",
    )
    print(f"planned {len(result.grasps)} grasps with {args.method} in {result.timing['total']:.3f} s -> {out / 'grasps.json'}")

    obj, scale, _ = prepare_object(meta["object"], gripper)
    scene = Scene(obj, gripper)
    trials = []
    t0 = time.perf_counter()
    for rank, g in enumerate(result.grasps[: args.execute]):
        tr = run_trial(scene, np.asarray(g.pose), dict(g.joints), meta["yaw_deg"])
        trials.append({"rank": rank + 1, "preshape": g.preshape, "score": g.score, **tr.to_dict()})
        verdict = "held after the shake" if tr.success else f"failed: {tr.failure} ({tr.detail})"
        print(f"  grasp {rank + 1} ({g.preshape}): {verdict}")
    sim_s = time.perf_counter() - t0
    viz.draw_outcomes(trials, out / "outcomes.png")
    report = {
        "object": meta["object"],
        "object_scale": scale,
        "yaw_deg": meta["yaw_deg"],
        "gripper": gripper.name,
        "method": args.method,
        "planning_seconds": result.timing,
        "grasps_planned": len(result.grasps),
        "executed": len(trials),
        "succeeded": sum(t["success"] for t in trials),
        "top1_success": bool(trials[0]["success"]) if trials else False,
        "simulation_wall_seconds": sim_s,
        "trials": trials,
    }
    (out / "report.json").write_text(dumps(report, indent=2))
    (out / "report.md").write_text(_markdown(report))
    print(
        f"{report['succeeded']}/{report['executed']} executed grasps held; report: {out / 'report.md'} (pictures grasps.png, outcomes.png)"
    )
    return 0


def _markdown(r: dict) -> str:
    lines = [
        f"# shapegrasp demo: {r['method']} on `{r['object']}` with the {r['gripper']} hand",
        "",
        f"Planned {r['grasps_planned']} collision-free grasps on the bundled partial view in "
        f"{r['planning_seconds']['total']:.3f} s; executed the best {r['executed']} in the MuJoCo harness "
        f"(object at yaw {r['yaw_deg']:.0f} deg, scale {r['object_scale']:.3f}): **{r['succeeded']}/{r['executed']} held** "
        f"after lift, 5 s hold and shake. Top-ranked grasp: {'success' if r['top1_success'] else 'failure'}.",
        "",
        "![grasps](grasps.png)",
        "",
        "| rank | preshape | score | lifted | held | survived shake | outcome |",
        "|---|---|---|---|---|---|---|",
    ]
    for t in r["trials"]:
        lines.append(
            f"| {t['rank']} | {t['preshape']} | {t['score']:.3g} | {t['lifted']} | {t['held']} | {t['survived_shake']} | "
            f"{t['failure'] or 'success'} |"
        )
    lines += ["", "![outcomes](outcomes.png)", "", "Files: grasps.json (the plan), report.json (this report as data)."]
    return "\n".join(lines) + "\n"
