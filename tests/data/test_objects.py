"""Object library: splits, names, decomposed meshes, CoACD caching, broken files, rescaling."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from shapegrasp.data import objects as objlib
from shapegrasp.data.objects import (
    NAMED_OBJECTS,
    SPLITS,
    fit_scale,
    list_objects,
    load_object,
    make_box,
    object_split,
    resolve_objects,
)
from shapegrasp.errors import ObjectError


def _data_root() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath())


# -- splits ---------------------------------------------------------------------------------


def test_splits_have_spec_sizes_and_are_disjoint():
    train, val, test = (set(list_objects(s)) for s in ("train", "val", "test"))
    assert len(train) == 600 and len(val) == 200
    assert len(test) == 200 + len(NAMED_OBJECTS)
    assert not (train & val) and not (train & test) and not (val & test)
    assert set(NAMED_OBJECTS) <= test
    assert "random_urdfs/000" in train and "random_urdfs/599" in train
    assert "random_urdfs/600" in val and "random_urdfs/799" in val
    assert "random_urdfs/800" in test and "random_urdfs/999" in test
    assert set(list_objects(None)) == train | val | test | set(
        list_objects("household-train") + list_objects("household-val") + list_objects("household-test")
    )
    assert SPLITS == {"train": (0, 600), "val": (600, 800), "test": (800, 1000)}


def test_every_library_file_exists():
    for i in (0, 123, 999):
        assert (_data_root() / "random_urdfs" / f"{i:03d}" / f"{i:03d}.urdf").is_file()
    for name, entry in NAMED_OBJECTS.items():
        assert (_data_root() / entry.source).is_file(), name


def test_resolve_objects_names_splits_and_errors(tmp_path):
    assert resolve_objects("mug,duck,random_urdfs/123") == ["mug", "duck", "random_urdfs/123"]
    assert resolve_objects("random_urdfs/7,mug,mug") == ["random_urdfs/007", "mug"]
    assert resolve_objects("val") == list_objects("val")
    assert object_split("random_urdfs/650") == "val" and object_split("mug") == "test"
    with pytest.raises(ObjectError, match="unknown object"):
        resolve_objects("no_such_thing")
    with pytest.raises(ObjectError, match="000 to 999"):
        resolve_objects("random_urdfs/1234")
    with pytest.raises(ObjectError, match="not found"):
        resolve_objects(str(tmp_path / "missing.obj"))
    with pytest.raises(ObjectError, match="no objects"):
        resolve_objects(" , ")


# -- pre-decomposed objects -------------------------------------------------------------------


@pytest.mark.parametrize("index", [0, 250, 777])
def test_random_urdf_parts_are_its_obj_groups(index):
    obj_file = _data_root() / "random_urdfs" / f"{index:03d}" / f"{index:03d}.obj"
    n_groups = sum(1 for ln in obj_file.read_text().splitlines() if ln.startswith("o "))
    obj = load_object(f"random_urdfs/{index:03d}")
    assert obj.decomposition == "groups" or n_groups == 1
    assert len(obj.parts) == n_groups
    assert obj.mass == pytest.approx(0.1) and obj.mass_source == "urdf"
    assert obj.base_scale == pytest.approx(0.015)
    # The URDF scale is applied: raw OBJ coordinates are about 60 times larger.
    raw = trimesh.load(str(obj_file), force="mesh", process=False)
    np.testing.assert_allclose(obj.extents, (raw.bounds[1] - raw.bounds[0]) * 0.015, rtol=1e-6, atol=1e-9)
    for p in obj.parts:
        assert p.kind == "mesh" and p.mesh.is_convex and p.mesh.volume > 0


def test_random_000_matches_the_spec_pitfall():
    obj = load_object("random_urdfs/000")
    # SPEC: "000 is about 10 x 12.6 x 3.8 cm" (bounding sizes; the parts' hull is 9 x 12 x 3.2 cm).
    assert 0.08 < obj.extents[0] < 0.11 and 0.11 < obj.extents[1] < 0.13 and 0.025 < obj.extents[2] < 0.04
    scale, fits = fit_scale(obj, 0.08, 0.8)
    assert not fits and scale < 1.0
    assert obj.rescaled(scale).min_width == pytest.approx(0.064, rel=1e-6)


@pytest.mark.parametrize("name", ["mug", "duck", "teddy", "cube", "sphere", "jenga", "lego", "soccerball", "domino", "block"])
def test_named_models_load_with_their_collision_geometry(name):
    obj = load_object(name)
    assert obj.split == "test" and obj.mass > 0 and len(obj.parts) >= 1
    assert np.all(obj.extents > 0.004) and np.all(obj.extents < 0.2)


def test_named_collision_meshes_and_primitives():
    mug = load_object("mug")
    assert mug.decomposition == "groups" and len(mug.parts) == 6  # mug_col.obj: 6 'o' groups
    assert mug.mass == pytest.approx(1.0)  # the URDF's
    cube = load_object("cube")
    assert cube.parts[0].kind == "box" and cube.extents == pytest.approx([0.05] * 3)
    sphere = load_object("sphere")
    assert sphere.parts[0].kind == "sphere" and sphere.parts[0].size[0] == pytest.approx(0.03)
    duck = load_object("duck")
    assert duck.bounds[0, 2] > -0.001 and duck.extents[2] > 0.07  # stood upright (y-up mesh)


# -- user files --------------------------------------------------------------------------------


def _write_obj(path: Path, meshes: list[trimesh.Trimesh]) -> Path:
    lines, base = [], 0
    for k, m in enumerate(meshes):
        lines.append(f"o part_{k}")
        lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in m.vertices]
        lines += [f"f {a + base + 1} {b + base + 1} {c + base + 1}" for a, b, c in m.faces]
        base += len(m.vertices)
    path.write_text("\n".join(lines) + "\n")
    return path


def test_user_obj_with_groups_is_taken_as_decomposed(tmp_path):
    a = trimesh.creation.box(extents=(0.04, 0.02, 0.02))
    b = trimesh.creation.box(extents=(0.02, 0.04, 0.02))
    b.apply_translation((0.0, 0.03, 0.0))
    obj = load_object(str(_write_obj(tmp_path / "two.obj", [a, b])))
    assert obj.split == "user" and obj.decomposition == "groups" and len(obj.parts) == 2
    assert obj.mass_source == "density" and obj.mass == pytest.approx(objlib.DEFAULT_DENSITY * obj.volume)


def test_a_concave_group_is_decomposed_not_filled(tmp_path, monkeypatch):
    """A scan exported in parts: a cup (concave) and a box (convex) as two 'o' groups. The box
    stays one piece; the cup is decomposed, so its inside stays empty (its hull would fill it)."""
    monkeypatch.setenv("SHAPEGRASP_CACHE", str(tmp_path / "cache"))
    outer = trimesh.creation.cylinder(radius=0.04, height=0.06, sections=24)
    inner = trimesh.creation.cylinder(radius=0.034, height=0.06, sections=24)
    inner.apply_translation([0, 0, 0.006])
    cup = outer.difference(inner)
    box = trimesh.creation.box([0.03, 0.03, 0.03])
    box.apply_translation([0.1, 0, 0])
    lines, base = [], 1
    for name, m in (("cup", cup), ("box", box)):
        lines.append(f"o {name}")
        lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in m.vertices]
        lines += [f"f {a + base} {b + base} {c + base}" for a, b, c in m.faces]
        base += len(m.vertices)
    path = tmp_path / "scan_parts.obj"
    path.write_text("\n".join(lines) + "\n")
    obj = load_object(str(path))
    assert obj.decomposition == "groups+coacd" and len(obj.parts) > 2

    def solid_at(x):  # inside one of the convex pieces
        return any(
            np.all(p.mesh.face_normals @ x - np.einsum("ij,ij->i", p.mesh.face_normals, p.mesh.triangles_center) < 0) for p in obj.parts
        )

    assert not solid_at(np.array([0.0, 0.0, 0.01]))  # above the cup's 6 mm floor, within its wall
    assert solid_at(np.array([0.0, 0.0, -0.027]))  # its floor
    assert solid_at(np.array([0.1, 0.0, 0.0]))  # the box


def test_user_convex_stl_is_one_piece(tmp_path):
    path = tmp_path / "box.stl"
    trimesh.creation.box(extents=(0.03, 0.04, 0.05)).export(path)
    obj = load_object(str(path))
    assert obj.decomposition == "convex" and len(obj.parts) == 1
    assert obj.extents == pytest.approx([0.03, 0.04, 0.05])


def test_a_gltf_scan_is_read_with_its_y_up_turned_to_z_up(tmp_path):
    # glTF 2.0 is +y up: a bottle 15 cm tall along the file's y must stand 15 cm tall on the table
    bottle = trimesh.creation.cylinder(radius=0.03, height=0.15, sections=32)
    bottle.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    assert bottle.extents == pytest.approx([0.06, 0.15, 0.06], abs=1e-3)
    path = tmp_path / "bottle.glb"
    bottle.export(path)
    obj = load_object(str(path))
    assert obj.split == "user" and obj.decomposition == "convex"
    assert obj.extents == pytest.approx([0.06, 0.06, 0.15], abs=1e-3)


def test_a_folder_or_a_glob_pattern_names_every_object_file_in_it(tmp_path):
    scans = tmp_path / "scans"
    for sub, suffix in (("mug", ".obj"), ("can", ".ply"), ("bottle", ".glb")):
        (scans / sub).mkdir(parents=True)
        trimesh.creation.cylinder(radius=0.03, height=0.1, sections=16).export(scans / sub / f"model{suffix}")
    (scans / "can" / "texture.png").write_bytes(b"not a mesh")
    trimesh.creation.box(extents=(0.03, 0.04, 0.05)).export(scans / "box.stl")
    (scans / "notes.txt").write_text("not a mesh")
    # a folder: its own object files, not its subfolders'
    assert resolve_objects(str(scans)) == [str(scans / "box.stl")]
    # a pattern, sorted, beside other names; ** reaches into subfolders
    assert resolve_objects(f"{scans}/*/model.*,mug") == [
        str(scans / s / m) for s, m in (("bottle", "model.glb"), ("can", "model.ply"), ("mug", "model.obj"))
    ] + ["mug"]
    assert len(resolve_objects(f"{scans}/**/*.*")) == 4
    # a folder of URDFs stands for its URDFs, not for the meshes they name
    urdfs = tmp_path / "urdfs"
    urdfs.mkdir()
    (urdfs / "can.urdf").write_text("<robot/>")
    trimesh.creation.cylinder(radius=0.03, height=0.1).export(urdfs / "can.stl")
    assert resolve_objects(str(urdfs)) == [str(urdfs / "can.urdf")]
    with pytest.raises(ObjectError, match="holds no object file"):
        resolve_objects(f"{scans}/*.xyz")
    with pytest.raises(ObjectError, match="holds no object file"):
        resolve_objects(str(scans / "can" / "empty_dir_that_is") + "*")


def test_concave_mesh_goes_through_coacd_once_and_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("SHAPEGRASP_CACHE", str(tmp_path / "cache"))
    a = trimesh.creation.box(extents=(0.06, 0.02, 0.02))
    b = trimesh.creation.box(extents=(0.02, 0.06, 0.02))
    b.apply_translation((0.02, 0.02, 0.0))
    L = trimesh.boolean.union([a, b]) if trimesh.boolean.engines_available else trimesh.util.concatenate([a, b])
    path = tmp_path / "ell.stl"
    L.export(path)
    objlib._load_cached.cache_clear()
    obj = load_object(str(path))
    assert obj.decomposition == "coacd" and len(obj.parts) >= 2
    cached = list((tmp_path / "cache" / "objects").glob("ell-*.npz"))
    assert len(cached) == 1
    objlib._load_cached.cache_clear()
    again = load_object(str(path))
    assert len(again.parts) == len(obj.parts)
    np.testing.assert_allclose(again.bounds, obj.bounds, atol=1e-9)


def test_user_urdf_with_primitive(tmp_path):
    (tmp_path / "thing.urdf").write_text(
        """<robot name="thing"><link name="base"><inertial><mass value="0.25"/></inertial>
        <collision><origin xyz="0 0 0.01" rpy="0 0 0"/><geometry><box size="0.02 0.04 0.06"/></geometry></collision>
        </link></robot>"""
    )
    obj = load_object(str(tmp_path / "thing.urdf"))
    assert obj.mass == pytest.approx(0.25) and obj.parts[0].kind == "box"
    assert obj.extents == pytest.approx([0.02, 0.04, 0.06])


@pytest.mark.parametrize(
    "uri",
    [
        "package://my_objects/meshes/can.stl",
        "file://{root}/my_objects/meshes/can.stl",
        "../meshes/can.stl",
        "{root}/my_objects/meshes/can.stl",
    ],
)
def test_urdf_mesh_uris_of_a_ros_package(tmp_path, uri):
    """A URDF in PKG/urdf/ naming its mesh as package://PKG/meshes/..., file://, relative or absolute."""
    meshes, urdfs = tmp_path / "my_objects" / "meshes", tmp_path / "my_objects" / "urdf"
    meshes.mkdir(parents=True)
    urdfs.mkdir()
    trimesh.creation.cylinder(radius=0.033, height=0.12, sections=32).export(meshes / "can.stl")
    (urdfs / "can.urdf").write_text(
        f"""<robot name="can"><link name="base"><inertial><mass value="0.35"/></inertial>
        <collision><geometry><mesh filename="{uri.format(root=tmp_path)}"/></geometry></collision></link></robot>"""
    )
    obj = load_object(str(urdfs / "can.urdf"))
    assert obj.mass == pytest.approx(0.35) and obj.extents == pytest.approx([0.066, 0.066, 0.12], abs=1e-3)


@pytest.mark.parametrize(
    "filename, content, match",
    [
        ("empty.obj", b"", "empty"),
        ("nofaces.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no usable geometry"),
        ("flat.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n", "no usable geometry"),
        ("garbage.obj", b"v 0 0 zero\nf 1 2 3\n", "malformed"),
        ("badindex.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 9\n", "malformed"),
        ("binary.obj", bytes(range(256)) * 4, "not a text OBJ"),
        ("garbage.stl", b"solid x\nthis is not an stl\n", "object mesh|cannot read"),
        ("broken.urdf", b"<robot><link name='a'><collision>", "cannot parse"),
    ],
)
def test_broken_mesh_files_give_one_line_object_error(tmp_path, filename, content, match):
    path = tmp_path / filename
    path.write_bytes(content)
    with pytest.raises(ObjectError, match=match) as info:
        load_object(str(path))
    assert "\n" not in str(info.value)


def test_a_mesh_in_millimetres_is_refused_with_a_hint(tmp_path):
    path = tmp_path / "box_mm.stl"
    trimesh.creation.box([60.0, 60.0, 120.0]).export(path)  # a 6 x 6 x 12 cm box written in mm
    with pytest.raises(ObjectError, match=r"120\.0 m across: is the mesh in millimetres \(12\.0 cm\)") as info:
        load_object(str(path))
    assert "\n" not in str(info.value)
    ok = tmp_path / "box_m.stl"
    trimesh.creation.box([0.06, 0.06, 0.12]).export(ok)
    assert load_object(str(ok)).extents == pytest.approx([0.06, 0.06, 0.12])


def test_urdf_pointing_at_missing_mesh(tmp_path):
    (tmp_path / "m.urdf").write_text(
        '<robot name="m"><link name="b"><collision><geometry><mesh filename="gone.obj"/></geometry></collision></link></robot>'
    )
    with pytest.raises(ObjectError, match="not found"):
        load_object(str(tmp_path / "m.urdf"))


# -- rescaling ---------------------------------------------------------------------------------


def test_fit_scale_only_shrinks_and_records_fit():
    wide = make_box((0.10, 0.12, 0.03))
    s, fits = fit_scale(wide, max_opening=0.08, fraction=0.8)
    assert not fits and s == pytest.approx(0.064 / 0.10)
    small = make_box((0.03, 0.05, 0.05))
    assert fit_scale(small, 0.08, 0.8) == (1.0, True)
    scaled = wide.rescaled(s)
    assert scaled.scale == pytest.approx(s) and scaled.mass == wide.mass
    np.testing.assert_allclose(scaled.extents, wide.extents * s)
    with pytest.raises(ObjectError):
        fit_scale(wide, 0.0)


def test_min_horizontal_width_of_a_rotated_box():
    box = trimesh.creation.box(extents=(0.1, 0.04, 0.02))
    box.apply_transform(trimesh.transformations.rotation_matrix(np.radians(30), [0, 0, 1]))
    assert objlib.min_horizontal_width(np.asarray(box.vertices)) == pytest.approx(0.04, abs=2e-4)


def test_summary_fields():
    s = load_object("random_urdfs/001").summary()
    assert set(s) >= {"name", "split", "parts", "size_m", "mass_kg", "min_width_m", "scale"}


def test_the_broken_library_object_is_reported_clearly():
    # random_urdfs/168.obj ships with every vertex NaN
    with pytest.raises(ObjectError, match="NaN") as info:
        load_object("random_urdfs/168")
    assert "\n" not in str(info.value)
    assert object_split("random_urdfs/168") == "train"  # the split stays fixed
