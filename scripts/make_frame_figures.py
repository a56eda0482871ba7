"""Make the figures and the generated parts of docs/FRAMES.md.

    python scripts/make_frame_figures.py            # write docs/img/frames_*.png, update FRAMES.md
    python scripts/make_frame_figures.py --check    # exit 1 if FRAMES.md is out of date (no writes)

Re-runnable and deterministic: the same gripper data gives the same tables, the same example
output and the same pictures. FRAMES.md is hand-written except between the markers
``<!-- BEGIN generated:NAME -->`` and ``<!-- END generated:NAME -->``, which this script rewrites:

* ``tcp-table``      the TCP offset of every preshape of the built-in grippers;
* ``example-json``   one grasp as ``grasps.json`` stores it (pose, tcp and pregrasp computed the
                     way the planners compute them);
* ``example-code``   the worked conversion to 4x4 matrices with numpy/scipy (:data:`EXAMPLE_CODE`);
* ``example-output`` what that code prints when run on that JSON.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import re
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from shapegrasp.geometry import quaternion as Q
from shapegrasp.geometry import transforms as tf
from shapegrasp.grippers import load_gripper
from shapegrasp.planners.result import PREGRASP_DISTANCE, Grasp, PlanResult
from shapegrasp.reports import plots as viz

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "FRAMES.md"
IMG = ROOT / "docs" / "img"
GRIPPERS = ("franka", "kg3", "barrett")

# The worked example of FRAMES.md, run on the JSON below it; its printout goes into the doc.
EXAMPLE_CODE = '''\
import json

import numpy as np
from scipy.spatial.transform import Rotation

np.set_printoptions(precision=4, suppress=True)


def T(R=np.eye(3), t=(0.0, 0.0, 0.0)):
    """4x4 homogeneous transform from a rotation matrix and a translation."""
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = R, t
    return M


g = json.load(open("grasps.json"))["grasps"][0]  # ranked, best first

# 1. The flange pose T_obj_grip. shapegrasp stores (x, y, z, qw, qx, qy, qz); scipy wants xyzw.
x, y, z, qw, qx, qy, qz = g["pose"]
T_obj_grip = T(Rotation.from_quat([qx, qy, qz, qw]).as_matrix(), [x, y, z])
print("T_obj_grip =")
print(T_obj_grip)
print("approach +z =", T_obj_grip[:3, 2], "  closing +y =", T_obj_grip[:3, 1])

# 2. The TCP frame: the flange's rotation, moved by the preshape's TCP offset (gripper frame).
tcp_grip = T_obj_grip[:3, :3].T @ (np.asarray(g["tcp"]) - T_obj_grip[:3, 3])
T_obj_tcp = T_obj_grip @ T(t=tcp_grip)
print("TCP offset [mm] =", 1e3 * tcp_grip, "  TCP =", T_obj_tcp[:3, 3])

# 3. The pre-grasp waypoint: 0.15 m back along the approach axis, same rotation.
T_obj_pre = T_obj_grip @ T(t=[0.0, 0.0, -0.15])
print("pre-grasp =", T_obj_pre[:3, 3], "  from the file:", np.asarray(g["pregrasp"][:3]))

# 4. A Franka commanded at its end-effector frame, 10.34 cm ahead of the hand along z.
T_obj_ee = T_obj_grip @ T(t=[0.0, 0.0, 0.1034])
print("Franka EE target =", T_obj_ee[:3, 3])

# 5. A gripper convention with approach +x and closing +y: columns = its axes in our frame.
R_grip_user = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
T_obj_user = T_obj_grip @ T(R_grip_user)
qx, qy, qz, qw = Rotation.from_matrix(T_obj_user[:3, :3]).as_quat()  # scipy gives xyzw
print("approach-+x frame: x axis =", T_obj_user[:3, 0], "  quaternion wxyz =", np.array([qw, qx, qy, qz]))

# 6. The classic mistake: the wxyz quaternion handed to scipy as it is.
wrong = Rotation.from_quat(g["pose"][3:]).as_matrix()
off = np.degrees(np.arccos(np.clip(wrong[:, 2] @ T_obj_grip[:3, 2], -1.0, 1.0)))
print("approach if wxyz is read as xyzw =", wrong[:, 2], f"  ({off:.1f} degrees off)")
'''


def _f(v: float, nd: int = 6) -> float:
    v = round(float(v), nd)
    return 0.0 if v == 0 else v  # no "-0.0" in the doc


def make_grasp(gripper, preshape: str, R_obj_grip: np.ndarray, t_obj_grip, **fields) -> Grasp:
    """A Grasp with pose, tcp and pregrasp computed as the planners compute them (planners/select.py)."""
    p = next(p for p in gripper.preshapes if p.name == preshape)
    q = Q.from_rotmat(torch.as_tensor(R_obj_grip, dtype=torch.float64))
    pose = tf.make_pose(torch.as_tensor(t_obj_grip, dtype=torch.float64), q)
    pre = tf.translate_along_local(pose, torch.tensor([0.0, 0.0, -PREGRASP_DISTANCE], dtype=torch.float64))
    tcp = tf.transform_points(pose, torch.as_tensor(p.tcp, dtype=torch.float64)[None])[0]
    return Grasp(
        pose=pose.numpy(),
        preshape=p.name,
        preshape_index=p.index,
        joints=dict(p.joints),
        pregrasp=pre.numpy(),
        tcp=tcp.numpy(),
        **fields,
    )


def _frame(approach, closing) -> np.ndarray:
    """Rotation whose columns are x = y × z, y = closing, z = approach (all unit)."""
    z = np.asarray(approach, dtype=np.float64)
    z /= np.linalg.norm(z)
    y = np.asarray(closing, dtype=np.float64)
    y = y - (y @ z) * z
    y /= np.linalg.norm(y)
    return np.stack([np.cross(y, z), y, z], axis=1)


def example_scene(gripper) -> tuple[np.ndarray, np.ndarray, PlanResult]:
    """A 6 x 4 x 8 cm box on a table (yawed 30°), a top-down and a side grasp on it."""
    yaw = math.radians(30.0)
    c, s = math.cos(yaw), math.sin(yaw)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    centre = np.array([0.45, 0.10, 0.04])
    half = np.array([0.03, 0.02, 0.04])
    # box surface on a 4 mm lattice (faces only), deterministic
    u = np.arange(-1.0, 1.0001, 0.1)
    A, B = np.meshgrid(u, u, indexing="ij")
    faces = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            f = np.zeros((A.size, 3))
            f[:, axis] = sign
            f[:, [k for k in range(3) if k != axis]] = np.stack([A.ravel(), B.ravel()], 1)
            faces.append(f)
    box = np.unique(np.concatenate(faces), axis=0) * half
    obj = box[box[:, 2] > -half[2] + 1e-9] @ Rz.T + centre  # no bottom face: it sits on the table
    g = np.arange(0.33, 0.57, 0.006)
    X, Y = np.meshgrid(g, np.arange(-0.02, 0.22, 0.006), indexing="ij")
    table = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    # top-down: approach -z (world), closing across the box's 4 cm side (its local y)
    top = make_grasp(
        gripper, "open060", _frame([0.0, 0.0, -1.0], Rz @ [0.0, -1.0, 0.0]), [0.45, 0.10, 0.15],
        matching_error=2.1e-5, clearance=0.004, com_distance=0.041, score=-0.031, particle=17,
    )  # fmt: skip
    # side: approach along the box's local +x, 1 cm above mid-height, closing across its 4 cm side
    side_dir = Rz @ [1.0, 0.0, 0.0]
    side_t = centre + np.array([0.0, 0.0, 0.01]) - side_dir * (half[0] + 0.085)
    side = make_grasp(
        gripper, "open060", _frame(side_dir, Rz @ [0.0, 1.0, 0.0]), side_t,
        matching_error=3.4e-5, clearance=0.006, com_distance=0.035, score=-0.047, particle=203,
    )  # fmt: skip
    result = PlanResult(method="as-icp", gripper=gripper.name, grasps=[top, side])
    return obj, table, result


def example_json(result: PlanResult) -> str:
    """The first grasp as grasps.json stores it, numbers rounded for the doc."""
    d = result.to_dict()
    g = d["grasps"][0]
    for k in ("pose", "pregrasp", "tcp"):
        g[k] = [_f(v) for v in g[k]]
    g["joints"] = {k: _f(v) for k, v in g["joints"].items()}
    short = {"schema": d["schema"], "schema_version": d["schema_version"], "method": d["method"],
             "gripper": d["gripper"], "grasps": [g]}  # fmt: skip
    text = json.dumps(short, indent=2)
    # one line per vector keeps the doc readable
    return re.sub(r"\[\s+([^\[\]{}]*?)\s+\]", lambda m: "[" + " ".join(m.group(1).split()) + "]", text)


def run_example(json_text: str, code: str = EXAMPLE_CODE) -> str:
    """Run the example code next to a grasps.json holding ``json_text``; return what it prints."""
    out = io.StringIO()
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "grasps.json").write_text(json_text)
        with contextlib.chdir(tmp), contextlib.redirect_stdout(out):
            exec(compile(code, "frames_example.py", "exec"), {"__name__": "__main__"})
    return out.getvalue()


def tcp_table(grippers) -> str:
    """Markdown table of every preshape's TCP offset (gripper frame, mm)."""
    rows = [
        "| gripper | preshape | driven joints | TCP x [mm] | TCP y [mm] | TCP z [mm] |",
        "|---|---|---|---:|---:|---:|",
    ]
    for g in grippers:
        driven = list(g.description.actuation.joints)
        for p in g.preshapes:
            joints = ", ".join(f"{k} = {p.joints[k]:.4g}" for k in driven if k in p.joints)
            x, y, z = (1e3 * float(v) for v in p.tcp)
            rows.append(f"| `{g.name}` | `{p.name}` | {joints} | {_f(x, 1):.1f} | {_f(y, 1):.1f} | {_f(z, 1):.1f} |")
    return "\n".join(rows)


def replace_block(text: str, name: str, body: str) -> str:
    begin, end = f"<!-- BEGIN generated:{name} -->", f"<!-- END generated:{name} -->"
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if not pattern.search(text):
        raise SystemExit(f"{DOC}: markers for {name!r} are missing")
    return pattern.sub(lambda _: f"{begin}\n{body.rstrip()}\n{end}", text, count=1)


def generated_doc(text: str, grippers, result: PlanResult) -> str:
    js = example_json(result)
    text = replace_block(text, "tcp-table", tcp_table(grippers))
    text = replace_block(text, "example-json", f"```json\n{js}\n```")
    text = replace_block(text, "example-code", f"```python\n{EXAMPLE_CODE}```")
    text = replace_block(text, "example-output", f"```text\n{run_example(js)}```")
    return text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only check that FRAMES.md is up to date")
    args = ap.parse_args(argv)
    grippers = [load_gripper(n) for n in GRIPPERS]
    franka = grippers[0]
    obj, table, result = example_scene(franka)
    text = DOC.read_text()
    new = generated_doc(text, grippers, result)
    if args.check:
        if new != text:
            print(f"{DOC} is out of date: run python scripts/make_frame_figures.py", file=sys.stderr)
            return 1
        return 0
    for g in grippers:
        print(viz.draw_frames(g, IMG / f"frames_{g.name}.png"))
    title = "worked example: franka, a top-down (#1) and a side grasp (#2) on a 6 x 4 x 8 cm box (object frame, z up)"
    print(viz.draw_grasps(obj, result, franka, IMG / "frames_example.png", table=table, title=title))
    if new != text:
        DOC.write_text(new)
        print(f"updated {DOC}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
