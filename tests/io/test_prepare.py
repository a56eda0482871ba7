"""prepare(): R, C, frames and CoM on synthetic box-on-table scenes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from shapegrasp.errors import CloudError, ConfigError
from shapegrasp.geometry import transforms as tf
from shapegrasp.geometry.cloud import voxel_downsample
from shapegrasp.geometry.table import MIN_TABLE_HEIGHT, NOISE_FREE_CUT
from shapegrasp.io.prepare import TABLE_MARGIN, fast_voxel_downsample, narrowest_width, prepare

BOX_CENTRE = np.array([0.05, 0.02, 0.05])  # the box of conftest.table_scene
BOX_SIZE = np.array([0.06, 0.04, 0.10])


def _back_to_cloud(pin, points_plan: np.ndarray) -> np.ndarray:
    """Map planning-frame points to the input frame through the shared transform code."""
    T = torch.as_tensor(pin.T_cloud_plan, dtype=torch.float64)
    return tf.transform_points(T, torch.as_tensor(points_plan, dtype=torch.float64)).numpy()


def _check_box_scene(pin, box_centre_plan: np.ndarray) -> None:
    R, C = pin.object_points, pin.scene_points
    assert pin.has_table
    assert (R[:, 2] > MIN_TABLE_HEIGHT).all() and R[:, 2].max() < BOX_SIZE[2] + 0.005  # the adaptive object/table cut
    # R is the box (within its bounding circle; the box's yaw is arbitrary) and C holds the table.
    assert (np.linalg.norm(R[:, :2] - box_centre_plan[:2], axis=1) <= np.linalg.norm(BOX_SIZE[:2]) / 2 + 0.004).all()
    table_c = C[np.abs(C[:, 2]) <= 0.005]
    assert len(table_c) > 200 and len(C) <= 1900
    assert np.abs(table_c[:, :2]).max() > 0.1  # table reaches well beyond the box
    # The CoM is the centroid of R, near the box centre (the box's hidden bottom pulls it up a bit).
    np.testing.assert_allclose(pin.com, R.mean(axis=0))
    assert np.linalg.norm(pin.com[:2] - box_centre_plan[:2]) < 0.005
    assert abs(pin.com[2] - box_centre_plan[2]) < 0.015
    # The planning origin is R's centroid dropped onto the table.
    np.testing.assert_allclose(pin.com[:2], 0.0, atol=1e-12)
    assert 0.038 < pin.narrowest_width < 0.05  # the box's narrowest side is 4 cm (plus noise)


def test_z0_scene(scene):
    pts, is_box = scene()
    pin = prepare(pts, table="z0")
    q = pin.T_cloud_plan[3:]
    np.testing.assert_allclose(q, [1, 0, 0, 0])  # z0 keeps the axes: a pure shift
    np.testing.assert_allclose(pin.T_cloud_plan[:2], pts[is_box][:, :2].mean(axis=0), atol=0.004)
    assert pin.T_cloud_plan[2] == 0.0
    _check_box_scene(pin, BOX_CENTRE - pin.T_cloud_plan[:3])
    box_local = pin.object_points - (BOX_CENTRE - pin.T_cloud_plan[:3])
    assert (np.abs(box_local) <= BOX_SIZE / 2 + 0.004).all()
    assert pin.n_input == len(pts) and pin.voxel == 0.005


@pytest.mark.parametrize("seed", [0, 1])
def test_auto_scene_seen_by_a_tilted_camera(scene, random_pose, seed):
    pts, is_box = scene(seed=seed, n_outliers=50)
    R, t = random_pose(seed)
    pts_c = pts @ R.T + t  # the same scene in a camera's frame
    pin = prepare(pts_c, table="auto", seed=seed)
    # The planning frame's z axis is the table normal (up), the box stands on z = 0.
    T_R = _pose_rot(pin.T_cloud_plan)
    assert np.degrees(np.arccos(np.clip(T_R[:, 2] @ R[:, 2], -1, 1))) < 1.0
    box_centre_plan = (R @ BOX_CENTRE + t - pin.T_cloud_plan[:3]) @ T_R
    _check_box_scene(pin, box_centre_plan)
    # Planning points go back to the input frame exactly, and land on the input points' surfaces.
    back = _back_to_cloud(pin, pin.object_points)
    np.testing.assert_allclose(pin.to_cloud(pin.object_points), back, atol=1e-12)
    np.testing.assert_allclose(tf.inverse_transform_points(
        torch.as_tensor(pin.T_cloud_plan), torch.as_tensor(back)).numpy(), pin.object_points, atol=1e-9)  # fmt: skip
    box_local = (back - t) @ R - BOX_CENTRE  # each R point is within noise of the box surface
    assert (np.abs(box_local) <= BOX_SIZE / 2 + 0.004).all()


def _pose_rot(T: np.ndarray) -> np.ndarray:
    from shapegrasp.geometry import quaternion as quat

    return quat.to_rotmat(torch.as_tensor(T[3:], dtype=torch.float64)).numpy()


def test_round_trip_of_raw_input_points(scene, random_pose):
    pts, _ = scene(seed=3)
    R, t = random_pose(3)
    pts_c = pts @ R.T + t
    pin = prepare(pts_c, table="auto")
    T = torch.as_tensor(pin.T_cloud_plan, dtype=torch.float64)
    plan = tf.inverse_transform_points(T, torch.as_tensor(pts_c)).numpy()
    np.testing.assert_allclose(_back_to_cloud(pin, plan), pts_c, atol=1e-9, rtol=0)


def test_given_plane_matches_auto_and_viewpoint_goes_to_the_planning_frame(scene, random_pose):
    pts, _ = scene(seed=4)
    R, t = random_pose(4)
    pts_c = pts @ R.T + t
    n_down = -R[:, 2]  # a downward normal is flipped to the object's side
    vp_cloud = R @ np.array([-0.4, 0.0, 0.5]) + t
    pin = prepare(pts_c, table=(n_down, float(n_down @ t)), viewpoint=vp_cloud)
    T_R = _pose_rot(pin.T_cloud_plan)
    np.testing.assert_allclose(T_R[:, 2], R[:, 2], atol=1e-12)
    np.testing.assert_allclose(pin.viewpoint, (vp_cloud - pin.T_cloud_plan[:3]) @ T_R, atol=1e-12)
    assert pin.viewpoint[2] == pytest.approx(0.5, abs=1e-9)  # 0.5 m above the table top


def test_none_keeps_the_input_frame(scene):
    pts, is_box = scene()
    box = pts[is_box]
    pin = prepare(box, table="none")
    assert not pin.has_table
    np.testing.assert_array_equal(pin.T_cloud_plan, [0, 0, 0, 1, 0, 0, 0])
    ref, _ = voxel_downsample(box, 0.005)
    np.testing.assert_allclose(pin.object_points, ref, atol=1e-12)
    assert len(pin.scene_points) == min(len(ref), 1900)


def test_auto_without_a_table_proceeds_without_one(scene):
    pts, is_box = scene()
    pin = prepare(pts[is_box & (pts[:, 2] > 0.02)], table="auto")
    assert not pin.has_table


@pytest.mark.parametrize("budget,gap", [(1100, 0.025), (1900, 0.02)])
def test_scene_budget_keeps_the_table_near_the_object(scene, budget, gap):
    from scipy.spatial import cKDTree

    pts, _ = scene(n_table=60000, half=0.5)
    pin = prepare(pts, table="z0", max_scene_points=budget)
    C, R = pin.scene_points, pin.object_points
    assert budget - 50 <= len(C) <= budget
    table_c = C[np.abs(C[:, 2]) <= 0.005]
    # Every input table point near the object has a C point within `gap`: the table is covered.
    table_in = pts[np.abs(pts[:, 2]) <= 0.005] - pin.T_cloud_plan[:3]
    lo, hi = R[:, :2].min(axis=0) - TABLE_MARGIN, R[:, :2].max(axis=0) + TABLE_MARGIN
    near = table_in[np.all((table_in[:, :2] >= lo) & (table_in[:, :2] <= hi), axis=1)]
    dist, _ = cKDTree(table_c[:, :2]).query(near[:, :2])
    assert dist.max() < gap
    # The object takes at most three quarters of C, and all of it when it fits.
    Rs_all = {tuple(p) for p in R.tolist()}
    n_obj = sum(tuple(p) in Rs_all for p in C.tolist())
    assert n_obj == min(len(R), budget - budget // 4)
    if len(R) <= budget - budget // 4:
        Rs = {tuple(p) for p in R.tolist()}
        assert sum(tuple(p) in Rs for p in C.tolist()) == len(R)


def test_object_larger_than_the_budget_is_subsampled_in_c(scene):
    pts, _ = scene()
    pin = prepare(pts, table="z0", voxel=0.002, max_scene_points=400)
    assert len(pin.object_points) > 400 and len(pin.scene_points) <= 400
    assert (np.abs(pin.scene_points[:, 2]) <= 0.005).sum() >= 100  # a quarter is kept for the table


def test_seeded_and_deterministic(scene):
    pts, _ = scene(n_outliers=100)
    a, b = prepare(pts, seed=3), prepare(pts, seed=3)
    np.testing.assert_array_equal(a.scene_points, b.scene_points)
    np.testing.assert_array_equal(a.T_cloud_plan, b.T_cloud_plan)


def test_crop(scene):
    pts, is_box = scene()
    pin = prepare(pts, table="z0", crop=([-0.1, -0.1, -0.05], [0.1, 0.1, 0.3]))
    assert pin.n_input == len(pts)
    C = pin.scene_points + pin.T_cloud_plan[:3]
    assert (np.abs(C[:, :2]) <= 0.1 + 1e-9).all()
    with pytest.raises(CloudError, match="crop box keeps only 0"):
        prepare(pts, crop=([1, 1, 1], [2, 2, 2]))


def test_object_cropped_out_is_reported(scene):
    pts, is_box = scene()
    keep = ~is_box | (pts[:, 2] < 0.004)  # only the box's lowest millimetres remain
    with pytest.raises(CloudError, match="above the table; is the object cropped out"):
        prepare(pts[keep], table="z0")


@pytest.mark.parametrize(
    "points,match",
    [
        (np.zeros((0, 3)), "empty"),
        (np.zeros((31, 3)), "only 31"),
        (np.full((40, 3), np.nan), "NaN"),
        (np.random.default_rng(0).uniform(0, 400, (100, 3)), "--units mm"),
    ],  # fmt: skip
)
def test_bad_clouds(points, match):
    with pytest.raises(CloudError, match=match):
        prepare(points)


def test_bad_arguments(scene):
    pts, _ = scene()
    with pytest.raises(ConfigError, match="table mode"):
        prepare(pts, table="floor")
    with pytest.raises(ConfigError, match="plane"):
        prepare(pts, table=(1, 2, 3))
    with pytest.raises(ConfigError, match="voxel"):
        prepare(pts, voxel=0)


def test_million_points(scene):
    rng = np.random.default_rng(0)
    pts, _ = scene(n_table=900_000, n_box=100_000, half=0.4)
    pts = pts + rng.normal(0, 1e-4, pts.shape)
    pin = prepare(pts, table="z0")
    assert pin.n_input == 1_000_000 and pin.voxel == 0.005
    assert 300 < len(pin.object_points) < 3000  # a 6 x 4 x 10 cm box at 5 mm voxels
    assert len(pin.scene_points) <= 1900


def test_fast_voxel_downsample_matches_the_reference():
    pts = np.random.default_rng(0).normal(size=(5000, 3)) * 0.1
    ref, _ = voxel_downsample(pts, 0.01)
    np.testing.assert_allclose(fast_voxel_downsample(pts, 0.01), ref, atol=1e-15)


def test_narrowest_width_of_a_slab():
    rng = np.random.default_rng(0)
    slab = rng.uniform([-0.1, -0.1, -0.01], [0.1, 0.1, 0.01], (2000, 3))
    assert 0.019 < narrowest_width(slab) < 0.025


@pytest.mark.parametrize("table_mode", ["z0", "auto"])
def test_a_3mm_card_on_a_noisy_table_is_object_not_table(table_mode):
    """Sensor noise of 1 mm per point: a fixed 5 mm cut would take the card for table; the cut
    adapted to the table's noise (cells straddling the table top) keeps it, and no table noise."""
    rng = np.random.default_rng(0)
    table = np.c_[rng.uniform(-0.25, 0.25, (60000, 2)), rng.normal(0.0, 0.001, 60000)]
    table = table[~((np.abs(table[:, 0]) < 0.04) & (np.abs(table[:, 1]) < 0.02))]
    card = np.c_[rng.uniform(-0.04, 0.04, 4000), rng.uniform(-0.02, 0.02, 4000), 0.003 + rng.normal(0.0, 0.001, 4000)]
    pin = prepare(np.r_[table, card], table=table_mode, seed=0, viewpoint=np.array([-0.4, 0.0, 0.4]))
    R_in = pin.to_cloud(pin.object_points)
    assert len(R_in) >= 100  # the card covers 128 cells of 5 mm
    assert np.all(np.abs(R_in[:, 0]) < 0.045) and np.all(np.abs(R_in[:, 1]) < 0.025)  # nothing but the card
    assert np.ptp(R_in[:, 0]) > 0.07 and np.ptp(R_in[:, 1]) > 0.03


def _card_surface(rng, thickness: float, n: int = 6000) -> np.ndarray:
    """Points on every face of a 8 x 4 cm card ``thickness`` thick lying on z = 0 (a full cloud)."""
    top = np.c_[rng.uniform(-0.04, 0.04, (n, 1)), rng.uniform(-0.02, 0.02, (n, 1)), np.full((n, 1), thickness)]
    bottom = top * [1.0, 1.0, 0.0]
    sides = np.c_[rng.choice([-0.04, 0.04], n // 4), rng.uniform(-0.02, 0.02, n // 4), rng.uniform(0.0, thickness, n // 4)]
    return np.r_[top, bottom, sides]


@pytest.mark.parametrize("with_table", [False, True])
def test_a_card_thinner_than_half_a_voxel_keeps_its_top_face(with_table):
    """A full cloud of a 2.4 mm card: the cells that straddle the table top average its top face
    with its underside (1.2 mm, below the 2 mm cut); the second look keeps the top face, at its
    height, and none of the underside or the table."""
    rng = np.random.default_rng(0)
    pts = _card_surface(rng, 0.0024)
    if with_table:
        table = np.c_[rng.uniform(-0.2, 0.2, (40000, 2)), np.zeros(40000)]
        pts = np.r_[pts, table[~((np.abs(table[:, 0]) < 0.04) & (np.abs(table[:, 1]) < 0.02))]]
    pin = prepare(pts, table="z0")
    R = pin.object_points
    assert len(R) >= 100  # the card's top face covers 128 cells of 5 mm
    assert (R[:, 2] > MIN_TABLE_HEIGHT).all() and (R[:, 2] <= 0.0024 + 1e-9).all()  # its top face (and the top of its sides)
    assert np.median(R[:, 2]) == pytest.approx(0.0024)
    R_in = pin.to_cloud(R)
    assert np.ptp(R_in[:, 0]) > 0.07 and np.ptp(R_in[:, 1]) > 0.03
    # under 1 mm of sensor noise the cells straddling the table top see it (their averages
    # stand clear of the table's), and nothing of the table joins it
    noisy = pts + np.c_[np.zeros((len(pts), 2)), rng.normal(0.0, 0.001, len(pts))]
    R_in = prepare(noisy, table="z0").object_points
    R_in = R_in - R_in.mean(axis=0)
    assert len(R_in) >= 100 and (np.abs(R_in[:, 0]) < 0.045).all() and (np.abs(R_in[:, 1]) < 0.025).all()


@pytest.mark.parametrize("with_table", [False, True])
def test_a_noise_free_2mm_card_is_found_where_the_2mm_cut_leaves_nothing(with_table):
    """A cloud sampled from a mesh: the table shows no noise and the card's top face stands at
    the 2 mm cut exactly; the last look cuts lower and finds the card (not the table), and a
    2.4 mm card keeps the 2 mm cut's points (the last look is not taken)."""
    rng = np.random.default_rng(0)
    for thickness in (0.002, 0.0024):
        pts = _card_surface(rng, thickness)
        if with_table:
            table = np.c_[rng.uniform(-0.2, 0.2, (40000, 2)), np.zeros(40000)]
            pts = np.r_[pts, table[~((np.abs(table[:, 0]) < 0.04) & (np.abs(table[:, 1]) < 0.02))]]
        R = prepare(pts, table="z0").object_points
        assert len(R) >= 100
        assert np.median(R[:, 2]) == pytest.approx(thickness)
        assert (R[:, 2] > (NOISE_FREE_CUT if thickness == 0.002 else MIN_TABLE_HEIGHT)).all()
        R_in = R - R.mean(axis=0)
        assert (np.abs(R_in[:, 0]) < 0.045).all() and (np.abs(R_in[:, 1]) < 0.025).all()
    with pytest.raises(CloudError, match="above the table; is the object cropped out"):
        prepare(_card_surface(rng, 0.0004), table="z0")  # thinner than the last look's cut


def test_table_noise_alone_is_not_an_object():
    """The second look for thin objects does not turn a noisy empty table into one."""
    rng = np.random.default_rng(1)
    table = np.c_[rng.uniform(-0.2, 0.2, (80000, 2)), rng.normal(0.0, 0.0008, 80000)]
    with pytest.raises(CloudError, match="above the table; is the object cropped out"):
        prepare(table, table="z0")
