"""Wall time of a full grasp trial in the MuJoCo harness, per gripper, on one core.

A full trial is what every evaluated grasp costs: pre-grasp placement, 15 cm approach, close, 20 cm
lift, 5 s hold and the shake (about 9.6 s simulated with the default TrialConfig). The benchmark
uses a grasp that holds for each gripper, so that no trial stops early, on a box primitive and on a
multi-part random_urdfs mesh object (convex mesh contacts are the expensive kind), and on
random_urdfs/503, one of the two objects with the most convex pieces (126), as the worst case. Target:
<= 0.3 s wall per trial per core.

    python benchmarks/sim_throughput.py [--trials 5] [--grippers franka,kg3,barrett] [--timestep 0.004] [--noslip 3]

Prints a Markdown table and the machine/command, ready for docs/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from dataclasses import replace

import numpy as np


def _cpu_name() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


# A grasp that holds for each gripper: (object, box extents or None, preshape index, fingertip height m)
CASES = {
    "franka": [("box 5x5x5 cm", (0.05, 0.05, 0.05), 0, 0.015), ("random_urdfs/001", None, 0, None), ("random_urdfs/503", None, 0, None)],
    "kg3": [("box 4x3x10 cm", (0.04, 0.03, 0.10), 0, 0.05), ("random_urdfs/001", None, 0, None), ("random_urdfs/503", None, 0, None)],
    "barrett": [("box 6x3x6 cm", (0.06, 0.03, 0.06), 0, 0.03), ("random_urdfs/003", None, 0, None)],
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=5, help="trials per case (default 5)")
    ap.add_argument("--grippers", default="franka,kg3,barrett")
    ap.add_argument("--timestep", type=float, default=None, help="override SimConfig.timestep (s)")
    ap.add_argument("--noslip", type=int, default=None, help="override SimConfig.noslip_iterations")
    args = ap.parse_args(argv)

    import mujoco

    from shapegrasp.data.objects import fit_scale, load_object, make_box
    from shapegrasp.geometry import quaternion as quat
    from shapegrasp.grippers import load_gripper
    from shapegrasp.planners.topdown import top_down_grasp
    from shapegrasp.sim.camera import full_cloud
    from shapegrasp.sim.scene import Scene, SimConfig
    from shapegrasp.sim.trial import TrialConfig, run_trial

    sim = SimConfig()
    if args.timestep is not None:
        sim = replace(sim, timestep=args.timestep)
    if args.noslip is not None:
        sim = replace(sim, noslip_iterations=args.noslip)
    tcfg = TrialConfig()
    down = quat.from_rotmat(np.diag([1.0, -1.0, -1.0]))
    rows = []
    for gname in args.grippers.split(","):
        g = load_gripper(gname)
        for label, extents, pre, tip in CASES[gname]:
            if extents is not None:
                obj = make_box(extents)
            else:
                obj = load_object(label)
                s, _ = fit_scale(obj, g.max_opening, 0.8 if gname != "barrett" else 0.5)
                obj = obj.rescaled(s)
            scene = Scene(obj, g, sim)
            scene.settle(0.0)
            if extents is not None:
                p = g.preshapes[pre]
                pose = np.array([0.0, 0.0, tip + float(p.points_G[:, 2].max()), *down])
                joints = p.joints
            else:
                gr = top_down_grasp(full_cloud(obj, 1024, scene.object_pose()), g, preshape=pre)
                pose, joints = gr.pose, gr.joints
            run_trial(scene, pose, joints, 0.0, tcfg)  # warm-up
            walls, sims, steps, ok = [], [], [], 0
            for _ in range(args.trials):
                t0 = time.perf_counter()
                r = run_trial(scene, pose, joints, 0.0, tcfg)
                walls.append(time.perf_counter() - t0)
                sims.append(r.sim_time)
                steps.append(r.steps)
                ok += r.success
            w, s_ = float(np.mean(walls)), float(np.mean(sims))
            rows.append((gname, label, len(obj.parts), s_, w, float(np.std(walls)), s_ / w, np.mean(steps) / w, ok, args.trials))
    load = " / ".join(f"{v:.2f}" for v in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    print(
        f"machine: {platform.node()} | {_cpu_name()} | {os.cpu_count()} logical CPUs | load average {load} | "
        f"Python {platform.python_version()} | MuJoCo {mujoco.__version__}"
    )
    print(f"command: {' '.join([os.path.basename(sys.executable)] + sys.argv)}")
    print(
        f"settings: timestep {sim.timestep * 1000:g} ms, {sim.integrator}, {sim.cone} cone, impratio {sim.impratio:g}, "
        f"noslip {sim.noslip_iterations}, multiccd {sim.multiccd}; trial {tcfg.total_time:.1f} s simulated"
    )
    print()
    print("| gripper | object | parts | simulated s | wall s / trial (± std) | realtime factor | steps/s | full trials held |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for g, label, parts, s_, w, sd, rtf, sps, ok, n in rows:
        print(f"| {g} | {label} | {parts} | {s_:.2f} | {w:.3f} ± {sd:.3f} | {rtf:.0f} | {sps:,.0f} | {ok}/{n} |")
    worst = max(r[4] for r in rows)
    print()
    print(f"worst wall time per trial per core: {worst:.3f} s (target <= 0.3 s): {'met' if worst <= 0.3 else 'NOT met'}")
    return 0 if all(r[8] == r[9] for r in rows) and math.isfinite(worst) else 1


if __name__ == "__main__":
    sys.exit(main())
