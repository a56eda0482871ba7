"""Training data for the energy model (thesis §5.3.1): partial views, AS-ICP grasps, labels.

For each object: the object settles at 4 yaw orientations × 2 camera elevations; each of these 8
views is rendered by ray casting, planned with AS-ICP (all collision-free particles, not only the
best), and up to ``grasps_per_view`` of the grasps are executed in the harness and labelled.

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
    top_fraction: float = 0.5  # of those, this share are the planner's best; the rest a random draw of the others
    method: str = "as-icp"  # planner that proposes the grasps (§5.3.1: AS-ICP)
    planner_config: dict = field(default_factory=dict)  # overrides of the planner's config
    seed: int = 0
    rescale: bool = True  # scale objects to fit the gripper, as the harness does
    fit_fraction: float = 0.8

    def identity(self) -> dict[str, Any]:
        d = asdict(self)
        d["yaws"] = [float(v) for v in self.yaws]
        d["elevations"] = [float(v) for v in self.elevations]
        return json.loads(json.dumps(d))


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
        res = plan(inp, gripper, method=cfg.method, config={**cfg.planner_config, "max_grasps": 0}, seed=seed, check_fit=False)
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
    grasps = res.grasps
    # all collision-free particles are candidates (ranked best first): the best share of the
    # budget, and a seeded random draw of the others, so that both good and poor grasps are labelled
    if len(grasps) > cfg.grasps_per_view:
        n_top = int(round(cfg.top_fraction * cfg.grasps_per_view))
        rest = np.arange(n_top, len(grasps))
        keep = np.r_[np.arange(n_top), np.sort(rng.choice(rest, cfg.grasps_per_view - n_top, replace=False))]
        grasps = [grasps[i] for i in keep]
    out["attrs"].update(plan_seconds=float(res.timing.get("total", 0.0)), candidates=len(res.grasps))
    rows = []
    for g in grasps:
        tr = run_trial(scene, np.asarray(g.pose), dict(g.joints), task.yaw)
        rows.append((g, tr))
    out["grasps"] = {
        "pose": np.array([g.pose for g, _ in rows], dtype=np.float32).reshape(-1, 7),
        "preshape": np.array([g.preshape_index for g, _ in rows], dtype=np.int32),
        "matching_error": np.array([g.matching_error for g, _ in rows], dtype=np.float32),
        "clearance": np.array([g.clearance for g, _ in rows], dtype=np.float32),
        "com_distance": np.array([g.com_distance for g, _ in rows], dtype=np.float32),
        "score": np.array([g.score for g, _ in rows], dtype=np.float32),
    }
    out["labels"] = {
        "success": np.array([tr.success for _, tr in rows], dtype=bool),
        "lifted": np.array([tr.lifted for _, tr in rows], dtype=bool),
        "held": np.array([tr.held for _, tr in rows], dtype=bool),
        "survived_shake": np.array([tr.survived_shake for _, tr in rows], dtype=bool),
        "failure": [tr.failure or "" for _, tr in rows],
        "sim_seconds": np.array([tr.wall_time for _, tr in rows], dtype=np.float32),
    }
    out["attrs"]["seconds"] = time.perf_counter() - t0
    return out


def _empty_grasps() -> dict[str, Any]:
    return {
        "object_points": np.zeros((0, 3), np.float32),
        "scene_points": np.zeros((0, 3), np.float32),
        "com": np.zeros(3, np.float32),
        "grasps": {
            k: np.zeros((0, 7) if k == "pose" else (0,), np.float32)
            for k in ("pose", "matching_error", "clearance", "com_distance", "score")
        }
        | {"preshape": np.zeros(0, np.int32)},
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
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    f = _open(path, cfg)
    t0 = time.perf_counter()
    try:
        done = completed_views(f)
        tasks = [t for t in view_tasks(cfg, objects) if (_group_name(t.object), t.key) not in done]
        if limit is not None:
            tasks = tasks[:limit]
        n_new = 0
        bar = tqdm(total=len(tasks), desc="views", unit="view", disable=not progress)
        for task, result in _execute(cfg, tasks, workers, ray_address):
            _write(f, task, result)
            n_new += 1
            bar.update(1)
            bar.set_postfix(object=task.object)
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
