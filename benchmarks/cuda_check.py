"""CPU/CUDA agreement and timing of the planners (run on a machine with a CUDA device).

    python benchmarks/cuda_check.py [--runs 5]

1. One SGD-ICP iteration from identical particles on both devices: loss and gradients must agree
   to float32 precision (the mini-batch draws come from the same CPU generator on both).
2. Whole plans (Franka AS-ICP 10 x 30, KG3 SGD-ICP 3 x 16) on both devices: the best grasp's loss
   is compared and the median wall time of each device is printed.

Exits non-zero if the devices disagree.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import torch


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    if not torch.cuda.is_available():
        print("no CUDA device: nothing to compare")
        return 1
    sys.path.insert(0, __file__.rsplit("/", 1)[0])
    from plan_latency import partial_view

    from shapegrasp.grippers import load_gripper
    from shapegrasp.io.prepare import prepare
    from shapegrasp.planners import plan
    from shapegrasp.planners.config import ASICPConfig
    from shapegrasp.planners.icp import evaluate
    from shapegrasp.planners.problem import build_problem

    pts, cam = partial_view()
    inp = prepare(pts, table="z0", viewpoint=cam)
    g = load_gripper("franka")
    cfg = ASICPConfig()
    ok = True
    steps = {}
    for dev in ("cpu", "cuda"):
        pb = build_problem(
            inp, g, cfg.init, cfg.collision_points, torch.device(dev), 0, standoff=cfg.standoff, max_inner=cfg.max_inner_points
        )
        theta = pb.theta0.clone()
        theta[:, :3] = pb.com + 0.4 * (theta[:, :3] - pb.com)  # near the object, where collisions happen
        steps[dev] = evaluate(pb, theta, 1.0, cfg.w_com, cfg.w_ct)
    a, b = steps["cpu"], steps["cuda"]
    dl = (a.loss - b.loss.cpu()).abs().max().item()
    dg = (a.grad - b.grad.cpu()).abs().max().item()
    dc = (a.colliding != b.colliding.cpu()).sum().item()
    print(f"one iteration: max |loss diff| {dl:.2e}, max |grad diff| {dg:.2e}, collision flags differing: {dc} of {len(a.loss)}")
    ok &= dl < 1e-5 and dg < 1e-4 and dc <= 2

    print("| gripper | method | device | median total (s) | best loss |")
    print("|---|---|---|---|---|")
    for gripper, method, init in (
        ("franka", "as-icp", {"per_preshape": 30, "top_down": 6}),
        ("kg3", "sgd-icp", {"per_preshape": 16, "top_down": 4}),
    ):
        best = {}
        for dev in ("cpu", "cuda"):
            plan(inp, gripper, method=method, config={"init": init}, device=dev, seed=0, check_fit=False)
            times = []
            for _ in range(args.runs):
                if dev == "cuda":
                    torch.cuda.synchronize()
                t = time.perf_counter()
                res = plan(inp, gripper, method=method, config={"init": init}, device=dev, seed=0, check_fit=False)
                if dev == "cuda":
                    torch.cuda.synchronize()
                times.append(time.perf_counter() - t)
            best[dev] = -res.grasps[0].score if res.grasps else float("nan")
            print(f"| {gripper} | {method} | {dev} | {statistics.median(times):.3f} | {best[dev]:.3e} |")
        # trajectories may part ways after many float32 steps; the optimum they reach should not
        ok &= abs(best["cpu"] - best["cuda"]) <= 0.25 * max(best["cpu"], best["cuda"])
    print("agreement:", "OK" if ok else "MISMATCH")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
