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


def test_neighbours_hide_material_behind_their_seen_surface():
    """On a cluttered table the other objects are in C as seen; a hand must not reach the target
    through a neighbour's unseen back either, so C also holds the material just behind their
    seen surface, as for the object itself."""
    from tests.io.clutter_scenes import VIEWPOINT, clutter_scene

    boxes = [((0.0, 0.0, 0.05), (0.06, 0.04, 0.10)), ((0.0, 0.12, 0.03), (0.06, 0.06, 0.06))]
    pts, _ = clutter_scene(boxes)
    pin = prepare(pts, table="z0", viewpoint=VIEWPOINT, target=(0.0, 0.0, 0.10))
    assert len(pin.obstacle_points) > 30

    def collision_cloud(depth: float) -> np.ndarray:
        pb = build_problem(
            pin, load_gripper("franka"), InitConfig(per_preshape=4, top_down=1), 64, torch.device("cpu"), 0, occlusion_depth=depth
        )
        return pin.to_cloud(pb.scene_points.numpy().astype(np.float64))

    C = collision_cloud(0.02)
    c, s = (np.asarray(v) for v in boxes[1])
    inside = np.all(np.abs(C - c) <= s / 2 - 0.004, axis=1)  # in the cube's body, not on its faces
    assert inside.sum() > 20
    # the body 1 cm behind the seen front face (the face towards the sensor, at x = -3 cm) is covered
    probe = c + np.array([-0.02, 0.0, 0.0])
    assert np.linalg.norm(C - probe, axis=1).min() < 0.008
    # and without the occlusion shadow, C is the seen surfaces only
    C0 = collision_cloud(0.0)
    assert np.all(np.abs(C0 - c) <= s / 2 - 0.004, axis=1).sum() == 0
