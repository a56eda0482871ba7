"""The grasp trial protocol (SPEC "Simulation harness"; thesis §3.4.1, §4.4.2, §5.3.1, §5.5.1).

One trial executes one grasp on an object resting on the table:

1. **preshape**: the fingers take the grasp's preshape joint values;
2. **pre-grasp**: the hand is placed ``pregrasp_distance`` back along the grasp's approach axis
   (+z of the grasp frame); if it touches the table or the object there the trial fails with
   "collision on approach";
3. **approach** along +z to the grasp pose (minimum-jerk profile); the hand lagging behind its
   command (blocked) or pressing into the table fails with "collision on approach" at once; an
   object pushed more than ``approach_push`` / ``approach_push_angle`` is recorded, and if the
   trial then fails for any later reason the failure is attributed to the approach;
   a collision on approach names the hand part that pressed deepest into the object and, given
   the view's ``viewpoint``, how far behind the seen surface it met the object;
4. **close**: the actuator targets ramp to ``actuation.closed`` (driven joints without a closed
   value hold the preshape); no finger touching the object afterwards is an "empty close";
5. **lift** 20 cm and **hold** 5 s (thesis: "lift and hold the object for 5 seconds"); losing the
   object in either is a "slip on lift";
6. **shake**: sinusoidal translation of ±5 cm at 2 Hz, two cycles along world x then two along
   world y, with an amplitude envelope so that velocity stays continuous (thesis §5.3.1: "a firm
   hold on the object even after it is subjected to shaking"); losing it is a "drop on shake".

Success means the object is still held (touching the hand and raised with it) after the shake.

On a cluttered table (a scene with neighbours; the target chosen by :meth:`Scene.select_target`)
the hand touching a neighbour deeper than ``neighbour_penetration`` at the pre-grasp pose, during
the approach or during the close fails the trial at once with "collision with neighbour"; lighter
touches are allowed, and how far the neighbours were pushed by the end of the close is recorded
(``neighbour_shift``, ``neighbour_moved``). Single-object trials are unchanged.
A simulation that blows up (NaN, MuJoCo warnings, runaway speed) is the failure
"unstable simulation", never an exception. Trials are deterministic: they start from the scene's
cached settled state and contain no randomness.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import mujoco
import numpy as np

from shapegrasp.errors import ConfigError
from shapegrasp.geometry import quaternion as quat
from shapegrasp.geometry import transforms as tf
from shapegrasp.planners.result import PREGRASP_DISTANCE
from shapegrasp.sim.scene import Scene

__all__ = ["TrialConfig", "TrialResult", "run_trial", "FAILURE_REASONS", "PHASES", "min_jerk"]

FAILURE_REASONS = (
    "collision on approach",
    "empty close",
    "slip on lift",
    "drop on shake",
    "unstable simulation",
    "collision with neighbour",
)
PHASES = ("pregrasp", "approach", "close", "lift", "hold", "shake")  # trajectory "phase" indexes this


@dataclass(frozen=True)
class TrialConfig:
    """Timing and thresholds of one grasp trial (defaults: ~9.4 s simulated)."""

    pregrasp_distance: float = PREGRASP_DISTANCE  # m, waypoint back along the approach axis (thesis §4.4.3)
    approach_time: float = 0.9  # s, pre-grasp to grasp (minimum jerk; mean speed 0.17 m/s)
    pause_before_close: float = 0.1  # s, let the hand settle at the grasp pose
    close_time: float = 0.5  # s, actuator targets ramp from the preshape to closed
    close_hold: float = 0.3  # s, fingers squeeze before the lift
    lift_height: float = 0.20  # m, straight up in the world frame
    lift_time: float = 0.8  # s (minimum jerk; mean speed 0.25 m/s)
    hold_time: float = 5.0  # s, held still after the lift
    shake_amplitude: float = 0.05  # m, peak displacement of the shake
    shake_frequency: float = 2.0  # Hz (peak acceleration (2πf)²A = 7.9 m/s²)
    shake_cycles: int = 2  # full periods per axis
    shake_axes: str = "xy"  # world axes shaken in turn ("" disables the shake)
    pregrasp_penetration: float = 0.0005  # m, deeper hand contact at the pre-grasp is a collision
    approach_lag: float = 0.01  # m, hand behind its command by more than this: blocked
    approach_lag_angle: float = 5.0  # deg, hand rotated off its command by more than this: blocked
    approach_table_penetration: float = 0.003  # m, hand pressed deeper into the table: collision
    approach_push: float = 0.02  # m, object moved more than this during the approach: a failure is blamed on the approach
    approach_push_angle: float = 15.0  # deg, object turned more than this during the approach: likewise
    neighbour_penetration: float = 0.001  # m, deeper hand contact with a neighbour (pre-grasp, approach, close): collision
    neighbour_push: float = 0.02  # m, a neighbour displaced more than this by the end of the close counts as moved
    held_min_rise: float = 0.5  # fraction of lift_height the object must have risen to count as held
    closed_tolerance: float = 0.05  # fraction of a joint's range: finger "at its closed limit" within this
    check_interval: float = 0.02  # s between failure checks
    record_interval: float = 0.02  # s between trajectory samples (when recording)

    def __post_init__(self) -> None:
        for name in ("approach_time", "close_time", "lift_time", "check_interval", "record_interval"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"TrialConfig.{name} must be positive")
        if set(self.shake_axes) - set("xyz"):
            raise ConfigError(f"TrialConfig.shake_axes must use x, y, z, got {self.shake_axes!r}")
        for name in (
            "pause_before_close",
            "close_hold",
            "hold_time",
            "lift_height",
            "shake_amplitude",
            "pregrasp_distance",
            "neighbour_penetration",
            "neighbour_push",
        ):
            if getattr(self, name) < 0:
                raise ConfigError(f"TrialConfig.{name} must be >= 0")

    @property
    def shake_time(self) -> float:
        if not self.shake_axes or self.shake_amplitude == 0:
            return 0.0
        return len(self.shake_axes) * self.shake_cycles / self.shake_frequency

    @property
    def total_time(self) -> float:
        """Simulated seconds of a trial that runs to the end."""
        return (
            self.approach_time
            + self.pause_before_close
            + self.close_time
            + self.close_hold
            + self.lift_time
            + self.hold_time
            + self.shake_time
        )

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class TrialResult:
    """Outcome of one trial (JSON-friendly via :meth:`to_dict`)."""

    success: bool  # object still held after the shake
    lifted: bool  # held at the end of the lift
    held: bool  # still held after the hold
    survived_shake: bool  # still held after the shake
    failure: str | None  # one of FAILURE_REASONS, or None
    detail: str = ""  # what exactly triggered the failure
    phase: str = "done"  # phase the trial ended in (one of PHASES), "done" when it ran to the end
    object_shift_approach: float = 0.0  # m, object displacement during the approach and close
    object_turn_approach: float = 0.0  # deg, object rotation during the approach and close
    object_rise: float = 0.0  # m, object height gain at the end (vs its rest pose)
    object_offset_change: float = 0.0  # m, change of the object's position in the hand frame, lift to end
    finger_contact: bool = False  # a finger touched the object after closing
    fingers_at_limit: bool = False  # every closing joint reached its closed target
    sim_time: float = 0.0  # s simulated
    wall_time: float = 0.0  # s of wall clock for the trial
    phase_wall: dict[str, float] = field(default_factory=dict)  # s of wall clock per phase
    steps: int = 0  # physics steps taken
    neighbour_shift: float = 0.0  # m, largest displacement of a neighbour from the trial start to the end of the close
    neighbour_moved: bool = False  # neighbour_shift > TrialConfig.neighbour_push
    approach_contact: str = ""  # "collision on approach": the hand geom that pressed deepest into the object on the way in
    approach_behind_seen: float | None = None  # m: how far that contact lies behind the surface the camera saw (with a viewpoint)
    trajectory: dict[str, np.ndarray] | None = None  # sampled poses and joints (when recorded)

    def to_dict(self) -> dict[str, Any]:
        d = {k: v for k, v in asdict(self).items() if k != "trajectory"}
        for k in (
            "object_shift_approach",
            "object_turn_approach",
            "object_rise",
            "object_offset_change",
            "sim_time",
            "wall_time",
            "neighbour_shift",
        ):
            d[k] = round(float(d[k]), 6)
        if d["approach_behind_seen"] is not None:
            d["approach_behind_seen"] = round(float(d["approach_behind_seen"]), 6)
        d["phase_wall"] = {k: round(float(v), 6) for k, v in self.phase_wall.items()}
        return d


def min_jerk(s: float) -> float:
    """Minimum-jerk blend 0 → 1 over s ∈ [0, 1] (zero velocity and acceleration at both ends)."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


class _Abort(Exception):
    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason
        self.detail = detail


class _Runner:
    """Steps the scene phase by phase, checking for failures and recording samples."""

    def __init__(self, scene: Scene, cfg: TrialConfig, record: bool):
        self.s = scene
        self.m = scene.model
        self.d = scene.data
        self.cfg = cfg
        dt = self.m.opt.timestep
        self.dt = dt
        self.check_every = max(1, int(round(cfg.check_interval / dt)))
        self.record_every = max(1, int(round(cfg.record_interval / dt)))
        self.steps = 0
        self.phase_id = 0
        self.rec: dict[str, list] | None = (
            {"time": [], "phase": [], "hand": [], "target": [], "object": [], "fingers": []} if record else None
        )

    def _sample(self) -> None:
        if self.rec is None:
            return
        s = self.s
        self.rec["time"].append(self.d.time)
        self.rec["phase"].append(self.phase_id)
        self.rec["hand"].append(s.hand_pose())
        self.rec["target"].append(s.target_pose())
        self.rec["object"].append(s.object_pose())
        self.rec["fingers"].append(self.d.qpos[s.finger_qadr].copy())

    def run(self, duration: float, target_fn=None, ctrl_fn=None, check_fn=None) -> None:
        """Step ``duration`` seconds; ``target_fn(t)``/``ctrl_fn(t)`` set the command at phase time t."""
        n = int(round(duration / self.dt))
        i = 0
        while i < n:
            if target_fn is None and ctrl_fn is None:
                k = min(self.check_every - (self.steps % self.check_every), n - i)
                if self.rec is not None:
                    k = min(k, self.record_every - (self.steps % self.record_every))
                mujoco.mj_step(self.m, self.d, nstep=k)
                i += k
                self.steps += k
            else:
                t = (i + 1) * self.dt
                if target_fn is not None:
                    p = target_fn(t)
                    self.d.mocap_pos[self.s.mocap_id] = p
                if ctrl_fn is not None:
                    self.d.ctrl[self.s.actuator_ids] = ctrl_fn(t)
                mujoco.mj_step(self.m, self.d)
                i += 1
                self.steps += 1
            if self.rec is not None and self.steps % self.record_every == 0:
                self._sample()
            if self.steps % self.check_every == 0 or i >= n:
                why = self.s.unstable()
                if why:
                    raise _Abort("unstable simulation", why)
                if check_fn is not None:
                    check_fn()


def run_trial(
    scene: Scene,
    grasp_pose: np.ndarray,
    joints: dict[str, float],
    yaw_deg: float = 0.0,
    config: TrialConfig | None = None,
    record: bool = False,
    start=None,
    viewpoint: np.ndarray | None = None,
) -> TrialResult:
    """Execute one grasp in ``scene`` with the object settled at ``yaw_deg``.

    Args:
        scene: the scene (object and gripper).
        grasp_pose: flange pose ``T_world_grip`` (7,) in the harness frame (z up, table at z = 0),
            i.e. the frame of the clouds the harness renders.
        joints: preshape joint values (rad or m); missing joints keep their defaults.
        yaw_deg: which settled orientation of the object to start from.
        config: the protocol's timing and thresholds.
        record: keep a subsampled trajectory in the result.
        start: a :class:`~shapegrasp.sim.scene.SettledState` to start from instead of the settled
            state of ``yaw_deg`` (e.g. :meth:`Scene.moved`).
        viewpoint: the camera position of the view the grasp was planned from (None: a full
            cloud). A "collision on approach" then says how far behind the seen surface the hand
            met the object (``approach_behind_seen``): near 0, the hand ran into what the camera
            saw; centimetres, into the object's unseen far side.
    """
    cfg = config or TrialConfig()
    wall0 = time.perf_counter()
    st = scene.reset(yaw_deg) if start is None else scene.restore(start)
    grasp = np.asarray(grasp_pose, dtype=np.float64).copy()
    grasp[3:] /= np.linalg.norm(grasp[3:])
    r = _Runner(scene, cfg, record)
    res = TrialResult(success=False, lifted=False, held=False, survived_shake=False, failure=None)
    phase_wall: dict[str, float] = {}
    obj0 = scene.object_pose()
    state: dict[str, Any] = {}
    nb = np.array(scene.neighbours, dtype=int) if scene.n_objects > 1 else np.zeros(0, dtype=int)
    nb0 = scene.object_poses()[nb, :3] if len(nb) else None

    def neighbour_shift() -> float:
        if nb0 is None:
            return 0.0
        return float(np.linalg.norm(scene.object_poses()[nb, :3] - nb0, axis=1).max())

    def neighbour_check() -> None:
        hit, depth = scene.touching("hand", "neighbour")
        if hit and depth > cfg.neighbour_penetration:
            raise _Abort("collision with neighbour", f"hand {depth * 1000:.1f} mm into a neighbouring object ({PHASES[r.phase_id]})")

    def shift() -> tuple[float, float]:
        p = scene.object_pose()
        return float(np.linalg.norm(p[:3] - obj0[:3])), math.degrees(quat.geodesic_angle(p[3:], obj0[3:]))

    def is_held() -> bool:
        touching, _ = scene.touching("hand", "object", max_dist=0.0)
        rise = scene.object_pose()[2] - obj0[2]
        return touching and rise >= cfg.held_min_rise * cfg.lift_height

    def note_contact() -> None:
        # the deepest the hand has pressed into the object so far (pre-grasp pose and approach):
        # which part, how deep, and where relative to what the camera saw
        c = scene.deepest_contact("hand", "object", max_dist=0.001)  # touching within a millimetre
        if c is not None and ("contact" not in state or c[2] < state["contact"][2]):
            state["contact"] = (c[0], None if viewpoint is None else scene.behind_seen(viewpoint, c[1]), c[2])

    def tick(name: str, t0: float) -> float:
        now = time.perf_counter()
        phase_wall[name] = now - t0
        return now

    t0 = time.perf_counter()
    try:
        if not st.stable:
            raise _Abort("unstable simulation", "the object did not settle stably on the table")
        # 1-2. preshape at the pre-grasp waypoint
        pre = tf.back_off(grasp, cfg.pregrasp_distance)
        r.phase_id = 0
        scene.place_hand(pre, joints)
        open_ctrl = scene.data.ctrl[scene.actuator_ids].copy()
        closed_ctrl = scene.closed_ctrl(open_ctrl)
        for other in ("table", "object"):
            hit, depth = scene.touching("hand", other, max_dist=0.0)
            if hit and depth > cfg.pregrasp_penetration:
                if other == "object":
                    note_contact()
                    state["object_hit"] = True
                raise _Abort("collision on approach", f"hand intersects the {other} at the pre-grasp pose ({depth * 1000:.1f} mm)")
        if nb0 is not None:
            neighbour_check()
        r._sample()

        # 3. approach
        r.phase_id = 1
        p_pre, p_grasp = pre[:3].copy(), grasp[:3].copy()

        def approach_target(t: float) -> np.ndarray:
            return p_pre + (p_grasp - p_pre) * min_jerk(t / cfg.approach_time)

        def approach_check() -> None:
            if nb0 is not None:
                neighbour_check()  # before the lag test: a hand blocked by a neighbour collided with it
            target = scene.target_pose()
            hand = scene.hand_pose()
            lag = float(np.linalg.norm(hand[:3] - target[:3]))
            ang = math.degrees(quat.geodesic_angle(hand[3:], target[3:]))
            note_contact()
            if lag > cfg.approach_lag or ang > cfg.approach_lag_angle:
                # blocked: by the object, or by the table (then the contact is the object's only if it touched it)
                state["object_hit"] = True
                raise _Abort("collision on approach", f"hand blocked {lag * 1000:.1f} mm / {ang:.1f} deg behind its command")
            hit, depth = scene.touching("hand", "table")
            if hit and depth > cfg.approach_table_penetration:
                raise _Abort("collision on approach", f"hand pressed {depth * 1000:.1f} mm into the table")
            dp, da = shift()
            # Brushing the object on the way in is recorded, not fatal: the physics decides
            # whether the grasp still holds; a failed trial after a hard push is attributed to it.
            if (dp > cfg.approach_push or da > cfg.approach_push_angle) and "push" not in state:
                state["push"] = f"object pushed {dp * 1000:.0f} mm / {da:.0f} deg during the approach"

        r.run(cfg.approach_time, target_fn=approach_target, check_fn=approach_check)
        r.run(cfg.pause_before_close, check_fn=approach_check)
        t0 = tick("approach", t0)

        # 4. close
        r.phase_id = 2
        r.run(
            cfg.close_time + cfg.close_hold,
            ctrl_fn=lambda t: open_ctrl + (closed_ctrl - open_ctrl) * min(1.0, t / cfg.close_time),
            check_fn=neighbour_check if nb0 is not None else None,
        )
        if nb0 is not None:
            res.neighbour_shift = neighbour_shift()
        res.object_shift_approach, res.object_turn_approach = shift()
        contact, _ = scene.touching("finger", "object", max_dist=0.0)
        res.finger_contact = contact
        q = scene.data.qpos[scene.actuated_qadr]
        span = np.maximum(scene.actuated_range[:, 1] - scene.actuated_range[:, 0], 1e-9)
        closing = np.abs(closed_ctrl - open_ctrl) > 1e-9
        # A closed target may lie beyond the joint's range (to keep squeezing): compare with the reachable end.
        reach = np.clip(closed_ctrl, scene.actuated_range[:, 0], scene.actuated_range[:, 1])
        res.fingers_at_limit = bool(np.all(np.abs(q - reach)[closing] <= cfg.closed_tolerance * span[closing]))
        if not contact:
            detail = (
                "fingers closed to their limit without touching the object"
                if res.fingers_at_limit
                else "no finger touches the object after closing"
            )
            raise _Abort("empty close", detail)
        t0 = tick("close", t0)

        # 5. lift and hold
        r.phase_id = 3
        start = scene.target_pose()[:3].copy()
        top = start + np.array([0.0, 0.0, cfg.lift_height])
        r.run(cfg.lift_time, target_fn=lambda t: start + (top - start) * min_jerk(t / cfg.lift_time))
        if not is_held():
            raise _Abort("slip on lift", "object not held after the lift")
        res.lifted = True
        T_hand_obj0 = tf.compose_poses(tf.invert_pose(scene.hand_pose()), scene.object_pose())
        state["T_hand_obj0"] = T_hand_obj0

        def still_held() -> None:
            # Early exit when the object is back on the table: saves simulated seconds.
            if scene.object_pose()[2] - obj0[2] < 0.25 * cfg.lift_height:
                raise _Abort(state["phase_reason"], state["phase_detail"])

        r.phase_id = 4
        state["phase_reason"], state["phase_detail"] = "slip on lift", "object dropped during the hold"
        r.run(cfg.hold_time, check_fn=still_held)
        if not is_held():
            raise _Abort("slip on lift", "object dropped during the hold")
        res.held = True
        t0 = tick("lift_hold", t0)

        # 6. shake
        r.phase_id = 5
        state["phase_reason"], state["phase_detail"] = "drop on shake", "object dropped during the shake"
        period = 1.0 / cfg.shake_frequency
        seg = cfg.shake_cycles * period
        omega = 2.0 * math.pi * cfg.shake_frequency
        ramp = 0.5 * period
        for axis in cfg.shake_axes if cfg.shake_time > 0 else "":
            e = np.zeros(3)
            e["xyz".index(axis)] = 1.0
            centre = scene.target_pose()[:3].copy()

            def shake_target(t: float, e=e, centre=centre) -> np.ndarray:
                env = min(1.0, t / ramp, max(0.0, seg - t) / ramp)
                return centre + e * (cfg.shake_amplitude * env * math.sin(omega * t))

            r.run(seg, target_fn=shake_target, check_fn=still_held)
        if not is_held():
            raise _Abort("drop on shake", "object not held after the shake")
        res.survived_shake = True
        res.success = True
        tick("shake", t0)
    except _Abort as a:
        res.failure = a.reason
        res.detail = a.detail
        res.phase = PHASES[r.phase_id]
        if "push" in state and a.reason in ("empty close", "slip on lift", "drop on shake"):
            res.failure = "collision on approach"
            res.detail = f"{state['push']}, then {a.reason}: {a.detail}"
        # the object's part in it (not for a hand pressed into the table)
        if res.failure == "collision on approach" and "contact" in state and ("object_hit" in state or "push" in state):
            res.approach_contact, res.approach_behind_seen, _ = state["contact"]
            where = "" if res.approach_behind_seen is None else f" {res.approach_behind_seen * 1000:.0f} mm behind its seen surface"
            res.detail = f"{res.detail} ({res.approach_contact} met the object{where})"
    except mujoco.FatalError as e:  # pragma: no cover - MuJoCo errors out only on broken states
        res.failure = "unstable simulation"
        res.detail = f"MuJoCo error: {str(e).splitlines()[0] if str(e) else type(e).__name__}"
        res.phase = PHASES[r.phase_id]
    r._sample()
    if np.isfinite(scene.data.qpos).all():
        res.object_rise = float(scene.object_pose()[2] - obj0[2])
        if "T_hand_obj0" in state:
            T_hand_obj = tf.compose_poses(tf.invert_pose(scene.hand_pose()), scene.object_pose())
            res.object_offset_change = float(np.linalg.norm(T_hand_obj[:3] - state["T_hand_obj0"][:3]))
        if res.object_shift_approach == 0.0 and r.phase_id >= 1:
            res.object_shift_approach, res.object_turn_approach = shift()
        if nb0 is not None and r.phase_id <= 2:  # ended before the close was over: the shift until then
            res.neighbour_shift = neighbour_shift()
    res.neighbour_moved = bool(res.neighbour_shift > cfg.neighbour_push)
    res.sim_time = float(scene.data.time)
    res.steps = r.steps
    res.wall_time = time.perf_counter() - wall0
    res.phase_wall = phase_wall
    if r.rec is not None:
        res.trajectory = {k: np.asarray(v) for k, v in r.rec.items()}
    return res
