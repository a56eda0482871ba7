"""``shapegrasp plan``: ranked grasps for a point cloud, as JSON (and a picture)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from shapegrasp.cli.common import add_device, resolve_device
from shapegrasp.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plan",
        help="plan ranked, collision-free grasps for a point cloud",
        description="Plan grasps for a cloud (PLY, PCD, XYZ, NPY/NPZ, or a depth image with --intrinsics).",
    )
    p.add_argument("--gripper", default="franka", help="built-in gripper name or a .yaml/.toml description (default franka)")
    p.add_argument("--cloud", required=True, help="point cloud file, or a depth image (16-bit PNG/NPY) with --intrinsics")
    p.add_argument("--intrinsics", help="pinhole intrinsics JSON for a depth image")
    p.add_argument("--units", default="m", choices=["m", "cm", "mm"], help="units of the cloud file (default m)")
    p.add_argument(
        "--table",
        default="auto",
        help="auto (find the table plane), none (no table), z0 (the cloud is z-up with the table at z=0), "
        "or a file with the plane 'nx ny nz d' (n·p = d)",
    )
    p.add_argument("--crop", nargs=6, type=float, metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"), help="keep points in this box (m)")
    p.add_argument("--voxel", type=float, default=0.005, help="voxel size for the object cloud, m (default 0.005, Table 4.1)")
    p.add_argument("--viewpoint", nargs=3, type=float, metavar=("X", "Y", "Z"), help="sensor position in the cloud frame")
    p.add_argument(
        "--method", default="as-icp", help="sgd-icp, as-icp, hybrid, energy, antipodal, splitpso, random or refined (default as-icp)"
    )
    p.add_argument("--config", help="YAML file overriding planner options")
    p.add_argument(
        "--init",
        choices=["fibonacci", "gmm"],
        help="initial poses of sgd-icp/as-icp/hybrid: fibonacci (default) or gmm (the thesis's four heuristic Gaussian means, Fig 4.3a)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-fit-check", action="store_true", help="plan even if the object looks wider than the gripper opening")
    p.add_argument(
        "--refine", metavar="GRASPS_JSON", help="refine these grasps (another planner's) by shape matching instead of planning from scratch"
    )
    p.add_argument(
        "--target",
        nargs=3,
        type=float,
        metavar=("X", "Y", "Z"),
        help="plan for the object under this point (m, cloud frame) in a cluttered scene",
    )
    p.add_argument(
        "--mask",
        help="instance labels: a label image aligned with the depth image (8/16-bit PNG or .npy), or one integer per point of the cloud (.npy or text)",
    )
    p.add_argument("--label", type=int, help="with --mask: the label of the object to grasp")
    p.add_argument(
        "--keep-flying",
        action="store_true",
        help="keep the points that look like a depth sensor's flying pixels (dropped by default when the viewpoint is known)",
    )
    p.add_argument(
        "--all", action="store_true", help="plan for every object on the table (every label but 0 with --mask); --out is then a directory"
    )
    add_device(p)
    p.add_argument("--out", required=True, help="output grasps JSON (with --all: a directory of one JSON per object and objects.json)")
    p.add_argument("--png", help="also draw the cloud and the top grasps from three views")
    p.add_argument("--top", type=int, default=5, help="grasps drawn in the picture (default 5)")
    p.set_defaults(func=cmd_plan)


def _table_arg(value: str):
    if value in ("auto", "none", "z0"):
        return value
    path = Path(value)
    if not path.is_file():
        raise ConfigError(f"--table must be auto, none, z0 or a plane file; {value!r} is none of these")
    try:
        nums = [float(x) for x in path.read_text().split()]
    except ValueError:
        raise ConfigError(f"plane file {path} must hold four numbers: nx ny nz d") from None
    if len(nums) != 4:
        raise ConfigError(f"plane file {path} must hold four numbers: nx ny nz d")
    return (np.asarray(nums[:3]), nums[3])


def load_input_cloud(args) -> tuple[np.ndarray, np.ndarray | None]:
    """Points in metres and, for depth images, the camera position."""
    from shapegrasp.io.clouds import read_cloud

    if args.intrinsics:
        from shapegrasp.io.depth import PinholeIntrinsics, read_depth

        if args.units != "m":
            raise ConfigError("--units does not apply to depth images; their scale is depth_scale in the intrinsics JSON")
        intr = PinholeIntrinsics.from_json(args.intrinsics)
        return read_depth(args.cloud, intr), np.asarray(intr.viewpoint, dtype=np.float64)
    return read_cloud(args.cloud, units=args.units), None


def _selection(args) -> None:
    """One-line errors for contradictory object choices, before anything is read."""
    if args.target is not None and (args.mask or args.all):
        raise ConfigError("--target picks one object; it does not go with --mask or --all")
    if args.mask and args.label is None and not args.all:
        raise ConfigError("--mask needs --label K (the object to grasp) or --all (every labelled object)")
    if args.label is not None and not args.mask:
        raise ConfigError("--label needs --mask (the label image or per-point labels)")
    if args.all and args.label is not None:
        raise ConfigError("--all plans every labelled object; drop --label")
    if args.all and args.refine:
        raise ConfigError("--refine applies to one object; it does not go with --all")


def load_labels(args, n_points: int):
    """The per-point labels of ``--mask`` (None without it)."""
    if not args.mask:
        return None
    if args.intrinsics:
        from shapegrasp.io.depth import PinholeIntrinsics, read_depth_labels

        return read_depth_labels(args.cloud, PinholeIntrinsics.from_json(args.intrinsics), args.mask)
    from shapegrasp.io.clouds import read_labels

    return read_labels(args.mask, n_points)


def cmd_plan(args: argparse.Namespace) -> int:
    # The input is read first: a missing or malformed file is answered before torch and MuJoCo load.
    _selection(args)
    t0 = time.perf_counter()
    points, camera = load_input_cloud(args)
    labels = load_labels(args, len(points))
    t_read = time.perf_counter() - t0

    from shapegrasp.grippers import load_gripper
    from shapegrasp.io.prepare import prepare
    from shapegrasp.planners import plan
    from shapegrasp.planners.config import read_config

    device = resolve_device(args.device)
    gripper = load_gripper(args.gripper)
    t0 = time.perf_counter()
    viewpoint = np.asarray(args.viewpoint) if args.viewpoint else camera
    crop = (np.asarray(args.crop[:3]), np.asarray(args.crop[3:])) if args.crop else None
    table = _table_arg(args.table)
    config = read_config(args.method, args.config) if args.config else None
    if args.init:
        import dataclasses

        from shapegrasp.planners.registry import REGISTRY

        config = REGISTRY.get(args.method).config(config, gripper)
        if not hasattr(config, "init"):
            raise ConfigError(f"--init applies to sgd-icp, as-icp and hybrid, not {args.method}")
        config = dataclasses.replace(config, init=dataclasses.replace(config.init, method=args.init))
    common = dict(table=table, voxel=args.voxel, crop=crop, viewpoint=viewpoint, seed=args.seed, labels=labels, flying=not args.keep_flying)
    if args.all:
        from shapegrasp.io.prepare import prepare_objects

        inputs = prepare_objects(points, **common)
        return _plan_all(args, inputs, gripper, config, device, time.perf_counter() - t0 + t_read)
    inp = prepare(points, target=args.target, label=args.label if labels is not None else None, **common)
    t_prep = t_read + time.perf_counter() - t0
    seeds = None
    if args.refine:
        from shapegrasp.planners.result import PlanResult

        seeds = PlanResult.load(args.refine)
    result = plan(
        inp, gripper, method=args.method, config=config, device=device, seed=args.seed, check_fit=not args.no_fit_check, refine=seeds
    )
    result.timing = {"prepare": t_prep, **result.timing}
    result.stats.extra["input_file"] = str(args.cloud)
    result.save(args.out)
    n = len(result.grasps)
    print(
        f"{n} collision-free grasp{'s' if n != 1 else ''} from {result.stats.get('particles', '?')} particles "
        f"({inp.n_input} input points, object {len(inp.object_points)} at {inp.voxel * 1000:.1f} mm voxels, "
        f"scene {len(inp.scene_points)}) in {result.timing.get('total', 0.0):.3f} s"
    )
    if result.best is not None:
        b = result.best
        print(
            f"best: preshape {b.preshape}, pose {np.array2string(b.pose, precision=4, separator=', ')}, "
            f"matching error {np.sqrt(max(b.matching_error, 0.0)) * 1000:.1f} mm rms, clearance {b.clearance * 1000:.1f} mm"
        )
    print(f"wrote {args.out}")
    if args.png:
        import torch

        from shapegrasp.geometry import transforms as tf
        from shapegrasp.reports import plots as viz

        T = torch.as_tensor(inp.T_cloud_plan, dtype=torch.float64)
        obj = tf.transform_points(T, torch.as_tensor(inp.object_points)).numpy()
        table = None
        if inp.has_table:
            table = tf.transform_points(T, torch.as_tensor(inp.scene_points[inp.scene_points[:, 2] <= 0.002])).numpy()
        viz.draw_grasps(
            obj,
            result.grasps,
            gripper,
            args.png,
            table=table,
            top=args.top,
            title=f"{result.method} on {Path(args.cloud).name} ({gripper.name})",
        )
        print(f"wrote {args.png}")
    return 0


def _plan_all(args, inputs, gripper, config, device, t_prep: float) -> int:
    """``--all``: one plan per object into the ``--out`` directory, an index, and one picture."""
    import json

    from shapegrasp.planners import plan

    out = Path(args.out)
    if out.suffix.lower() == ".json":
        raise ConfigError(f"with --all, --out is a directory (one JSON per object), not {out.name}")
    out.mkdir(parents=True, exist_ok=True)
    index, results = [], []
    for k, inp in enumerate(inputs):
        result = plan(inp, gripper, method=args.method, config=config, device=device, seed=args.seed, check_fit=not args.no_fit_check)
        result.timing = {"prepare": t_prep / len(inputs), **result.timing}
        result.stats.extra["input_file"] = str(args.cloud)
        name = f"object_{k:02d}.json"
        result.save(out / name)
        results.append((inp, result))
        centroid = inp.to_cloud(inp.com[None])[0]
        best = result.best
        index.append(
            {
                "file": name,
                "centroid": [round(float(v), 6) for v in centroid],
                "object_points": len(inp.object_points),
                "obstacle_points": 0 if inp.obstacle_points is None else len(inp.obstacle_points),
                "grasps": len(result.grasps),
                "best_score": None if best is None else float(best.score),
            }
        )
        print(
            f"object {k}: {len(inp.object_points)} points at ({', '.join(f'{v:.3f}' for v in centroid)}), "
            f"{len(result.grasps)} grasps in {result.timing.get('total', 0.0):.3f} s"
        )
    (out / "objects.json").write_text(json.dumps({"method": args.method, "gripper": gripper.name, "objects": index}, indent=2))
    print(f"wrote {len(inputs)} plans and {out / 'objects.json'}")
    if args.png:
        from shapegrasp.reports import plots as viz

        clouds = np.concatenate([inp.to_cloud(inp.object_points) for inp, _ in results])
        best = [r.best for _, r in results if r.best is not None]
        viz.draw_grasps(
            clouds,
            best,
            gripper,
            args.png,
            top=len(best),
            title=f"{args.method} on {Path(args.cloud).name}: the best grasp of each of {len(inputs)} objects",
        )
        print(f"wrote {args.png}")
    return 0
