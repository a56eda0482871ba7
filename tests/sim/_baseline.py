"""Snapshot of a single-object scene, trial and depth view: the harness before multi-object scenes.

``python -m tests.sim._baseline`` (from the repository root) rewrote ``data/single_object_baseline.json``
with the code before clutter scenes were added; ``test_clutter.py`` checks that a single-object
scene still compiles to the same model and gives bit-identical trials and views. Rewritten once
since, for harness version 2 (``HARNESS_VERSION``: the Franka's actuator force limit is its
description's), which changed the trials and nothing else; the snapshot records the version.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import mujoco
import numpy as np

BASELINE = Path(__file__).with_name("data") / "single_object_baseline.json"
DOWN = (0.0, 1.0, 0.0, 0.0)  # gripper +z pointing down (rotation by pi about x), closing along world y


def _sha(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def snapshot() -> dict:
    from shapegrasp.data.objects import make_box
    from shapegrasp.geometry import quaternion as quat
    from shapegrasp.grippers import load_gripper
    from shapegrasp.sim.camera import CameraConfig, render_depth
    from shapegrasp.sim.scene import HARNESS_VERSION, Scene
    from shapegrasp.sim.trial import TrialConfig, run_trial

    g = load_gripper("franka")
    scene = Scene(make_box((0.05, 0.04, 0.05), 0.1), g)
    m = scene.model
    out: dict = {
        "harness": HARNESS_VERSION,
        "sizes": [int(m.nbody), int(m.ngeom), int(m.nq), int(m.nv), int(m.nu), int(m.neq), int(m.nmesh)],
        "geom_names": [m.geom(i).name for i in range(m.ngeom)],
        "body_names": [m.body(i).name for i in range(m.nbody)],
        "model": {k: _sha(getattr(m, k)) for k in ("geom_size", "geom_pos", "geom_quat", "body_mass", "body_inertia", "qpos0")},
    }
    cfg = TrialConfig(hold_time=0.5, shake_cycles=1)
    p = g.preshapes[0]
    tip = float(p.points_G[:, 2].max())
    trials = []
    for dx, yaw in ((0.0, 0.0), (0.003, 90.0), (0.10, 0.0)):
        q = quat.multiply(quat.yaw(math.radians(7.0)), np.array(DOWN))
        pose = np.array([dx, 0.0, 0.015 + tip, *q])
        r = run_trial(scene, pose, p.joints, yaw_deg=yaw, config=cfg)
        d = {k: v for k, v in r.to_dict().items() if k not in ("wall_time", "phase_wall")}
        d["final_qpos"] = [float(v) for v in scene.data.qpos]
        d["final_object_pose"] = [float(v) for v in scene.object_pose()]
        trials.append(d)
    out["trials"] = trials
    scene.reset(0.0)
    views = []
    for seed, noise in ((0, True), (3, True), (0, False)):
        sensor = {"sensor": "simple"} if "sensor" in CameraConfig.__dataclass_fields__ else {}  # today's noise model
        v = render_depth(scene, CameraConfig(width=96, height=72, fx=87.0, fy=87.0, **sensor), seed=seed, noise=noise)
        views.append({"depth": _sha(v.depth), "points": _sha(v.points), "labels": _sha(v.labels), "n": int(len(v.points))})
    out["views"] = views
    return out


if __name__ == "__main__":
    mujoco.set_mju_user_warning(lambda msg: None)
    BASELINE.parent.mkdir(exist_ok=True)
    snap = snapshot()
    for t in snap["trials"]:  # recorded since clutter scenes; a single object has no neighbour (the test checks both)
        t.pop("neighbour_shift", None)
        t.pop("neighbour_moved", None)
    BASELINE.write_text(json.dumps(snap, indent=1))
    print(f"wrote {BASELINE}")
