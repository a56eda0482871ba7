"""Training data for the energy model (thesis §5.3.1): partial views, proposed grasps, labels.

For each object: the object settles at 4 yaw orientations × 2 camera elevations; each of these 8
views is rendered by ray casting, and ``grasps_per_view`` grasps are proposed, executed in the
harness and labelled. The proposals come from several sources in fixed shares (``sources``): the
planners (AS-ICP, SGD-ICP, the antipodal baseline; all their collision-free candidates, not only
the best) and ``perturb``, random perturbations of the view's successful grasps (or, where none
held, of its best-ranked ones), so that positives and hard negatives both come from the places a
planner actually visits.

The HDF5 file (layout in docs/DATASET.md) has one group per object and view. Work is done per
view by worker processes (or Ray tasks with ``ray_address``); only the main process writes, one
complete view group at a time, and marks it complete last. A killed run therefore leaves every
finished view intact and at most some unmarked groups, which the next run deletes and redoes:
nothing finished is lost and nothing is duplicated.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
import zlib
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from tqdm import tqdm

from shapegrasp.errors import ConfigError, InputFileError, ShapegraspError
from shapegrasp.pipelines.dataset import DATASET_FORMAT

__all__ = ["DatagenConfig", "ViewTask", "view_tasks", "run_view", "generate", "completed_views"]


@dataclass(frozen=True)
class DatagenConfig:
    """What a dataset is made of (recorded in the file; a resumed run must match it)."""

    gripper: str = "franka"
    yaws: tuple[float, ...] = (0.0, 90.0, 180.0, 270.0)  # deg, object orientations (§5.3.1)
    elevations: tuple[float, ...] = (20.0, 50.0)  # deg, two camera elevations (§5.3.1)
    grasps_per_view: int = 30  # grasps executed and labelled per view
    top_fraction: float = 0.5  # of a planner's share, this part are its best; the rest a random draw of the others
    # (source, share of grasps_per_view): planner names or "perturb" (§5.3.1 used AS-ICP alone)
    sources: tuple[tuple[str, float], ...] = (("as-icp", 0.35), ("sgd-icp", 0.15), ("antipodal", 0.15), ("perturb", 0.35))
    planner_config: dict = field(default_factory=dict)  # overrides of every planner's config (keys a planner lacks are left out)
    perturb_translation: float = 0.015  # m: perturbed TCPs move up to this far along each axis of the grasp frame
    perturb_rotation: float = 15.0  # deg: and turn about a random axis through the TCP by up to this much
    seed: int = 0
    rescale: bool = True  # scale objects to fit the gripper, as the harness does
    fit_fraction: float = 0.8

    def identity(self) -> dict[str, Any]:
        d = asdict(self)
        d["yaws"] = [float(v) for v in self.yaws]
        d["elevations"] = [float(v) for v in self.elevations]
        d["sources"] = [[str(k), float(v)] for k, v in self.sources]
        from shapegrasp.sim.scene import HARNESS_VERSION

        d["harness"] = HARNESS_VERSION
        return json.loads(json.dumps(d))

    def budget(self) -> list[tuple[str, int]]:
        """Grasps per view of each source: the shares of ``grasps_per_view``, rounded so they add up."""
        total = sum(v for _, v in self.sources)
        out, used = [], 0
        for i, (name, share) in enumerate(self.sources):
            n = self.grasps_per_view - used if i == len(self.sources) - 1 else int(round(self.grasps_per_view * share / total))
            n = max(min(n, self.grasps_per_view - used), 0)
            out.append((name, n))
            used += n
        return out

    def validate(self) -> None:
        from shapegrasp.planners.registry import REGISTRY

        known = set(REGISTRY.names()) | {PERTURB}
        for name, share in self.sources:
            if name not in known:
                raise ConfigError(f"unknown grasp source {name!r}; known: {', '.join(sorted(known))}")
            if not share >= 0:
                raise ConfigError(f"the share of {name} must be >= 0, got {share}")
        if not self.sources or sum(v for _, v in self.sources) <= 0:
            raise ConfigError("no grasp source has a positive share")
        if self.grasps_per_view < 1:
            raise ConfigError(f"grasps per view must be >= 1, got {self.grasps_per_view}")


PERTURB = "perturb"  # the source name of perturbed successful grasps


@dataclass(frozen=True)
class ViewTask:
    object: str
    yaw: float
    elevation_index: int

    @property
    def key(self) -> str:
        return f"yaw{self.yaw:g}_elev{self.elevation_index}"


def view_tasks(cfg: DatagenConfig, objects: list[str]) -> list[ViewTask]:
    return [ViewTask(o, float(y), e) for o in objects for y in cfg.yaws for e in range(len(cfg.elevations))]


def _group_name(obj: str) -> str:
    return obj.replace("/", "__")


# ---------------------------------------------------------------------------------------------
# one view (runs in a worker)

_STATE: dict[str, Any] = {}


def run_view(cfg: DatagenConfig, task: ViewTask) -> dict[str, Any]:
    """Render, plan and execute one view; returns plain arrays and attributes for the file."""
    from shapegrasp.grippers import load_gripper
    from shapegrasp.io.prepare import prepare
    from shapegrasp.pipelines.eval import prepare_object
    from shapegrasp.planners import plan
    from shapegrasp.sim.camera import CameraConfig, render_depth
    from shapegrasp.sim.scene import Scene
    from shapegrasp.sim.trial import run_trial

    t0 = time.perf_counter()
    gripper = _STATE.get("gripper")
    if gripper is None or gripper.name != load_gripper(cfg.gripper).name:
        gripper = _STATE["gripper"] = load_gripper(cfg.gripper)
    if _STATE.get("object") != task.object:
        try:
            obj, scale, fits = prepare_object(task.object, gripper, cfg.rescale, cfg.fit_fraction)
        except ShapegraspError as e:  # a broken object: recorded once, never retried
            out = {
                "attrs": {"object": task.object, "yaw_deg": task.yaw, "error": str(e), "seconds": time.perf_counter() - t0},
                "cloud": np.zeros((0, 3), np.float32),
                "table_mask": np.zeros(0, bool),
                "viewpoint": np.zeros(3, np.float32),
            }
            out.update(_empty_grasps())
            return out
        _STATE.update(object=task.object, scene=Scene(obj, gripper), info={"scale": scale, "fits_unscaled": fits, "mass": obj.mass})
    scene, info = _STATE["scene"], _STATE["info"]
    # str hash() is salted per process; crc32 of the name is stable across runs and machines
    ss = np.random.SeedSequence([cfg.seed, zlib.crc32(task.object.encode()), int(task.yaw), task.elevation_index])
    rng = np.random.default_rng(ss)
    settled = scene.reset(task.yaw)
    cam = replace(CameraConfig(), elevation=float(cfg.elevations[task.elevation_index]))
    view = render_depth(scene, cam, seed=rng)
    out: dict[str, Any] = {
        "attrs": {
            "object": task.object,
            "yaw_deg": task.yaw,
            "elevation_deg": float(cam.elevation),
            "azimuth_deg": float(cam.azimuth),
            "camera_distance": float(cam.distance),
            **info,
            "settled_pose": [float(v) for v in settled.object_pose],
        },
        "cloud": view.points.astype(np.float32),
        "table_mask": (view.labels == 0),
        "viewpoint": np.asarray(view.camera_position, dtype=np.float32),
    }
    seed = int(rng.integers(1 << 31))
    try:
        inp = prepare(view.points, table="z0", viewpoint=view.camera_position, seed=seed)
    except ShapegraspError as e:
        out["attrs"]["error"] = str(e)
        out.update(_empty_grasps())
        out["attrs"]["seconds"] = time.perf_counter() - t0
        return out
    import torch

    from shapegrasp.geometry import transforms as tf

    T = torch.as_tensor(inp.T_cloud_plan, dtype=torch.float64)
    out["object_points"] = tf.transform_points(T, torch.as_tensor(inp.object_points)).numpy().astype(np.float32)
    out["scene_points"] = tf.transform_points(T, torch.as_tensor(inp.scene_points)).numpy().astype(np.float32)
    out["com"] = (tf.transform_points(T, torch.as_tensor(inp.com)[None]).numpy()[0]).astype(np.float32)
    names = [name for name, _ in cfg.sources]
    rows: list[tuple[np.ndarray, int, dict, tuple, int, Any]] = []  # pose, preshape, joints, metrics, source, trial
    plan_seconds, candidates, errors = {}, {}, {}
    best_proposals = []  # the planners' top-ranked grasps, perturbed where nothing held
    for si, (name, n) in enumerate(cfg.budget()):
        if name == PERTURB or n == 0:
            continue
        try:
            res = plan(inp, gripper, method=name, config=_config_for(name, cfg.planner_config), seed=seed, check_fit=False)
        except ShapegraspError as e:
            errors[name] = str(e)
            continue
        grasps = res.grasps
        plan_seconds[name] = float(res.timing.get("total", 0.0))
        candidates[name] = len(grasps)
        # every collision-free candidate is a proposal (ranked best first): the best share of the
        # source's budget, and a seeded random draw of the others, so that good and poor grasps are labelled
        if len(grasps) > n:
            n_top = int(round(cfg.top_fraction * n))
            rest = np.arange(n_top, len(grasps))
            keep = np.r_[np.arange(n_top), np.sort(rng.choice(rest, n - n_top, replace=False))]
            grasps = [grasps[i] for i in keep]
        best_proposals.extend(grasps[:2])
        for g in grasps:
            tr = run_trial(scene, np.asarray(g.pose), dict(g.joints), task.yaw)
            rows.append(
                (np.asarray(g.pose), g.preshape_index, dict(g.joints), (g.matching_error, g.clearance, g.com_distance, g.score), si, tr)
            )
    # perturbations fill the view's budget where a planner had fewer candidates than its share
    n_perturb = cfg.grasps_per_view - len(rows) if PERTURB in names else 0
    if n_perturb and (rows or best_proposals):
        held = [r for r in rows if r[5].success]
        base = held if held else [(np.asarray(g.pose), g.preshape_index, dict(g.joints), None, -1, None) for g in best_proposals]
        picks = rng.integers(len(base), size=n_perturb)
        poses = perturb_poses(
            np.stack([base[i][0] for i in picks]),
            np.stack([gripper.preshapes[base[i][1]].tcp for i in picks]),
            cfg.perturb_translation,
            np.radians(cfg.perturb_rotation),
            rng,
        )
        si = names.index(PERTURB)
        for pose, i in zip(poses, picks):
            _, pre, joints, _, _, _ = base[i]
            tr = run_trial(scene, pose, dict(joints), task.yaw)
            rows.append((pose, pre, joints, (np.nan, np.nan, np.nan, np.nan), si, tr))
    out["attrs"].update(
        sources=names, plan_seconds=float(sum(plan_seconds.values())), plan_seconds_by_source=plan_seconds, candidates=candidates
    )
    if errors:
        out["attrs"]["source_errors"] = errors
        if not rows:
            out["attrs"]["error"] = "; ".join(f"{k}: {v}" for k, v in errors.items())
    if not rows:
        out.update({k: v for k, v in _empty_grasps().items() if k in ("grasps", "labels")})
        out["attrs"]["seconds"] = time.perf_counter() - t0
        return out
    metric = np.array([r[3] for r in rows], dtype=np.float32).reshape(-1, 4)
    out["grasps"] = {
        "pose": np.array([r[0] for r in rows], dtype=np.float32).reshape(-1, 7),
        "preshape": np.array([r[1] for r in rows], dtype=np.int32),
        "matching_error": metric[:, 0],
        "clearance": metric[:, 1],
        "com_distance": metric[:, 2],
        "score": metric[:, 3],
        "source": np.array([r[4] for r in rows], dtype=np.int8),
    }
    trials = [r[5] for r in rows]
    out["labels"] = {
        "success": np.array([tr.success for tr in trials], dtype=bool),
        "lifted": np.array([tr.lifted for tr in trials], dtype=bool),
        "held": np.array([tr.held for tr in trials], dtype=bool),
        "survived_shake": np.array([tr.survived_shake for tr in trials], dtype=bool),
        "failure": [tr.failure or "" for tr in trials],
        "sim_seconds": np.array([tr.wall_time for tr in trials], dtype=np.float32),
    }
    out["attrs"]["seconds"] = time.perf_counter() - t0
    return out


def _config_for(method: str, overrides: dict) -> dict:
    """The shared planner overrides that ``method``'s config has, and every candidate kept."""
    import dataclasses

    from shapegrasp.planners.registry import REGISTRY

    fields = {f.name for f in dataclasses.fields(REGISTRY.get(method).config_class)}
    return {**{k: v for k, v in overrides.items() if k in fields}, "max_grasps": 0}


def perturb_poses(poses: np.ndarray, tcp_local: np.ndarray, translation: float, rotation: float, rng: np.random.Generator) -> np.ndarray:
    """Flange poses ``(K, 7)`` perturbed about their TCPs (``tcp_local (K, 3)``, flange frame):
    the TCP moves uniformly within ±``translation`` along each axis of the grasp frame and the
    hand turns about a uniformly random axis through the TCP by an angle uniform in [0, ``rotation``] rad."""
    import torch

    from shapegrasp.geometry import quaternion as Q
    from shapegrasp.pipelines.dataset import move_about_tcp

    K = len(poses)
    axis = torch.as_tensor(rng.normal(size=(K, 3)), dtype=torch.float64)
    dq = Q.from_axis_angle(axis, torch.as_tensor(rng.uniform(0.0, rotation, K), dtype=torch.float64))
    dt = rng.uniform(-translation, translation, (K, 3))
    return move_about_tcp(np.asarray(poses, np.float64), np.asarray(tcp_local, np.float64), dt, dq, grasp_frame=True)


def _empty_grasps() -> dict[str, Any]:
    return {
        "object_points": np.zeros((0, 3), np.float32),
        "scene_points": np.zeros((0, 3), np.float32),
        "com": np.zeros(3, np.float32),
        "grasps": {
            k: np.zeros((0, 7) if k == "pose" else (0,), np.float32)
            for k in ("pose", "matching_error", "clearance", "com_distance", "score")
        }
        | {"preshape": np.zeros(0, np.int32), "source": np.zeros(0, np.int8)},
        "labels": {k: np.zeros(0, bool) for k in ("success", "lifted", "held", "survived_shake")}
        | {"failure": [], "sim_seconds": np.zeros(0, np.float32)},
    }


def _init_worker(threads: int) -> None:
    import torch

    torch.set_num_threads(threads)
    os.environ.setdefault("OMP_NUM_THREADS", str(threads))


def _work(args: tuple[DatagenConfig, ViewTask]) -> tuple[ViewTask, dict[str, Any]]:
    cfg, task = args
    return task, run_view(cfg, task)


# ---------------------------------------------------------------------------------------------
# the file (main process only)


def _open(path: Path, cfg: DatagenConfig) -> h5py.File:
    try:
        f = h5py.File(path, "a")
    except OSError as e:
        raise InputFileError(f"cannot open {path} for writing: {e}") from None
    ident = json.dumps(cfg.identity(), sort_keys=True)
    if "format" not in f.attrs:
        f.attrs["format"] = DATASET_FORMAT
        f.attrs["meta"] = json.dumps({"config": cfg.identity()})
        f.attrs["identity"] = ident
    elif f.attrs.get("format") != DATASET_FORMAT:
        f.close()
        raise InputFileError(f"{path} is not a {DATASET_FORMAT} file")
    elif f.attrs.get("identity") != ident:
        f.close()
        raise ConfigError(f"{path} was made with other settings; use a new file or the same options")
    return f


def completed_views(f: h5py.File) -> set[tuple[str, str]]:
    """``(object group, view key)`` of every complete view; incomplete groups are deleted."""
    done = set()
    views = f.require_group("views")
    for og in list(views):
        for vk in list(views[og]):
            if views[og][vk].attrs.get("complete", False):
                done.add((og, vk))
            else:
                del views[og][vk]
    return done


def _write(f: h5py.File, task: ViewTask, out: dict[str, Any]) -> None:
    g = f.require_group("views").require_group(_group_name(task.object)).create_group(task.key)
    for name in ("cloud", "table_mask", "viewpoint", "object_points", "scene_points", "com"):
        g.create_dataset(name, data=out[name], compression="gzip" if np.ndim(out[name]) > 1 else None)
    for sub in ("grasps", "labels"):
        sg = g.create_group(sub)
        for k, v in out[sub].items():
            if k == "failure":
                sg.create_dataset(k, data=np.array(v, dtype=object), dtype=h5py.string_dtype())
            else:
                sg.create_dataset(k, data=v)
    for k, v in out["attrs"].items():
        g.attrs[k] = json.dumps(v) if isinstance(v, (list, dict)) else v
    g.attrs["n_grasps"] = int(len(out["grasps"]["preshape"]))
    g.attrs["n_success"] = int(np.sum(out["labels"]["success"]))
    f.flush()
    g.attrs["complete"] = True  # last: a view is either complete or deleted on resume
    f.flush()


def generate(
    cfg: DatagenConfig,
    objects: list[str],
    out: str | Path,
    workers: int | None = None,
    ray_address: str | None = None,
    progress: bool = True,
    limit: int | None = None,
) -> dict[str, Any]:
    """Generate (or resume) a dataset; returns a summary. ``limit`` stops after that many new views."""
    cfg.validate()
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    f = _open(path, cfg)
    t0 = time.perf_counter()
    try:
        done = completed_views(f)
        tasks = [t for t in view_tasks(cfg, objects) if (_group_name(t.object), t.key) not in done]
        if limit is not None:
            tasks = tasks[:limit]
        n_new = n_labelled = 0
        bar = tqdm(total=len(tasks), desc="views", unit="view", disable=not progress)
        for task, result in _execute(cfg, tasks, workers, ray_address):
            _write(f, task, result)
            n_new += 1
            n_labelled += len(result["grasps"]["preshape"])
            bar.update(1)
            bar.set_postfix(object=task.object, grasps=n_labelled, grasps_per_s=f"{n_labelled / (time.perf_counter() - t0):.1f}")
        bar.close()
        summary = _summary(f)
    finally:
        f.close()
    summary.update(new_views=n_new, seconds=time.perf_counter() - t0)
    return summary


def _execute(cfg: DatagenConfig, tasks: list[ViewTask], workers: int | None, ray_address: str | None) -> Iterator[tuple[ViewTask, dict]]:
    if not tasks:
        return
    if ray_address:
        yield from _execute_ray(cfg, tasks, ray_address)
        return
    n = workers if workers is not None else (os.cpu_count() or 1)
    if n <= 1:
        _init_worker(1)
        for t in tasks:
            yield t, run_view(cfg, t)
        return
    ctx = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
    per_object = max(len(cfg.yaws) * len(cfg.elevations), 1)
    with ctx.Pool(n, initializer=_init_worker, initargs=(1,)) as pool:
        # tasks are ordered by object: a chunk of one object's views keeps a worker on one scene
        yield from pool.imap_unordered(_work, [(cfg, t) for t in tasks], chunksize=max(1, min(per_object, len(tasks) // n or 1)))


def _execute_ray(cfg: DatagenConfig, tasks: list[ViewTask], address: str) -> Iterator[tuple[ViewTask, dict]]:
    try:
        import ray
    except ImportError:
        raise ConfigError("--ray needs the ray package: pip install 'shapegrasp[ray]'") from None
    if not ray.is_initialized():
        try:
            ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise ConfigError(f"cannot connect to the Ray cluster at {address}: {str(e).splitlines()[0]}") from None
    remote = ray.remote(num_cpus=1)(_ray_view)
    pending = {remote.remote(cfg, t): t for t in tasks}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        for ref in ready:
            task = pending.pop(ref)
            yield task, ray.get(ref)


def _ray_view(cfg: DatagenConfig, task: ViewTask) -> dict[str, Any]:
    _init_worker(1)
    return run_view(cfg, task)


def _summary(f: h5py.File) -> dict[str, Any]:
    views = f.get("views", {})
    n_views = n_grasps = n_success = 0
    objects = set()
    for og in views:
        for vk in views[og]:
            g = views[og][vk]
            if not g.attrs.get("complete", False):
                continue
            objects.add(og)
            n_views += 1
            n_grasps += int(g.attrs.get("n_grasps", 0))
            n_success += int(g.attrs.get("n_success", 0))
    return {"objects": len(objects), "views": n_views, "grasps": n_grasps, "successes": n_success}
