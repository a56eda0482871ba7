"""``shapegrasp cloud show``: read a cloud (or a depth image), split off the table, draw it."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from shapegrasp.errors import ConfigError, InputFileError
from shapegrasp.io.clouds import UNITS, read_cloud, validate_cloud


def register(sub: argparse._SubParsersAction) -> None:
    c = sub.add_parser("cloud", help="inspect a point cloud or depth image")
    csub = c.add_subparsers(dest="cloud_command", metavar="ACTION", required=True)
    s = csub.add_parser("show", help="split off the table and draw the cloud from three views")
    s.add_argument("file", help="cloud (.ply .pcd .xyz .txt .csv .npy .npz) or depth image (.png .npy with --intrinsics)")
    s.add_argument("--png", required=True, help="output picture")
    s.add_argument("--units", choices=tuple(UNITS), default="m", help="unit of the file's coordinates (default m)")
    s.add_argument("--table", choices=("auto", "none", "z0"), default="auto",
                   help="auto: detect the table (default); z0: the table top is z = 0; none: no table")  # fmt: skip
    s.add_argument("--intrinsics", help="camera JSON: FILE is then a depth image (see docs/CLOUDS.md)")
    s.add_argument("--voxel", type=float, default=0.005, help="voxel size of the object cloud, metres (default 0.005)")
    s.add_argument("--crop", type=float, nargs=6, metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
                   help="keep only the points in this box (metres, after --units, in the file's frame)")  # fmt: skip
    s.set_defaults(func=cmd_show)


def _load(args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray | None]:
    """The cloud in metres and the sensor position (for a depth image) in its frame."""
    path = Path(args.file)
    if args.intrinsics:
        if args.units != "m":
            raise ConfigError("--units applies to cloud files; a depth image's unit is depth_scale in the intrinsics JSON")
        from shapegrasp.io.depth import PinholeIntrinsics, read_depth

        intr = PinholeIntrinsics.from_json(args.intrinsics)
        return validate_cloud(read_depth(path, intr), what=str(path)), intr.viewpoint
    if path.suffix.lower() == ".png":
        raise InputFileError(f"{path}: a PNG is a depth image; pass --intrinsics cam.json")
    return read_cloud(path, units=args.units), None


def cmd_show(args: argparse.Namespace) -> int:
    points, viewpoint = _load(args)
    from shapegrasp.io.prepare import prepare
    from shapegrasp.reports.plots import draw_cloud

    crop = None if args.crop is None else (args.crop[:3], args.crop[3:])
    pin = prepare(points, table=args.table, voxel=args.voxel, crop=crop, viewpoint=viewpoint)
    extent = points.max(axis=0) - points.min(axis=0)
    obj_extent = pin.object_points.max(axis=0) - pin.object_points.min(axis=0)
    frame = "planning frame: z up, table top at z = 0" if pin.has_table else "input frame"
    title = f"{Path(args.file).name}: object R {len(pin.object_points)} points, scene C {len(pin.scene_points)} ({frame})"
    # C (object + table) in grey, R coloured on top: the table is what is left grey.
    path = draw_cloud(pin.object_points, args.png, table=pin.scene_points, title=title)
    print(f"input      {pin.n_input} points, extent {_cm(extent)}")
    print(f"table      {'found' if pin.has_table else 'none'} (--table {args.table})")
    print(f"object R   {len(pin.object_points)} points ({pin.voxel * 1000:g} mm voxels), extent {_cm(obj_extent)}")
    print(f"narrowest  {pin.narrowest_width * 100:.1f} cm")
    print(f"scene C    {len(pin.scene_points)} points (object + table)")
    print(f"wrote {path}")
    return 0


def _cm(v: np.ndarray) -> str:
    return " x ".join(f"{x * 100:.1f}" for x in v) + " cm"
