"""``shapegrasp datagen``, ``shapegrasp train`` and ``shapegrasp energy-map`` (thesis chapter 5)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

from shapegrasp.cli.common import add_device, resolve_device
from shapegrasp.errors import ConfigError

if TYPE_CHECKING:
    from shapegrasp.energy.model import EnergyModelConfig


def register(sub: argparse._SubParsersAction) -> None:
    d = sub.add_parser(
        "datagen",
        help="render views, propose grasps (planners, perturbations) and label them in the harness (HDF5, resumable)",
        description="Training data for the energy model (§5.3.1). A killed run resumes where it stopped.",
    )
    d.add_argument("--gripper", default="franka")
    d.add_argument("--objects", default="train", help="split name (train|val|test) or comma-separated object names")
    d.add_argument("--out", required=True, help="HDF5 file (created or resumed)")
    d.add_argument("--grasps-per-view", type=int, default=30)
    d.add_argument(
        "--sources",
        default="as-icp:0.35,sgd-icp:0.15,antipodal:0.15,perturb:0.35",
        help="where the grasps come from, NAME:SHARE,...: planner methods and 'perturb' (perturbed successful grasps)",
    )
    d.add_argument("--no-rescale", action="store_true", help="keep objects at their size (default: scaled to fit the gripper)")
    d.add_argument("--yaws", type=float, nargs="+", default=[0.0, 90.0, 180.0, 270.0], help="object orientations, degrees")
    d.add_argument("--max-objects", type=int, help="only the first N objects of the list")
    d.add_argument("--elevations", type=float, nargs="+", default=[20.0, 50.0], help="camera elevations, degrees")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--workers", type=int, help="local worker processes (default: all cores)")
    d.add_argument("--ray", metavar="ADDRESS", help="run the views as Ray tasks on this cluster (e.g. 127.0.0.1:6379)")
    d.add_argument("--limit", type=int, help="stop after this many new views (for sittings)")
    d.set_defaults(func=cmd_datagen)

    t = sub.add_parser("train", help="train the energy model on a datagen file")
    t.add_argument("--data", required=True, nargs="+", help="datagen HDF5 file(s)")
    t.add_argument("--out", required=True, help="output model folder")
    t.add_argument("--scheme", default="group", choices=["raw", "balanced", "localized", "group"], help="data processing (§5.4.1)")
    t.add_argument(
        "--variant",
        choices=["pose", "posed", "local"],
        help="pose into the MLP (fast), posed gripper cloud (thesis), or pose plus the object points between the fingers (default)",
    )
    t.add_argument("--object-points", type=int, help="object points the object encoder sees (default 256)")
    t.add_argument(
        "--no-gripper-cloud",
        action="store_true",
        help="no gripper encoder: the energy sees the object and the pose only (thesis Fig. 5.3 top row; not with --variant posed)",
    )
    t.add_argument(
        "--encoder-width",
        type=int,
        metavar="N",
        help="width of the last per-point layer of the object and gripper encoders (default 256; Table 5.1's 'Ours 512': 512)",
    )
    t.add_argument(
        "--init",
        metavar="MODEL",
        help="start from this model's weights and architecture instead of random ones (fine-tuning; the thesis's "
        "Dataset-2 bootstrap): a model folder, or 'pretrained' for the model shipped for the gripper",
    )
    t.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    t.add_argument("--eval-data", nargs="+", help="datagen file(s) of held-out objects: report how the model ranks their grasps")
    t.add_argument("--epochs", type=int, default=25)
    t.add_argument(
        "--keep-last", action="store_true", help="keep the last epoch's weights (default: the epoch with the lowest validation loss)"
    )
    t.add_argument("--batch-size", type=int, default=64)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--positives-per-group", type=int, default=24)
    t.add_argument(
        "--hard-negatives",
        type=float,
        default=1.0,
        help="share of negatives that are real failures of the same view (0-1; the shipped model: 1, the thesis: 0)",
    )
    t.add_argument("--objects", help="restrict to these objects (split name or comma-separated)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--gripper", help="gripper the data is for (default: the one recorded in the file)")
    add_device(t)
    t.set_defaults(func=cmd_train)

    e = sub.add_parser("energy-map", help="draw the energy over a slice of poses around an object (Figure 5.3)")
    e.add_argument("--cloud", help="point cloud file (z-up, table at z=0 unless --table auto); default: a bundled view")
    e.add_argument("--object", help="render a partial view of this object in the harness instead")
    e.add_argument("--gripper", default="franka")
    e.add_argument("--model", help="energy model folder (default: the shipped one)")
    e.add_argument("--table", default="z0", help="auto, none or z0 (default z0)")
    e.add_argument("--height", type=float, help="TCP height above the table of the top-down slice, m (default: the CoM's)")
    e.add_argument("--extent", type=float, default=0.12, help="half width of the x-y slice, m")
    e.add_argument("--resolution", type=int, default=61)
    e.add_argument("--preshape", type=int, default=0, help="preshape index of the gripper cloud")
    e.add_argument("--yaw", type=float, default=0.0, help="gripper yaw about the vertical, degrees")
    e.add_argument("--png", required=True)
    e.add_argument("--json", help="also write the grid of energies")
    add_device(e)
    e.set_defaults(func=cmd_energy_map)


def cmd_datagen(args: argparse.Namespace) -> int:
    from shapegrasp.data.objects import resolve_objects
    from shapegrasp.pipelines.datagen import DatagenConfig, generate

    objects = resolve_objects(args.objects)
    if args.max_objects:
        objects = objects[: args.max_objects]
    cfg = DatagenConfig(
        gripper=args.gripper,
        yaws=tuple(args.yaws),
        elevations=tuple(args.elevations),
        grasps_per_view=args.grasps_per_view,
        sources=_parse_sources(args.sources),
        seed=args.seed,
        rescale=not args.no_rescale,
    )
    summary = generate(cfg, objects, args.out, workers=args.workers, ray_address=args.ray, limit=args.limit)
    print(
        f"{args.out}: {summary['views']} views of {summary['objects']} objects, {summary['grasps']} labelled grasps "
        f"({summary['successes']} successful); {summary['new_views']} new views in {summary['seconds']:.0f} s"
    )
    return 0


def _parse_sources(text: str) -> tuple[tuple[str, float], ...]:
    out = []
    for item in filter(None, (t.strip() for t in text.split(","))):
        name, sep, share = item.partition(":")
        try:
            out.append((name.strip(), float(share) if sep else 1.0))
        except ValueError:
            raise ConfigError(f"--sources: {item!r} is not NAME:SHARE") from None
    if not out:
        raise ConfigError("--sources names no source")
    return tuple(out)


def cmd_train(args: argparse.Namespace) -> int:
    from shapegrasp.grippers import load_gripper
    from shapegrasp.pipelines.dataset import PairConfig, load_views
    from shapegrasp.pipelines.train import TrainConfig, train

    model_cfg = None if args.init else _model_config(args)  # with --init: the initial model's, once the gripper is known
    only = None
    if args.objects:
        from shapegrasp.data.objects import resolve_objects

        only = {o.replace("/", "__") for o in resolve_objects(args.objects)}
    views, grippers = [], set()
    for path in args.data:
        v, meta = load_views(path, only)
        views += v
        grippers.add(meta.get("config", {}).get("gripper", "franka"))
    if not views:
        raise ConfigError("no complete views in the data (or none of the requested objects)")
    if len(grippers) > 1 and not args.gripper:
        raise ConfigError(f"the data files were made for different grippers {sorted(grippers)}; pass --gripper")
    gripper = load_gripper(args.gripper or grippers.pop())
    init = None
    if args.init:
        from shapegrasp.energy.checkpoint import pretrained_path

        init = pretrained_path(gripper.name) if args.init == "pretrained" else Path(args.init)
        model_cfg = _init_config(args, init, gripper.name)
    cfg = TrainConfig(
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        pairs=PairConfig(scheme=args.scheme, positives_per_group=args.positives_per_group, hard_negatives=args.hard_negatives),
        threads=args.threads,
        keep_best=not args.keep_last,
        model=model_cfg,
        init=str(init) if init else None,
    )
    n_grasps = sum(len(v.success) for v in views)
    n_pos = sum(int(v.success.sum()) for v in views)
    summary = {
        "files": [str(p) for p in args.data],
        "views": len(views),
        "grasps": n_grasps,
        "successes": n_pos,
        "objects": len({v.object for v in views}),
        "scheme": args.scheme,
    }
    eval_views = []
    for path in args.eval_data or []:
        eval_views += load_views(path)[0]
    model, history = train(views, gripper, cfg, args.out, device=resolve_device(args.device), data_summary=summary)
    kept_epoch = json.loads((Path(args.out) / "config.json").read_text())["training"]["kept_epoch"]
    kept = history[kept_epoch - 1]
    print(
        f"{'fine-tuned' if init else 'trained'} {model_cfg.variant} model{'' if model_cfg.gripper_cloud else ' without the gripper cloud'} on {len(views)} views ({n_pos} of {n_grasps} grasps successful), scheme {args.scheme}: "
        f"kept epoch {kept['epoch']} of {len(history)}: train loss {kept['train_loss']:.3f}, validation loss {kept['val_loss']:.3f}, energy gap {kept['val_gap']:.3f}"
    )
    if eval_views:
        from shapegrasp.pipelines.train import record_evaluation

        rep = record_evaluation(model, eval_views, gripper, args.out, [str(p) for p in args.eval_data])
        top = ", ".join(f"{k}: {v:.3f}" for k, v in rep["top1"].items())
        print(f"held-out ranking ({rep['views']} views): AUC {rep['auc']:.3f}; top-1 of AS-ICP's proposals by score - w*E, w = {top}")
    print(f"wrote {args.out}/model.safetensors, config.json, log.csv, training.png")
    return 0


def _model_config(args: argparse.Namespace) -> EnergyModelConfig:
    """The energy model's architecture from ``train``'s options (checked before any data is read)."""
    from shapegrasp.energy.model import EnergyModelConfig

    kw = {"variant": args.variant or "local", "object_points": args.object_points or 256, "gripper_cloud": not args.no_gripper_cloud}
    if args.encoder_width is not None:
        if args.encoder_width < 8:
            raise ConfigError(f"--encoder-width must be at least 8, not {args.encoder_width}")
        kw["conv_widths"] = EnergyModelConfig.conv_widths[:-1] + (args.encoder_width,)
    return EnergyModelConfig(**kw)


def _init_config(args: argparse.Namespace, folder: Path, gripper: str) -> EnergyModelConfig:
    """The architecture of the ``--init`` model (trained for ``gripper``); the architecture
    options may only repeat it."""
    from shapegrasp.energy.checkpoint import load_checkpoint

    cfg = load_checkpoint(folder, gripper=gripper)[0].config
    asked = {
        "--variant": (args.variant, cfg.variant),
        "--object-points": (args.object_points, cfg.object_points),
        "--encoder-width": (args.encoder_width, cfg.conv_widths[-1]),
        "--no-gripper-cloud": (True if args.no_gripper_cloud else None, not cfg.gripper_cloud),
    }
    for flag, (value, own) in asked.items():
        if value is not None and value != own:
            raise ConfigError(f"{flag} differs from the architecture of the --init model {folder} ({own}); drop it")
    return cfg


def cmd_energy_map(args: argparse.Namespace) -> int:
    import numpy as np

    from shapegrasp.io.prepare import prepare
    from shapegrasp.pipelines.energy_map import energy_slice
    from shapegrasp.reports.plots import draw_energy_map

    if args.object:
        from shapegrasp.grippers import load_gripper
        from shapegrasp.pipelines.eval import prepare_object
        from shapegrasp.sim.camera import CameraConfig, render_depth
        from shapegrasp.sim.scene import Scene

        g = load_gripper(args.gripper)
        obj, _, _ = prepare_object(args.object, g)
        scene = Scene(obj, g)
        scene.reset(0.0)
        view = render_depth(scene, CameraConfig(), seed=0)
        points, viewpoint, title = view.points, view.camera_position, args.object
    elif args.cloud:
        from shapegrasp.io.clouds import read_cloud

        points, viewpoint, title = read_cloud(args.cloud), None, Path(args.cloud).name
    else:
        from shapegrasp.data.bundled import bundled_cloud

        points, viewpoint, title = bundled_cloud()
    inp = prepare(np.asarray(points), table=args.table, viewpoint=viewpoint)
    grid = energy_slice(
        inp,
        args.gripper,
        model=args.model,
        height=args.height,
        extent=args.extent,
        resolution=args.resolution,
        preshape=args.preshape,
        yaw_deg=args.yaw,
        device=resolve_device(args.device),
    )
    draw_energy_map(inp, grid, args.png, title=f"energy, top-down slice: {title}")
    print(f"energy range {grid['energy'].min():.3f} .. {grid['energy'].max():.3f} at TCP height {grid['height']:.3f} m; wrote {args.png}")
    if args.json:
        Path(args.json).write_text(json.dumps({k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in grid.items()}))
    return 0
