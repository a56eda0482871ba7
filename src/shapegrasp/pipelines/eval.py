"""Top-1 grasp evaluation over an object set (thesis §5.5.1, Table 5.1).

For every object, yaw orientation (default 0/90/180/270°) and camera elevation (partial views),
``trials`` trials are run — the thesis executed ten per view, 5 360 grasps over 67 objects ×
4 orientations × 2 elevations. A trial renders a fresh seeded view of the settled object (camera
elevation, azimuth and distance jittered around the group's nominal values, depth noise), calls
the planner on it, and executes the top-ranked grasp with :func:`shapegrasp.sim.trial.run_trial`.

The planner is a plain callable ``planner(points, viewpoint, gripper, seed) -> PlanResult | list[Grasp]``
(points ``(N, 3)`` in the harness frame, z up with the table at z = 0; viewpoint ``(3,)`` for a depth view, None for a full cloud), so
tests can inject a simple deterministic one; :class:`LibraryPlanner` wires the library's planners
(``shapegrasp.planners.plan`` on ``shapegrasp.io.prepare.prepare(points, table="z0",
viewpoint=...)``) and :class:`shapegrasp.planners.topdown.TopDownPlanner` is the harness's own heuristic
(method ``sim-topdown``). For worker processes the planner must be picklable (a module-level
function or a frozen dataclass instance).

**Cluttered tables** (``EvalConfig.scene = "clutter"``): the split's objects are shuffled with the
seed and grouped into scenes of ``clutter`` objects (the last scene topped up with objects of the
first ones); each yaw entry is a different layout seed of the scene
(:meth:`~shapegrasp.sim.scene.Scene.settle_clutter` over a ``clutter_area`` square), and every object
of every scene is the target once per layout × elevation × trial. A trial restores the settled
layout, renders a view of the whole area, picks the target point as a user clicking on the object
would (the visible target point nearest the centroid of the target's visible points) and calls
``planner(points, viewpoint, gripper, seed, target=target_point)``; the hand touching a neighbour
fails as "collision with neighbour" (:func:`~shapegrasp.sim.trial.run_trial`).

Output directory:

* ``run.json`` — the configuration and object list; a rerun with different settings is refused;
* ``trials.jsonl`` — one JSON line per finished trial, appended and flushed as trials finish. A
  rerun with the same arguments resumes: finished trials are kept and not repeated; a run killed
  mid-write leaves at most a trailing partial line, which is dropped;
* ``summary.json``, ``summary.md``, ``success_by_object.png`` — see :mod:`shapegrasp.reports.summary`.

Work runs in parallel over local processes (forkserver/spawn start; each worker builds the scene of
an object once and reuses it for all that object's trials it gets).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
import zlib
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from shapegrasp.data.objects import fit_scale, load_object, object_split, resolve_objects
from shapegrasp.errors import ConfigError, ObjectError, ShapegraspError
from shapegrasp.jsonsafe import dumps, finite
from shapegrasp.reports.summary import write_summary
from shapegrasp.sim.camera import CameraConfig, full_cloud, render_depth
from shapegrasp.sim.scene import HARNESS_VERSION, Scene, SimConfig
from shapegrasp.sim.trial import TrialConfig, run_trial

__all__ = [
    "EvalConfig",
    "TrialSpec",
    "LibraryPlanner",
    "make_planner",
    "trial_specs",
    "run_eval",
    "read_records",
    "prepare_object",
    "Planner",
    "clutter_scenes",
    "layout_seed",
    "target_point",
    "fits_together",
    "check_run_file",
    "gripper_ranking",
]

Planner = Callable[..., Any]  # (points, viewpoint, gripper, seed[, target=]) -> PlanResult | [Grasp]
RUN_VERSION = 1
SCENES = ("single", "clutter")


@dataclass(frozen=True)
class EvalConfig:
    """One evaluation run (everything that decides its results; workers and paths are not here)."""

    gripper: str = "franka"  # built-in name or description file
    objects: str = "test"  # split name or comma-separated names/paths
    method: str = "as-icp"  # a registered planner method (shapegrasp.planners.methods())
    planner: Any = None  # the method's config: an instance of its config class (a mapping or None: built from it)
    view: str = "partial"  # "partial" (ray-cast depth view) | "full" (whole surface)
    trials: int = 10  # trials per group (object × yaw × elevation)
    yaws: tuple[float, ...] = (0.0, 90.0, 180.0, 270.0)  # deg, object orientations about z
    elevations: tuple[float, ...] = (20.0, 50.0)  # deg, nominal camera elevations (partial view)
    elevation_jitter: float = 5.0  # deg, uniform ± around the nominal elevation per trial
    azimuth_jitter: float = 15.0  # deg, uniform ± around the camera azimuth per trial
    distance_jitter: float = 0.05  # m, uniform ± around the camera distance per trial
    full_points: int = 2048  # points of a full view
    execute_top: int = 1  # also execute ranks 2..K of every plan (scored apart: top-1 vs best of the top K)
    seed: int = 0  # root seed of every random choice
    rescale: bool = True  # scale objects that do not fit the gripper
    fit_fraction: float = 0.8  # rescaled narrowest horizontal width = this × gripper max opening
    device: str = "cpu"  # planner device (not part of the run identity)
    scene: str = "single"  # "single" (one object on the table) | "clutter" (scenes of several objects)
    clutter: int = 4  # objects per clutter scene (2..6)
    clutter_area: float = 0.40  # m, side of the square table area a clutter scene is laid out in
    camera: CameraConfig = field(default_factory=CameraConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    trial: TrialConfig = field(default_factory=TrialConfig)

    def __post_init__(self) -> None:
        if self.view not in ("partial", "full"):
            raise ConfigError(f"view must be 'partial' or 'full', got {self.view!r}")
        if self.trials < 1:
            raise ConfigError(f"trials must be >= 1, got {self.trials}")
        if not self.yaws:
            raise ConfigError("at least one yaw orientation is needed")
        if self.view == "partial" and not self.elevations:
            raise ConfigError("at least one camera elevation is needed for partial views")
        if self.execute_top < 1:
            raise ConfigError(f"execute_top must be >= 1, got {self.execute_top}")
        if self.scene not in SCENES:
            raise ConfigError(f"scene must be 'single' or 'clutter', got {self.scene!r}")
        if self.scene == "clutter":
            if not 2 <= self.clutter <= 6:
                raise ConfigError(f"clutter must be 2..6 objects per scene, got {self.clutter}")
            if self.clutter_area <= 0:
                raise ConfigError(f"clutter_area must be positive, got {self.clutter_area}")
            if self.view != "partial":
                raise ConfigError("scene 'clutter' needs view 'partial' (a depth view of the table)")
        from shapegrasp.grippers.description import load_description
        from shapegrasp.planners.registry import REGISTRY

        # the gripper's own planner options under the run's: the recorded config is the one planned with
        object.__setattr__(self, "planner", REGISTRY.get(self.method).config(self.planner, load_description(self.gripper)))

    @property
    def group_elevations(self) -> tuple[float | None, ...]:
        return tuple(self.elevations) if self.view == "partial" else (None,)

    def identity(self) -> dict[str, Any]:
        """The settings that define the run's results (compared on resume): every field, the
        planner's every option included (defaults too), so that a run is not resumed by a version
        of the library whose defaults have changed since."""
        d = asdict(self)
        d.pop("device")
        d["yaws"] = [float(v) for v in self.yaws]
        d["elevations"] = [float(v) for v in self.elevations]
        d["gripper_ranking"] = gripper_ranking(self.gripper)
        d["harness"] = HARNESS_VERSION
        return json.loads(json.dumps(d))


def gripper_ranking(gripper: str) -> dict[str, float | str]:
    """The ranking weights the planners use with ``gripper`` where the planner config sets none:
    its description's fitted ones over the reference, and the digests of its hold models if it
    names any (part of a run's identity, since they are not in the planner config)."""
    from shapegrasp.grippers.description import load_description
    from shapegrasp.planners.config import RankingConfig
    from shapegrasp.planners.hold import hold_models_of

    desc = load_description(gripper)
    out: dict[str, float | str] = dict(RankingConfig().weights(desc.ranking))
    models = hold_models_of(desc)
    if models:
        out["hold_model"] = "+".join(m.digest for m in models)
    return out


@dataclass(frozen=True)
class TrialSpec:
    object: str  # the target object
    yaw: float  # deg (clutter: the yaw entry, used as the layout seed)
    elevation_index: int | None  # index into EvalConfig.elevations (None: full view)
    trial: int  # index within the group
    scene: int | None = None  # clutter: index of the scene (None: single-object)
    scene_objects: tuple[str, ...] = ()  # clutter: the scene's objects, in scene order
    target: int | None = None  # clutter: index of the target in scene_objects

    @property
    def key(self) -> str:
        e = "-" if self.elevation_index is None else str(self.elevation_index)
        if self.scene is None:
            return f"{self.object}|yaw={self.yaw:g}|elev={e}|t={self.trial}"
        return f"scene={self.scene}|target={self.target}:{self.object}|layout={self.yaw:g}|elev={e}|t={self.trial}"


def fits_together(objects: Sequence, seeds: Sequence[int], area: float) -> bool:
    """Whether :func:`~shapegrasp.sim.scene.clutter_layout` places ``objects`` (SimObjects) into the
    ``area`` with every one of the layout ``seeds``."""
    from shapegrasp.sim.scene import clutter_layout

    try:
        for s in seeds:
            clutter_layout(objects, seed=s, area=area)
    except ConfigError:
        return False
    return True


def clutter_scenes(config: EvalConfig, objects: Sequence[str]) -> list[tuple[str, ...]]:
    """The split's objects shuffled with the seed and grouped into scenes of ``config.clutter``
    that fit into the area: each object joins the first scene with room for it (every layout of
    that scene, one per yaw entry, places it without overlap) or opens a new one. Scenes left short
    are topped up with other objects of the split that fit (they are targets there too)."""
    from shapegrasp.grippers import load_gripper

    n = config.clutter
    if len(objects) < n:
        raise ConfigError(f"clutter scenes of {n} objects need at least {n} objects, {config.objects!r} has {len(objects)}")
    rng = np.random.default_rng(np.random.SeedSequence(int(config.seed) & 0xFFFFFFFF, spawn_key=(0x5CE7E,)))
    order = [objects[i] for i in rng.permutation(len(objects))]
    gripper = load_gripper(config.gripper)
    built = {o: prepare_object(o, gripper, config.rescale, config.fit_fraction)[0] for o in order}

    def room(i: int, members: list[str], o: str) -> bool:
        seeds = [layout_seed(config, i, y) for y in config.yaws]
        return o not in members and len(members) < n and fits_together([built[m] for m in (*members, o)], seeds, config.clutter_area)

    scenes: list[list[str]] = []
    for o in order:
        for i, sc in enumerate(scenes):
            if room(i, sc, o):
                sc.append(o)
                break
        else:
            if not room(len(scenes), [], o):
                raise ConfigError(f"{o!r} does not fit into a {config.clutter_area:.2f} m clutter area on its own")
            scenes.append([o])
    for i, sc in enumerate(scenes):
        for o in order:
            if len(sc) >= n:
                break
            if room(i, sc, o):
                sc.append(o)
    return [tuple(sc) for sc in scenes]


def trial_specs(config: EvalConfig, objects: Sequence[str]) -> list[TrialSpec]:
    """Every trial of the run, ordered by object (clutter: by scene), so a worker keeps its scene."""
    out = []
    elev = [None] if config.view == "full" else list(range(len(config.elevations)))
    if config.scene == "clutter":
        for i, sc in enumerate(clutter_scenes(config, objects)):
            for yaw in config.yaws:
                for k, o in enumerate(sc):
                    for e in elev:
                        for t in range(config.trials):
                            out.append(TrialSpec(o, float(yaw), e, t, scene=i, scene_objects=sc, target=k))
        return out
    for o in objects:
        for yaw in config.yaws:
            for e in elev:
                for t in range(config.trials):
                    out.append(TrialSpec(o, float(yaw), e, t))
    return out


def _seed_sequence(config: EvalConfig, spec: TrialSpec) -> np.random.SeedSequence:
    e = -1 if spec.elevation_index is None else spec.elevation_index
    key = (zlib.crc32(spec.object.encode()), int(round(spec.yaw * 1000)) % (1 << 32), e + 1, spec.trial)
    if spec.scene is not None:
        key = (*key, spec.scene + 1, int(spec.target) + 1)
    return np.random.SeedSequence(entropy=int(config.seed) & 0xFFFFFFFF, spawn_key=key)


def layout_seed(config: EvalConfig, scene: int, yaw: float) -> int:
    """The clutter layout seed of ``scene`` at yaw entry ``yaw``."""
    ss = np.random.SeedSequence(int(config.seed) & 0xFFFFFFFF, spawn_key=(0x1A707, scene, int(round(yaw * 1000)) % (1 << 32)))
    return int(ss.generate_state(1)[0] & 0x7FFFFFFF)


def target_point(points: np.ndarray, instance: np.ndarray, k: int, flying: np.ndarray | None = None) -> np.ndarray | None:
    """Where a user would click on object ``k``: its visible point nearest the centroid of its
    visible points, flying pixels aside (None when none is visible)."""
    own = points[(instance == k) & (True if flying is None else ~flying)]
    if len(own) == 0:
        return None
    c = own.mean(axis=0)
    return own[int(np.argmin(np.einsum("ij,ij->i", own - c, own - c)))].copy()


# ---------------------------------------------------------------------------------------------
# planners


@dataclass(frozen=True)
class LibraryPlanner:
    """The library's planners behind the harness planner signature."""

    method: str  # a registered method for shapegrasp.planners.plan
    device: str = "cpu"  # torch device
    config: Any = None  # the method's config object (None: its defaults)

    def __call__(self, points: np.ndarray, viewpoint: np.ndarray, gripper, seed: int, target: np.ndarray | None = None):
        from shapegrasp.io.prepare import prepare
        from shapegrasp.planners import plan

        planning_input = prepare(points, table="z0", viewpoint=viewpoint, target=target)
        return plan(planning_input, gripper, method=self.method, config=self.config, seed=seed, device=self.device)


def make_planner(config: EvalConfig) -> Planner:
    """The harness planner of an evaluation: its method through :func:`shapegrasp.planners.plan`."""
    return LibraryPlanner(method=config.method, device=config.device, config=config.planner)


def _grasps_of(result) -> list:
    if result is None:
        return []
    if hasattr(result, "grasps"):
        return list(result.grasps)
    return list(result)


# ---------------------------------------------------------------------------------------------
# one trial


def prepare_object(name: str, gripper, rescale: bool = True, fit_fraction: float = 0.8):
    """Load an object and rescale it to fit the gripper; returns ``(object, scale, fits_unscaled)``."""
    obj = load_object(name)
    scale, fits = fit_scale(obj, gripper.max_opening, fit_fraction)
    if not rescale:
        scale = 1.0
    return obj.rescaled(scale), scale, fits


class _Worker:
    """Per-process state: the gripper, the planner and the scene of the current object."""

    def __init__(self, config: EvalConfig, planner: Planner, save_views: Path | None, save_plans: Path | None):
        from shapegrasp.grippers import load_gripper

        self.config = config
        self.planner = planner
        self.gripper = load_gripper(config.gripper)
        self.save_views = save_views
        self.save_plans = save_plans
        self._scene_name: Any = None
        self._scene: Scene | None = None
        self._scene_info: list[dict] = []

    def _object(self, name: str):
        obj, scale, fits = prepare_object(name, self.gripper, self.config.rescale, self.config.fit_fraction)
        info = {"scale": scale, "fits_unscaled": fits, "mass": obj.mass, "split": object_split(name), "category": obj.category}
        return obj, info

    def scene(self, name: str, spec: TrialSpec | None = None) -> tuple[Scene, dict]:
        """The scene of object ``name`` (clutter: of ``spec``'s scene, its target selected) and the target's info."""
        key = name if spec is None or spec.scene is None else ("clutter", spec.scene, spec.scene_objects)
        if key != self._scene_name:
            names = [name] if spec is None or spec.scene is None else list(spec.scene_objects)
            built = [self._object(n) for n in names]
            self._scene = Scene(built[0][0], self.gripper, self.config.sim, neighbours=[b[0] for b in built[1:]])
            self._scene_name = key
            self._scene_info = [b[1] for b in built]
        assert self._scene is not None
        k = 0 if spec is None or spec.target is None else spec.target
        self._scene.select_target(k)
        return self._scene, self._scene_info[k]

    def run(self, spec: TrialSpec) -> dict[str, Any]:
        cfg = self.config
        t_start = time.perf_counter()
        rec: dict[str, Any] = {
            "key": spec.key,
            "object": spec.object,
            "yaw": spec.yaw,
            "elevation_index": spec.elevation_index,
            "trial": spec.trial,
        }
        clutter = spec.scene is not None
        if clutter:
            rec.update(scene=spec.scene, scene_objects=list(spec.scene_objects), target=spec.target)
        try:
            scene, info = self.scene(spec.object, spec)
        except ShapegraspError as e:
            rec.update(success=False, lifted=False, held=False, survived_shake=False, failure="object error", detail=str(e))
            return rec
        rec.update(info)
        ss = _seed_sequence(cfg, spec)
        view_seq, plan_seq = ss.spawn(2)
        rng = np.random.default_rng(view_seq)
        plan_seed = int(plan_seq.generate_state(1)[0] & 0x7FFFFFFF)
        rec["seed"] = plan_seed
        start = None
        if not clutter:
            settled = scene.reset(spec.yaw)
            rec["settled_pose"] = [round(float(v), 6) for v in settled.object_pose]
        else:
            seed = layout_seed(cfg, spec.scene, spec.yaw)
            try:
                start = scene.settle_clutter(seed, cfg.clutter_area)
            except ShapegraspError as e:  # the objects do not fit into the area
                rec.update(success=False, lifted=False, held=False, survived_shake=False, failure="object error", detail=str(e))
                return rec
            scene.select_target(spec.target)
            rec["layout_seed"] = seed
            rec["settled_pose"] = [round(float(v), 6) for v in start.poses[spec.target]]
            settled = start
        rec["settle_time"], rec["settled_at_rest"] = round(float(settled.settle_time), 3), bool(settled.at_rest)
        tp = None
        if cfg.view == "partial":
            cam = cfg.camera
            el = cfg.elevations[spec.elevation_index] + rng.uniform(-cfg.elevation_jitter, cfg.elevation_jitter)
            az = cam.azimuth + rng.uniform(-cfg.azimuth_jitter, cfg.azimuth_jitter)
            dist = cam.distance + rng.uniform(-cfg.distance_jitter, cfg.distance_jitter)
            cam = replace(cam, elevation=float(np.clip(el, -89.0, 90.0)), azimuth=float(az), distance=float(max(dist, 0.15)))
            view = render_depth(scene, cam, seed=rng)
            points, viewpoint, labels = view.points, view.camera_position, view.labels
            rec.update(elevation=round(cam.elevation, 4), azimuth=round(cam.azimuth, 4), distance=round(cam.distance, 4))
            rec["n_points"] = int(len(points))
            if clutter:
                rec["n_object_points"] = int((view.instance == spec.target).sum())
                rec["n_scene_object_points"] = int((labels == 1).sum())
                tp = target_point(points, view.instance, spec.target, view.flying)
                rec["target_point"] = None if tp is None else [round(float(v), 6) for v in tp]
            else:
                rec["n_object_points"] = int((labels == 1).sum())
        else:
            points = full_cloud(scene.object, cfg.full_points, scene.object_pose(), seed=int(rng.integers(1 << 31)))
            labels = np.ones(len(points), dtype=np.int8)
            # No viewpoint: a viewpoint tells the planners the cloud is one depth view seen from
            # there (occlusion rules); a full cloud is not. The robot side is then the default -x.
            viewpoint = None
            rec["n_points"] = rec["n_object_points"] = int(len(points))
        if self.save_views is not None:
            np.savez_compressed(
                self.save_views / f"{key_filename(spec.key)}.npz",
                points=points,
                labels=labels,
                **({} if viewpoint is None else {"viewpoint": viewpoint}),
                **({"instance": view.instance} if clutter else {}),
            )
        if clutter and tp is None:
            rec.update(success=False, lifted=False, held=False, survived_shake=False, n_grasps=0)
            rec.update(failure="target not visible", detail="no point of the target in the view")
            rec["wall_time"] = time.perf_counter() - t_start
            return rec
        t0 = time.perf_counter()
        try:
            if clutter:
                result = self.planner(points, viewpoint, self.gripper, plan_seed, target=tp)
            else:
                result = self.planner(points, viewpoint, self.gripper, plan_seed)
        except ShapegraspError as e:
            rec.update(plan_time=time.perf_counter() - t0, success=False, lifted=False, held=False, survived_shake=False)
            rec.update(failure="planner error", detail=str(e), n_grasps=0)
            rec["wall_time"] = time.perf_counter() - t_start
            return rec
        rec["plan_time"] = time.perf_counter() - t0
        timing = getattr(result, "timing", None) or {}
        rec["plan_timing"] = {k: float(v) for k, v in timing.items() if isinstance(v, (int, float))}
        grasps = _grasps_of(result)
        rec["n_grasps"] = len(grasps)
        if self.save_plans is not None:
            self._save_plan(spec, result, grasps, info)
        if not grasps:
            rec.update(
                success=False, lifted=False, held=False, survived_shake=False, failure="no grasp", detail="the planner returned no grasp"
            )
            rec["wall_time"] = time.perf_counter() - t_start
            return rec
        g = grasps[0]
        rec["grasp"] = {
            "pose": [float(v) for v in g.pose],
            **({"tcp": [float(v) for v in g.tcp]} if getattr(g, "tcp", None) is not None else {}),
            "preshape": g.preshape,
            "joints": {k: float(v) for k, v in g.joints.items()},
            "score": finite(getattr(g, "score", None)),
            "matching_error": finite(getattr(g, "matching_error", None)),
            "com_distance": finite(getattr(g, "com_distance", None)),
            "clearance": finite(getattr(g, "clearance", None)),
            "quality": {k: finite(v) for k, v in (getattr(g, "quality", None) or {}).items()},
        }
        tr = run_trial(scene, np.asarray(g.pose, dtype=np.float64), dict(g.joints), spec.yaw, cfg.trial, start=start, viewpoint=viewpoint)
        rec.update(
            success=tr.success, lifted=tr.lifted, held=tr.held, survived_shake=tr.survived_shake, failure=tr.failure, detail=tr.detail
        )
        if clutter:
            rec.update(neighbour_shift=round(tr.neighbour_shift, 6), neighbour_moved=tr.neighbour_moved)
        rec["sim"] = tr.to_dict()
        if cfg.execute_top > 1:
            # the next ranks, each from the same settled state: how much a better ranking could gain
            top = [{"rank": 0, "success": tr.success, "failure": tr.failure, "score": rec["grasp"]["score"]}]
            for k, gk in enumerate(grasps[1 : cfg.execute_top], start=1):
                tk = run_trial(
                    scene, np.asarray(gk.pose, dtype=np.float64), dict(gk.joints), spec.yaw, cfg.trial, start=start, viewpoint=viewpoint
                )
                top.append(
                    {
                        "rank": k,
                        "success": tk.success,
                        "failure": tk.failure,
                        "score": finite(getattr(gk, "score", None)),
                        "matching_error": finite(getattr(gk, "matching_error", None)),
                        "com_distance": finite(getattr(gk, "com_distance", None)),
                        "clearance": finite(getattr(gk, "clearance", None)),
                        "preshape": gk.preshape,
                        "quality": {q: finite(v) for q, v in (getattr(gk, "quality", None) or {}).items()},
                    }
                )
            rec["top_k"] = top
        rec["wall_time"] = time.perf_counter() - t_start
        return rec

    def _save_plan(self, spec: TrialSpec, result, grasps, info) -> None:
        from shapegrasp.planners.result import PlanResult

        if not isinstance(result, PlanResult):
            result = PlanResult(method=self.config.method, gripper=self.gripper.name, grasps=grasps)
        frame = dict(result.frame)
        frame["harness"] = {"object": spec.object, "yaw": spec.yaw, "scale": info["scale"], "gripper": self.config.gripper}
        if spec.scene is not None:  # the clutter scene, for execute to rebuild and settle it again
            frame["harness"].update(
                scene=spec.scene,
                scene_objects=list(spec.scene_objects),
                target=spec.target,
                scales=[float(i["scale"]) for i in self._scene_info],
                layout_seed=layout_seed(self.config, spec.scene, spec.yaw),
                clutter_area=self.config.clutter_area,
            )
        result = replace(result, frame=frame)
        result.save(self.save_plans / f"{key_filename(spec.key)}.json")


def key_filename(key: str) -> str:
    """The file name of a trial key in ``views/`` and ``plans/`` (characters a file system might not take replaced)."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in key)


_WORKER: _Worker | None = None
_WORKER_ERROR: BaseException | None = None


def _init_worker(config: EvalConfig, planner: Planner, save_views, save_plans, threads: int) -> None:
    # An initializer that raises makes multiprocessing.Pool respawn workers forever; keep the
    # error and raise it from the first task instead, so that it reaches the parent.
    global _WORKER, _WORKER_ERROR
    try:
        import mujoco
        import torch

        # Unstable trials are recorded as such; MuJoCo's stderr warnings would only garble the
        # parent's progress bar (its warning counters, which the harness reads, still count).
        mujoco.set_mju_user_warning(lambda msg: None)

        torch.set_num_threads(max(1, threads))
        _WORKER = _Worker(config, planner, save_views, save_plans)
    except BaseException as e:  # noqa: BLE001 - re-raised in _run_in_worker
        _WORKER_ERROR = e


def _run_in_worker(spec: TrialSpec) -> dict[str, Any]:
    if _WORKER is None:
        raise _WORKER_ERROR if _WORKER_ERROR is not None else RuntimeError("eval worker not initialised")
    return _WORKER.run(spec)


# ---------------------------------------------------------------------------------------------
# the run


def read_records(path: str | Path, repair: bool = False, key: str = "key") -> list[dict[str, Any]]:
    """Finished trials in a ``trials.jsonl`` (records holding ``key``); a trailing partial line is
    ignored (and cut if ``repair``)."""
    path = Path(path)
    if not path.is_file():
        return []
    raw = path.read_bytes()
    records: list[dict[str, Any]] = []
    good_end = 0
    pos = 0
    while pos < len(raw):
        nl = raw.find(b"\n", pos)
        if nl < 0:
            break  # no newline: a line cut by a kill
        line = raw[pos:nl]
        try:
            rec = json.loads(line)
            if isinstance(rec, dict) and key in rec:
                records.append(rec)
        except (json.JSONDecodeError, UnicodeDecodeError):
            if nl == len(raw) - 1:
                break  # a damaged last line
        good_end = nl + 1
        pos = nl + 1
    if repair and good_end < len(raw):
        with open(path, "r+b") as f:
            f.truncate(good_end)
    return records


def check_run_file(out: Path, identity: dict[str, Any], objects: list[str], version: int = RUN_VERSION, **extra: Any) -> None:
    """Record a resumable run's effective configuration in ``out/run.json``, or, when the folder
    already holds one, refuse (one-line :class:`ConfigError` naming the settings that differ) unless
    it is the same run: same ``identity`` (every setting, defaults included) and object list."""
    run_path = out / "run.json"
    if run_path.is_file():
        try:
            old = json.loads(run_path.read_text())
        except (json.JSONDecodeError, OSError):
            old = None
        if old is not None:
            oc = old.get("config", {})
            diff = sorted(k for k in set(identity) | set(oc) if identity.get(k) != oc.get(k))
            if old.get("objects") != objects:
                diff.append("objects (resolved list)")
            if diff:
                raise ConfigError(f"{out} holds results of a different run (differs in: {', '.join(diff)}); use another --out directory")
            return
    run_path.write_text(json.dumps({"version": version, **extra, "config": identity, "objects": objects}, indent=2))


def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def run_eval(
    config: EvalConfig,
    out_dir: str | Path,
    planner: Planner | None = None,
    workers: int | None = None,
    progress: bool = True,
    max_new_trials: int | None = None,
    save_views: bool = False,
    save_plans: bool = False,
) -> dict[str, Any]:
    """Run (or resume) an evaluation and write its summary.

    Args:
        config: the run's settings.
        out_dir: output directory (created; resumed when it holds the same run).
        planner: ``planner(points, viewpoint, gripper, seed)``; None: :func:`make_planner` of
            ``config.method``.
        workers: processes (None: every core this process may use; 1: in this process).
        progress: tqdm progress bar on stderr.
        max_new_trials: stop after this many new trials (None: all) — a budget for partial runs.
        save_views: also write each trial's cloud to ``views/KEY.npz``.
        save_plans: also write each trial's planner result to ``plans/KEY.json`` (for ``execute``).

    Returns:
        The summary (see :func:`shapegrasp.reports.summary.summarize`).
    """
    from tqdm import tqdm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    objects = resolve_objects(config.objects)
    check_run_file(out, config.identity(), objects)
    # Broken files (random_urdfs/168 has only NaN vertices; a user's mesh in millimetres) are
    # skipped and reported, not scored: one bad file does not stop a batch. With none left, say why.
    skipped: dict[str, str] = {}
    for name in objects:
        try:
            load_object(name)
        except ShapegraspError as e:
            skipped[name] = str(e)
    runnable = [o for o in objects if o not in skipped]
    if not runnable:
        raise ObjectError(f"none of the {len(objects)} objects can be loaded ({next(iter(skipped.values()))})")
    planner = planner if planner is not None else make_planner(config)
    from shapegrasp.grippers import load_gripper

    load_gripper(config.gripper)  # fail here, not in every worker, on a bad gripper (and build its cache once)
    trials_path = out / "trials.jsonl"
    done = read_records(trials_path, repair=True)
    done_keys = {r["key"] for r in done}
    todo = [s for s in trial_specs(config, runnable) if s.key not in done_keys]
    if max_new_trials is not None:
        todo = todo[: max(0, max_new_trials)]
    views_dir = out / "views" if save_views else None
    plans_dir = out / "plans" if save_plans else None
    for d in (views_dir, plans_dir):
        if d is not None:
            d.mkdir(exist_ok=True)
    n_workers = _default_workers() if workers is None else max(1, int(workers))
    n_workers = min(n_workers, max(1, len(todo)))
    records = list(done)
    total = len(done) + len(todo)
    meta = {
        "gripper": config.gripper,
        "objects": config.objects,
        "n_objects": len(runnable),
        "skipped_objects": skipped,
        "method": config.method,
        "view": config.view,
        "trials": config.trials,
        "yaws": list(config.yaws),
        "elevations": list(config.elevations) if config.view == "partial" else None,
        "seed": config.seed,
        "rescale": config.rescale,
        "device": config.device,
        "workers": n_workers,
        "scene": config.scene,
        "clutter": config.clutter if config.scene == "clutter" else None,
        "sensor": config.camera.sensor,
    }
    bar = tqdm(total=total, initial=len(done), disable=not progress, desc=f"eval {config.method}", unit="trial", dynamic_ncols=True)
    try:
        with open(trials_path, "a", encoding="utf-8") as f:

            def emit(rec: dict[str, Any]) -> None:
                f.write(dumps(rec) + "\n")
                f.flush()
                records.append(rec)
                bar.update(1)
                ok = sum(1 for r in records if r.get("success"))
                bar.set_postfix(success=f"{ok / len(records):.2f}")

            if not todo:
                pass
            elif n_workers == 1:
                worker = _Worker(config, planner, views_dir, plans_dir)
                for spec in todo:
                    emit(worker.run(spec))
            else:
                threads = max(1, _default_workers() // n_workers)
                methods = mp.get_all_start_methods()
                ctx = mp.get_context("forkserver" if "forkserver" in methods else "spawn")
                with ctx.Pool(n_workers, initializer=_init_worker, initargs=(config, planner, views_dir, plans_dir, threads)) as pool:
                    for rec in pool.imap_unordered(_run_in_worker, todo, chunksize=1):
                        emit(rec)
    except BaseException:
        bar.close()
        write_summary(records, out, meta)  # what finished is summarised; a rerun resumes
        raise
    bar.close()
    return write_summary(records, out, meta)
