"""The ranking's centring feature: how far the material between the fingers sits off the middle of
the opening, along the closing axis (one finger touches first and shoves it across)."""

from __future__ import annotations

import pytest
import torch

from shapegrasp.grippers import load_gripper
from shapegrasp.planners.contact import grasp_contacts, hand_geometry


@pytest.mark.parametrize("name", ["franka", "barrett"])
def test_offset_measures_the_material_off_the_middle_of_the_opening(name):
    g = load_gripper(name)
    hand = hand_geometry(g, torch.device("cpu"), torch.float64)
    p = 0
    middle = 0.5 * float(hand.y_plus[p] + hand.y_minus[p])
    x_mid = 0.5 * float(hand.x_lo[p] + hand.x_hi[p])
    z_mid = 0.5 * float(hand.z_palm[p] + hand.z_tip[p])
    half = 0.25 * float(hand.opening[p])  # a bar half as wide as the opening
    grid = (
        torch.stack(
            torch.meshgrid(
                torch.linspace(-0.003, 0.003, 4), torch.linspace(-half, half, 9), torch.linspace(-0.003, 0.003, 4), indexing="ij"
            ),
            -1,
        )
        .reshape(-1, 3)
        .double()
    )
    theta = torch.tensor([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    pre = torch.tensor([p])
    got = []
    for shift in (0.0, 0.01, -0.01):
        pts = grid + torch.tensor([x_mid, middle + shift, z_mid], dtype=torch.float64)
        c = grasp_contacts(theta, pre, hand, pts, torch.zeros_like(pts), None, pts.mean(0))
        assert c.touch_sides[0] == 2 and c.squeeze[0] == pytest.approx(2 * half)
        got.append(float(c.offset[0]))
    assert got[0] == pytest.approx(0.0, abs=1e-9)
    assert got[1] == pytest.approx(0.01) and got[2] == pytest.approx(0.01)  # either side
    # nothing between the fingers: no offset
    far = grid + torch.tensor([x_mid, middle, 1.0], dtype=torch.float64)
    assert float(grasp_contacts(theta, pre, hand, far, torch.zeros_like(far), None, far.mean(0)).offset[0]) == 0.0
