"""Argument helpers shared by the sub-commands."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from shapegrasp.errors import ConfigError, DeviceError

if TYPE_CHECKING:
    import torch


def add_device(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", default="cpu", help="torch device: cpu (default) or cuda[:N]")


def resolve_device(name: str) -> torch.device:
    """The requested device, or a clear error when it is not available."""
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(name)
    except RuntimeError:
        raise DeviceError(f"unknown device {name!r}; use cpu or cuda") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise DeviceError("CUDA was requested (--device cuda) but no CUDA device is available")
    if dev.type not in ("cpu", "cuda"):
        raise DeviceError(f"unsupported device {name!r}; use cpu or cuda")
    return dev


def run_options(args: argparse.Namespace):
    """Checks ``--workers`` and ``--device`` of a run command and loads its ``--planner-config``
    (YAML planner options of ``--method``; None without one)."""
    resolve_device(args.device)
    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers must be >= 1")
    if not args.planner_config:
        return None
    from shapegrasp.planners.config import read_config

    return read_config(args.method, args.planner_config)
