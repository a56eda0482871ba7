"""The learned energy as a field over grasp poses: what a planner evaluates and differentiates.

The object cloud is encoded once per plan and every preshape's gripper cloud once (the ``pose``
and ``local`` variants), so an evaluation costs one small MLP pass and its backward, plus, for
``local``, one pass of the small encoder over each query's neighbourhood. The ``posed`` variant
re-encodes the posed gripper cloud of every query at every call. A model trained without the
gripper cloud (``gripper_cloud=False``) encodes no preshape; its energy ignores ``preshape``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from shapegrasp.energy.checkpoint import load_checkpoint, pretrained_path
from shapegrasp.energy.model import EnergyModel, local_inputs, pose_features
from shapegrasp.errors import CheckpointError
from shapegrasp.geometry import quaternion as Q
from shapegrasp.grippers.clouds import gripper_clouds

__all__ = ["EnergyField", "load_energy_model"]

_MODELS: dict[tuple[str, str], tuple[EnergyModel, dict, float]] = {}


def load_energy_model(path: str | None, gripper: str, device: torch.device) -> tuple[EnergyModel, dict, float]:
    """The energy model (memoised per folder and device) and the seconds its loading took."""
    folder = Path(path) if path else pretrained_path(gripper)
    if not path and not folder.is_dir():
        raise CheckpointError(
            f"no pretrained energy model ships for gripper {gripper!r}; train one with `shapegrasp train` "
            "and pass it with --config (model: PATH)"
        )
    key = (str(folder.resolve()), str(device))
    if key not in _MODELS:
        t = time.perf_counter()
        model, cfg = load_checkpoint(folder, device=device, gripper=gripper)
        _MODELS[key] = (model, cfg, time.perf_counter() - t)
        return _MODELS[key]
    model, cfg, _ = _MODELS[key]
    if cfg.get("gripper") != gripper:
        raise CheckpointError(f"model {folder} was trained for gripper {cfg.get('gripper')!r}, not {gripper!r}")
    return model, cfg, 0.0


class EnergyField:
    """The model's energy and its pose gradient for TCP-frame poses around one object.

    Args:
        model: the energy model.
        object_points: ``(N, 3)`` object cloud R (planning frame).
        com: ``(3,)`` the object's CoM estimate; poses enter the model relative to it.
        gripper: the gripper (its preshapes' clouds G feed the gripper encoder).
        seed: seeds the subsample of R the object encoder sees.
    """

    def __init__(self, model: EnergyModel, object_points: Tensor, com: Tensor, gripper, seed: int):
        self.model = model
        cfg = model.config
        dev, dt = object_points.device, next(model.parameters()).dtype
        self.dtype = dt
        self.com = com.to(dt)
        rng = np.random.default_rng(seed)
        R = object_points.detach().cpu().numpy()
        pick = rng.choice(len(R), cfg.object_points, replace=len(R) < cfg.object_points)
        obj = torch.as_tensor(R[pick], dtype=dt, device=dev) - self.com
        self.points = object_points.detach().to(dt)  # the whole cloud: the local variant's neighbourhoods
        self.support_z = self.points[:, 2].min()
        self.grip = (
            torch.as_tensor(gripper_clouds(gripper, cfg.gripper_points), dtype=dt, device=dev) if cfg.gripper_cloud else None
        )  # (P, M, 3)
        with torch.no_grad():
            self.f_obj = model.encode_object(obj[None])  # (1, F)
            # (P, F), or None: posed re-encodes per query; without the gripper cloud there is none
            self.f_grip = model.encode_gripper(self.grip) if cfg.variant in ("pose", "local") and cfg.gripper_cloud else None

    def energy(self, theta: Tensor, preshape: Tensor) -> Tensor:
        """``E (J,)`` of TCP-frame poses ``theta (J, 7)`` with preshapes ``preshape (J,)``."""
        cfg = self.model.config
        th = theta.to(self.dtype)
        tcp_rel = th[:, :3] - self.com
        q = th[:, 3:]
        f_obj = self.f_obj.expand(len(th), -1)
        f_grip = None if self.f_grip is None else self.f_grip[preshape]
        if cfg.variant == "local":
            local, ctx = local_inputs(self.points, th[:, :3], Q.to_rotmat(q), self.com, self.support_z, cfg.local_points, cfg.length_scale)
            return self.model.energy_local(f_obj, f_grip, local, ctx)
        if cfg.variant == "pose":
            return self.model.energy_from_features(f_obj, f_grip, pose_features(tcp_rel, q, cfg.length_scale))
        posed = Q.rotate(q[:, None, :], self.grip[preshape]) + tcp_rel[:, None, :]
        return self.model.energy_from_features(f_obj, self.model.encode_gripper(posed))

    def energy_and_grad(self, theta: Tensor, preshape: Tensor) -> tuple[Tensor, Tensor]:
        """``E (J,)`` and ``∂E/∂θ (J, 7)``."""
        with torch.enable_grad():
            th = theta.detach().to(self.dtype).requires_grad_(True)
            e = self.energy(th, preshape)
            (g,) = torch.autograd.grad(e.sum(), th)
        return e.detach().to(theta.dtype), g.to(theta.dtype)
