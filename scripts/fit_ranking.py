"""Fit the planners' ranking weights for a hand from the harness's outcomes.

Reads ``eval``/``compare`` runs made with ``--execute-top K`` (every plan's top K grasps executed),
turns every executed grasp into the ranking's features (``shapegrasp.planners.select.
ranking_features``, from the grasp's recorded ``quality``), fits an L2-regularised logistic
regression of "held" on them, and prints the weights as the ``ranking:`` section of a gripper
description, with the group cross-validated AUC (folds by object) and what re-ranking each plan's
executed grasps with the fit would have given.

    python scripts/fit_ranking.py --gripper kg3 runs/train_kg3/sgd-icp runs/train_kg3/as-icp

Fit on training objects and judge on validation objects: ``--check DIR ...`` reports the AUC and
the re-ranked top-1 of the fitted weights on other runs.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from shapegrasp.grippers import load_gripper
from shapegrasp.planners.config import RANKING_FEATURES, RankingConfig
from shapegrasp.planners.contact import GraspContacts
from shapegrasp.planners.select import REFERENCE_HAND_SCALE, hand_scale, ranking_features

NAMES = list(RANKING_FEATURES)


def rows(run_dirs: list[str], scale: float, with_score: bool = False):
    """Features ``(n, F)``, outcomes, object names and plan keys of every executed grasp (and,
    ``with_score``, the score each was ranked by)."""
    X, y, obj, plan, score = [], [], [], [], []
    for d in run_dirs:
        for line in (Path(d) / "trials.jsonl").read_text().splitlines():
            r = json.loads(line)
            for t in r.get("top_k") or []:
                src = r["grasp"] if t["rank"] == 0 else t
                q = src.get("quality") or {}
                if not q or src.get("matching_error") is None or any(q.get(v) is None for v in ("sweep_low", "offset")):
                    continue
                c = GraspContacts(
                    **{k: torch.tensor([float(q[v] if q[v] is not None else np.inf)], dtype=torch.float64) for k, v in _KEYS.items()}
                )
                f = ranking_features(
                    torch.tensor([src["matching_error"]], dtype=torch.float64),
                    torch.tensor([src["com_distance"]], dtype=torch.float64),
                    c,
                    scale,
                )
                X.append([float(f[k][0]) for k in NAMES])
                y.append(bool(t["success"]))
                obj.append(r["object"])
                plan.append(f"{d}|{r['key']}")
                score.append(float(src.get("score", t.get("score", 0.0))))
    out = (np.asarray(X), np.asarray(y, dtype=np.float64), np.asarray(obj), np.asarray(plan))
    return (*out, np.asarray(score)) if with_score else out


_KEYS = {
    "region_seen": "region_points",
    "region_shadow": "region_shadow",
    "seen_sides": "seen_sides",
    "touch_sides": "touch_sides",
    "alignment": "alignment",
    "squeeze": "squeeze",
    "opening": "opening",
    "engagement": "engagement",
    "lever": "lever",
    "top_down": "top_down",
    "sweep_low": "sweep_low",
    "offset": "offset",
}


def fit(X: np.ndarray, y: np.ndarray, l2: float) -> tuple[np.ndarray, float]:
    """L2-regularised logistic regression by Newton's method on standardised features; weights
    returned per unit of the raw features (and the intercept, which a ranking does not need)."""
    mu, sd = X.mean(0), X.std(0)
    sd[sd < 1e-9] = 1.0
    Z = np.c_[(X - mu) / sd, np.ones(len(X))]
    w = np.zeros(Z.shape[1])
    reg = np.full(Z.shape[1], l2)
    reg[-1] = 0.0
    for _ in range(50):
        p = 1.0 / (1.0 + np.exp(-(Z @ w)))
        g = Z.T @ (p - y) + reg * w
        H = (Z * (p * (1 - p))[:, None]).T @ Z + np.diag(reg)
        step = np.linalg.solve(H, g)
        w -= step
        if np.abs(step).max() < 1e-8:
            break
    raw = w[:-1] / sd
    return raw, float(w[-1] - (mu / sd) @ w[:-1])


def pairs(X: np.ndarray, y: np.ndarray, plan: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Within-plan differences ``x_held − x_dropped`` of every (held, not held) pair of grasps of
    one plan, each also reversed with the opposite label: the rows of a pairwise (Bradley–Terry)
    fit, which learns only what tells the grasps of one view apart, not which objects are hard."""
    D = []
    for p in np.unique(plan):
        i = np.flatnonzero(plan == p)
        good, bad = i[y[i] > 0.5], i[y[i] <= 0.5]
        if len(good) and len(bad):
            D.append((X[good][:, None, :] - X[bad][None, :, :]).reshape(-1, X.shape[1]))
    if not D:
        return np.zeros((0, X.shape[1])), np.zeros(0)
    D = np.concatenate(D)
    return np.r_[D, -D], np.r_[np.ones(len(D)), np.zeros(len(D))]


def fit_objective(X: np.ndarray, y: np.ndarray, plan: np.ndarray, l2: float, objective: str) -> tuple[np.ndarray, float]:
    """The weights by ``objective``: ``held`` (every grasp's outcome) or ``pairwise`` (within plans)."""
    if objective == "held":
        return fit(X, y, l2)
    D, t = pairs(X, y, plan)
    if not len(t):
        raise SystemExit("error: no plan has both a held and a dropped grasp among its executed ones")
    w, _ = fit(D, t, l2)
    return w, 0.0


def auc(s: np.ndarray, y: np.ndarray) -> float:
    order = np.argsort(s, kind="stable")
    r = np.empty(len(s))
    r[order] = np.arange(len(s))
    pos = y > 0.5
    n1, n0 = pos.sum(), (~pos).sum()
    return float((r[pos].sum() - n1 * (n1 - 1) / 2) / max(n1 * n0, 1))


def reranked(s: np.ndarray, y: np.ndarray, plan: np.ndarray) -> float:
    """Top-1 success had each plan's executed grasps been ordered by ``s``."""
    return float(np.mean([y[plan == p][np.argmax(s[plan == p])] for p in np.unique(plan)]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="method folders of eval/compare runs made with --execute-top")
    ap.add_argument("--gripper", required=True, help="the hand the runs used (for its size)")
    ap.add_argument("--check", nargs="*", default=[], help="runs to judge the fitted weights on (other objects)")
    ap.add_argument("--l2", type=float, default=10.0, help="L2 penalty on the standardised weights (default 10)")
    ap.add_argument(
        "--objective",
        choices=["held", "pairwise"],
        default="held",
        help="fit every grasp's outcome, or only which grasp of a plan held and which did not (default held)",
    )
    args = ap.parse_args()
    gripper = load_gripper(args.gripper)
    scale = hand_scale(gripper) / REFERENCE_HAND_SCALE
    X, y, obj, plan = rows(args.runs, scale)
    print(f"{len(y)} executed grasps of {len(np.unique(plan))} plans, {y.mean():.3f} held; hand scale {scale:.2f}")
    # cross-validation with folds by object
    objs = np.unique(obj)
    rng = np.random.default_rng(0)
    rng.shuffle(objs)
    cv = np.zeros(len(y))
    for fold in np.array_split(objs, 5):
        te = np.isin(obj, fold)
        w, b = fit_objective(X[~te], y[~te], plan[~te], args.l2, args.objective)
        cv[te] = X[te] @ w + b
    w, b = fit_objective(X, y, plan, args.l2, args.objective)
    top1 = float(np.mean([y[(plan == p)][0] for p in np.unique(plan)]))
    oracle = float(np.mean([y[plan == p].max() for p in np.unique(plan)]))
    print(
        f"CV AUC {auc(cv, y):.3f}; top-1 as ranked {top1:.3f}, re-ranked by the CV fit {reranked(cv, y, plan):.3f}, best of the executed {oracle:.3f}"
    )
    if args.check:
        Xc, yc, _, pc = rows(args.check, scale)
        sc = Xc @ w
        t1 = float(np.mean([yc[pc == p][0] for p in np.unique(pc)]))
        print(f"check: {len(yc)} grasps, AUC {auc(sc, yc):.3f}; top-1 as ranked {t1:.3f}, re-ranked {reranked(sc, yc, pc):.3f}")
    # A feature that never varies among the executed grasps (every one passed the demotions, so
    # e.g. `touch` is 1 throughout) has no fitted weight: keep the one the ranking uses today.
    current = RankingConfig().weights(gripper.description.ranking)
    constant = X.std(0) < 1e-9
    print("ranking:")
    for k, v, c in zip(NAMES, w, constant):
        print(f"  w_{k}: {current[f'w_{k}']:.3f}  # constant in these runs: the current weight" if c else f"  w_{k}: {v:.3f}")


if __name__ == "__main__":
    main()
