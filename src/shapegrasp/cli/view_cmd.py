"""``shapegrasp view``: plans, eval/compare runs and energy slices in a 3D viewer in the browser."""

from __future__ import annotations

import argparse
from pathlib import Path

from shapegrasp.errors import InputFileError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "view",
        help="look at a plan, an eval/compare run or an energy slice in a 3D viewer in the browser",
        description="Serve a 3D viewer (viser) on this machine and print its URL (docs/VIEWER.md).",
    )
    p.add_argument("target", nargs="?", help="a plan JSON (grasps.json) or an eval/compare output directory")
    p.add_argument("--cloud", help="the plan's input cloud (default: the file the plan records, if it still exists)")
    p.add_argument("--units", default="m", choices=["m", "cm", "mm"], help="units of --cloud (default m)")
    p.add_argument("--top", type=int, default=10, help="grasps shown (default 10)")
    p.add_argument(
        "--energy-map", action="store_true", help="show the learned energy over a top-down slice of --cloud (default: the bundled view)"
    )
    p.add_argument("--model", help="energy model folder for --energy-map (default: the shipped one)")
    p.add_argument("--gripper", default=None, help="gripper (default: the plan's or the run's; franka for --energy-map)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8080, help="port (default 8080)")
    p.set_defaults(func=cmd_view)


def build(server, args: argparse.Namespace):
    """Add the view that ``args`` asks for to ``server``; returns it."""
    from shapegrasp.grippers import load_gripper
    from shapegrasp.io.clouds import read_cloud
    from shapegrasp.viewer.scene import EnergyView, PlanView, RunView

    if args.energy_map:
        import numpy as np

        from shapegrasp.io.prepare import prepare
        from shapegrasp.pipelines.energy_map import energy_slice

        if args.cloud:
            points, viewpoint = read_cloud(args.cloud, units=args.units), None
        else:
            from shapegrasp.data.bundled import bundled_cloud

            points, viewpoint, _ = bundled_cloud()
        inp = prepare(np.asarray(points), table="z0", viewpoint=viewpoint)
        grid = energy_slice(inp, args.gripper or "franka", model=args.model)
        return EnergyView(server, inp, grid)
    if not args.target:
        raise InputFileError("give a plan JSON, an eval/compare directory, or --energy-map")
    target = Path(args.target)
    if target.is_dir():
        return RunView(server, target)
    from shapegrasp.planners.result import PlanResult

    plan = PlanResult.load(target)
    cloud = None
    source = args.cloud or plan.stats.get("input_file")
    if source:
        if not Path(source).is_file():
            if args.cloud:
                raise InputFileError(f"cloud file not found: {source}")
            print(f"the plan's cloud {source} is gone; showing the grasps alone (--cloud to give it)")
        else:
            cloud = read_cloud(source, units=args.units)
    return PlanView(server, plan, load_gripper(args.gripper or plan.gripper), cloud, top=args.top)


def cmd_view(args: argparse.Namespace) -> int:
    from shapegrasp.viewer import open_server

    if args.top < 1:
        raise InputFileError("--top must be at least 1")
    if args.target and not Path(args.target).exists():
        raise InputFileError(f"not found: {args.target}")
    server = open_server(args.host, args.port)
    try:
        build(server, args)
        print(f"shapegrasp view: open http://{args.host}:{server.get_port()} in a browser (Ctrl-C stops)", flush=True)
        server.sleep_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0
