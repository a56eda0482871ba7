"""Data generation: the HDF5 layout, resume after a kill, and a real local Ray cluster."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys

import h5py
import numpy as np
import pytest
import torch

from shapegrasp.pipelines.datagen import DatagenConfig, generate
from shapegrasp.pipelines.dataset import load_views

# one object, two yaws, one elevation, few grasps and particles: seconds per view
CFG = DatagenConfig(
    yaws=(0.0, 90.0),
    elevations=(35.0,),
    grasps_per_view=6,
    planner_config={"svgd_iterations": 5, "sgd_iterations": 8, "init": {"per_preshape": 8, "top_down": 2}},
)
OBJECTS = ["cube"]


def test_generate_writes_complete_views_and_resumes(tmp_path):
    out = tmp_path / "d.h5"
    s1 = generate(CFG, OBJECTS, out, workers=1, progress=False, limit=1)
    assert s1["views"] == 1 and s1["new_views"] == 1
    with h5py.File(out, "r") as f:
        (og,) = list(f["views"])
        (vk,) = list(f["views"][og])
        g = f["views"][og][vk]
        assert g.attrs["complete"] and g["cloud"].shape[1] == 3 and g["object_points"].shape[0] > 0
        assert g["grasps/pose"].shape == (g.attrs["n_grasps"], 7)
        assert g["labels/success"].shape == (g.attrs["n_grasps"],)
        # every source proposed its share: AS-ICP 2, SGD-ICP 1, antipodal 1, perturbations fill the rest
        assert json.loads(g.attrs["sources"]) == ["as-icp", "sgd-icp", "antipodal", "perturb"]
        src = g["grasps/source"][()]
        assert g.attrs["n_grasps"] == 6 and list(np.bincount(src, minlength=4)[:3]) == [2, 1, 1]
        assert np.isnan(g["grasps/score"][()][src == 3]).all() and not np.isnan(g["grasps/score"][()][src < 3]).any()
        first = g["grasps/pose"][()].copy()
    # a kill while a view was being written leaves a group without the complete mark
    with h5py.File(out, "a") as f:
        broken = f["views"][og].create_group("yaw90_elev0")
        broken.create_dataset("cloud", data=np.zeros((3, 3)))
    s2 = generate(CFG, OBJECTS, out, workers=1, progress=False)
    assert s2["views"] == 2 and s2["new_views"] == 1  # only the missing view was redone
    with h5py.File(out, "r") as f:
        assert set(f["views"][og]) == {"yaw0_elev0", "yaw90_elev0"}
        assert np.array_equal(f["views"][og]["yaw0_elev0"]["grasps/pose"][()], first)  # nothing finished was touched
    s3 = generate(CFG, OBJECTS, out, workers=1, progress=False)
    assert s3["new_views"] == 0 and s3["views"] == 2
    views, meta = load_views(out)
    assert len(views) == 2 and meta["config"]["grasps_per_view"] == 6
    assert all(v.sources[v.source[-1]] == "perturb" for v in views)


def test_resuming_with_other_settings_is_refused(tmp_path):
    from shapegrasp.errors import ConfigError

    out = tmp_path / "d.h5"
    generate(CFG, OBJECTS, out, workers=1, progress=False, limit=1)
    other = DatagenConfig(**{**CFG.__dict__, "grasps_per_view": 4})
    with pytest.raises(ConfigError, match="other settings"):
        generate(other, OBJECTS, out, workers=1, progress=False)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.skipif(
    shutil.which("ray") is None and not (sys.prefix and shutil.which("ray", path=f"{sys.prefix}/bin")), reason="ray not installed"
)
def test_a_small_job_through_a_real_local_ray_head(tmp_path):
    import os
    import secrets

    ray_bin = shutil.which("ray", path=f"{sys.prefix}/bin") or shutil.which("ray")
    port = _free_port()
    import tempfile

    env_tmp = tempfile.mkdtemp(prefix="sgray", dir="/tmp")  # short: Ray's unix sockets live here
    # Ray >= 2.61 authenticates every cluster with a shared token: give head and client the same one
    env = {**os.environ, "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(16)}
    start = subprocess.run(
        [
            ray_bin,
            "start",
            "--head",
            f"--port={port}",
            "--node-ip-address=127.0.0.1",
            "--num-cpus=1",
            "--include-dashboard=false",
            "--disable-usage-stats",
            f"--temp-dir={env_tmp}",
        ],
        capture_output=True,
        text=True,
        timeout=180,
        env=env,
    )
    assert start.returncode == 0, start.stderr[-2000:]
    try:
        out = tmp_path / "ray.h5"
        code = (
            "from shapegrasp.pipelines.datagen import DatagenConfig, generate\n"
            f"cfg = DatagenConfig(yaws=(0.0,), elevations=(35.0,), grasps_per_view=2, planner_config={CFG.planner_config!r})\n"
            f"s = generate(cfg, ['cube'], {str(out)!r}, ray_address='127.0.0.1:{port}', progress=False)\n"
            "print(s['views'], s['grasps'])\n"
        )
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
        assert proc.returncode == 0, proc.stderr[-3000:]
        views, grasps = proc.stdout.strip().splitlines()[-1].split()
        assert views == "1" and int(grasps) >= 1
    finally:
        subprocess.run([ray_bin, "stop", "--force"], capture_output=True, timeout=120, env=env)
        shutil.rmtree(env_tmp, ignore_errors=True)


def test_perturbations_stay_within_their_bounds():
    from shapegrasp.geometry import quaternion as Q
    from shapegrasp.pipelines.datagen import perturb_poses

    rng = np.random.default_rng(0)
    q = Q.random_unit(200, generator=torch.Generator().manual_seed(0), dtype=torch.float64).numpy()
    poses = np.c_[rng.normal(size=(200, 3)) * 0.1, q]
    tcp = np.tile([0.0, 0.0, 0.1034], (200, 1))
    out = perturb_poses(poses, tcp, 0.015, np.radians(15.0), rng)

    def tcp_world(p):
        return p[:, :3] + Q.rotate(torch.as_tensor(p[:, 3:]), torch.as_tensor(tcp)).numpy()

    local = Q.rotate(Q.conjugate(torch.as_tensor(q)), torch.as_tensor(tcp_world(out) - tcp_world(poses))).numpy()
    assert np.abs(local).max() <= 0.015 + 1e-9 and np.abs(local).max() > 0.012
    ang = np.degrees(Q.geodesic_angle(torch.as_tensor(q), torch.as_tensor(out[:, 3:])).numpy())
    assert ang.max() <= 15.0 + 1e-6 and ang.max() > 12.0


def test_unknown_sources_are_refused(tmp_path):
    from shapegrasp.errors import ConfigError

    bad = DatagenConfig(**{**CFG.__dict__, "sources": (("as-icp", 0.5), ("magic", 0.5))})
    with pytest.raises(ConfigError, match="unknown grasp source 'magic'"):
        generate(bad, OBJECTS, tmp_path / "d.h5", workers=1, progress=False)


def test_a_second_data_set_from_the_hybrids_own_grasps(tmp_path):
    """Thesis §5.4.2, Dataset 2: grasps proposed by the hybrid itself (``--sources hybrid:...``),
    labelled by the harness like any other source."""
    cfg = DatagenConfig(**{**CFG.__dict__, "yaws": (0.0,), "sources": (("hybrid", 0.5), ("perturb", 0.5))})
    s = generate(cfg, OBJECTS, tmp_path / "d2.h5", workers=1, progress=False)
    assert s["views"] == 1
    (view,), meta = load_views(tmp_path / "d2.h5")
    assert meta["config"]["sources"] == [["hybrid", 0.5], ["perturb", 0.5]]
    assert list(view.sources) == ["hybrid", "perturb"] and np.bincount(view.source, minlength=2)[0] == 3
