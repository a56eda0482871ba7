"""Train a hand's hold model from the harness's outcomes (shapegrasp.planners.hold).

Reads ``eval``/``compare`` runs made with ``--execute-top K`` (every plan's K best grasps executed,
``--save-plans`` not needed), turns every executed grasp into the ranking's features (as
``scripts/fit_ranking.py`` does), trains an ensemble of small perceptrons on "held" and writes
the safetensors file a gripper description names as ``hold_model:``. It reports what re-ordering
each plan's executed grasps by the model gives, the way the planners apply it (the demotions of
the contact ranking kept): cross-validated by object on the training runs, and on the runs of
``--check`` (other objects: household-val).

    python scripts/fit_hold_model.py --gripper franka runs/train/as-icp runs/train/sgd-icp \\
        --check runs/val/as-icp runs/val/sgd-icp --out src/shapegrasp/grippers/assets/franka_hold.safetensors

The model records the kinds of cloud its training runs planned on (their ``view``: ``partial``,
``full``); the planners apply it to those alone, so a hand may ship one model per kind (the
Franka's ``franka_hold.safetensors`` and ``franka_hold_full.safetensors``).

Training is seeded and runs on one thread: the same runs give the same tensors.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fit_ranking import NAMES, rows  # noqa: E402

from shapegrasp.grippers import load_gripper  # noqa: E402
from shapegrasp.planners.hold import VIEWS, HoldModel, load_hold_model, save_hold_model  # noqa: E402
from shapegrasp.planners.select import REFERENCE_HAND_SCALE, hand_scale  # noqa: E402


def read(run_dirs: list[str], scale: float):
    """Features, outcomes, objects, plan keys and the contact ranking's tiers (−1 per failed check)
    of every executed grasp."""
    X, y, obj, plan, score = rows(run_dirs, scale, with_score=True)
    return X, y, obj, plan, np.round(score / 1e3)


def views_of(run_dirs: list[str]) -> tuple[str, ...]:
    """The kinds of cloud (``partial``, ``full``) the runs planned on, from their run.json."""
    seen = set()
    for d in run_dirs:
        try:
            seen.add(json.loads((Path(d) / "run.json").read_text())["config"]["view"])
        except (OSError, ValueError, KeyError) as e:
            raise SystemExit(f"error: {d} is not an eval run with a run.json naming its view ({type(e).__name__})") from None
    return tuple(v for v in VIEWS if v in seen)


def train(
    X: np.ndarray,
    y: np.ndarray,
    members: int,
    hidden: int,
    epochs: int,
    weight_decay: float,
    lr: float,
    gripper: str,
    info: dict,
    views: tuple[str, ...] = ("partial",),
) -> HoldModel:
    """Full-batch Adam on the binary cross-entropy, one seeded perceptron per member."""
    mu, sd = X.mean(0), X.std(0)
    sd[sd < 1e-9] = 1.0
    Z = torch.tensor((X - mu) / sd, dtype=torch.float32)
    t = torch.tensor(y, dtype=torch.float32)
    layers = []
    for m in range(members):
        torch.manual_seed(m)
        net = torch.nn.Sequential(
            torch.nn.Linear(Z.shape[1], hidden),
            torch.nn.ReLU(),
            torch.nn.Linear(hidden, hidden),
            torch.nn.ReLU(),
            torch.nn.Linear(hidden, 1),
        )
        opt = torch.optim.Adam(net.parameters(), lr, weight_decay=weight_decay)
        for _ in range(epochs):
            opt.zero_grad()
            loss = torch.nn.functional.binary_cross_entropy_with_logits(net(Z).squeeze(-1), t)
            loss.backward()
            opt.step()
        layers.append([p.detach().clone() for p in net.parameters()])
    w1 = torch.stack([L[0].T for L in layers])
    b1 = torch.stack([L[1] for L in layers])
    w2 = torch.stack([L[2].T for L in layers])
    b2 = torch.stack([L[3] for L in layers])
    w3 = torch.stack([L[4][0] for L in layers])
    b3 = torch.stack([L[5][0] for L in layers])
    return HoldModel(
        tuple(NAMES),
        torch.tensor(mu, dtype=torch.float32),
        torch.tensor(sd, dtype=torch.float32),
        w1,
        b1,
        w2,
        b2,
        w3,
        b3,
        gripper,
        views,
        json.dumps(info),
    )


def reordered(logit: np.ndarray, tier: np.ndarray, y: np.ndarray, plan: np.ndarray) -> float:
    """Top-1 success had each plan's executed grasps been ordered as the planners order them."""
    key = 1e3 * tier + np.clip(logit, -100, 100)
    return float(np.mean([y[plan == p][np.argmax(key[plan == p])] for p in dict.fromkeys(plan)]))


def summary(y: np.ndarray, plan: np.ndarray) -> tuple[float, float]:
    keys = list(dict.fromkeys(plan))
    return float(np.mean([y[plan == p][0] for p in keys])), float(np.mean([y[plan == p].max() for p in keys]))


def logits(model: HoldModel, X: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return model.logits(torch.tensor(X, dtype=torch.float32)).numpy()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="method folders of eval/compare runs made with --execute-top (household-train)")
    ap.add_argument("--gripper", required=True)
    ap.add_argument("--out", help="write the model here (.safetensors)")
    ap.add_argument("--check", nargs="*", default=[], help="runs on other objects to report the re-ordering on (household-val)")
    ap.add_argument("--members", type=int, default=5, help="perceptrons in the ensemble")
    ap.add_argument("--hidden", type=int, default=32, help="units per hidden layer")
    ap.add_argument("--epochs", type=int, default=300, help="full-batch Adam steps")
    ap.add_argument("--weight-decay", type=float, default=1e-3)
    ap.add_argument("--lr", type=float, default=1e-2)
    ap.add_argument("--folds", type=int, default=5, help="cross-validation folds by object (0: none)")
    ap.add_argument(
        "--dump-check", metavar="NPZ", help="also write the --check runs' executed grasps (features, outcomes, plans, tiers) here"
    )
    args = ap.parse_args()
    torch.set_num_threads(1)
    scale = hand_scale(load_gripper(args.gripper)) / REFERENCE_HAND_SCALE
    views = views_of(args.runs)
    X, y, obj, plan, tier = read(args.runs, scale)
    if len(y) == 0 or y.min() == y.max():
        raise SystemExit("error: the runs hold no executed grasps of both outcomes (were they made with --execute-top?)")
    hp = dict(members=args.members, hidden=args.hidden, epochs=args.epochs, weight_decay=args.weight_decay, lr=args.lr)
    top1, best = summary(y, plan)
    n_plans = len(set(plan))
    print(
        f"# {len(y)} executed grasps of {n_plans} plans ({len(set(obj))} objects): top-1 {100 * top1:.1f} % as planned, best of them {100 * best:.1f} %"
    )
    info = {"runs": [str(r) for r in args.runs], "grasps": int(len(y)), "plans": n_plans, "objects": int(len(set(obj))), "hyper": hp}
    info["train_top1_as_planned"], info["train_best_of_executed"] = round(top1, 4), round(best, 4)
    if args.folds > 1:
        objs = np.unique(obj)
        np.random.default_rng(0).shuffle(objs)
        cv = np.zeros(len(y))
        for fold in np.array_split(objs, args.folds):
            te = np.isin(obj, fold)
            cv[te] = logits(train(X[~te], y[~te], gripper=args.gripper, info={}, **hp), X[te])
        info["cv_top1_reordered"] = round(reordered(cv, tier, y, plan), 4)
        print(f"cross-validated by object ({args.folds} folds): top-1 {100 * info['cv_top1_reordered']:.1f} % re-ordered")
    model = train(X, y, gripper=args.gripper, info=info, views=views, **hp)
    for d in args.check:
        Xc, yc, _, pc, tc = read([d], scale)
        t1, b = summary(yc, pc)
        r = reordered(logits(model, Xc), tc, yc, pc)
        n = len(set(pc))
        info.setdefault("check", {})[str(d)] = {
            "plans": n,
            "top1_as_planned": round(t1, 4),
            "top1_reordered": round(r, 4),
            "best_of_executed": round(b, 4),
        }
        print(f"{d}: {n} plans, top-1 {round(t1 * n)} as planned -> {round(r * n)} re-ordered (best of the executed: {round(b * n)})")
    if args.dump_check and args.check:
        Xc, yc, _, pc, tc = read(args.check, scale)
        keys = {k: i for i, k in enumerate(dict.fromkeys(pc))}
        np.savez_compressed(
            args.dump_check,
            X=Xc.astype(np.float32),
            held=yc.astype(bool),
            plan=np.asarray([keys[k] for k in pc], dtype=np.int32),
            tier=tc.astype(np.int8),
            features=np.asarray(NAMES),
        )
        print(f"wrote {args.dump_check}")
    if args.out:
        model = dataclasses.replace(model, info=json.dumps(info))
        save_hold_model(model, args.out)
        load_hold_model(args.out)  # reads back
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
