"""``shapegrasp serve``: a long-running grasp server that keeps grippers, SDFs and energy models
loaded (docs/SERVER.md).

Transport: ZeroMQ (pyzmq). A ROUTER socket takes requests from any number of clients (REQ
sockets, or DEALER sockets that send the empty delimiter frame first); one loop answers them one
at a time in the order they arrived, so requests queue inside ZeroMQ while a plan runs. Multipart
messages carry the JSON header and the raw array bytes side by side (a 1 280 × 720 depth image is
1.8 MB of uint16, not 5 MB of JSON), every language has a ZeroMQ binding, and nothing needs a web
framework. A reply to a client that went away is dropped by ZeroMQ; the server goes on.

Safe by default: it binds to 127.0.0.1 unless told otherwise, and then needs a shared token
(``--token``, compared in constant time); messages are parsed as JSON and raw little-endian arrays
only (:mod:`shapegrasp.service.protocol`); sizes, point counts and planner budgets are limited; a
gripper or energy model is loaded from a file on the server only with ``--allow-files``; any
error, including one of ours, becomes an error reply and never stops the loop.
"""

from __future__ import annotations

import hmac
import logging
import os
import resource
import sys
import threading
import time
import uuid
from collections import OrderedDict
from typing import Any

import numpy as np

from shapegrasp import __version__
from shapegrasp.errors import ConfigError, ShapegraspError
from shapegrasp.service.protocol import VERSION, Limits, ProtocolError, decode, encode, error_header

__all__ = ["GraspServer", "LOCALHOST"]

log = logging.getLogger("shapegrasp.serve")

LOCALHOST = ("127.0.0.1", "localhost", "::1")
PREPARE_KEYS = {"table", "voxel", "crop", "viewpoint", "units", "max_scene_points", "target"}
HEADER_KEYS = {
    "v",
    "op",
    "id",
    "token",
    "gripper",
    "method",
    "seed",
    "config",
    "check_fit",
    "prepare",
    "intrinsics",
    "arrays",
    "warm_start",
}
ZMQ_SLACK = 1024 * 1024  # bytes per frame beyond the request limit before ZeroMQ drops the peer


def _rss_mb() -> float:
    """Resident set size now (Linux /proc), else the peak, MB."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


class GraspServer:
    """The grasp server: bind in the constructor, then :meth:`serve_forever` (or :meth:`start`).

    Args:
        host, port: where to listen (port 0: a free port, see :attr:`port`).
        token: shared secret every request must carry; required when ``host`` is not localhost.
        limits: request size, point-count and planner-budget limits.
        device: torch device the planners run on.
        allow_files: accept gripper descriptions and energy-model folders named by path.
        preload: gripper names loaded before the first request.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 5557,
        token: str | None = None,
        limits: Limits | None = None,
        device: str = "cpu",
        allow_files: bool = False,
        preload: tuple[str, ...] = (),
    ):
        import zmq

        if host not in LOCALHOST and not token:
            raise ConfigError(f"listening on {host} beyond this machine needs a shared token (--token or SHAPEGRASP_TOKEN)")
        self.limits = limits or Limits()
        self.token = token or None
        self.device = device
        self.allow_files = allow_files
        self.host = host
        self._grippers: dict[str, Any] = {}
        self._kept: OrderedDict[str, Any] = OrderedDict()
        self.started = time.time()
        self.counts = {"requests": 0, "plans": 0, "status": 0, "errors": 0}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        for name in preload:
            self._gripper(name)
        self._ctx = zmq.Context()
        self._sock = self._ctx.socket(zmq.ROUTER)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.MAXMSGSIZE, self.limits.max_request_bytes + ZMQ_SLACK)
        addr = f"tcp://{'[' + host + ']' if ':' in host else host}"
        if host == "::1":
            self._sock.setsockopt(zmq.IPV6, 1)
        try:
            if port == 0:
                self.port = self._sock.bind_to_random_port(addr)
            else:
                self._sock.bind(f"{addr}:{int(port)}")
                self.port = int(port)
        except zmq.ZMQError as e:
            self.close()
            raise ConfigError(f"cannot listen on {host}:{port}: {e}") from None

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    # -- the loop ----------------------------------------------------------------------------
    def serve_forever(self, max_requests: int | None = None) -> None:
        """Answer requests in arrival order until :meth:`stop` (or ``max_requests`` answered)."""
        import zmq

        poller = zmq.Poller()
        poller.register(self._sock, zmq.POLLIN)
        while not self._stop.is_set():
            if not dict(poller.poll(100)):
                continue
            try:
                frames = self._sock.recv_multipart(copy=False)
            except zmq.ZMQError:  # pragma: no cover - a socket error on receive: keep serving
                continue
            frames = [f.buffer for f in frames]
            ident = bytes(frames[0])
            # REQ clients put an empty delimiter between their identity and the message
            envelope = [ident, b""] if len(frames) > 1 and len(frames[1]) == 0 else [ident]
            body = frames[len(envelope) :]
            reply = self.handle(body)
            try:
                self._sock.send_multipart([*envelope, *reply], flags=zmq.NOBLOCK)
            except zmq.ZMQError:  # the client went away or its queue is full: drop the reply
                pass
            if max_requests is not None and self.counts["requests"] >= max_requests:
                break

    def start(self) -> "GraspServer":
        """Serve in a background thread (tests, embedding in a robot program)."""
        self._thread = threading.Thread(target=self.serve_forever, name="shapegrasp-serve", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=30)
            self._thread = None

    def close(self) -> None:
        self.stop()
        sock = getattr(self, "_sock", None)
        if sock is not None:
            sock.close(0)
        ctx = getattr(self, "_ctx", None)
        if ctx is not None:
            ctx.term()
        self._sock = None

    def __enter__(self) -> "GraspServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- one request -------------------------------------------------------------------------
    def handle(self, frames: list) -> list[bytes]:
        """The reply frames of one request; never raises."""
        self.counts["requests"] += 1
        t0 = time.perf_counter()
        request_id = None
        try:
            header, arrays = decode(frames, self.limits)
            request_id = header.get("id")
            if request_id is not None and not isinstance(request_id, (str, int, float)):
                request_id = None
                raise ProtocolError("'id' must be a string or a number")
            self._authorise(header)
            unknown = set(header) - HEADER_KEYS
            if unknown:
                raise ProtocolError(f"unknown request field(s) {sorted(unknown)}")
            op = header.get("op")
            if op == "status":
                self.counts["status"] += 1
                reply = {"v": VERSION, "ok": True, "id": request_id, "op": "status", "status": self.status()}
            elif op == "plan":
                reply = self._plan(header, arrays)
                reply["id"] = request_id
                self.counts["plans"] += 1
            else:
                raise ProtocolError(f"unknown op {op!r}; use plan or status")
            reply["server_time"] = time.perf_counter() - t0
            return encode(reply)
        except ShapegraspError as e:
            self.counts["errors"] += 1
            return encode(error_header(e, request_id))
        except MemoryError:
            self.counts["errors"] += 1
            return encode(error_header(ProtocolError("out of memory while serving the request"), request_id))
        except Exception as e:  # a bug of ours: answer, log, keep serving
            self.counts["errors"] += 1
            log.exception("internal error while serving a request")
            return encode(error_header(RuntimeError(f"internal server error: {type(e).__name__}: {e}"), request_id))

    def _authorise(self, header: dict) -> None:
        if self.token is None:
            return
        given = header.get("token")
        if not isinstance(given, str) or not hmac.compare_digest(given.encode(), self.token.encode()):
            raise ProtocolError("missing or wrong token")

    def status(self) -> dict[str, Any]:
        from shapegrasp.planners import methods

        models = []
        field = sys.modules.get("shapegrasp.energy.field")
        if field is not None:
            models = sorted({str(k[0]) for k in getattr(field, "_MODELS", {})})
        return {
            "version": __version__,
            "protocol": VERSION,
            "uptime_s": time.time() - self.started,
            "requests": self.counts["requests"],
            "served": self.counts["plans"],
            "status_requests": self.counts["status"],
            "errors": self.counts["errors"],
            "grippers_loaded": sorted(self._grippers),
            "energy_models_loaded": models,
            "methods": list(methods()),
            "device": self.device,
            "kept_plans": len(self._kept),
            "limits": self.limits.to_dict(),
            "token_required": self.token is not None,
            "rss_mb": round(_rss_mb(), 1),
        }

    def _gripper(self, name: Any):
        from shapegrasp.grippers import load_gripper
        from shapegrasp.grippers.description import BUILTIN

        if not isinstance(name, str) or not name:
            raise ProtocolError("'gripper' must be a gripper name")
        if name not in self._grippers:
            builtin = name in BUILTIN or (name.startswith("robosuite:") and "/" not in name and ".." not in name)
            if not builtin and not self.allow_files:
                raise ProtocolError(f"gripper {name!r}: only built-in grippers are served ({', '.join(BUILTIN)}); start with --allow-files")
            self._grippers[name] = load_gripper(name, progress=False)
        return self._grippers[name]

    def _points(self, header: dict, arrays: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray | None]:
        from shapegrasp.io.clouds import units_scale, validate_cloud

        lim = self.limits
        intr = header.get("intrinsics")
        if intr is not None:
            from shapegrasp.io.depth import PinholeIntrinsics, cloud_from_depth

            if set(arrays) != {"depth"}:
                raise ProtocolError("a request with 'intrinsics' carries one array, 'depth' (H, W)")
            depth = arrays["depth"]
            if depth.ndim != 2:
                raise ProtocolError(f"'depth' must be an (H, W) image, got shape {list(depth.shape)}")
            if depth.size > lim.max_points:
                raise ProtocolError(f"depth image of {depth.size} pixels exceeds the server's limit of {lim.max_points}")
            K = PinholeIntrinsics.from_dict(intr, source="intrinsics")
            if depth.dtype == np.uint16:
                metres = depth.astype(np.float64) * (K.depth_scale if K.depth_scale is not None else 0.001)
            else:
                metres = depth.astype(np.float64) * (K.depth_scale if K.depth_scale is not None else 1.0)
            return validate_cloud(cloud_from_depth(metres, K), "depth image"), np.asarray(K.viewpoint, dtype=np.float64)
        if set(arrays) != {"points"}:
            raise ProtocolError("a plan request carries one array, 'points' (N, 3), or 'depth' with 'intrinsics'")
        pts = arrays["points"]
        if pts.dtype == np.uint16:
            raise ProtocolError("'points' must be float32 or float64")
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ProtocolError(f"'points' must be an (N, 3) array, got shape {list(pts.shape)}")
        if len(pts) > lim.max_points:
            raise ProtocolError(f"{len(pts)} points exceed the server's limit of {lim.max_points}")
        units = (header.get("prepare") or {}).get("units", "m")
        scale = units_scale(units) if isinstance(units, str) else None
        if scale is None:
            raise ProtocolError("prepare.units must be m, cm or mm")
        return validate_cloud(pts.astype(np.float64) * scale, "points"), None

    def _prepare_options(self, header: dict, viewpoint: np.ndarray | None) -> dict[str, Any]:
        opts = header.get("prepare") or {}
        if not isinstance(opts, dict):
            raise ProtocolError("'prepare' must be an object")
        unknown = set(opts) - PREPARE_KEYS
        if unknown:
            raise ProtocolError(f"unknown prepare option(s) {sorted(unknown)}; known: {sorted(PREPARE_KEYS)}")
        out: dict[str, Any] = {}
        table = opts.get("table", "auto")
        if isinstance(table, dict):
            try:
                out["table"] = (np.asarray(table["normal"], dtype=np.float64).reshape(3), float(table["d"]))
            except (KeyError, TypeError, ValueError):
                raise ProtocolError("prepare.table as a plane is {'normal': [nx, ny, nz], 'd': d}") from None
        elif table in ("auto", "none", "z0"):
            out["table"] = table
        else:
            raise ProtocolError("prepare.table must be auto, none, z0 or {'normal': [..], 'd': ..}")
        for key, n in (("crop", 6), ("viewpoint", 3), ("target", 3)):
            v = opts.get(key)
            if v is None:
                continue
            try:
                a = np.asarray(v, dtype=np.float64).reshape(n)
            except (TypeError, ValueError):
                raise ProtocolError(f"prepare.{key} must be {n} numbers") from None
            if not np.isfinite(a).all():
                raise ProtocolError(f"prepare.{key} must be finite")
            out[key] = (a[:3], a[3:]) if key == "crop" else a
        if "viewpoint" not in out and viewpoint is not None:
            out["viewpoint"] = viewpoint
        for key in ("voxel",):
            if key in opts:
                v = opts[key]
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.001 <= v <= 0.05:
                    raise ProtocolError("prepare.voxel must be a number between 0.001 and 0.05 m")
                out[key] = float(v)
        if "max_scene_points" in opts:
            v = opts["max_scene_points"]
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 20_000:
                raise ProtocolError("prepare.max_scene_points must be an integer between 1 and 20000")
            out["max_scene_points"] = v
        return out

    def _check_budget(self, method: str, cfg: Any, gripper) -> None:
        lim = self.limits
        init = getattr(cfg, "init", None)
        particles = 0
        if init is not None:
            from shapegrasp.planners.problem import effective_init

            per = effective_init(cfg, gripper).per_preshape
            particles = per * (1 if method in ("hybrid", "energy") else len(gripper.preshapes))
        if hasattr(cfg, "surface_points"):  # antipodal: seeds x rotations, both closing directions
            particles = cfg.surface_points * cfg.approach_rotations * 2
        if hasattr(cfg, "samples"):
            particles = cfg.samples
        iterations = int(getattr(cfg, "iterations", 0) or 0)
        warm = getattr(cfg, "warm", None)
        if warm is not None:
            iterations = max(iterations, warm.sgd_iterations, warm.motion_iterations)
        if particles > lim.max_particles:
            raise ProtocolError(f"the config asks for {particles} candidates; this server allows {lim.max_particles}")
        if iterations > lim.max_iterations:
            raise ProtocolError(f"the config asks for {iterations} iterations; this server allows {lim.max_iterations}")
        if getattr(cfg, "model", None) is not None and not self.allow_files:
            raise ProtocolError("config.model names a file on the server; start the server with --allow-files to allow it")

    def _plan(self, header: dict, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
        from shapegrasp.io.prepare import prepare
        from shapegrasp.planners import plan
        from shapegrasp.planners.registry import REGISTRY

        method = header.get("method", "as-icp")
        if not isinstance(method, str):
            raise ProtocolError("'method' must be a method name")
        spec = REGISTRY.get(method)
        config = header.get("config")
        if config is not None and not isinstance(config, dict):
            raise ProtocolError("'config' must be an object of planner options")
        gripper = self._gripper(header.get("gripper", "franka"))
        cfg = spec.config(config, gripper)
        self._check_budget(method, cfg, gripper)
        seed = header.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
            raise ProtocolError("'seed' must be a non-negative integer")
        check_fit = header.get("check_fit", True)
        if not isinstance(check_fit, bool):
            raise ProtocolError("'check_fit' must be true or false")
        warm = header.get("warm_start")
        state = None
        if warm is not None:
            if not isinstance(warm, str) or warm not in self._kept:
                raise ProtocolError(
                    f"warm_start: no kept plan {warm!r} (the server keeps the last {self.limits.keep_plans} sgd-icp/as-icp plans)"
                )
            state = self._kept[warm]
            self._kept.move_to_end(warm)
        points, viewpoint = self._points(header, arrays)
        t0 = time.perf_counter()
        inp = prepare(points, seed=seed, **self._prepare_options(header, viewpoint))
        t_prep = time.perf_counter() - t0
        result = plan(inp, gripper, method=method, config=cfg, device=self.device, seed=seed, check_fit=check_fit, warm_start=state)
        result.timing = {"prepare": t_prep, **result.timing}
        plan_id = uuid.uuid4().hex
        result.plan_id = plan_id
        if result.particles is not None:
            self._kept[plan_id] = result.particles
            while len(self._kept) > self.limits.keep_plans:
                self._kept.popitem(last=False)
        return {"v": VERSION, "ok": True, "op": "plan", "plan_id": plan_id, "result": result.to_dict()}
