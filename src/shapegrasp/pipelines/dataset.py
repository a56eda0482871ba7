"""Training data for the energy model: the HDF5 datagen file and the data processing of §5.4.1.

A dataset is a list of views (one per object × yaw × camera elevation: a *group* in §5.3.3), each
with its object cloud R, its CoM, and the AS-ICP grasps executed in the harness with their
labels. A training example is a pair (positive, negative) on the same view, scored with
``softplus(E⁺ − E⁻)`` (eq. 5.3). The schemes of §5.4.1:

* ``raw`` — every labelled grasp: each failure is paired with a positive drawn from the whole
  dataset (the data's own imbalance, cross-object pairs included);
* ``balanced`` — every positive, each paired with a failure drawn from the whole dataset;
* ``localized`` — every positive, each paired with a negative sampled uniformly around it
  (translation and rotation perturbations; some land in collision, which the raw data lacks);
* ``group`` — a fixed number of positives per group (duplicated when short), each with a
  localized negative (the thesis's final scheme, Figure 5.3 (d)/(h)).

``hard_negatives`` (our extension, 0 by default) replaces that share of the localized negatives
with real failures of the same group: grasps the planner proposed on that view that did not hold.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
import torch

from shapegrasp.errors import InputFileError
from shapegrasp.geometry import quaternion as Q

__all__ = ["View", "load_views", "PairConfig", "Pairs", "make_pairs", "SCHEMES", "DATASET_FORMAT"]

DATASET_FORMAT = "shapegrasp.datagen/1"
SCHEMES = ("raw", "balanced", "localized", "group")


@dataclass
class View:
    """One labelled view (a group of §5.3.3)."""

    key: str  # "<object>/<view>"
    object: str
    object_points: np.ndarray  # (N, 3) R in the object frame (z up, table at z = 0), m
    com: np.ndarray  # (3,)
    poses: np.ndarray  # (G, 7) flange poses
    preshape: np.ndarray  # (G,) preshape index
    success: np.ndarray  # (G,) bool
    attrs: dict = field(default_factory=dict)
    source: np.ndarray | None = None  # (G,) index into ``sources`` of the grasp's proposer (None: AS-ICP only, older files)
    score: np.ndarray | None = None  # (G,) the proposing planner's score (nan for perturbations)

    @property
    def sources(self) -> list[str]:
        s = self.attrs.get("sources")
        return json.loads(s) if isinstance(s, str) else list(s or ["as-icp"])


def load_views(path: str | Path, objects: set[str] | None = None) -> tuple[list[View], dict]:
    """All complete views of a datagen file (optionally only those of ``objects``)."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"dataset not found: {path}")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise InputFileError(f"cannot open dataset {path}: {e}") from None
    views: list[View] = []
    with f:
        if f.attrs.get("format") != DATASET_FORMAT:
            raise InputFileError(f"{path} is not a {DATASET_FORMAT} file")
        meta = json.loads(f.attrs.get("meta", "{}"))
        for obj in f.get("views", {}):
            if objects is not None and obj not in objects:
                continue
            for vk, g in f["views"][obj].items():
                if not g.attrs.get("complete", False):
                    continue
                views.append(
                    View(
                        key=f"{obj}/{vk}",
                        object=obj,
                        object_points=g["object_points"][()].astype(np.float64),
                        com=g["com"][()].astype(np.float64),
                        poses=g["grasps/pose"][()].astype(np.float64),
                        preshape=g["grasps/preshape"][()].astype(np.int64),
                        success=g["labels/success"][()].astype(bool),
                        attrs={k: (v.item() if hasattr(v, "item") else v) for k, v in g.attrs.items()},
                        source=g["grasps/source"][()].astype(np.int64) if "grasps/source" in g else None,
                        score=g["grasps/score"][()].astype(np.float64) if "grasps/score" in g else None,
                    )
                )
    return views, meta


@dataclass(frozen=True)
class PairConfig:
    """Data processing (§5.4.1)."""

    scheme: str = "group"  # raw | balanced | localized | group
    positives_per_group: int = 24  # group scheme: positives per group, duplicated when short (thesis: 80)
    negatives_per_positive: int = 1  # localized/group: negatives generated around each positive
    local_translation: float = 0.03  # localized negatives: uniform offset of the TCP per axis, ±m
    local_rotation_deg: float = 30.0  # localized negatives: rotation by up to this angle, degrees
    min_offset: float = 0.01  # localized negatives: at least this far (m, TCP) or 10 degrees from the positive
    hard_negatives: float = 0.0  # localized/group: share of negatives that are real failures of the same group (0: thesis)


@dataclass
class Pairs:
    """Index form of the training pairs (all tensors of length P)."""

    view: np.ndarray  # (P,) index into the view list
    pos_pose: np.ndarray  # (P, 7) flange poses
    pos_preshape: np.ndarray  # (P,)
    neg_pose: np.ndarray  # (P, 7)
    neg_preshape: np.ndarray  # (P,)
    neg_view: np.ndarray  # (P,) view of the negative (differs from ``view`` for cross-view pairs)

    def __len__(self) -> int:
        return len(self.view)


def move_about_tcp(poses: np.ndarray, tcp: np.ndarray, dt: np.ndarray, dq, grasp_frame: bool = False) -> np.ndarray:
    """Flange poses ``(K, 7)`` whose TCPs (``tcp (K, 3)``: offsets in the flange frame) move by
    ``dt (K, 3)`` and turn by the unit quaternions ``dq (K, 4)`` about themselves — in the object
    frame, or with ``grasp_frame`` in each grasp's own frame."""
    q = torch.as_tensor(poses[:, 3:])
    c = torch.as_tensor(tcp)
    tcp_world = poses[:, :3] + Q.rotate(q, c).numpy()
    if grasp_frame:
        q_new = Q.normalize(Q.multiply(q, dq))
        dt = Q.rotate(q, torch.as_tensor(dt)).numpy()
    else:
        q_new = Q.normalize(Q.multiply(dq, q))
    flange = (tcp_world + dt) - Q.rotate(q_new, c).numpy()
    return np.concatenate([flange, q_new.numpy()], axis=1)


def _perturb(poses: np.ndarray, tcp: np.ndarray, cfg: PairConfig, rng: np.random.Generator) -> np.ndarray:
    """Flange poses perturbed about their TCP: uniform translation box and rotation ball."""
    n = len(poses)
    dt = rng.uniform(-cfg.local_translation, cfg.local_translation, (n, 3))
    axis = rng.normal(size=(n, 3))
    ang = np.radians(cfg.local_rotation_deg) * rng.uniform(-1.0, 1.0, n)
    small = (np.linalg.norm(dt, axis=1) < cfg.min_offset) & (np.abs(ang) < np.radians(10.0))
    dt[small] *= cfg.min_offset / np.maximum(np.linalg.norm(dt[small], axis=1, keepdims=True), 1e-9)
    return move_about_tcp(poses, tcp, dt, Q.from_axis_angle(torch.as_tensor(axis), torch.as_tensor(ang)))


def make_pairs(views: list[View], tcps: np.ndarray, cfg: PairConfig, seed: int = 0) -> Pairs:
    """Training pairs of one epoch's worth for ``cfg.scheme`` (seeded)."""
    if cfg.scheme not in SCHEMES:
        raise ValueError(f"unknown scheme {cfg.scheme!r}; choose from {SCHEMES}")
    rng = np.random.default_rng(seed)
    pos = [(v, g) for v, view in enumerate(views) for g in np.nonzero(view.success)[0]]
    neg = [(v, g) for v, view in enumerate(views) for g in np.nonzero(~view.success)[0]]
    if not pos:
        raise InputFileError("the dataset has no successful grasp to learn from")

    def take(items):
        vi = np.array([v for v, _ in items], dtype=np.int64)
        poses = np.stack([views[v].poses[g] for v, g in items])
        pre = np.array([views[v].preshape[g] for v, g in items], dtype=np.int64)
        return vi, poses, pre

    if cfg.scheme in ("raw", "balanced"):
        if not neg:
            raise InputFileError(f"scheme {cfg.scheme!r} needs failed grasps and the dataset has none")
        if cfg.scheme == "raw":
            n_items = [neg[i] for i in range(len(neg))]
            p_items = [pos[i] for i in rng.integers(0, len(pos), len(neg))]
        else:
            p_items = list(pos)
            n_items = [neg[i] for i in rng.integers(0, len(neg), len(pos))]
        pv, pp, ppre = take(p_items)
        nv, npose, npre = take(n_items)
        return Pairs(pv, pp, ppre, npose, npre, nv)

    if cfg.scheme == "localized":
        p_items = list(pos)
    else:  # group
        p_items = []
        for v, view in enumerate(views):
            idx = np.nonzero(view.success)[0]
            if len(idx) == 0:
                continue
            reps = rng.permutation(np.resize(rng.permutation(idx), cfg.positives_per_group))
            p_items += [(v, g) for g in reps]
    p_items = p_items * cfg.negatives_per_positive
    pv, pp, ppre = take(p_items)
    npose = _perturb(pp, tcps[ppre], cfg, rng)
    npre = ppre.copy()
    if cfg.hard_negatives > 0:
        # Hard negatives: grasps the planner proposed on the same view that failed in the harness.
        use = rng.random(len(pv)) < cfg.hard_negatives
        for v in np.unique(pv[use]):
            fails = np.nonzero(~views[v].success)[0]
            if len(fails) == 0:
                continue
            rows = np.nonzero(use & (pv == v))[0]
            pick = fails[rng.integers(0, len(fails), len(rows))]
            npose[rows] = views[v].poses[pick]
            npre[rows] = views[v].preshape[pick]
    return Pairs(pv, pp, ppre, npose, npre, pv.copy())


def sample_cloud(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points drawn from a cloud (without replacement when it has enough)."""
    replace = len(points) < n
    return points[rng.choice(len(points), n, replace=replace)]


def flange_to_tcp(poses: np.ndarray, tcp: np.ndarray) -> np.ndarray:
    """TCP positions (in the object frame) of flange poses with per-pose TCP offsets ``tcp (P, 3)``."""
    return poses[:, :3] + Q.rotate(torch.as_tensor(poses[:, 3:]), torch.as_tensor(tcp)).numpy()


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(Q.geodesic_angle(torch.as_tensor(a), torch.as_tensor(b)).numpy())
