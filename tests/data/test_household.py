"""The procedural household corpus: determinism, size ranges, watertight surfaces, splits, loading."""

from __future__ import annotations

import numpy as np
import pytest

from shapegrasp.data import household as hh
from shapegrasp.data.objects import list_objects, load_object, object_split, resolve_objects
from shapegrasp.errors import ObjectError


def _fresh(name: str) -> hh.HouseholdShape:
    return hh.build_household.__wrapped__(name)  # bypass the memo: really build it again


def test_generator_is_deterministic_per_seed():
    for name in ("household/mug_03", "household/fruit_07", "household/tool_02"):
        a, b = _fresh(name), _fresh(name)
        assert len(a.solids) == len(b.solids)
        for sa, sb in zip(a.solids, b.solids):
            assert np.array_equal(sa.mesh.vertices, sb.mesh.vertices) and np.array_equal(sa.mesh.faces, sb.mesh.faces)
        assert a.mass == b.mass and a.params == b.params
    # different indices are different objects
    assert not np.array_equal(_fresh("household/mug_03").solids[0].mesh.vertices, _fresh("household/mug_04").solids[0].mesh.vertices)


@pytest.mark.parametrize("category", list(hh.CATEGORIES))
def test_every_object_of_a_category_is_watertight_and_inside_its_ranges(category):
    cat = hh.CATEGORIES[category]
    for i in range(hh.PER_CATEGORY):
        shape = hh.build_household(f"household/{category}_{i:02d}")
        surface = shape.mesh
        assert surface.is_watertight and surface.volume > 0, shape.name
        size = hh.measure(surface)
        for key, (lo, hi) in (("length", cat.length), ("width", cat.width), ("height", cat.height)):
            assert lo - 1e-6 <= size[key] <= hi + 1e-6, f"{shape.name}: {key} {size[key]:.4f} not in [{lo}, {hi}]"
        assert cat.mass[0] <= shape.mass <= cat.mass[1], shape.name
        assert abs(float(surface.bounds[0][2])) < 1e-6  # rests on z = 0
        for s in shape.solids:
            assert s.mesh.is_watertight, (shape.name, s.kind)
            if s.kind != "decompose":  # convex by construction
                assert s.mesh.volume == pytest.approx(s.mesh.convex_hull.volume, rel=1e-4), (shape.name, s.kind)


def test_measure_is_exact_for_a_rotated_box():
    import trimesh

    box = trimesh.creation.box(extents=(0.2, 0.05, 0.03))
    box.apply_transform(trimesh.transformations.rotation_matrix(0.7, (0, 0, 1)))
    size = hh.measure(box)
    assert size["width"] == pytest.approx(0.05, abs=1e-9) and size["length"] == pytest.approx(0.2, abs=1e-9)
    assert size["height"] == pytest.approx(0.03, abs=1e-9)


def test_splits_are_fixed_disjoint_and_cover_every_category():
    train, val, test = (list_objects(s) for s in ("household-train", "household-val", "household-test"))
    n = len(hh.CATEGORIES)
    assert (len(train), len(val), len(test)) == (12 * n, 4 * n, 4 * n)
    assert not (set(train) & set(val)) and not (set(train) & set(test)) and not (set(val) & set(test))
    assert set(train) | set(val) | set(test) == set(hh.household_names())
    assert {hh.parse_household_name(x)[0] for x in test} == set(hh.CATEGORIES)
    assert object_split("household/bowl_12") == "household-val" and object_split("household/bowl_16") == "household-test"
    assert object_split("household/bowl_00") == "household-train"
    assert resolve_objects("household-val") == val
    assert set(hh.household_names()) <= set(list_objects(None))


def test_bad_household_names_are_one_line_errors():
    for bad in ("household/mug_20", "household/spoon_01", "household/mug_1"):
        with pytest.raises(ObjectError, match="household/<category>_"):
            resolve_objects(bad)
        with pytest.raises(ObjectError):
            load_object(bad)


def test_loading_gives_convex_pieces_and_splits_mass_by_density():
    hammer = load_object("household/tool_00")  # kind cycles: 00 is a hammer
    assert hammer.category == "tool" and hammer.info["params"]["kind"] == "hammer"
    assert {p.kind for p in hammer.parts} == {"box", "cylinder"} and hammer.decomposition == "primitive"
    dens = {p.kind: p.density for p in hammer.parts}
    assert dens["box"] > 5 * dens["cylinder"]  # steel head, wooden handle
    lo, hi = hh.CATEGORIES["tool"].mass
    assert lo <= hammer.mass <= hi and hammer.split == "household-train"
    # a wall that CoACD decomposes: its pieces are convex and cover the cup without filling it
    cup = load_object("household/cup_00")
    assert cup.decomposition == "coacd" and len(cup.parts) >= 8
    for p in cup.parts:
        assert p.mesh.volume == pytest.approx(p.mesh.convex_hull.volume, rel=1e-4)
    surface = hh.build_household("household/cup_00").mesh
    top = surface.bounds[1][2]
    inside = np.array([[0.0, 0.0, 0.6 * top], [0.01, 0.0, 0.8 * top]])  # in the cup's cavity
    for p in cup.parts:
        n, c = p.mesh.face_normals, p.mesh.triangles_center
        assert not ((inside @ n.T - (n * c).sum(1)) <= 0).all(1).any(), "a piece fills the cavity"
    assert cup.summary()["category"] == "cup"
