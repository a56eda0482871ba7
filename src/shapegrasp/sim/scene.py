"""The MuJoCo grasp scene (SPEC "Simulation harness"): table, object, free-floating hand.

One :class:`Scene` is composed with :class:`mujoco.MjSpec` from

* the gripper's own spec, :func:`shapegrasp.grippers.model.hand_spec` with actuators — the spec the
  planner compiles for its point clouds and SDFs, so both see the same meshes at the same poses.
  Its flange body ``gripper`` gets a free joint, gravity compensation, and a weld to the mocap
  body ``hand_target``: the hand is driven by moving the mocap body, pushes back on contact, and
  keeps its real finger joints and position actuators. Contacts between hand bodies that already
  overlap at a preshape (``Gripper.self_contact_pairs``, e.g. a linkage whose closing pin the
  model lacks) are excluded, so the hand does not fight itself;
* a table plane at z = 0;
* the object as a free body ``object`` of convex geoms (mesh hulls or exact primitives) with its
  library mass;
* for a cluttered table, more objects ("neighbours") as free bodies ``neighbour_1``, ``neighbour_2``,
  ... with geoms ``neighbour_k/j`` (none in a single-object scene, which compiles to exactly the
  model it did before neighbours existed).

The harness frame ("object frame" of the SPEC) is the scene's world frame: z up, table top at
z = 0, the object settled near the origin. :meth:`Scene.settle` drops the object at one of the
yaw orientations and steps until it is at rest; the settled state is cached per yaw so that every
trial starts from the identical state (bit-identical reruns).

**Clutter.** :meth:`Scene.settle_clutter` lays all objects out in an area of the table (a seeded
random yaw and position per object, footprint boxes apart, see :func:`clutter_layout`), drops them
together and steps until every one is at rest (cached per layout). Any object can be the trial's
target (:meth:`Scene.select_target`): :meth:`object_pose`, ``is_object_geom`` and the contact kind
``object`` then refer to it and the kind ``neighbour`` to all the others. :meth:`remove_object`
takes an object off the table (a clearing run's pick), :meth:`settle_in_place` lets the objects
come to rest again after a trial disturbed them.

All MuJoCo model building of the harness happens here; the contact and solver settings are in
:class:`SimConfig` and justified in ``docs/SIMULATION.md``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import mujoco
import numpy as np

from shapegrasp.data.objects import SimObject
from shapegrasp.errors import ConfigError, GripperError
from shapegrasp.geometry import quaternion as quat
from shapegrasp.geometry import transforms as tf
from shapegrasp.grippers.description import GripperDescription
from shapegrasp.grippers.gripper import Gripper
from shapegrasp.grippers.model import PREFIX, ROOT, hand_spec, joint_qpos, preshape_self_contacts

__all__ = [
    "SimConfig",
    "Scene",
    "SettledState",
    "ClutterLayout",
    "clutter_layout",
    "HAND_GROUP",
    "OBJECT_BODY",
    "NEIGHBOUR_BODY",
    "TARGET_BODY",
    "TABLE_GEOM",
    "REMOVED_X",
]

OBJECT_BODY = "object"  # the object's free body
NEIGHBOUR_BODY = "neighbour_{k}"  # free body of the k-th further object of a cluttered table, k = 1, 2, ...
REMOVED_X = 20.0  # m, a removed object k rests at x = REMOVED_X + 2 k on the (infinite) table plane
TARGET_BODY = "hand_target"  # the mocap body the hand is welded to
TABLE_GEOM = "table"
HAND_GROUP = 3  # geom group of the hand (excluded from depth rays)
_ALL_BITS = 0x7FFFFFFF  # contype/conaffinity of table and object: they collide with every hand geom

_INTEGRATORS = {
    "euler": mujoco.mjtIntegrator.mjINT_EULER,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "rk4": mujoco.mjtIntegrator.mjINT_RK4,
}
_CONES = {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}


# Raised whenever the simulated hand or world changes in a way no config records, so that a
# resumable run (eval, compare, clear, datagen) is not continued across it. 2: a hand's actuator
# force limit is its description's, no longer capped by a joint limit of its model file (the
# Panda URDF's 20 N finger effort held the Franka's squeeze to 10 N per finger, not 20-30 N).
HARNESS_VERSION = 2


@dataclass(frozen=True)
class SimConfig:
    """Physics settings of the harness (they decide what "holds" means; see docs/SIMULATION.md)."""

    timestep: float = 0.004  # s, integration step
    integrator: str = "implicitfast"  # euler | implicitfast | implicit | rk4
    cone: str = "elliptic"  # friction cone: elliptic (exact Coulomb) | pyramidal
    impratio: float = 10.0  # friction-to-normal impedance ratio (>1 makes friction stiffer: less creep)
    iterations: int = 50  # constraint solver iterations (Newton)
    ls_iterations: int = 20  # line-search iterations per solver iteration
    tolerance: float = 1e-8  # solver early-exit tolerance
    noslip_iterations: int = 10  # post-solve no-slip iterations: removes soft-friction creep (0: off)
    multiccd: bool = True  # several contact points for flat convex-convex contacts (finger pads)
    finger_friction: float | None = None  # hand sliding friction (unitless); None: the description's `friction`
    finger_torsional: float = 0.005  # hand torsional friction, m (≈ pad contact radius × μ)
    finger_rolling: float = 0.0001  # hand rolling friction, m
    finger_condim: int = 4  # hand contacts: 4 = sliding + torsional friction (resists pivoting in a pinch)
    table_friction: float = 0.6  # table sliding friction (unitless)
    table_torsional: float = 0.002  # table torsional friction, m
    table_condim: int = 3  # object-table contacts: sliding friction only
    contact_solref: tuple[float, float] = (0.008, 1.0)  # contact (time constant s, damping ratio)
    contact_solimp: tuple[float, float, float, float, float] = (
        0.95,
        0.99,
        0.001,
        0.5,
        2.0,
    )  # contact impedance (d0, dwidth, width m, mid, power)
    weld_solref: tuple[float, float] = (0.008, 1.0)  # mocap weld (time constant s, damping ratio)
    weld_solimp: tuple[float, float, float, float, float] = (0.95, 0.99, 0.001, 0.5, 2.0)  # mocap weld impedance
    coupling_solref: tuple[float, float] | None = None  # finger joint couplings (mimic joints); None: the hand model's (8 ms)
    hand_gravcomp: bool = True  # cancel gravity on the hand (an arm would hold it up)
    object_margin: float = 0.0  # collision margin of object geoms, m
    settle_max_time: float = 2.0  # s, longest settling after the drop
    settle_lin_vel: float = 0.003  # m/s, the object is at rest below this speed ...
    settle_ang_vel: float = 0.03  # rad/s, ... and this angular speed ...
    settle_window: float = 0.1  # s, ... for this long
    settle_damped_time: float = 3.0  # s: an object still moving after settle_max_time (a blob that rocks, never at rest on a frictionless roll) settles this much longer under viscous damping (0: off)
    settle_damping: float = 20.0  # 1/s: that damping, per unit of each object's mass (linear) and rotational inertia (angular)
    drop_clearance: float = 0.002  # m, gap between the object's lowest point and the table at the drop
    park_position: tuple[float, float, float] = (0.0, 0.0, 1.5)  # m, where the hand waits (out of view)
    table_half_size: float = 1.0  # m, half side of the table plane (its collisions are infinite)
    max_contacts: int = 2000  # contact buffer size (nconmax)

    def __post_init__(self) -> None:
        if self.integrator not in _INTEGRATORS:
            raise ConfigError(f"SimConfig.integrator must be one of {sorted(_INTEGRATORS)}, got {self.integrator!r}")
        if self.cone not in _CONES:
            raise ConfigError(f"SimConfig.cone must be elliptic or pyramidal, got {self.cone!r}")
        if not (1e-4 <= self.timestep <= 0.02):
            raise ConfigError(f"SimConfig.timestep must be within [0.0001, 0.02] s, got {self.timestep}")
        if self.finger_condim not in (1, 3, 4, 6) or self.table_condim not in (1, 3, 4, 6):
            raise ConfigError("SimConfig condim values must be 1, 3, 4 or 6")
        if not (self.settle_damped_time >= 0 and self.settle_damping >= 0):
            raise ConfigError(
                f"SimConfig.settle_damped_time and settle_damping must be >= 0, got {self.settle_damped_time} and {self.settle_damping}"
            )

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class SettledState:
    """The state of a scene after the object came to rest at one yaw."""

    yaw_deg: float  # drop yaw, deg
    state: np.ndarray  # mjSTATE_INTEGRATION vector
    object_pose: np.ndarray  # (7,) settled T_world_obj
    settle_time: float  # simulated seconds until at rest (or the limit)
    at_rest: bool  # False when the limit was hit first
    stable: bool = True  # False when the settle itself went unstable
    info: dict = field(default_factory=dict)
    poses: np.ndarray | None = None  # (K, 7) T_world_obj of every object (scene order), None: single-object settle
    layout: ClutterLayout | None = None  # the clutter layout the state comes from (settle_clutter, snapshot)


@dataclass(frozen=True)
class ClutterLayout:
    """Where the objects of a cluttered table are dropped (see :func:`clutter_layout`)."""

    seed: int  # layout seed
    area: tuple[float, float]  # m, side lengths (x, y) of the table area
    centre: tuple[float, float]  # m, centre of the area
    yaws: np.ndarray  # (K,) rad, drop yaw per object
    positions: np.ndarray  # (K, 3) drop position of each body frame (the lowest point drop_clearance above the table)
    boxes: np.ndarray  # (K, 5) footprint box of each object in the area: centre x, y (m), half sizes (m), yaw (rad)

    @property
    def key(self) -> tuple:
        return (int(self.seed), *(round(float(v), 6) for v in (*self.area, *self.centre)))


def clutter_layout(
    objects: Sequence[SimObject],
    seed: int,
    area: float | tuple[float, float] = 0.40,
    centre: tuple[float, float] = (0.0, 0.0),
    gap: float = 0.005,
    drop_clearance: float = 0.002,
    tries: int = 50,
) -> ClutterLayout:
    """A seeded random layout of ``objects`` in a rectangle of the table, without overlaps.

    Every object gets a uniform random yaw and a position such that its footprint box (the xy
    bounding box of its vertices in its own frame, turned by its yaw) lies inside the area and at
    least ``gap`` from every other object's (separating-axis test; boxes rather than bounding
    circles, so that a marker or a pitcher with its handle does not claim a disc of its length).
    Rejection sampling, largest object first: 256 candidate positions per object are drawn at
    once and the first free one is taken; when none is free the whole layout is drawn again, up to
    ``tries`` times, and in the second half of the tries each object takes the free candidate
    nearest a corner of the area (tables crowded with large objects pack from the corners).

    Raises:
        ConfigError: when the objects cannot be fitted into the area.
    """
    sx, sy = (float(area), float(area)) if np.isscalar(area) else (float(area[0]), float(area[1]))
    if sx <= 0 or sy <= 0:
        raise ConfigError(f"clutter area must be positive, got {sx} x {sy} m")
    if not objects:
        raise ConfigError("a clutter layout needs at least one object")
    rng = np.random.default_rng(np.random.SeedSequence(int(seed) & 0xFFFFFFFF, spawn_key=(0xC1A7,)))
    K = len(objects)
    mids = np.zeros((K, 3))
    halves = np.zeros((K, 2))  # footprint half sizes along the object's own x, y
    for k, o in enumerate(objects):
        v = np.asarray(o.vertices, dtype=np.float64)
        lo, hi = v[:, :2].min(0), v[:, :2].max(0)
        mids[k, :2] = (lo + hi) / 2.0
        halves[k] = (hi - lo) / 2.0
    half = np.array([sx, sy]) / 2.0
    if np.any(halves.min(axis=1) > half.min()) or np.any(np.linalg.norm(halves, axis=1) > np.linalg.norm(half)):
        k = int(np.argmax(halves.min(axis=1)))
        raise ConfigError(
            f"{objects[k].name!r} ({2 * halves[k, 0] * 100:.1f} x {2 * halves[k, 1] * 100:.1f} cm) does not fit into a "
            f"{sx:.2f} x {sy:.2f} m clutter area"
        )
    order = np.argsort(-halves.prod(axis=1), kind="stable")
    c0 = np.asarray(centre, dtype=np.float64)
    for attempt in range(tries):
        packed = attempt >= tries // 2  # the later tries pack each object into the freest corner
        yaws = rng.uniform(0.0, 2.0 * math.pi, size=K)
        axes = np.stack([np.stack([np.cos(yaws), np.sin(yaws)], 1), np.stack([-np.sin(yaws), np.cos(yaws)], 1)], 1)  # (K, 2, 2)
        reach = np.abs(axes[:, 0]) * halves[:, :1] + np.abs(axes[:, 1]) * halves[:, 1:]  # (K, 2) world-axis half extents
        xy = np.zeros((K, 2))
        ok = True
        for i, k in enumerate(order):
            lim = half - reach[k]
            if np.any(lim < 0):
                ok = False
                break
            cand = c0 + rng.uniform(-lim, lim, size=(256, 2))
            placed = order[:i]
            free = np.ones(len(cand), dtype=bool)
            if len(placed):
                d = cand[:, None, :] - xy[placed][None]  # (256, i, 2)
                sep = np.zeros(d.shape[:2], dtype=bool)
                for ax in np.concatenate([np.broadcast_to(axes[k], (len(placed), 2, 2)), axes[placed]], axis=1).transpose(1, 0, 2):
                    # ax (i, 2): one candidate separating axis per placed pair
                    r_k = halves[k, 0] * np.abs(ax @ axes[k, 0]) + halves[k, 1] * np.abs(ax @ axes[k, 1])  # (i,)
                    r_p = halves[placed, 0] * np.abs(np.einsum("ij,ij->i", ax, axes[placed, 0])) + halves[placed, 1] * np.abs(
                        np.einsum("ij,ij->i", ax, axes[placed, 1])
                    )
                    sep |= np.abs(np.einsum("cij,ij->ci", d, ax)) >= r_k + r_p + gap
                free = sep.all(axis=1)
            if not free.any():
                ok = False
                break
            if packed:  # of the free positions, the one nearest a corner of the area
                corner = (np.abs(cand - c0) - (half - reach[k])).clip(max=0.0)
                xy[k] = cand[int(np.argmin(np.where(free, np.linalg.norm(corner, axis=1), np.inf)))]
            else:
                xy[k] = cand[int(np.argmax(free))]
        if ok:
            break
    else:
        raise ConfigError(
            f"cannot fit {K} objects (footprints {', '.join(f'{2 * h[0] * 100:.0f} x {2 * h[1] * 100:.0f}' for h in halves)} cm) "
            f"into a {sx:.2f} x {sy:.2f} m clutter area; use a larger area or fewer objects"
        )
    positions = np.zeros((K, 3))
    for k, o in enumerate(objects):
        R = quat.to_rotmat(quat.yaw(float(yaws[k])))
        v = np.asarray(o.vertices, dtype=np.float64) @ R.T
        positions[k, :2] = xy[k] - (R @ mids[k])[:2]  # the rotated footprint centre lands on xy[k]
        positions[k, 2] = -v[:, 2].min() + drop_clearance
    return ClutterLayout(
        seed=int(seed),
        area=(sx, sy),
        centre=(float(c0[0]), float(c0[1])),
        yaws=yaws,
        positions=positions,
        boxes=np.concatenate([xy, halves, yaws[:, None]], axis=1),
    )


class Scene:
    """A compiled grasp scene for one or more objects and one gripper.

    Args:
        obj: the object (already rescaled if wanted); object index 0, body ``object``.
        gripper: a :class:`Gripper` or its description.
        config: physics settings.
        neighbours: further objects on the table (a cluttered table), object indices 1, 2, ...,
            bodies ``neighbour_1``, ``neighbour_2``, ...; none: the single-object scene.

    The target object (index 0 unless :meth:`select_target` chose another) is "the object" of the
    harness: :attr:`object`, :meth:`object_pose`, ``object_id``, ``is_object_geom`` and the contact
    kind ``object`` refer to it; the kind ``neighbour`` to every other object.
    """

    def __init__(
        self,
        obj: SimObject,
        gripper: Gripper | GripperDescription,
        config: SimConfig | None = None,
        neighbours: Sequence[SimObject] = (),
    ):
        self.objects: list[SimObject] = [obj, *neighbours]
        self.target = 0
        self.description = gripper.description if isinstance(gripper, Gripper) else gripper
        self.config = config or SimConfig()
        # Bodies of the hand that overlap at a preshape: their contacts are excluded (see _compose).
        if isinstance(gripper, Gripper):
            self.self_overlaps = sorted(gripper.self_contact_pairs())
        else:
            self.self_overlaps = sorted({(c.body1, c.body2) for cs in preshape_self_contacts(self.description).values() for c in cs})
        self.spec = self._compose()
        try:
            self.model = self.spec.compile()
        except Exception as e:
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise GripperError(f"cannot compile the grasp scene for {self.description.name!r} and {obj.name!r}: {first}") from None
        self.data = mujoco.MjData(self.model)
        self._index()
        self._settled: dict[float, SettledState] = {}
        self._clutter: dict[tuple, SettledState] = {}
        self._rest_quat: dict[int, np.ndarray] = {}  # settled orientation per object, from the last clutter layout
        self.layout: ClutterLayout | None = None  # the clutter layout last settled or restored
        self._state_size = mujoco.mj_stateSize(self.model, mujoco.mjtState.mjSTATE_INTEGRATION)

    # -- building -------------------------------------------------------------------------------
    def _compose(self) -> mujoco.MjSpec:
        cfg, desc = self.config, self.description
        spec = hand_spec(desc, actuators=True)
        spec.modelname = f"grasp_{desc.name}"
        o = spec.option
        o.timestep = cfg.timestep
        o.integrator = _INTEGRATORS[cfg.integrator]
        o.cone = _CONES[cfg.cone]
        o.impratio = cfg.impratio
        o.iterations = cfg.iterations
        o.ls_iterations = cfg.ls_iterations
        o.tolerance = cfg.tolerance
        o.noslip_iterations = cfg.noslip_iterations
        o.gravity = [0.0, 0.0, -9.81]
        if not cfg.multiccd:
            o.disableflags |= mujoco.mjtDisableBit.mjDSBL_MULTICCD
        spec.nconmax = cfg.max_contacts

        # The hand: every geom and body already in the spec belongs to it.
        mu = desc.friction if cfg.finger_friction is None else cfg.finger_friction
        for g in spec.geoms:
            g.group = HAND_GROUP
            if g.contype == 0 and g.conaffinity == 0:
                continue  # visual-only geom
            g.friction = [mu, cfg.finger_torsional, cfg.finger_rolling]
            g.condim = cfg.finger_condim
            g.priority = 1  # hand-object contacts take the hand's friction, condim and softness
            g.solref = list(cfg.contact_solref)
            g.solimp = list(cfg.contact_solimp)
        if cfg.coupling_solref is not None:
            # Mimic/coupled finger joints are geared in the real hands: stiffen MuJoCo's default
            # soft (0.02 s) joint equalities so that coupled fingers do not drift apart under load.
            for eq in spec.equalities:
                if eq.type == mujoco.mjtEq.mjEQ_JOINT:
                    eq.solref = list(cfg.coupling_solref)
        # Hand bodies that already overlap at a preshape meet where the real hand has a joint or a
        # cover (a four-bar linkage whose closing joint the model lacks, say): contacts between
        # them would make the hand fight itself, so they are excluded. MuJoCo already ignores a
        # parent against its child, and the model's own <exclude> pairs come along; parts that
        # only meet as the hand closes (fingertips on each other, fingers on the palm) still
        # collide. The Franka, KG3 and Barrett hands have no such pairs (their scenes are unchanged).
        for b1, b2 in self.self_overlaps:
            spec.add_exclude(bodyname1=PREFIX + b1, bodyname2=PREFIX + b2)
        root = spec.body(ROOT)
        root.add_freejoint(name="hand_free")
        if cfg.hand_gravcomp:
            for b in _subtree(root):
                b.gravcomp = 1.0
        root.pos = list(cfg.park_position)

        spec.worldbody.add_body(name=TARGET_BODY, mocap=True, pos=list(cfg.park_position))
        weld = spec.add_equality()
        weld.name = "hand_weld"
        weld.type = mujoco.mjtEq.mjEQ_WELD
        weld.objtype = mujoco.mjtObj.mjOBJ_BODY
        weld.name1, weld.name2 = ROOT, TARGET_BODY
        data = np.zeros(len(weld.data))
        data[6] = 1.0  # relpose = identity: the flange coincides with the target (not the qpos0 offset)
        data[10] = 1.0  # torquescale
        weld.data = data
        weld.solref = list(cfg.weld_solref)
        weld.solimp = list(cfg.weld_solimp)

        table = spec.worldbody.add_geom(name=TABLE_GEOM, type=mujoco.mjtGeom.mjGEOM_PLANE)
        table.size = [cfg.table_half_size, cfg.table_half_size, 0.05]
        table.friction = [cfg.table_friction, cfg.table_torsional, 0.0001]
        table.condim = cfg.table_condim
        table.priority = 2  # hand-table and object-table contacts take the table's settings
        table.contype = table.conaffinity = _ALL_BITS
        table.solref = list(cfg.contact_solref)
        table.solimp = list(cfg.contact_solimp)
        table.rgba = [0.8, 0.8, 0.75, 1.0]

        for k, o in enumerate(self.objects):
            self._add_object(spec, k, o)
        return spec

    def _add_object(self, spec: mujoco.MjSpec, k: int, obj: SimObject) -> None:
        """Object ``k`` as a free body of convex geoms (``object``/``object/j`` for k = 0,
        ``neighbour_k``/``neighbour_k/j`` after it), its mass split over the pieces by volume."""
        cfg = self.config
        name = OBJECT_BODY if k == 0 else NEIGHBOUR_BODY.format(k=k)
        pos = [0.0, 0.0, 0.5] if k == 0 else [REMOVED_X + 2.0 * k, 0.0, 0.5]
        body = spec.worldbody.add_body(name=name, pos=pos)
        body.add_freejoint(name=f"{name}_free")
        vols = np.array([max(p.mesh.volume, 1e-12) * p.density for p in obj.parts])  # relative masses
        masses = obj.mass * vols / vols.sum()
        for j, (part, m) in enumerate(zip(obj.parts, masses)):
            g = body.add_geom(name=f"{name}/{j}")
            if part.kind == "mesh":
                mesh = spec.add_mesh(name=f"{name}_mesh/{j}")
                mesh.uservert = np.asarray(part.mesh.vertices, dtype=np.float32).reshape(-1)
                mesh.userface = np.asarray(part.mesh.faces, dtype=np.int32).reshape(-1)
                g.type = mujoco.mjtGeom.mjGEOM_MESH
                g.meshname = mesh.name
            else:
                g.type = {
                    "box": mujoco.mjtGeom.mjGEOM_BOX,
                    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
                    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
                }[part.kind]
                size = list(part.size) + [0.0] * (3 - len(part.size))
                g.size = size
                g.pos = list(part.pose[:3])
                g.quat = list(part.pose[3:])
            g.mass = float(m)
            g.contype = g.conaffinity = _ALL_BITS
            g.condim = 3
            g.margin = cfg.object_margin
            g.group = 0
            g.rgba = [0.2, 0.4, 0.9, 1.0] if k == 0 else [0.9, 0.5, 0.2, 1.0]

    def _index(self) -> None:
        m = self.model
        self.root_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, ROOT)
        names = [OBJECT_BODY] + [NEIGHBOUR_BODY.format(k=k) for k in range(1, len(self.objects))]
        self.object_ids = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in names], dtype=int)
        frees = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{n}_free") for n in names]
        self.objects_qadr = np.array([m.jnt_qposadr[j] for j in frees], dtype=int)
        self.objects_vadr = np.array([m.jnt_dofadr[j] for j in frees], dtype=int)
        # geom -> object index (-1: hand, table or anything else)
        self.geom_object = np.full(m.ngeom, -1, dtype=np.int16)
        for k, b in enumerate(self.object_ids):
            self.geom_object[m.geom_bodyid == b] = k
        self.mocap_id = int(m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, TARGET_BODY)])
        self.table_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, TABLE_GEOM)
        hand_free = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "hand_free")
        self.hand_qadr = int(m.jnt_qposadr[hand_free])
        self.hand_vadr = int(m.jnt_dofadr[hand_free])
        root_of = m.body_rootid
        self.hand_bodies = np.nonzero(root_of == self.root_id)[0]
        collide = (m.geom_contype != 0) | (m.geom_conaffinity != 0)
        self.hand_geoms = np.nonzero((root_of[m.geom_bodyid] == self.root_id) & collide)[0]
        # Finger geoms: on a body that moves relative to the palm (a joint between it and the flange).
        moving = np.zeros(m.nbody, dtype=bool)
        for b in self.hand_bodies:
            c = int(b)
            while c != self.root_id and c != 0:
                if m.body_jntnum[c] > 0:
                    moving[b] = True
                    break
                c = int(m.body_parentid[c])
        self.finger_geoms = np.array([g for g in self.hand_geoms if moving[m.geom_bodyid[g]]], dtype=int)
        self.is_hand_geom = np.zeros(m.ngeom, dtype=bool)
        self.is_hand_geom[self.hand_geoms] = True
        self.is_finger_geom = np.zeros(m.ngeom, dtype=bool)
        self.is_finger_geom[self.finger_geoms] = True
        self.select_target(self.target)
        # Finger joints (every hinge/slide of the hand) and the driven ones.
        self.finger_joints = [j for j in range(m.njnt) if m.jnt_bodyid[j] in set(self.hand_bodies.tolist()) and j != hand_free]
        self.finger_joint_names = [m.joint(j).name.removeprefix(PREFIX) for j in self.finger_joints]
        self.finger_qadr = np.array([m.jnt_qposadr[j] for j in self.finger_joints], dtype=int)
        self.finger_vadr = np.array([m.jnt_dofadr[j] for j in self.finger_joints], dtype=int)
        self.actuated = list(self.description.actuation.joints)
        self.actuator_ids = np.array(
            [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{PREFIX}act_{j}") for j in self.actuated], dtype=int
        )
        self.actuated_qadr = np.array(
            [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, PREFIX + j)] for j in self.actuated], dtype=int
        )
        self.actuated_range = np.array([m.jnt_range[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, PREFIX + j)] for j in self.actuated])

    # -- objects --------------------------------------------------------------------------------
    @property
    def n_objects(self) -> int:
        """Objects in the scene (1: a single-object scene)."""
        return len(self.objects)

    @property
    def object(self) -> SimObject:
        """The target object (index :attr:`target`)."""
        return self.objects[self.target]

    def select_target(self, k: int) -> None:
        """Make object ``k`` the target: ``object_pose``, ``object_id``, ``obj_qadr``/``obj_vadr``,
        ``is_object_geom`` and the contact kind ``object`` refer to it, the kind ``neighbour`` to the
        others. Changes no state of the simulation."""
        if not 0 <= int(k) < self.n_objects:
            raise ConfigError(f"object index {k} out of range: the scene holds {self.n_objects} objects")
        self.target = int(k)
        self.object_id = int(self.object_ids[self.target])
        self.obj_qadr = int(self.objects_qadr[self.target])
        self.obj_vadr = int(self.objects_vadr[self.target])
        self.object_geoms = np.nonzero(self.geom_object == self.target)[0]
        self.is_object_geom = self.geom_object == self.target
        self.is_neighbour_geom = (self.geom_object >= 0) & ~self.is_object_geom

    @property
    def neighbours(self) -> list[int]:
        """Indices of the objects other than the target."""
        return [k for k in range(self.n_objects) if k != self.target]

    def on_table(self, k: int | None = None) -> bool:
        """Whether object ``k`` (None: the target) is on the table, i.e. not removed (:meth:`remove_object`)."""
        return bool(self.object_pose(k)[0] < REMOVED_X / 2.0)

    def remove_object(self, k: int) -> None:
        """Take object ``k`` off the table: it rests, at its settled orientation (the drop
        orientation when it never settled in a clutter layout), at x = REMOVED_X + 2 k on the
        table plane, out of every view and out of the hand's reach."""
        k = int(k)
        self._park_object(k, self._rest_quat.get(k, np.array([1.0, 0.0, 0.0, 0.0])))
        mujoco.mj_forward(self.model, self.data)

    # -- state ----------------------------------------------------------------------------------
    def get_state(self) -> np.ndarray:
        s = np.empty(self._state_size)
        mujoco.mj_getState(self.model, self.data, s, mujoco.mjtState.mjSTATE_INTEGRATION)
        return s

    def set_state(self, state: np.ndarray) -> None:
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_setState(self.model, self.data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        self.data.time = 0.0
        mujoco.mj_forward(self.model, self.data)

    def unstable(self) -> str | None:
        """Why the simulation is unusable now (NaN, MuJoCo warning, runaway speed), or None."""
        d = self.data
        W = mujoco.mjtWarning
        for w in (W.mjWARN_BADQACC, W.mjWARN_BADQVEL, W.mjWARN_BADQPOS, W.mjWARN_CONTACTFULL, W.mjWARN_CNSTRFULL):
            if d.warning[w].number > 0:
                return f"MuJoCo warning {w.name}"
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            return "non-finite state"
        v = d.qvel
        ov = v[self.objects_vadr[:, None] + np.arange(6)]  # (K, 6) every object's velocity
        lin = max(np.abs(ov[:, :3]).max(), np.abs(v[self.hand_vadr : self.hand_vadr + 3]).max())
        ang = max(np.abs(ov[:, 3:]).max(), np.abs(v[self.hand_vadr + 3 : self.hand_vadr + 6]).max())
        if lin > 20.0 or ang > 300.0:
            return f"runaway velocity ({lin:.0f} m/s, {ang:.0f} rad/s)"
        return None

    # -- poses ----------------------------------------------------------------------------------
    def object_pose(self, k: int | None = None) -> np.ndarray:
        """``T_world_obj`` (7,) of object ``k`` (None: the target) now."""
        b = self.object_id if k is None else int(self.object_ids[k])
        return np.concatenate([self.data.xpos[b], self.data.xquat[b]])

    def object_poses(self) -> np.ndarray:
        """``(K, 7)`` poses of every object now, in scene order."""
        return np.concatenate([self.data.xpos[self.object_ids], self.data.xquat[self.object_ids]], axis=1)

    def hand_pose(self) -> np.ndarray:
        """``T_world_grip`` (7,) of the flange body now."""
        return np.concatenate([self.data.xpos[self.root_id], self.data.xquat[self.root_id]])

    def target_pose(self) -> np.ndarray:
        return np.concatenate([self.data.mocap_pos[self.mocap_id], self.data.mocap_quat[self.mocap_id]])

    def set_target(self, pose: np.ndarray) -> None:
        self.data.mocap_pos[self.mocap_id] = pose[:3]
        self.data.mocap_quat[self.mocap_id] = pose[3:]

    def preshape_qpos(self, joints: dict[str, float]) -> np.ndarray:
        """Finger joint values (in ``finger_joints`` order) of a preshape, couplings applied."""
        q = joint_qpos(self.model, self.description, joints)
        return q[self.finger_qadr]

    def place_hand(self, pose: np.ndarray, joints: dict[str, float] | None = None) -> None:
        """Teleport the hand (flange pose and target) and, if given, set its finger preshape."""
        d = self.data
        d.qpos[self.hand_qadr : self.hand_qadr + 7] = pose
        d.qvel[self.hand_vadr : self.hand_vadr + 6] = 0.0
        self.set_target(np.asarray(pose, dtype=np.float64))
        if joints is not None:
            qf = self.preshape_qpos(joints)
            d.qpos[self.finger_qadr] = qf
            d.qvel[self.finger_vadr] = 0.0
            d.ctrl[self.actuator_ids] = d.qpos[self.actuated_qadr]
        mujoco.mj_forward(self.model, d)

    def park_hand(self) -> None:
        self.place_hand(np.array([*self.config.park_position, 1.0, 0.0, 0.0, 0.0]))

    def closed_ctrl(self, open_ctrl: np.ndarray) -> np.ndarray:
        """Actuator targets when closed: ``actuation.closed``; driven joints without one hold their value."""
        closed = self.description.actuation.closed
        return np.array([closed.get(j, open_ctrl[i]) for i, j in enumerate(self.actuated)])

    # -- contacts -------------------------------------------------------------------------------
    def contact_pairs(self, max_dist: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """``(geom pairs (C, 2), distances (C,))`` of the active contacts with distance <= max_dist."""
        d = self.data
        n = d.ncon
        if n == 0:
            return np.zeros((0, 2), dtype=int), np.zeros(0)
        geom = np.asarray(d.contact.geom[:n])
        dist = np.asarray(d.contact.dist[:n])
        keep = dist <= max_dist
        return geom[keep], dist[keep]

    def touching(self, kind_a: str, kind_b: str, max_dist: float = 0.0) -> tuple[bool, float]:
        """Whether geoms of kind_a touch kind_b, and the deepest penetration (m, >= 0).

        Kinds: ``hand``, ``finger``, ``object`` (the target), ``neighbour`` (every other object),
        ``objects`` (any object), ``table``.
        """
        pairs, dist = self.contact_pairs(max_dist)
        if len(pairs) == 0:
            return False, 0.0
        a = self._mask(kind_a)
        b = self._mask(kind_b)
        hit = (a[pairs[:, 0]] & b[pairs[:, 1]]) | (b[pairs[:, 0]] & a[pairs[:, 1]])
        if not hit.any():
            return False, 0.0
        return True, float(max(0.0, -dist[hit].min()))

    def deepest_contact(self, kind_a: str, kind_b: str, max_dist: float = 0.0) -> tuple[str, np.ndarray, float] | None:
        """The deepest active contact between geoms of ``kind_a`` and ``kind_b`` (kinds as in
        :meth:`touching`) closer than ``max_dist``: the name of its ``kind_a`` geom (of its body
        when the geom has none), the contact point (world, m) and its distance (m, negative when
        they interpenetrate); None when there is none. Read from the contact arrays as
        :meth:`contact_pairs` reads them."""
        d = self.data
        n = d.ncon
        if n == 0:
            return None
        geom, dist = np.asarray(d.contact.geom[:n]), np.asarray(d.contact.dist[:n])
        a, b = self._mask(kind_a), self._mask(kind_b)
        first = a[geom[:, 0]] & b[geom[:, 1]]  # the kind_a geom is geom1 (else geom2)
        ok = (first | (a[geom[:, 1]] & b[geom[:, 0]])) & (dist <= max_dist)
        if not ok.any():
            return None
        i = int(np.flatnonzero(ok)[np.argmin(dist[ok])])
        gid = int(geom[i, 0] if first[i] else geom[i, 1])
        m = self.model
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, gid) or mujoco.mj_id2name(
            m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[gid])
        )
        return name or f"geom {gid}", np.array(d.contact.pos[i], dtype=np.float64), float(dist[i])

    def behind_seen(self, viewpoint: np.ndarray, point: np.ndarray) -> float:
        """How far ``point`` lies behind the first surface (an object or the table) that the ray
        from ``viewpoint`` towards it meets, m, the hand skipped as the depth camera skips it:
        about 0 for a point on the surface the camera sees, the depth of unseen material for a
        point on the object's far side (0 when the ray meets nothing before the point)."""
        origin = np.asarray(viewpoint, dtype=np.float64)
        ray = np.asarray(point, dtype=np.float64) - origin
        length = float(np.linalg.norm(ray))
        if length < 1e-9:
            return 0.0
        groups = np.ones(6, dtype=np.uint8)
        groups[HAND_GROUP] = 0
        gid = np.array([-1], dtype=np.int32)
        hit = mujoco.mj_ray(self.model, self.data, origin, ray / length, groups, 1, -1, gid)
        return 0.0 if hit < 0 else max(0.0, length - float(hit))

    def _mask(self, kind: str) -> np.ndarray:
        if kind == "hand":
            return self.is_hand_geom
        if kind == "finger":
            return self.is_finger_geom
        if kind == "object":
            return self.is_object_geom
        if kind == "neighbour":
            return self.is_neighbour_geom
        if kind == "objects":
            return self.geom_object >= 0
        if kind == "table":
            m = np.zeros(self.model.ngeom, dtype=bool)
            m[self.table_geom] = True
            return m
        raise ValueError(kind)

    # -- settling -------------------------------------------------------------------------------
    def settle(self, yaw_deg: float = 0.0) -> SettledState:
        """Drop the target object at ``yaw_deg`` about z and step until it rests (cached per yaw).

        In a scene with neighbours they rest off the table meanwhile (see :meth:`remove_object`)."""
        key = round(float(yaw_deg) % 360.0, 6)
        ckey = key if self.n_objects == 1 else (self.target, key)
        if ckey in self._settled:
            return self._settled[ckey]
        cfg, m, d = self.config, self.model, self.data
        mujoco.mj_resetData(m, d)
        q = quat.yaw(math.radians(key))
        R = quat.to_rotmat(q)
        v = self.object.vertices @ R.T
        lo, hi = v.min(0), v.max(0)
        pos = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2] + cfg.drop_clearance])
        d.qpos[self.obj_qadr : self.obj_qadr + 7] = np.concatenate([pos, q])
        for k in self.neighbours:
            self._park_object(k, np.array([1.0, 0.0, 0.0, 0.0]))
        self.park_hand()
        settle_time, at_rest, stable = self._settle_loop(cfg.settle_max_time)
        st = SettledState(
            yaw_deg=key,
            state=self.get_state(),
            object_pose=self.object_pose(),
            settle_time=settle_time,
            at_rest=at_rest,
            stable=stable,
            poses=None if self.n_objects == 1 else self.object_poses(),
        )
        self._settled[ckey] = st
        return st

    def _settle_loop(self, max_time: float) -> tuple[float, bool, bool]:
        """Step until every object's speed stays below the rest thresholds for ``settle_window``
        (at most ``max_time``); then zero the velocities. Returns (time, at rest, stable).

        Objects still moving then settle up to ``settle_damped_time`` longer with viscous damping
        on their free joints (removed afterwards): without rolling resistance an irregular, rounded
        object (a fruit, a scanned blob) rocks about its resting pose for ever, and every trial would
        start with the object in motion. Objects at rest within ``max_time`` never see it, so their
        settled states are the same as without it."""
        time_s, at_rest, stable = self._step_to_rest(max_time)
        cfg, m = self.config, self.model
        if at_rest or not stable or cfg.settle_damped_time <= 0 or cfg.settle_damping <= 0:
            return time_s, at_rest, stable
        saved = m.dof_damping.copy()
        dofs = self.objects_vadr[:, None] + np.arange(6)  # (K, 6): each object's free joint
        m.dof_damping[dofs[:, :3]] = cfg.settle_damping * m.body_subtreemass[self.object_ids][:, None]
        # isotropic on the angular dofs, whatever the frame of the principal inertia
        m.dof_damping[dofs[:, 3:]] = cfg.settle_damping * m.body_inertia[self.object_ids].mean(axis=1, keepdims=True)
        try:
            extra, at_rest, stable = self._step_to_rest(cfg.settle_damped_time)
        finally:
            m.dof_damping[:] = saved
        return time_s + extra, at_rest, stable

    def _step_to_rest(self, max_time: float) -> tuple[float, bool, bool]:
        cfg, m, d = self.config, self.model, self.data
        steps_window = max(1, int(round(cfg.settle_window / cfg.timestep)))
        chunk = 10
        calm = 0
        at_rest = False
        stable = True
        max_steps = int(round(max_time / cfg.timestep))
        vidx = self.objects_vadr[:, None] + np.arange(6)  # (K, 6)
        n = 0
        while n < max_steps:
            mujoco.mj_step(m, d, nstep=chunk)
            n += chunk
            if self.unstable():
                stable = False
                break
            vel = d.qvel[vidx]
            if np.abs(vel[:, :3]).max() < cfg.settle_lin_vel and np.abs(vel[:, 3:]).max() < cfg.settle_ang_vel:
                calm += chunk
                if calm >= steps_window:
                    at_rest = True
                    break
            else:
                calm = 0
        d.qvel[:] = 0.0
        d.qacc_warmstart[:] = 0.0
        d.time = 0.0
        mujoco.mj_forward(m, d)
        return n * cfg.timestep, at_rest, stable

    def _park_object(self, k: int, q: np.ndarray) -> None:
        v = self.objects[k].vertices @ quat.to_rotmat(q).T
        d = self.data
        a, va = int(self.objects_qadr[k]), int(self.objects_vadr[k])
        d.qpos[a : a + 3] = [REMOVED_X + 2.0 * k, 0.0, -float(v[:, 2].min())]
        d.qpos[a + 3 : a + 7] = q
        d.qvel[va : va + 6] = 0.0

    def settle_clutter(
        self, seed: int, area: float | tuple[float, float] = 0.40, centre: tuple[float, float] = (0.0, 0.0), gap: float = 0.005
    ) -> SettledState:
        """Lay every object out in ``area`` (m, centred at ``centre``) by :func:`clutter_layout`
        with ``seed``, drop them together and step until all are at rest (cached per layout).

        The state is left at the settled layout, the hand parked; :attr:`layout` is set. The result's
        ``poses`` hold every object's settled pose, ``object_pose`` the target's, ``info["layout"]``
        the drop yaws and positions."""
        cfg, m, d = self.config, self.model, self.data
        lay = clutter_layout(self.objects, seed, area, centre, gap=gap, drop_clearance=cfg.drop_clearance)
        if lay.key in self._clutter:
            return self.restore(self._clutter[lay.key])
        mujoco.mj_resetData(m, d)
        for k in range(self.n_objects):
            a = int(self.objects_qadr[k])
            d.qpos[a : a + 3] = lay.positions[k]
            d.qpos[a + 3 : a + 7] = quat.yaw(float(lay.yaws[k]))
        self.park_hand()
        # several objects falling at once take longer to calm down than one
        settle_time, at_rest, stable = self._settle_loop(cfg.settle_max_time * max(1.0, 0.5 * self.n_objects))
        st = SettledState(
            yaw_deg=0.0,
            state=self.get_state(),
            object_pose=self.object_pose(),
            settle_time=settle_time,
            at_rest=at_rest,
            stable=stable,
            info={
                "layout": {
                    "seed": lay.seed,
                    "area": list(lay.area),
                    "centre": list(lay.centre),
                    "yaws_deg": [round(math.degrees(float(y)), 4) for y in lay.yaws],
                    "boxes": [[round(float(v), 6) for v in c] for c in lay.boxes],
                }
            },
            poses=self.object_poses(),
            layout=lay,
        )
        self._clutter[lay.key] = st
        return self.restore(st)

    def settle_in_place(self, max_time: float | None = None) -> SettledState:
        """Step from the current state until every object rests again (after a trial disturbed
        them; park the hand first), velocities zeroed; returns that state (for ``run_trial(start=...)``)."""
        settle_time, at_rest, stable = self._settle_loop(self.config.settle_max_time if max_time is None else max_time)
        st = self.snapshot()
        st.settle_time, st.at_rest, st.stable = settle_time, at_rest, stable
        return st

    def snapshot(self) -> SettledState:
        """The current state as a :class:`SettledState` (to start a trial from it)."""
        return SettledState(
            yaw_deg=0.0,
            state=self.get_state(),
            object_pose=self.object_pose(),
            settle_time=0.0,
            at_rest=True,
            poses=self.object_poses(),
            layout=self.layout,
        )

    def reset(self, yaw_deg: float = 0.0) -> SettledState:
        """Restore the settled state of ``yaw_deg`` (settling first if needed), hand parked."""
        st = self.settle(yaw_deg)
        self.set_state(st.state)
        return st

    def restore(self, settled: SettledState) -> SettledState:
        """Restore a settled state (one of :meth:`settle`, :meth:`settle_clutter`, :meth:`snapshot` or
        :meth:`moved`), hand parked."""
        self.set_state(settled.state)
        if settled.layout is not None and settled.poses is not None:
            self.layout = settled.layout
            if "layout" in settled.info:  # the settled layout: the rest orientations for remove_object
                self._rest_quat = {k: settled.poses[k, 3:].copy() for k in range(self.n_objects)}
        return settled

    def moved(self, yaw_deg: float, shift_xy=(0.0, 0.0), turn_deg: float = 0.0) -> SettledState:
        """The settled state of ``yaw_deg`` with the object slid ``shift_xy`` (m) over the table and
        turned ``turn_deg`` about the vertical through the centre of its bounding box: still at rest,
        as if someone had pushed it (the re-planning benchmark's "the object moved between views")."""
        base = self.settle(yaw_deg)
        self.set_state(base.state)
        verts = self.object_vertices_world()
        centre = np.array([(verts[:, 0].min() + verts[:, 0].max()) / 2, (verts[:, 1].min() + verts[:, 1].max()) / 2, 0.0])
        qz = quat.yaw(math.radians(turn_deg))
        Rz = quat.to_rotmat(qz)
        pose = self.object_pose()
        d = self.data
        a = self.obj_qadr
        d.qpos[a : a + 3] = centre + Rz @ (pose[:3] - centre) + np.array([shift_xy[0], shift_xy[1], 0.0])
        d.qpos[a + 3 : a + 7] = quat.multiply(qz, pose[3:])
        d.qvel[:] = 0.0
        mujoco.mj_forward(self.model, d)
        return SettledState(
            yaw_deg=base.yaw_deg,
            state=self.get_state(),
            object_pose=self.object_pose(),
            settle_time=base.settle_time,
            at_rest=base.at_rest,
            stable=base.stable,
            info={"shift_xy": [float(shift_xy[0]), float(shift_xy[1])], "turn_deg": float(turn_deg)},
        )

    # -- geometry of the settled object ---------------------------------------------------------
    def object_vertices_world(self, k: int | None = None) -> np.ndarray:
        """Hull vertices of object ``k`` (None: the target) in the world frame at the current state."""
        obj = self.object if k is None else self.objects[k]
        return tf.transform_points(self.object_pose(k), obj.vertices)


def _subtree(body) -> list:
    out = [body]
    for child in body.bodies:
        out += _subtree(child)
    return out
