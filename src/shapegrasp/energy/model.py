"""The energy-based grasp model (thesis §5.3.2, Figure 5.1).

Two PointNet encoders — one for the object cloud, one for the gripper cloud — each five 1×1
convolutions with batch norm and ReLU, a global max pool, then FC + LayerNorm + ReLU to a
64-d feature. The features are concatenated and scored by an MLP of three FC layers (batch norm,
ReLU) with a linear energy output. Low energy = good grasp.

Three variants of how the grasp pose θ enters (SPEC: "Pitfalls"):

* ``posed`` — the thesis's model: the gripper cloud is posed by θ in the object frame before it is
  encoded, so every particle needs its own PointNet pass (about 176 k multiply-adds per point for
  the 3→64→64→128→256→512 encoder).
* ``pose`` — the object cloud is encoded once per plan and each preshape's gripper cloud once (in
  its own TCP frame); the pose enters the MLP as features (TCP position relative to the CoM and
  the rotation's first two columns). The energy of 300 particles and its gradient then cost a few
  small matrix products per iteration, which is what keeps the hybrid planner inside its budget.
* ``local`` — ``pose``'s two encoders, plus what lies between the fingers: the ``local_points``
  object points nearest the TCP, in the grasp's own frame, through a third, smaller PointNet, and
  the grasp's context in its own frame (the CoM, the up direction, the height above the object's
  lowest point). A global feature of the whole cloud cannot tell a rim grasp from one that closes
  on air a centimetre away; the local cloud can, and it moves with θ, so ``∂E/∂θ`` follows the
  surface. Cost per particle: one pass of the small encoder over ``local_points`` points.

``gripper_cloud=False`` is the thesis's ablation "training without the gripper point cloud"
(§5.4, Figure 5.3, top row): no gripper encoder, and the MLP sees the object feature and the pose
features (``pose``), or those of ``local`` less the gripper feature. The preshape then does not
enter the energy at all. ``posed`` has no pose input but the posed gripper cloud, so it needs it.

Clouds are expressed relative to the object's centre-of-mass estimate, in metres, scaled by
``1 / length_scale`` so that the network sees numbers of order one.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import Tensor, nn

from shapegrasp.errors import ConfigError
from shapegrasp.geometry import quaternion as Q

__all__ = ["EnergyModelConfig", "PointNetEncoder", "EnergyModel", "pose_features", "local_inputs", "VARIANTS"]

VARIANTS = ("pose", "posed", "local")


@dataclass(frozen=True)
class EnergyModelConfig:
    """Architecture of the energy model (defaults from §5.3.2)."""

    variant: str = "pose"  # "pose" (encode once, pose into the MLP), "posed" (thesis: encode the posed gripper cloud), "local"
    conv_widths: tuple[int, ...] = (64, 64, 128, 128, 256)  # the five 1x1 convolutions of each encoder (see docs/ENERGY.md)
    feature_dim: int = 64  # encoder output (FC + LayerNorm + ReLU)
    mlp_widths: tuple[int, ...] = (256, 256, 128)  # three FC layers with batch norm and ReLU
    object_points: int = 256  # points of the object cloud fed to the encoder
    gripper_points: int = 128  # points of the gripper cloud fed to the encoder
    length_scale: float = 0.1  # metres per network unit
    local_points: int = 32  # local variant: object points nearest the TCP, in the grasp frame
    local_widths: tuple[int, ...] = (32, 64)  # local variant: the local encoder's per-point layers
    gripper_cloud: bool = True  # False: no gripper encoder (thesis Fig. 5.3 top row, "without the gripper point cloud")

    def __post_init__(self) -> None:
        if not isinstance(self.gripper_cloud, bool):
            raise ConfigError(f"gripper_cloud must be true or false, not {self.gripper_cloud!r}")
        if self.variant == "posed" and not self.gripper_cloud:
            raise ConfigError("the posed variant needs the gripper cloud (the pose enters only through it); use variant pose or local")

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @staticmethod
    def from_dict(d: dict) -> "EnergyModelConfig":
        fields = EnergyModelConfig.__dataclass_fields__
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k in fields}
        return EnergyModelConfig(**kw)


class PointNetEncoder(nn.Module):
    """Shared per-point MLP (the thesis's 1×1 convolutions, as linear layers over all points at
    once: the same function, 3-4× faster on a CPU) + max pool + FC/LayerNorm/ReLU. Permutation
    invariant."""

    def __init__(self, widths: tuple[int, ...], out_dim: int, in_dim: int = 3):
        super().__init__()
        layers: list[nn.Module] = []
        c = in_dim
        for w in widths:
            layers += [nn.Linear(c, w), nn.BatchNorm1d(w), nn.ReLU(inplace=True)]
            c = w
        self.convs = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Linear(c, out_dim), nn.LayerNorm(out_dim), nn.ReLU(inplace=True))

    def forward(self, points: Tensor) -> Tensor:
        """``points (B, N, 3)`` → features ``(B, out_dim)``."""
        B, N, C = points.shape
        x = self.convs(points.reshape(B * N, C)).view(B, N, -1)
        return self.head(x.max(dim=1).values)


def pose_features(tcp_rel: Tensor, q: Tensor, length_scale: float) -> Tensor:
    """``(…, 9)``: TCP position relative to the CoM (scaled) and the rotation's first two columns."""
    R = Q.to_rotmat(q)
    return torch.cat([tcp_rel / length_scale, R[..., :, 0], R[..., :, 1]], dim=-1)


LOCAL_CONTEXT = 7  # local variant: CoM (3) and up direction (3) in the grasp frame, height above the lowest object point (1)


def local_inputs(
    points: Tensor, tcp: Tensor, R: Tensor, com: Tensor, support_z: Tensor, k: int, length_scale: float
) -> tuple[Tensor, Tensor]:
    """The local variant's inputs of grasps with TCP positions ``tcp (B, 3)`` and rotations ``R (B, 3, 3)``.

    Args:
        points: ``(B, N, 3)`` each grasp's object cloud (pad with far-away points), or ``(N, 3)``
            shared by all; the ``k`` nearest the TCP are taken (repeated when fewer exist).
        com: ``(B, 3)`` or ``(3,)`` CoM estimates; ``support_z``: ``(B,)`` or scalar, the height of
            the object's lowest point (the table under a single view).

    Returns:
        ``(B, k, 3)`` local points in the grasp frame and ``(B, 7)`` context, both scaled by
        ``1 / length_scale``. Differentiable in ``tcp`` and ``R`` (the choice of neighbours is not).
    """
    B = tcp.shape[0]
    shared = points.dim() == 2
    n = points.shape[-2]
    with torch.no_grad():
        if shared:
            d = torch.cdist(tcp.detach(), points)  # (B, N)
        else:
            d = ((points - tcp.detach()[:, None, :]) ** 2).sum(-1)
        idx = torch.topk(d, min(k, n), dim=1, largest=False).indices  # (B, k')
        if idx.shape[1] < k:
            idx = idx[:, torch.arange(k, device=idx.device) % idx.shape[1]]
    near = points[idx] if shared else torch.gather(points, 1, idx[..., None].expand(-1, -1, 3))  # (B, k, 3)
    local = torch.einsum("bki,bij->bkj", near - tcp[:, None, :], R)  # Rᵀ (p − t), row form
    up = R[:, 2, :]  # Rᵀ e_z
    com_local = torch.einsum("bi,bij->bj", com.expand(B, 3) - tcp, R)
    height = tcp[:, 2:3] - torch.as_tensor(support_z, dtype=tcp.dtype, device=tcp.device).expand(B)[:, None]
    ctx = torch.cat([com_local / length_scale, up, height / length_scale], dim=-1)
    return local / length_scale, ctx


class EnergyModel(nn.Module):
    """``E(object cloud, grasp)``; see the module docstring for the variants and ``gripper_cloud``."""

    def __init__(self, config: EnergyModelConfig = EnergyModelConfig()):
        super().__init__()
        if config.variant not in VARIANTS:
            raise ValueError(f"unknown variant {config.variant!r}")
        self.config = config
        self.object_encoder = PointNetEncoder(config.conv_widths, config.feature_dim)
        self.gripper_encoder: PointNetEncoder | None = (
            PointNetEncoder(config.conv_widths, config.feature_dim) if config.gripper_cloud else None
        )
        d_in = (2 if config.gripper_cloud else 1) * config.feature_dim
        d_in += {"pose": 9, "posed": 0, "local": config.feature_dim + LOCAL_CONTEXT}[config.variant]
        if config.variant == "local":
            self.local_encoder = PointNetEncoder(config.local_widths, config.feature_dim)
        layers: list[nn.Module] = []
        for w in config.mlp_widths:
            layers += [nn.Linear(d_in, w), nn.BatchNorm1d(w), nn.ReLU(inplace=True)]
            d_in = w
        layers.append(nn.Linear(d_in, 1))
        self.energy_head = nn.Sequential(*layers)

    # -- pieces, so the planner can cache the expensive parts ---------------------------------
    def encode_object(self, object_rel: Tensor) -> Tensor:
        """``(B, N, 3)`` object points relative to the CoM (m) → ``(B, F)``."""
        return self.object_encoder(object_rel / self.config.length_scale)

    def encode_gripper(self, gripper_pts: Tensor) -> Tensor | None:
        """``(B, M, 3)`` gripper points (m): in the TCP frame for ``pose``, posed relative to the CoM for ``posed``
        → ``(B, F)``; ``None`` for a model without the gripper cloud (``gripper_cloud=False``)."""
        if self.gripper_encoder is None:
            return None
        return self.gripper_encoder(gripper_pts / self.config.length_scale)

    def _grip_part(self, f_grip: Tensor | None) -> list[Tensor]:
        if (f_grip is None) != (self.gripper_encoder is None):
            raise ValueError(
                "gripper features given to a model without the gripper cloud"
                if f_grip is not None
                else "this model needs the gripper features (encode_gripper)"
            )
        return [] if f_grip is None else [f_grip]

    def energy_from_features(self, f_obj: Tensor, f_grip: Tensor | None, pose_feat: Tensor | None = None) -> Tensor:
        """Energies ``(B,)`` from ``f_obj (B, F)``, ``f_grip (B, F)`` (``None`` without the gripper
        cloud) and, for ``pose``, :func:`pose_features` ``(B, 9)``."""
        parts = [f_obj, *self._grip_part(f_grip)] + ([] if pose_feat is None else [pose_feat])
        return self.energy_head(torch.cat(parts, dim=-1)).squeeze(-1)

    def energy_local(self, f_obj: Tensor, f_grip: Tensor | None, local: Tensor, ctx: Tensor) -> Tensor:
        """Local variant: energies ``(B,)`` from the encoded object ``(B, F)`` and preshape ``(B, F)``
        (``None`` without the gripper cloud), and :func:`local_inputs` ``(B, k, 3)``, ``(B, 7)``."""
        parts = [f_obj, *self._grip_part(f_grip), self.local_encoder(local), ctx]
        return self.energy_head(torch.cat(parts, dim=-1)).squeeze(-1)

    # -- the whole model ----------------------------------------------------------------------
    def forward(self, object_rel: Tensor, gripper_tcp: Tensor, tcp_rel: Tensor, q: Tensor, support_z: Tensor | None = None) -> Tensor:
        """Energies ``(B,)``.

        Args:
            object_rel: ``(B, N, 3)`` object points relative to the CoM, m.
            gripper_tcp: ``(B, M, 3)`` the preshape's gripper cloud in its TCP frame, m (unused
                without the gripper cloud).
            tcp_rel: ``(B, 3)`` TCP position relative to the CoM, m.
            q: ``(B, 4)`` grasp rotation (wxyz) in the object frame.
            support_z: local variant: ``(B,)`` height of the lowest object point relative to the
                CoM (default: the lowest of ``object_rel``); the local cloud is taken from ``object_rel``.
        """
        f_obj = self.encode_object(object_rel)
        if self.config.variant == "local":
            sz = object_rel[..., 2].amin(1) if support_z is None else support_z
            zero = torch.zeros_like(tcp_rel)
            local, ctx = local_inputs(object_rel, tcp_rel, Q.to_rotmat(q), zero, sz, self.config.local_points, self.config.length_scale)
            return self.energy_local(f_obj, self.encode_gripper(gripper_tcp), local, ctx)
        if self.config.variant == "pose":
            f_grip = self.encode_gripper(gripper_tcp)
            return self.energy_from_features(f_obj, f_grip, pose_features(tcp_rel, q, self.config.length_scale))
        posed = Q.rotate(q[:, None, :], gripper_tcp) + tcp_rel[:, None, :]
        return self.energy_from_features(f_obj, self.encode_gripper(posed))
