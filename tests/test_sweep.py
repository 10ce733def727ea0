"""Sweeps: train once, evaluate many; aggregate; resume; fail softly; scale out on launchers."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from conftest import run_cli

SMOKE = ["experiment=smoke", "hydra/job_logging=disabled"]


def jobs(sweep: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(sweep.glob("*/metrics.json"))]


def fusion_trainings(records: list[dict]) -> list[str]:
    return [k for r in records for k in r.get("trained", []) if not k.startswith(("lidar_only", "camera_only"))]


@pytest.fixture(scope="module")
def grid_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    sweep = out / "grid"
    args = ["-m", *SMOKE, "fusion=conv_se,ours", "corruption=none,trans100", f"hydra.sweep.dir={sweep}"]
    run_cli(args, out)
    return out, sweep, args


@pytest.mark.slow
def test_grid_files_and_train_once(grid_sweep):
    _, sweep, _ = grid_sweep
    records = jobs(sweep)
    assert len(records) == 4 and all(r["status"] == "ok" for r in records)
    assert sorted(fusion_trainings(records)) == sorted(set(fusion_trainings(records)))
    assert len(fusion_trainings(records)) == 2  # each fusion model trained once, evaluated twice
    for name in ("grid.csv", "grid.md", "grid.tex", "grid.png"):
        assert (sweep / name).is_file(), name
    rows = list(csv.DictReader((sweep / "grid.csv").open()))
    assert {(r["fusion"], r["corruption"]) for r in rows} == {
        ("conv_se", "none"), ("conv_se", "trans100"), ("ours", "none"), ("ours", "trans100")}


@pytest.mark.slow
def test_misalignment_changes_fusion_metrics(grid_sweep):
    _, sweep, _ = grid_sweep
    by = {(r["choices"]["fusion"], r["choices"]["corruption"]): r for r in jobs(sweep)}
    clean, bad = by[("ours", "none")], by[("ours", "trans100")]
    assert bad["applied"]["trans_norm_mean_m"] > 0.3
    assert clean["applied"]["trans_norm_mean_m"] == 0
    assert clean["metrics"] != bad["metrics"]


@pytest.mark.slow
def test_rerun_skips_finished_jobs(grid_sweep):
    out, sweep, args = grid_sweep
    before = {p: p.stat().st_mtime_ns for p in sweep.glob("*/metrics.json")}
    run_cli(args, out)
    after = {p: p.stat().st_mtime_ns for p in sweep.glob("*/metrics.json")}
    assert before == after


@pytest.mark.slow
def test_failed_job_is_recorded_and_grid_still_written(tmp_path):
    sweep = tmp_path / "grid"
    proc = run_cli(["-m", *SMOKE, "fusion=lidar_only", "corruption=points50", "corruption.points.keep=0.5,2.0",
                    f"hydra.sweep.dir={sweep}"], tmp_path, check=False)
    assert proc.returncode == 1 and "corruption.points.keep=2.0" in proc.stderr  # names the failed cell
    records = jobs(sweep)
    assert sorted(r["status"] for r in records) == ["failed", "ok"]
    failed = next(r for r in records if r["status"] == "failed")
    assert "corruption.points.keep" in failed["error"]
    assert (sweep / "grid.md").is_file() and "failed" in (sweep / "grid.md").read_text()


def test_a_job_with_many_overrides_still_gets_its_folder(tmp_path):
    """Hydra names a job's folder after its overrides; past 255 characters the OS refused the
    name (File name too long) before the job ran. The folder name is shortened with a hash and
    the job runs: here it fails on its bad value, recorded in that folder."""
    sweep = tmp_path / "grid"
    defaults = {"range_noise": 0.02, "dropout": 0.02, "range_dropout": 1.5, "lidar_height": 1.84,
                "elevation_jitter_deg": 0.05, "azimuth_res_deg": 0.4, "max_range": 70.0,
                "min_range": 1.0, "camera_height": 1.5, "camera_offset": 0.5, "image_noise": 3.0,
                "camera_pitch_deg": 0.0, "sweep_interval": 0.225, "lookalikes": 10.0}
    same = [f"data.reader.{k}={v}" for k, v in defaults.items()]  # 14 values as they are
    proc = run_cli(["-m", *SMOKE, "fusion=lidar_only", "data.reader.density=-1", *same,
                    f"hydra.sweep.dir={sweep}"], tmp_path, check=False)
    assert "File name too long" not in proc.stderr
    (job,) = [p for p in sweep.iterdir() if p.is_dir()]
    assert len(job.name) < 200
    record = json.loads((job / "metrics.json").read_text())
    assert record["status"] == "failed" and "data.reader.density" in record["error"]


@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["joblib", "submitit_local"])
def test_launchers(tmp_path, launcher):
    sweep = tmp_path / "grid"
    extra = ["hydra.launcher.n_jobs=2"] if launcher == "joblib" else ["hydra.launcher.timeout_min=10"]
    run_cli(["-m", *SMOKE, f"hydra/launcher={launcher}", *extra, "fusion=lidar_only",
             "corruption=none,points50", f"hydra.sweep.dir={sweep}"], tmp_path)
    records = jobs(sweep)
    assert len(records) == 2 and all(r["status"] == "ok" for r in records)
    assert (sweep / "grid.csv").is_file()
    # both jobs needed the same model: the file lock let exactly one of them train it
    assert sum(len(r["trained"]) for r in records) == 1


@pytest.mark.slow
def test_ddp_two_cpu_processes(tmp_path):
    """trainer=ddp with 2 gloo processes: rank 0 publishes the model and writes one metrics.json."""
    run = tmp_path / "ddp"
    run_cli([*SMOKE, "trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2", "fusion=lidar_only",
             f"hydra.run.dir={run}"], tmp_path, timeout=300)
    rec = json.loads((run / "metrics.json").read_text())
    assert rec["status"] == "ok", rec.get("error")
    assert rec["num_val_samples"] == 4 and len(rec["trained"]) == 1
    assert (tmp_path / "cache" / "models" / rec["trained"][0] / "model.ckpt").is_file()
