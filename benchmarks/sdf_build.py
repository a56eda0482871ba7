"""SDF build time per built-in gripper (cold and cached) and SDF lookup throughput.

    python benchmarks/sdf_build.py [--repeats 3] [--points 200000]

Cold builds use a fresh cache folder; cached loads read the .npz written by the cold build.
Lookup throughput is for the planner's two kinds of query on the stacked preshape grids:
nearest cell (the in-loop collision test) and trilinear (the final check), on the CPU.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time

import torch


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--points", type=int, default=200_000)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    from shapegrasp.grippers import gripper as gmod
    from shapegrasp.planners.matching import StackedField

    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, {args.threads} threads")
    print(f"# command: {' '.join([sys.executable.split('/')[-1]] + sys.argv)}")
    print("| gripper | preshapes | cold build (s) | cached load (s) | nearest-cell lookups/s | trilinear lookups/s |")
    print("|---|---|---|---|---|---|")
    for name in ("franka", "kg3", "barrett"):
        cold, warm = [], []
        for _ in range(args.repeats):
            with tempfile.TemporaryDirectory() as tmp:
                os.environ["SHAPEGRASP_CACHE"] = tmp
                gmod._MEMO.clear()
                t = time.perf_counter()
                g = gmod.load_gripper(name)
                cold.append(time.perf_counter() - t)
                gmod._MEMO.clear()
                t = time.perf_counter()
                g = gmod.load_gripper(name)
                warm.append(time.perf_counter() - t)
                assert g.from_cache
        t = g.tensors()
        field = StackedField.of(t.sdf_grid, t.sdf)
        gen = torch.Generator().manual_seed(0)
        lo = torch.tensor(t.sdf_grid.origin)
        hi = torch.tensor(t.sdf_grid.upper)
        pts = (lo + (hi - lo) * torch.rand(args.points, 3, generator=gen, dtype=torch.float64)).float()
        pre = torch.randint(0, len(g.preshapes), (args.points,), generator=gen)
        rates = []
        for fn in (field.lookup, field.trilinear):
            fn(pts, pre)
            best = float("inf")
            for _ in range(5):
                s = time.perf_counter()
                fn(pts, pre)
                best = min(best, time.perf_counter() - s)
            rates.append(args.points / best)
        print(
            f"| {name} | {len(g.preshapes)} | {statistics.median(cold):.2f} | {statistics.median(warm):.3f} "
            f"| {rates[0] / 1e6:.1f} M | {rates[1] / 1e6:.1f} M |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
