"""Gripper descriptions: the one source of truth for a hand's geometry, kinematics and preshapes.

A description points at a URDF or MJCF model (links, joints, meshes), names the body of that model
that is the hand's root, says where that body sits in the gripper frame, and lists preshapes (finger
joint values) and how the fingers are actuated. Everything else — the planner's point clouds and
signed distance fields, and the simulator's MuJoCo model — is derived from it (see
:mod:`shapegrasp.grippers.model`), so the two cannot drift apart.

Gripper frame (SPEC): origin at the wrist flange, +z is the approach direction (palm towards the
object), +y is the closing direction of a parallel gripper.

The file format (YAML or TOML) is documented with a worked example in ``docs/GRIPPERS.md``.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import math
import tomllib
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from shapegrasp.errors import GripperError, InputFileError

__all__ = [
    "Coupling",
    "PreshapeSpec",
    "Actuation",
    "GripperDescription",
    "load_description",
    "builtin_names",
    "resolve_model_path",
    "builtin_available",
    "package_dir",
]

BUILTIN = ("franka", "kg3", "barrett", "robotiq85", "robotiq140")
# Built-in grippers whose model lives in an optional package (nothing of it is vendored here).
OPTIONAL_BUILTIN = {"robotiq85": "robosuite", "robotiq140": "robosuite"}

MJCF_ANGLES = ("radian", "degree")  # values of `mjcf_angle`
MJCF_REPEATED = ("first",)  # values of `mjcf_repeated_assets`

# Packages whose files a description's `model` may name as "<prefix>:<path inside the package>",
# with how to install each. They are located without being imported (robosuite's import needs
# heavy dependencies that its assets do not).
MODEL_PACKAGES = {
    "pybullet_data": "pip install pybullet",
    "dm_control": "pip install dm_control",
    "robosuite": "pip install robosuite==1.5.2 --no-deps (or pip install 'shapegrasp[robosuite]'; only its asset files are used)",
}


@dataclass(frozen=True)
class Coupling:
    """A joint that follows another: ``q[joint] = ratio * q[follows] + offset``."""

    joint: str  # name of the dependent joint
    follows: str  # name of the joint it follows
    ratio: float = 1.0  # multiplier (unitless, or m/rad across joint types)
    offset: float = 0.0  # constant added (rad or m)


@dataclass(frozen=True)
class PreshapeSpec:
    """One fixed finger configuration the planner matches against the object."""

    name: str  # short label, e.g. "open80"
    joints: dict[str, float]  # joint name -> value (rad for hinges, m for slides)
    grasp_center: tuple[float, float, float] | None = None  # overrides the gripper's, gripper frame, m


@dataclass(frozen=True)
class Actuation:
    """How the simulator closes the hand.

    Every joint in ``joints`` gets a position actuator with stiffness ``kp`` and at most
    ``force_limit``. Closing drives it to its ``closed`` target; a driven joint without a
    ``closed`` entry (a Barrett spread, say) holds its preshape value. Coupled joints follow
    through equality constraints.
    """

    joints: tuple[str, ...]  # driven joints
    closed: dict[str, float]  # joint targets when fully closed (rad or m); absent: hold the preshape
    kp: float = 200.0  # position gain (N/m or N·m/rad)
    force_limit: float = 40.0  # actuator force bound (N or N·m)
    damping: float = 0.0  # extra joint damping added in simulation (N·s/m or N·m·s/rad)
    armature: float = 0.0  # extra joint armature (rotor inertia) in simulation (kg or kg·m²): stiffens the couplings of light linkages


@dataclass(frozen=True)
class GripperDescription:
    """Everything needed to build a gripper.

    Attributes are plain data so that a description hashes to a stable cache key and can be written
    back to YAML unchanged.
    """

    name: str  # identifier, e.g. "franka"
    model: str  # URDF or MJCF path, relative to the description; "pybullet_data:", "dm_control:", "robosuite:", "shapegrasp:" prefixes
    root_body: str  # body of the model that is the hand's root
    preshapes: tuple[PreshapeSpec, ...]  # at least one
    actuation: Actuation
    root_pose: tuple[float, ...] = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)  # root body in gripper frame (x y z qw qx qy qz)
    grasp_center: tuple[float, float, float] = (0.0, 0.0, 0.1)  # point inside the grasp region, gripper frame, m
    couplings: tuple[Coupling, ...] = ()  # joints that follow other joints
    inner_cos: float = 0.5  # inner surface: cos of the largest angle between normal and direction to grasp centre
    inner_max_distance: float = 0.12  # inner surface: farthest point from the grasp centre, m
    surface_voxel: float = 0.005  # voxel for the inner-surface cloud S, m (Table 4.1)
    full_voxel: float = 0.006  # voxel for the full-surface cloud G, m
    sdf_voxel: float = 0.0025  # SDF grid cell, m
    sdf_margin: float = 0.02  # SDF grid margin around the hand, m
    max_opening: float | None = None  # largest object width the hand can enclose, m (None: derived)
    friction: float = 1.0  # sliding friction coefficient of the finger pads in simulation
    ranking: dict[str, float] = field(
        default_factory=dict
    )  # the planners' ranking weights fitted for this hand (w_* of RankingConfig); none: the reference weights
    particles: dict[str, int] = field(
        default_factory=dict
    )  # initial poses per preshape for a planner method whose config leaves init.per_preshape to the gripper (as-icp: 50)
    planner: dict[str, dict[str, Any]] = field(
        default_factory=dict
    )  # planner options for this hand by method (hybrid: {max_step: 0.02}), under what a planner config sets
    # safetensors file(s) of the learned hold predictors that order the best few grasps (planners.hold; one per kind of cloud)
    hold_model: tuple[str, ...] = ()
    mjcf_angle: str | None = None  # "radian" | "degree": overrides the MJCF's <compiler angle> (MuJoCo's default is degree)
    mjcf_repeated_assets: str | None = None  # "first": an asset name the MJCF defines twice keeps its first definition
    source: str | None = field(default=None, compare=False)  # file the description came from

    def __post_init__(self) -> None:
        if not self.preshapes:
            raise GripperError(f"gripper {self.name!r}: at least one preshape is required")
        if len(self.root_pose) != 7:
            raise GripperError(f"gripper {self.name!r}: root_pose must have 7 numbers (x y z qw qx qy qz)")
        q = self.root_pose[3:]
        if abs(math.sqrt(sum(v * v for v in q)) - 1.0) > 1e-3:
            raise GripperError(f"gripper {self.name!r}: root_pose quaternion must be unit length (wxyz)")
        names = [p.name for p in self.preshapes]
        if len(set(names)) != len(names):
            raise GripperError(f"gripper {self.name!r}: preshape names must be unique")
        for val, what in ((self.surface_voxel, "surface_voxel"), (self.full_voxel, "full_voxel"), (self.sdf_voxel, "sdf_voxel")):
            if not (1e-4 <= val <= 0.05):
                raise GripperError(f"gripper {self.name!r}: {what} must be between 0.1 mm and 5 cm (metres)")
        if self.mjcf_angle is not None and self.mjcf_angle not in MJCF_ANGLES:
            raise GripperError(f"gripper {self.name!r}: mjcf_angle must be radian or degree, got {self.mjcf_angle!r}")
        if self.mjcf_repeated_assets is not None and self.mjcf_repeated_assets not in MJCF_REPEATED:
            raise GripperError(f"gripper {self.name!r}: mjcf_repeated_assets must be 'first', got {self.mjcf_repeated_assets!r}")

    # -- serialisation -------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("source")
        for key in ("mjcf_angle", "mjcf_repeated_assets", "hold_model"):  # absent when unset: older descriptions hash as before
            if d[key] is None or d[key] == ():
                d.pop(key)
        if d["actuation"]["armature"] == 0.0:
            d["actuation"].pop("armature")
        d["preshapes"] = [{k: v for k, v in asdict(p).items() if v is not None} for p in self.preshapes]
        return d

    def cache_key(self) -> str:
        """Hash of the description and the bytes of every file it refers to."""
        d = self.to_dict()
        d.pop("ranking", None)  # ranking weights change no derived data
        d.pop("particles", None)  # nor do the planners' particle counts
        d.pop("planner", None)  # nor their options
        d.pop("hold_model", None)  # nor the hold model that orders their best grasps
        h = hashlib.sha256(json.dumps(d, sort_keys=True).encode())
        model_path = resolve_model_path(self.model, self.source)
        for p in sorted(_referenced_files(model_path)):
            h.update(p.name.encode())
            h.update(hashlib.sha256(p.read_bytes()).digest())
        return h.hexdigest()[:16]


def _referenced_files(model_path: Path) -> set[Path]:
    """The model file and the mesh files it mentions (by a cheap textual scan)."""
    import re

    files = {model_path}
    text = model_path.read_text(errors="replace")
    for m in re.finditer(r'filename="([^"]+)"|file="([^"]+)"', text):
        name = (m.group(1) or m.group(2)).replace("package://", "")
        for base in (model_path.parent, model_path.parent / "meshes_decimated"):
            cand = base / name
            if cand.is_file():
                files.add(cand)
                break
    for inc in re.finditer(r'<include\s+file="([^"]+)"', text):
        cand = model_path.parent / inc.group(1)
        if cand.is_file():
            files.add(cand)
    return files


def package_dir(package: str) -> Path | None:
    """Folder of an installed package, found without importing it; None when it is not installed."""
    try:
        spec = importlib.util.find_spec(package)
    except (ImportError, ValueError):
        return None
    if spec is None:
        return None
    if spec.submodule_search_locations:
        return Path(next(iter(spec.submodule_search_locations)))
    return Path(spec.origin).parent if spec.origin else None


def resolve_model_path(model: str, source: str | None = None) -> Path:
    """Turn a description's ``model`` entry into an existing, absolute file path.

    Prefixes: ``pybullet_data:`` (the pybullet package's data folder), ``dm_control:`` (the
    dm_control package folder), ``robosuite:`` (the robosuite package folder; its assets need
    none of its dependencies), ``shapegrasp:`` (this package's gripper assets). Other paths are
    taken relative to the description file (``source``), whatever the working directory.
    """
    return resolve_asset_path(model, source, (".urdf", ".xml", ".mjcf"), "gripper model", "a URDF (.urdf) or MJCF (.xml) file")


def resolve_asset_path(entry: str, source: str | None, suffixes: tuple[str, ...], what: str, kind: str | None = None) -> Path:
    """A file a description names (its ``model``, its ``hold_model``), as an existing absolute path:
    the prefixes of :func:`resolve_model_path`, else relative to the description file."""
    prefix, _, rest = entry.partition(":")
    if rest and prefix in MODEL_PACKAGES:
        base = package_dir(prefix)
        if base is None:
            raise GripperError(f"{what} {entry!r} needs the {prefix} package, which is not installed: {MODEL_PACKAGES[prefix]}")
        path = base / rest
    elif rest and prefix == "shapegrasp":
        path = Path(str(resources.files("shapegrasp.grippers") / "assets")) / rest
    else:
        path = Path(entry).expanduser()
        if not path.is_absolute():
            base = Path(source).expanduser().absolute().parent if source is not None else Path.cwd()
            path = base / path
    path = path.absolute()
    if not path.is_file():
        where = f" (relative to the description {source})" if source is not None and ":" not in entry else ""
        raise GripperError(f"{what} file not found: {path}{where}")
    if path.suffix.lower() not in suffixes:
        raise GripperError(f"{what} must be {kind or ' or '.join(suffixes)}, got {path.name}")
    return path


def builtin_available(name: str) -> str | None:
    """None when a built-in gripper can be built here, else what to install."""
    package = OPTIONAL_BUILTIN.get(name)
    if package is None or package_dir(package) is not None:
        return None
    return MODEL_PACKAGES[package]


def builtin_names() -> tuple[str, ...]:
    return BUILTIN


def _as_tuple(v, n: int, what: str, name: str) -> tuple[float, ...]:
    try:
        t = tuple(float(x) for x in v)
    except (TypeError, ValueError):
        raise GripperError(f"gripper {name!r}: {what} must be a list of {n} numbers") from None
    if len(t) != n:
        raise GripperError(f"gripper {name!r}: {what} must be a list of {n} numbers")
    return t


def description_from_dict(d: dict[str, Any], source: str | None = None) -> GripperDescription:
    """Build a description from parsed YAML/TOML, with one-line errors for what is wrong."""
    if not isinstance(d, dict):
        raise GripperError("gripper description must be a mapping (YAML/TOML table)")
    name = str(d.get("name", Path(source).stem if source else "gripper"))
    for key in ("model", "root_body", "preshapes", "actuation"):
        if key not in d:
            raise GripperError(f"gripper {name!r}: missing required field {key!r}")
    known = set(GripperDescription.__dataclass_fields__) - {"source"}
    unknown = set(d) - known
    if unknown:
        raise GripperError(f"gripper {name!r}: unknown field(s) {sorted(unknown)}")
    try:
        pres = []
        for i, p in enumerate(d["preshapes"]):
            if not isinstance(p, dict) or "joints" not in p:
                raise GripperError(f"gripper {name!r}: preshape {i} needs a 'joints' mapping")
            gc = p.get("grasp_center")
            pres.append(
                PreshapeSpec(
                    name=str(p.get("name", f"preshape{i}")),
                    joints={str(k): float(v) for k, v in p["joints"].items()},
                    grasp_center=_as_tuple(gc, 3, "grasp_center", name) if gc is not None else None,
                )
            )
        a = d["actuation"]
        if not isinstance(a, dict) or "joints" not in a or "closed" not in a:
            raise GripperError(f"gripper {name!r}: actuation needs 'joints' and 'closed'")
        if not set(a["closed"]) <= set(a["joints"]):
            raise GripperError(f"gripper {name!r}: actuation.closed names joints that are not in actuation.joints")
        act = Actuation(
            joints=tuple(str(j) for j in a["joints"]),
            closed={str(k): float(v) for k, v in a["closed"].items()},
            kp=float(a.get("kp", Actuation.kp)),
            force_limit=float(a.get("force_limit", Actuation.force_limit)),
            damping=float(a.get("damping", Actuation.damping)),
            armature=float(a.get("armature", Actuation.armature)),
        )
        couplings = tuple(
            Coupling(str(c["joint"]), str(c["follows"]), float(c.get("ratio", 1.0)), float(c.get("offset", 0.0)))
            for c in d.get("couplings", ())
        )
        kwargs: dict[str, Any] = {}
        for key in ("inner_cos", "inner_max_distance", "surface_voxel", "full_voxel", "sdf_voxel", "sdf_margin", "friction"):
            if key in d:
                kwargs[key] = float(d[key])
        if d.get("max_opening") is not None:
            kwargs["max_opening"] = float(d["max_opening"])
        if "root_pose" in d:
            kwargs["root_pose"] = _as_tuple(d["root_pose"], 7, "root_pose", name)
        if "grasp_center" in d:
            kwargs["grasp_center"] = _as_tuple(d["grasp_center"], 3, "grasp_center", name)
        for key in ("mjcf_angle", "mjcf_repeated_assets"):
            if d.get(key) is not None:
                kwargs[key] = str(d[key])
        hm = d.get("hold_model")
        if hm is not None:
            hm = (hm,) if isinstance(hm, str) else hm
            if not isinstance(hm, (list, tuple)) or not hm or not all(isinstance(x, str) for x in hm):
                raise GripperError(f"gripper {name!r}: hold_model must be a file or a list of files")
            kwargs["hold_model"] = tuple(hm)
            for entry in hm:  # a file that is not there fails with the description, not mid-plan
                resolve_asset_path(entry, source, (".safetensors",), "hold model")
        if "ranking" in d:
            rk = d["ranking"]
            if not isinstance(rk, dict) or not all(str(k).startswith("w_") for k in rk):
                raise GripperError(f"gripper {name!r}: ranking must map weight names (w_rms, w_top_down, ...) to numbers")
            kwargs["ranking"] = {str(k): float(v) for k, v in rk.items()}  # names are checked by the planners
        if "particles" in d:
            pt = d["particles"]
            if not isinstance(pt, dict) or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in pt.values()):
                raise GripperError(f"gripper {name!r}: particles must map planner methods (as-icp, ...) to positive integers")
            kwargs["particles"] = {str(k): int(v) for k, v in pt.items()}
        if "planner" in d:
            pl = d["planner"]
            if not isinstance(pl, dict) or not all(isinstance(v, dict) for v in pl.values()):
                raise GripperError(f"gripper {name!r}: planner must map planner methods (hybrid, ...) to mappings of their options")
            kwargs["planner"] = {str(k): dict(v) for k, v in pl.items()}  # the options are checked by the planners
        return GripperDescription(
            name=name,
            model=str(d["model"]),
            root_body=str(d["root_body"]),
            preshapes=tuple(pres),
            actuation=act,
            couplings=couplings,
            source=source,
            **kwargs,
        )
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise GripperError(f"gripper {name!r}: malformed description ({e})") from None


def load_description(name_or_path: str | Path) -> GripperDescription:
    """A built-in gripper by name (``franka``, ``kg3``, ``barrett``, ``robotiq85``, ``robotiq140``) or a
    YAML/TOML file. The file's path is made absolute, so that the paths inside it are taken relative
    to it whatever the working directory is later."""
    s = str(name_or_path)
    if s in BUILTIN:
        path = Path(str(resources.files("shapegrasp.grippers") / "assets" / f"{s}.yaml"))
    else:
        path = Path(s).expanduser().absolute()
        if not path.suffix:
            raise GripperError(f"unknown gripper {s!r}; built-in grippers are {', '.join(BUILTIN)}, or give a .yaml/.toml file")
        if not path.is_file():
            raise GripperError(f"gripper description file not found: {path}")
    try:
        text = path.read_text()
        if path.suffix.lower() == ".toml":
            data = tomllib.loads(text)
        elif path.suffix.lower() in (".yaml", ".yml"):
            data = yaml.safe_load(text)
        else:
            raise GripperError(f"gripper description must be .yaml, .yml or .toml, got {path.name}")
    except (yaml.YAMLError, tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise InputFileError(f"cannot parse gripper description {path}: {first}") from None
    return description_from_dict(data, source=str(path))
