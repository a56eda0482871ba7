"""``shapegrasp serve``: the grasp server (docs/SERVER.md)."""

from __future__ import annotations

import argparse
import os
import signal

from shapegrasp.cli.common import add_device, resolve_device
from shapegrasp.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "serve",
        help="a long-running grasp server for robot programs (ZeroMQ; shapegrasp.client.Client)",
        description="Keep grippers, SDFs and energy models loaded and answer plan requests in order (docs/SERVER.md).",
    )
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=5557, help="TCP port (default 5557)")
    p.add_argument(
        "--token",
        default=os.environ.get("SHAPEGRASP_TOKEN"),
        help="shared secret every request must carry (default: $SHAPEGRASP_TOKEN); required beyond localhost",
    )
    p.add_argument("--preload", default="franka", help="comma-separated grippers to load before the first request (default franka)")
    p.add_argument("--max-request-mb", type=float, default=64.0, help="largest request accepted, MB (default 64)")
    p.add_argument("--max-points", type=int, default=2_000_000, help="most points (or depth pixels) per request (default 2 000 000)")
    p.add_argument("--keep-plans", type=int, default=64, help="plans kept for warm starts (default 64)")
    p.add_argument("--allow-files", action="store_true", help="accept gripper descriptions and energy models named by a path")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    add_device(p)
    p.set_defaults(func=cmd_serve)


def cmd_serve(args: argparse.Namespace) -> int:
    from shapegrasp.service.protocol import Limits
    from shapegrasp.service.server import GraspServer

    if not 0 <= args.port <= 65535:
        raise ConfigError(f"--port must be between 0 and 65535, got {args.port}")
    if not args.max_request_mb > 0 or args.max_points < 1 or args.keep_plans < 1:
        raise ConfigError("--max-request-mb, --max-points and --keep-plans must be positive")
    if args.threads is not None:
        if args.threads < 1:
            raise ConfigError("--threads must be at least 1")
        import torch

        torch.set_num_threads(args.threads)
    device = str(resolve_device(args.device))
    limits = Limits(max_request_bytes=int(args.max_request_mb * 2**20), max_points=args.max_points, keep_plans=args.keep_plans)
    preload = tuple(n.strip() for n in args.preload.split(",") if n.strip())
    server = GraspServer(
        args.host, args.port, token=args.token, limits=limits, device=device, allow_files=args.allow_files, preload=preload
    )
    # Ctrl-C and a plain `kill` (SIGTERM: docker stop, systemd) both stop the loop cleanly, also
    # when the server was started in the background, where the shell leaves SIGINT ignored.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _interrupt)
    print(
        f"shapegrasp serve: listening on tcp://{server.address} (grippers loaded: {', '.join(preload) or 'none'}; "
        f"token {'required' if server.token else 'not required'}); Ctrl-C or SIGTERM stops",
        flush=True,
    )
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
        print(f"shapegrasp serve: stopped after {server.counts['requests']} requests ({server.counts['errors']} errors)", flush=True)
    return 0


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt
