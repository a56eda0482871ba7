"""The Figure 5.3 energy map."""

import numpy as np
import torch

from shapegrasp.cli.main import main
from shapegrasp.data.bundled import bundled_cloud
from shapegrasp.energy.checkpoint import save_checkpoint
from shapegrasp.energy.model import EnergyModel, EnergyModelConfig
from shapegrasp.io.prepare import prepare
from shapegrasp.pipelines.energy_map import energy_slice

SMALL = EnergyModelConfig(conv_widths=(16, 16, 32, 32, 64), feature_dim=16, mlp_widths=(32, 32, 16), object_points=64, gripper_points=32)


def test_energy_slice_and_cli(tmp_path, capsys):
    torch.manual_seed(0)
    folder = save_checkpoint(EnergyModel(SMALL).eval(), tmp_path / "m", "franka")
    pts, vp, _ = bundled_cloud()
    inp = prepare(pts, table="z0", viewpoint=vp)
    grid = energy_slice(inp, "franka", model=str(folder), resolution=9, extent=0.08)
    assert grid["energy"].shape == (9, 9) and np.isfinite(grid["energy"]).all()
    assert grid["free"].dtype == bool and not grid["free"].all()  # some top-down poses hit the object
    png = tmp_path / "map.png"
    rc = main(["energy-map", "--model", str(folder), "--resolution", "9", "--png", str(png), "--json", str(tmp_path / "m.json")])
    assert rc == 0, capsys.readouterr().err
    assert png.stat().st_size > 5_000 and (tmp_path / "m.json").is_file()
