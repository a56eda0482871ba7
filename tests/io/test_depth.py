"""Depth images: back-projection (OpenCV frame), PNG/npy reading, intrinsics JSON, world frame."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from shapegrasp.errors import CloudError, InputFileError
from shapegrasp.geometry import quaternion as quat
from shapegrasp.io.depth import PinholeIntrinsics, depth_to_cloud, read_depth, read_depth_image, write_depth

CAM = PinholeIntrinsics(fx=300.0, fy=320.0, cx=31.5, cy=23.5, width=64, height=48)


def test_plane_at_known_depth_and_known_pixel():
    depth = np.full((48, 64), 0.7)
    pts = depth_to_cloud(depth, CAM)
    assert pts.shape == (48 * 64, 3)
    np.testing.assert_allclose(pts[:, 2], 0.7)
    # Row-major order: pixel (u=10, v=5) is point 5 * 64 + 10; x right, y down.
    np.testing.assert_allclose(pts[5 * 64 + 10], [(10 - 31.5) * 0.7 / 300.0, (5 - 23.5) * 0.7 / 320.0, 0.7])
    # The principal point looks straight down the optical axis.
    cam = PinholeIntrinsics(fx=300.0, fy=300.0, cx=20.0, cy=10.0, width=64, height=48)
    p = depth_to_cloud(depth, cam)[10 * 64 + 20]
    np.testing.assert_allclose(p, [0.0, 0.0, 0.7], atol=1e-15)
    # Re-projection gives the pixel grid back.
    u = pts[:, 0] * CAM.fx / pts[:, 2] + CAM.cx
    v = pts[:, 1] * CAM.fy / pts[:, 2] + CAM.cy
    vv, uu = np.mgrid[0:48, 0:64]
    np.testing.assert_allclose(u, uu.ravel(), atol=1e-9)
    np.testing.assert_allclose(v, vv.ravel(), atol=1e-9)


def test_invalid_depths_are_dropped():
    depth = np.full((48, 64), 0.5)
    depth[0, :] = 0.0
    depth[1, :3] = np.nan
    depth[2, :2] = -1.0
    depth[3, 0] = np.inf
    depth[4, 0] = 5.0
    assert len(depth_to_cloud(depth, CAM)) == 48 * 64 - 64 - 3 - 2 - 1
    assert len(depth_to_cloud(depth, CAM, max_depth=2.0)) == 48 * 64 - 64 - 3 - 2 - 1 - 1


def test_size_mismatch_is_an_error():
    with pytest.raises(CloudError, match="64x48"):
        depth_to_cloud(np.ones((64, 48)), CAM)


@pytest.mark.parametrize("suffix,scale", [(".png", None), (".png", 0.0005), (".npy", None), (".npy", 0.001)])
def test_read_depth_png_and_npy(tmp_path, suffix, scale):
    rng = np.random.default_rng(0)
    depth = np.round(rng.uniform(0.3, 1.2, (48, 64)), 3)  # whole millimetres: exact in 16 bits
    depth[:5] = 0.0
    img = write_depth(tmp_path / f"d{suffix}", depth, depth_scale=scale)
    cam = PinholeIntrinsics(**{**CAM.to_dict(), "depth_scale": scale})
    cam.to_json(tmp_path / "cam.json")
    np.testing.assert_allclose(read_depth_image(img, scale), depth, atol=1e-12)
    pts = read_depth(img, tmp_path / "cam.json")
    np.testing.assert_allclose(pts, depth_to_cloud(depth, CAM), atol=1e-12)


def test_png_default_scale_is_millimetres(tmp_path):
    from PIL import Image

    Image.fromarray(np.full((48, 64), 1234, dtype=np.uint16)).save(tmp_path / "d.png")
    np.testing.assert_allclose(read_depth_image(tmp_path / "d.png"), 1.234)


def test_world_frame_from_T_world_camera(tmp_path):
    q = quat.normalize(torch.tensor([0.3, -0.8, 0.2, 0.4], dtype=torch.float64))
    T = [0.1, -0.2, 0.9] + q.tolist()
    cam = PinholeIntrinsics(**{**CAM.to_dict(), "T_world_camera": T})
    cam.to_json(tmp_path / "cam.json")
    depth = np.full((48, 64), 0.6)
    np.save(tmp_path / "d.npy", depth)
    pts_w = read_depth(tmp_path / "d.npy", tmp_path / "cam.json")
    pts_c = depth_to_cloud(depth, CAM)
    R = quat.to_rotmat(q).numpy()
    np.testing.assert_allclose(pts_w, pts_c @ R.T + np.array(T[:3]), atol=1e-12)
    np.testing.assert_allclose(PinholeIntrinsics.from_json(tmp_path / "cam.json").viewpoint, T[:3])
    # Points lie 0.6 m in front of the camera along its optical axis (R's third column).
    np.testing.assert_allclose((pts_w - T[:3]) @ R[:, 2], 0.6, atol=1e-12)


def test_intrinsics_json_round_trip_and_quaternion_normalised(tmp_path):
    cam = PinholeIntrinsics(fx=1.0, fy=2.0, cx=3.0, cy=4.0, width=5, height=6, depth_scale=0.001,
                            T_world_camera=(0, 0, 1, 2.0, 0, 0, 0))  # fmt: skip
    assert cam.T_world_camera[3:] == (1.0, 0.0, 0.0, 0.0)
    assert PinholeIntrinsics.from_json(cam.to_json(tmp_path / "c.json")) == cam
    np.testing.assert_allclose(cam.K, [[1, 0, 3], [0, 2, 4], [0, 0, 1]])


@pytest.mark.parametrize(
    "content,match",
    [
        ({"fx": 1, "fy": 1, "cx": 0, "cy": 0, "width": 4}, "missing key.*height"),
        ({"fx": "a", "fy": 1, "cx": 0, "cy": 0, "width": 4, "height": 4}, "must be numbers"),
        ({"fx": 1, "fy": 1, "cx": 0, "cy": 0, "width": 4.5, "height": 4}, "integers"),
        ({"fx": -1, "fy": 1, "cx": 0, "cy": 0, "width": 4, "height": 4}, "positive"),
        ({"fx": 1, "fy": 1, "cx": 0, "cy": 0, "width": 4, "height": 4, "T_world_camera": [0, 0, 0]}, "T_world_camera"),
        ([1, 2, 3], "JSON object"),
        ("{not json", "not valid JSON"),
    ],
)
def test_bad_intrinsics(tmp_path, content, match):
    path = tmp_path / "cam.json"
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    with pytest.raises(InputFileError, match=match) as e:
        PinholeIntrinsics.from_json(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_bad_depth_files(tmp_path):
    from PIL import Image

    CAM.to_json(tmp_path / "cam.json")
    np.save(tmp_path / "small.npy", np.ones((10, 10)))
    with pytest.raises(InputFileError, match="10x10.*64x48"):
        read_depth(tmp_path / "small.npy", tmp_path / "cam.json")
    Image.fromarray(np.zeros((48, 64, 3), np.uint8)).save(tmp_path / "rgb.png")
    with pytest.raises(InputFileError, match="16-bit"):
        read_depth(tmp_path / "rgb.png", tmp_path / "cam.json")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(InputFileError, match="junk.png"):
        read_depth(tmp_path / "junk.png", tmp_path / "cam.json")
    with pytest.raises(InputFileError, match="no such file"):
        read_depth(tmp_path / "missing.png", tmp_path / "cam.json")
    with pytest.raises(InputFileError, match="no such file"):
        read_depth(tmp_path / "small.npy", tmp_path / "nocam.json")
    (tmp_path / "d.tiff").write_bytes(b"")
    with pytest.raises(InputFileError, match="format"):
        read_depth(tmp_path / "d.tiff", tmp_path / "cam.json")
