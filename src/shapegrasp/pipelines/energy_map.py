"""The energy landscape of the model on a slice of poses (thesis Figure 5.3).

Top-down grasps (approach straight down, a fixed yaw) with the TCP on a grid over the object at a
fixed height: the energy of each, drawn over the object's top view. Blue is low energy
(favourable), red high. Poses where the hand collides with the cloud are hatched.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from shapegrasp.geometry.sampling import look_at_rotation

__all__ = ["energy_slice"]


def energy_slice(
    inp,
    gripper="franka",
    model: str | None = None,
    height: float | None = None,
    extent: float = 0.12,
    resolution: int = 61,
    preshape: int = 0,
    yaw_deg: float = 0.0,
    device: torch.device | str = "cpu",
) -> dict:
    """Energies of top-down TCP poses on an x-y grid (planning frame) at ``height``."""
    from shapegrasp.energy.field import EnergyField, load_energy_model
    from shapegrasp.grippers import Gripper, load_gripper
    from shapegrasp.planners.config import InitConfig
    from shapegrasp.planners.problem import build_problem
    from shapegrasp.planners.select import grasp_free

    g = gripper if isinstance(gripper, Gripper) else load_gripper(gripper)
    device = torch.device(device)
    net, _, _ = load_energy_model(model, g.name, device)
    pb = build_problem(inp, g, InitConfig(per_preshape=1, top_down=0), 256, device, 0)
    ef = EnergyField(net, pb.object_points, pb.com, pb.gripper, 0)
    com = np.asarray(inp.com)
    z = float(com[2] if height is None else height)
    xs = com[0] + np.linspace(-extent, extent, resolution)
    ys = com[1] + np.linspace(-extent, extent, resolution)
    X, Y = np.meshgrid(xs, ys)  # (H, W)
    n = X.size
    down = torch.tensor([[0.0, 0.0, -1.0]], dtype=torch.float64)
    q = look_at_rotation(down, torch.tensor([math.radians(yaw_deg)], dtype=torch.float64)).expand(n, 4)
    t = torch.as_tensor(np.stack([X.ravel(), Y.ravel(), np.full(n, z)], 1))
    theta = torch.cat([t, q], 1).to(pb.dtype).to(device)
    pre = torch.full((n,), int(preshape), dtype=torch.long, device=device)
    with torch.no_grad():
        e = torch.cat([ef.energy(theta[s : s + 4096], pre[s : s + 4096]) for s in range(0, n, 4096)])
    _, free = grasp_free(pb, theta, pre, pregrasp=False)
    return {
        "x": xs,
        "y": ys,
        "energy": e.cpu().numpy().reshape(X.shape),
        "free": free.cpu().numpy().reshape(X.shape),
        "height": z,
        "yaw_deg": float(yaw_deg),
        "preshape": g.preshapes[int(preshape)].name,
    }
