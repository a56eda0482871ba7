"""SDF sign and distance against shapes with closed-form distances."""

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from shapegrasp.grippers import load_gripper
from shapegrasp.grippers.gripper import SDF_BAND
from shapegrasp.grippers.sdf import convex_sdf, segment_hits_hull

EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "examples" / "grippers" / "box_jaw.yaml"


def box_sdf(p, center, half):
    q = np.abs(p - center) - half
    outside = np.linalg.norm(np.maximum(q, 0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0)
    return outside + inside


def capsule_sdf(p, a, b, r):
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0, 1)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=-1) - r


def test_convex_sdf_is_exact_for_a_box():
    half = np.array([0.03, 0.02, 0.01])
    box = trimesh.creation.box(extents=2 * half)
    p = np.random.default_rng(0).uniform(-0.06, 0.06, (5000, 3))
    assert np.allclose(convex_sdf(box, p), box_sdf(p, 0, half), atol=1e-9)


def test_segment_hits_hull():
    box = trimesh.creation.box(extents=[0.02, 0.02, 0.02])
    start = np.array([-0.1, 0.0, 0.0])
    ends = np.array([[0.1, 0.0, 0.0], [-0.011, 0.0, 0.0], [0.1, 0.05, 0.0], [-0.01, 0.0, 0.0]])
    assert segment_hits_hull(box, start, ends).tolist() == [True, False, False, False]


@pytest.fixture(scope="module")
def box_jaw():
    return load_gripper(EXAMPLE)


def test_preshape_sdf_matches_closed_form_within_half_a_voxel(box_jaw):
    voxel = box_jaw.description.sdf_voxel
    rng = np.random.default_rng(1)
    lo, hi = np.asarray(box_jaw.sdf_grid.origin), box_jaw.sdf_grid.upper
    for k, p in enumerate(box_jaw.preshapes):
        q = p.joints["left_slide"]
        pts = rng.uniform(lo, hi, (4000, 3))
        ref = np.minimum.reduce(
            [
                box_sdf(pts, np.array([0, 0, 0.02]), np.array([0.04, 0.06, 0.02])),
                capsule_sdf(pts, np.array([0, 0.03 + q, 0.05]), np.array([0, 0.03 + q, 0.10]), 0.008),
                capsule_sdf(pts, np.array([0, -0.03 - q, 0.05]), np.array([0, -0.03 - q, 0.10]), 0.008),
            ]
        )
        ours = box_jaw.sdf(torch.as_tensor(pts)[None], torch.tensor([k]))[0].numpy()
        band = np.abs(ref) < SDF_BAND  # distances are exact within the band, bounds beyond it
        err = np.abs(ours - ref)[band]
        assert band.sum() > 1000
        assert err.max() < 0.5 * voxel, f"preshape {p.name}: max error {err.max():.5f} m"
        far = ref >= SDF_BAND
        assert (ours[far] >= SDF_BAND - 0.5 * voxel).all()
        # the sign is right wherever the distance is not tiny
        clear = np.abs(ref) > 0.5 * voxel
        assert np.array_equal(np.sign(ours[clear]), np.sign(ref[clear]))


def test_sdf_is_zero_on_the_surface_clouds(box_jaw):
    for k, p in enumerate(box_jaw.preshapes):
        for pts in (p.points_G, p.points_S):
            d = box_jaw.sdf(torch.as_tensor(pts)[None], torch.tensor([k]))[0]
            # the clouds are voxel averages of surface samples: within a voxel of the surface
            assert d.abs().max() < box_jaw.description.full_voxel


@pytest.mark.parametrize("name", ["franka", "kg3", "barrett"])
def test_builtin_sdf_sign(name):
    g = load_gripper(name)
    for k, p in enumerate(g.preshapes):
        # free space at the grasp centre, solid just inside the palm's inner face
        free = g.sdf(torch.as_tensor(p.grasp_center)[None, None], torch.tensor([k]))
        assert float(free) > 0.005
        inward = p.points_S - 0.004 * p.normals_S
        d = g.sdf(torch.as_tensor(inward)[None], torch.tensor([k]))[0]
        assert (d < 0).float().mean() > 0.9
