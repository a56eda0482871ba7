"""Fingers that curl: which sides of the opening their links reach on the way closed.

The box between the finger pads is what parallel fingers sweep; the Barrett Hand's and the KG3's
links turn about their joints instead, so material the box holds can lie where only one side's
fingers pass (the Barrett's thumb sweeps the middle of the hand, its two fingers the planes beside
it): those fingers close past it, which the harness records as an empty close."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from shapegrasp.grippers import load_gripper
from shapegrasp.grippers.gripper import CAPSULE_FRACTIONS
from shapegrasp.planners.config import RankingConfig
from shapegrasp.planners.contact import closing_capsules, grasp_contacts, hand_geometry
from shapegrasp.planners.select import ranking_score

IDENTITY = torch.tensor([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]], dtype=torch.float64)


def _slab(hand, p: int, x_half: float | None, z_mid: float) -> torch.Tensor:
    """Points of a 3 mm slab across the whole opening (along y), ``x_half`` wide about x = 0
    (None: the pads' whole extent), ``z_mid`` deep in the hand."""
    x_lo, x_hi = (float(hand.x_lo[p]), float(hand.x_hi[p])) if x_half is None else (-x_half, x_half)
    y = torch.linspace(float(hand.y_minus[p]) + 0.002, float(hand.y_plus[p]) - 0.002, 25)
    g = torch.meshgrid(torch.linspace(x_lo, x_hi, 9), y, torch.linspace(z_mid - 0.0015, z_mid + 0.0015, 2), indexing="ij")
    return torch.stack(g, -1).reshape(-1, 3).double()


def _contacts(g, pts: torch.Tensor, p: int = 0):
    dev = torch.device("cpu")
    hand = hand_geometry(g, dev, torch.float64)
    return grasp_contacts(
        IDENTITY, torch.tensor([p]), hand, pts, torch.zeros_like(pts), None, pts.mean(0), capsules=closing_capsules(g, dev, torch.float64)
    )


def test_the_barretts_links_become_capsules_on_both_sides_of_the_opening():
    g = load_gripper("barrett")
    caps = closing_capsules(g, torch.device("cpu"), torch.float64)
    assert caps is not None and bool(caps.turning.all())
    for p in range(len(g.preshapes)):
        side = caps.side[p][caps.radius[p] > 0]
        assert (side > 0).any() and (side < 0).any()  # the two fingers on one side, the thumb on the other
        # link radii of a hand a few centimetres across
        assert float(caps.radius[p].max()) < 0.03
    # fingers that slide need no capsules: the box between the pads is their sweep
    assert closing_capsules(load_gripper("franka"), torch.device("cpu"), torch.float64) is None


def test_a_thin_bar_only_the_barretts_thumb_passes_is_reached_from_one_side():
    g = load_gripper("barrett")
    hand = hand_geometry(g, torch.device("cpu"), torch.float64)
    z_mid = 0.5 * float(hand.z_palm[0] + hand.z_tip[0])
    # a slab over the whole width of the pads: the thumb and both fingers meet it
    wide = _contacts(g, _slab(hand, 0, None, z_mid))
    assert float(wide.touch_sides[0]) == 2 and float(wide.closing_sides[0]) == 2
    # a bar 6 mm wide in the middle of the hand, between the two fingers: the box says both sides
    # touch it, but only the thumb's links pass there
    bar = _contacts(g, _slab(hand, 0, 0.003, z_mid))
    assert float(bar.touch_sides[0]) == 2
    assert float(bar.closing_sides[0]) == 1
    # ... and the ranking puts it below every grasp that passes its checks
    ranking = RankingConfig()
    args = (torch.zeros(1, dtype=torch.float64), torch.full((1,), 1e-5, dtype=torch.float64), torch.zeros(1, dtype=torch.float64))
    assert float(ranking_score(ranking, *args, bar)) < float(ranking_score(ranking, *args, wide)) - 500
    off = RankingConfig(min_closing_sides=0)
    assert float(ranking_score(off, *args, bar)) > -500


def test_parallel_fingers_count_the_sides_the_box_test_does():
    g = load_gripper("franka")
    hand = hand_geometry(g, torch.device("cpu"), torch.float64)
    z_mid = 0.5 * float(hand.z_palm[0] + hand.z_tip[0])
    c = _contacts(g, _slab(hand, 0, 0.003, z_mid))
    assert float(c.closing_sides[0]) == float(c.touch_sides[0]) == 2
    assert c.as_dicts(torch.arange(1))[0]["closing_sides"] == 2.0


@pytest.mark.parametrize("name", ["kg3", "barrett"])
def test_every_link_of_a_curling_hand_moves_towards_the_middle_while_it_closes(name):
    """The capsules follow the closing fingers: each side's links end nearer the other side than
    they start (the sweep is the fingers' own, not a copy of the open hand)."""
    g = load_gripper(name)
    caps = closing_capsules(g, torch.device("cpu"), torch.float64)
    hand = hand_geometry(g, torch.device("cpu"), torch.float64)
    for p in range(len(g.preshapes)):
        live = caps.radius[p] > 0
        side = caps.side[p][live].numpy()
        mid_y = 0.5 * (caps.a[p][live, 1] + caps.b[p][live, 1]).numpy() - float(hand.centre[p, 1])
        n = len(side) // len(CAPSULE_FRACTIONS)  # links per fraction
        first, last = slice(0, n), slice(len(side) - n, len(side))
        # towards the middle: the +y links' centres go down in y, the -y links' up
        assert np.all(side[first] * mid_y[last] < side[first] * mid_y[first])
