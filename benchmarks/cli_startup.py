"""Start-up time of the commands that need neither torch nor MuJoCo.

    python benchmarks/cli_startup.py [--repeats 5]

Each command runs as a fresh process (what a user or a script pays per call); the figure is the
median wall time over the repeats. `shapegrasp grippers` reads the summary cached beside each
built gripper, so the script loads every built-in gripper once first.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import subprocess
import sys
import time

COMMANDS = {
    "shapegrasp --help": ["--help"],
    "shapegrasp grippers": ["grippers"],
    "shapegrasp plan ... (missing cloud file)": ["plan", "--gripper", "franka", "--cloud", "/no/such/scan.ply", "--out", "/tmp/x.json"],
    "shapegrasp execute ... (missing grasp file)": ["execute", "--grasps", "/no/such/grasps.json", "--object", "duck"],
}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    exe = shutil.which("shapegrasp") or os.path.join(os.path.dirname(sys.executable), "shapegrasp")
    from shapegrasp.grippers import builtin_names, load_gripper

    for name in builtin_names():  # builds (or reads) each gripper, which writes its summary
        load_gripper(name)
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}")
    print(f"# command: {' '.join([sys.executable.split('/')[-1]] + sys.argv)}")
    print("| command | exit code | median wall time (s) | min (s) |")
    print("|---|---:|---:|---:|")
    for label, argv in COMMANDS.items():
        times, rc = [], None
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            rc = subprocess.run([exe, *argv], capture_output=True).returncode
            times.append(time.perf_counter() - t0)
        print(f"| `{label}` | {rc} | {statistics.median(times):.2f} | {min(times):.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
