"""Entry point of the ``shapegrasp`` command.

Each sub-command lives in its own module of this package and exposes ``register(subparsers)``,
which adds its parser and sets ``func`` to a callable taking the parsed arguments. User mistakes
raise :class:`shapegrasp.errors.ShapegraspError`; they are printed as one line and exit with code 2.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from shapegrasp import __version__
from shapegrasp.errors import ShapegraspError

# Modules that contribute sub-commands, in the order they are listed in --help.
COMMAND_MODULES = (
    "shapegrasp.cli.demo_cmd",
    "shapegrasp.cli.gripper_cmd",
    "shapegrasp.cli.cloud_cmd",
    "shapegrasp.cli.plan_cmd",
    "shapegrasp.cli.export_cmd",
    "shapegrasp.cli.sim_cmd",
    "shapegrasp.cli.energy_cmd",
    "shapegrasp.cli.compare_cmd",
    "shapegrasp.cli.clear_cmd",
    "shapegrasp.cli.serve_cmd",
    "shapegrasp.cli.view_cmd",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="shapegrasp",
        description="Grasp synthesis from point clouds by rigid shape matching, with a MuJoCo grasp harness.",
    )
    parser.add_argument("--version", action="version", version=f"shapegrasp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        rc = args.func(args)
    except ShapegraspError as e:
        print(f"shapegrasp: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("shapegrasp: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # Output piped into a program that stopped reading (e.g. `| head`).
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
