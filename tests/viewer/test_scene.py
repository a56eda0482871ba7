"""The viewer's scenes hold the expected nodes (no browser needed)."""

from __future__ import annotations

import numpy as np
import pytest

from shapegrasp.errors import ConfigError, GripperError, InputFileError
from shapegrasp.viewer.scene import EnergyView, PlanView, RunView


def _node(server, name):
    h = server.scene.get_handle_by_name(name)
    assert h is not None, f"no scene node {name}"
    return h


def test_plan_view_has_cloud_hands_and_approach_paths(viser_server, bundled_plan, sim_gripper):
    plan, pts = bundled_plan
    view = PlanView(viser_server, plan, sim_gripper("franka"), pts, top=4)
    assert len(view.grasps) == min(4, len(plan.grasps)) >= 2
    obj, table = _node(viser_server, "/plan/cloud/object"), _node(viser_server, "/plan/cloud/table")
    assert obj is not None and table is not None
    n_obj = len(view.nodes["cloud/object"].points)
    n_table = len(view.nodes["cloud/table"].points)
    assert n_obj + n_table == len(pts) and n_obj > 100 and n_table > 100
    for r, g in enumerate(view.grasps):
        hand = _node(viser_server, f"/plan/grasps/{r}/hand")
        assert np.allclose(hand.position, g.pose[:3]) and np.allclose(np.abs(np.dot(hand.wxyz, g.pose[3:])), 1.0, atol=1e-6)
        seg = view.nodes[f"grasps/{r}/approach"].points  # (1, 2, 3): pre-grasp to grasp
        assert np.allclose(seg[0, 0], g.pregrasp[:3], atol=1e-6) and np.allclose(seg[0, 1], g.pose[:3], atol=1e-6)
        _node(viser_server, f"/plan/grasps/{r}/pregrasp")
    # the best grasp starts selected; selecting another moves the highlight and the details
    assert view.selected == 0 and view.nodes["grasps/0/hand_selected"].visible and not view.nodes["grasps/1/hand_selected"].visible
    view.select(1)
    assert view.nodes["grasps/1/hand_selected"].visible and not view.nodes["grasps/0/hand_selected"].visible
    assert view.nodes["grasps/0/hand"].visible and not view.nodes["grasps/1/hand"].visible
    text = view.info.content
    assert "#2 of" in text and f"{view.grasps[1].score:.3f}" in text and "mm rms" in text and "clearance" in text
    assert view.slider.max == len(view.grasps)


def test_the_hand_mesh_is_the_preshape_the_grasp_was_planned_with(sim_gripper):
    g = sim_gripper("franka")
    a, b = g.preshapes[0], g.preshapes[-1]

    def finger_span(p):  # the fingers' extent across the closing axis, beyond the TCP
        v = np.asarray(g.preshape_mesh(p.index).vertices)
        return np.ptp(v[v[:, 2] > p.tcp[2], 1])

    # each finger moves by its joint value: the span changes by twice the change of the joint
    change = 2 * (b.joints["panda_finger_joint1"] - a.joints["panda_finger_joint1"])
    assert abs(change) > 0.01
    assert finger_span(b) - finger_span(a) == pytest.approx(change, abs=1e-3)
    with pytest.raises(GripperError, match="no preshape"):
        g.preshape_mesh(99)


def test_a_plan_of_another_gripper_is_refused(viser_server, bundled_plan, sim_gripper):
    plan, pts = bundled_plan
    with pytest.raises(GripperError, match="not a preshape"):
        PlanView(viser_server, plan, sim_gripper("kg3"), pts)


def test_run_view_steps_through_trials_and_replays_them(viser_server, tmp_path):
    from shapegrasp.pipelines.eval import EvalConfig, run_eval
    from shapegrasp.planners.topdown import TopDownPlanner
    from shapegrasp.sim.trial import TrialConfig

    cfg = EvalConfig(
        objects="cube",
        method="sim-topdown",
        view="full",
        trials=1,
        yaws=(0.0, 90.0),
        trial=TrialConfig(hold_time=0.5, shake_cycles=1),
        full_points=600,
    )
    run_eval(cfg, tmp_path / "run", planner=TopDownPlanner(), workers=1, progress=False, save_views=True)
    view = RunView(viser_server, tmp_path / "run")
    assert len(view.records) == 2
    _node(viser_server, "/run/cloud/object")
    _node(viser_server, "/run/object")
    hand = _node(viser_server, "/run/hand")
    assert np.allclose(hand.position, view.records[0]["grasp"]["pose"][:3])
    assert "held" in view.info.content or "failed" in view.info.content
    view.show(1)
    assert np.allclose(view.nodes["hand"].position, view.records[1]["grasp"]["pose"][:3])
    traj = view.play(speed=1000.0)  # the trial again, recorded, and animated
    assert bool(traj["success"]) == bool(view.records[1]["success"])
    assert len(traj["time"]) > 50 and "same outcome" in view.info.content
    with pytest.raises(ConfigError, match="single-object trials only"):  # never a lone object for a cluttered table
        view.trajectory({**view.records[0], "scene_objects": ["cube", "lego"]})
    # a compare directory holds one run per method
    assert list(RunView(viser_server, tmp_path, gui=False).runs) == ["run"]
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputFileError, match="no trials.jsonl"):
        RunView(viser_server, tmp_path / "empty")


def test_energy_view_shows_the_slice_over_the_cloud(viser_server):
    from shapegrasp.data.bundled import bundled_cloud
    from shapegrasp.io.prepare import prepare
    from shapegrasp.pipelines.energy_map import energy_slice

    pts, vp, _ = bundled_cloud()
    inp = prepare(pts, table="z0", viewpoint=vp)
    grid = energy_slice(inp, "franka", resolution=9)
    view = EnergyView(viser_server, inp, grid)
    sl = view.nodes["slice"]
    assert len(sl.points) == 81 and np.allclose(sl.points[:, 2], grid["height"], atol=1e-3)
    assert len(np.unique(sl.colors, axis=0)) > 5  # coloured by energy
    _node(viser_server, "/energy/cloud/object")
