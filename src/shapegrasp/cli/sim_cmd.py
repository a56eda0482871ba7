"""``shapegrasp objects``, ``shapegrasp execute`` and ``shapegrasp eval``: the object library and the
MuJoCo grasp harness on the command line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from shapegrasp.cli.common import add_device, run_options
from shapegrasp.errors import ConfigError, InputFileError


def _float_list(text: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not vals:
        raise argparse.ArgumentTypeError("expected at least one number")
    return vals


SENSORS = ("realistic", "simple", "ideal")  # shapegrasp.sim.camera.SENSORS (not imported here: it loads MuJoCo)


def add_scene_options(p: argparse.ArgumentParser) -> None:
    """``--scene``, ``--clutter``, ``--clutter-area`` and ``--sensor`` (eval and compare)."""
    p.add_argument(
        "--scene",
        choices=("single", "clutter"),
        default="single",
        help="one object on the table, or cluttered tables of --clutter objects, each the target in turn (default single)",
    )
    p.add_argument("--clutter", type=int, default=4, metavar="N", help="objects per clutter scene, 2..6 (default 4)")
    p.add_argument("--clutter-area", type=float, default=0.40, metavar="M", help="side of the clutter area, m (default 0.40)")
    p.add_argument(
        "--sensor",
        choices=SENSORS,
        default="realistic",
        help="depth sensor model: realistic (noise, dropout, edge dropout, flying pixels), simple (noise and dropout: "
        "the model of earlier runs), ideal (exact) (default realistic)",
    )


def scene_settings(args: argparse.Namespace) -> dict:
    """The EvalConfig fields of :func:`add_scene_options`."""
    from shapegrasp.sim.camera import CameraConfig

    return {"scene": args.scene, "clutter": args.clutter, "clutter_area": args.clutter_area, "camera": CameraConfig(sensor=args.sensor)}


def register(sub: argparse._SubParsersAction) -> None:
    from shapegrasp.data.splits import ALL_SPLITS

    p = sub.add_parser("objects", help="list the object library (name, split, category, parts, size, mass)")
    p.add_argument("--split", choices=ALL_SPLITS, help="only this split (default: all)")
    p.add_argument("--category", help="only this category (a household category such as mug or tool, or random, named)")
    p.add_argument("--json", action="store_true", help="print machine-readable JSON")
    p.add_argument("--png", help="also draw a contact sheet of the listed household objects, one row per category")
    p.set_defaults(func=cmd_objects)

    e = sub.add_parser("execute", help="execute grasps from a grasp file in the MuJoCo harness")
    e.add_argument("--grasps", required=True, help="grasp file (JSON written by a planner or by eval --save-plans)")
    e.add_argument("--object", help="object name or mesh/URDF path (default: the one recorded in the grasp file)")
    e.add_argument("--gripper", help="gripper name or description (default: the grasp file's)")
    e.add_argument("--yaw", type=float, help="object orientation about z, deg (default: recorded, else 0)")
    g = e.add_mutually_exclusive_group()
    g.add_argument("--index", type=int, default=None, help="execute the grasp with this rank (default 0)")
    g.add_argument("--all", action="store_true", help="execute every grasp in the file")
    e.add_argument("--scale", type=float, help="object scale (default: recorded, else the fit-to-gripper rule)")
    e.add_argument(
        "--rescale",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="fit the object to the gripper when no scale is given (default: on)",
    )
    e.add_argument("--trajectory", help="save the hand/object poses and finger joints over time (npz)")
    e.add_argument("--out", help="result JSON (default: <grasps>_execute.json)")
    e.set_defaults(func=cmd_execute)

    v = sub.add_parser("eval", help="top-1 grasp evaluation in simulation (thesis Table 5.1)")
    v.add_argument("--gripper", default="franka", help="gripper name or description file (default franka)")
    v.add_argument(
        "--objects",
        default="test",
        help="split (train, val, test, household-val, ...) or comma-separated names, paths, folders or glob patterns (default test)",
    )
    v.add_argument("--method", default="as-icp", help="planner method; sim-topdown is the harness's own heuristic (default as-icp)")
    v.add_argument("--planner-config", help="YAML file of planner options (as for `shapegrasp plan --config`)")
    v.add_argument("--view", choices=("full", "partial"), default="partial", help="cloud given to the planner (default partial)")
    v.add_argument("--trials", type=int, default=10, help="trials per group = object x yaw x elevation (default 10)")
    v.add_argument("--yaws", type=_float_list, default=(0.0, 90.0, 180.0, 270.0), help="object yaws, deg (default 0,90,180,270)")
    v.add_argument("--elevations", type=_float_list, default=(20.0, 50.0), help="camera elevations, deg (default 20,50)")
    v.add_argument("--out", required=True, help="output directory (resumed when it holds the same run)")
    v.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    v.add_argument("--seed", type=int, default=0, help="root seed (default 0)")
    v.add_argument("--rescale", action=argparse.BooleanOptionalAction, default=True, help="scale objects to fit the gripper (default: on)")
    v.add_argument("--max-trials", type=int, default=None, help="stop after this many new trials (a rerun continues)")
    v.add_argument(
        "--execute-top",
        type=int,
        default=1,
        metavar="K",
        help="also execute ranks 2..K of every plan: top-1 vs best of the top K (default 1)",
    )
    v.add_argument("--save-views", action="store_true", help="also save each trial's cloud (views/*.npz)")
    v.add_argument("--save-plans", action="store_true", help="also save each trial's grasps (plans/*.json, for execute)")
    v.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_scene_options(v)
    add_device(v)
    v.set_defaults(func=cmd_eval)


# ---------------------------------------------------------------------------------------------


def cmd_objects(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from shapegrasp.data.objects import list_objects, load_object, object_split
    from shapegrasp.errors import ObjectError

    names = list_objects(args.split)
    if args.category:
        names = [n for n in names if _category_of(n) == args.category]
        if not names:
            raise ConfigError(f"no object of category {args.category!r} in {args.split or 'the library'}")
    rows = []
    # household walls go through CoACD the first time (seconds each, cached): show progress then
    slow = any(n.startswith("household/") for n in names)
    for n in tqdm(names, desc="objects", unit="obj", file=sys.stderr, disable=(len(names) < 50 and not slow) or not sys.stderr.isatty()):
        try:
            rows.append(load_object(n).summary())
        except ObjectError as e:  # a broken library file is listed, not fatal
            rows.append({"name": n, "split": object_split(n), "error": str(e)})
    if args.png:
        _contact_sheet(names, args.png)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    w = max([18] + [len(r["name"]) for r in rows])
    print(f"{'name':<{w}} {'split':<15} {'category':<13} {'parts':>5}  {'size x y z (cm)':<20} {'narrow (cm)':>11} {'mass (kg)':>9}")
    for r in rows:
        if "error" in r:
            print(f"{r['name']:<{w}} {r['split']:<15} BROKEN: {r['error']}")
            continue
        size = " ".join(f"{v * 100:5.1f}" for v in r["size_m"])
        print(
            f"{r['name']:<{w}} {r['split']:<15} {r['category']:<13} {r['parts']:>5}  {size:<20} "
            f"{r['min_width_m'] * 100:>11.1f} {r['mass_kg']:>9.3f}"
        )
    print(f"{len(rows)} objects")
    if args.png:
        print(f"wrote {args.png}")
    return 0


def _category_of(name: str) -> str:
    from shapegrasp.data.household import parse_household_name
    from shapegrasp.data.objects import NAMED_OBJECTS

    hh = parse_household_name(name)
    if hh is not None:
        return hh[0]
    return "named" if name in NAMED_OBJECTS else "random"


def _contact_sheet(names: list[str], path: str) -> None:
    from shapegrasp.data.household import CATEGORIES, build_household, parse_household_name
    from shapegrasp.reports.plots import draw_contact_sheet

    by_cat: dict[str, list[str]] = {}
    for n in names:
        hh = parse_household_name(n)
        if hh is not None:
            by_cat.setdefault(hh[0], []).append(n)
    if not by_cat:
        raise ConfigError("--png draws household objects; the listed split has none (try --split household-val)")
    rows = []
    for cat in CATEGORIES:
        if cat in by_cat:
            items = [(n.split("/", 1)[1], build_household(n).mesh) for n in by_cat[cat][:6]]
            rows.append((cat, items))
    draw_contact_sheet(rows, path)


def cmd_execute(args: argparse.Namespace) -> int:
    if not Path(args.grasps).is_file():  # answered before torch and MuJoCo load
        raise InputFileError(f"grasp file not found: {args.grasps}")
    from shapegrasp.data.objects import fit_scale, load_object
    from shapegrasp.grippers import load_gripper
    from shapegrasp.planners.result import PlanResult
    from shapegrasp.sim.scene import Scene
    from shapegrasp.sim.trial import PHASES, run_trial

    plan = PlanResult.load(args.grasps)
    recorded = plan.frame.get("harness", {}) if isinstance(plan.frame, dict) else {}
    obj_name = args.object or recorded.get("object")
    if not obj_name:
        raise ConfigError("no object: give --object (the grasp file records none)")
    gripper_name = args.gripper or recorded.get("gripper") or plan.gripper
    if not gripper_name:
        raise ConfigError("no gripper: give --gripper (the grasp file names none)")
    gripper = load_gripper(gripper_name)
    yaw = args.yaw if args.yaw is not None else float(recorded.get("yaw", 0.0))
    obj = load_object(obj_name)
    fit, fits = fit_scale(obj, gripper.max_opening)
    if args.scale is not None:
        scale = args.scale
    elif "scale" in recorded and args.object in (None, recorded.get("object")):
        scale = float(recorded["scale"])
    else:
        scale = fit if args.rescale else 1.0
    obj = obj.rescaled(scale)
    if not plan.grasps:
        raise InputFileError(f"{args.grasps} holds no grasps")
    if args.all:
        indices = list(range(len(plan.grasps)))
    else:
        k = 0 if args.index is None else args.index
        if not 0 <= k < len(plan.grasps):
            raise ConfigError(f"--index {k} out of range: the file holds {len(plan.grasps)} grasps")
        indices = [k]
    start = None
    if "scene_objects" in recorded and args.object in (None, recorded.get("object")):
        # a plan of a cluttered table (eval --scene clutter --save-plans): the same table again
        names = list(recorded["scene_objects"])
        scales = recorded.get("scales") or [scale] * len(names)
        others = [load_object(n).rescaled(float(sc)) for n, sc in zip(names, scales)]
        k_target = int(recorded.get("target", 0))
        others[k_target] = obj
        scene = Scene(others[0], gripper, neighbours=others[1:])
        start = scene.settle_clutter(int(recorded["layout_seed"]), float(recorded.get("clutter_area", 0.40)))
        scene.select_target(k_target)
        print(f"cluttered table: {', '.join(names)}; target {names[k_target]}")
    else:
        scene = Scene(obj, gripper)
    results = []
    traj: dict[str, np.ndarray] = {}
    for k in indices:
        gr = plan.grasps[k]
        r = run_trial(scene, gr.pose, gr.joints, yaw, record=bool(args.trajectory), start=start)
        outcome = "success" if r.success else f"FAIL: {r.failure} ({r.detail})"
        print(f"grasp {k:>3} [{gr.preshape}]: {outcome}  lifted={r.lifted} held={r.held} shaken={r.survived_shake}  {r.wall_time:.2f} s")
        d = r.to_dict()
        d["index"] = k
        d["preshape"] = gr.preshape
        results.append(d)
        if r.trajectory is not None:
            for key, arr in r.trajectory.items():
                traj[f"{key}" if len(indices) == 1 else f"g{k}/{key}"] = arr
    out = Path(args.out) if args.out else Path(args.grasps).with_name(Path(args.grasps).stem + "_execute.json")
    doc = {
        "grasps": str(args.grasps),
        "object": obj_name,
        "gripper": gripper.name,
        "yaw_deg": yaw,
        "scale": scale,
        "fits_unscaled": fits,
        "mass_kg": obj.mass,
        "sim_config": scene.config.to_dict(),
        "results": results,
        "successes": sum(1 for r in results if r["success"]),
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2))
    print(f"{doc['successes']}/{len(results)} held; wrote {out}")
    if args.trajectory:
        tp = Path(args.trajectory)
        tp.parent.mkdir(parents=True, exist_ok=True)
        traj["finger_joints"] = np.array(scene.finger_joint_names)
        traj["phases"] = np.array(PHASES)
        np.savez_compressed(tp, **traj)
        print(f"wrote {tp}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from shapegrasp.pipelines.eval import EvalConfig, run_eval

    planner = run_options(args)
    cfg = EvalConfig(
        gripper=args.gripper,
        objects=args.objects,
        method=args.method,
        planner=planner,
        view=args.view,
        trials=args.trials,
        yaws=tuple(args.yaws),
        elevations=tuple(args.elevations),
        seed=args.seed,
        rescale=args.rescale,
        device=args.device,
        execute_top=args.execute_top,
        **scene_settings(args),
    )
    s = run_eval(
        cfg,
        args.out,
        workers=args.workers,
        progress=not args.no_progress,
        max_new_trials=args.max_trials,
        save_views=args.save_views,
        save_plans=args.save_plans,
    )
    for name, why in s["meta"].get("skipped_objects", {}).items():
        print(f"skipped {name}: {why}", file=sys.stderr)
    t = s["table_5_1"]
    print(f"{s['successes']}/{s['trials']} trials succeeded ({s['success_rate']:.3f}); lifted {s['lifted_rate']:.3f}")
    print(
        f"groups {t['groups']}: mean {t['mean']:.3f} std {t['std']:.3f}  "
        f">=0.1 {t['>=0.1']:.3f}  >=0.5 {t['>=0.5']:.3f}  >=0.9 {t['>=0.9']:.3f}"
    )
    print("failures: " + ", ".join(f"{k} {v}" for k, v in sorted(s["failures"].items(), key=lambda kv: -kv[1])))
    if s.get("clutter"):
        cl = s["clutter"]
        print(
            f"clutter: {cl['scenes']} scenes, neighbour collisions {cl['neighbour_collisions']}, neighbours pushed {cl['neighbour_moved']}"
        )
    if s.get("ranking"):
        rk = s["ranking"]
        best = rk[f"best_of_top{rk['k']}"]
        print(f"ranking: top-1 {rk['top1']:.3f}, best of top {rk['k']} {best:.3f} over {rk['trials']} plans")
    print(f"wrote {Path(args.out) / 'summary.md'}")
    return 0
