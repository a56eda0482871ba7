"""``shapegrasp export``: a plan's grasps in the conventions of other stacks (docs/FRAMES.md)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from shapegrasp.errors import ConfigError, InputFileError

SUFFIX = {"tcp-frames": ".npz", "graspnet": ".npy", "ros": ".json"}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="write a plan's grasps as TCP frames, graspnetAPI arrays or ROS poses",
        description="Convert the grasps of a plan JSON (shapegrasp plan --out) for another stack; docs/FRAMES.md, 'Exports'.",
    )
    p.add_argument("grasps", help="plan JSON written by `shapegrasp plan --out`")
    p.add_argument("--format", required=True, choices=("tcp-frames", "graspnet", "ros"), help="target convention")
    p.add_argument("--out", help="output file (default: next to the plan, .npz / .npy / .json by format)")
    p.add_argument("--gripper", help="gripper name or description file (default: the plan's gripper)")
    p.add_argument("--frame-id", default="world", help="ROS frame id of the cloud's frame (default world)")
    p.add_argument("--frame", choices=("flange", "tcp"), default="flange", help="ROS poses of the flange (default) or the TCP frame")
    p.add_argument("--top", type=int, help="only the best K grasps")
    p.set_defaults(func=cmd_export)


def cmd_export(args: argparse.Namespace) -> int:
    if not Path(args.grasps).is_file():
        raise InputFileError(f"grasp file not found: {args.grasps}")
    if args.top is not None and args.top < 1:
        raise ConfigError(f"--top must be at least 1, got {args.top}")
    import numpy as np

    from shapegrasp.grippers.gripper import load_gripper
    from shapegrasp.planners import export
    from shapegrasp.planners.result import PlanResult

    plan = PlanResult.load(args.grasps)
    grasps = plan.grasps[: args.top] if args.top else plan.grasps
    out = (
        Path(args.out)
        if args.out
        else Path(args.grasps).with_suffix("").with_name(Path(args.grasps).stem + f"_{args.format}{SUFFIX[args.format]}")
    )
    if not out.name.endswith(SUFFIX[args.format]):  # numpy would append it silently
        out = out.with_name(out.name + SUFFIX[args.format])
    gripper = load_gripper(args.gripper or plan.gripper) if (args.format != "ros" or args.frame == "tcp") else None
    out.parent.mkdir(parents=True, exist_ok=True)
    if args.format == "tcp-frames":
        frames, widths = export.tcp_frames(grasps, gripper)
        np.savez(
            out,
            frames=frames,
            widths=widths,
            scores=np.array([g.score for g in grasps], dtype=np.float64),
            preshapes=np.array([g.preshape for g in grasps]),
        )
    elif args.format == "graspnet":
        np.save(out, export.graspnet_array(grasps, gripper))
    else:
        out.write_text(json.dumps(export.ros_poses(grasps, args.frame_id, args.frame, gripper), indent=2) + "\n")
    print(f"wrote {len(grasps)} grasp{'s' if len(grasps) != 1 else ''} as {args.format} to {out}")
    return 0
