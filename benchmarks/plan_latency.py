"""Planning latency, per-iteration cost, peak memory and particle scaling (issue targets).

    python benchmarks/plan_latency.py [--runs 5] [--threads 2] [--device cpu] [--scaling]
    python benchmarks/plan_latency.py --household 50     # every method over 50 household-val views

Configurations follow the thesis: Franka AS-ICP with 10 preshapes x 30 particles and 40
iterations (Table 4.1), KG3 SGD-ICP with 3 x 16 particles and 50 iterations (§3.4.1), Barrett
AS-ICP with 2 preshapes x 30. The cloud is a single partial view (object plus table) of a
train-split object, random_urdfs/012 at 0.01 scale, with about 1500 points in C. Each figure is
the median of ``--runs`` runs after one warm-up run. Peak RSS is the process's maximum resident
set size at the end (it includes the Python interpreter, torch and MuJoCo's libraries).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import sys
import time

import numpy as np
import torch


def _visible(mesh, cam: np.ndarray, pts: np.ndarray, tol: float = 1e-3) -> np.ndarray:
    """Which points are the first surface their ray from ``cam`` meets (mujoco.mj_multiRay)."""
    import mujoco

    spec = mujoco.MjSpec()
    spec.add_mesh(name="obj", uservert=mesh.vertices.astype(np.float64).ravel(), userface=mesh.faces.astype(np.int32).ravel())
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="obj")
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    rays = pts - cam
    n = len(rays)
    geomid = np.full(n, -1, dtype=np.int32)
    dist = np.full(n, -1.0)
    normal = np.zeros(3 * n)
    mujoco.mj_multiRay(m, d, cam.astype(np.float64), rays.ravel().copy(), None, 1, -1, geomid, dist, normal, n, 10.0)
    return (geomid >= 0) & (dist >= 1.0 - tol / np.linalg.norm(rays, axis=1))


def partial_view(index: int = 12, scale: float = 0.01, seed: int = 0):
    """A partial view of a random_urdfs object on a table seen from (-0.5, 0, 0.4)."""
    import pybullet_data
    import trimesh

    path = os.path.join(pybullet_data.getDataPath(), "random_urdfs", f"{index:03d}", f"{index:03d}.obj")
    mesh = trimesh.load(path, force="mesh")
    mesh.apply_scale(scale)
    mesh.apply_translation(-np.r_[mesh.centroid[:2], mesh.bounds[0, 2]])
    pts, fi = trimesh.sample.sample_surface(mesh, 8000, seed=seed)
    cam = np.array([-0.5, 0.0, 0.4])
    # keep the points the camera sees: facing it, and the first hit of their ray (MuJoCo ray cast)
    facing = ((cam - pts) * mesh.face_normals[fi]).sum(1) > 0
    pts = pts[facing]
    pts = pts[_visible(mesh, cam, pts)]
    g = np.mgrid[-0.2:0.2:0.006, -0.2:0.2:0.006].reshape(2, -1).T
    table = np.c_[g, np.zeros(len(g))]
    return np.r_[pts, table], cam


def timed_plans(inp, gripper, method, config, runs, device):
    from shapegrasp.planners import plan

    plan(inp, gripper, method=method, config=config, device=device, seed=0, check_fit=False)  # warm-up
    totals, opt = [], []
    res = None
    for r in range(runs):
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        t = time.perf_counter()
        res = plan(inp, gripper, method=method, config=config, device=device, seed=r, check_fit=False)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        totals.append(time.perf_counter() - t)
        opt.append(res.timing["optimise"])
    return statistics.median(totals), statistics.median(opt), res


def household(args) -> int:
    """p50/p90 of every method over real views: the harness's depth view (45° elevation, objects as
    they are) of each of the first N household-val objects, one plan per view and method after one
    warm-up plan per method; a refusal (an object nothing fits) is timed like a plan."""
    from shapegrasp.data.household import household_names
    from shapegrasp.errors import ShapegraspError
    from shapegrasp.grippers import load_gripper
    from shapegrasp.io.prepare import prepare
    from shapegrasp.pipelines.eval import prepare_object
    from shapegrasp.planners import plan
    from shapegrasp.sim.camera import CameraConfig, full_cloud, render_depth
    from shapegrasp.sim.scene import Scene

    g = load_gripper(args.gripper)
    views = []
    for i, name in enumerate(household_names("household-val")[: args.household]):
        obj, _, _ = prepare_object(name, g, rescale=False)
        sc = Scene(obj, g)
        sc.reset(0.0)
        if args.full:
            pts = full_cloud(sc.object, 2048, sc.object_pose(), seed=i)
            t0 = time.perf_counter()
            inp = prepare(pts, table="z0")
            views.append((inp, time.perf_counter() - t0, len(pts)))
            continue
        v = render_depth(sc, CameraConfig(elevation=45.0), seed=i)
        t0 = time.perf_counter()
        inp = prepare(v.points, table="z0", viewpoint=v.camera_position)
        views.append((inp, time.perf_counter() - t0, int((v.labels == 1).sum())))
    r_pts = [len(v[0].object_points) for v in views]
    print(
        f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, {args.threads} threads, "
        f"device {args.device}, gripper {g.name}\n# command: python {' '.join(sys.argv)}\n# {len(views)} household-val {'full clouds' if args.full else 'views'}: object points "
        f"{min(v[2] for v in views)}-{max(v[2] for v in views)} (median {statistics.median(v[2] for v in views):.0f}); "
        f"R after the 5 mm grid {min(r_pts)}-{max(r_pts)} (median {statistics.median(r_pts):.0f}); "
        f"prepare() p50 {1000 * statistics.median(v[1] for v in views):.0f} ms"
    )
    print("| method | p50 (s) | p90 (s) | max (s) | refused |")
    print("|---|---:|---:|---:|---:|")
    for method in args.methods.split(","):
        plan(views[0][0], g, method=method, seed=0, check_fit=False, device=args.device)  # warm-up
        times, refused = [], 0
        for inp, _, _ in views:
            t0 = time.perf_counter()
            try:
                plan(inp, g, method=method, seed=0, device=args.device)
            except ShapegraspError:
                refused += 1
            times.append(time.perf_counter() - t0)
        q = np.percentile(times, [50, 90, 100])
        print(f"| {method} | {q[0]:.3f} | {q[1]:.3f} | {q[2]:.3f} | {refused} |")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\npeak RSS of this process: {rss:.0f} MB")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--methods", default="as-icp,sgd-icp,hybrid,energy,antipodal,random", help="--household: the methods timed")
    ap.add_argument("--scaling", action="store_true", help="also time 100/300/1000/3000 particles")
    ap.add_argument(
        "--household",
        type=int,
        metavar="N",
        help="instead: time every method (defaults) over the views of the first N household-val objects",
    )
    ap.add_argument("--gripper", default="franka", help="--household: the gripper (default franka)")
    ap.add_argument("--full", action="store_true", help="--household: the object's full cloud instead of a depth view")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.household:
        return household(args)
    from shapegrasp.io.prepare import prepare

    pts, cam = partial_view()
    inp = prepare(pts, table="z0", viewpoint=cam, max_scene_points=1500)
    print(
        f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
        f"{args.threads} threads, device {args.device}"
    )
    print(f"# command: python {' '.join(sys.argv)}")
    print(f"# cloud: {len(pts)} input points -> R {len(inp.object_points)} points, C {len(inp.scene_points)} points")
    cases = [
        ("franka", "as-icp", {"init": {"per_preshape": 30, "top_down": 6}}, "10 x 30, 15 SVGD + 25 SGD"),
        ("kg3", "sgd-icp", {"init": {"per_preshape": 16, "top_down": 4}}, "3 x 16, 50 SGD"),
        ("barrett", "as-icp", {"init": {"per_preshape": 30, "top_down": 6}}, "2 x 30, 15 SVGD + 25 SGD"),
        ("franka", "sgd-icp", {"init": {"per_preshape": 16, "top_down": 4}}, "10 x 16, 50 SGD"),
        ("franka", "hybrid", {}, "10 x 30, 15 SVGD (+ energy) + 25 SGD, shipped model"),
        ("franka", "energy", {}, "100, 40 SVGD+Adam, energy only"),
        ("franka", "antipodal", {}, "GPD-style sampling"),
        ("franka", "random", {}, "500 random poses"),
    ]
    print("| gripper | method | particles | median total (s) | median optimise (s) | per iteration (ms) | grasps |")
    print("|---|---|---|---|---|---|---|")
    for gripper, method, cfg, label in cases:
        total, opt, res = timed_plans(inp, gripper, method, cfg, args.runs, args.device)
        iters = res.config.get("iterations") or (res.config.get("svgd_iterations", 0) + res.config.get("sgd_iterations", 0))
        per_it = f"{1000 * opt / iters:.2f}" if iters else "-"
        print(f"| {gripper} | {method} | {label} | {total:.3f} | {opt:.3f} | {per_it} | {len(res.grasps)} |")
    if args.scaling:
        print()
        print("| particles (franka as-icp) | median total (s) | per iteration (ms) | per particle-iteration (us) |")
        print("|---|---|---|---|")
        for n in (100, 300, 1000, 3000):
            per = max(n // 10, 1)
            cfg = {"init": {"per_preshape": per, "top_down": min(6, per)}}
            total, opt, res = timed_plans(inp, "franka", "as-icp", cfg, max(3, args.runs // 2), args.device)
            print(f"| {res.stats['particles']} | {total:.3f} | {1000 * opt / 40:.2f} | {1e6 * opt / 40 / res.stats['particles']:.1f} |")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\npeak RSS of this process: {rss:.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
