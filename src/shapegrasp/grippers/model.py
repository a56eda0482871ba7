"""The gripper's MuJoCo model, built from its description.

:func:`hand_spec` returns an :class:`mujoco.MjSpec` holding one body ``gripper`` (the flange frame)
with the hand's links, joints, collision geoms, couplings and actuators below it. The planner
compiles it on its own to read the finger geometry at each preshape; the simulator attaches the
same spec into its scene. Both therefore see the same meshes at the same poses.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import trimesh

from shapegrasp.errors import GripperError
from shapegrasp.grippers.description import GripperDescription, resolve_model_path

__all__ = ["ROOT", "PREFIX", "hand_spec", "hand_model", "GeomPart", "preshape_parts", "joint_qpos"]

ROOT = "gripper"  # name of the flange body in every hand spec
PREFIX = "hand/"  # prefix of every name attached from the source model (joints, geoms, bodies, meshes)
COUPLING_TIMECONST = 0.008  # s, solref time constant of the finger couplings (joint equalities)


def _load_source_spec(path: Path) -> mujoco.MjSpec:
    """Parse a URDF or MJCF file with MuJoCo's own parser."""
    try:
        if path.suffix.lower() == ".urdf":
            text = path.read_text()
            # MuJoCo does not resolve ROS "package://" URIs; meshes of a self-contained URDF sit
            # relative to the file, so strip the scheme and point meshdir at the URDF's folder.
            text = text.replace("package://", "")
            compiler = f'<mujoco><compiler meshdir="{path.parent}" fusestatic="false" discardvisual="true" strippath="false"/></mujoco>'
            text = re.sub(r"</robot>\s*$", compiler + "</robot>", text.strip())
            spec = mujoco.MjSpec.from_string(text)
        else:
            spec = mujoco.MjSpec.from_file(str(path))
    except Exception as e:  # MuJoCo raises ValueError with a multi-line message
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise GripperError(f"cannot load gripper model {path}: {first}") from None
    # Make asset paths absolute so that they survive being attached into another spec.
    meshdir = Path(spec.meshdir or "")
    if not meshdir.is_absolute():
        meshdir = path.parent / meshdir
    for mesh in spec.meshes:
        if mesh.file and not Path(mesh.file).is_absolute():
            mesh.file = str(meshdir / mesh.file)
    return spec


def hand_spec(desc: GripperDescription, actuators: bool = True) -> mujoco.MjSpec:
    """A spec with the hand under body ``gripper`` at the world origin.

    Args:
        desc: the gripper description.
        actuators: add the position actuators of ``desc.actuation`` (the simulator needs them; the
            planner's kinematics does not).
    """
    src_path = resolve_model_path(desc.model, desc.source)
    source = _load_source_spec(src_path)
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
        for j in spec.joints:
            j.damping = j.damping + desc.actuation.damping
    return spec


def hand_model(desc: GripperDescription, actuators: bool = False) -> mujoco.MjModel:
    """Compile the hand spec (gravity off, it is only used for kinematics here)."""
    spec = hand_spec(desc, actuators=actuators)
    try:
        return spec.compile()
    except Exception as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise GripperError(f"gripper {desc.name!r}: MuJoCo cannot compile the hand: {first}") from None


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
            raise GripperError(f"joint {name!r} value {v:.4f} outside its range [{lo:.4f}, {hi:.4f}]")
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


def preshape_parts(model: mujoco.MjModel, qpos: np.ndarray) -> list[GeomPart]:
    """Convex collision parts of the hand, posed by forward kinematics at ``qpos``."""
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    parts = []
    for gid in range(model.ngeom):
        if model.geom_contype[gid] == 0 and model.geom_conaffinity[gid] == 0:
            continue  # visual-only geom
        key, hull = _geom_hull(model, gid)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, data.geom_xmat[gid])
        pose = np.concatenate([data.geom_xpos[gid], quat])
        body = model.body(int(model.geom_bodyid[gid])).name.removeprefix(PREFIX)
        name = model.geom(gid).name.removeprefix(PREFIX) or f"{body}/{gid}"
        parts.append(GeomPart(name=name, body=body, key=key, hull=hull, pose=pose))
    if not parts:
        raise GripperError("gripper model has no collision geoms")
    return parts
