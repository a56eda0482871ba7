"""Hand models as users find them: paths relative to the description, MJCF/URDF pitfalls with
errors that say why, self-collisions at the preshapes, the model's own servos and tendons dropped,
the robosuite: prefix, and the build's exact SDF shortcuts."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch
import trimesh
import yaml

from shapegrasp.errors import GripperError
from shapegrasp.geometry.grid import GridSpec, trilinear
from shapegrasp.grippers import description as dmod
from shapegrasp.grippers import load_description, load_gripper
from shapegrasp.grippers.model import PREFIX, hand_model, hand_spec, joint_qpos, preshape_self_contacts, self_contacts
from shapegrasp.grippers.sdf import _convex_sdf_blocked, compose_preshape_sdf, convex_sdf, hull_planes, part_sdf_grid

EXAMPLES = Path(__file__).resolve().parents[2] / "docs" / "examples" / "grippers"

# A two-finger hand on hinges with a mesh palm: the fingers are siblings, so where they overlap
# nothing filters their contact; each finger overlaps its parent (the palm) at its joint as well.
HINGE_MJCF = """<mujoco model="hinge_hand">
  {compiler}
  <asset>
    <mesh name="palm" file="meshes/palm.stl"/>
    {extra_asset}
  </asset>
  <worldbody>
    <body name="base">
      <geom name="palm" type="mesh" mesh="palm"/>
      <body name="left" pos="0 0.03 0.04">
        <joint name="left_hinge" axis="1 0 0" range="{lo} {hi}"/>
        <geom name="left_pad" type="box" size="0.008 0.006 0.03" pos="0 0 0.02"/>
      </body>
      <body name="right" pos="0 -0.03 0.04">
        <joint name="right_hinge" axis="-1 0 0" range="{lo} {hi}"/>
        <geom name="right_pad" type="box" size="0.008 0.006 0.03" pos="0 0 0.02"/>
      </body>
      <body name="blocker" pos="0 0 0.075">
        <joint name="blocker_slide" type="slide" axis="0 0 1" range="0 0.01"/>
        <geom name="blocker" type="box" size="0.006 0.012 0.004"/>
      </body>
    </body>
  </worldbody>
  <tendon><fixed name="t"><joint joint="left_hinge" coef="1"/><joint joint="right_hinge" coef="-1"/></fixed></tendon>
  <actuator><position name="servo" joint="left_hinge" kp="20"/></actuator>
</mujoco>
"""


def _hinge_hand(
    folder: Path,
    *,
    compiler: str = '<compiler angle="radian"/>',
    lo: float = 0.0,
    hi: float = 0.8,
    extra_asset: str = "",
    joints: dict | None = None,
    **fields,
) -> Path:
    """Write the hand (MJCF, a mesh palm under meshes/, a description) into ``folder``."""
    (folder / "meshes").mkdir(parents=True, exist_ok=True)
    palm = trimesh.creation.box(extents=[0.04, 0.08, 0.04])
    palm.apply_translation([0, 0, 0.02])
    palm.export(folder / "meshes" / "palm.stl")
    (folder / "hand.xml").write_text(HINGE_MJCF.format(compiler=compiler, lo=lo, hi=hi, extra_asset=extra_asset))
    desc = {
        "name": "hinge_hand",
        "model": "hand.xml",
        "root_body": "base",
        "grasp_center": [0, 0, 0.065],
        "couplings": [{"joint": "right_hinge", "follows": "left_hinge"}],
        "actuation": {"joints": ["left_hinge"], "closed": {"left_hinge": 0.5}},
        "preshapes": [{"name": "open", "joints": joints or {"left_hinge": 0.0}}],
        **fields,
    }
    (folder / "hand.yaml").write_text(yaml.safe_dump(desc))
    return folder / "hand.yaml"


# -- paths ----------------------------------------------------------------------------------------


def test_description_given_relative_to_its_own_folder(tmp_path, monkeypatch):
    """A relative description path, meshes under the model's folder: works from anywhere."""
    _hinge_hand(tmp_path / "hands")
    monkeypatch.chdir(tmp_path / "hands")
    desc = load_description("hand.yaml")
    assert Path(desc.source).is_absolute()
    monkeypatch.chdir(tmp_path)  # the working directory moves on after loading: still fine
    m = hand_model(desc)
    assert m.nmesh == 1 and Path(hand_spec(desc).meshes[0].file).is_absolute()
    # and a model path with ../ relative to the description, loaded from a third folder
    other = tmp_path / "descriptions"
    other.mkdir()
    d = yaml.safe_load((tmp_path / "hands" / "hand.yaml").read_text())
    d["model"] = "../hands/hand.xml"
    (other / "hand.yaml").write_text(yaml.safe_dump(d))
    monkeypatch.chdir(tmp_path / "hands" / "meshes")
    assert hand_model(load_description("../../descriptions/hand.yaml")).nmesh == 1


def test_missing_mesh_names_the_path_tried(tmp_path):
    path = _hinge_hand(tmp_path)
    (tmp_path / "meshes" / "palm.stl").unlink()
    with pytest.raises(GripperError, match=r"mesh 'palm' of hand.xml not found; tried .*meshes/palm.stl") as e:
        hand_model(load_description(path))
    assert str(tmp_path) in str(e.value) and "\n" not in str(e.value)


def test_urdf_missing_mesh_explains_package_uris(tmp_path):
    (tmp_path / "hand.urdf").write_text(
        """<robot name="r"><link name="base"><collision><geometry><mesh filename="package://my_hand/meshes/base.stl"/></geometry>
        </collision></link></robot>"""
    )
    d = {"model": "hand.urdf", "root_body": "base", "actuation": {"joints": [], "closed": {}}, "preshapes": [{"name": "p", "joints": {}}]}
    (tmp_path / "g.yaml").write_text(yaml.safe_dump(d))
    with pytest.raises(GripperError, match=r"tried .*my_hand/meshes/base.stl \(URDF package:// URIs"):
        hand_model(load_description(tmp_path / "g.yaml"))


def test_missing_model_file_says_relative_to_what(tmp_path):
    (tmp_path / "g.yaml").write_text(yaml.safe_dump({"model": "nope.xml"}))
    with pytest.raises(GripperError, match=r"not found: .*nope.xml \(relative to the description"):
        dmod.resolve_model_path("nope.xml", str(tmp_path / "g.yaml"))


# -- angle units ----------------------------------------------------------------------------------


def test_radian_ranges_read_as_degrees_are_explained(tmp_path):
    """No <compiler angle="radian"/>: MuJoCo reads 0..0.8 as degrees; the error says so and how to fix it."""
    path = _hinge_hand(tmp_path, compiler="", joints={"left_hinge": 0.25})
    with pytest.raises(
        GripperError, match=r"range \[0, 0.8\] reads as degrees .* has no <compiler angle=\"radian\"/>.*mjcf_angle: radian"
    ) as e:
        hand_model(load_description(path))
    assert "\n" not in str(e.value)
    d = yaml.safe_load(path.read_text())
    d["mjcf_angle"] = "radian"
    path.write_text(yaml.safe_dump(d))
    m = hand_model(load_description(path))
    assert m.jnt_range[m.joint(PREFIX + "left_hinge").id].tolist() == pytest.approx([0.0, 0.8])


def test_closed_target_outside_a_degree_read_range_is_explained_too(tmp_path):
    path = _hinge_hand(tmp_path, compiler="")  # preshape 0 fits either way, closed 0.5 does not
    with pytest.raises(GripperError, match="actuation.closed value 0.5 is outside it"):
        hand_model(load_description(path))


def test_degree_ranges_read_as_radians_are_explained(tmp_path):
    path = _hinge_hand(tmp_path, hi=90.0)
    with pytest.raises(GripperError, match=r"range \[0, 90\] reads as radians .* looks like degrees; add `mjcf_angle: degree`"):
        hand_model(load_description(path))
    d = yaml.safe_load(path.read_text())
    d["mjcf_angle"] = "degree"
    path.write_text(yaml.safe_dump(d))
    m = hand_model(load_description(path))
    assert m.jnt_range[m.joint(PREFIX + "left_hinge").id][1] == pytest.approx(math.pi / 2)


def test_out_of_range_value_hints_at_the_unit(tmp_path):
    # the unit is forced (no load-time check), the value is out of range: the message still hints
    path = _hinge_hand(tmp_path, hi=90.0, mjcf_angle="radian", joints={"left_hinge": 100.0})
    with pytest.raises(GripperError, match="outside its range .* looks like degrees read as radians"):
        load_gripper(path, use_cache=False)
    path = _hinge_hand(tmp_path, compiler="", mjcf_angle="degree", joints={"left_hinge": 0.5})
    with pytest.raises(GripperError, match="outside its range .* looks like radians read as degrees .*mjcf_angle: radian"):
        load_gripper(path, use_cache=False)


def test_mjcf_options_are_checked():
    with pytest.raises(GripperError, match="mjcf_angle must be radian or degree"):
        dmod.description_from_dict(
            {
                "model": "x.xml",
                "root_body": "b",
                "mjcf_angle": "rad",
                "actuation": {"joints": [], "closed": {}},
                "preshapes": [{"joints": {}}],
            }
        )


# -- repeated asset names -------------------------------------------------------------------------


def test_repeated_mesh_name_is_explained_and_fixed_by_keeping_the_first(tmp_path):
    big = trimesh.creation.box(extents=[0.2, 0.2, 0.2])
    (tmp_path / "meshes").mkdir()
    big.export(tmp_path / "meshes" / "palm_vis.stl")
    path = _hinge_hand(tmp_path, extra_asset='<mesh name="palm" file="meshes/palm_vis.stl"/>')
    with pytest.raises(
        GripperError, match=r"defines mesh 'palm' twice \('meshes/palm.stl' and 'meshes/palm_vis.stl'\).*mjcf_repeated_assets: first"
    ) as e:
        hand_model(load_description(path))
    assert "\n" not in str(e.value)
    d = yaml.safe_load(path.read_text())
    d["mjcf_repeated_assets"] = "first"
    path.write_text(yaml.safe_dump(d))
    m = hand_model(load_description(path))
    assert m.nmesh == 1  # the later definition is unused and dropped
    gid = m.geom(PREFIX + "palm").id
    mid = m.geom_dataid[gid]
    v = m.mesh_vert[m.mesh_vertadr[mid] : m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
    assert sorted(np.ptp(v, axis=0)) == pytest.approx([0.04, 0.04, 0.08], abs=1e-6)  # the first (collision) mesh


# -- what the model brings along ------------------------------------------------------------------


def test_model_servos_and_tendons_are_dropped(tmp_path):
    desc = load_description(_hinge_hand(tmp_path))
    m = hand_spec(desc, actuators=True).compile()
    assert m.ntendon == 0 and m.nu == 1 and m.actuator(0).name == PREFIX + "act_left_hinge"


def test_self_collisions_are_reported_at_each_preshape(tmp_path):
    desc = load_description(_hinge_hand(tmp_path))
    m = hand_model(desc)
    # open: the blocker (a sibling of the fingers) pokes into neither; closing, the pads meet it
    assert self_contacts(m, joint_qpos(m, desc, {"left_hinge": 0.0})) == []
    closed = self_contacts(m, joint_qpos(m, desc, {"left_hinge": 0.5}))
    assert {(c.body1, c.body2) for c in closed} == {("left", "blocker"), ("right", "blocker")}
    assert all(c.depth > 1e-3 for c in closed)
    # parent and child overlapping at their joint (each pad reaches into the palm) do not count
    assert not any("base" in (c.body1, c.body2) for c in closed)
    # a preshape where they overlap is reported by the build and kept in the cache
    path = _hinge_hand(tmp_path, joints={"left_hinge": 0.5})
    desc = load_description(path)
    report = preshape_self_contacts(desc)
    assert [(c.body1, c.body2) for c in report["open"]] == [("left", "blocker"), ("right", "blocker")]
    g = load_gripper(path)
    assert [(c.body1, c.body2) for c in g.preshapes[0].self_contacts] == [("left", "blocker"), ("right", "blocker")]
    assert g.self_contact_pairs() == {("left", "blocker"), ("right", "blocker")}
    assert g.summary()["self_contacts"]["open"][0][:2] == ["left", "blocker"]


def test_builtin_hands_have_no_self_collisions_at_their_preshapes():
    for name in ("franka", "kg3", "barrett"):
        assert all(not c for c in preshape_self_contacts(load_description(name)).values()), name


def test_model_exclusions_are_respected(tmp_path):
    path = _hinge_hand(tmp_path, joints={"left_hinge": 0.5})
    text = (tmp_path / "hand.xml").read_text()
    (tmp_path / "hand.xml").write_text(
        text.replace("</worldbody>", '</worldbody><contact><exclude body1="left" body2="blocker"/></contact>')
    )
    report = preshape_self_contacts(load_description(path))
    assert [(c.body1, c.body2) for c in report["open"]] == [("right", "blocker")]


# -- packages -------------------------------------------------------------------------------------


def test_robosuite_prefix_without_robosuite_says_how_to_install(monkeypatch):
    monkeypatch.setattr(dmod, "package_dir", lambda name: None)
    with pytest.raises(GripperError, match=r"needs the robosuite package.*pip install robosuite==1.5.2 --no-deps") as e:
        dmod.resolve_model_path("robosuite:models/assets/grippers/robotiq_gripper_85.xml")
    assert "\n" not in str(e.value)
    assert dmod.builtin_available("robotiq85") is not None and dmod.builtin_available("franka") is None


def test_prefixes_resolve_to_the_package_folders():
    import dm_control
    import pybullet_data

    assert dmod.resolve_model_path("pybullet_data:franka_panda/panda.urdf") == Path(pybullet_data.getDataPath()) / "franka_panda/panda.urdf"
    assert dmod.resolve_model_path("dm_control:third_party/kinova/jaco_hand.xml") == (
        Path(dm_control.__file__).parent / "third_party/kinova/jaco_hand.xml"
    )


def test_grippers_list_marks_a_builtin_whose_package_is_missing(monkeypatch, capsys, sim_gripper):
    import argparse

    from shapegrasp.cli import gripper_cmd

    for name in ("franka", "kg3", "barrett"):
        sim_gripper(name)  # built and summarised once per session
    real = dmod.builtin_available
    monkeypatch.setattr(
        dmod, "builtin_available", lambda name: "pip install robosuite==1.5.2 --no-deps" if "robotiq" in name else real(name)
    )
    assert gripper_cmd.cmd_list(argparse.Namespace(json=False)) == 0
    out = capsys.readouterr().out
    assert "robotiq85  not installed: pip install robosuite==1.5.2 --no-deps" in out
    assert "franka" in out and "preshapes" in out


# -- build ----------------------------------------------------------------------------------------


def test_long_builds_show_a_progress_bar(tmp_path, monkeypatch, capsys):
    from shapegrasp.grippers import gripper as gmod

    monkeypatch.setattr(gmod, "PROGRESS_DELAY", 0.0)
    shutil.copy(EXAMPLES / "box_jaw.xml", tmp_path / "box_jaw.xml")
    shutil.copy(EXAMPLES / "box_jaw.yaml", tmp_path / "box_jaw.yaml")
    threads = torch.get_num_threads()
    load_gripper(tmp_path / "box_jaw.yaml", use_cache=False)
    assert "building gripper box_jaw" in capsys.readouterr().err
    assert torch.get_num_threads() == threads  # the build's one-thread section is undone
    load_gripper(tmp_path / "box_jaw.yaml", use_cache=False, progress=False)
    assert "building gripper" not in capsys.readouterr().err


def _many_faced_hull(seed: int) -> trimesh.Trimesh:
    """An ellipsoid of a few hundred vertices with two flat caps (fans of sliver triangles)."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(400, 3))
    v = v / np.linalg.norm(v, axis=1, keepdims=True) * [0.03, 0.015, 0.05]
    v[:, 2] = np.clip(v[:, 2], -0.035, 0.035)
    return trimesh.convex.convex_hull(v)


@pytest.mark.parametrize("seed", [0, 1])
def test_blocked_convex_sdf_equals_testing_every_face(seed):
    hull = _many_faced_hull(seed)
    assert len(hull.faces) > 200
    lo, hi = hull.bounds
    pts = np.random.default_rng(seed).uniform(lo - 0.015, hi + 0.015, (3000, 3))
    n, d = hull_planes(hull)
    fast = _convex_sdf_blocked(hull, pts, n, d, np.asarray(hull.triangles))
    # reference: every face in front of the point, as the dense path does
    plane = pts @ n.T - d
    best = plane.max(axis=1)
    ref = best.copy()
    for i in np.nonzero(best > 0)[0]:
        f = np.nonzero(plane[i] > 0)[0]
        cp = trimesh.triangles.closest_point(hull.triangles[f], np.repeat(pts[i][None], len(f), axis=0))
        ref[i] = np.linalg.norm(cp - pts[i], axis=1).min()
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(convex_sdf(hull, pts), ref, rtol=0, atol=1e-12)


def test_blocked_convex_sdf_is_exact_for_a_finely_triangulated_box():
    half = np.array([0.03, 0.02, 0.01])
    box = trimesh.creation.box(extents=2 * half).subdivide().subdivide().subdivide()  # 768 coplanar triangles
    p = np.random.default_rng(3).uniform(-0.05, 0.05, (4000, 3))
    q = np.abs(p) - half
    exact = np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(axis=-1), 0)
    assert len(box.faces) > 48  # the blocked path
    np.testing.assert_allclose(convex_sdf(box, p), exact, atol=1e-9)


def test_composed_sdf_equals_reading_every_part_everywhere():
    parts = []
    rng = np.random.default_rng(2)
    for k in range(4):
        hull = _many_faced_hull(10 + k)
        grid = part_sdf_grid(hull, 0.004, margin=0.01)
        q = rng.normal(size=4)
        pose = np.concatenate([rng.uniform(-0.06, 0.06, 3), q / np.linalg.norm(q)])
        parts.append((grid, pose))
    spec = GridSpec.around(np.full(3, -0.12), np.full(3, 0.12), 0.004, 0.02)
    fast = compose_preshape_sdf(parts, spec)
    from shapegrasp.geometry.transforms import inverse_transform_points

    centers = spec.cell_centers(dtype=torch.float64).reshape(-1, 3)
    ref = torch.full((len(centers),), float("inf"), dtype=torch.float64)
    for grid, pose in parts:
        local = inverse_transform_points(torch.as_tensor(pose), centers)
        ref = torch.minimum(ref, trilinear(torch.as_tensor(grid.values, dtype=torch.float64)[None], grid.spec, local[None])[0])
    ref = ref.reshape(spec.shape[2], spec.shape[1], spec.shape[0]).numpy().astype(np.float32)
    assert np.array_equal(fast, ref)


# -- robosuite's hands (when the optional package is installed) -----------------------------------


def _needs_robosuite():
    if dmod.package_dir("robosuite") is None:
        pytest.skip("robosuite is not installed (pip install robosuite==1.5.2 --no-deps)")


@pytest.mark.parametrize("name", ["robotiq85", "robotiq140"])
def test_robotiq_descriptions_load_their_published_mjcf(name):
    _needs_robosuite()
    desc = load_description(name)
    m = hand_model(desc, actuators=True)
    finger = m.joint(PREFIX + "finger_joint").id
    assert m.jnt_range[finger][1] == pytest.approx(0.8 if name == "robotiq85" else 0.7)  # radians, not degrees
    assert m.ntendon == 0 and m.nu == 1 and m.neq == 5  # five couplings, robosuite's tendons and servos dropped
    report = preshape_self_contacts(desc, m)
    for contacts in report.values():  # the linkage's missing pin: inner finger inside inner knuckle
        pairs = {(c.body1, c.body2) for c in contacts}
        assert {("left_inner_finger", "left_inner_knuckle"), ("right_inner_finger", "right_inner_knuckle")} <= pairs
    # the pads stay parallel and close symmetrically along y
    data = mujoco.MjData(m)
    for q in (0.0, 0.4):
        data.qpos[:] = joint_qpos(m, desc, {"finger_joint": q})
        mujoco.mj_kinematics(m, data)
        left, right = data.xpos[m.body(PREFIX + "left_inner_finger").id], data.xpos[m.body(PREFIX + "right_inner_finger").id]
        np.testing.assert_allclose(left * [1, -1, 1], right, atol=5e-4)
        assert abs(left[1]) > 0.02 and left[2] > 0.08


def test_part_grids_built_in_parallel_equal_the_serial_build(tmp_path, monkeypatch):
    from shapegrasp.grippers import gripper as gmod

    shutil.copy(EXAMPLES / "box_jaw.xml", tmp_path / "box_jaw.xml")
    shutil.copy(EXAMPLES / "box_jaw.yaml", tmp_path / "box_jaw.yaml")
    serial = load_gripper(tmp_path / "box_jaw.yaml", use_cache=False, progress=False)
    monkeypatch.setattr(gmod, "PARALLEL_PARTS", 1)
    monkeypatch.setattr(gmod, "PARALLEL_FACES", 0)
    monkeypatch.setattr(gmod.os, "cpu_count", lambda: 2)
    assert gmod._build_processes(3) == 2
    parallel = load_gripper(tmp_path / "box_jaw.yaml", use_cache=False, progress=False)
    for a, b in zip(serial.preshapes, parallel.preshapes):
        assert np.array_equal(a.sdf, b.sdf) and np.array_equal(a.points_S, b.points_S)
