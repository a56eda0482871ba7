"""Table clearing runs: pick objects off a cluttered table one by one until it is empty.

A clearing scene is ``clutter`` objects drawn (seeded) from a split, laid out in a square of the
table and settled (:meth:`~shapegrasp.sim.scene.Scene.settle_clutter`). Then, repeatedly:

1. render a depth view of what is on the table (:func:`~shapegrasp.sim.camera.render_depth`,
   cropped to the clutter area; the realistic sensor by default);
2. plan for every object cluster in one call — the default planner runs
   ``shapegrasp.io.prepare.prepare_objects(points, table="z0", viewpoint=...)`` (one
   :class:`~shapegrasp.io.prepare.PlanningInput` per segmented cluster, the neighbours in its
   collision cloud) and :func:`shapegrasp.planners.plan` on each;
3. execute the single best-scoring top-1 grasp over all clusters (``Grasp.score``, higher is
   better); right after a failed pick, clusters more than ``avoid_last_failure`` (3 cm) from the
   failed one go first, when there are any (a robot tries another object before it retries the
   one that slipped). The trial's target is the object most of that cluster's points lie on (each cluster
   point takes the instance label of the nearest view point); the hand touching any other object
   too hard fails the trial ("collision with neighbour", :func:`~shapegrasp.sim.trial.run_trial`);
4. a held object (trial success) is removed from the table; otherwise the post-trial state is kept
   (objects may have been pushed or dropped). The hand is parked and the objects settle again.

A scene stops when the table is empty ("cleared"), after ``max_failures`` failed picks in a row,
or after ``attempts_per_object × clutter`` attempts. Metrics: completion rate (scenes cleared),
picks per object (attempts per removed object), success per pick (removed / attempts).

Output directory: ``run.json`` (the effective configuration, defaults included; a rerun with other
settings is refused), ``scenes.jsonl`` (one line per finished scene, appended and flushed: a rerun
resumes without repeating a scene), ``summary.json``, ``summary.md`` and ``clearing.png``. Scenes
run in parallel over worker processes (forkserver/spawn); every random choice derives from
``(seed, scene index)``, so results do not depend on the worker count.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from shapegrasp.data.objects import load_object, resolve_objects
from shapegrasp.errors import ConfigError, ObjectError, ShapegraspError
from shapegrasp.jsonsafe import dumps, finite
from shapegrasp.pipelines.eval import _default_workers, check_run_file, gripper_ranking, prepare_object, read_records
from shapegrasp.sim.camera import CameraConfig, render_depth
from shapegrasp.sim.scene import HARNESS_VERSION, Scene, SimConfig
from shapegrasp.sim.trial import TrialConfig, run_trial

__all__ = [
    "ClearConfig",
    "ClusterPlan",
    "LibraryClearPlanner",
    "ClearPlanner",
    "clear_scene",
    "run_clear",
    "summarize_clearing",
    "scene_objects",
    "read_records_scenes",
]

RUN_VERSION = 1


def _overview_camera() -> CameraConfig:
    return CameraConfig(elevation=50.0, distance=0.75)  # sees the whole 0.40 m area from the robot side


@dataclass(frozen=True)
class ClearConfig:
    """One clearing run (everything that decides its results; workers and paths are not here)."""

    gripper: str = "franka"  # built-in name or description file
    objects: str = "household-val"  # split name or comma-separated names/paths, drawn from per scene
    clutter: int = 5  # objects per scene (2..6)
    scenes: int = 20  # scenes to clear
    method: str = "as-icp"  # a registered planner method
    planner: Any = None  # the method's config (an instance of its config class, a mapping or None)
    seed: int = 0  # root seed of every random choice
    area: float = 0.40  # m, side of the square clutter area (centred at the origin)
    rescale: bool = False  # scale objects to fit the gripper (household objects: no, as in eval's lead benchmark)
    fit_fraction: float = 0.8  # rescaled narrowest horizontal width = this × gripper max opening
    max_failures: int = 2  # failed picks in a row that end a scene
    attempts_per_object: int = 2  # a scene ends after this × clutter attempts
    avoid_last_failure: float = 0.03  # m: after a failed pick, prefer clusters farther than this from the failed one (0: off)
    elevation_jitter: float = 5.0  # deg, uniform ± around the camera elevation per attempt
    azimuth_jitter: float = 15.0  # deg, uniform ± around the camera azimuth per attempt
    distance_jitter: float = 0.05  # m, uniform ± around the camera distance per attempt
    device: str = "cpu"  # planner device (not part of the run identity)
    camera: CameraConfig = field(default_factory=_overview_camera)
    sim: SimConfig = field(default_factory=SimConfig)
    trial: TrialConfig = field(default_factory=TrialConfig)

    def __post_init__(self) -> None:
        if not 2 <= self.clutter <= 6:
            raise ConfigError(f"clutter must be 2..6 objects per scene, got {self.clutter}")
        if self.scenes < 1:
            raise ConfigError(f"scenes must be >= 1, got {self.scenes}")
        if self.area <= 0:
            raise ConfigError(f"area must be positive, got {self.area}")
        if self.max_failures < 1 or self.attempts_per_object < 1:
            raise ConfigError("max_failures and attempts_per_object must be >= 1")
        from shapegrasp.grippers.description import load_description
        from shapegrasp.planners.registry import REGISTRY

        # the gripper's own planner options under the run's: the recorded config is the one planned with
        object.__setattr__(self, "planner", REGISTRY.get(self.method).config(self.planner, load_description(self.gripper)))

    @property
    def max_attempts(self) -> int:
        return self.attempts_per_object * self.clutter

    def identity(self) -> dict[str, Any]:
        """The settings that define the run's results (compared on resume), defaults included."""
        d = asdict(self)
        d.pop("device")
        d["gripper_ranking"] = gripper_ranking(self.gripper)
        d["harness"] = HARNESS_VERSION
        return json.loads(json.dumps(d))


# ---------------------------------------------------------------------------------------------
# planners


@dataclass
class ClusterPlan:
    """The plan for one object cluster of a view."""

    points: np.ndarray  # (M, 3) the cluster's points, cloud (harness) frame
    grasps: list  # ranked grasps (best first), poses in the cloud frame
    plan_time: float = 0.0  # s


ClearPlanner = Callable[[np.ndarray, np.ndarray, Any, int], list[ClusterPlan]]  # (points, viewpoint, gripper, seed)


@dataclass(frozen=True)
class LibraryClearPlanner:
    """Every cluster of ``prepare_objects`` planned with :func:`shapegrasp.planners.plan`."""

    method: str
    device: str = "cpu"
    config: Any = None

    def __call__(self, points: np.ndarray, viewpoint: np.ndarray, gripper, seed: int) -> list[ClusterPlan]:
        from shapegrasp.io.prepare import prepare_objects
        from shapegrasp.planners import plan

        try:
            inputs = prepare_objects(points, table="z0", viewpoint=viewpoint)
        except ShapegraspError:  # nothing left on the table that is large enough to plan for
            return []
        out = []
        for i, inp in enumerate(inputs):
            t0 = time.perf_counter()
            try:
                res = plan(inp, gripper, method=self.method, config=self.config, seed=(seed + i) & 0x7FFFFFFF, device=self.device)
                grasps = list(res.grasps)
            except ShapegraspError:
                grasps = []
            out.append(ClusterPlan(points=inp.to_cloud(inp.object_points), grasps=grasps, plan_time=time.perf_counter() - t0))
        return out


# ---------------------------------------------------------------------------------------------
# one scene


def scene_objects(config: ClearConfig, objects: Sequence[str], index: int, built: dict | None = None) -> list[str]:
    """The objects of scene ``index``: distinct objects of the split in a seeded random order,
    each kept when it still fits into the area beside those already drawn (the scene's layout
    places them all without overlap), until there are ``clutter`` of them.

    ``built``: :func:`~shapegrasp.pipelines.eval.prepare_object` results by name (the objects
    loaded and, with ``rescale``, scaled as the scene will use them), filled as objects are loaded."""
    from shapegrasp.grippers import load_gripper
    from shapegrasp.pipelines.eval import fits_together

    if len(objects) < config.clutter:
        raise ConfigError(
            f"scenes of {config.clutter} objects need at least {config.clutter} objects, {config.objects!r} has {len(objects)}"
        )
    built = {} if built is None else built
    gripper = None
    seed = _layout_seed(config, index)
    for draw in range(8):  # large objects drawn first can leave no room for the rest: draw again
        rng = np.random.default_rng(np.random.SeedSequence(int(config.seed) & 0xFFFFFFFF, spawn_key=(0xC1EA, index, 0, draw)))
        names: list[str] = []
        for i in rng.permutation(len(objects)):
            o = objects[int(i)]
            if o not in built:
                gripper = gripper or load_gripper(config.gripper)
                built[o] = prepare_object(o, gripper, config.rescale, config.fit_fraction)
            if fits_together([built[m][0] for m in (*names, o)], [seed], config.area):
                names.append(o)
                if len(names) == config.clutter:
                    return names
    raise ConfigError(f"no {config.clutter} objects of {config.objects!r} fit together into a {config.area:.2f} m clutter area")


def _layout_seed(config: ClearConfig, index: int) -> int:
    ss = np.random.SeedSequence(int(config.seed) & 0xFFFFFFFF, spawn_key=(0xC1EA, index, 1))
    return int(ss.generate_state(1)[0] & 0x7FFFFFFF)


def _score(g) -> float:
    s = getattr(g, "score", None)
    return float(s) if s is not None and math.isfinite(float(s)) else -math.inf


def _assign(cluster: np.ndarray, points: np.ndarray, instance: np.ndarray) -> int | None:
    """The object most of ``cluster``'s points lie on: each takes the instance of its nearest view point."""
    from scipy.spatial import cKDTree

    on_obj = instance >= 0
    if not on_obj.any() or len(cluster) == 0:
        return None
    _, idx = cKDTree(points[on_obj]).query(np.asarray(cluster, dtype=np.float64))
    votes = np.bincount(instance[on_obj][idx].astype(np.int64))
    return int(np.argmax(votes))


def clear_scene(
    config: ClearConfig, index: int, objects: Sequence[str], planner: ClearPlanner, gripper, loaded: dict | None = None
) -> dict[str, Any]:
    """Clear scene ``index`` (see the module docstring); returns its ``scenes.jsonl`` record.

    ``loaded``: objects already prepared, by name (:func:`scene_objects`' ``built``; a worker keeps
    one across its scenes)."""
    t_start = time.perf_counter()
    loaded = {} if loaded is None else loaded
    names = scene_objects(config, objects, index, loaded)
    rec: dict[str, Any] = {"scene": index, "objects": names}
    built = [loaded[n] for n in names]
    rec["scales"] = [b[1] for b in built]
    scene = Scene(built[0][0], gripper, config.sim, neighbours=[b[0] for b in built[1:]])
    layout_seed = _layout_seed(config, index)
    rec["layout_seed"] = layout_seed
    st = scene.settle_clutter(layout_seed, config.area)
    rec["settled"] = {"at_rest": st.at_rest, "stable": st.stable, "time": round(st.settle_time, 4)}
    attempts: list[dict[str, Any]] = []
    fails = 0
    stop = None
    failed_at: np.ndarray | None = None  # (2,) where the last failed pick's cluster was (table plane)
    while True:
        on = [k for k in range(scene.n_objects) if scene.on_table(k)]
        if not on:
            stop = "cleared"
            break
        if fails >= config.max_failures:
            stop = f"{config.max_failures} failed picks in a row"
            break
        if len(attempts) >= config.max_attempts:
            stop = "attempt budget"
            break
        a = len(attempts)
        view_seq, plan_seq = np.random.SeedSequence(int(config.seed) & 0xFFFFFFFF, spawn_key=(0xC1EA, index, 2, a)).spawn(2)
        rng = np.random.default_rng(view_seq)
        plan_seed = int(plan_seq.generate_state(1)[0] & 0x7FFFFFFF)
        cam = config.camera
        el = cam.elevation + rng.uniform(-config.elevation_jitter, config.elevation_jitter)
        az = cam.azimuth + rng.uniform(-config.azimuth_jitter, config.azimuth_jitter)
        dist = cam.distance + rng.uniform(-config.distance_jitter, config.distance_jitter)
        cam = replace(cam, elevation=float(np.clip(el, -89.0, 90.0)), azimuth=float(az), distance=float(max(dist, 0.15)))
        scene.park_hand()
        view = render_depth(scene, cam, seed=rng)
        att: dict[str, Any] = {"attempt": a, "on_table": len(on), "n_points": int(len(view.points)), "seed": plan_seed}
        t0 = time.perf_counter()
        try:
            clusters = planner(view.points, view.camera_position, gripper, plan_seed)
        except ShapegraspError as e:
            clusters, att["detail"] = [], str(e)
        att["plan_time"] = round(time.perf_counter() - t0, 4)
        att["clusters"] = len(clusters)
        candidates = [c for c in clusters if c.grasps]
        if failed_at is not None and config.avoid_last_failure > 0:
            # a robot that just failed on an object tries another one first, if there is one
            others = [c for c in candidates if np.linalg.norm(c.points[:, :2].mean(axis=0) - failed_at) > config.avoid_last_failure]
            candidates = others or candidates
        best = max(((c, c.grasps[0]) for c in candidates), key=lambda cg: _score(cg[1]), default=None)
        target = None if best is None else _assign(best[0].points, view.points, view.instance)
        if best is None or target is None:
            att.update(success=False, failure="no grasp" if best is None else "no target", target=None)
            att.setdefault("detail", "no cluster with a grasp" if best is None else "the cluster lies on no object")
            attempts.append(att)
            fails += 1
            continue
        cluster, g = best
        scene.select_target(target)
        start = scene.snapshot()
        tr = run_trial(
            scene, np.asarray(g.pose, dtype=np.float64), dict(g.joints), config=config.trial, start=start, viewpoint=view.camera_position
        )
        att.update(
            target=target,
            target_object=names[target],
            score=finite(getattr(g, "score", None)),
            preshape=g.preshape,
            success=tr.success,
            failure=tr.failure,
            detail=tr.detail,
            neighbour_shift=round(tr.neighbour_shift, 6),
            neighbour_moved=tr.neighbour_moved,
            sim_time=round(tr.sim_time, 4),
        )
        if tr.failure == "unstable simulation" or not np.isfinite(scene.data.qpos).all():
            scene.restore(start)  # an exploded state is no table to go on with: back to before the trial
        elif tr.success:
            scene.remove_object(target)
        scene.park_hand()
        scene.settle_in_place()
        attempts.append(att)
        fails = 0 if tr.success else fails + 1
        failed_at = None if tr.success else cluster.points[:, :2].mean(axis=0)
    picks = sum(1 for x in attempts if x["success"])
    rec.update(
        attempts=attempts,
        n_attempts=len(attempts),
        picks=picks,
        objects_left=sum(1 for k in range(scene.n_objects) if scene.on_table(k)),
        cleared=stop == "cleared",
        stop=stop,
        failures=dict(Counter(x["failure"] for x in attempts if not x["success"])),
        wall_time=round(time.perf_counter() - t_start, 3),
    )
    return rec


# ---------------------------------------------------------------------------------------------
# workers


_WORKER: tuple | None = None
_WORKER_ERROR: BaseException | None = None


def _init_worker(config: ClearConfig, objects: list[str], planner: ClearPlanner, threads: int) -> None:
    global _WORKER, _WORKER_ERROR
    try:
        import mujoco
        import torch

        from shapegrasp.grippers import load_gripper

        mujoco.set_mju_user_warning(lambda msg: None)
        torch.set_num_threads(max(1, threads))
        _WORKER = (config, objects, planner, load_gripper(config.gripper), {})
    except BaseException as e:  # noqa: BLE001 - re-raised in _run_in_worker
        _WORKER_ERROR = e


def _run_in_worker(index: int) -> dict[str, Any]:
    if _WORKER is None:
        raise _WORKER_ERROR if _WORKER_ERROR is not None else RuntimeError("clear worker not initialised")
    config, objects, planner, gripper, loaded = _WORKER
    return clear_scene(config, index, objects, planner, gripper, loaded)


# ---------------------------------------------------------------------------------------------
# the run


def summarize_clearing(records: list[dict[str, Any]], meta: dict[str, Any] | None = None) -> dict[str, Any]:
    """Per scene and overall: completion rate, picks per object, success per pick, failures."""
    recs = sorted(records, key=lambda r: r["scene"])
    n = len(recs)
    attempts = sum(r["n_attempts"] for r in recs)
    removed = sum(r["picks"] for r in recs)
    objects = sum(len(r["objects"]) for r in recs)
    all_att = [a for r in recs for a in r["attempts"]]
    return {
        "meta": meta or {},
        "scenes": n,
        "cleared": sum(1 for r in recs if r["cleared"]),
        "completion_rate": sum(1 for r in recs if r["cleared"]) / n if n else float("nan"),
        "objects": objects,
        "removed": removed,
        "removed_rate": removed / objects if objects else float("nan"),
        "attempts": attempts,
        "picks_per_object": attempts / removed if removed else float("nan"),
        "success_per_pick": removed / attempts if attempts else float("nan"),
        "failures": dict(Counter(a["failure"] for a in all_att if not a["success"])),
        "neighbour_moved": sum(1 for a in all_att if a.get("neighbour_moved")),
        "stops": dict(Counter(r["stop"] for r in recs)),
        "per_scene": [
            {
                "scene": r["scene"],
                "objects": len(r["objects"]),
                "attempts": r["n_attempts"],
                "picks": r["picks"],
                "objects_left": r["objects_left"],
                "cleared": r["cleared"],
                "stop": r["stop"],
                "failures": r["failures"],
            }
            for r in recs
        ],
    }


def _markdown(s: dict[str, Any]) -> str:
    m = s["meta"]
    f = lambda x: "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.3f}"  # noqa: E731
    lines = [
        f"# Table clearing: {m.get('method', '?')} on {m.get('objects', '?')} with {m.get('gripper', '?')}",
        "",
        f"{s['scenes']} scenes of {m.get('clutter')} objects, sensor {m.get('sensor')}, seed {m.get('seed')}",
        "",
        f"**Completion rate {s['cleared']}/{s['scenes']} = {f(s['completion_rate'])}**; removed {s['removed']}/{s['objects']} objects; "
        f"picks per object {f(s['picks_per_object'])}; success per pick {f(s['success_per_pick'])}",
        "",
        "## Failed picks",
        "",
        "| outcome | attempts |",
        "| --- | ---: |",
    ]
    for k, v in sorted(s["failures"].items(), key=lambda kv: -kv[1]):
        lines.append(f"| {k} | {v} |")
    lines += ["", "## Scenes", "", "| scene | attempts | picks | left | stop |", "| ---: | ---: | ---: | ---: | --- |"]
    for r in s["per_scene"]:
        lines.append(f"| {r['scene']} | {r['attempts']} | {r['picks']} | {r['objects_left']} | {r['stop']} |")
    return "\n".join(lines) + "\n"


def _plot(s: dict[str, Any], records: list[dict[str, Any]], path: Path) -> None:
    from shapegrasp.reports.plots import pyplot, save

    plt = pyplot()
    per = s["per_scene"]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(max(8.0, 0.35 * len(per) + 5.0), 3.6), gridspec_kw={"width_ratios": [3, 2]})
    x = np.arange(len(per))
    ax1.bar(x, [r["picks"] for r in per], color="tab:green", label="removed")
    ax1.bar(x, [r["objects_left"] for r in per], bottom=[r["picks"] for r in per], color="tab:gray", label="left")
    ax1.set_xticks(x)
    ax1.set_xticklabels([str(r["scene"]) for r in per], fontsize=7)
    ax1.set_xlabel("scene")
    ax1.set_ylabel("objects")
    ax1.set_title(f"objects removed per scene (completion {s['cleared']}/{s['scenes']})")
    ax1.legend(fontsize=8)
    out = Counter("success" if a["success"] else a["failure"] for r in records for a in r["attempts"])
    keys = sorted(out, key=lambda k: (k != "success", -out[k]))
    ax2.barh(range(len(keys)), [out[k] for k in keys], color=["tab:green" if k == "success" else "tab:red" for k in keys])
    ax2.set_yticks(range(len(keys)))
    ax2.set_yticklabels(keys, fontsize=8)
    ax2.invert_yaxis()
    ax2.set_xlabel("attempts")
    ax2.set_title("attempt outcomes")
    fig.tight_layout()
    save(fig, path, tight_box=False)


def _write_summary(records: list[dict[str, Any]], out: Path, meta: dict[str, Any]) -> dict[str, Any]:
    s = summarize_clearing(records, meta)
    (out / "summary.json").write_text(dumps(s, indent=2))
    (out / "summary.md").write_text(_markdown(s))
    if records:
        _plot(s, records, out / "clearing.png")
    return s


def run_clear(
    config: ClearConfig,
    out_dir: str | Path,
    planner: ClearPlanner | None = None,
    workers: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run (or resume) a clearing run and write its summary.

    Args:
        config: the run's settings.
        out_dir: output directory (created; resumed when it holds the same run).
        planner: ``planner(points, viewpoint, gripper, seed) -> [ClusterPlan]``; None:
            :class:`LibraryClearPlanner` of ``config.method``.
        workers: processes (None: every core this process may use; 1: in this process).
        progress: tqdm progress bar over scenes on stderr.

    Returns:
        The summary (the content of ``summary.json``).
    """
    from tqdm import tqdm

    from shapegrasp.grippers import load_gripper

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    objects = resolve_objects(config.objects)
    check_run_file(out, config.identity(), objects, version=RUN_VERSION, kind="clear")
    runnable, first_error = [], ""
    for name in objects:
        try:
            load_object(name)
            runnable.append(name)
        except ShapegraspError as e:  # broken files are not drawn
            first_error = first_error or str(e)
    if not runnable:
        raise ObjectError(f"none of the {len(objects)} objects can be loaded ({first_error})")
    if planner is None:
        planner = LibraryClearPlanner(method=config.method, device=config.device, config=config.planner)
    gripper = load_gripper(config.gripper)
    path = out / "scenes.jsonl"
    done = read_records_scenes(path)
    done_idx = {r["scene"] for r in done}
    todo = [i for i in range(config.scenes) if i not in done_idx]
    records = list(done)
    n_workers = _default_workers() if workers is None else max(1, int(workers))
    n_workers = min(n_workers, max(1, len(todo)))
    meta = {
        "gripper": config.gripper,
        "objects": config.objects,
        "method": config.method,
        "clutter": config.clutter,
        "scenes": config.scenes,
        "seed": config.seed,
        "sensor": config.camera.sensor,
        "area": config.area,
        "rescale": config.rescale,
        "device": config.device,
        "workers": n_workers,
        "objects_available": len(runnable),
    }
    bar = tqdm(
        total=config.scenes, initial=len(done), disable=not progress, desc=f"clear {config.method}", unit="scene", dynamic_ncols=True
    )
    try:
        with open(path, "a", encoding="utf-8") as f:

            def emit(rec: dict[str, Any]) -> None:
                f.write(dumps(rec) + "\n")
                f.flush()
                records.append(rec)
                bar.update(1)
                bar.set_postfix(cleared=f"{sum(r['cleared'] for r in records)}/{len(records)}")

            if not todo:
                pass
            elif n_workers == 1:
                loaded: dict = {}
                for i in todo:
                    emit(clear_scene(config, i, runnable, planner, gripper, loaded))
            else:
                threads = max(1, _default_workers() // n_workers)
                methods = mp.get_all_start_methods()
                ctx = mp.get_context("forkserver" if "forkserver" in methods else "spawn")
                with ctx.Pool(n_workers, initializer=_init_worker, initargs=(config, runnable, planner, threads)) as pool:
                    for rec in pool.imap_unordered(_run_in_worker, todo, chunksize=1):
                        emit(rec)
    except BaseException:
        bar.close()
        _write_summary(records, out, meta)
        raise
    bar.close()
    return _write_summary(records, out, meta)


def read_records_scenes(path: str | Path) -> list[dict[str, Any]]:
    """Finished scenes in a ``scenes.jsonl`` (a trailing partial line is cut)."""
    return read_records(path, repair=True, key="scene")
