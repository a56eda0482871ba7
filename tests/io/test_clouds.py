"""Cloud files: round trips for every format, malformed files, validation of unusable clouds."""

from __future__ import annotations

import struct
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from shapegrasp.errors import CloudError, InputFileError
from shapegrasp.io.clouds import MIN_POINTS, read_cloud, validate_cloud, write_cloud

FORMATS = [
    ("c.ply", "ascii"),
    ("c.ply", "binary_little_endian"),
    ("c.ply", "binary_big_endian"),
    ("c.pcd", "ascii"),
    ("c.pcd", "binary"),
    ("c.xyz", "ascii"),
    ("c.txt", "ascii"),
    ("c.csv", "ascii"),
    ("c.npy", "ascii"),
    ("c.npz", "ascii"),
]


def _cloud(n: int = 200, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-0.2, 0.2, (n, 3))


def _assert_one_line_naming(err: pytest.ExceptionInfo, path: Path) -> None:
    msg = str(err.value)
    assert "\n" not in msg
    assert str(path) in msg


# ---- round trips


@pytest.mark.parametrize("name,encoding", FORMATS)
def test_round_trip_is_exact(tmp_path, name, encoding):
    pts = _cloud()
    path = write_cloud(tmp_path / name, pts, encoding=encoding)
    out = read_cloud(path)
    assert out.dtype == np.float64 and out.shape == pts.shape
    np.testing.assert_array_equal(out, pts)


@settings(max_examples=12, deadline=None)
@given(
    pts=arrays(
        np.float64, st.tuples(st.integers(MIN_POINTS, 60), st.just(3)), elements=st.floats(-1.0, 1.0, allow_nan=False, allow_subnormal=True)
    ),  # fmt: skip
    fmt=st.sampled_from(FORMATS),
)
def test_round_trip_property(pts, fmt):
    name, encoding = fmt
    with tempfile.TemporaryDirectory() as d:
        path = write_cloud(Path(d) / name, pts, encoding=encoding)
        np.testing.assert_array_equal(read_cloud(path), pts)


@pytest.mark.parametrize("units,scale", [("m", 1.0), ("cm", 0.01), ("mm", 0.001)])
def test_units_rescale_to_metres(tmp_path, units, scale):
    pts = _cloud() * 100
    path = write_cloud(tmp_path / "c.npy", pts)
    np.testing.assert_allclose(read_cloud(path, units=units, validate=False), pts * scale, rtol=1e-15)


def test_mm_cloud_is_rejected_with_units_hint_and_units_mm_fixes_it(tmp_path):
    pts = _cloud() * 1000 + 400  # a 40 cm scene written in millimetres
    path = write_cloud(tmp_path / "scene.ply", pts)
    with pytest.raises(CloudError) as e:
        read_cloud(path)
    assert "--units mm" in str(e.value) and "scene.ply" in str(e.value)
    np.testing.assert_allclose(read_cloud(path, units="mm"), pts / 1000)


# ---- third-party layouts


def test_ply_with_float_vertices_extra_properties_and_faces(tmp_path):
    pts = _cloud(40).astype(np.float32)
    rgb = np.arange(40 * 3, dtype=np.uint8).reshape(40, 3)
    header = (
        "ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 40\nproperty float x\nproperty float y\n"
        "property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
        "element face 2\nproperty list uchar int vertex_indices\nend_header\n"
    )
    rows = "\n".join(" ".join(f"{v!r}" for v in p) + " " + " ".join(map(str, c)) for p, c in zip(pts.tolist(), rgb))
    (tmp_path / "a.ply").write_text(header + rows + "\n3 0 1 2\n3 1 2 3\n")
    np.testing.assert_array_equal(read_cloud(tmp_path / "a.ply"), pts.astype(np.float64))

    # Binary with a scalar element before the vertices, and float32 interleaved with colour.
    rec = np.zeros(40, dtype=[("nx", ">f4"), ("x", ">f4"), ("y", ">f4"), ("z", ">f4"), ("red", "u1")])
    rec["x"], rec["y"], rec["z"] = pts.T
    header = (
        "ply\r\nformat binary_big_endian 1.0\r\nelement camera 1\r\nproperty double fx\r\nelement vertex 40\r\n"
        "property float nx\r\nproperty float x\r\nproperty float y\r\nproperty float z\r\nproperty uchar red\r\nend_header\r\n"
    )
    (tmp_path / "b.ply").write_bytes(header.encode() + struct.pack(">d", 600.0) + rec.tobytes())
    np.testing.assert_array_equal(read_cloud(tmp_path / "b.ply"), pts.astype(np.float64))


def test_binary_ply_with_faces_before_vertices_falls_back_to_trimesh(tmp_path):
    pts = _cloud(40).astype(np.float32)
    header = (
        "ply\nformat binary_little_endian 1.0\nelement face 1\nproperty list uchar int vertex_indices\n"
        "element vertex 40\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    )
    body = struct.pack("<B3i", 3, 0, 1, 2) + pts.astype("<f4").tobytes()
    (tmp_path / "f.ply").write_bytes(header.encode() + body)
    np.testing.assert_allclose(read_cloud(tmp_path / "f.ply"), pts, atol=0)


def _pcd_header(fields, sizes, types, counts, n, data, height=1):
    return (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS {' '.join(fields)}\nSIZE {' '.join(map(str, sizes))}\nTYPE {' '.join(types)}\n"
        f"COUNT {' '.join(map(str, counts))}\nWIDTH {n // height}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\n"
        f"POINTS {n}\nDATA {data}\n"
    ).encode()


def test_pcd_binary_float32_with_rgb_and_padding(tmp_path):
    pts = _cloud(50).astype(np.float32)
    rec = np.zeros(50, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("_", "u1", (4,)), ("rgb", "<u4")])
    rec["x"], rec["y"], rec["z"] = pts.T
    hdr = _pcd_header(["x", "y", "z", "_", "rgb"], [4, 4, 4, 1, 4], ["F", "F", "F", "U", "U"], [1, 1, 1, 4, 1], 50, "binary")
    (tmp_path / "a.pcd").write_bytes(hdr + rec.tobytes())
    np.testing.assert_array_equal(read_cloud(tmp_path / "a.pcd"), pts.astype(np.float64))


def test_organised_pcd_drops_nan_pixels(tmp_path):
    pts = _cloud(64)
    pts[[3, 10, 50]] = np.nan
    hdr = _pcd_header(["x", "y", "z"], [8, 8, 8], ["F", "F", "F"], [1, 1, 1], 64, "ascii", height=8)
    body = "\n".join(" ".join(repr(v) for v in p) for p in pts.tolist())
    (tmp_path / "o.pcd").write_bytes(hdr + body.encode())
    out = read_cloud(tmp_path / "o.pcd")
    np.testing.assert_array_equal(out, pts[np.isfinite(pts).all(axis=1)])


def _lzf_compress(data: bytes) -> bytes:
    """A small greedy LZF encoder (liblzf's format) for the tests: literals and back references."""
    out = bytearray()
    lit = bytearray()
    table: dict[bytes, int] = {}
    i = 0

    def flush():
        for k in range(0, len(lit), 32):
            chunk = lit[k : k + 32]
            out.append(len(chunk) - 1)
            out.extend(chunk)
        lit.clear()

    while i < len(data):
        key = data[i : i + 3]
        ref = table.get(key) if len(key) == 3 else None
        table[key] = i
        if ref is not None and 0 < i - ref <= 8192:
            length = 3
            while i + length < len(data) and length < 264 and data[ref + length] == data[i + length]:
                length += 1
            flush()
            off = i - ref - 1
            ln = length - 2
            if ln < 7:
                out.append((ln << 5) | (off >> 8))
            else:
                out.append((7 << 5) | (off >> 8))
                out.append(ln - 7)
            out.append(off & 0xFF)
            i += length
        else:
            lit.append(data[i])
            i += 1
    flush()
    return bytes(out)


def test_pcd_binary_compressed(tmp_path):
    pts = np.round(_cloud(300), 2).astype(np.float32)  # repetitive bytes: real back references
    pts[:40] = 0.25  # a long run: an overlapping back reference
    intensity = np.zeros(300, np.float32)
    soa = pts[:, 0].tobytes() + pts[:, 1].tobytes() + pts[:, 2].tobytes() + intensity.tobytes()
    comp = _lzf_compress(soa)
    assert len(comp) < len(soa)
    hdr = _pcd_header(["x", "y", "z", "intensity"], [4] * 4, ["F"] * 4, [1] * 4, 300, "binary_compressed")
    (tmp_path / "c.pcd").write_bytes(hdr + struct.pack("<II", len(comp), len(soa)) + comp)
    np.testing.assert_array_equal(read_cloud(tmp_path / "c.pcd"), pts.astype(np.float64))
    # A corrupt block is an InputFileError, not a crash.
    (tmp_path / "bad.pcd").write_bytes(hdr + struct.pack("<II", len(comp), len(soa)) + comp[: len(comp) // 2])
    with pytest.raises(InputFileError) as e:
        read_cloud(tmp_path / "bad.pcd")
    _assert_one_line_naming(e, tmp_path / "bad.pcd")


def test_text_with_comments_commas_and_extra_columns(tmp_path):
    pts = _cloud(40)
    lines = ["# x, y, z, intensity", ""] + [f"{a!r}, {b!r},{c!r}, 7  # point {i}" for i, (a, b, c) in enumerate(pts.tolist())]
    (tmp_path / "a.txt").write_text("\n".join(lines) + "\n")
    np.testing.assert_array_equal(read_cloud(tmp_path / "a.txt"), pts)


def test_npy_wide_and_npz_single_array(tmp_path):
    pts = _cloud(40)
    np.save(tmp_path / "w.npy", np.c_[pts, np.ones(40)].astype(np.float32))
    np.testing.assert_array_equal(read_cloud(tmp_path / "w.npy"), pts.astype(np.float32).astype(np.float64))
    np.savez(tmp_path / "s.npz", cloud=pts)
    np.testing.assert_array_equal(read_cloud(tmp_path / "s.npz"), pts)


# ---- malformed files


MALFORMED = {
    "no_magic.ply": b"plx\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n",
    "no_end.ply": b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n",
    "no_format.ply": b"ply\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n",
    "no_vertex.ply": b"ply\nformat ascii 1.0\nelement face 0\nproperty list uchar int v\nend_header\n",
    "no_z.ply": b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n",
    "bad_type.ply": b"ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n1\n",
    "text.ply": b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n1 two 3\n",
    "short.ply": b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n4 5 6\n",
    "trunc.ply": b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    + b"\0" * 50,
    "no_data.pcd": b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\n",
    "no_fields.pcd": b"VERSION 0.7\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3\n",
    "no_z.pcd": b"VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 2\n",
    "mismatch.pcd": b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 2 3\n",
    "points.pcd": b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 3\nDATA ascii\n1 2 3\n",
    "count.pcd": b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n1 2 3\n",
    "text.pcd": b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 b 3\n",
    "trunc.pcd": b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 9\nHEIGHT 1\nPOINTS 9\nDATA binary\n" + b"\0" * 20,
    "mode.pcd": b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA zip\n",
    "text.xyz": b"0 0 0\n1 2 abc\n",
    "two.xyz": b"0 0\n1 2\n",
    "ragged.txt": b"0 0 0\n1 2\n",
    "binary.xyz": b"\xff\xfe\x00\x01",
    "garbage.npy": b"this is not numpy",
    "shape.npy": None,  # filled in by the test: an (N, 2) array
    "strings.npy": None,  # a string array
    "garbage.npz": b"PK not really",
    "many.npz": None,  # two arrays, none called points
    "cloud.obj": b"v 0 0 0\n",
    "cloud": b"0 0 0\n",
}


@pytest.mark.parametrize("name", sorted(MALFORMED))
def test_malformed_file_gives_one_line_input_error(tmp_path, name):
    path = tmp_path / name
    content = MALFORMED[name]
    if name == "shape.npy":
        np.save(path, np.zeros((40, 2)))
    elif name == "strings.npy":
        np.save(path, np.array([["a", "b", "c"]] * 40))
    elif name == "many.npz":
        np.savez(path, a=np.zeros((40, 3)), b=np.zeros((40, 3)))
    else:
        path.write_bytes(content)
    with pytest.raises(InputFileError) as e:
        read_cloud(path)
    _assert_one_line_naming(e, path)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(InputFileError, match="no such file"):
        read_cloud(tmp_path / "nope.ply")
    (tmp_path / "d.ply").mkdir()
    with pytest.raises(InputFileError, match="not a file"):
        read_cloud(tmp_path / "d.ply")


# ---- validation


def test_validate_accepts_and_converts():
    pts = _cloud(MIN_POINTS).astype(np.float32)
    out = validate_cloud(pts)
    assert out.dtype == np.float64 and out.shape == (MIN_POINTS, 3)


@pytest.mark.parametrize(
    "points,match",
    [
        (np.zeros((0, 3)), "empty"),
        (_cloud(MIN_POINTS - 1), f"only {MIN_POINTS - 1} points"),
        (np.zeros((40, 2)), "shape"),
        (np.zeros(40), "shape"),
        ([["a", "b", "c"]] * 40, "not numeric"),
    ],
)
def test_validate_rejects(points, match):
    with pytest.raises(CloudError, match=match):
        validate_cloud(points, what="mine")


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_validate_counts_non_finite_points(bad):
    pts = _cloud(100)
    pts[[1, 5, 7], [0, 1, 2]] = bad
    with pytest.raises(CloudError, match="3 of 100 points have NaN or inf"):
        validate_cloud(pts)


def test_validate_extent_hints():
    with pytest.raises(CloudError, match=r"spans 412\.0 m; is it in millimetres\? pass --units mm"):
        validate_cloud(np.r_[_cloud(40), [[412.0 - 0.2, 0, 0]]])
    with pytest.raises(CloudError, match="--units cm"):
        validate_cloud(_cloud(40) * 20)  # 8 m: centimetres
    validate_cloud(_cloud(40) * 7)  # 2.8 m is fine
