"""README "Extending": a fusion step is one class plus one YAML, both outside the package."""

from __future__ import annotations

import json
import os
import textwrap

import pytest
from conftest import run_cli

STEP = '''
import torch
import torch.nn.functional as F
from torch import nn

from fusionlab.model.fusion import FusionStep


class GatedSum(FusionStep):
    """LiDAR map plus a sigmoid-gated 1x1 projection of the camera map."""

    def __init__(self, cam_channels, lidar_channels):
        super().__init__(cam_channels, lidar_channels)
        self.proj = nn.Conv2d(cam_channels, lidar_channels, 1)
        self.gate = nn.Conv2d(cam_channels + lidar_channels, lidar_channels, 1)
        self.out_channels = lidar_channels

    def forward(self, cam_bev, lidar_bev):
        cam = F.interpolate(cam_bev, size=lidar_bev.shape[-2:], mode="bilinear", align_corners=False)
        gate = torch.sigmoid(self.gate(torch.cat([cam, lidar_bev], dim=1)))
        return lidar_bev + gate * self.proj(cam)
'''

YAML = """
_target_: my_steps.GatedSum
name: gated
label: gated sum
description: "LiDAR + gated camera projection"
order: 3
"""


@pytest.mark.slow
def test_a_step_outside_the_package_sweeps_and_reports(tmp_path):
    code, conf = tmp_path / "code", tmp_path / "conf" / "fusion"
    code.mkdir()
    conf.mkdir(parents=True)
    (code / "my_steps.py").write_text(textwrap.dedent(STEP))
    (conf / "gated.yaml").write_text(YAML)
    sweep = tmp_path / "sweep"
    pythonpath = os.pathsep.join(p for p in (str(code), os.environ.get("PYTHONPATH", "")) if p)
    run_cli(["-m", "experiment=smoke", "fusion=gated,conv_se", "corruption=none,rot3",
             f"hydra.searchpath=[file://{tmp_path / 'conf'}]", f"hydra.sweep.dir={sweep}"],
            tmp_path / "out", env={"PYTHONPATH": pythonpath})
    records = [json.loads(p.read_text()) for p in sweep.glob("*/metrics.json")]
    assert sorted((r["choices"]["fusion"], r["choices"]["corruption"]) for r in records) == [
        ("conv_se", "none"), ("conv_se", "rot3"), ("gated", "none"), ("gated", "rot3")]
    assert all(r["status"] == "ok" for r in records), [r.get("error") for r in records]
    assert {r["config"]["fusion"]["label"] for r in records} == {"gated sum", "conv_se"}

    run_cli(["report", str(sweep)], tmp_path / "out", module="fusionlab.analysis")
    md = (sweep / "grid.md").read_text()
    rows = [line.split("|")[1].strip() for line in md.splitlines() if line.startswith("| ")][1:]
    assert [r for r in rows if r] == ["gated sum", "conv_se"]  # its label, in its table order
    assert "rot3 (3°)" in md
    assert "LiDAR + gated camera projection" in (sweep / "grid.tex").read_text()

    # without the module on the path the job is refused in one line that names the key
    proc = run_cli(["experiment=smoke", "fusion=gated", f"hydra.searchpath=[file://{tmp_path / 'conf'}]",
                    f"hydra.run.dir={tmp_path / 'refused'}"], tmp_path / "out", check=False)
    assert proc.returncode != 0
    lines = [line for line in (proc.stdout + proc.stderr).splitlines() if "fusion._target_" in line]
    assert lines and "'my_steps.GatedSum' cannot be imported" in lines[0], proc.stderr[-2000:]
