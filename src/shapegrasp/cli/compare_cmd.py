"""``shapegrasp compare``: several planners on identical simulated views, and the report of
thesis §5.4.2/§5.5.1 (Table 5.1, Figures 5.5, 5.6 and 5.9) — see :mod:`shapegrasp.pipelines.compare`."""

from __future__ import annotations

import argparse
from pathlib import Path

from shapegrasp.cli.common import add_device, resolve_device
from shapegrasp.cli.sim_cmd import _float_list, add_scene_options, scene_settings
from shapegrasp.errors import ConfigError


def _method_file(text: str) -> tuple[str, str]:
    method, sep, path = text.partition("=")
    if not sep or not method.strip() or not path.strip():
        raise argparse.ArgumentTypeError(f"expected METHOD=FILE, got {text!r}")
    return method.strip(), path.strip()


def register(sub: argparse._SubParsersAction) -> None:
    c = sub.add_parser("compare", help="compare planners on identical simulated views (thesis Table 5.1, Figures 5.5, 5.6, 5.9)")
    c.add_argument("--gripper", default="franka", help="gripper name or description file (default franka)")
    c.add_argument(
        "--objects",
        default="test",
        help="split (train, val, test, household-val, ...) or comma-separated names, paths, folders or glob patterns (default test)",
    )
    c.add_argument(
        "--methods",
        default="random,antipodal,sgd-icp,as-icp,hybrid",
        help=(
            "comma-separated planner methods, each run into OUT/<method>/ (default random,antipodal,sgd-icp,as-icp,hybrid); "
            "METHOD@LABEL runs a method again under a label, with its own --planner-config (e.g. hybrid@raw)"
        ),
    )
    c.add_argument(
        "--planner-config",
        type=_method_file,
        action="append",
        default=[],
        metavar="METHOD=FILE",
        help="YAML file of planner options for one method (as for `shapegrasp plan --config`); repeatable",
    )
    c.add_argument("--view", choices=("full", "partial"), default="partial", help="cloud given to the planners (default partial)")
    c.add_argument("--trials", type=int, default=10, help="trials per group = object x yaw x elevation (default 10)")
    c.add_argument("--yaws", type=_float_list, default=(0.0, 90.0, 180.0, 270.0), help="object yaws, deg (default 0,90,180,270)")
    c.add_argument("--elevations", type=_float_list, default=(20.0, 50.0), help="camera elevations, deg (default 20,50)")
    c.add_argument("--out", required=True, help="output directory (each method's run is resumed when it holds the same run)")
    c.add_argument("--workers", type=int, default=None, help="processes per method (default: all cores)")
    c.add_argument("--seed", type=int, default=0, help="root seed, shared by all methods (default 0)")
    c.add_argument("--rescale", action=argparse.BooleanOptionalAction, default=True, help="scale objects to fit the gripper (default: on)")
    c.add_argument(
        "--skip-unavailable",
        action="store_true",
        help="report a method that cannot run (e.g. hybrid without a model) as not run instead of stopping",
    )
    c.add_argument("--reference", action="store_true", help="add the thesis's reported success rates to success.png")
    c.add_argument(
        "--execute-top",
        type=int,
        default=1,
        metavar="K",
        help="also execute ranks 2..K of every plan: top-1 vs best of the top K (default 1)",
    )
    c.add_argument("--save-views", action="store_true", help="also save each trial's cloud (OUT/<method>/views/*.npz)")
    c.add_argument("--save-plans", action="store_true", help="also save each trial's grasps (OUT/<method>/plans/*.json)")
    c.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_scene_options(c)
    add_device(c)
    c.set_defaults(func=cmd_compare)


def cmd_compare(args: argparse.Namespace) -> int:
    from shapegrasp.pipelines.compare import entry_method, run_compare
    from shapegrasp.pipelines.eval import EvalConfig

    resolve_device(args.device)
    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers must be >= 1")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    if not methods:
        raise ConfigError("--methods lists no method")
    planner_configs: dict[str, dict] = {}
    for method, path in args.planner_config:
        if method in planner_configs:
            raise ConfigError(f"--planner-config given twice for {method}")
        if method not in methods:
            raise ConfigError(f"--planner-config {method}=...: {method} is not in --methods {','.join(methods)}")
        from shapegrasp.planners.config import read_config

        planner_configs[method] = read_config(entry_method(method), path)
    base = EvalConfig(
        gripper=args.gripper,
        objects=args.objects,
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
    c = run_compare(
        base,
        methods,
        args.out,
        planner_configs=planner_configs,
        workers=args.workers,
        progress=not args.no_progress,
        skip_unavailable=args.skip_unavailable,
        save_views=args.save_views,
        save_plans=args.save_plans,
        reference=args.reference,
    )
    width = max(len(m) for m in c["methods"])
    for m in c["methods"]:
        r = c["results"][m]
        t = r["table_5_1"]
        p = r["planning_time_s"]
        med = f"{p['median']:.2f} s" if p.get("median") is not None else "-"
        print(
            f"{m:<{width}}  {r['successes']}/{r['trials']} = {r['success_rate']:.3f}  "
            f"groups mean {t['mean']:.3f} std {t['std']:.3f}  >=0.5 {t['>=0.5']:.3f}  plan median {med}"
        )
    for m, why in c["not_run"].items():
        print(f"{m:<{width}}  not run: {why}")
    if not c["identical_views"]["ok"]:
        print(f"warning: recorded views differ between methods for {len(c['identical_views']['mismatched_keys'])} trials")
    print(f"wrote {Path(args.out) / 'comparison.md'}")
    return 0
