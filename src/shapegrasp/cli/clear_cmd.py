"""``shapegrasp clear``: table clearing runs in the MuJoCo harness — see :mod:`shapegrasp.pipelines.clear`."""

from __future__ import annotations

import argparse
from pathlib import Path

from shapegrasp.cli.common import add_device, run_options
from shapegrasp.cli.sim_cmd import SENSORS


def register(sub: argparse._SubParsersAction) -> None:
    c = sub.add_parser("clear", help="clear cluttered tables object by object in simulation (completion rate, picks per object)")
    c.add_argument("--gripper", default="franka", help="gripper name or description file (default franka)")
    c.add_argument(
        "--objects",
        default="household-val",
        help="split or comma-separated names, paths, folders or glob patterns to draw from (default household-val)",
    )
    c.add_argument("--clutter", type=int, default=5, metavar="N", help="objects per scene, 2..6 (default 5)")
    c.add_argument("--scenes", type=int, default=20, help="scenes to clear (default 20)")
    c.add_argument("--method", default="as-icp", help="planner method (default as-icp)")
    c.add_argument("--planner-config", help="YAML file of planner options (as for `shapegrasp plan --config`)")
    c.add_argument("--area", type=float, default=0.40, metavar="M", help="side of the square clutter area, m (default 0.40)")
    c.add_argument("--sensor", choices=SENSORS, default="realistic", help="depth sensor model (default realistic)")
    c.add_argument(
        "--rescale", action=argparse.BooleanOptionalAction, default=False, help="scale objects to fit the gripper (default: off)"
    )
    c.add_argument("--out", required=True, help="output directory (resumed when it holds the same run)")
    c.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    c.add_argument("--seed", type=int, default=0, help="root seed (default 0)")
    c.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_device(c)
    c.set_defaults(func=cmd_clear)


def cmd_clear(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from shapegrasp.pipelines.clear import ClearConfig, run_clear

    planner = run_options(args)
    base = ClearConfig()
    cfg = ClearConfig(
        gripper=args.gripper,
        objects=args.objects,
        clutter=args.clutter,
        scenes=args.scenes,
        method=args.method,
        planner=planner,
        seed=args.seed,
        area=args.area,
        rescale=args.rescale,
        device=args.device,
        camera=replace(base.camera, sensor=args.sensor),
    )
    s = run_clear(cfg, args.out, workers=args.workers, progress=not args.no_progress)
    f = lambda x: "-" if x != x else f"{x:.3f}"  # noqa: E731 - NaN when nothing was removed
    print(
        f"cleared {s['cleared']}/{s['scenes']} scenes ({f(s['completion_rate'])}); removed {s['removed']}/{s['objects']} objects; "
        f"picks per object {f(s['picks_per_object'])}; success per pick {f(s['success_per_pick'])}"
    )
    if s["failures"]:
        print("failed picks: " + ", ".join(f"{k} {v}" for k, v in sorted(s["failures"].items(), key=lambda kv: -kv[1])))
    print(f"wrote {Path(args.out) / 'summary.md'}")
    return 0
