"""Training the energy model (thesis §5.3.3): contrastive pairs, ``softplus(E⁺ − E⁻)``, Adam.

Per epoch a fresh set of pairs is drawn with the chosen data-processing scheme (so localized
negatives differ between epochs), the object clouds are resampled, and train/validation loss and
the energy gap ``mean(E⁻ − E⁺)`` are logged to ``log.csv`` and drawn to ``training.png``.
Validation uses whole groups held out from training.
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from shapegrasp.energy.checkpoint import save_checkpoint
from shapegrasp.energy.model import EnergyModel, EnergyModelConfig, pose_features
from shapegrasp.geometry import quaternion as Q
from shapegrasp.grippers import Gripper
from shapegrasp.grippers.clouds import gripper_clouds
from shapegrasp.jsonsafe import jsonable
from shapegrasp.pipelines.dataset import PairConfig, Pairs, View, flange_to_tcp, make_pairs, sample_cloud

__all__ = ["TrainConfig", "train", "pair_energies"]


@dataclass(frozen=True)
class TrainConfig:
    """Training options (defaults from §5.3.3)."""

    epochs: int = 25
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-5
    val_fraction: float = 0.1  # fraction of groups held out for validation
    seed: int = 0
    threads: int | None = None  # torch threads (None: torch's default)
    pairs: PairConfig = field(default_factory=PairConfig)
    model: EnergyModelConfig = field(default_factory=EnergyModelConfig)


def _batch_inputs(views: list[View], view_idx: np.ndarray, n_obj: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    clouds = np.stack([sample_cloud(views[v].object_points, n_obj, rng) - views[v].com for v in view_idx])
    coms = np.stack([views[v].com for v in view_idx])
    return clouds, coms


def pair_energies(
    model: EnergyModel,
    views: list[View],
    pairs: Pairs,
    sel: np.ndarray,
    grip: torch.Tensor,
    tcps: np.ndarray,
    rng: np.random.Generator,
    device: torch.device,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(E⁺, E⁻)`` of the pairs ``sel``."""
    cfg = model.config
    same = bool(np.all(pairs.view[sel] == pairs.neg_view[sel]))
    pv = pairs.view[sel]
    clouds, coms = _batch_inputs(views, pv, cfg.object_points, rng)
    obj = torch.as_tensor(clouds, dtype=torch.float32, device=device)
    if same:
        f_obj_p = model.encode_object(obj)
        f_obj_n = f_obj_p
        coms_n = coms
    else:
        clouds_n, coms_n = _batch_inputs(views, pairs.neg_view[sel], cfg.object_points, rng)
        both = model.encode_object(torch.cat([obj, torch.as_tensor(clouds_n, dtype=torch.float32, device=device)]))
        f_obj_p, f_obj_n = both[: len(sel)], both[len(sel) :]

    def side(poses, pre, com):
        q = torch.as_tensor(poses[:, 3:], dtype=torch.float32, device=device)
        tcp_rel = torch.as_tensor(flange_to_tcp(poses, tcps[pre]) - com, dtype=torch.float32, device=device)
        return q, tcp_rel, torch.as_tensor(pre, device=device)

    qp, tp, prp = side(pairs.pos_pose[sel], pairs.pos_preshape[sel], coms)
    qn, tn, prn = side(pairs.neg_pose[sel], pairs.neg_preshape[sel], coms_n)
    if cfg.variant == "pose":
        f_grip = model.encode_gripper(grip)  # (P, F): every preshape once per batch
        feats_p = pose_features(tp, qp, cfg.length_scale)
        feats_n = pose_features(tn, qn, cfg.length_scale)
        e = model.energy_from_features(torch.cat([f_obj_p, f_obj_n]), torch.cat([f_grip[prp], f_grip[prn]]), torch.cat([feats_p, feats_n]))
    else:
        posed_p = Q.rotate(qp[:, None, :], grip[prp]) + tp[:, None, :]
        posed_n = Q.rotate(qn[:, None, :], grip[prn]) + tn[:, None, :]
        f_grip = model.encode_gripper(torch.cat([posed_p, posed_n]))
        e = model.energy_from_features(torch.cat([f_obj_p, f_obj_n]), f_grip)
    return e[: len(sel)], e[len(sel) :]


def _split_groups(views: list[View], fraction: float, seed: int) -> tuple[list[View], list[View]]:
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(views))
    n_val = int(round(fraction * len(views))) if len(views) > 1 else 0
    val = {int(i) for i in order[:n_val]}
    return [v for i, v in enumerate(views) if i not in val], [v for i, v in enumerate(views) if i in val]


def train(
    views: list[View],
    gripper: Gripper,
    cfg: TrainConfig,
    out_dir: str | Path,
    device: str | torch.device = "cpu",
    progress: bool = True,
    data_summary: dict | None = None,
) -> tuple[EnergyModel, list[dict]]:
    """Train on ``views``; write the checkpoint, ``log.csv`` and ``training.png`` to ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    device = torch.device(device)
    train_views, val_views = _split_groups(views, cfg.val_fraction, cfg.seed)
    model = EnergyModel(cfg.model).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    tcps = np.stack([p.tcp for p in gripper.preshapes])
    grip = torch.as_tensor(gripper_clouds(gripper, cfg.model.gripper_points), dtype=torch.float32, device=device)
    rng = np.random.default_rng(cfg.seed)
    val_pairs = (
        make_pairs(val_views, tcps, cfg.pairs, seed=10_000 + cfg.seed) if val_views and any(v.success.any() for v in val_views) else None
    )
    history: list[dict] = []
    log_path = out / "log.csv"
    with open(log_path, "w", newline="") as f:
        csv.writer(f).writerow(["epoch", "train_loss", "train_gap", "val_loss", "val_gap", "pairs", "seconds"])
    epochs = range(1, cfg.epochs + 1)
    bar = tqdm(epochs, desc="training", unit="epoch", disable=not progress)
    for epoch in bar:
        t0 = time.perf_counter()
        pairs = make_pairs(train_views, tcps, cfg.pairs, seed=cfg.seed * 1000 + epoch)
        order = rng.permutation(len(pairs))
        model.train()
        tot, gap, n = 0.0, 0.0, 0
        for s in range(0, len(order), cfg.batch_size):
            sel = order[s : s + cfg.batch_size]
            if len(sel) < 2:
                continue  # batch norm needs more than one example
            e_pos, e_neg = pair_energies(model, train_views, pairs, sel, grip, tcps, rng, device)
            loss = F.softplus(e_pos - e_neg).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            tot += float(loss.detach()) * len(sel)
            gap += float((e_neg - e_pos).detach().sum())
            n += len(sel)
        rec = {"epoch": epoch, "train_loss": tot / max(n, 1), "train_gap": gap / max(n, 1), "pairs": len(pairs)}
        rec.update(_validate(model, val_views, val_pairs, grip, tcps, cfg, device))
        rec["seconds"] = time.perf_counter() - t0
        history.append(rec)
        with open(log_path, "a", newline="") as f:
            csv.writer(f).writerow([rec[k] for k in ("epoch", "train_loss", "train_gap", "val_loss", "val_gap", "pairs", "seconds")])
        bar.set_postfix(loss=f"{rec['train_loss']:.3f}", val=f"{rec['val_loss']:.3f}" if rec["val_loss"] == rec["val_loss"] else "-")
    model.eval()
    extra = {
        "training": {
            "config": jsonable(cfg),
            "history": history,
            "train_groups": len(train_views),
            "val_groups": len(val_views),
            "data": data_summary or {},
        }
    }
    save_checkpoint(model, out, gripper.name, extra)
    from shapegrasp.reports.plots import plot_training

    plot_training(history, out / "training.png")
    return model, history


@torch.no_grad()
def _validate(model, views, pairs, grip, tcps, cfg: TrainConfig, device) -> dict:
    if pairs is None or len(pairs) == 0:
        return {"val_loss": float("nan"), "val_gap": float("nan")}
    model.eval()
    rng = np.random.default_rng(12345)
    tot, gap, n = 0.0, 0.0, 0
    for s in range(0, len(pairs), 256):
        sel = np.arange(s, min(s + 256, len(pairs)))
        e_pos, e_neg = pair_energies(model, views, pairs, sel, grip, tcps, rng, device)
        tot += float(F.softplus(e_pos - e_neg).sum())
        gap += float((e_neg - e_pos).sum())
        n += len(sel)
    return {"val_loss": tot / n, "val_gap": gap / n}
