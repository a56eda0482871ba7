"""Point-cloud files: readers, writers and the validation every user cloud goes through.

Formats (chosen by the file extension, see ``docs/CLOUDS.md``):

* ``.ply``: ascii, binary_little_endian and binary_big_endian; the ``x y z`` properties of the
  ``vertex`` element (any numeric type); other properties and elements (faces, colours) are ignored.
* ``.pcd``: ascii, binary and binary_compressed (LZF, decoded here); the ``x y z`` fields. In an
  organised cloud (``HEIGHT > 1``) NaN marks a pixel without a return, so such points are dropped.
* ``.xyz`` / ``.txt`` / ``.csv``: one point per line, 3 or more columns separated by whitespace or
  commas, the first three are x y z; ``#`` starts a comment.
* ``.npy``: an ``(N, 3+)`` numeric array; ``.npz``: the array under key ``points``, or the only array.

Readers scale to metres with ``units`` (``"m"``, ``"cm"``, ``"mm"``). Every failure to read a file
raises :class:`~shapegrasp.errors.InputFileError` with one line naming the file; an unusable cloud
(empty, too small, non-finite, an extent that suggests millimetres) raises
:class:`~shapegrasp.errors.CloudError` from :func:`validate_cloud`.
"""

from __future__ import annotations

import re
import struct
import warnings
import zipfile
from pathlib import Path

import numpy as np

from shapegrasp.errors import CloudError, ConfigError, InputFileError

__all__ = [
    "MIN_POINTS",
    "MAX_EXTENT",
    "UNITS",
    "CLOUD_SUFFIXES",
    "read_cloud",
    "write_cloud",
    "read_labels",
    "validate_cloud",
    "units_scale",
]

MIN_POINTS = 32  # fewest points a usable cloud may have
MAX_EXTENT = 3.0  # metres: a larger bounding-box side suggests the cloud is not in metres
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}  # metres per unit
CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz", ".txt", ".csv", ".npy", ".npz")

PLY_ENCODINGS = ("ascii", "binary_little_endian", "binary_big_endian")
PCD_ENCODINGS = ("ascii", "binary")


def units_scale(units: str) -> float:
    """Metres per unit of ``units`` (``"m"``, ``"cm"`` or ``"mm"``)."""
    try:
        return UNITS[units]
    except KeyError:
        raise ConfigError(f"unknown units {units!r}; use m, cm or mm") from None


# --------------------------------------------------------------------------------------------
# validation


def validate_cloud(points, what: str = "cloud") -> np.ndarray:
    """Check that ``points`` is a usable cloud in metres and return it as ``(N, 3)`` float64.

    Raises :class:`CloudError` (one line, starting with ``what``) for a wrong shape, an empty
    cloud, fewer than :data:`MIN_POINTS` points, NaN or inf coordinates, or a bounding-box side
    over :data:`MAX_EXTENT` metres (with a hint about the units).
    """
    try:
        pts = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise CloudError(f"{what}: points are not numeric") from None
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise CloudError(f"{what}: expected an (N, 3) array of points, got shape {tuple(pts.shape)}")
    n = len(pts)
    if n == 0:
        raise CloudError(f"{what}: the cloud is empty")
    bad = ~np.isfinite(pts).all(axis=1)  # (N,)
    n_bad = int(bad.sum())
    if n_bad:
        raise CloudError(f"{what}: {n_bad} of {n} points have NaN or inf coordinates; remove them first")
    if n < MIN_POINTS:
        raise CloudError(f"{what}: only {n} points; need at least {MIN_POINTS}")
    extent = float((pts.max(axis=0) - pts.min(axis=0)).max())
    if extent > MAX_EXTENT:
        if extent > 10.0 * MAX_EXTENT:
            hint = "is it in millimetres? pass --units mm"
        else:
            hint = "is it in centimetres? pass --units cm (or crop it to the object's surroundings)"
        raise CloudError(f"{what}: the cloud spans {extent:.1f} m; {hint}")
    return pts


# --------------------------------------------------------------------------------------------
# reading


def read_cloud(path: str | Path, units: str = "m", validate: bool = True) -> np.ndarray:
    """Read a point cloud file into ``(N, 3)`` float64 metres.

    Args:
        path: a ``.ply``, ``.pcd``, ``.xyz``, ``.txt``, ``.csv``, ``.npy`` or ``.npz`` file.
        units: the unit of the file's coordinates, ``"m"``, ``"cm"`` or ``"mm"``.
        validate: run :func:`validate_cloud` on the result (after scaling).

    Raises:
        InputFileError: missing file, unknown extension, malformed content.
        CloudError: the cloud is unusable (see :func:`validate_cloud`).
    """
    path = Path(path)
    scale = units_scale(units)
    if not path.exists():
        raise InputFileError(f"{path}: no such file")
    if not path.is_file():
        raise InputFileError(f"{path}: not a file")
    suffix = path.suffix.lower()
    readers = {
        ".ply": _read_ply,
        ".pcd": _read_pcd,
        ".xyz": _read_text,
        ".txt": _read_text,
        ".csv": _read_text,
        ".npy": _read_npy,
        ".npz": _read_npz,
    }
    if suffix not in readers:
        raise InputFileError(f"{path}: unknown point-cloud format {suffix or '(no extension)'!r}; use one of {', '.join(CLOUD_SUFFIXES)}")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InputFileError(f"{path}: cannot read ({e.strerror or e})") from None
    points = readers[suffix](data, path)  # (N, 3)
    points = np.ascontiguousarray(points, dtype=np.float64)
    if scale != 1.0:
        points = points * scale
    if validate:
        points = validate_cloud(points, what=str(path))
    return points


def read_labels(path: str | Path, n_points: int) -> np.ndarray:
    """Per-point integer labels ``(n_points,)`` from a ``.npy`` array or a text file (one integer
    per line), aligned with a cloud of ``n_points`` points in its file order."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"{path}: no such file")
    if path.suffix.lower() == ".npy":
        try:
            labels = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as e:
            raise _fail(path, f"not a valid .npy file ({e})".replace("\n", " ")) from None
    else:
        try:
            labels = np.loadtxt(path, dtype=np.int64, ndmin=1, comments="#")
        except ValueError:
            raise _fail(path, "labels must be one integer per line") from None
    labels = np.asarray(labels)
    if labels.dtype.kind not in "iub" or labels.ndim != 1:
        raise _fail(path, f"labels must be a 1-D integer array, got {labels.dtype} {labels.shape}")
    if len(labels) != n_points:
        raise _fail(path, f"{len(labels)} labels for a cloud of {n_points} points; they must match point for point")
    return labels.astype(np.int64)


def _fail(path: Path, msg: str) -> InputFileError:
    return InputFileError(f"{path}: {msg}")


def _first_three(arr: np.ndarray, path: Path, what: str) -> np.ndarray:
    """The first three columns of a numeric ``(N, 3+)`` array."""
    if arr.dtype.names is not None:
        names = arr.dtype.names
        if all(k in names for k in ("x", "y", "z")):
            return np.stack([arr["x"], arr["y"], arr["z"]], axis=-1).astype(np.float64).reshape(-1, 3)
        raise _fail(path, f"{what} is a structured array without x, y, z fields")
    if arr.dtype.kind not in "fiu":
        raise _fail(path, f"{what} holds {arr.dtype} values, not numbers")
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise _fail(path, f"{what} must be an (N, 3+) array, got shape {tuple(arr.shape)}")
    return arr[:, :3].astype(np.float64)


# ---- PLY

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


def _split_header(data: bytes, end_marker: bytes, path: Path, fmt: str) -> tuple[list[str], int]:
    """Header lines (decoded) and the offset of the first body byte after the ``end_marker`` line."""
    m = re.search(end_marker + rb"[^\n]*\n", data[: 1 << 16])
    if m is None:
        raise _fail(path, f"malformed {fmt} header (no {end_marker.decode().strip()!r} line)")
    header = data[: m.start()].decode("ascii", errors="replace")  # comments may hold any bytes
    lines = [ln.strip() for ln in header.splitlines()]
    return lines, m.end()


def _read_ply(data: bytes, path: Path) -> np.ndarray:
    if not data.startswith(b"ply"):
        raise _fail(path, "not a PLY file (it does not start with 'ply')")
    lines, body_start = _split_header(data, rb"end_header", path, "PLY")
    encoding = None
    elements: list[dict] = []  # each {"name", "count", "props": [(name, type or ("list", count_t, item_t))]}
    for ln in lines[1:]:
        tok = ln.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            if len(tok) < 2 or tok[1] not in PLY_ENCODINGS:
                raise _fail(path, f"malformed PLY header (unknown format line {ln!r})")
            encoding = tok[1]
        elif tok[0] == "element":
            if len(tok) != 3 or not tok[2].isdigit():
                raise _fail(path, f"malformed PLY header (bad element line {ln!r})")
            elements.append({"name": tok[1], "count": int(tok[2]), "props": []})
        elif tok[0] == "property":
            if not elements:
                raise _fail(path, "malformed PLY header (property before any element)")
            if len(tok) == 5 and tok[1] == "list" and tok[2] in _PLY_TYPES and tok[3] in _PLY_TYPES:
                elements[-1]["props"].append((tok[4], ("list", _PLY_TYPES[tok[2]], _PLY_TYPES[tok[3]])))
            elif len(tok) == 3 and tok[1] in _PLY_TYPES:
                elements[-1]["props"].append((tok[2], _PLY_TYPES[tok[1]]))
            else:
                raise _fail(path, f"malformed PLY header (bad property line {ln!r})")
        else:
            raise _fail(path, f"malformed PLY header (unexpected line {ln!r})")
    if encoding is None:
        raise _fail(path, "malformed PLY header (no format line)")
    names = [e["name"] for e in elements]
    if "vertex" not in names:
        raise _fail(path, "PLY file has no vertex element")
    iv = names.index("vertex")
    vertex = elements[iv]
    vnames = [p[0] for p in vertex["props"]]
    missing = [k for k in ("x", "y", "z") if k not in vnames]
    if missing:
        raise _fail(path, f"PLY vertex element has no {'/'.join(missing)} property")
    n = vertex["count"]
    cols = [vnames.index(k) for k in ("x", "y", "z")]
    body = data[body_start:]

    if encoding == "ascii":
        # One line per element row, whatever its properties: skip the rows of earlier elements.
        skip = sum(e["count"] for e in elements[:iv])
        rows = body.split(b"\n", skip + n)
        if len(rows) < skip + n or (len(rows) == skip + n and not rows[-1].strip()):
            raise _fail(path, f"PLY file is truncated (expected {n} vertex rows)")
        if any(isinstance(p[1], tuple) for p in vertex["props"]):
            raise _fail(path, "PLY vertex element with list properties is not supported")
        try:
            values = np.array(b" ".join(rows[skip : skip + n]).split(), dtype=np.float64)
        except ValueError:
            raise _fail(path, "PLY vertex data is not numeric") from None
        if values.size != n * len(vnames):
            raise _fail(path, f"PLY vertex rows do not have {len(vnames)} values each")
        return values.reshape(n, len(vnames))[:, cols]

    order = "<" if encoding == "binary_little_endian" else ">"
    scalar_only = all(not isinstance(p[1], tuple) for e in elements[: iv + 1] for p in e["props"])
    if not scalar_only:
        return _read_ply_trimesh(path)
    offset = sum(e["count"] * np.dtype([(p[0], order + p[1]) for p in e["props"]]).itemsize for e in elements[:iv])
    dtype = np.dtype([(f"p{i}", order + p[1]) for i, p in enumerate(vertex["props"])])
    need = offset + n * dtype.itemsize
    if len(body) < need:
        raise _fail(path, f"PLY file is truncated (expected {need} data bytes, found {len(body)})")
    rec = np.frombuffer(body, dtype=dtype, count=n, offset=offset)
    return np.stack([rec[f"p{c}"] for c in cols], axis=-1).astype(np.float64)


def _read_ply_trimesh(path: Path) -> np.ndarray:
    """Binary PLY whose vertex data follows or contains list properties: let trimesh walk it."""
    import trimesh

    try:
        geom = trimesh.load(path, process=False)
        return np.asarray(geom.vertices, dtype=np.float64)
    except Exception as e:  # trimesh raises many types on bad files
        raise _fail(path, f"cannot parse PLY ({type(e).__name__}: {e})".replace("\n", " ")) from None


# ---- PCD

_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8",
              ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}  # fmt: skip


def _read_pcd(data: bytes, path: Path) -> np.ndarray:
    m = re.search(rb"^DATA[ \t]+(\S+)[^\n]*\n", data[: 1 << 16], flags=re.MULTILINE)
    if m is None:
        raise _fail(path, "malformed PCD header (no DATA line)")
    header_text = data[: m.start()].decode("ascii", errors="replace")
    mode = m.group(1).decode("ascii", "replace").lower()
    body = data[m.end() :]
    header: dict[str, list[str]] = {}
    for ln in header_text.splitlines():
        ln = ln.split("#", 1)[0].strip()
        if ln:
            key, *vals = ln.split()
            header[key.upper()] = vals
    fields = header.get("FIELDS")
    if not fields:
        raise _fail(path, "malformed PCD header (no FIELDS line)")
    k = len(fields)
    sizes = header.get("SIZE", [])
    types = header.get("TYPE", [])
    counts = header.get("COUNT", ["1"] * k)
    if len(sizes) != k or len(types) != k or len(counts) != k:
        raise _fail(path, "malformed PCD header (FIELDS, SIZE, TYPE and COUNT differ in length)")
    try:
        sizes_i = [int(s) for s in sizes]
        counts_i = [int(c) for c in counts]
        width = int(header["WIDTH"][0])
        height = int(header.get("HEIGHT", ["1"])[0])
        n = int(header.get("POINTS", [str(width * height)])[0])
    except (KeyError, IndexError, ValueError):
        raise _fail(path, "malformed PCD header (SIZE, COUNT, WIDTH, HEIGHT and POINTS must be integers)") from None
    if n != width * height:
        raise _fail(path, f"malformed PCD header (POINTS {n} is not WIDTH x HEIGHT = {width * height})")
    try:
        np_types = [_PCD_TYPES[(t.upper(), s)] for t, s in zip(types, sizes_i)]
    except KeyError:
        raise _fail(path, "malformed PCD header (unsupported TYPE/SIZE pair)") from None
    missing = [f for f in ("x", "y", "z") if f not in fields]
    if missing:
        raise _fail(path, f"PCD file has no {'/'.join(missing)} field")
    # Column of each field's first value in a flattened row (a field may hold COUNT values).
    starts = np.cumsum([0] + counts_i)[:-1]
    cols = [int(starts[fields.index(f)]) for f in ("x", "y", "z")]
    row_len = int(sum(counts_i))

    if mode == "ascii":
        try:
            values = np.array(body.split(b"#", 1)[0].split(), dtype=np.float64)
        except ValueError:
            raise _fail(path, "PCD point data is not numeric") from None
        if values.size != n * row_len:
            raise _fail(path, f"PCD data holds {values.size} values; expected {n} points x {row_len} values")
        pts = values.reshape(n, row_len)[:, cols]
    elif mode == "binary":
        dtype = np.dtype([(f"f{i}", "<" + t, (c,)) for i, (t, c) in enumerate(zip(np_types, counts_i))])
        if len(body) < n * dtype.itemsize:
            raise _fail(path, f"PCD file is truncated (expected {n * dtype.itemsize} data bytes, found {len(body)})")
        rec = np.frombuffer(body, dtype=dtype, count=n)
        pts = np.stack([rec[f"f{fields.index(f)}"][:, 0] for f in ("x", "y", "z")], axis=-1)
    elif mode == "binary_compressed":
        if len(body) < 8:
            raise _fail(path, "PCD file is truncated (no compressed block)")
        csize, usize = struct.unpack("<II", body[:8])
        expected = sum(n * np.dtype(t).itemsize * c for t, c in zip(np_types, counts_i))
        if usize != expected:
            raise _fail(path, f"PCD compressed block decodes to {usize} bytes; the header implies {expected}")
        if len(body) < 8 + csize:
            raise _fail(path, "PCD file is truncated (compressed block is shorter than stated)")
        raw = _lzf_decompress(body[8 : 8 + csize], usize, path)
        # binary_compressed stores each field's values contiguously (structure of arrays).
        offsets = np.cumsum([0] + [n * np.dtype(t).itemsize * c for t, c in zip(np_types, counts_i)])
        out = []
        for f in ("x", "y", "z"):
            i = fields.index(f)
            a = np.frombuffer(raw, dtype="<" + np_types[i], count=n * counts_i[i], offset=int(offsets[i]))
            out.append(a.reshape(n, counts_i[i])[:, 0])
        pts = np.stack(out, axis=-1)
    else:
        raise _fail(path, f"unsupported PCD DATA mode {mode!r}; use ascii, binary or binary_compressed")
    pts = pts.astype(np.float64)
    if height > 1:
        pts = pts[np.isfinite(pts).all(axis=1)]  # organised cloud: NaN marks a pixel without a return
    return pts


def _lzf_decompress(src: bytes, size: int, path: Path) -> bytes:
    """Decode an LZF block (liblzf's format, as PCL writes it) of ``size`` decompressed bytes."""
    out = bytearray()
    i, n = 0, len(src)
    while i < n:
        ctrl = src[i]
        i += 1
        if ctrl < 32:  # literal run of ctrl + 1 bytes
            run = ctrl + 1
            if i + run > n:
                raise _fail(path, "corrupt PCD compressed data (literal run past the end)")
            out += src[i : i + run]
            i += run
            continue
        length = ctrl >> 5  # back reference
        if length == 7:
            if i >= n:
                raise _fail(path, "corrupt PCD compressed data")
            length += src[i]
            i += 1
        if i >= n:
            raise _fail(path, "corrupt PCD compressed data")
        ref = len(out) - ((ctrl & 0x1F) << 8) - src[i] - 1
        i += 1
        length += 2
        if ref < 0:
            raise _fail(path, "corrupt PCD compressed data (reference before the start)")
        dist = len(out) - ref
        if length <= dist:
            out += out[ref : ref + length]
        else:  # overlapping copy repeats the last `dist` bytes
            chunk = bytes(out[ref:])
            out += (chunk * (length // dist + 1))[:length]
    if len(out) != size:
        raise _fail(path, f"corrupt PCD compressed data (decoded {len(out)} bytes, expected {size})")
    return bytes(out)


# ---- text, numpy


def _read_text(data: bytes, path: Path) -> np.ndarray:
    import io

    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise _fail(path, "not a text file") from None
    text = text.replace(",", " ")
    try:
        # numpy's C parser: fast for large files, strict about ragged rows and non-numbers.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data": empty is checked later
            values = np.loadtxt(io.StringIO(text), comments="#", ndmin=2, dtype=np.float64)
    except ValueError:
        _diagnose_text(text, path)
        raise _fail(path, "malformed text cloud") from None
    if values.size == 0:
        return np.zeros((0, 3))
    if values.shape[1] < 3:
        raise _fail(path, f"lines have {values.shape[1]} columns; need x y z (3 or more)")
    return values[:, :3]


def _diagnose_text(text: str, path: Path) -> None:
    """Raise a one-line error naming the first bad line of a text cloud."""
    ncols = None
    for lineno, line in enumerate(text.splitlines(), start=1):
        tok = line.split("#", 1)[0].split()
        if not tok:
            continue
        bad = next((t for t in tok if not _is_number(t)), None)
        if bad is not None:
            raise _fail(path, f"line {lineno}: non-numeric value {bad[:20]!r} (start header lines with #)")
        if ncols is None:
            ncols = len(tok)
        elif len(tok) != ncols:
            raise _fail(path, f"line {lineno} has {len(tok)} columns; earlier lines have {ncols}")


def _is_number(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def _read_npy(data: bytes, path: Path) -> np.ndarray:
    import io

    if not data.startswith(b"\x93NUMPY"):
        raise _fail(path, "not a .npy file (no NUMPY header)")
    try:
        arr = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise _fail(path, f"not a valid .npy file ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
    if not isinstance(arr, np.ndarray):
        raise _fail(path, "not a .npy array")
    return _first_three(arr, path, "the array")


def _read_npz(data: bytes, path: Path) -> np.ndarray:
    import io

    if not data.startswith(b"PK"):
        raise _fail(path, "not a .npz file (not a zip archive)")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            keys = list(z.keys())
            if "points" in keys:
                key = "points"
            elif len(keys) == 1:
                key = keys[0]
            else:
                raise _fail(path, f"the .npz holds {len(keys)} arrays ({', '.join(keys[:5])}) and none is named 'points'")
            arr = z[key]
    except InputFileError:
        raise
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError) as e:
        raise _fail(path, f"not a valid .npz file ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
    return _first_three(arr, path, f"array {key!r}")


# --------------------------------------------------------------------------------------------
# writing


def write_cloud(path: str | Path, points, encoding: str = "ascii") -> Path:
    """Write ``points (N, 3)`` (metres) to ``path``; the format follows the extension.

    Args:
        path: ``.ply``, ``.pcd``, ``.xyz``, ``.txt``, ``.csv``, ``.npy`` or ``.npz``.
        points: ``(N, 3)`` coordinates, written as float64 (text with 17 significant digits), so
            that :func:`read_cloud` gives them back exactly.
        encoding: for ``.ply`` ``"ascii"``, ``"binary_little_endian"`` (or ``"binary"``) or
            ``"binary_big_endian"``; for ``.pcd`` ``"ascii"`` or ``"binary"``; ignored otherwise.

    Returns:
        The path written.
    """
    path = Path(path)
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise CloudError(f"{path}: expected an (N, 3) array of points to write, got shape {tuple(pts.shape)}")
    suffix = path.suffix.lower()
    n = len(pts)
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".ply":
        enc = "binary_little_endian" if encoding == "binary" else encoding
        if enc not in PLY_ENCODINGS:
            raise ConfigError(f"unknown PLY encoding {encoding!r}; use {', '.join(PLY_ENCODINGS)}")
        header = (
            f"ply\nformat {enc} 1.0\ncomment written by shapegrasp\nelement vertex {n}\n"
            "property double x\nproperty double y\nproperty double z\nend_header\n"
        )
        with open(path, "wb") as f:
            f.write(header.encode("ascii"))
            if enc == "ascii":
                np.savetxt(f, pts, fmt="%.17g")
            else:
                f.write(pts.astype("<f8" if enc == "binary_little_endian" else ">f8").tobytes())
    elif suffix == ".pcd":
        if encoding not in PCD_ENCODINGS:
            raise ConfigError(f"unknown PCD encoding {encoding!r}; use {', '.join(PCD_ENCODINGS)}")
        header = (
            "# .PCD v0.7 - written by shapegrasp\nVERSION 0.7\nFIELDS x y z\nSIZE 8 8 8\nTYPE F F F\n"
            f"COUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {encoding}\n"
        )
        with open(path, "wb") as f:
            f.write(header.encode("ascii"))
            if encoding == "ascii":
                np.savetxt(f, pts, fmt="%.17g")
            else:
                f.write(pts.astype("<f8").tobytes())
    elif suffix in (".xyz", ".txt"):
        np.savetxt(path, pts, fmt="%.17g")
    elif suffix == ".csv":
        np.savetxt(path, pts, fmt="%.17g", delimiter=",", header="x,y,z")
    elif suffix == ".npy":
        np.save(path, pts)
    elif suffix == ".npz":
        np.savez(path, points=pts)
    else:
        raise InputFileError(f"{path}: unknown point-cloud format {suffix or '(no extension)'!r}; use one of {', '.join(CLOUD_SUFFIXES)}")
    return path
