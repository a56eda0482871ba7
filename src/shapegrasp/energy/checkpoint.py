"""Energy-model checkpoints: ``model.safetensors`` (weights) + ``config.json`` (architecture,
gripper, training record) in one folder."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from shapegrasp.energy.model import EnergyModel, EnergyModelConfig
from shapegrasp.errors import CheckpointError, ConfigError

__all__ = ["save_checkpoint", "load_checkpoint", "pretrained_path", "FORMAT"]

FORMAT = "shapegrasp.energy/1"
WEIGHTS = "model.safetensors"
CONFIG = "config.json"


def _flush_subnormal(t: torch.Tensor) -> torch.Tensor:
    """Subnormal floats set to zero (others unchanged).

    Weight decay leaves the weights of dead units at subnormal magnitudes (< 1.2e-38 in float32);
    they change no output measurably, but CPU arithmetic on subnormals is slow: 1 731 of them in
    the shipped model made its energy gradient 4-5x slower than the same network without them.
    """
    if not t.is_floating_point():
        return t
    return torch.where(t.abs() < torch.finfo(t.dtype).tiny, torch.zeros_like(t), t)


def save_checkpoint(model: EnergyModel, folder: str | Path, gripper: str, extra: dict[str, Any] | None = None) -> Path:
    """Write weights and config; ``extra`` (training record, data summary) goes into the config."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    state = {k: _flush_subnormal(v.detach().cpu()).contiguous() for k, v in model.state_dict().items()}
    save_file(state, str(folder / WEIGHTS), metadata={"format": FORMAT})
    cfg = {"format": FORMAT, "gripper": gripper, "model": model.config.to_dict(), **(extra or {})}
    (folder / CONFIG).write_text(json.dumps(cfg, indent=2))
    return folder


def load_checkpoint(folder: str | Path, device: str | torch.device = "cpu", gripper: str | None = None) -> tuple[EnergyModel, dict]:
    """Load a checkpoint folder; clear errors for a missing, corrupt or mismatched one.

    Args:
        gripper: when given, the checkpoint must have been trained for this gripper.

    Returns:
        the model in eval mode on ``device`` and the config dict. Subnormal weights are read as 0
        (see :func:`_flush_subnormal`); every other value is loaded exactly.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise CheckpointError(f"model folder not found: {folder}")
    try:
        cfg = json.loads((folder / CONFIG).read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{folder} has no {CONFIG}; is it a shapegrasp model folder?") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"corrupt {folder / CONFIG}: {e}") from None
    if cfg.get("format") != FORMAT:
        raise CheckpointError(f"{folder} is not a {FORMAT} checkpoint (format {cfg.get('format')!r})")
    if gripper is not None and cfg.get("gripper") != gripper:
        raise CheckpointError(f"model {folder} was trained for gripper {cfg.get('gripper')!r}, not {gripper!r}")
    try:
        model = EnergyModel(EnergyModelConfig.from_dict(cfg.get("model", {})))
    except (TypeError, ValueError, ConfigError) as e:
        raise CheckpointError(f"bad model config in {folder / CONFIG}: {e}") from None
    try:
        state = load_file(str(folder / WEIGHTS))
    except FileNotFoundError:
        raise CheckpointError(f"{folder} has no {WEIGHTS}") from None
    except (SafetensorError, OSError, ValueError, RuntimeError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"corrupt weights {folder / WEIGHTS}: {first}") from None
    own = model.state_dict()
    # checkpoints written when the per-point layers were 1x1 convolutions: (out, in, 1) weights
    state = {k: v[..., 0] if k in own and v.dim() == 3 and v.shape[-1] == 1 and own[k].dim() == 2 else v for k, v in state.items()}
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:
        raise CheckpointError(
            f"weights in {folder} do not match the model config: {len(missing)} missing, {len(unexpected)} unexpected tensors"
        )
    bad = [k for k in own if own[k].shape != state[k].shape]
    if bad:
        raise CheckpointError(f"weights in {folder} do not match the model config: shape of {bad[0]} differs")
    model.load_state_dict({k: _flush_subnormal(v) for k, v in state.items()})
    return model.to(device).eval(), cfg


def pretrained_path(gripper: str = "franka") -> Path:
    """Folder of the model shipped with the package for ``gripper``."""
    return Path(str(resources.files("shapegrasp.energy") / "pretrained" / gripper))
