"""Training the energy model (thesis §5.3.3): contrastive pairs, ``softplus(E⁺ − E⁻)``, Adam.

Per epoch a fresh set of pairs is drawn with the chosen data-processing scheme (so localized
negatives differ between epochs), the object clouds are resampled, and train/validation loss and
the energy gap ``mean(E⁻ − E⁺)`` are logged to ``log.csv`` and drawn to ``training.png``.
Validation uses whole groups held out from training.
"""

from __future__ import annotations

import csv
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from shapegrasp.energy.checkpoint import load_checkpoint, save_checkpoint
from shapegrasp.energy.model import EnergyModel, EnergyModelConfig, local_inputs, pose_features
from shapegrasp.errors import ConfigError
from shapegrasp.geometry import quaternion as Q
from shapegrasp.grippers import Gripper
from shapegrasp.grippers.clouds import gripper_clouds
from shapegrasp.jsonsafe import jsonable
from shapegrasp.pipelines.dataset import PairConfig, Pairs, View, flange_to_tcp, make_pairs, sample_cloud

__all__ = ["TrainConfig", "train", "pair_energies", "view_energies", "ranking_report", "record_evaluation"]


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
    keep_best: bool = True  # the checkpoint is the epoch with the lowest validation loss (else the last)
    init: str | None = None  # a checkpoint folder to start from (fine-tuning); its architecture must be ``model``
    pairs: PairConfig = field(default_factory=PairConfig)
    model: EnergyModelConfig = field(default_factory=EnergyModelConfig)


def _batch_inputs(views: list[View], view_idx: np.ndarray, n_obj: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    clouds = np.stack([sample_cloud(views[v].object_points, n_obj, rng) - views[v].com for v in view_idx])
    coms = np.stack([views[v].com for v in view_idx])
    return clouds, coms


class LocalClouds:
    """Every view's whole object cloud relative to its CoM, padded with far-away points, and the
    height of its lowest point: what the local variant draws each grasp's neighbourhood from."""

    FAR = 1e3  # m: padding that is never among a TCP's nearest points

    def __init__(self, views: list[View], device: torch.device):
        n = max((len(v.object_points) for v in views), default=1)
        pts = np.full((len(views), n, 3), self.FAR, dtype=np.float32)
        support = np.zeros(len(views), dtype=np.float32)
        for i, v in enumerate(views):
            rel = v.object_points - v.com
            pts[i, : len(rel)] = rel
            support[i] = rel[:, 2].min() if len(rel) else 0.0
        self.points = torch.as_tensor(pts, device=device)
        self.support = torch.as_tensor(support, device=device)


def _preshape_features(model: EnergyModel, grip: torch.Tensor, pre_p: torch.Tensor, pre_n: torch.Tensor) -> torch.Tensor | None:
    """``(2B, F)`` gripper features of the positives' then the negatives' preshapes (every preshape's
    cloud ``grip (P, M, 3)`` encoded once per batch); ``None`` for a model without the gripper cloud."""
    f_grip = model.encode_gripper(grip)  # (P, F)
    return None if f_grip is None else torch.cat([f_grip[pre_p], f_grip[pre_n]])


def pair_energies(
    model: EnergyModel,
    views: list[View],
    pairs: Pairs,
    sel: np.ndarray,
    grip: torch.Tensor,
    tcps: np.ndarray,
    rng: np.random.Generator,
    device: torch.device,
    local: LocalClouds | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(E⁺, E⁻)`` of the pairs ``sel`` (``local``: the views' :class:`LocalClouds`, for the local variant)."""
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
    if cfg.variant == "local":
        if local is None:
            local = LocalClouds(views, device)
        vi = torch.as_tensor(np.concatenate([pv, pairs.neg_view[sel]]), device=device)
        t = torch.cat([tp, tn])
        loc, ctx = local_inputs(
            local.points[vi],
            t,
            Q.to_rotmat(torch.cat([qp, qn])),
            torch.zeros_like(t),
            local.support[vi],
            cfg.local_points,
            cfg.length_scale,
        )
        e = model.energy_local(torch.cat([f_obj_p, f_obj_n]), _preshape_features(model, grip, prp, prn), loc, ctx)
    elif cfg.variant == "pose":
        feats_p = pose_features(tp, qp, cfg.length_scale)
        feats_n = pose_features(tn, qn, cfg.length_scale)
        e = model.energy_from_features(
            torch.cat([f_obj_p, f_obj_n]), _preshape_features(model, grip, prp, prn), torch.cat([feats_p, feats_n])
        )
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
    if cfg.init:
        start, _ = load_checkpoint(cfg.init, gripper=gripper.name)
        if start.config != cfg.model:
            raise ConfigError(f"the architecture of the initial model {cfg.init} differs from the one asked for")
        model.load_state_dict(start.state_dict())
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    tcps = np.stack([p.tcp for p in gripper.preshapes])
    grip = torch.as_tensor(gripper_clouds(gripper, cfg.model.gripper_points), dtype=torch.float32, device=device)
    rng = np.random.default_rng(cfg.seed)
    local_train = LocalClouds(train_views, device) if cfg.model.variant == "local" else None
    local_val = LocalClouds(val_views, device) if cfg.model.variant == "local" and val_views else None
    val_pairs = (
        make_pairs(val_views, tcps, cfg.pairs, seed=10_000 + cfg.seed) if val_views and any(v.success.any() for v in val_views) else None
    )
    history: list[dict] = []
    best: tuple[float, int, dict] | None = None  # (validation loss, epoch, weights)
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
            e_pos, e_neg = pair_energies(model, train_views, pairs, sel, grip, tcps, rng, device, local_train)
            loss = F.softplus(e_pos - e_neg).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            tot += float(loss.detach()) * len(sel)
            gap += float((e_neg - e_pos).detach().sum())
            n += len(sel)
        rec = {"epoch": epoch, "train_loss": tot / max(n, 1), "train_gap": gap / max(n, 1), "pairs": len(pairs)}
        rec.update(_validate(model, val_views, val_pairs, grip, tcps, cfg, device, local_val))
        rec["seconds"] = time.perf_counter() - t0
        history.append(rec)
        with open(log_path, "a", newline="") as f:
            csv.writer(f).writerow([rec[k] for k in ("epoch", "train_loss", "train_gap", "val_loss", "val_gap", "pairs", "seconds")])
        bar.set_postfix(loss=f"{rec['train_loss']:.3f}", val=f"{rec['val_loss']:.3f}" if rec["val_loss"] == rec["val_loss"] else "-")
        if cfg.keep_best and math.isfinite(rec["val_loss"]) and (best is None or rec["val_loss"] < best[0]):
            best = (rec["val_loss"], epoch, {k: v.detach().clone() for k, v in model.state_dict().items()})
    if best is not None:
        model.load_state_dict(best[2])
    model.eval()
    extra = {
        "training": {
            "config": jsonable(cfg),
            "kept_epoch": best[1] if best is not None else cfg.epochs,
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
def _validate(model, views, pairs, grip, tcps, cfg: TrainConfig, device, local=None) -> dict:
    if pairs is None or len(pairs) == 0:
        return {"val_loss": float("nan"), "val_gap": float("nan")}
    model.eval()
    rng = np.random.default_rng(12345)
    tot, gap, n = 0.0, 0.0, 0
    for s in range(0, len(pairs), 256):
        sel = np.arange(s, min(s + 256, len(pairs)))
        e_pos, e_neg = pair_energies(model, views, pairs, sel, grip, tcps, rng, device, local)
        tot += float(F.softplus(e_pos - e_neg).sum())
        gap += float((e_neg - e_pos).sum())
        n += len(sel)
    return {"val_loss": tot / n, "val_gap": gap / n}


@torch.no_grad()
def view_energies(model: EnergyModel, view: View, gripper: Gripper, seed: int = 0) -> np.ndarray:
    """The model's energy of every labelled grasp of a view, as a planner would evaluate it."""
    from shapegrasp.energy.field import EnergyField

    model.eval()
    dt = next(model.parameters()).dtype
    dev = next(model.parameters()).device
    tcps = np.stack([p.tcp for p in gripper.preshapes])
    ef = EnergyField(
        model, torch.as_tensor(view.object_points, dtype=dt, device=dev), torch.as_tensor(view.com, dtype=dt, device=dev), gripper, seed
    )
    theta = np.concatenate([flange_to_tcp(view.poses, tcps[view.preshape]), view.poses[:, 3:]], axis=1)
    return ef.energy(torch.as_tensor(theta, dtype=dt, device=dev), torch.as_tensor(view.preshape, device=dev)).double().cpu().numpy()


def ranking_report(model: EnergyModel, views: list[View], gripper: Gripper, planner: str = "as-icp", weights=(0.0, 0.5, 1.0, 2.0)) -> dict:
    """How well the energy ranks held-out labelled grasps.

    * ``auc`` — per view with both outcomes, the share of (held, failed) pairs the energy orders
      right (a failed grasp has the higher energy), averaged over views;
    * ``top1`` — per view, the grasp ``planner`` proposed that scores best by
      ``planner score − w · E`` among those it proposed (its best-ranked ones and a random draw of
      the rest), for each ``w`` in ``weights``: ``w = 0`` is the planner's own top-1 (ties to its
      rank), larger ``w`` trusts the energy more; ``energy_only`` ranks by the energy alone.
    """
    aucs, picks = [], {f"{w:g}": [] for w in weights}
    picks["energy_only"] = []
    for v in views:
        if len(v.success) == 0:
            continue
        e = view_energies(model, v, gripper)
        pos, neg = e[v.success], e[~v.success]
        if len(pos) and len(neg):
            aucs.append(float((pos[:, None] < neg[None, :]).mean() + 0.5 * (pos[:, None] == neg[None, :]).mean()))
        if v.source is None or planner not in v.sources:
            continue
        rows = np.nonzero(v.source == v.sources.index(planner))[0]
        if len(rows) == 0:
            continue
        score = v.score[rows]
        for w in weights:
            combined = score - w * e[rows]
            picks[f"{w:g}"].append(bool(v.success[rows[int(np.argmax(combined))]]))  # argmax: first of ties, the planner's rank order
        picks["energy_only"].append(bool(v.success[rows[int(np.argmin(e[rows]))]]))
    return {
        "views": len(views),
        "auc": float(np.mean(aucs)) if aucs else float("nan"),
        "auc_views": len(aucs),
        "top1": {k: (float(np.mean(x)) if x else float("nan")) for k, x in picks.items()},
        "top1_views": len(picks["energy_only"]),
    }


def record_evaluation(model: EnergyModel, views: list[View], gripper: Gripper, folder: str | Path, files: list[str]) -> dict:
    """:func:`ranking_report` on held-out views, added to the checkpoint's ``config.json`` (``evaluation``)."""
    import json

    rep = {"files": files, **ranking_report(model, views, gripper)}
    path = Path(folder) / "config.json"
    cfg = json.loads(path.read_text())
    cfg["evaluation"] = rep
    path.write_text(json.dumps(cfg, indent=2))
    return rep
