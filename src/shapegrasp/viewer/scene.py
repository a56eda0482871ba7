"""What the 3D viewer shows, as viser scene nodes (docs/VIEWER.md).

Three views, each a class that adds its nodes under one root and its controls to the GUI panel:

* :class:`PlanView` — a plan JSON with its cloud: the object and table points coloured apart, the
  top-k grasps as the hand's mesh at its preshape (:meth:`Gripper.preshape_mesh`) and flange pose,
  the pre-grasp waypoint and the approach path; a slider over the ranking (or a click on a hand)
  selects a grasp, which turns red and shows its score, matching error, clearance and contacts.
* :class:`RunView` — an ``eval``/``compare`` run directory: a slider steps through the trials,
  each shown with its view (when ``--save-views`` kept it) or the object at its settled pose, the
  executed grasp and its outcome and failure reason; "Replay" runs the trial again in the harness
  (trials are deterministic) and animates the recorded trajectory, fingers included.
* :class:`EnergyView` — the learned energy over a top-down slice of TCP positions, as coloured
  points over the prepared cloud.

Node names are stable (``/plan/grasps/0/hand``, ``/plan/cloud/object``, ...): tests and users can
find them with ``server.scene.get_handle_by_name``.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["PlanView", "RunView", "EnergyView", "OBJECT_RGB", "TABLE_RGB", "SELECTED_RGB", "OTHER_RGB", "frame_camera"]

OBJECT_RGB = (40, 110, 220)  # object points
TABLE_RGB = (175, 175, 175)  # table points
SELECTED_RGB = (220, 40, 40)  # the selected grasp's hand
OTHER_RGB = (240, 160, 60)  # the other grasps' hands
TABLE_HEIGHT = 0.004  # m above the table plane: points this low count as table


def frame_camera(server, centre: np.ndarray, size: float) -> None:
    """Point the initial camera at ``centre`` from the side (-y) and above, at a distance that shows
    ``size``: the hands come in from the robot side (-x) and from above, so from there the fingers
    are seen side-on, with the object between them."""
    c = np.asarray(centre, dtype=np.float64)
    d = max(float(size), 0.12) * 3.0
    server.scene.set_up_direction("+z")
    server.initial_camera.position = tuple(c + d * np.array([0.25, -0.85, 0.55]))
    server.initial_camera.look_at = tuple(c)
    server.initial_camera.up = (0.0, 0.0, 1.0)


def _split_table(points: np.ndarray, plan_frame: dict[str, Any] | None) -> tuple[np.ndarray, np.ndarray]:
    """Object and table points of a cloud: with the plan's frame (table at z = 0 of the planning
    frame), the points within TABLE_HEIGHT of that plane are the table."""
    pts = np.asarray(points, dtype=np.float64)
    if not plan_frame or not plan_frame.get("has_table") or "T_cloud_plan" not in plan_frame:
        return pts, pts[:0]
    from shapegrasp.geometry import transforms as tf

    local = tf.inverse_transform_points(np.asarray(plan_frame["T_cloud_plan"], dtype=np.float64), pts)
    table = local[:, 2] <= TABLE_HEIGHT
    return pts[~table], pts[table]


def _quality_lines(grasp) -> list[str]:
    q = grasp.quality or {}
    out = []
    if q:
        out.append(
            f"observed points between the fingers {q.get('region_points', float('nan')):.0f}, "
            f"sides touching {q.get('touch_sides', float('nan')):.0f} (seen {q.get('seen_sides', float('nan')):.0f}), "
            f"alignment {q.get('alignment', float('nan')):.2f}"
        )
    return out


class PlanView:
    """A plan and its cloud (see the module docstring).

    Args:
        server: a ``viser.ViserServer``.
        plan: the :class:`~shapegrasp.planners.result.PlanResult`.
        gripper: the :class:`~shapegrasp.grippers.Gripper` it was planned with.
        cloud: ``(N, 3)`` the input cloud (the plan's frame), or None.
        top: how many grasps to show.
        root: name prefix of every node.
        gui: add the slider and the info panel.
    """

    def __init__(self, server, plan, gripper, cloud: np.ndarray | None = None, top: int = 10, root: str = "/plan", gui: bool = True):
        self.server = server
        self.plan = plan
        self.gripper = gripper
        self.root = root
        self.grasps = list(plan.grasps)[: max(int(top), 0)]
        self.nodes: dict[str, Any] = {}
        self.selected = -1
        sc = server.scene
        centre, size = np.zeros(3), 0.2
        if cloud is not None and len(cloud):
            obj, table = _split_table(cloud, plan.frame)
            if len(obj):
                self.nodes["cloud/object"] = sc.add_point_cloud(
                    f"{root}/cloud/object", obj.astype(np.float32), OBJECT_RGB, point_size=0.004
                )
                centre = obj.mean(0)
                size = float(np.ptp(obj, axis=0).max())
            if len(table):
                self.nodes["cloud/table"] = sc.add_point_cloud(f"{root}/cloud/table", table.astype(np.float32), TABLE_RGB, point_size=0.002)
        elif self.grasps:
            centre = np.mean([g.tcp for g in self.grasps], axis=0)
        for r, g in enumerate(self.grasps):
            self._add_grasp(r, g)
        frame_camera(server, centre, size)
        self.info = None
        if gui and self.grasps:
            with server.gui.add_folder(f"{plan.method} · {plan.gripper}"):
                self.slider = server.gui.add_slider("rank", 1, len(self.grasps), 1, 1, hint="grasp of the ranking to inspect")
                self.show_all = server.gui.add_checkbox("show every grasp", True)
                self.info = server.gui.add_markdown("")

            @self.slider.on_update
            def _(_event) -> None:
                self.select(int(self.slider.value) - 1)

            @self.show_all.on_update
            def _(_event) -> None:
                self._visibility()

        elif gui:
            server.gui.add_markdown(f"**{plan.method}** returned no collision-free grasp.")
        if self.grasps:
            self.select(0)

    def _add_grasp(self, r: int, g) -> None:
        sc = self.server.scene
        base = f"{self.root}/grasps/{r}"
        mesh = self.gripper.preshape_mesh(self.gripper.preshape_of(g.preshape, g.preshape_index).index)
        pose = np.asarray(g.pose, dtype=np.float64)
        kw = {"position": pose[:3], "wxyz": pose[3:] / np.linalg.norm(pose[3:])}
        v, f = np.asarray(mesh.vertices, dtype=np.float32), np.asarray(mesh.faces, dtype=np.uint32)
        self.nodes[f"grasps/{r}/hand"] = sc.add_mesh_simple(f"{base}/hand", v, f, color=OTHER_RGB, opacity=0.2, **kw)
        self.nodes[f"grasps/{r}/hand_selected"] = sc.add_mesh_simple(
            f"{base}/hand_selected", v, f, color=SELECTED_RGB, opacity=None, visible=False, **kw
        )
        pre = np.asarray(g.pregrasp, dtype=np.float64)
        seg = np.array([[pre[:3], pose[:3]]], dtype=np.float32)
        self.nodes[f"grasps/{r}/approach"] = sc.add_line_segments(f"{base}/approach", seg, (90, 90, 90), thickness=0.0015)
        self.nodes[f"grasps/{r}/pregrasp"] = sc.add_frame(
            f"{base}/pregrasp", axes_length=0.02, axes_radius=0.0012, position=pre[:3], wxyz=pre[3:] / np.linalg.norm(pre[3:])
        )
        for key in ("hand", "hand_selected"):
            self.nodes[f"grasps/{r}/{key}"].on_click(lambda _e, r=r: self.select(r, from_click=True))

    def _visibility(self) -> None:
        every = getattr(self, "show_all", None) is None or bool(self.show_all.value)
        for r in range(len(self.grasps)):
            sel = r == self.selected
            self.nodes[f"grasps/{r}/hand"].visible = (not sel) and every
            self.nodes[f"grasps/{r}/hand_selected"].visible = sel
            for k in ("approach", "pregrasp"):
                self.nodes[f"grasps/{r}/{k}"].visible = sel or every

    def describe(self, r: int) -> str:
        g = self.grasps[r]
        rms = math.sqrt(max(g.matching_error, 0.0)) * 1000 if math.isfinite(g.matching_error) else float("nan")
        lines = [
            f"**#{r + 1} of {len(self.plan.grasps)}** · preshape `{g.preshape}`",
            f"score {g.score:.3f} · matching error {rms:.1f} mm rms · clearance {g.clearance * 1000:.1f} mm · "
            f"TCP to CoM {g.com_distance * 100:.1f} cm",
            *_quality_lines(g),
            "pose (x y z qw qx qy qz): " + " ".join(f"{v:.4f}" for v in g.pose),
        ]
        if g.energy is not None:
            lines.insert(2, f"energy {g.energy:.3f}")
        return "\n\n".join(lines)

    def select(self, r: int, from_click: bool = False) -> None:
        if not 0 <= r < len(self.grasps):
            return
        self.selected = r
        self._visibility()
        if self.info is not None:
            self.info.content = self.describe(r)
            if from_click and int(self.slider.value) != r + 1:
                self.slider.value = r + 1


def _trial_files(run: Path) -> list[tuple[str, Path]]:
    """``(label, folder)`` of every eval run under ``run`` (itself, or a compare run's methods)."""
    if (run / "trials.jsonl").is_file():
        return [(run.name, run)]
    return [(d.name, d) for d in sorted(run.iterdir()) if d.is_dir() and (d / "trials.jsonl").is_file()]


class RunView:
    """An ``eval`` or ``compare`` run directory (see the module docstring)."""

    def __init__(self, server, run_dir: str | Path, gui: bool = True):
        import json

        from shapegrasp.errors import InputFileError
        from shapegrasp.pipelines.eval import read_records

        self.server = server
        self.run = Path(run_dir)
        runs = _trial_files(self.run)
        if not runs:
            raise InputFileError(f"{self.run}: no trials.jsonl here or in a sub-folder (an eval or compare output directory?)")
        self.runs = {label: (d, read_records(d / "trials.jsonl")) for label, d in runs}
        self.configs = {}
        for label, (d, _) in self.runs.items():
            try:
                self.configs[label] = json.loads((d / "run.json").read_text()).get("config", {})
            except (OSError, json.JSONDecodeError):
                self.configs[label] = {}
        self.label = next(iter(self.runs))
        self.nodes: dict[str, Any] = {}
        self._grippers: dict[str, Any] = {}
        self._objects: dict[tuple[str, float], Any] = {}
        self._lock = threading.Lock()
        self.index = 0
        self.info = None
        if gui:
            with server.gui.add_folder("run"):
                self.method = server.gui.add_dropdown("method", tuple(self.runs), initial_value=self.label)
                n = max(len(self.records) - 1, 0)
                self.slider = server.gui.add_slider("trial", 0, max(n, 1), 1, 0, disabled=n == 0)
                self.replay = server.gui.add_button("Replay in the simulator")
                self.info = server.gui.add_markdown("")

            @self.method.on_update
            def _(_e) -> None:
                self.label = self.method.value
                self.slider.max = max(len(self.records) - 1, 1)
                self.slider.value = 0
                self.show(0)

            @self.slider.on_update
            def _(_e) -> None:
                self.show(int(self.slider.value))

            @self.replay.on_click
            def _(_e) -> None:
                self.play()

        self.show(0)

    @property
    def records(self) -> list[dict]:
        return self.runs[self.label][1]

    def gripper(self):
        from shapegrasp.grippers import load_gripper

        name = self.configs[self.label].get("gripper", "franka")
        if name not in self._grippers:
            self._grippers[name] = load_gripper(name, progress=False)
        return self._grippers[name]

    def _object(self, rec: dict):
        from shapegrasp.data.objects import load_object

        key = (rec["object"], float(rec.get("scale", 1.0)))
        if key not in self._objects:
            self._objects[key] = load_object(rec["object"]).rescaled(key[1])
        return self._objects[key]

    def _object_mesh(self, rec: dict):
        import trimesh

        return trimesh.util.concatenate([p.mesh for p in self._object(rec).parts])

    def _clear(self) -> None:
        for h in self.nodes.values():
            h.remove()
        self.nodes = {}

    def describe(self, rec: dict) -> str:
        outcome = "**held** after the shake" if rec.get("success") else f"**failed**: {rec.get('failure')}"
        lines = [
            f"`{self.label}` trial {self.index + 1} of {len(self.records)} · `{rec['object']}` yaw {rec.get('yaw', 0):g}° · {outcome}",
        ]
        if rec.get("detail"):
            lines.append(str(rec["detail"]))
        g = rec.get("grasp")
        if g:
            rms = math.sqrt(max(g["matching_error"], 0.0)) * 1000 if g.get("matching_error") is not None else float("nan")
            lines.append(f"grasp: preshape `{g['preshape']}`, score {g.get('score') or float('nan'):.3f}, matching error {rms:.1f} mm rms")
        lines.append(f"{rec.get('n_points', '?')} points in the view · plan {rec.get('plan_time', float('nan')):.2f} s")
        return "\n\n".join(lines)

    def show(self, index: int) -> None:
        from shapegrasp.geometry import transforms as tf
        from shapegrasp.pipelines.eval import key_filename

        if not self.records:
            return
        with self._lock:
            self.index = int(np.clip(index, 0, len(self.records) - 1))
            rec = self.records[self.index]
            self._clear()
            sc = self.server.scene
            run_dir = self.runs[self.label][0]
            view = run_dir / "views" / f"{key_filename(rec['key'])}.npz"
            centre, size = np.zeros(3), 0.2
            if view.is_file():
                with np.load(view) as z:
                    pts, labels = z["points"], z["labels"]
                obj, table = pts[labels == 1], pts[labels != 1]
                self.nodes["cloud/object"] = sc.add_point_cloud("/run/cloud/object", obj.astype(np.float32), OBJECT_RGB, point_size=0.003)
                if len(table):
                    self.nodes["cloud/table"] = sc.add_point_cloud(
                        "/run/cloud/table", table.astype(np.float32), TABLE_RGB, point_size=0.002
                    )
                if len(obj):
                    centre, size = obj.mean(0), float(np.ptp(obj, axis=0).max())
            settled = rec.get("settled_pose")
            if settled is not None:
                try:
                    mesh = self._object_mesh(rec)
                    self.nodes["object"] = sc.add_mesh_simple(
                        "/run/object",
                        np.asarray(mesh.vertices, dtype=np.float32),
                        np.asarray(mesh.faces, dtype=np.uint32),
                        color=(120, 160, 230),
                        opacity=0.45 if view.is_file() else 0.9,
                        position=np.asarray(settled[:3]),
                        wxyz=np.asarray(settled[3:]),
                    )
                    if not view.is_file():
                        v = tf.transform_points(np.asarray(settled, dtype=np.float64), np.asarray(mesh.vertices))
                        centre, size = v.mean(0), float(np.ptp(v, axis=0).max())
                except Exception:  # an object this library version cannot load: show the rest
                    pass
            g = rec.get("grasp")
            if g:
                gripper = self.gripper()
                mesh = gripper.preshape_mesh(gripper.preshape_of(g["preshape"]).index)
                pose = np.asarray(g["pose"], dtype=np.float64)
                color = (40, 170, 70) if rec.get("success") else SELECTED_RGB
                self.nodes["hand"] = sc.add_mesh_simple(
                    "/run/hand",
                    np.asarray(mesh.vertices, dtype=np.float32),
                    np.asarray(mesh.faces, dtype=np.uint32),
                    color=color,
                    opacity=0.8,
                    position=pose[:3],
                    wxyz=pose[3:] / np.linalg.norm(pose[3:]),
                )
            frame_camera(self.server, centre, size)
            if self.info is not None:
                self.info.content = self.describe(rec)

    def trajectory(self, rec: dict) -> dict[str, np.ndarray]:
        """Run the trial of ``rec`` again in the harness with its run's settings, recording it."""
        import dacite

        from shapegrasp.errors import ConfigError
        from shapegrasp.sim.scene import Scene, SimConfig
        from shapegrasp.sim.trial import TrialConfig, run_trial

        g = rec.get("grasp")
        if not g:
            raise ConfigError("this trial executed no grasp (the planner returned none)")
        if rec.get("scene_objects"):
            raise ConfigError(
                "the viewer replays single-object trials only; replay a cluttered-table trial with "
                "`shapegrasp execute` on the plan that `eval --save-plans` wrote"
            )
        cfg = self.configs[self.label]
        sim = dacite.from_dict(SimConfig, cfg.get("sim", {}), config=dacite.Config(cast=[tuple])) if cfg.get("sim") else SimConfig()
        trial = (
            dacite.from_dict(TrialConfig, cfg.get("trial", {}), config=dacite.Config(cast=[tuple])) if cfg.get("trial") else TrialConfig()
        )
        scene = Scene(self._object(rec), self.gripper(), sim)
        res = run_trial(scene, np.asarray(g["pose"], dtype=np.float64), dict(g["joints"]), float(rec.get("yaw", 0.0)), trial, record=True)
        traj = dict(res.trajectory or {})
        traj["finger_joints"] = list(scene.finger_joint_names)
        traj["success"] = res.success
        return traj

    def play(self, speed: float = 1.0) -> dict[str, np.ndarray]:
        """Replay the shown trial: the hand (its parts moved by the recorded finger joints) and the
        object follow the recorded poses at ``speed`` × real time."""
        from shapegrasp.geometry import transforms as tf
        from shapegrasp.grippers.model import PREFIX, geom_hulls, hand_model

        rec = self.records[self.index]
        if self.info is not None:
            self.info.content = self.describe(rec) + "\n\n*simulating ...*"
        traj = self.trajectory(rec)
        gripper = self.gripper()
        import mujoco

        model = hand_model(gripper.description)
        data = mujoco.MjData(model)
        hulls = geom_hulls(model)
        adr = [int(model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, PREFIX + n)]) for n in traj["finger_joints"]]
        sc = self.server.scene
        with self._lock:
            if "hand" in self.nodes:
                self.nodes["hand"].visible = False
            parts = {
                gid: sc.add_mesh_simple(
                    f"/run/replay/part{gid}",
                    np.asarray(h.vertices, dtype=np.float32),
                    np.asarray(h.faces, dtype=np.uint32),
                    color=(40, 170, 70) if traj["success"] else SELECTED_RGB,
                    opacity=0.85,
                )
                for gid, (_, h) in hulls.items()
            }
            self.nodes.update({f"replay/{gid}": h for gid, h in parts.items()})
        t_prev = None
        for k in range(len(traj["time"])):
            data.qpos[adr] = traj["fingers"][k]
            mujoco.mj_kinematics(model, data)
            hand = np.asarray(traj["hand"][k], dtype=np.float64)
            for gid, h in parts.items():
                q = np.zeros(4)
                mujoco.mju_mat2Quat(q, data.geom_xmat[gid])
                world = tf.compose_poses(hand, np.concatenate([data.geom_xpos[gid], q]))
                h.position, h.wxyz = world[:3], world[3:]
            if "object" in self.nodes:
                o = np.asarray(traj["object"][k], dtype=np.float64)
                self.nodes["object"].position, self.nodes["object"].wxyz = o[:3], o[3:]
            t = float(traj["time"][k])
            if t_prev is not None:
                time.sleep(max(0.0, (t - t_prev) / max(speed, 1e-3)))
            t_prev = t
        if self.info is not None:
            same = "the same outcome as recorded" if bool(traj["success"]) == bool(rec.get("success")) else "**a different outcome**"
            self.info.content = self.describe(rec) + f"\n\nreplayed: {'held' if traj['success'] else 'failed'} ({same})"
        return traj


class EnergyView:
    """The energy over a top-down slice of TCP positions (:func:`shapegrasp.pipelines.energy_map.energy_slice`)."""

    def __init__(self, server, planning_input, grid: dict[str, Any], gui: bool = True):
        from matplotlib import colormaps

        sc = server.scene
        self.nodes: dict[str, Any] = {}
        R = np.asarray(planning_input.object_points)
        C = np.asarray(planning_input.scene_points)
        self.nodes["cloud/object"] = sc.add_point_cloud("/energy/cloud/object", R.astype(np.float32), OBJECT_RGB, point_size=0.003)
        table = C[C[:, 2] <= TABLE_HEIGHT] if planning_input.has_table else C[:0]
        if len(table):
            self.nodes["cloud/table"] = sc.add_point_cloud("/energy/cloud/table", table.astype(np.float32), TABLE_RGB, point_size=0.002)
        X, Y = np.meshgrid(np.asarray(grid["x"]), np.asarray(grid["y"]), indexing="xy")
        E = np.asarray(grid["energy"], dtype=np.float64)
        if E.shape != X.shape:
            X, Y = X.T, Y.T
        lo, hi = np.nanpercentile(E, 2), np.nanpercentile(E, 98)
        norm = np.clip((E - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
        rgb = (colormaps["viridis_r"](norm.ravel())[:, :3] * 255).astype(np.uint8)  # low energy (good) bright
        pts = np.c_[X.ravel(), Y.ravel(), np.full(X.size, float(grid["height"]))].astype(np.float32)
        self.nodes["slice"] = sc.add_point_cloud("/energy/slice", pts, rgb, point_size=0.004)
        frame_camera(server, R.mean(0), float(np.ptp(R, axis=0).max()))
        if gui:
            server.gui.add_markdown(
                f"energy at TCP height {float(grid['height']) * 100:.1f} cm, yaw {grid.get('yaw_deg', 0):g}°, preshape "
                f"`{grid.get('preshape', '?')}`: bright = low energy (predicted to hold); range {np.nanmin(E):.3f} .. {np.nanmax(E):.3f}"
            )
