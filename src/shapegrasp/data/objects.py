"""The object library: pybullet_data objects and user meshes as sets of convex pieces (SPEC "Objects
and splits").

Objects come from three places:

* ``random_urdfs/000`` … ``random_urdfs/999`` in the ``pybullet`` package's ``pybullet_data``
  folder: procedurally generated blobs whose ``.obj`` files are already convex-decomposed, one ``o``
  group per convex piece; their URDFs scale them by 0.015 and give them 0.1 kg.
* The named graspable models of ``pybullet_data`` (:data:`NAMED_OBJECTS`): their collision meshes
  (``*_vhacd.obj``, ``mug_col.obj``, …) or collision primitives, with their URDF scales and masses.
* Any user ``.urdf``, ``.obj``, ``.stl`` (or ``.ply``/``.off``/``.glb``/``.gltf``) path; glTF, +y up by
  its specification, is turned to the library's +z up.

A mesh file with several ``o`` (or ``g``) groups is taken as already decomposed: each group becomes
one convex piece (its convex hull, which is what MuJoCo collides anyway). A single-group mesh that
is convex is used as its hull; otherwise it goes through CoACD once and the pieces are cached under
``cache_dir()/objects`` keyed by a hash of the file's bytes and the CoACD settings.

* The procedural household corpus (:mod:`shapegrasp.data.household`): ``household/<category>_<NN>``,
  generated from seeds; non-convex walls go through CoACD once (cached like any other mesh).

Splits are fixed (never tune on test): **train** = random_urdfs 000–599, **val** = 600–799,
**test** = 800–999 plus the named models; **household-train / household-val / household-test** =
indices 00–11 / 12–15 / 16–19 of every household category. User paths belong to no split
(``"user"``).

Rescaling (thesis §5.5.1: objects "rescaled to ensure that the Franka robotic arm could grasp them"):
:func:`fit_scale` returns the uniform factor that brings the narrowest horizontal width of the
object, in its drop orientation, down to a fraction of the gripper's opening; objects that already
fit keep scale 1. Mass is a property of the library entry and is not changed by rescaling.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path

import numpy as np
import trimesh

from shapegrasp.data import household
from shapegrasp.data.splits import ALL_SPLITS, SPLITS
from shapegrasp.errors import ObjectError
from shapegrasp.geometry import transforms as tf
from shapegrasp.paths import cache_dir

__all__ = [
    "SPLITS",
    "NAMED_OBJECTS",
    "NamedObject",
    "CoacdSettings",
    "ObjectPart",
    "SimObject",
    "list_objects",
    "object_split",
    "resolve_objects",
    "load_object",
    "fit_scale",
    "min_horizontal_width",
    "make_box",
    "ALL_SPLITS",
    "HOUSEHOLD_COACD",
    "coacd_pieces",
]

RANDOM_PREFIX = "random_urdfs/"
DEFAULT_DENSITY = 400.0  # kg/m³ for meshes without a URDF mass (hollow plastic / light wood)
MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf")
GLTF_SUFFIXES = (".glb", ".gltf")  # +y up (the glTF 2.0 specification): turned +90° about x on reading


@dataclass(frozen=True)
class NamedObject:
    """A named model of ``pybullet_data``.

    ``source`` is a URDF (its collision geometry, scale and mass are used) or a bare mesh.
    """

    source: str  # path inside pybullet_data
    scale: float = 1.0  # extra uniform library scale on top of the URDF's own (unitless)
    mass: float | None = None  # kg; None: the URDF's mass, or DEFAULT_DENSITY × volume for a bare mesh
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)  # drop orientation (rad, fixed-axis x-y-z), before the trial yaw
    note: str = ""  # why the entry deviates from its source, if it does


_HALF_PI = math.pi / 2
NAMED_OBJECTS: dict[str, NamedObject] = {
    "mug": NamedObject("objects/mug.urdf", note="mug_col.obj: 6 convex parts, z-up; URDF mass 1 kg"),
    "duck": NamedObject("duck_vhacd.urdf", rpy=(_HALF_PI, 0.0, 0.0), note="duck_vhacd.obj is y-up: stood upright"),
    "teddy": NamedObject("teddy_vhacd.urdf", rpy=(_HALF_PI, 0.0, 0.0), note="teddy2_VHACD_CHs.obj is y-up: stood upright"),
    "bunny": NamedObject("bunny.obj", scale=0.1, note="bare mesh in decimetres; CoACD; mass from density"),
    "torus": NamedObject(
        "torus/torus_textured.obj", scale=0.06, rpy=(_HALF_PI, 0.0, 0.0), note="bare 1.5 m mesh scaled to a 9 cm ring, lying flat; CoACD"
    ),
    "soccerball": NamedObject("soccerball.urdf", scale=0.12, mass=0.1, note="URDF: 1 m sphere of 10 kg; scaled to a 12 cm ball of 0.1 kg"),
    "lego": NamedObject("lego/lego.urdf", note="collision box 3.2 x 2.3 x 3.2 cm"),
    "jenga": NamedObject("jenga/jenga.urdf", note="collision box 15 x 5 x 3 cm"),
    "cube": NamedObject("cube_small.urdf", note="collision box 5 cm"),
    "sphere": NamedObject("sphere_small.urdf", note="collision sphere r = 3 cm"),
    "domino": NamedObject("domino/domino.urdf", note="collision box 0.6 x 2.5 x 5.1 cm, standing"),
    "block": NamedObject("block.urdf", note="collision box 10 x 1.8 x 1.8 cm"),
    "toy_cube": NamedObject("toys/cube.obj", note="shape-sorter piece; CoACD; mass from density"),
    "toy_cylinder": NamedObject("toys/cylinder.obj", note="shape-sorter piece; CoACD; mass from density"),
    "toy_prism": NamedObject("toys/prism.obj", note="shape-sorter piece; CoACD; mass from density"),
}


@dataclass(frozen=True)
class CoacdSettings:
    """CoACD parameters for meshes that are not already decomposed (part of the cache key)."""

    threshold: float = 0.05  # concavity threshold (unitless, fraction of the bounding-box diagonal)
    max_convex_hull: int = 16  # upper bound on pieces (-1: unbounded)
    preprocess_resolution: int = 50  # manifold preprocessing voxel resolution
    max_ch_vertex: int = 128  # vertices per piece
    seed: int = 0  # CoACD's random seed


@dataclass(frozen=True)
class ObjectPart:
    """One convex collision piece, in the object frame (metres).

    ``kind`` is ``"mesh"`` (``mesh`` is the convex hull) or a primitive MuJoCo collides exactly:
    ``"box"`` (``size`` = half extents), ``"sphere"`` (``size[0]`` = radius) or ``"cylinder"``
    (``size`` = radius, half length along the part's z). ``mesh`` always holds a convex triangle
    mesh of the piece in the object frame, for sampling, widths and volumes.
    """

    kind: str
    mesh: trimesh.Trimesh  # convex, object frame
    size: tuple[float, ...] = ()  # primitive size (m), see above
    pose: tuple[float, ...] = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)  # primitive frame in the object frame (x y z qw qx qy qz)
    density: float = 1.0  # relative density: the object's mass is split by volume × density

    def scaled(self, s: float) -> "ObjectPart":
        m = self.mesh.copy()
        m.apply_scale(s)
        pose = (self.pose[0] * s, self.pose[1] * s, self.pose[2] * s, *self.pose[3:])
        return ObjectPart(self.kind, m, tuple(v * s for v in self.size), pose, self.density)

    def transformed(self, T: np.ndarray) -> "ObjectPart":
        """The part moved by the rigid 4x4 transform ``T``."""
        m = self.mesh.copy()
        m.apply_transform(T)
        P = T @ tf.pose_to_matrix(np.asarray(self.pose, dtype=np.float64))
        return ObjectPart(self.kind, m, self.size, tuple(_matrix_to_pose(P)), self.density)


@dataclass(frozen=True)
class SimObject:
    """An object ready for the simulator: convex pieces in its (drop-orientation) frame.

    The object frame is the source mesh's frame, rotated by the entry's drop orientation and scaled
    by ``scale`` (on top of ``base_scale``). z is up when the object is dropped.
    """

    name: str  # library name ("mug", "random_urdfs/123") or the user's path
    split: str  # "train" | "val" | "test" | "user"
    source: str  # file the geometry came from
    parts: tuple[ObjectPart, ...]  # convex pieces, object frame
    mass: float  # kg
    mass_source: str  # "urdf" | "density" | "library"
    scale: float = 1.0  # rescaling applied on top of the library size (unitless)
    base_scale: float = 1.0  # the library size relative to the source file (URDF scale × library scale)
    decomposition: str = "groups"  # "groups" (pre-decomposed), "convex", "coacd", "primitive" or a "+"-joined mix
    min_width: float = 0.0  # narrowest horizontal width at this scale, m
    info: dict = field(default_factory=dict, compare=False)  # extra facts (rescaling, notes)

    @property
    def vertices(self) -> np.ndarray:
        """All hull vertices ``(V, 3)`` in the object frame."""
        return np.concatenate([np.asarray(p.mesh.vertices) for p in self.parts])

    @property
    def bounds(self) -> np.ndarray:
        """``(2, 3)`` axis-aligned bounds in the object frame."""
        v = self.vertices
        return np.stack([v.min(0), v.max(0)])

    @property
    def extents(self) -> np.ndarray:
        b = self.bounds
        return b[1] - b[0]

    @property
    def volume(self) -> float:
        """Sum of the pieces' volumes, m³ (pieces of a decomposition may overlap slightly)."""
        return float(sum(p.mesh.volume for p in self.parts))

    def rescaled(self, s: float) -> "SimObject":
        """The same object scaled uniformly by ``s`` (mass unchanged)."""
        if s == 1.0:
            return self
        if not (0.0 < s <= 100.0):
            raise ObjectError(f"object scale must be in (0, 100], got {s}")
        return replace(
            self,
            parts=tuple(p.scaled(s) for p in self.parts),
            scale=self.scale * s,
            min_width=self.min_width * s,
        )

    @property
    def category(self) -> str:
        """The household category, the library kind (``random``, ``named``) or ``user``."""
        return str(self.info.get("category", "user"))

    def summary(self) -> dict:
        ext = self.extents
        return {
            "name": self.name,
            "split": self.split,
            "category": self.category,
            "parts": len(self.parts),
            "size_m": [round(float(v), 4) for v in ext],
            "min_width_m": round(float(self.min_width), 4),
            "mass_kg": round(float(self.mass), 4),
            "mass_source": self.mass_source,
            "scale": self.scale,
            "decomposition": self.decomposition,
        }


# ---------------------------------------------------------------------------------------------
# names and splits


def _data_root() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath())


def _random_name(i: int) -> str:
    return f"{RANDOM_PREFIX}{i:03d}" if 0 <= i <= 999 else f"{RANDOM_PREFIX}{i}"


def list_objects(split: str | None = None) -> list[str]:
    """Library names of a split (``train``, ``val``, ``test``, ``household-train``,
    ``household-val``, ``household-test``) or of all of them (None)."""
    if split is None:
        return [_random_name(i) for i in range(1000)] + sorted(NAMED_OBJECTS) + household.household_names()
    if split in household.HOUSEHOLD_SPLITS:
        return household.household_names(split)
    if split not in SPLITS:
        raise ObjectError(f"unknown split {split!r}; use {', '.join(ALL_SPLITS)}")
    lo, hi = SPLITS[split]
    names = [_random_name(i) for i in range(lo, hi)]
    if split == "test":
        names += sorted(NAMED_OBJECTS)
    return names


def _random_index(name: str) -> int | None:
    m = re.fullmatch(r"random_urdfs/(\d+)", name)
    return int(m.group(1)) if m else None


def object_split(name: str) -> str:
    """The split an object belongs to (``user`` for a path outside the library)."""
    i = _random_index(name)
    if i is not None:
        for split, (lo, hi) in SPLITS.items():
            if lo <= i < hi:
                return split
    if name in NAMED_OBJECTS:
        return "test"
    hh = household.parse_household_name(name)
    if hh is not None:
        return household.household_split(hh[1])
    return "user"


def _canonical(name: str) -> str:
    i = _random_index(name)
    return _random_name(i) if i is not None else name


def resolve_objects(spec: str | Iterable[str]) -> list[str]:
    """Object names from a split name or a comma-separated list of names and paths.

    ``"test"``, ``"val"``, ``"train"``, ``"household-val"`` (…), ``"all"``, or e.g.
    ``"mug,duck,random_urdfs/123,household/bowl_03,./my.obj"``; a folder stands for the object
    files in it and a glob pattern for those it matches (``"scans/*/model.obj"``,
    :func:`_object_files`). Unknown names raise :class:`ObjectError`; the order is kept and duplicates are dropped.
    """
    items = [s.strip() for s in (spec.split(",") if isinstance(spec, str) else spec)]
    items = [s for s in items if s]
    if not items:
        raise ObjectError("no objects given; use a split (train, val, test, household-val, ...) or names like mug,random_urdfs/123")
    out: list[str] = []
    for s in items:
        if s in ALL_SPLITS:
            names = list_objects(s)
        elif s == "all":
            names = list_objects(None)
        elif s not in NAMED_OBJECTS and (Path(s).expanduser().is_dir() or any(ch in s for ch in "*?[")):
            names = _object_files(s)
        else:
            c = _canonical(s)
            i = _random_index(c)
            if i is not None:
                if not 0 <= i <= 999:
                    raise ObjectError(f"unknown object {s!r}: random_urdfs go from 000 to 999")
            elif c.startswith(household.HOUSEHOLD_PREFIX):
                if household.parse_household_name(c) is None:
                    household.build_household(c)  # raises the one-line error naming the valid form
            elif c not in NAMED_OBJECTS:
                p = Path(c).expanduser()
                if p.suffix.lower() not in (".urdf",) + MESH_SUFFIXES:
                    raise ObjectError(
                        f"unknown object {s!r}; use a split ({', '.join(ALL_SPLITS)}), random_urdfs/NNN, household/<category>_NN, "
                        f"one of {', '.join(sorted(NAMED_OBJECTS))}, a .urdf/.obj/.stl/.ply/.off/.glb/.gltf path, a folder of them or a glob pattern"
                    )
                if not p.is_file():
                    raise ObjectError(f"object file not found: {p}")
            names = [c]
        for n in names:
            if n not in out:
                out.append(n)
    return out


def _object_files(spec: str) -> list[str]:
    """The object files a folder or a glob pattern names, sorted: a folder's own ``.urdf`` files
    when it has any (their meshes usually lie beside them), else its mesh files (not its
    subfolders'); a pattern's matches (``**`` reaches into subfolders) with an object suffix."""
    suffixes = (".urdf",) + MESH_SUFFIXES
    p = Path(spec).expanduser()
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in suffixes)
        urdfs = [f for f in files if f.suffix.lower() == ".urdf"]
        files = urdfs or files
        what = f"folder {spec}"
    else:
        import glob

        files = sorted(Path(f) for f in glob.glob(str(p), recursive=True) if Path(f).is_file() and Path(f).suffix.lower() in suffixes)
        what = f"pattern {spec!r}"
    if not files:
        raise ObjectError(f"{what} holds no object file (.urdf, {', '.join(MESH_SUFFIXES)})")
    return [str(f) for f in files]


# ---------------------------------------------------------------------------------------------
# small pose helpers (numpy, wxyz)


def _rpy_to_matrix(rpy) -> np.ndarray:
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx  # URDF convention: fixed axes x, then y, then z


def _matrix_to_pose(T: np.ndarray) -> np.ndarray:
    q = trimesh.transformations.quaternion_from_matrix(T)  # wxyz
    if q[0] < 0:
        q = -q
    return np.concatenate([T[:3, 3], q])


# ---------------------------------------------------------------------------------------------
# mesh reading


def _first_line(e: BaseException) -> str:
    s = str(e).strip()
    return s.splitlines()[0] if s else type(e).__name__


def _read_obj_groups(path: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """Vertices and triangles of each ``o`` group (or ``g`` group) of a Wavefront OBJ file.

    Groups split at ``o`` lines when there are several, else at ``g`` lines; a file with neither is
    one group. Indices are global in OBJ (1-based, negative = relative), so every group keeps the
    whole vertex list and its faces; unused vertices are dropped per group.
    """
    try:
        text = path.read_text(errors="strict")
    except UnicodeDecodeError:
        raise ObjectError(f"object mesh {path} is not a text OBJ file") from None
    except OSError as e:
        raise ObjectError(f"cannot read object mesh {path}: {_first_line(e)}") from None
    lines = text.splitlines()
    n_o = sum(1 for ln in lines if ln.startswith("o "))
    n_g = sum(1 for ln in lines if ln.startswith("g "))
    split_tag = "o " if n_o >= 2 else ("g " if n_g >= 2 else None)
    verts: list[list[float]] = []
    groups: list[list[list[int]]] = [[]]
    try:
        for ln in lines:
            if ln.startswith("v "):
                verts.append([float(x) for x in ln.split()[1:4]])
            elif ln.startswith("f "):
                idx = []
                for tok in ln.split()[1:]:
                    k = int(tok.split("/")[0])
                    idx.append(k - 1 if k > 0 else len(verts) + k)
                for a in range(1, len(idx) - 1):  # fan-triangulate polygons
                    groups[-1].append([idx[0], idx[a], idx[a + 1]])
            elif split_tag and ln.startswith(split_tag) and groups[-1]:
                groups.append([])
    except (ValueError, IndexError):
        raise ObjectError(f"object mesh {path} is malformed (cannot parse a 'v' or 'f' line)") from None
    V = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    if len(V) and not np.isfinite(V).all():
        bad = int((~np.isfinite(V).all(axis=1)).sum())
        raise ObjectError(f"object mesh {path} is broken: {bad} of {len(V)} vertices are NaN or infinite")
    out = []
    for g in groups:
        if not g:
            continue
        F = np.asarray(g, dtype=np.int64)
        if F.min() < 0 or F.max() >= len(V):
            raise ObjectError(f"object mesh {path} is malformed (face index out of range)")
        used, inv = np.unique(F.reshape(-1), return_inverse=True)
        out.append((V[used], inv.reshape(-1, 3)))
    if not out:
        raise ObjectError(f"object mesh {path} has no usable geometry ({len(V)} vertices, no faces)")
    return out


def _read_mesh_groups(path: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    if not path.is_file():
        raise ObjectError(f"object mesh file not found: {path}")
    if path.stat().st_size == 0:
        raise ObjectError(f"object mesh {path} is empty (0 bytes)")
    if path.suffix.lower() == ".obj":
        return _read_obj_groups(path)
    try:
        m = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for bad files
        raise ObjectError(f"cannot read object mesh {path}: {_first_line(e)}") from None
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0 or not np.isfinite(m.vertices).all():
        raise ObjectError(f"object mesh {path} has no usable geometry (no triangles)")
    v = np.asarray(m.vertices, dtype=np.float64)
    if path.suffix.lower() in GLTF_SUFFIXES:
        v = np.c_[v[:, 0], -v[:, 2], v[:, 1]]  # y-up to z-up: R_x(+90°)
    return [(v, np.asarray(m.faces, dtype=np.int64))]


def _hull(verts: np.ndarray) -> trimesh.Trimesh | None:
    """Convex hull of a point set, or None when it is degenerate (flat, a line, too few points)."""
    if len(verts) < 4:
        return None
    ext = verts.max(0) - verts.min(0)
    if ext.min() <= 1e-9 * max(ext.max(), 1e-12):
        return None
    try:
        h = trimesh.convex.convex_hull(verts)
    except Exception:
        return None
    if h.volume <= 0 or len(h.faces) < 4:
        return None
    return h


def _clean(verts: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    """Merged duplicate vertices and faces (exported meshes often repeat them)."""
    m = trimesh.Trimesh(verts, faces, process=True)
    m.update_faces(m.unique_faces())
    m.remove_unreferenced_vertices()
    return m


def _is_convex(verts: np.ndarray, faces: np.ndarray, hull: trimesh.Trimesh, tol: float = 0.03, depth_tol: float = 0.005) -> bool:
    """Whether a mesh is (nearly) its own convex hull: a closed one fills at least ``1 − tol`` of
    the hull's volume; no point of an open one lies deeper inside the hull than ``depth_tol`` of
    its diagonal."""
    m = _clean(verts, faces)
    if m.is_watertight and m.volume > 0:
        return m.volume >= (1.0 - tol) * hull.volume
    # An open or messy surface: convex when all of it (vertices and points sampled on its faces)
    # lies on the hull's boundary; a concavity puts some of the surface inside the hull.
    n = np.asarray(hull.face_normals)
    d = np.einsum("ij,ij->i", n, np.asarray(hull.triangles_center))
    pts = np.asarray(m.vertices)
    if len(m.faces):
        pts = np.concatenate([pts, np.asarray(trimesh.sample.sample_surface(m, 1000, seed=0)[0])])
    depth = -(pts @ n.T - d).max(axis=1)  # distance inside the hull, >= 0
    diag = float(np.linalg.norm(hull.extents))
    return bool(depth.max() <= depth_tol * diag)


def _coacd_parts(
    path: Path, verts: np.ndarray, faces: np.ndarray, scale: np.ndarray, settings: CoacdSettings, group: int | None = None
) -> list[ObjectPart]:
    """CoACD pieces of a mesh file (or of its group ``group``), cached on disk by file hash, group
    and settings, then scaled per axis. CoACD runs on the file's own geometry so that one cache
    entry serves every scale; scaling the pieces afterwards keeps them convex."""
    source, stem = path.read_bytes(), path.stem
    if group is not None:
        source, stem = source + f"\ngroup {group}".encode(), f"{stem}-g{group}"
    clean = _clean(verts, faces)
    S = np.diag([*scale, 1.0])
    pieces = []
    for p in coacd_pieces(source, stem, np.asarray(clean.vertices), np.asarray(clean.faces), settings, where=str(path)):
        q = p.copy()
        q.apply_transform(S)
        pieces.append(ObjectPart("mesh", q))
    return pieces


def coacd_pieces(
    source: bytes, stem: str, verts: np.ndarray, faces: np.ndarray, settings: CoacdSettings, where: str = ""
) -> list[trimesh.Trimesh]:
    """CoACD pieces of a mesh, cached under ``cache_dir()/objects`` by a hash of ``source`` (the
    bytes that define the mesh: a file's contents, a generated mesh's vertices and faces) and the
    settings."""
    path = where or stem
    h = hashlib.sha256(source)
    h.update(json.dumps(settings.__dict__, sort_keys=True).encode())
    key = h.hexdigest()[:16]
    cpath = cache_dir() / "objects" / f"{stem}-{key}.npz"
    if cpath.is_file():
        try:
            with np.load(cpath) as z:
                n = int(z["n"])
                return [trimesh.Trimesh(z[f"v{i}"], z[f"f{i}"], process=False) for i in range(n)]
        except (OSError, KeyError, ValueError):
            pass  # a corrupt cache entry is rebuilt
    import coacd

    coacd.set_log_level("error")
    try:
        result = coacd.run_coacd(
            coacd.Mesh(np.asarray(verts, dtype=np.float64), np.asarray(faces, dtype=np.int32)),
            threshold=settings.threshold,
            max_convex_hull=settings.max_convex_hull,
            preprocess_resolution=settings.preprocess_resolution,
            max_ch_vertex=settings.max_ch_vertex,
            seed=settings.seed,
        )
    except Exception as e:
        raise ObjectError(f"convex decomposition (CoACD) of {path} failed: {_first_line(e)}") from None
    parts = []
    for v, _faces in result:
        hull = _hull(np.asarray(v, dtype=np.float64))
        if hull is not None:
            parts.append(hull)
    if not parts:
        raise ObjectError(f"convex decomposition (CoACD) of {path} returned no usable pieces")
    arrays = {"n": np.array(len(parts))}
    for i, p in enumerate(parts):
        arrays[f"v{i}"] = np.asarray(p.vertices)
        arrays[f"f{i}"] = np.asarray(p.faces)
    try:
        cpath.parent.mkdir(parents=True, exist_ok=True)
        tmp = cpath.with_suffix(f".tmp{os.getpid()}.npz")
        np.savez_compressed(tmp, **arrays)
        os.replace(tmp, cpath)
    except OSError:
        pass  # a read-only cache is not an error
    return parts


# A group of a multi-group mesh is used as its hull unless it is clearly concave: pybullet's
# pieces are nearly convex (mug_col.obj's handle pieces fill 75-91 % of their hulls), a bowl or a
# cup body exported as one group fills a third or less.
GROUP_CONCAVITY = 0.3  # hull when the closed group fills at least 70 % of its hull's volume
GROUP_DEPTH = 0.1  # or, when open, when no part of it lies deeper inside than 10 % of the diagonal


def _mesh_parts(path: Path, scale: np.ndarray, settings: CoacdSettings) -> tuple[list[ObjectPart], str]:
    """Convex pieces of a mesh file (source frame, scaled per axis)."""
    groups = _read_mesh_groups(path)
    if len(groups) >= 2:
        # Several groups are taken as a decomposition (pybullet's objects are written that way);
        # a group that is not convex (a scan exported in parts, a bowl as one of them) is
        # decomposed itself rather than filled in by its hull.
        parts, decomposed = [], False
        for i, (v, f) in enumerate(groups):
            h = _hull(v * scale)
            if h is None:
                continue
            if _is_convex(v * scale, f, h, tol=GROUP_CONCAVITY, depth_tol=GROUP_DEPTH):
                parts.append(ObjectPart("mesh", h))
                continue
            decomposed = True
            parts += _coacd_parts(path, v, f, scale, settings, group=i)
        if not parts:
            raise ObjectError(f"object mesh {path} has no usable geometry (every group is flat or degenerate)")
        return parts, "groups+coacd" if decomposed else "groups"
    v, f = groups[0]
    h = _hull(v * scale)
    if h is None:
        raise ObjectError(f"object mesh {path} has no usable geometry (flat or degenerate)")
    if _is_convex(v * scale, f, h):
        return [ObjectPart("mesh", h)], "convex"
    return _coacd_parts(path, v, f, scale, settings), "coacd"


# ---------------------------------------------------------------------------------------------
# URDF reading


def _floats(s: str | None, n: int, default: float) -> np.ndarray:
    if s is None:
        return np.full(n, default)
    vals = [float(x) for x in s.split()]
    if len(vals) == 1 and n > 1:
        vals = vals * n
    if len(vals) != n:
        raise ValueError(f"expected {n} numbers, got {s!r}")
    return np.asarray(vals)


def _primitive_part(kind: str, size: tuple[float, ...], T: np.ndarray) -> ObjectPart:
    if kind == "box":
        m = trimesh.creation.box(extents=2 * np.asarray(size))
    elif kind == "sphere":
        m = trimesh.creation.icosphere(subdivisions=3, radius=size[0])
    else:
        m = trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=32)
    m.apply_transform(T)
    return ObjectPart(kind, m, tuple(float(v) for v in size), tuple(_matrix_to_pose(T)))


def _mesh_path(urdf: Path, uri: str) -> Path:
    """The file a URDF's mesh ``filename`` names: a path relative to the URDF, an absolute one,
    ``file://...``, or ``package://PKG/REST``, looked for under the ancestor folder named PKG (a ROS
    package: ``PKG/urdf/x.urdf`` naming ``package://PKG/meshes/x.obj``), else beside the URDF."""
    if uri.startswith("file://"):
        uri = uri[len("file://") :]
    if uri.startswith("package://"):
        pkg, _, rest = uri[len("package://") :].partition("/")
        candidates = [a / rest for a in urdf.resolve().parents if a.name == pkg]
        candidates += [urdf.parent / pkg / rest, urdf.parent / rest]
        return next((c for c in candidates if c.is_file()), candidates[-2])
    return Path(uri) if Path(uri).is_absolute() else urdf.parent / uri


def _urdf_parts(path: Path, settings: CoacdSettings) -> tuple[list[ObjectPart], str, float | None]:
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as e:
        raise ObjectError(f"cannot parse object URDF {path}: {_first_line(e)}") from None
    links = [ln for ln in root.iter("link") if ln.find("collision") is not None]
    if not links:
        raise ObjectError(f"object URDF {path} has no link with collision geometry")
    if len(links) > 1:
        raise ObjectError(f"object URDF {path} has {len(links)} links with collision geometry; only single-link objects are supported")
    link = links[0]
    mass = None
    inertial = link.find("inertial")
    if inertial is not None and inertial.find("mass") is not None:
        try:
            mass = float(inertial.find("mass").get("value"))
        except (TypeError, ValueError):
            mass = None
    parts: list[ObjectPart] = []
    kinds = set()
    try:
        for col in link.findall("collision"):
            origin = col.find("origin")
            T = np.eye(4)
            if origin is not None:
                T[:3, :3] = _rpy_to_matrix(_floats(origin.get("rpy"), 3, 0.0))
                T[:3, 3] = _floats(origin.get("xyz"), 3, 0.0)
            geo = col.find("geometry")
            if geo is None or len(geo) == 0:
                continue
            g = geo[0]
            if g.tag == "mesh":
                scale = _floats(g.get("scale"), 3, 1.0)
                mesh_path = _mesh_path(path, g.get("filename") or "")
                mparts, how = _mesh_parts(mesh_path, scale, settings)
                parts += [p.transformed(T) for p in mparts]
                kinds.add(how)
            elif g.tag == "box":
                parts.append(_primitive_part("box", tuple(_floats(g.get("size"), 3, 0.0) / 2), T))
                kinds.add("primitive")
            elif g.tag == "sphere":
                parts.append(_primitive_part("sphere", (float(g.get("radius")),), T))
                kinds.add("primitive")
            elif g.tag == "cylinder":
                parts.append(_primitive_part("cylinder", (float(g.get("radius")), float(g.get("length")) / 2), T))
                kinds.add("primitive")
    except (TypeError, ValueError) as e:
        raise ObjectError(f"object URDF {path} has a malformed collision element: {_first_line(e)}") from None
    if not parts:
        raise ObjectError(f"object URDF {path} has no usable collision geometry")
    return parts, "+".join(sorted(kinds)), mass


# ---------------------------------------------------------------------------------------------
# loading


def min_horizontal_width(vertices: np.ndarray, steps: int = 180) -> float:
    """Narrowest width of a point set over horizontal directions (projections on the xy plane), m."""
    th = np.linspace(0.0, math.pi, steps, endpoint=False)
    d = np.stack([np.cos(th), np.sin(th)], axis=1)  # (S, 2)
    proj = vertices[:, :2] @ d.T  # (V, S)
    return float((proj.max(0) - proj.min(0)).min())


# Household walls are thin: CoACD without a cap on the number of pieces keeps the cavities open
# (capped at 16, a 16 cm bowl's pieces fill 12 % of its cavity; uncapped, about 1 %: docs/OBJECTS.md).
HOUSEHOLD_COACD = CoacdSettings(threshold=0.05, max_convex_hull=-1, preprocess_resolution=50, max_ch_vertex=64, seed=0)


def _household_object(name: str, settings: CoacdSettings) -> SimObject:
    shape = household.build_household(name)
    parts: list[ObjectPart] = []
    kinds = set()
    for k, s in enumerate(shape.solids):
        if s.kind == "decompose":
            v, f = np.asarray(s.mesh.vertices), np.asarray(s.mesh.faces)
            src = np.ascontiguousarray(v).tobytes() + np.ascontiguousarray(f.astype(np.int64)).tobytes()
            stem = name.replace("/", "__") + f"-{k}"
            for piece in coacd_pieces(src, stem, v, f, settings, where=f"{name} (solid {k})"):
                parts.append(ObjectPart("mesh", piece, density=s.density))
            kinds.add("coacd")
        elif s.kind in ("box", "cylinder"):
            parts.append(ObjectPart(s.kind, s.mesh, s.size, tuple(_matrix_to_pose(s.T)), s.density))
            kinds.add("primitive")
        else:
            parts.append(ObjectPart("mesh", s.mesh, density=s.density))
            kinds.add("convex")
    verts = np.concatenate([np.asarray(p.mesh.vertices) for p in parts])
    cat = household.CATEGORIES[shape.category]
    return SimObject(
        name=name,
        split=shape.split,
        source=f"shapegrasp.data.household (seed {household.HOUSEHOLD_SEED})",
        parts=tuple(parts),
        mass=shape.mass,
        mass_source="library",
        decomposition="+".join(sorted(kinds)),
        min_width=min_horizontal_width(verts),
        info={"category": shape.category, "params": shape.params, "graspable": cat.graspable},
    )


MAX_OBJECT_EXTENT = 2.0  # m: a larger object file is in the wrong units (a tabletop harness)


@lru_cache(maxsize=64)
def _load_cached(name: str, settings: CoacdSettings) -> SimObject:
    if name.startswith(household.HOUSEHOLD_PREFIX):
        return _household_object(name, HOUSEHOLD_COACD if settings == CoacdSettings() else settings)
    split = object_split(name)
    info: dict = {}
    rpy = (0.0, 0.0, 0.0)
    lib_scale = 1.0
    mass_override = None
    i = _random_index(name)
    if i is not None:
        if not 0 <= i <= 999:
            raise ObjectError(f"unknown object {name!r}: random_urdfs go from 000 to 999")
        source = _data_root() / "random_urdfs" / f"{i:03d}" / f"{i:03d}.urdf"
        info["category"] = "random"
    elif name in NAMED_OBJECTS:
        entry = NAMED_OBJECTS[name]
        source = _data_root() / entry.source
        rpy, lib_scale, mass_override = entry.rpy, entry.scale, entry.mass
        info["category"] = "named"
        if entry.note:
            info["note"] = entry.note
    else:
        source = Path(name).expanduser()
    if not source.is_file():
        raise ObjectError(f"object file not found: {source}")
    urdf_mass = None
    if source.suffix.lower() == ".urdf":
        parts, how, urdf_mass = _urdf_parts(source, settings)
        scales = re.findall(r'scale="([^"]+)"', source.read_text(errors="replace"))
        urdf_scale = float(scales[0].split()[0]) if scales else 1.0
    elif source.suffix.lower() in MESH_SUFFIXES:
        parts, how = _mesh_parts(source, np.ones(3), settings)
        urdf_scale = 1.0
    else:
        raise ObjectError(f"unsupported object file {source.name}; use .urdf, .obj, .stl, .ply, .off, .glb or .gltf")
    T = np.eye(4)
    T[:3, :3] = _rpy_to_matrix(rpy)
    parts = [p.transformed(T) for p in parts]
    if lib_scale != 1.0:
        parts = [p.scaled(lib_scale) for p in parts]
    volume = float(sum(p.mesh.volume for p in parts))
    if mass_override is not None:
        mass, mass_source = float(mass_override), "library"
    elif urdf_mass is not None and urdf_mass > 0:
        mass, mass_source = float(urdf_mass), "urdf"
    else:
        mass, mass_source = DEFAULT_DENSITY * volume, "density"
    if not (mass > 0 and math.isfinite(mass)):
        raise ObjectError(f"object {name!r} has no positive mass (volume {volume:.3g} m³)")
    verts = np.concatenate([np.asarray(p.mesh.vertices) for p in parts])
    extent = float((verts.max(axis=0) - verts.min(axis=0)).max())
    if extent > MAX_OBJECT_EXTENT:
        raise ObjectError(
            f"object {source.name} is {extent:.1f} m across: is the mesh in millimetres ({extent / 10:.1f} cm) "
            f'or centimetres ({extent:.1f} cm)? Objects are in metres; scale the mesh (a URDF\'s <mesh scale="0.001 0.001 0.001"/>)'
        )
    return SimObject(
        name=name,
        split=split,
        source=str(source),
        parts=tuple(parts),
        mass=mass,
        mass_source=mass_source,
        scale=1.0,
        base_scale=urdf_scale * lib_scale,
        decomposition=how,
        min_width=min_horizontal_width(verts),
        info=info,
    )


def load_object(name: str, scale: float = 1.0, coacd: CoacdSettings | None = None) -> SimObject:
    """Load a library object or a user file as convex pieces.

    Args:
        name: a library name (``mug``, ``random_urdfs/123``) or a ``.urdf``/``.obj``/``.stl`` path.
        scale: uniform rescaling on top of the library size (see :func:`fit_scale`).
        coacd: decomposition settings for meshes that are not already decomposed.

    Raises:
        ObjectError: unknown name, missing file, or a mesh without usable geometry.
    """
    name = _canonical(str(name))
    if _random_index(name) is None and name not in NAMED_OBJECTS and not name.startswith(household.HOUSEHOLD_PREFIX):
        resolve_objects([name])  # validates the path with a clear message
        name = str(Path(name).expanduser().resolve())
    obj = _load_cached(name, coacd or CoacdSettings())
    return obj.rescaled(scale) if scale != 1.0 else obj


def fit_scale(obj: SimObject, max_opening: float, fraction: float = 0.8) -> tuple[float, bool]:
    """Uniform scale that makes the object fit a gripper, and whether it fits unscaled.

    The object fits when its narrowest horizontal width (drop orientation) is at most
    ``fraction × max_opening``; otherwise the returned scale brings it to exactly that width.
    Objects are never enlarged.

    Returns:
        ``(scale, fits_unscaled)``.
    """
    if max_opening <= 0 or not (0 < fraction <= 1):
        raise ObjectError(f"fit_scale needs max_opening > 0 and 0 < fraction <= 1, got {max_opening}, {fraction}")
    limit = fraction * max_opening
    fits = obj.min_width <= limit
    return (1.0 if fits else limit / obj.min_width), bool(fits)


def make_box(extents: tuple[float, float, float], mass: float = 0.1, name: str = "box") -> SimObject:
    """A box-shaped object (exact box collision) centred on its frame origin; for tests and demos.

    Args:
        extents: full side lengths along x, y, z, m.
        mass: kg.
        name: label of the object.
    """
    ext = np.asarray(extents, dtype=np.float64)
    if ext.shape != (3,) or (ext <= 0).any():
        raise ObjectError(f"box extents must be three positive lengths in metres, got {extents}")
    if not mass > 0:
        raise ObjectError(f"box mass must be positive, got {mass}")
    part = _primitive_part("box", tuple(ext / 2), np.eye(4))
    return SimObject(
        name=name,
        split="user",
        source="make_box",
        parts=(part,),
        mass=float(mass),
        mass_source="library",
        decomposition="primitive",
        min_width=min_horizontal_width(np.asarray(part.mesh.vertices)),
    )
