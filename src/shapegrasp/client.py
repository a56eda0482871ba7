"""A small client of ``shapegrasp serve`` (docs/SERVER.md).

    from shapegrasp.client import Client

    with Client("localhost:5557") as c:
        result = c.plan(points, gripper="franka", method="as-icp")      # a PlanResult
        again = c.plan(new_points, warm_start=result)                   # re-plan from its particles
        print(c.status()["served"])

It imports neither torch nor MuJoCo: a robot program that only asks for grasps stays light.
"""

from __future__ import annotations

import itertools
import os
from typing import Any

import numpy as np

from shapegrasp.errors import ShapegraspError
from shapegrasp.service.protocol import ProtocolError, decode, encode

__all__ = ["Client", "ServerError"]


class ServerError(ShapegraspError):
    """The server answered with an error (its type and message), or did not answer in time."""

    def __init__(self, message: str, kind: str = "ServerError"):
        super().__init__(message)
        self.kind = kind


class Client:
    """Requests to a grasp server, answered in order.

    Args:
        address: ``host:port`` (``tcp://`` optional).
        token: the server's shared token (default: ``SHAPEGRASP_TOKEN`` from the environment).
        timeout: seconds to wait for a reply before :class:`ServerError`.
    """

    def __init__(self, address: str = "localhost:5557", token: str | None = None, timeout: float = 60.0):
        import zmq

        self._zmq = zmq
        self.address = address if address.startswith("tcp://") else f"tcp://{address}"
        self.token = token if token is not None else os.environ.get("SHAPEGRASP_TOKEN")
        self.timeout = float(timeout)
        self._ctx = zmq.Context.instance()
        self._ids = itertools.count(1)
        self._sock = None
        self._connect()

    def _connect(self) -> None:
        zmq = self._zmq
        self._sock = self._ctx.socket(zmq.REQ)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.connect(self.address)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close(0)
            self._sock = None

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def request(self, header: dict[str, Any], arrays: dict[str, np.ndarray] | None = None) -> dict[str, Any]:
        """Send one request and return the reply header (raises :class:`ServerError` on an error reply)."""
        zmq = self._zmq
        if self._sock is None:
            self._connect()
        header = {**header, "id": next(self._ids)}
        if self.token:
            header["token"] = self.token
        self._sock.send_multipart(encode(header, arrays))
        if not self._sock.poll(int(self.timeout * 1000), zmq.POLLIN):
            # a REQ socket that lost its reply cannot send again: start a fresh one
            self.close()
            raise ServerError(f"no reply from {self.address} within {self.timeout:g} s")
        try:
            reply, _ = decode(self._sock.recv_multipart())
        except ProtocolError as e:
            raise ServerError(f"malformed reply from {self.address}: {e}") from None
        if not reply.get("ok"):
            err = reply.get("error") or {}
            raise ServerError(str(err.get("message", "the server refused the request")), str(err.get("type", "ServerError")))
        return reply

    def status(self) -> dict[str, Any]:
        """What the server has loaded and how many requests it has served."""
        return self.request({"op": "status"})["status"]

    def plan(
        self,
        points: np.ndarray | None = None,
        gripper: str = "franka",
        method: str = "as-icp",
        config: dict[str, Any] | None = None,
        seed: int = 0,
        table: str | tuple = "auto",
        viewpoint=None,
        voxel: float | None = None,
        crop=None,
        units: str = "m",
        check_fit: bool = True,
        warm_start=None,
        depth: np.ndarray | None = None,
        intrinsics: dict[str, Any] | Any | None = None,
        target=None,
    ):
        """Plan grasps on the server; returns a :class:`~shapegrasp.planners.result.PlanResult`.

        Give ``points`` ``(N, 3)`` (metres, or ``units``), or a ``depth`` image ``(H, W)``
        (float metres, or uint16 in units of the intrinsics' ``depth_scale``, default 1 mm) with
        its ``intrinsics`` (a dict or a :class:`~shapegrasp.io.depth.PinholeIntrinsics`). The
        other options are those of ``shapegrasp plan``. ``warm_start``: a result this server
        returned (or its ``plan_id``): re-plan from its particles. ``target``: a point ``(3,)``
        on or near the object to grasp in a cluttered scene (the others become obstacles).
        """
        from shapegrasp.planners.result import PlanResult

        prep: dict[str, Any] = {"units": units}
        if isinstance(table, str):
            prep["table"] = table
        else:
            normal, d = table
            prep["table"] = {"normal": [float(v) for v in np.asarray(normal).reshape(3)], "d": float(d)}
        if viewpoint is not None:
            prep["viewpoint"] = [float(v) for v in np.asarray(viewpoint).reshape(3)]
        if voxel is not None:
            prep["voxel"] = float(voxel)
        if crop is not None:
            prep["crop"] = [float(v) for v in np.asarray(crop, dtype=np.float64).reshape(6)]
        if target is not None:
            prep["target"] = [float(v) for v in np.asarray(target, dtype=np.float64).reshape(3)]
        header: dict[str, Any] = {
            "op": "plan",
            "gripper": gripper,
            "method": method,
            "seed": int(seed),
            "check_fit": bool(check_fit),
            "config": config or {},
            "prepare": prep,
        }
        if warm_start is not None:
            header["warm_start"] = warm_start if isinstance(warm_start, str) else getattr(warm_start, "plan_id", None)
            if header["warm_start"] is None:
                raise ServerError("warm_start: the result has no plan_id (it was not planned by a server)")
        if depth is not None:
            if points is not None:
                raise ServerError("give points or a depth image, not both")
            if intrinsics is None:
                raise ServerError("a depth image needs its intrinsics")
            header["intrinsics"] = intrinsics if isinstance(intrinsics, dict) else intrinsics.to_dict()
            arrays = {"depth": np.asarray(depth)}
        else:
            if points is None:
                raise ServerError("give points (N, 3) or a depth image with intrinsics")
            arrays = {"points": np.asarray(points)}
        reply = self.request(header, arrays)
        result = PlanResult.from_dict(reply["result"])
        result.plan_id = reply.get("plan_id")
        return result
