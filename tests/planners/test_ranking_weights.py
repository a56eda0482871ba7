"""The ranking's per-hand weights: the shipped hands' own weights are the effective ones, and the
fit that produces them (scripts/fit_ranking.py) recovers what decides a grasp."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

from shapegrasp.grippers import load_gripper
from shapegrasp.planners.config import REFERENCE_RANKING, RankingConfig
from shapegrasp.planners.contact import GraspContacts
from shapegrasp.planners.select import REFERENCE_HAND_SCALE, hand_scale, ranking_score

ROOT = Path(__file__).resolve().parents[2]


def _fit_ranking():
    spec = importlib.util.spec_from_file_location("fit_ranking", ROOT / "scripts" / "fit_ranking.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _contacts(**cols) -> GraspContacts:
    base = {
        "region_seen": 120.0,
        "region_shadow": 40.0,
        "seen_sides": 2.0,
        "touch_sides": 2.0,
        "alignment": 0.9,
        "squeeze": 0.05,
        "opening": 0.087,
        "engagement": 0.05,
        "lever": 0.03,
        "top_down": 0.95,
        "sweep_low": 0.02,
        "offset": 0.0,
    }
    base.update(cols)
    n = max(len(v) if isinstance(v, list) else 1 for v in base.values())
    return GraspContacts(**{k: torch.tensor(v if isinstance(v, list) else [v] * n, dtype=torch.float64) for k, v in base.items()})


@pytest.mark.parametrize("name", ["kg3", "barrett"])
def test_fitted_hands_rank_with_their_own_weights(name):
    g = load_gripper(name)
    w = RankingConfig().weights(g.description.ranking)
    assert set(g.description.ranking) == set(REFERENCE_RANKING)  # every weight, fitted
    assert w == {**REFERENCE_RANKING, **g.description.ranking} and w != REFERENCE_RANKING
    assert RankingConfig(w_top_down=0.5).weights(g.description.ranking)["w_top_down"] == 0.5  # the planner config wins


def test_kg3_prefers_a_square_top_down_grasp_to_a_closer_match_across_a_slant():
    """The KG3's slips on lift come from grasps whose fingers close across slanted faces from the
    side: its weights put a top-down grasp with contact normals along the closing axis first even
    when the slanted side grasp matches 3 mm better, by a far larger margin than the Franka's
    weights (fitted on a hand that pinches) do."""
    kg3 = load_gripper("kg3")
    scale = hand_scale(kg3) / REFERENCE_HAND_SCALE
    c = _contacts(alignment=[0.95, 0.3], top_down=[0.97, 0.6])
    rms = torch.tensor([0.025, 0.022], dtype=torch.float64)
    args = (RankingConfig(), torch.zeros(2, dtype=torch.float64), rms**2, torch.full((2,), 0.03, dtype=torch.float64), c, scale)
    own = ranking_score(*args, RankingConfig().weights(kg3.description.ranking))
    reference = ranking_score(*args, RankingConfig().weights())
    assert own[0] > own[1]
    assert reference[0] > reference[1]  # both order these two alike ...
    assert float(own[0] - own[1]) > 2.0 * float(reference[0] - reference[1])  # ... the KG3's by far more


def test_barrett_prefers_the_object_in_the_middle_of_its_opening():
    """The Barrett's empty closes are light objects shoved away by the side that touches first:
    among its executed household-train grasps the held ones sit nearer the middle of the opening.
    Its weights put a grasp with the object centred between the fingers ahead of one 2 cm off
    centre that matches 3 mm better; the Franka's weights, which have no centring term, do not."""
    barrett = load_gripper("barrett")
    scale = hand_scale(barrett) / REFERENCE_HAND_SCALE
    c = _contacts(offset=[0.0, 0.02], opening=0.076, squeeze=0.04)
    rms = torch.tensor([0.035, 0.032], dtype=torch.float64)
    args = (RankingConfig(), torch.zeros(2, dtype=torch.float64), rms**2, torch.full((2,), 0.03, dtype=torch.float64), c, scale)
    assert RankingConfig().weights(barrett.description.ranking)["w_offset"] < 0
    own = ranking_score(*args, RankingConfig().weights(barrett.description.ranking))
    reference = ranking_score(*args, RankingConfig().weights())
    assert own[0] > own[1]
    assert reference[0] < reference[1]


def test_fit_recovers_the_weights_that_decide_the_outcome():
    fr = _fit_ranking()
    rng = np.random.default_rng(0)
    n = 4000
    X = rng.normal(size=(n, 3))
    true = np.array([2.0, -1.0, 0.0])
    y = (rng.random(n) < 1.0 / (1.0 + np.exp(-(X @ true)))).astype(float)
    w, _ = fr.fit(X, y, l2=1.0)
    assert np.sign(w[0]) == 1 and np.sign(w[1]) == -1 and abs(w[2]) < 0.2
    np.testing.assert_allclose(w[:2], true[:2], rtol=0.15)


def test_pairwise_rows_come_only_from_plans_with_both_outcomes():
    fr = _fit_ranking()
    X = np.array([[1.0], [0.0], [5.0], [7.0], [2.0], [3.0]])
    y = np.array([1.0, 0.0, 1.0, 1.0, 0.0, 1.0])
    plan = np.array(["a", "a", "b", "b", "c", "c"])  # b: both held, no pair
    D, t = fr.pairs(X, y, plan)
    np.testing.assert_array_equal(np.sort(D[t == 1][:, 0]), [1.0, 1.0])  # held minus dropped, within a and c
    np.testing.assert_array_equal(D[t == 0], -D[t == 1])
    w, b = fr.fit_objective(X, y, plan, 1.0, "pairwise")
    assert w[0] > 0 and b == 0.0
