"""A learned hold predictor that re-orders a plan's best few grasps (docs/PLANNERS.md, "The hold model").

The linear contact ranking (:func:`~shapegrasp.planners.select.ranking_score`) orders every
collision-free candidate of a plan. Among the five it puts first, one holds in the harness far more
often than the first one does (household-train, Franka: 91 % of the plans against 84 %), and what
tells them apart is not linear in the ranking's features: a deep match is worth more when both
sides are seen, a slanted approach costs more on a low object. A :class:`HoldModel` is a small
ensemble of multilayer perceptrons over the same features
(:data:`~shapegrasp.planners.config.RANKING_FEATURES`), trained on the harness's outcomes of those
executed top five (``scripts/fit_hold_model.py``). It orders only the best
``RankingConfig.hold_candidates`` free grasps — the candidates it was trained on — and keeps the
contact ranking's demotions: a grasp that fails a check stays below every one that passes.
A model that chose among all of a plan's candidates would move ones it never saw to the top
(docs/PLANNERS.md, "Tried and not kept: interactions of the features").

The weights live in a safetensors file that a gripper description names (``hold_model:``, a file
or a list of them), with the feature names, the hand it was trained for, the kinds of cloud it
learned from (``views``: single views, full clouds; the planners apply a model to those alone) and
the training data in its metadata.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from shapegrasp.errors import ConfigError

__all__ = ["HoldModel", "load_hold_model", "save_hold_model", "hold_model_of", "hold_models_of", "HOLD_FORMAT", "VIEWS"]

HOLD_FORMAT = "shapegrasp-hold-1"  # the metadata's `format`: the layout below
VIEWS = ("partial", "full")  # the clouds a model learned from: single views (with a viewpoint), full clouds


@dataclass(frozen=True)
class HoldModel:
    """``E`` two-hidden-layer ReLU perceptrons over standardised features, averaged in logit.

    Tensors (float32): ``mean``, ``std`` ``(F,)``; ``w1 (E, F, H)``, ``b1 (E, H)``, ``w2 (E, H,
    H)``, ``b2 (E, H)``, ``w3 (E, H)``, ``b3 (E,)``. ``features`` names the ``F`` inputs in order
    (keys of :func:`~shapegrasp.planners.select.ranking_features`); ``views`` the kinds of cloud
    it learned from (:data:`VIEWS`), the only ones the planners apply it to.
    """

    features: tuple[str, ...]
    mean: Tensor
    std: Tensor
    w1: Tensor
    b1: Tensor
    w2: Tensor
    b2: Tensor
    w3: Tensor
    b3: Tensor
    gripper: str = ""
    views: tuple[str, ...] = ("partial",)
    info: str = "{}"  # JSON: how it was trained (runs, command, cross-validation)
    digest: str = ""  # sha256 of the file's bytes, first 16 hex digits (a run's identity records it)

    def logits(self, x: Tensor) -> Tensor:
        """Log-odds of holding, ``(K,)``, for features ``x (K, F)`` in :attr:`features` order."""
        dt = x.dtype
        z = ((x - self.mean.to(dt)) / self.std.to(dt)).unsqueeze(0)  # (1, K, F)
        h = torch.relu(torch.baddbmm(self.b1.to(dt).unsqueeze(1), z.expand(self.w1.shape[0], -1, -1), self.w1.to(dt)))
        h = torch.relu(torch.baddbmm(self.b2.to(dt).unsqueeze(1), h, self.w2.to(dt)))
        out = torch.baddbmm(self.b3.to(dt)[:, None, None], h, self.w3.to(dt).unsqueeze(-1)).squeeze(-1)  # (E, K)
        return out.mean(0)

    def of_features(self, feats: dict[str, Tensor]) -> Tensor:
        """:meth:`logits` of a :func:`~shapegrasp.planners.select.ranking_features` mapping."""
        return self.logits(torch.stack([feats[k] for k in self.features], dim=-1))


_TENSORS = ("mean", "std", "w1", "b1", "w2", "b2", "w3", "b3")


def save_hold_model(model: HoldModel, path: str | Path) -> None:
    from safetensors.torch import save_file

    meta = {
        "format": HOLD_FORMAT,
        "features": ",".join(model.features),
        "gripper": model.gripper,
        "views": ",".join(model.views),
        "info": model.info,
    }
    save_file({k: getattr(model, k).detach().to(torch.float32).contiguous() for k in _TENSORS}, str(path), metadata=meta)


_MEMO: dict[tuple[str, float, int], HoldModel] = {}


def load_hold_model(path: str | Path) -> HoldModel:
    """Read a hold model (memoised per file and modification time); one-line
    :class:`~shapegrasp.errors.ConfigError` when the file is missing, corrupt or not one."""
    from safetensors import SafetensorError, safe_open

    from shapegrasp.planners.config import RANKING_FEATURES

    p = Path(path)
    try:
        st = p.stat()
    except OSError:
        raise ConfigError(f"hold model not found: {p}") from None
    key = (str(p.absolute()), st.st_mtime, st.st_size)
    if key in _MEMO:
        return _MEMO[key]
    try:
        with safe_open(str(p), framework="pt") as f:
            meta = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except (SafetensorError, OSError, ValueError, RuntimeError) as e:
        raise ConfigError(
            f"hold model {p} is not a readable safetensors file ({str(e).splitlines()[0] if str(e) else type(e).__name__})"
        ) from None
    if meta.get("format") != HOLD_FORMAT:
        raise ConfigError(f"hold model {p}: format {meta.get('format')!r}, expected {HOLD_FORMAT!r}")
    missing = [k for k in _TENSORS if k not in tensors]
    if missing:
        raise ConfigError(f"hold model {p} lacks the tensors {', '.join(missing)}")
    features = tuple(x for x in meta.get("features", "").split(",") if x)
    unknown = [x for x in features if x not in RANKING_FEATURES]
    if not features or unknown:
        raise ConfigError(f"hold model {p}: unknown ranking features {unknown or '(none named)'}; known: {', '.join(RANKING_FEATURES)}")
    views = tuple(x for x in meta.get("views", "partial").split(",") if x)
    if not views or any(v not in VIEWS for v in views):
        raise ConfigError(f"hold model {p}: views {meta.get('views')!r}, expected some of {', '.join(VIEWS)}")
    t = {k: tensors[k].to(torch.float32) for k in _TENSORS}
    F = len(features)
    E, Fw, H = t["w1"].shape if t["w1"].dim() == 3 else (0, 0, 0)
    shapes = {"mean": (F,), "std": (F,), "w1": (E, F, H), "b1": (E, H), "w2": (E, H, H), "b2": (E, H), "w3": (E, H), "b3": (E,)}
    bad = [k for k, s in shapes.items() if tuple(t[k].shape) != s]
    if E == 0 or Fw != F or bad:
        raise ConfigError(f"hold model {p}: tensor shapes do not match {F} features ({', '.join(bad) or 'w1'})")
    if not all(bool(torch.isfinite(v).all()) for v in t.values()) or bool((t["std"] <= 0).any()):
        raise ConfigError(f"hold model {p} holds non-finite weights or a non-positive feature scale")
    try:
        json.loads(meta.get("info", "{}"))
    except ValueError:
        raise ConfigError(f"hold model {p}: its metadata 'info' is not JSON") from None
    digest = hashlib.sha256(p.read_bytes()).hexdigest()[:16]
    model = HoldModel(features, **t, gripper=meta.get("gripper", ""), views=views, info=meta.get("info", "{}"), digest=digest)
    _MEMO[key] = model
    return model


def hold_models_of(description) -> tuple[HoldModel, ...]:
    """The hold models a gripper description names (``hold_model``: a file or a list of them), each
    for the kinds of cloud it learned from; one-line :class:`~shapegrasp.errors.ConfigError` when
    two of them cover the same kind."""
    entries = getattr(description, "hold_model", ())
    if not entries:
        return ()
    from shapegrasp.grippers.description import resolve_asset_path

    models = tuple(load_hold_model(resolve_asset_path(e, description.source, (".safetensors",), "hold model")) for e in entries)
    covered: dict[str, str] = {}
    for entry, model in zip(entries, models, strict=True):
        for view in model.views:
            if view in covered:
                raise ConfigError(f"gripper {description.name!r}: hold models {covered[view]} and {entry} both order {view} clouds")
            covered[view] = entry
    return models


def hold_model_of(description, view: str = "partial") -> HoldModel | None:
    """The hold model a gripper description names for ``view`` clouds (``partial``: a single view,
    ``full``), or None."""
    return next((m for m in hold_models_of(description) if view in m.views), None)
