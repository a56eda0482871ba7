"""The grasp server's wire format (docs/SERVER.md), shared by the server and the client.

A message is a ZeroMQ multipart message: one UTF-8 JSON header frame, then one frame of raw
little-endian bytes per array the header lists. Nothing is ever unpickled or evaluated: the
header is parsed as JSON, and array frames become numpy arrays through ``np.frombuffer`` with a
dtype from a fixed allow-list and a shape the header states and the byte count must match.

Request header::

    {"v": 1, "op": "plan" | "status", "id": <echoed>, "token": "<shared secret, if the server has one>",
     "gripper": "franka", "method": "as-icp", "seed": 0, "config": {...}, "check_fit": true,
     "prepare": {"table": "auto", "voxel": 0.005, "crop": [x0, y0, z0, x1, y1, z1], "viewpoint": [x, y, z]},
     "intrinsics": {"fx": .., "fy": .., "cx": .., "cy": .., "width": .., "height": .., "depth_scale": ..},
     "arrays": [{"name": "points", "dtype": "<f4", "shape": [N, 3]}],
     "warm_start": "<plan_id of an earlier reply>"}

Reply header: ``{"v": 1, "ok": true, "id": .., "op": .., "plan_id": .., "result": <plan JSON>}``
or ``{"v": 1, "ok": false, "id": .., "error": {"type": "CloudError", "message": "one line"}}``.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from shapegrasp.errors import ShapegraspError

__all__ = [
    "VERSION",
    "DTYPES",
    "ProtocolError",
    "Limits",
    "encode",
    "decode",
    "error_header",
]

VERSION = 1
# dtypes an array frame may have (little-endian): clouds float32/float64, depth images also uint16
DTYPES = {"<f4": np.dtype("<f4"), "<f8": np.dtype("<f8"), "<u2": np.dtype("<u2")}
MAX_ARRAYS = 4  # array frames per message
MAX_DIMS = 3


class ProtocolError(ShapegraspError):
    """A malformed or refused message (the server answers it with an error reply)."""


@dataclass(frozen=True)
class Limits:
    """What the server accepts (``shapegrasp serve --max-request-mb ... --max-points ...``)."""

    max_request_bytes: int = 64 * 1024 * 1024  # all frames of a request together
    max_header_bytes: int = 1024 * 1024  # the JSON header frame
    max_points: int = 2_000_000  # points of a cloud, pixels of a depth image
    max_particles: int = 20_000  # candidates a planner config may ask for
    max_iterations: int = 2_000  # iterations a planner config may ask for
    keep_plans: int = 64  # plans whose particles are kept for warm starts (oldest dropped first)

    def __post_init__(self) -> None:
        for k, v in asdict(self).items():
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"Limits.{k} must be a positive integer, got {v!r}")

    def to_dict(self) -> dict[str, int]:
        return asdict(self)


def _finite_json(obj: Any) -> Any:
    """JSON with NaN/inf as null (JSON has no such numbers)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_json(v) for v in obj]
    return obj


def encode(header: dict[str, Any], arrays: dict[str, np.ndarray] | None = None) -> list[bytes]:
    """Frames of one message: the header (with an ``arrays`` list added) and the raw arrays."""
    header = dict(header)
    frames: list[bytes] = []
    specs = []
    for name, a in (arrays or {}).items():
        a = np.asarray(a)
        if a.dtype.kind == "f":
            a = a.astype("<f8" if a.dtype.itemsize == 8 else "<f4", copy=False)
        elif a.dtype == np.uint16:
            a = a.astype("<u2", copy=False)
        else:
            raise ProtocolError(f"array {name!r}: dtype {a.dtype} cannot be sent (float32, float64 or uint16)")
        a = np.ascontiguousarray(a)
        specs.append({"name": name, "dtype": a.dtype.str, "shape": list(a.shape)})
        frames.append(a.tobytes())
    header["arrays"] = specs
    header.setdefault("v", VERSION)
    return [json.dumps(_finite_json(header), allow_nan=False).encode(), *frames]


def decode(frames: list[bytes | memoryview], limits: Limits | None = None) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The header and arrays of a message; :class:`ProtocolError` (one line) for anything malformed."""
    lim = limits or Limits()
    if not frames:
        raise ProtocolError("empty message")
    total = sum(len(memoryview(f)) for f in frames)
    if total > lim.max_request_bytes:
        raise ProtocolError(f"request of {total / 2**20:.1f} MB exceeds the server's limit of {lim.max_request_bytes / 2**20:.1f} MB")
    raw = bytes(frames[0])
    if len(raw) > lim.max_header_bytes:
        raise ProtocolError(f"header of {len(raw)} bytes exceeds the limit of {lim.max_header_bytes}")
    try:
        header = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ProtocolError(f"the header frame is not UTF-8 JSON ({type(e).__name__})") from None
    if not isinstance(header, dict):
        raise ProtocolError(f"the header must be a JSON object, got {type(header).__name__}")
    v = header.get("v", VERSION)
    if v != VERSION:
        raise ProtocolError(f"protocol version {v!r} is not supported (this server speaks {VERSION})")
    specs = header.get("arrays", [])
    if not isinstance(specs, list) or len(specs) > MAX_ARRAYS:
        raise ProtocolError(f"'arrays' must be a list of at most {MAX_ARRAYS} array descriptions")
    if len(specs) != len(frames) - 1:
        raise ProtocolError(f"the header describes {len(specs)} array(s) but the message has {len(frames) - 1} data frame(s)")
    arrays: dict[str, np.ndarray] = {}
    for spec, frame in zip(specs, frames[1:]):
        if not isinstance(spec, dict):
            raise ProtocolError("each entry of 'arrays' must be an object with name, dtype and shape")
        name, dtype, shape = spec.get("name"), spec.get("dtype"), spec.get("shape")
        if not isinstance(name, str) or not name or name in arrays:
            raise ProtocolError("each array needs a unique string 'name'")
        if dtype not in DTYPES:
            raise ProtocolError(f"array {name!r}: dtype {dtype!r} is not allowed; use one of {', '.join(DTYPES)}")
        if (
            not isinstance(shape, list)
            or not 1 <= len(shape) <= MAX_DIMS
            or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape)
        ):
            raise ProtocolError(f"array {name!r}: shape must be a list of 1 to {MAX_DIMS} non-negative integers")
        count = math.prod(shape)
        if count > 3 * lim.max_points:
            raise ProtocolError(f"array {name!r} of shape {shape} exceeds the server's limit of {lim.max_points} points")
        nbytes = count * DTYPES[dtype].itemsize
        buf = memoryview(frame)
        if len(buf) != nbytes:
            raise ProtocolError(f"array {name!r}: {len(buf)} bytes, but {dtype} of shape {shape} needs {nbytes}")
        arrays[name] = np.frombuffer(buf, dtype=DTYPES[dtype]).reshape(shape)
    return header, arrays


def error_header(exc: BaseException, request_id: Any = None) -> dict[str, Any]:
    """The reply header of a failed request: the error's type and its first line."""
    msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return {"v": VERSION, "ok": False, "id": request_id, "error": {"type": type(exc).__name__, "message": msg}}
