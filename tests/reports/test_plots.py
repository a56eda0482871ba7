"""Pictures: grasps drawn where their poses put them, the frame figures, and docs/FRAMES.md kept in
step with the script that generates its tables and worked example."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from shapegrasp.errors import GripperError
from shapegrasp.geometry import quaternion as Q
from shapegrasp.geometry import transforms as tf
from shapegrasp.grippers import load_gripper
from shapegrasp.planners.result import PREGRASP_DISTANCE, Grasp, PlanResult
from shapegrasp.reports import plots as viz

ROOT = Path(__file__).resolve().parents[2]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def franka():
    return load_gripper("franka")


def make_grasp(gripper, index: int, pose: np.ndarray, score: float = 0.0) -> Grasp:
    """A grasp whose tcp and pregrasp are computed as the planners compute them."""
    p = gripper.preshapes[index]
    T = torch.as_tensor(pose, dtype=torch.float64)
    tcp = tf.transform_points(T, torch.as_tensor(p.tcp, dtype=torch.float64)[None])[0]
    pre = tf.translate_along_local(T, torch.tensor([0.0, 0.0, -PREGRASP_DISTANCE], dtype=torch.float64))
    nan = float("nan")
    return Grasp(
        pose=T.numpy(), preshape=p.name, preshape_index=p.index, joints=dict(p.joints), matching_error=nan,
        clearance=0.003, com_distance=0.02, score=score, pregrasp=pre.numpy(), tcp=tcp.numpy(),
    )  # fmt: skip


def random_poses(n: int, seed: int = 0) -> np.ndarray:
    g = torch.Generator().manual_seed(seed)
    q = Q.random_unit(n, generator=g, dtype=torch.float64)
    t = 0.3 * torch.rand(n, 3, generator=g, dtype=torch.float64) - 0.15
    return torch.cat([t, q], dim=-1).numpy()


def box_scene(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    obj = rng.uniform([-0.03, -0.02, 0.0], [0.03, 0.02, 0.08], size=(1500, 3))
    table = np.column_stack([rng.uniform(-0.15, 0.15, (800, 2)), np.zeros(800)])
    return obj, table


def top_down(gripper, n: int) -> list[Grasp]:
    """n grasps from above, yawed apart: approach -z, flange 15 cm above the table."""
    out = []
    for k in range(n):
        yaw = np.pi / 2 * k / max(n, 1)
        xyzw = (Rotation.from_euler("z", yaw) * Rotation.from_euler("x", np.pi)).as_quat()
        pose = np.concatenate([[0.01 * k, 0.0, 0.15], Q.xyzw_to_wxyz(torch.as_tensor(xyzw)).numpy()])
        out.append(make_grasp(gripper, k % len(gripper.preshapes), pose, score=-0.01 * k))
    return out


def is_png(path: Path) -> bool:
    return path.is_file() and path.stat().st_size > 5_000 and path.read_bytes()[:8] == PNG_MAGIC


@pytest.mark.parametrize("n", [0, 1, 3])
def test_draw_grasps_writes_a_png(tmp_path, franka, n):
    obj, table = box_scene(np.random.default_rng(n))
    out = viz.draw_grasps(obj, top_down(franka, n), franka, tmp_path / f"grasps{n}.png", table=table, title="t")
    assert out == tmp_path / f"grasps{n}.png"
    assert is_png(out)


def test_draw_grasps_takes_a_plan_result_and_draws_only_the_top(tmp_path, franka):
    obj, _ = box_scene(np.random.default_rng(3))
    result = PlanResult(method="as-icp", gripper="franka", grasps=top_down(franka, 8))
    assert is_png(viz.draw_grasps(obj, result, franka, tmp_path / "a.png", top=2))
    empty = PlanResult(method="as-icp", gripper="franka", grasps=[])
    assert is_png(viz.draw_grasps(obj, empty, franka, tmp_path / "b.png"))


@pytest.mark.parametrize("name", ["franka", "kg3", "barrett"])
def test_draw_frames_writes_a_png_per_gripper(tmp_path, name):
    assert is_png(viz.draw_frames(load_gripper(name), tmp_path / f"{name}.png"))


def test_posed_gripper_lies_where_the_pose_says(franka):
    for k, pose in enumerate(random_poses(6)):
        g = make_grasp(franka, k % len(franka.preshapes), pose)
        p = franka.preshapes[g.preshape_index]
        # the inner surface's centroid is the TCP, wherever the hand is posed
        S = viz.grasp_points(g, franka, "S")
        assert np.abs(S.mean(axis=0) - g.tcp).max() < 1e-6
        # every point of G goes through p' = R(q) p + t, checked against scipy (xyzw)
        R = Rotation.from_quat(Q.wxyz_to_xyzw(torch.as_tensor(pose[3:])).numpy()).as_matrix()
        G = viz.grasp_points(g, franka, "G")
        assert G.shape == p.points_G.shape
        assert np.abs(G - (p.points_G @ R.T + pose[:3])).max() < 1e-9
        # the pre-grasp is 15 cm behind the flange, against the drawn approach axis R[:, 2]
        assert np.abs(g.pregrasp[:3] - (pose[:3] - PREGRASP_DISTANCE * R[:, 2])).max() < 1e-9
        # subsampling keeps posed points of G
        few = viz.grasp_points(g, franka, "G", max_points=100)
        assert len(few) == 100
        assert np.abs(few[:, None, :] - G[None]).sum(-1).min(axis=1).max() < 1e-12


def test_preshape_is_found_by_name_and_unknown_ones_are_refused(franka):
    g = make_grasp(franka, 3, random_poses(1)[0])
    by_name = Grasp.from_dict({k: v for k, v in g.to_dict().items() if k != "preshape_index"})
    assert by_name.preshape_index == -1
    assert np.allclose(viz.grasp_points(by_name, franka), viz.grasp_points(g, franka))
    g.preshape, g.preshape_index = "no-such-preshape", -1
    with pytest.raises(GripperError, match="no-such-preshape"):
        viz.grasp_points(g, franka)


def test_frames_doc_matches_its_generator():
    """FRAMES.md's TCP table, example JSON, code and printout are what the script makes now."""
    spec = importlib.util.spec_from_file_location("make_frame_figures", ROOT / "scripts" / "make_frame_figures.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    grippers = [load_gripper(n) for n in mod.GRIPPERS]
    _, _, result = mod.example_scene(grippers[0])
    text = mod.DOC.read_text()
    assert mod.generated_doc(text, grippers, result) == text, "run python scripts/make_frame_figures.py"
    # the example grasp is consistent with the formulas the doc states
    g = result.grasps[0]
    T = tf.pose_to_matrix(torch.as_tensor(g.pose)).numpy()
    assert np.allclose(T[:3, :3] @ grippers[0].preshapes[g.preshape_index].tcp + T[:3, 3], g.tcp)
    assert np.allclose(T @ [0, 0, -PREGRASP_DISTANCE, 1], [*g.pregrasp[:3], 1])
