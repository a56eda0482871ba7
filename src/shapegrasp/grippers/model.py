"""The gripper's MuJoCo model, built from its description.

:func:`hand_spec` returns an :class:`mujoco.MjSpec` holding one body ``gripper`` (the flange frame)
with the hand's links, joints, collision geoms, couplings and actuators below it. The planner
compiles it on its own to read the finger geometry at each preshape; the simulator attaches the
same spec into its scene. Both therefore see the same meshes at the same poses.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import trimesh

from shapegrasp.errors import GripperError
from shapegrasp.grippers.description import GripperDescription, resolve_model_path

__all__ = [
    "ROOT",
    "PREFIX",
    "hand_spec",
    "hand_model",
    "GeomPart",
    "preshape_parts",
    "geom_hulls",
    "joint_qpos",
    "SelfContact",
    "self_contacts",
    "preshape_self_contacts",
]

ROOT = "gripper"  # name of the flange body in every hand spec
PREFIX = "hand/"  # prefix of every name attached from the source model (joints, geoms, bodies, meshes)
COUPLING_TIMECONST = 0.008  # s, solref time constant of the finger couplings (joint equalities)


_ASSET_TAGS = ("mesh", "texture", "material", "hfield", "skin")  # MJCF asset kinds, each its own namespace
_TWO_PI = 2.0 * math.pi + 1e-3  # a hinge range beyond this (in the file's units, read as radians) is not radians


def _first_line(e: BaseException) -> str:
    return str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__


def _repeated_assets(root: ET.Element) -> list[tuple[str, str, list[ET.Element]]]:
    """``(kind, name, elements)`` for every asset name an MJCF defines more than once."""
    seen: dict[tuple[str, str], list[ET.Element]] = {}
    for asset in root.iter("asset"):
        for el in asset:
            if el.tag in _ASSET_TAGS and el.get("name"):
                seen.setdefault((el.tag, el.get("name")), []).append(el)
    return [(k, n, els) for (k, n), els in seen.items() if len(els) > 1]


def _parse_mjcf(path: Path, desc: GripperDescription | None) -> mujoco.MjSpec:
    """MuJoCo's parse of an MJCF file, with the description's fixes of known pitfalls applied."""
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError):
        root = None  # MuJoCo's own parser says what is wrong below
    repeated = _repeated_assets(root) if root is not None else []
    if repeated and (desc is None or desc.mjcf_repeated_assets is None):
        kind, name, els = repeated[0]
        files = " and ".join(repr(e.get("file")) for e in els if e.get("file")) or f"{len(els)} definitions"
        who = f"gripper {desc.name!r}: " if desc is not None else ""
        raise GripperError(
            f"{who}{path.name} defines {kind} {name!r} twice ({files}) and MuJoCo refuses a repeated name "
            "(robosuite keeps the first when it merges a hand into a robot); add `mjcf_repeated_assets: first` "
            "to the description to keep the first definition, the one every reference then names"
        )
    try:
        if not repeated:
            return mujoco.MjSpec.from_file(str(path))
        # Keep the first definition of each repeated name; the later ones get a name nothing
        # refers to, so they are dropped with the other unused assets. The text is parsed from a
        # string, so make the paths MuJoCo opens while parsing absolute (meshes are made absolute
        # after the parse, relative to the file's meshdir, as for every model).
        for _, name, els in repeated:
            for k, el in enumerate(els[1:], start=2):
                el.set("name", f"{name}__repeated{k}")
        for inc in root.iter("include"):
            if inc.get("file") and not Path(inc.get("file")).is_absolute():
                inc.set("file", str(path.parent / inc.get("file")))
        return mujoco.MjSpec.from_string(ET.tostring(root, encoding="unicode"))
    except Exception as e:  # MuJoCo raises ValueError with a multi-line message
        raise GripperError(f"cannot load gripper model {path}: {_first_line(e)}") from None


def _check_angles(spec: mujoco.MjSpec, path: Path, desc: GripperDescription) -> None:
    """Refuse hinge ranges whose unit the MJCF gets wrong, saying which `mjcf_angle` fixes it.

    MuJoCo reads MJCF angles as degrees unless the file says ``<compiler angle="radian"/>``, and
    hand files cut out of a robot model (robosuite's grippers) often rely on the robot file for it.
    """
    hinges = {j.name: np.asarray(j.range, dtype=float) for j in spec.joints if j.type == mujoco.mjtJoint.mjJNT_HINGE and j.name}
    ranged = {n: r for n, r in hinges.items() if r[1] > r[0] and _limited(spec, n)}
    if not ranged:
        return
    if spec.compiler.degree:
        if max(np.abs(r).max() for r in ranged.values()) > _TWO_PI:
            return  # degree-sized ranges: the file's default unit is right
        values = [(f"preshape {ps.name!r}", dict(ps.joints)) for ps in desc.preshapes] + [("actuation.closed", dict(desc.actuation.closed))]
        for where, joints in values:
            for jn, v in joints.items():
                r = ranged.get(jn)
                if r is None:
                    continue
                lo, hi = np.radians(r)
                if not (lo - 1e-6 <= v <= hi + 1e-6):
                    raise GripperError(
                        f"gripper {desc.name!r}: joint {jn!r} range [{r[0]:g}, {r[1]:g}] reads as degrees ([{lo:.4f}, {hi:.4f}] rad) "
                        f'because {path.name} has no <compiler angle="radian"/>, so {where} value {v:g} is outside it; '
                        "add `mjcf_angle: radian` to the description"
                    )
    else:
        big = {n: r for n, r in ranged.items() if np.abs(r).max() > _TWO_PI}
        if big:
            jn, r = next(iter(big.items()))
            raise GripperError(
                f"gripper {desc.name!r}: joint {jn!r} range [{r[0]:g}, {r[1]:g}] reads as radians "
                f'(<compiler angle="radian"/> in {path.name}) but looks like degrees; '
                "add `mjcf_angle: degree` to the description if the file's angles are degrees (`mjcf_angle: radian` keeps them)"
            )


def _limited(spec: mujoco.MjSpec, name: str) -> bool:
    """Whether a joint of a parsed spec has its range enforced (explicitly, or ``auto`` with a range)."""
    j = spec.joint(name)
    if j.limited == mujoco.mjtLimited.mjLIMITED_FALSE:
        return False
    if j.limited == mujoco.mjtLimited.mjLIMITED_TRUE:
        return True
    return bool(spec.compiler.autolimits)


def _load_source_spec(path: Path, desc: GripperDescription | None = None) -> mujoco.MjSpec:
    """Parse a URDF or MJCF file with MuJoCo's own parser (and the description's MJCF fixes)."""
    path = path.absolute()
    if path.suffix.lower() == ".urdf":
        try:
            text = path.read_text()
            # MuJoCo does not resolve ROS "package://" URIs; meshes of a self-contained URDF sit
            # relative to the file, so strip the scheme and point meshdir at the URDF's folder.
            text = text.replace("package://", "")
            compiler = f'<mujoco><compiler meshdir="{path.parent}" fusestatic="false" discardvisual="true" strippath="false"/></mujoco>'
            text = re.sub(r"</robot>\s*$", compiler + "</robot>", text.strip())
            spec = mujoco.MjSpec.from_string(text)
        except Exception as e:  # MuJoCo raises ValueError with a multi-line message
            raise GripperError(f"cannot load gripper model {path}: {_first_line(e)}") from None
    else:
        spec = _parse_mjcf(path, desc)
        if desc is not None and desc.mjcf_angle is not None:
            spec.compiler.degree = desc.mjcf_angle == "degree"
        elif desc is not None:
            _check_angles(spec, path, desc)
    # Make asset paths absolute so that they survive being attached into another spec and do not
    # depend on the working directory.
    meshdir = Path(spec.meshdir or "")
    if not meshdir.is_absolute():
        meshdir = path.parent / meshdir
    for mesh in spec.meshes:
        if mesh.file and not Path(mesh.file).is_absolute():
            mesh.file = str(meshdir / mesh.file)
    texdir = Path(spec.texturedir or "")
    if not texdir.is_absolute():
        texdir = path.parent / texdir
    for tex in spec.textures:
        if tex.file and not Path(tex.file).is_absolute():
            tex.file = str(texdir / tex.file)
    return spec


def hand_spec(desc: GripperDescription, actuators: bool = True) -> mujoco.MjSpec:
    """A spec with the hand under body ``gripper`` at the world origin.

    Args:
        desc: the gripper description.
        actuators: add the position actuators of ``desc.actuation`` (the simulator needs them; the
            planner's kinematics does not).
    """
    src_path = resolve_model_path(desc.model, desc.source)
    source = _load_source_spec(src_path, desc)
    try:
        root = source.body(desc.root_body)
    except Exception:
        root = None
    if root is None:
        names = [b.name for b in source.bodies if b.name]
        raise GripperError(f"gripper {desc.name!r}: body {desc.root_body!r} not in {src_path.name} (bodies: {', '.join(names)})")
    spec = mujoco.MjSpec()
    spec.modelname = f"{desc.name}_hand"
    spec.compiler.degree = False
    grip = spec.worldbody.add_body(name=ROOT)
    frame = grip.add_frame()
    hand = frame.attach_body(root, PREFIX, "")
    # Attaching keeps the body's pose relative to its old parent; the description says where the
    # root sits in the gripper frame, so set it explicitly.
    hand.pos = np.asarray(desc.root_pose[:3], dtype=float)
    hand.quat = np.asarray(desc.root_pose[3:], dtype=float)

    # Drop mesh assets of the source model that the hand does not use (an arm's links, say).
    used = {g.meshname for g in spec.geoms if g.type == mujoco.mjtGeom.mjGEOM_MESH}
    for mesh in list(spec.meshes):
        if mesh.name not in used:
            spec.delete(mesh)
    for mesh in spec.meshes:
        if mesh.file and not Path(mesh.file).is_file():
            hint = " (URDF package:// URIs are taken relative to the URDF's folder)" if src_path.suffix.lower() == ".urdf" else ""
            raise GripperError(
                f"gripper {desc.name!r}: mesh {mesh.name.removeprefix(PREFIX)!r} of {src_path.name} not found; tried {mesh.file}{hint}"
            )

    # The description's couplings and actuation replace the model's own actuators, tendons (and
    # the equalities on them) and sensors: a hand cut out of a robot file (robosuite's) brings
    # position servos and soft coupling tendons that would fight the description's.
    for eq in list(spec.equalities):
        if eq.type == mujoco.mjtEq.mjEQ_TENDON:
            spec.delete(eq)
    for el in [*spec.actuators, *spec.sensors, *spec.tendons]:
        spec.delete(el)

    joint_names = {j.name[len(PREFIX) :] for j in spec.joints}
    # URDF mimic joints arrive as joint equalities (attach carries them); add the description's.
    existing = {eq.name1 for eq in spec.equalities if eq.type == mujoco.mjtEq.mjEQ_JOINT}
    for c in desc.couplings:
        for jn in (c.joint, c.follows):
            if jn not in joint_names:
                raise GripperError(f"gripper {desc.name!r}: coupling names unknown joint {jn!r}")
        if PREFIX + c.joint in existing:
            continue
        eq = spec.add_equality()
        eq.type = mujoco.mjtEq.mjEQ_JOINT
        eq.name1, eq.name2 = PREFIX + c.joint, PREFIX + c.follows
        eq.data[:5] = [c.offset, c.ratio, 0.0, 0.0, 0.0]
    # Stiff couplings: MuJoCo's default 20 ms time constant lets a mimic finger drift millimetres
    # under grasp load (measured in docs/SIMULATION.md); 8 ms keeps it under 1 mm.
    for eq in spec.equalities:
        if eq.type == mujoco.mjtEq.mjEQ_JOINT:
            eq.solref = [COUPLING_TIMECONST, 1.0]
    for pj in desc.preshapes:
        for jn in pj.joints:
            if jn not in joint_names:
                raise GripperError(f"gripper {desc.name!r}: preshape {pj.name!r} names unknown joint {jn!r}")
    if actuators:
        for jn in desc.actuation.joints:
            if jn not in joint_names:
                raise GripperError(f"gripper {desc.name!r}: actuation names unknown joint {jn!r}")
            act = spec.add_actuator()
            act.name = f"{PREFIX}act_{jn}"
            act.target = PREFIX + jn
            act.trntype = mujoco.mjtTrn.mjTRN_JOINT
            act.set_to_position(kp=desc.actuation.kp)
            act.forcelimited = True
            act.forcerange = [-desc.actuation.force_limit, desc.actuation.force_limit]
            act.ctrllimited = False
            # The description's force limit is the hand's: a joint-level limit from the model file
            # (a URDF's effort, 20 N on the Panda's finger joint) would otherwise cap it silently.
            joint = spec.joint(PREFIX + jn)
            joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_TRUE
            joint.actfrcrange = [-desc.actuation.force_limit, desc.actuation.force_limit]
        for j in spec.joints:
            j.damping = j.damping + desc.actuation.damping
            j.armature = j.armature + desc.actuation.armature
    return spec


def hand_model(desc: GripperDescription, actuators: bool = False) -> mujoco.MjModel:
    """Compile the hand spec (gravity off, it is only used for kinematics here)."""
    spec = hand_spec(desc, actuators=actuators)
    try:
        return spec.compile()
    except Exception as e:
        raise GripperError(f"gripper {desc.name!r}: MuJoCo cannot compile the hand: {_first_line(e)}") from None


def joint_qpos(model: mujoco.MjModel, desc: GripperDescription, joints: dict[str, float]) -> np.ndarray:
    """Full ``qpos`` of the hand model for the given joint values, couplings applied."""
    qpos = model.qpos0.copy()
    values = dict(joints)
    source_couplings = []
    for i in range(model.neq):
        if model.eq_type[i] == mujoco.mjtEq.mjEQ_JOINT:
            j1 = model.joint(int(model.eq_obj1id[i])).name
            j2 = model.joint(int(model.eq_obj2id[i])).name
            source_couplings.append((j1, j2, model.eq_data[i][0], model.eq_data[i][1]))
    for j1, j2, off, ratio in source_couplings:
        j1, j2 = j1[len(PREFIX) :], j2[len(PREFIX) :]
        if j1 not in values and j2 in values:
            values[j1] = off + ratio * values[j2]
    for name, v in values.items():
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, PREFIX + name)
        if jid < 0:
            raise GripperError(f"unknown joint {name!r}")
        lo, hi = model.jnt_range[jid]
        if model.jnt_limited[jid] and not (lo - 1e-6 <= v <= hi + 1e-6):
            hint = ""
            if model.jnt_type[jid] == mujoco.mjtJoint.mjJNT_HINGE:
                if max(abs(lo), abs(hi)) > _TWO_PI:
                    hint = "; the range looks like degrees read as radians (URDF limits are radians; in an MJCF see `mjcf_angle`)"
                elif max(abs(lo), abs(hi)) < math.radians(_TWO_PI) and math.degrees(lo) - 1e-6 <= v <= math.degrees(hi) + 1e-6:
                    hint = '; the range looks like radians read as degrees (an MJCF without <compiler angle="radian"/>): add `mjcf_angle: radian`'
            raise GripperError(f"joint {name!r} value {v:.4f} outside its range [{lo:.4f}, {hi:.4f}]{hint}")
        qpos[model.jnt_qposadr[jid]] = v
    return qpos


@dataclass(frozen=True)
class GeomPart:
    """One convex collision part of the hand at a preshape.

    Attributes:
        name: geom name (or ``body/index`` when unnamed).
        body: name of the body it belongs to.
        key: identifies the part's shape (mesh name or primitive type and size), for sharing SDFs.
        hull: the part's convex hull in its own geom frame.
        pose: ``T_grip_part`` as (x y z qw qx qy qz).
    """

    name: str
    body: str
    key: str
    hull: trimesh.Trimesh
    pose: np.ndarray


def _geom_hull(model: mujoco.MjModel, gid: int) -> tuple[str, trimesh.Trimesh]:
    gtype = model.geom_type[gid]
    size = model.geom_size[gid]
    T = mujoco.mjtGeom
    if gtype == T.mjGEOM_MESH:
        mid = int(model.geom_dataid[gid])
        a, n = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
        verts = np.asarray(model.mesh_vert[a : a + n], dtype=np.float64)
        key = f"mesh:{model.mesh(mid).name.removeprefix(PREFIX)}"
        # MuJoCo collides a mesh as its convex hull; so do we.
        return key, trimesh.convex.convex_hull(verts)
    if gtype == T.mjGEOM_BOX:
        return f"box:{size[0]:.6f},{size[1]:.6f},{size[2]:.6f}", trimesh.creation.box(extents=2 * size[:3])
    if gtype == T.mjGEOM_SPHERE:
        return f"sphere:{size[0]:.6f}", trimesh.creation.icosphere(subdivisions=3, radius=size[0])
    if gtype == T.mjGEOM_CAPSULE:
        return f"capsule:{size[0]:.6f},{size[1]:.6f}", trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[24, 24])
    if gtype == T.mjGEOM_CYLINDER:
        return f"cylinder:{size[0]:.6f},{size[1]:.6f}", trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=48)
    if gtype == T.mjGEOM_ELLIPSOID:
        m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
        m.apply_scale(size[:3])
        return f"ellipsoid:{size[0]:.6f},{size[1]:.6f},{size[2]:.6f}", m
    raise GripperError(f"unsupported geom type {int(gtype)} in gripper model")


def geom_hulls(model: mujoco.MjModel) -> dict[int, tuple[str, trimesh.Trimesh]]:
    """``geom id -> (shape key, convex hull in the geom's frame)`` of every collision geom."""
    return {gid: _geom_hull(model, gid) for gid in range(model.ngeom) if model.geom_contype[gid] != 0 or model.geom_conaffinity[gid] != 0}


def preshape_parts(model: mujoco.MjModel, qpos: np.ndarray, hulls: dict[int, tuple[str, trimesh.Trimesh]] | None = None) -> list[GeomPart]:
    """Convex collision parts of the hand, posed by forward kinematics at ``qpos``.

    ``hulls`` (from :func:`geom_hulls`) saves recomputing the parts' hulls for every pose.
    """
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    hulls = hulls if hulls is not None else geom_hulls(model)
    parts = []
    for gid, (key, hull) in hulls.items():
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, data.geom_xmat[gid])
        pose = np.concatenate([data.geom_xpos[gid], quat])
        body = model.body(int(model.geom_bodyid[gid])).name.removeprefix(PREFIX)
        name = model.geom(gid).name.removeprefix(PREFIX) or f"{body}/{gid}"
        parts.append(GeomPart(name=name, body=body, key=key, hull=hull, pose=pose))
    if not parts:
        raise GripperError("gripper model has no collision geoms")
    return parts


SELF_CONTACT_DEPTH = 1e-4  # m, parts of the hand overlapping deeper than this count as a self-collision


@dataclass(frozen=True)
class SelfContact:
    """Two bodies of the hand whose collision geoms overlap at a configuration."""

    body1: str
    body2: str
    depth: float  # m, deepest overlap of their geoms (> 0)


def self_contacts(model: mujoco.MjModel, qpos: np.ndarray, min_depth: float = SELF_CONTACT_DEPTH) -> list[SelfContact]:
    """Pairs of the hand's bodies whose collision geoms overlap at ``qpos``, deepest first.

    Counted are the pairs a simulator would push apart by default: bodies that move relative to
    each other and are not parent and child across a joint (a child overlapping its parent at
    their joint is the rule in hand models, and MuJoCo ignores it), nor excluded by the model's
    ``<contact><exclude>``. A linkage whose closing joint the model lacks (the Robotiq 2F-85's
    inner finger against its inner knuckle) shows up here. The grasp simulator ignores every
    contact between the hand's own parts (``shapegrasp.sim.scene``).
    """
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    geoms = [g for g in range(model.ngeom) if model.geom_contype[g] != 0 or model.geom_conaffinity[g] != 0]
    weld = model.body_weldid
    excluded = {int(s) for s in model.exclude_signature}

    def apart(b1: int, b2: int) -> bool:
        w1, w2 = weld[b1], weld[b2]
        if w1 == w2 or weld[model.body_parentid[w1]] == w2 or weld[model.body_parentid[w2]] == w1:
            return False
        return ((min(b1, b2) << 16) + max(b1, b2)) not in excluded

    deepest: dict[tuple[int, int], float] = {}
    for i, g1 in enumerate(geoms):
        for g2 in geoms[i + 1 :]:
            b1, b2 = sorted((int(model.geom_bodyid[g1]), int(model.geom_bodyid[g2])))
            if not apart(b1, b2):
                continue
            dist = mujoco.mj_geomDistance(model, data, g1, g2, 0.0, None)
            if dist < -min_depth:
                deepest[(b1, b2)] = max(deepest.get((b1, b2), 0.0), -dist)
    out = [
        SelfContact(model.body(b1).name.removeprefix(PREFIX), model.body(b2).name.removeprefix(PREFIX), d)
        for (b1, b2), d in deepest.items()
    ]
    return sorted(out, key=lambda c: (-c.depth, c.body1, c.body2))


def preshape_self_contacts(desc: GripperDescription, model: mujoco.MjModel | None = None) -> dict[str, list[SelfContact]]:
    """:func:`self_contacts` of the hand at each of its preshapes, by preshape name."""
    model = model if model is not None else hand_model(desc)
    return {p.name: self_contacts(model, joint_qpos(model, desc, p.joints)) for p in desc.preshapes}
