"""Regenerate the bundled partial view used by `shapegrasp demo` (deterministic).

    python scripts/make_bundled_view.py

Renders the named model `duck` (pybullet_data) settled at yaw 0 on the table, seen by the
harness's default depth camera (35 degrees elevation, 0.55 m, on the robot's -x side), and writes
src/shapegrasp/data/bundled/duck_view.ply with duck_view.json (object, yaw, scale, viewpoint).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from shapegrasp.grippers import load_gripper
from shapegrasp.io.clouds import write_cloud
from shapegrasp.pipelines.eval import prepare_object
from shapegrasp.sim.camera import CameraConfig, render_depth
from shapegrasp.sim.scene import Scene

OUT = Path(__file__).resolve().parents[1] / "src" / "shapegrasp" / "data" / "bundled"


def main() -> None:
    gripper = load_gripper("franka")
    obj, scale, fits = prepare_object("duck", gripper)
    scene = Scene(obj, gripper)
    scene.reset(0.0)
    cam = CameraConfig()
    view = render_depth(scene, cam, seed=0)
    OUT.mkdir(parents=True, exist_ok=True)
    write_cloud(OUT / "duck_view.ply", view.points.astype(np.float64), encoding="binary")
    meta = {
        "object": "duck",
        "yaw_deg": 0.0,
        "scale": scale,
        "fits_unscaled": fits,
        "frame": "harness frame: z up, table top at z = 0",
        "viewpoint": [float(v) for v in view.camera_position],
        "camera": cam.to_dict(),
        "points": int(len(view.points)),
        "object_points": int((view.labels == 1).sum()),
    }
    (OUT / "duck_view.json").write_text(json.dumps(meta, indent=2) + "\n")
    print(f"wrote {OUT / 'duck_view.ply'} ({len(view.points)} points)")


if __name__ == "__main__":
    main()
