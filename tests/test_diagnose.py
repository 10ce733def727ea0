"""``fusionlab.diagnose``: a cached model's per-class error tables, and one line without a model."""

from __future__ import annotations

import json

import pytest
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


def test_diagnose_without_a_cached_model_says_so_in_one_line(tmp_path):
    proc = run_cli(["experiment=smoke", "fusion=conv", "seed=12345", f"hydra.run.dir={tmp_path}/d"],
                   tmp_path / "out", module="fusionlab.diagnose", check=False)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "no cached model conv-" in lines[0], proc.stderr
