"""Label images aligned with depth images: one label per back-projected point, clean errors."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from shapegrasp.errors import InputFileError
from shapegrasp.io.clouds import read_labels
from shapegrasp.io.depth import PinholeIntrinsics, read_depth, read_depth_labels, write_depth


def test_labels_follow_the_points_of_the_depth_image(tmp_path):
    depth = np.full((6, 8), 0.5)
    depth[1, 2] = 0.0  # no return
    depth[4, 5] = np.nan
    labels = np.arange(48, dtype=np.uint8).reshape(6, 8)
    write_depth(tmp_path / "d.png", depth)
    Image.fromarray(labels).save(tmp_path / "l.png")
    cam = PinholeIntrinsics(fx=100, fy=100, cx=3.5, cy=2.5, width=8, height=6)
    pts = read_depth(tmp_path / "d.png", cam)
    lab = read_depth_labels(tmp_path / "d.png", cam, tmp_path / "l.png")
    assert len(lab) == len(pts) == 46
    np.testing.assert_array_equal(lab, np.delete(np.arange(48), [1 * 8 + 2, 4 * 8 + 5]))
    # the point of pixel (u, v) carries the label at row v, column u
    u = np.round(pts[:, 0] * 100 / pts[:, 2] + 3.5).astype(int)
    v = np.round(pts[:, 1] * 100 / pts[:, 2] + 2.5).astype(int)
    np.testing.assert_array_equal(lab, labels[v, u])


def test_bad_label_files_fail_in_one_line(tmp_path):
    cam = PinholeIntrinsics(fx=100, fy=100, cx=3.5, cy=2.5, width=8, height=6)
    write_depth(tmp_path / "d.npy", np.full((6, 8), 0.5))
    np.save(tmp_path / "small.npy", np.zeros((5, 8), dtype=np.int32))
    np.save(tmp_path / "float.npy", np.zeros((6, 8)))
    Image.fromarray(np.zeros((6, 8, 3), dtype=np.uint8)).save(tmp_path / "rgb.png")
    for name, msg in [
        ("small.npy", "label image is 8x5"),
        ("float.npy", r"integer \(H, W\) array"),
        ("rgb.png", "single-channel"),
        ("no.png", "no such file"),
    ]:
        with pytest.raises(InputFileError, match=msg):
            read_depth_labels(tmp_path / "d.npy", cam, tmp_path / name)
    (tmp_path / "l.txt").write_text("1\n2\nx\n")
    with pytest.raises(InputFileError, match="one integer per line"):
        read_labels(tmp_path / "l.txt", 3)
    (tmp_path / "l.txt").write_text("1\n2\n3\n")
    np.testing.assert_array_equal(read_labels(tmp_path / "l.txt", 3), [1, 2, 3])
    with pytest.raises(InputFileError, match="3 labels for a cloud of 4 points"):
        read_labels(tmp_path / "l.txt", 4)
