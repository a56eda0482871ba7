"""Turning candidates about their approach axis onto the normals their fingers face
(planners/contact.py ``roll_to_surface``, the ranking's ``roll_candidates``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from shapegrasp.geometry import quaternion as Q
from shapegrasp.grippers import load_gripper
from shapegrasp.io.prepare import prepare
from shapegrasp.planners.config import ASICPConfig, RankingConfig
from shapegrasp.planners.contact import hand_geometry, roll_to_surface
from shapegrasp.planners.problem import problem_for
from tests.planners.conftest import box_scene

SIZE = (0.032, 0.12, 0.10)  # a tea box standing on its 12 cm edge: only its 3.2 cm thickness fits


@pytest.fixture(scope="module")
def franka():
    return load_gripper("franka")


def _top_down(closing_deg: list[float], depth: float = 0.008) -> torch.Tensor:
    """Top-down TCP poses (cloud frame) over the box's top centre, the closing axis at the given
    angles from the box's thickness axis (x)."""
    rows = []
    for a in closing_deg:
        y = np.array([math.cos(math.radians(a)), math.sin(math.radians(a)), 0.0])
        z = np.array([0.0, 0.0, -1.0])
        R = np.stack([np.cross(y, z), y, z], 1)
        rows.append(np.r_[0.0, 0.0, SIZE[2] - depth, Q.from_rotmat(torch.as_tensor(R)).numpy()])
    return torch.as_tensor(np.asarray(rows))


def _plan_frame(pb, th_world: torch.Tensor, T_cloud_plan) -> torch.Tensor:
    from shapegrasp.geometry import transforms as tf

    T = tf.invert_pose(torch.as_tensor(np.asarray(T_cloud_plan, dtype=np.float64)))
    return tf.compose_poses(T.expand(len(th_world), 7), th_world.double()).to(pb.dtype)


def test_a_corner_grasp_is_turned_onto_the_faces(franka):
    pts, cam = box_scene(size=SIZE)
    inp = prepare(pts, table="z0", viewpoint=cam)
    pb = problem_for(inp, franka, ASICPConfig(), torch.device("cpu"), 0)
    angles = [40.0, -35.0, 60.0, 0.0]
    th = _plan_frame(pb, _top_down(angles), inp.T_cloud_plan)
    pre = torch.full((len(th),), 2, dtype=torch.long)  # open060: wider than the box's thickness
    hand = hand_geometry(franka, pb.device, pb.dtype)
    rolled, turn = roll_to_surface(th, pre, hand, pb.object_points, pb.object_normals())
    R0, R1 = Q.to_rotmat(th[:, 3:]), Q.to_rotmat(rolled[:, 3:])
    # the fingers now close across the thickness, whatever the start (x of the box: the planning
    # frame keeps the axes of the cloud's z = 0 table frame)
    assert np.allclose(np.asarray(inp.T_cloud_plan)[3:], [1.0, 0.0, 0.0, 0.0])
    closing_x = R1[:, 0, 1]
    assert bool((closing_x.abs() > math.cos(math.radians(4.0))).all()), closing_x
    # a turn about the approach axis through the TCP: same position, same approach
    assert torch.allclose(rolled[:, :3], th[:, :3])
    assert torch.allclose(R1[:, :, 2], R0[:, :, 2], atol=1e-5)
    # by the smaller of the two turns, and not at all when the fingers already face the faces
    assert torch.allclose(turn[:3].abs(), torch.tensor([40.0, 35.0, 60.0], dtype=pb.dtype).deg2rad(), atol=math.radians(4.0))
    assert abs(float(turn[3])) < math.radians(3.0)


def test_no_direction_no_turn(franka):
    """Normals spread evenly around the closing region (a sphere's between the fingers, seen from
    everywhere) give no direction to turn to."""
    g = np.random.default_rng(0).normal(size=(4000, 3))
    n = g / np.linalg.norm(g, axis=1, keepdims=True)
    pts = torch.as_tensor(0.015 * n, dtype=torch.float32)
    nrm = torch.as_tensor(n, dtype=torch.float32)
    hand = hand_geometry(franka, torch.device("cpu"), torch.float32)
    # a hand whose closing region is about as long along x as along y (the narrowest preshape)
    # around a small ball: the normals between the fingers point every way in the x-y plane
    p = int(torch.argmin((hand.opening - (hand.x_hi - hand.x_lo + 0.02)).abs()))
    q = Q.normalize(torch.tensor([[0.3, 0.5, -0.2, 0.7]]))
    th = torch.cat([torch.zeros(1, 3), q], -1)
    _, turn = roll_to_surface(th, torch.tensor([p]), hand, Q.rotate(q, pts), Q.rotate(q, nrm))
    assert float(turn[0]) == 0.0


def test_turned_copies_join_the_ranking_beside_the_originals(franka):
    """With ``roll_candidates`` the best candidates' turned copies compete beside them: on a
    4 cm box seen from one side the best grasp then closes across the box's thickness, square
    to its faces, and scores at least as well as the best without them (the originals stay)."""
    import dataclasses

    from shapegrasp.planners import plan
    from shapegrasp.planners.config import SGDICPConfig

    size = (0.04, 0.15, 0.12)
    pts, cam = box_scene(size=size)
    inp = prepare(pts, table="z0", viewpoint=cam)
    res = {}
    for rc in (0, 32):
        # the contact ranking alone: the hold model would re-order its best five (test_hold_model.py)
        cfg = dataclasses.replace(SGDICPConfig(), ranking=RankingConfig(roll_candidates=rc, hold_candidates=0))
        res[rc] = plan(inp, franka, method="sgd-icp", config=cfg, seed=0)
    off, on = res[0], res[32]
    assert on.stats.particles == off.stats.particles  # the particles, not the candidates
    assert on.best.score >= off.best.score
    q = on.best.quality
    assert q["alignment"] > 0.95 and q["touch_sides"] == 2
    assert abs(q["squeeze"] - size[0]) < 0.02
    closing = Q.to_rotmat(torch.as_tensor(on.best.pose[3:]))[:, 1]
    assert abs(float(closing[0])) > math.cos(math.radians(10.0))
    # every returned grasp's preshape is the one its particle was matched with
    names = {p.name: p.index for p in franka.preshapes}
    assert all(names[g.preshape] == g.preshape_index for g in on.grasps)
