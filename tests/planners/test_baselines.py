"""Baselines: the GPD-style antipodal sampler and the random floor (docs/BASELINES.md)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from shapegrasp.errors import ConfigError
from shapegrasp.geometry import quaternion as Q
from shapegrasp.geometry import transforms as tf
from shapegrasp.grippers import load_gripper
from shapegrasp.grippers.sdf import convex_sdf
from shapegrasp.io.prepare import prepare
from shapegrasp.planners import plan
from shapegrasp.planners.baselines import antipodal_candidates, baseline_problem, estimate_normals, hand_geometry
from shapegrasp.planners.config import AntipodalConfig, config_from_dict
from tests.planners.conftest import box_scene

BOX = np.array([0.04, 0.06, 0.08])  # x, y, z extents; standing on the table at z = 0


def posed(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return tf.transform_points(torch.as_tensor(pose, dtype=torch.float64), torch.as_tensor(pts, dtype=torch.float64)).numpy()


def _inv(pose):
    return tf.invert_pose(torch.as_tensor(pose, dtype=torch.float64)).numpy()


def _parts(g, k):
    from shapegrasp.grippers.model import hand_model, joint_qpos, preshape_parts

    m = hand_model(g.description)
    parts = preshape_parts(m, joint_qpos(m, g.description, g.preshapes[k].joints))
    return [(p.hull, p.pose) for p in parts]


def assert_collision_free(g, inp, grasps):
    """Independent check: the exact SDF of every convex part of the hand at its pose, and the table."""
    scene = posed(inp.T_cloud_plan, inp.scene_points)  # grasps are in the cloud frame
    for gr in grasps:
        assert gr.clearance >= 0
        local = tf.inverse_transform_points(torch.as_tensor(gr.pose), torch.as_tensor(scene)).numpy()
        d = np.min([convex_sdf(h, posed(_inv(pose), local)) for h, pose in _parts(g, gr.preshape_index)], axis=0)
        # the planners read a 2.5 mm grid trilinearly: allow half a voxel
        assert d.min() > -0.5 * g.description.sdf_voxel, f"{gr.preshape}: point {-d.min() * 1000:.2f} mm inside"
        if inp.has_table:
            G = g.preshapes[gr.preshape_index].points_G
            assert posed(gr.pose, G)[:, 2].min() > -1e-3, "hand below the table"
            assert posed(gr.pregrasp, G)[:, 2].min() > -1e-3, "pre-grasp below the table"


@pytest.fixture(scope="module")
def franka():
    return load_gripper("franka")


@pytest.fixture(scope="module", params=["full", "partial"])
def box(request):
    pts, cam = box_scene(size=tuple(BOX), partial=request.param == "partial")
    return request.param, prepare(pts, table="z0", viewpoint=cam if request.param == "partial" else None)


def face_samples(axis: int, sign: float, n: int = 15) -> np.ndarray:
    """A grid of points on the box face with outward normal ``sign`` along ``axis`` (cloud frame)."""
    others = [i for i in range(3) if i != axis]
    u, v = np.meshgrid(np.linspace(-0.45, 0.45, n), np.linspace(-0.45, 0.45, n))
    pts = np.zeros((u.size, 3))
    pts[:, axis] = sign * BOX[axis] / 2
    pts[:, others[0]] = u.ravel() * BOX[others[0]]
    pts[:, others[1]] = v.ravel() * BOX[others[1]]
    pts[:, 2] += BOX[2] / 2
    return pts


def test_normals_of_a_box_point_out_of_its_faces():
    pts, cam = box_scene(size=tuple(BOX), partial=False)
    obj = pts[pts[:, 2] > 0.002]
    n = estimate_normals(obj, k=12)
    centre = np.array([0.0, 0.0, BOX[2] / 2])
    for axis in range(3):
        for sign in (-1.0, 1.0):
            if axis == 2 and sign < 0:
                continue  # the bottom face is on the table, not in the cloud
            face = np.abs(obj[:, axis] - centre[axis] - sign * BOX[axis] / 2) < 1e-4
            others = [i for i in range(3) if i != axis]
            # away from the edges, where the neighbourhood spans two faces
            inner = np.all(np.abs(obj[:, others] - centre[others]) < BOX[others] / 2 - 0.01, axis=1)
            sel = face & inner
            assert sel.sum() > 10
            assert (n[sel, axis] * sign).min() > 0.99, (axis, sign)


def test_normals_of_a_single_view_face_the_sensor():
    pts, cam = box_scene(size=tuple(BOX), partial=True)
    obj = pts[pts[:, 2] > 0.002]
    n = estimate_normals(obj, k=12, viewpoint=cam)
    assert (((cam - obj) * n).sum(1) > 0).mean() > 0.99


def test_antipodal_grasps_close_across_opposite_faces_of_a_box(box, franka):
    kind, inp = box
    res = plan(inp, franka, method="antipodal", seed=0)
    assert res.method == "antipodal" and len(res.grasps) >= 10
    scores = [g.score for g in res.grasps]
    assert scores == sorted(scores, reverse=True)
    pb = baseline_problem(inp, franka, 128, torch.device("cpu"), 0)
    cand, _ = antipodal_candidates(pb, inp, AntipodalConfig(), 0)  # the same run, to read its contacts
    axes = _closes_across_opposite_faces(franka, res.grasps[:5], tol_deg=10.0, fingers_outside=True)
    for gr, axis in zip(res.grasps[:5], axes):
        assert cand.force_closure[gr.particle] and cand.score[gr.particle].item() == pytest.approx(gr.score, abs=1e-6)
        if kind == "full":
            # the planner's own contact patches sit on the two opposite faces
            contacts = inp.to_cloud(cand.contacts[gr.particle].numpy().astype(np.float64))  # (2, 3)
            off = contacts[:, axis] - (BOX[2] / 2 if axis == 2 else 0.0)
            assert np.all(np.abs(np.abs(off) - BOX[axis] / 2) < 0.004) and off[0] * off[1] < 0, off


@pytest.mark.parametrize("method", ["antipodal", "random"])
def test_returned_grasps_are_collision_free(box_input, franka, method):
    res = plan(box_input, franka, method=method, seed=0)
    assert res.method == method and len(res.grasps) >= 5
    assert_collision_free(franka, box_input, res.grasps[:10])
    g = res.grasps[0]
    assert np.isfinite(g.matching_error) and np.isfinite(g.com_distance)
    assert np.allclose(g.pregrasp[:3], g.pose[:3] - 0.15 * Q.to_rotmat(torch.as_tensor(g.pose[3:])).numpy()[:, 2])
    assert {"setup", "optimise", "select", "total"} <= set(res.timing)


def test_an_object_without_a_table(franka):
    pts, _ = box_scene(size=tuple(BOX), partial=False)
    inp = prepare(pts[pts[:, 2] > 0.002], table="none")
    for method in ("antipodal", "random"):
        res = plan(inp, franka, method=method, seed=0)
        assert len(res.grasps) >= 5 and not res.frame["has_table"]
        assert_collision_free(franka, inp, res.grasps[:3])


def test_a_three_finger_hand_is_treated_as_a_parallel_gripper(box_input):
    g = load_gripper("kg3")
    res = plan(box_input, g, method="antipodal", seed=0)
    assert len(res.grasps) >= 5
    assert res.stats["candidates"] == 2 * 60 * 8  # kg3 is not half-turn symmetric: both closing senses
    assert_collision_free(g, box_input, res.grasps[:3])


@pytest.mark.parametrize("method", ["antipodal", "random", "splitpso"])
def test_seeded_runs_are_identical_and_other_seeds_differ(box_input, franka, method):
    config = {"palm_iterations": 10, "refine_iterations": 5} if method == "splitpso" else None

    def run(seed):
        d = plan(box_input, franka, method=method, seed=seed, config=config).to_dict()
        d.pop("timing")
        d["stats"].pop("stage_seconds", None)
        return d

    a, b, c = run(5), run(5), run(6)
    assert a == b
    assert [g["pose"] for g in a["grasps"]] != [g["pose"] for g in c["grasps"]]


def test_config_overrides_and_bad_values():
    cfg = config_from_dict("antipodal", {"surface_points": 10, "approach_rotations": 4, "closing_flips": "always"})
    assert (cfg.surface_points, cfg.approach_rotations, cfg.closing_flips) == (10, 4, "always")
    for bad in ({"friction": -1.0}, {"closing_flips": "sometimes"}, {"normal_neighbours": 2}, {"nope": 1}):
        with pytest.raises(ConfigError):
            config_from_dict("antipodal", bad)
    with pytest.raises(ConfigError):
        config_from_dict("random", {"samples": 0})
    assert config_from_dict("random", {"position_noise": 0.01}).position_noise == 0.01


def test_plan_antipodal_from_the_command_line(tmp_path, capsys):
    from shapegrasp.cli.main import main
    from shapegrasp.io.clouds import write_cloud

    pts, _ = box_scene(size=tuple(BOX))
    cloud = tmp_path / "box.ply"
    write_cloud(cloud, pts)
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("surface_points: 20\napproach_rotations: 6\n")
    out = tmp_path / "grasps.json"
    rc = main(["plan", "--cloud", str(cloud), "--table", "z0", "--method", "antipodal", "--config", str(cfg), "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    data = json.loads(out.read_text())
    assert data["method"] == "antipodal" and data["grasps"]
    assert data["stats"]["candidates"] == 20 * 6 and data["config"]["surface_points"] == 20
    scores = [g["score"] for g in data["grasps"]]
    assert scores == sorted(scores, reverse=True)
    out2 = tmp_path / "random.json"
    assert main(["plan", "--cloud", str(cloud), "--table", "z0", "--method", "random", "--out", str(out2)]) == 0
    assert json.loads(out2.read_text())["method"] == "random"


def _closes_across_opposite_faces(franka, grasps, tol_deg, fingers_outside=False):
    """Independent geometry: the closing axis is a face normal of the true box and both of its
    faces overlap the closing region of the finger pads, one on each side of the grasp centre
    (measured over the face's samples in the region; with ``fingers_outside``, over the whole face,
    and no finger inside the box). Returns each grasp's closing axis (0, 1, 2: x, y, z)."""
    hand = hand_geometry(franka, torch.device("cpu"), torch.float64)
    axes = []
    for gr in grasps:
        R = Q.to_rotmat(torch.as_tensor(gr.pose[3:])).numpy()
        closing = R[:, 1]
        axis = int(np.abs(closing).argmax())
        angle = math.degrees(math.acos(min(1.0, abs(closing[axis]))))
        assert angle < tol_deg, f"closing axis {angle:.1f} degrees off the face normal"
        k = gr.preshape_index
        ys = []
        for sign in (-1.0, 1.0):
            local = (face_samples(axis, sign) - gr.tcp) @ R  # TCP frame
            x, y, z = local.T
            inside = (x >= hand.x_lo[k].item()) & (x <= hand.x_hi[k].item())
            inside &= (z >= hand.z_palm[k].item()) & (z <= hand.z_tip[k].item())
            assert inside.sum() >= 3, f"face {sign:+.0f} of axis {axis} misses the fingers"
            if fingers_outside:
                assert np.all((y[inside] > hand.y_minus[k].item()) & (y[inside] < hand.y_plus[k].item())), "a finger inside the box"
            ys.append(y.mean() if fingers_outside else y[inside].mean())
        assert ys[0] * ys[1] < 0, "both faces on the same side of the grasp centre"
        axes.append(axis)
    return axes


def test_splitpso_finds_the_two_opposite_faces_of_a_box(box, franka):
    kind, inp = box
    res = plan(inp, franka, method="splitpso", seed=0)
    assert res.method == "splitpso" and len(res.grasps) >= 10
    _closes_across_opposite_faces(franka, res.grasps[:3], tol_deg=35.0)
    assert_collision_free(franka, inp, res.grasps[:10])
    st = res.stats
    assert st["swarms"] == 16 and st["swarm_size"] == 20 and sum(st["preshapes_chosen"]) == 16
    assert len(st["loss_history"]) == 60 + 20
    # each swarm's best only improves (a swarm remembers its best)
    assert np.all(np.diff(st["loss_history"][:60]) <= 1e-12)


def test_splitpso_runs_for_a_three_finger_hand_and_checks_its_options(box_input):
    g = load_gripper("kg3")
    res = plan(box_input, g, method="splitpso", seed=0, config={"palm_iterations": 20, "refine_iterations": 5})
    assert len(res.grasps) >= 3
    assert_collision_free(g, box_input, res.grasps[:3])
    for bad in ({"swarm_size": 1}, {"palm_iterations": 0}, {"inertia": -0.1}, {"swarms": 3}):
        with pytest.raises(ConfigError):
            config_from_dict("splitpso", bad)
