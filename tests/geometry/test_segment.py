"""Object segmentation on a table: apart, touching, concave single objects; statistical outliers."""

from __future__ import annotations

import numpy as np

from shapegrasp.geometry.segment import remove_statistical_outliers, segment_objects
from shapegrasp.io.prepare import fast_voxel_downsample
from tests.io.clutter_scenes import VIEWPOINT, clutter_scene


def _above(points, labels):
    keep = points[:, 2] > 0.004
    return points[keep], labels[keep]


def _voxels_with_labels(points, labels, voxel=0.005):
    vox, inverse = fast_voxel_downsample(points, voxel, return_inverse=True)
    lab = np.zeros(len(vox), dtype=int)
    np.maximum.at(lab, inverse, labels)  # one box per voxel in these scenes
    return vox, lab


def _purity(seg, truth):
    """Share of each true object's points in its most common segment, and whether objects differ."""
    major = [np.bincount(seg[truth == k]).argmax() for k in np.unique(truth)]
    share = [float((seg[truth == k] == m).mean()) for k, m in zip(np.unique(truth), major)]
    return min(share), len(set(major)) == len(major)


def test_objects_apart_and_touching_come_apart():
    # a tall box with a wide low one pushed against its front (a concave crease where the low
    # top meets the tall face), and a third box 5 cm away
    boxes = [((0.0, 0.0, 0.05), (0.06, 0.04, 0.10)), ((-0.08, 0.0, 0.02), (0.10, 0.11, 0.04)), ((0.0, 0.11, 0.03), (0.05, 0.05, 0.06))]
    pts, truth = _above(*clutter_scene(boxes))
    vox, lab = _voxels_with_labels(pts, truth)
    seg = segment_objects(vox, viewpoint=VIEWPOINT)
    share, distinct = _purity(seg, lab)
    assert distinct and share > 0.9
    assert len(np.unique(seg)) == 3


def test_a_bowl_and_a_mug_with_its_handle_stay_whole():
    rng = np.random.default_rng(0)
    # a bowl: the inside of a hemisphere of radius 8 cm (concave, seen from above), and its rim
    u = rng.uniform(0, 2 * np.pi, 6000)
    v = rng.uniform(0.2, 1.0, 6000)  # polar angle share: no floor at the very bottom
    r = 0.08
    bowl = np.c_[r * np.sin(v * np.pi / 2) * np.cos(u), r * np.sin(v * np.pi / 2) * np.sin(u), r - r * np.cos(v * np.pi / 2) + 0.005]
    # a mug: a cylinder wall with a handle ring 8 mm off its side (a gap, not a link)
    h = rng.uniform(0.0, 0.1, 4000)
    a = rng.uniform(0, 2 * np.pi, 4000)
    wall = np.c_[0.04 * np.cos(a), 0.04 * np.sin(a), h] + [0.3, 0.0, 0.0]
    t = rng.uniform(0, 2 * np.pi, 600)
    handle = np.c_[0.3 + 0.075 + 0.02 * np.cos(t), rng.uniform(-0.006, 0.006, 600), 0.05 + 0.03 * np.sin(t)]
    handle = handle[handle[:, 0] > 0.3 + 0.048]  # the part of the ring outside the wall, a gap away
    for cloud in (bowl, np.r_[wall, handle]):
        vox = fast_voxel_downsample(cloud, 0.005)
        seg = segment_objects(vox, viewpoint=np.array([0.0, 0.0, 0.6]))
        assert len(np.unique(seg)) == 1, np.bincount(seg)


def test_labels_are_ordered_by_size_and_deterministic():
    boxes = [((0.0, 0.0, 0.02), (0.04, 0.04, 0.04)), ((0.15, 0.0, 0.05), (0.06, 0.06, 0.10))]
    pts, _ = _above(*clutter_scene(boxes, seed=3))
    vox = fast_voxel_downsample(pts, 0.005)
    a = segment_objects(vox, viewpoint=VIEWPOINT)
    np.testing.assert_array_equal(a, segment_objects(vox, viewpoint=VIEWPOINT))
    sizes = np.bincount(a)
    assert len(sizes) == 2 and sizes[0] >= sizes[1]
    assert vox[a == 0, 2].max() > 0.08  # the larger one is the tall box


def test_statistical_outliers_are_stray_points_only():
    pts, _ = _above(*clutter_scene([((0.0, 0.0, 0.05), (0.06, 0.04, 0.10))]))
    vox = fast_voxel_downsample(pts, 0.005)
    rng = np.random.default_rng(1)
    stray = rng.uniform([-0.2, -0.2, 0.05], [0.2, 0.2, 0.3], (30, 3))
    stray = stray[np.linalg.norm(stray[:, None] - vox[None], axis=2).min(axis=1) > 0.03]
    keep = remove_statistical_outliers(np.r_[vox, stray], min_distance=0.015)
    assert keep[: len(vox)].all()  # the box keeps every point
    assert not keep[len(vox) :].any()  # no stray point survives


def test_flying_pixels_are_found_from_the_cloud_and_its_viewpoint():
    from shapegrasp.geometry.segment import flying_pixels

    # a pinhole view: a foreground board at 0.5 m over the left half, a wall at 0.7 m behind it,
    # and along the board's edge mixed returns somewhere between the two
    rng = np.random.default_rng(0)
    H, W, f = 120, 160, 150.0
    v, u = np.mgrid[0:H, 0:W].astype(float)
    depth = np.where(u < 80, 0.5, 0.7) + rng.normal(0, 0.0008, (H, W))
    edge = (u == 79) | (u == 80)
    fly = edge & (rng.random((H, W)) < 0.5)
    depth[fly] = 0.5 + rng.uniform(0.15, 0.85, fly.sum()) * 0.2
    pts = np.stack([(u - W / 2) * depth / f, (v - H / 2) * depth / f, depth], axis=-1).reshape(-1, 3)
    found = flying_pixels(pts, np.zeros(3))
    fly = fly.reshape(-1)
    assert found[fly].mean() > 0.8
    assert found[~fly].mean() < 0.005


def test_the_floor_inside_a_pan_is_part_of_it_even_seen_apart():
    rng = np.random.default_rng(4)
    # a pan: a ring wall of radius 12 cm, 5 cm high, and its floor seen only in the middle, 3 cm
    # away from the wall's foot (the rest hidden by the near wall): two components, one object
    a = rng.uniform(0, 2 * np.pi, 5000)
    wall = np.c_[0.12 * np.cos(a), 0.12 * np.sin(a), rng.uniform(0.0, 0.05, 5000)]
    r = 0.09 * np.sqrt(rng.uniform(0, 1, 3000))
    b = rng.uniform(0, 2 * np.pi, 3000)
    floor = np.c_[r * np.cos(b), r * np.sin(b), np.full(3000, 0.006)]
    vox = fast_voxel_downsample(np.r_[wall, floor], 0.005)
    seg = segment_objects(vox, viewpoint=np.array([-0.5, 0.0, 0.5]))
    assert len(np.unique(seg)) == 1
    # without the table-frame rules the floor stands apart
    assert len(np.unique(segment_objects(vox, viewpoint=np.array([-0.5, 0.0, 0.5]), standing=None))) == 2
