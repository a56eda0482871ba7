"""Preshape clouds: the inner surface faces the grasp region, caching, descriptions."""

import shutil
from pathlib import Path

import mujoco
import numpy as np
import pytest
import yaml

from shapegrasp.errors import GripperError, InputFileError
from shapegrasp.grippers import builtin_names, load_description, load_gripper
from shapegrasp.grippers.model import PREFIX, ROOT, hand_spec

EXAMPLES = Path(__file__).resolve().parents[2] / "docs" / "examples" / "grippers"


@pytest.mark.parametrize("name", ["franka", "kg3", "barrett"])
def test_inner_surface_faces_the_grasp_region(name):
    g = load_gripper(name)
    for p in g.preshapes:
        to_center = p.grasp_center - p.points_S
        # every normal of S points into the closing region
        assert (np.einsum("ij,ij->i", p.normals_S, to_center) > 0).all()
        # S is a strict subset of the surface and the TCP lies between the fingers, in free space
        assert 16 <= len(p.points_S) < len(p.points_G)
        assert 0.03 < p.tcp[2] < 0.2
        assert np.linalg.norm(p.tcp[:2]) < 0.02


def test_franka_inner_surface_is_palm_and_finger_pads():
    g = load_gripper("franka")
    for p in g.preshapes:
        half = p.joints["panda_finger_joint1"]
        n, s = p.normals_S, p.points_S
        palm = n[:, 2] > 0.9
        pads = np.abs(n[:, 1]) > 0.9
        assert (palm | pads).mean() > 0.7  # the rest lie on the chamfers between them
        assert palm.sum() >= 4 and (pads & (s[:, 1] > 0)).sum() >= 4 and (pads & (s[:, 1] < 0)).sum() >= 4
        # pads face the other finger: a pad on +y has its normal along -y
        assert (np.sign(n[pads, 1]) == -np.sign(s[pads, 1])).all()
        # pads sit where the fingers are, within the opening
        assert np.abs(s[pads, 1]).max() < half + 0.003
        assert s[palm, 2].min() > 0.055


def test_preshapes_widen_in_order_for_franka():
    g = load_gripper("franka")
    widths = [p.points_S[:, 1].max() - p.points_S[:, 1].min() for p in g.preshapes]
    assert all(a > b for a, b in zip(widths, widths[1:]))
    assert len(g.preshapes) == 10
    assert g.max_opening == pytest.approx(0.08)


def test_builtin_names_and_tensors():
    assert set(builtin_names()) == {"franka", "kg3", "barrett", "robotiq85", "robotiq140"}  # the Robotiq hands need robosuite
    t = load_gripper("kg3").tensors()
    P = 3
    assert t.S.shape[0] == P and t.S_w.shape == t.S.shape[:2]
    assert t.sdf.shape[0] == P and t.nn_index.shape[0] == P
    # nearest-S field: the stored index is the nearest inner point of the cell centre
    g = load_gripper("kg3")
    c = g.nn_grid.cell_centers().reshape(-1, 3).numpy()[::997]
    idx = t.nn_index[0].reshape(-1)[::997].numpy()
    d_field = np.linalg.norm(c - g.preshapes[0].points_S[idx], axis=1)
    d_true = np.linalg.norm(c[:, None] - g.preshapes[0].points_S[None], axis=2).min(1)
    assert np.allclose(d_field, d_true)


def test_cache_round_trip(tmp_path, monkeypatch):
    monkeypatch.setenv("SHAPEGRASP_CACHE", str(tmp_path))
    fresh = load_gripper(EXAMPLES / "box_jaw.yaml", use_cache=False)
    first = load_gripper(EXAMPLES / "box_jaw.yaml")
    assert not first.from_cache and list((tmp_path / "grippers").glob("*.npz"))
    from shapegrasp.grippers import gripper as gmod

    gmod._MEMO.clear()
    cached = load_gripper(EXAMPLES / "box_jaw.yaml")
    assert cached.from_cache
    for a, b, c in zip(fresh.preshapes, first.preshapes, cached.preshapes):
        assert np.array_equal(a.points_S, c.points_S) and np.array_equal(b.sdf, c.sdf)
    assert cached.sdf_grid == fresh.sdf_grid


def test_cache_key_follows_the_description(tmp_path):
    shutil.copy(EXAMPLES / "box_jaw.xml", tmp_path / "box_jaw.xml")
    d = yaml.safe_load((EXAMPLES / "box_jaw.yaml").read_text())
    (tmp_path / "a.yaml").write_text(yaml.safe_dump(d))
    d["preshapes"][0]["joints"] = {"left_slide": 0.025, "right_slide": 0.025}
    (tmp_path / "b.yaml").write_text(yaml.safe_dump(d))
    ka = load_description(tmp_path / "a.yaml").cache_key()
    kb = load_description(tmp_path / "b.yaml").cache_key()
    assert ka != kb
    # and the model file's bytes are part of the key
    (tmp_path / "box_jaw.xml").write_text((tmp_path / "box_jaw.xml").read_text().replace("0.008", "0.009"))
    assert load_description(tmp_path / "a.yaml").cache_key() != ka


def test_toml_description_equals_yaml(tmp_path):
    shutil.copy(EXAMPLES / "box_jaw.xml", tmp_path / "box_jaw.xml")
    d = yaml.safe_load((EXAMPLES / "box_jaw.yaml").read_text())
    lines = [
        f'name = "{d["name"]}"',
        f'model = "{d["model"]}"',
        f'root_body = "{d["root_body"]}"',
        f"grasp_center = {d['grasp_center']}",
        f"max_opening = {d['max_opening']}",
        "[actuation]",
        'joints = ["left_slide"]',
        "closed = {left_slide = 0.0}",
        "kp = 500.0",
        "force_limit = 30.0",
    ]
    for c in d["couplings"]:
        lines += ["[[couplings]]", f'joint = "{c["joint"]}"', f'follows = "{c["follows"]}"', f"ratio = {c['ratio']}"]
    for p in d["preshapes"]:
        lines += ["[[preshapes]]", f'name = "{p["name"]}"', "joints = {" + ", ".join(f"{k} = {v}" for k, v in p["joints"].items()) + "}"]
    (tmp_path / "box_jaw.toml").write_text("\n".join(lines) + "\n")
    (tmp_path / "box_jaw.yaml").write_text(yaml.safe_dump(d))
    a = load_description(tmp_path / "box_jaw.toml")
    b = load_description(tmp_path / "box_jaw.yaml")
    assert a.to_dict() == b.to_dict()


def test_hand_spec_is_the_simulators_model():
    desc = load_description("franka")
    m = hand_spec(desc, actuators=True).compile()
    assert m.body(ROOT).id == 1
    names = [m.joint(i).name for i in range(m.njnt)]
    assert names == [PREFIX + "panda_finger_joint1", PREFIX + "panda_finger_joint2"]
    assert m.nu == 1 and m.actuator(0).name == PREFIX + "act_panda_finger_joint1"
    assert m.neq == 1 and m.eq_type[0] == mujoco.mjtEq.mjEQ_JOINT  # the URDF mimic joint
    # only the hand's meshes were kept
    assert sorted(m.mesh(i).name for i in range(m.nmesh)) == [PREFIX + "finger", PREFIX + "hand"]


@pytest.mark.parametrize(
    "change, message",
    [
        ({"preshapes": []}, "at least one preshape"),
        ({"root_body": "nope"}, "body 'nope'"),
        ({"preshapes": [{"name": "x", "joints": {"bogus": 0.1}}]}, "unknown joint 'bogus'"),
        ({"preshapes": [{"name": "x", "joints": {"left_slide": 0.5}}]}, "outside its range"),
        ({"model": "missing.xml"}, "not found"),
        ({"surface_voxel": 5.0}, "surface_voxel"),
        ({"colour": "red"}, "unknown field"),
    ],
)
def test_bad_descriptions_fail_with_one_line(tmp_path, change, message):
    shutil.copy(EXAMPLES / "box_jaw.xml", tmp_path / "box_jaw.xml")
    d = yaml.safe_load((EXAMPLES / "box_jaw.yaml").read_text())
    d.update(change)
    (tmp_path / "g.yaml").write_text(yaml.safe_dump(d))
    with pytest.raises(GripperError, match=message) as e:
        load_gripper(tmp_path / "g.yaml", use_cache=False)
    assert "\n" not in str(e.value)


def test_unknown_name_and_malformed_file(tmp_path):
    with pytest.raises(GripperError, match="unknown gripper 'robotiq'"):
        load_gripper("robotiq")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(InputFileError, match="cannot parse"):
        load_gripper(bad)
    with pytest.raises(GripperError, match="not found"):
        load_gripper(tmp_path / "missing.yaml")


def test_energy_gripper_clouds_are_memoised_copies():
    from shapegrasp.geometry.cloud import farthest_point_indices
    from shapegrasp.grippers.clouds import gripper_clouds

    g = load_gripper("barrett")
    first = gripper_clouds(g, 64)
    assert first.shape == (len(g.preshapes), 64, 3)
    for p, cloud in zip(g.preshapes, first):  # farthest points of G, in the TCP frame
        np.testing.assert_array_equal(cloud, p.points_G[farthest_point_indices(p.points_G, 64)] - p.tcp)
    first[:] = 0.0  # the caller's copy: the memoised clouds stay as they were
    again = gripper_clouds(g, 64)
    assert np.abs(again).max() > 0.01 and again is not first
    assert gripper_clouds(g, 32).shape == (len(g.preshapes), 32, 3)
