"""The occlusion shadow of single views: material assumed just behind the visible surface."""

from __future__ import annotations

import numpy as np
import torch

from shapegrasp.grippers import load_gripper
from shapegrasp.io.prepare import prepare
from shapegrasp.planners.config import InitConfig
from shapegrasp.planners.problem import build_problem, shadow_points

from .conftest import box_scene


def test_shadow_lies_behind_the_seen_points_along_their_rays():
    pts, cam = box_scene()
    obj = pts[pts[:, 2] > 0.002]
    shadow = shadow_points(obj, cam, 0.02, 0.005)
    assert len(shadow) > 0
    # every shadow point is farther from the camera than the nearest seen point on its ray
    # and within the depth (plus a voxel for the thinning) of some seen point
    d = np.linalg.norm(shadow[:, None] - obj[None], axis=-1).min(1)
    assert d.max() <= 0.02 + 0.005
    r_seen = np.linalg.norm(obj - cam, axis=1).min()
    assert (np.linalg.norm(shadow - cam, axis=1) > r_seen).all()
    # the box's hidden inside, 1 cm behind its front face (x = -2.5 cm), is covered
    probe = np.array([-0.015, 0.0, 0.03])
    assert np.linalg.norm(shadow - probe, axis=1).min() < 0.006


def test_only_a_single_view_gets_a_shadow():
    pts, cam = box_scene()
    gripper = load_gripper("franka")
    init = InitConfig(per_preshape=4, top_down=1)

    def scene_size(viewpoint, depth):
        pb = build_problem(prepare(pts, table="z0", viewpoint=viewpoint), gripper, init, 64, torch.device("cpu"), 0, occlusion_depth=depth)
        return len(pb.scene_points)

    plain = scene_size(None, 0.02)  # no viewpoint: a full or merged cloud, nothing is added
    assert scene_size(cam, 0.0) == plain  # turned off
    assert scene_size(cam, 0.02) > plain
