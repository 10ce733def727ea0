"""``fusionlab.diagnose``: a cached model's per-class error tables, and one line without a model."""

from __future__ import annotations

import json

import pytest
import torch
from conftest import run_cli

from fusionlab import experiment
from fusionlab.diagnose import diagnose


@pytest.mark.slow
def test_diagnose_scores_val_val_without_dt_and_train(compose_cfg, tmp_path, capsys):
    cfg = compose_cfg("experiment=smoke", "fusion=lidar_only", "+diagnose.train_samples=2")
    experiment.run(cfg, tmp_path / "job")  # trains (or reuses) the cached smoke model
    out = diagnose(cfg, tmp_path)
    assert set(out) == {"model", "val", "val_no_dt", "train"}
    for name in ("val", "val_no_dt", "train"):
        assert set(out[name]["errors"]) == set(cfg.data.classes)
    assert json.loads((tmp_path / "diagnose.json").read_text())["model"] == out["model"]
    printed = capsys.readouterr().out
    assert "### val_no_dt:" in printed and "| car |" in printed


@pytest.mark.slow
def test_diagnose_of_a_fused_model_scores_each_sensor_alone_and_the_camera_depth(
        compose_cfg, tmp_path, capsys):
    cfg = compose_cfg("experiment=smoke", "fusion=conv_se", "+diagnose.train_samples=2",
                      "+diagnose.val_samples=2")
    experiment.run(cfg, tmp_path / "job")
    out = diagnose(cfg, tmp_path)
    assert set(out) == {"model", "val", "val_no_dt", "train", "val_no_camera", "val_no_lidar",
                        "camera_depth"}
    assert set(out["val_no_camera"]["by_range"]) == set(out["val"]["by_range"])
    assert sum(band["cells"] for band in out["camera_depth"].values()) > 0
    printed = capsys.readouterr().out
    assert "### val_no_lidar:" in printed and "### camera_depth:" in printed


def test_diagnose_without_a_cached_model_says_so_in_one_line(tmp_path):
    proc = run_cli(["experiment=smoke", "fusion=conv", "seed=12345", f"hydra.run.dir={tmp_path}/d"],
                   tmp_path / "out", module="fusionlab.diagnose", check=False)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "no cached model conv-" in lines[0], proc.stderr


def test_zeroed_camera_gives_the_fusion_step_exactly_the_lidar_only_input():
    from test_model import build, make_sample

    from fusionlab.data.batch import collate
    from fusionlab.diagnose import zeroed

    det = build("conv_se").eval()
    batch = collate([make_sample("a", 0), make_sample("b", 1)])
    seen = []
    det.fusion.register_forward_pre_hook(lambda _m, args: seen.append(args))
    with torch.no_grad():
        normal = det.bev_features(batch)
        with zeroed(det, "camera"):
            det.bev_features(batch)
        with zeroed(det, "lidar"):
            det.bev_features(batch)
        after = det.bev_features(batch)
    (cam0, lidar0), (cam1, lidar1), (cam2, lidar2), (cam3, lidar3) = seen
    assert cam0.abs().sum() > 0 and lidar0.abs().sum() > 0
    assert torch.equal(cam1, torch.zeros_like(cam0)) and torch.equal(lidar1, normal["lidar"])
    assert torch.equal(lidar2, torch.zeros_like(lidar0)) and torch.equal(cam2, normal["camera"])
    # the switch is off outside the block: the same inputs as before it
    assert torch.equal(cam3, cam0) and torch.equal(lidar3, lidar0)
    assert torch.equal(after["fused"], normal["fused"])
    assert not det.camera._forward_hooks and not det.lidar._forward_hooks


def test_zeroed_is_removed_even_when_the_block_fails_and_refuses_a_missing_stream():
    from test_model import build

    from fusionlab.diagnose import zeroed

    det = build("conv_se")
    with pytest.raises(RuntimeError), zeroed(det, "camera"):
        raise RuntimeError("boom")
    assert not det.camera._forward_hooks
    with pytest.raises(ValueError, match="no camera stream"), zeroed(build("lidar_only"), "camera"):
        pass


def test_camera_depth_compares_the_expected_depth_with_the_nearest_return_in_a_box():
    import dataclasses

    import numpy as np
    from test_model import make_sample

    from fusionlab.data.batch import collate
    from fusionlab.data.sample import Boxes, Sweep
    from fusionlab.diagnose import DEPTH_BANDS, _depth_errors

    s = make_sample("a", 0, ncam=2, nbox=1)
    # one box 12 m ahead of camera 0 (which looks along +x); two returns in it, one outside
    boxes = Boxes(np.array([[12.0, 0.0, 0.0]]), np.array([[4.0, 2.0, 2.0]]), np.zeros(1),
                  np.zeros((1, 2)), np.zeros(1, np.int64), np.array([""]), np.full(1, 2))
    pts = np.array([[11.0, 0.0, 0.0, 0, 0], [13.0, 0.0, 0.0, 0, 0], [30.0, 0.0, 0.0, 0, 0]],
                   np.float32)
    s = dataclasses.replace(s, boxes=boxes, sweeps=(Sweep(pts, np.eye(4), 0.0),))
    batch = collate([s])
    fh, fw = 4, 11
    expected = torch.full((2, fh, fw), 20.0)
    errs = _depth_errors(s, batch.lidar2img[0].double(), expected, batch.images.shape[-2:])
    # both returns project into the same cell: the nearer one (11 m) is the target
    assert len(errs) == 1
    band, err = errs[0]
    assert DEPTH_BANDS[band] == (10.0, 20.0) and err == pytest.approx(20.0 - 11.0)
