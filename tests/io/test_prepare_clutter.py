"""prepare() on cluttered tables: choosing the object (target point, labels), neighbours as
obstacles in C, every object at once, and the one-line errors of bad choices."""

from __future__ import annotations

import numpy as np
import pytest

from shapegrasp.errors import CloudError, ConfigError
from shapegrasp.io.prepare import prepare, prepare_objects
from tests.io.clutter_scenes import VIEWPOINT, clutter_scene

# a tall box with a low wide one pushed against its front, and a cube 6 cm to the side
BOXES = [
    ((0.0, 0.0, 0.05), (0.06, 0.04, 0.10)),
    ((-0.08, 0.0, 0.02), (0.10, 0.11, 0.04)),
    ((0.0, 0.12, 0.03), (0.05, 0.05, 0.06)),
]


@pytest.fixture(scope="module")
def clutter():
    return clutter_scene(BOXES)


def _in_box(points_cloud: np.ndarray, k: int, margin: float = 0.004) -> np.ndarray:
    c, s = (np.asarray(v) for v in BOXES[k])
    return np.all(np.abs(points_cloud - c) <= s / 2 + margin, axis=1)


@pytest.mark.parametrize("k", [0, 1, 2])
def test_a_target_point_selects_that_object_and_the_others_are_obstacles(clutter, k):
    pts, _ = clutter
    c, s = (np.asarray(v) for v in BOXES[k])
    target = c + np.array([0.0, 0.0, s[2] / 2])  # a point on its top
    pin = prepare(pts, table="z0", viewpoint=VIEWPOINT, target=target)
    R = pin.to_cloud(pin.object_points)
    assert _in_box(R, k).mean() > 0.97  # R is that box (touching neighbours come apart) ...
    assert _in_box(R, k).sum() > 0.9 * sum(_in_box(pin.to_cloud(p), k).sum() for p in [pin.object_points, pin.obstacle_points])
    # ... and the other boxes are in C, as obstacles
    obst = pin.to_cloud(pin.obstacle_points)
    for j in range(3):
        if j != k:
            assert _in_box(obst, j).sum() > 30
    C = pin.to_cloud(pin.scene_points)
    np.testing.assert_allclose(C[-len(obst) :], obst)  # C ends with the obstacles


def test_labels_select_the_labelled_object(clutter):
    pts, labels = clutter
    pin = prepare(pts, table="z0", viewpoint=VIEWPOINT, labels=labels, label=1)
    R = pin.to_cloud(pin.object_points)
    assert _in_box(R, 1).all()
    assert len(pin.obstacle_points) > 100


def test_prepare_objects_gives_one_input_per_object(clutter):
    pts, labels = clutter
    inputs = prepare_objects(pts, table="z0", viewpoint=VIEWPOINT)
    assert len(inputs) == 3
    found = sorted(int(np.argmax([_in_box(i.to_cloud(i.object_points), k).mean() for k in range(3)])) for i in inputs)
    assert found == [0, 1, 2]
    sizes = [len(i.object_points) for i in inputs]
    assert sizes == sorted(sizes, reverse=True)  # largest first
    by_label = prepare_objects(pts, table="z0", viewpoint=VIEWPOINT, labels=labels + 1)  # 0 (the table) is background
    assert len(by_label) == 3 and all(_in_box(i.to_cloud(i.object_points), k).all() for k, i in enumerate(by_label))


def test_without_a_choice_other_clusters_are_obstacles_not_dropped(clutter):
    pts, _ = clutter
    pin = prepare(pts, table="z0", viewpoint=VIEWPOINT)
    # the scene centre's cluster is planned for, the cube beside it is an obstacle
    assert _in_box(pin.to_cloud(pin.obstacle_points), 2).sum() > 30


def test_bad_choices_fail_in_one_line(clutter):
    pts, labels = clutter
    with pytest.raises(CloudError, match="no object point within 5 cm of the target"):
        prepare(pts, table="z0", target=[0.25, -0.25, 0.05])
    with pytest.raises(CloudError, match="has label 7"):
        prepare(pts, table="z0", labels=labels, label=7)
    with pytest.raises(CloudError, match="one integer per point"):
        prepare(pts, table="z0", labels=labels[:-1], label=1)
    with pytest.raises(ConfigError, match="labels and label go together"):
        prepare(pts, table="z0", labels=labels)
    with pytest.raises(ConfigError, match="not both"):
        prepare(pts, table="z0", labels=labels, label=1, target=[0, 0, 0])
    with pytest.raises(ConfigError, match="finite point"):
        prepare(pts, table="z0", target=[0.0, np.nan, 0.0])


def test_flying_pixels_between_objects_are_removed(clutter):
    pts, _ = clutter
    rng = np.random.default_rng(2)
    # flying pixels: a dozen returns (one every few pixel rows along the tall box's 4 cm back top
    # edge) somewhere between that edge and the table behind it
    a = np.c_[np.full(12, 0.03), np.linspace(-0.02, 0.02, 12), np.full(12, 0.1)]
    stray = a + rng.uniform(0.2, 0.8, (12, 1)) * (np.array([0.25, 0.0, 0.0]) - a)
    pin = prepare(np.r_[pts, stray], table="z0", viewpoint=VIEWPOINT, target=[0.0, 0.0, 0.1])
    kept = pin.to_cloud(np.r_[pin.object_points, pin.obstacle_points])
    d = np.linalg.norm(kept[:, None] - stray[None], axis=2).min(axis=0)
    assert (d > 0.004).mean() > 0.9  # almost no stray point survives
    raw = prepare(np.r_[pts, stray], table="z0", viewpoint=VIEWPOINT, target=[0.0, 0.0, 0.1], outliers=False, flying=False)
    kept_raw = raw.to_cloud(np.r_[raw.object_points, raw.obstacle_points])
    assert (np.linalg.norm(kept_raw[:, None] - stray[None], axis=2).min(axis=0) < 0.004).sum() >= 6  # without the filter they stay


def test_a_target_next_to_a_speck_selects_the_object_not_the_speck(clutter):
    pts, _ = clutter
    c, s = (np.asarray(v) for v in BOXES[0])
    top = c + np.array([0.0, 0.0, s[2] / 2])
    rng = np.random.default_rng(5)
    speck = top + np.array([0.0, 0.0, 0.04]) + rng.normal(0, 0.0015, (60, 3))  # a few voxels 4 cm above the top
    pin = prepare(np.r_[pts, speck], table="z0", viewpoint=VIEWPOINT, target=speck.mean(axis=0))
    whole = prepare(pts, table="z0", viewpoint=VIEWPOINT, target=top)
    # the box is planned for, not the speck (too small to be an object; an obstacle at most)
    assert _in_box(pin.to_cloud(pin.object_points), 0).sum() >= 0.95 * len(whole.object_points)
