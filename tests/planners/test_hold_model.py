"""The hold model (shapegrasp.planners.hold): the shipped one re-orders executed grasps it never
saw towards the ones that held, the planners apply it to their best few grasps only, keeping
the contact ranking's demotions, and a bad file gives a one-line error."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from shapegrasp.errors import ConfigError
from shapegrasp.grippers import load_gripper
from shapegrasp.grippers.description import load_description
from shapegrasp.planners import plan
from shapegrasp.planners.hold import HoldModel, hold_model_of, load_hold_model, save_hold_model

ROOT = Path(__file__).resolve().parents[2]
DATA = Path(__file__).parent / "data"


def _script(name: str):
    """A module of ``scripts/`` (not a package), loaded from its file."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize(
    "gripper, view, data, gain",
    [
        ("franka", "partial", "hold_franka_val.npz", 3),  # 227 -> 231 of 256 when shipped
        ("franka", "full", "hold_franka_val_full.npz", 3),  # 238 -> 243 of 256 when shipped
        ("kg3", "partial", "hold_kg3_val.npz", 2),  # 184 -> 187 of 256 when shipped
    ],
)
def test_shipped_models_pick_grasps_that_hold_on_unseen_objects(gripper, view, data, gain):
    """The executed top five of 256 household-val plans (AS-ICP and SGD-ICP, objects the models
    were not trained on; ``scripts/fit_hold_model.py --check ... --dump-check``), single views and
    full clouds: re-ordered by the shipped model for that hand and kind of cloud, more plans'
    first grasp holds than as planned, and its probabilities separate the grasps that held from
    those that did not."""
    model = hold_model_of(load_description(gripper), view)
    assert model is not None and model.gripper == gripper and model.views == (view,)
    d = np.load(DATA / data)
    assert tuple(str(x) for x in d["features"]) == model.features
    X, held, plan_id, tier = d["X"], d["held"], d["plan"], d["tier"].astype(np.float64)
    with torch.no_grad():
        logit = model.logits(torch.as_tensor(X)).numpy()
    plans = np.unique(plan_id)
    assert len(plans) == 256
    as_planned = sum(int(held[plan_id == p][0]) for p in plans)
    reordered = round(_script("fit_hold_model").reordered(logit, tier, held, plan_id) * len(plans))  # as the planners order them
    assert reordered >= as_planned + gain
    pos, neg = logit[held], logit[~held]
    auc = float((pos[:, None] > neg[None, :]).mean())
    assert auc > 0.85  # 0.96, 0.98 and 0.90 when shipped
    p = 1.0 / (1.0 + np.exp(-logit))
    assert abs(p.mean() - held.mean()) < 0.1  # calibrated on the whole: about as many holds as predicted


def test_planners_order_their_best_few_grasps_by_the_model(box_input):
    """Single views: the first ``hold_candidates`` grasps come in the order of their predicted
    hold probability (``quality["hold"]``) within each tier of the contact ranking; the rest keep
    the contact ranking's order, and with ``hold_candidates: 0`` every grasp does."""
    g = load_gripper("franka")
    on = plan(box_input, g, method="sgd-icp", seed=0, config={"init": {"per_preshape": 4, "top_down": 2, "surface": 2}, "iterations": 12})
    off = plan(
        box_input,
        g,
        method="sgd-icp",
        seed=0,
        config={"init": {"per_preshape": 4, "top_down": 2, "surface": 2}, "iterations": 12, "ranking": {"hold_candidates": 0}},
    )
    assert len(on.grasps) >= 6
    head = on.grasps[:5]
    keys = [(round(x.score / 1e3), x.quality["hold"]) for x in head]
    assert keys == sorted(keys, reverse=True)
    assert [x.score for x in on.grasps] == sorted((x.score for x in on.grasps), reverse=True)  # still best first
    assert sorted(x.score for x in head) == sorted(x.score for x in off.grasps[:5])  # the five scores, handed out again
    assert all("hold" not in x.quality for x in on.grasps[5:]) and all("hold" not in x.quality for x in off.grasps)
    # the same candidates: the first five are the contact ranking's first five, re-ordered, the rest as they were
    pose = lambda gr: tuple(np.round(gr.pose, 6))  # noqa: E731
    assert {pose(x) for x in head} == {pose(x) for x in off.grasps[:5]}
    assert [pose(x) for x in on.grasps[5:]] == [pose(x) for x in off.grasps[5 : len(on.grasps)]]
    assert [x.score for x in off.grasps] == sorted((x.score for x in off.grasps), reverse=True)


def _desc_with(tmp_path, hold_model: str):
    """A copy of the Franka's description naming other hold model files (relative to it)."""
    import shutil

    assets = ROOT / "src/shapegrasp/grippers/assets"
    for f in ("franka_hold.safetensors", "franka_hold_full.safetensors"):
        shutil.copy(assets / f, tmp_path / f)
    src = (assets / "franka.yaml").read_text()
    line = next(x for x in src.splitlines() if x.startswith("hold_model:"))
    desc = tmp_path / "myfranka.yaml"
    desc.write_text(src.replace(line, f"hold_model: {hold_model}"))
    return desc


def test_each_kind_of_cloud_gets_the_model_that_learned_from_it(tmp_path):
    """A full cloud (no viewpoint) is ordered by the full-cloud model, a single view by the
    single-view one; a description that names only the single-view model leaves full clouds to
    the contact ranking, and one that names two models for the same kind fails in one line."""
    from shapegrasp.io.prepare import prepare
    from tests.planners.conftest import box_scene

    pts, _ = box_scene(partial=False)
    full = prepare(pts, table="z0")
    assert full.viewpoint is None
    cfg = {"init": {"per_preshape": 4, "top_down": 2, "surface": 2}, "iterations": 12}
    both = plan(
        full,
        load_gripper(str(_desc_with(tmp_path, "[franka_hold.safetensors, franka_hold_full.safetensors]"))),
        method="sgd-icp",
        seed=0,
        config=cfg,
    )
    assert len(both.grasps) >= 5 and all(0.0 <= x.quality["hold"] <= 1.0 for x in both.grasps[:5])
    model = hold_model_of(load_description("franka"), "full")
    keys = [(round(x.score / 1e3), x.quality["hold"]) for x in both.grasps[:5]]
    assert keys == sorted(keys, reverse=True)
    single = load_gripper(str(_desc_with(tmp_path, "franka_hold.safetensors")))
    assert hold_model_of(single.description, "full") is None and hold_model_of(single.description, "partial") is not None
    alone = plan(full, single, method="sgd-icp", seed=0, config=cfg)
    assert all("hold" not in x.quality for x in alone.grasps)
    assert model is not None and model.views == ("full",)
    twice = load_gripper(str(_desc_with(tmp_path, "[franka_hold.safetensors, franka_hold.safetensors]")))
    with pytest.raises(ConfigError, match="both order partial clouds"):
        plan(full, twice, method="sgd-icp", seed=0, config=cfg)


def test_training_separates_what_holds_and_is_seeded(tmp_path):
    """The training script's ensemble learns a rule that is not linear in the features (a grasp
    holds when its match is good and both sides are seen, or when it is top-down), writes a file
    that reads back to the same predictions, and gives the same weights from the same data."""
    fit = _script("fit_hold_model")
    names = fit.NAMES
    rng = np.random.default_rng(0)
    X = rng.normal(size=(1300, len(names)))
    rms, seen, top = X[:, names.index("rms")], X[:, names.index("seen_both")] > 0, X[:, names.index("top_down")]
    y = (((rms < 0) & seen) | (top > 1.0)).astype(np.float64)
    tr, te = slice(0, 1000), slice(1000, None)
    kw = dict(members=2, hidden=16, epochs=200, weight_decay=1e-3, lr=1e-2, gripper="franka", info={"test": 1}, views=("full",))
    a, b = fit.train(X[tr], y[tr], **kw), fit.train(X[tr], y[tr], **kw)
    la = fit.logits(a, X[te])
    assert np.array_equal(la, fit.logits(b, X[te]))
    w, c = _script("fit_ranking").fit(X[tr], y[tr], 1.0)  # the linear ranking's logistic fit, for reference
    linear = float((((X[te] @ w + c) > 0) == (y[te] > 0.5)).mean())
    ours = float(((la > 0) == (y[te] > 0.5)).mean())
    assert ours > 0.85 and ours > linear + 0.1  # 0.89 against 0.74 when written
    save_hold_model(a, tmp_path / "m.safetensors")
    back = load_hold_model(tmp_path / "m.safetensors")
    assert back.features == tuple(names) and back.gripper == "franka" and back.views == ("full",) and len(back.digest) == 16
    assert np.allclose(fit.logits(back, X[te]), la, atol=1e-5)


def _model(**over) -> HoldModel:
    F, H, E = 13, 4, 2
    from shapegrasp.planners.config import RANKING_FEATURES

    t = dict(
        features=tuple(RANKING_FEATURES),
        mean=torch.zeros(F),
        std=torch.ones(F),
        w1=torch.zeros(E, F, H),
        b1=torch.zeros(E, H),
        w2=torch.zeros(E, H, H),
        b2=torch.zeros(E, H),
        w3=torch.zeros(E, H),
        b3=torch.zeros(E),
    )
    t.update(over)
    return HoldModel(**t)


def test_a_bad_hold_model_gives_one_line_errors(tmp_path):
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a model at all")
    with pytest.raises(ConfigError, match="not a readable safetensors file"):
        load_hold_model(junk)
    with pytest.raises(ConfigError, match="not found"):
        load_hold_model(tmp_path / "missing.safetensors")
    bad = tmp_path / "bad.safetensors"
    save_hold_model(_model(std=torch.zeros(13)), bad)
    with pytest.raises(ConfigError, match="non-positive feature scale"):
        load_hold_model(bad)
    short = tmp_path / "short.safetensors"
    save_hold_model(_model(mean=torch.zeros(12)), short)
    with pytest.raises(ConfigError, match="tensor shapes"):
        load_hold_model(short)
    from safetensors.torch import save_file

    other = tmp_path / "other.safetensors"
    save_file({"x": torch.zeros(2)}, str(other), metadata={"format": "something-else"})
    with pytest.raises(ConfigError, match="format"):
        load_hold_model(other)
    sideways = tmp_path / "sideways.safetensors"
    save_hold_model(_model(views=("sideways",)), sideways)
    with pytest.raises(ConfigError, match="views 'sideways'"):
        load_hold_model(sideways)


def test_a_gripper_naming_a_missing_hold_model_fails_in_one_line(tmp_path):
    src = (ROOT / "src/shapegrasp/grippers/assets/franka.yaml").read_text()
    desc = tmp_path / "myfranka.yaml"
    desc.write_text(src.replace("shapegrasp:franka_hold.safetensors", "nowhere.safetensors"))
    from tests.planners.conftest import box_scene

    pts, cam = box_scene()
    cloud = tmp_path / "c.npy"
    np.save(cloud, pts)
    cmd = [sys.executable, "-m", "shapegrasp.cli.main", "plan", "--cloud", str(cloud), "--gripper", str(desc), "--table", "z0"]
    r = subprocess.run(
        [*cmd, "--viewpoint", *map(str, cam), "--out", str(tmp_path / "g.json")],
        capture_output=True,
        text=True,
    )
    assert r.returncode != 0
    assert "Traceback" not in r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("shapegrasp: error: hold model file not found") and "relative to the description" in last, r.stderr
