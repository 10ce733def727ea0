"""The world check: the sensor-balance targets read from a sweep of the three references."""

from __future__ import annotations

import json
from pathlib import Path

from fusionlab.analysis.cli import main as analysis_main
from fusionlab.analysis.world_check import summary, targets

# mAP in [0, 1] per (fusion, corruption), and the far band, of a world that meets every target
GOOD = {("lidar_only", "none"): 0.50, ("camera_only", "none"): 0.20, ("conv_se", "none"): 0.56,
        ("lidar_only", "trans100"): 0.50, ("conv_se", "trans100"): 0.50,
        ("lidar_only", "rot3"): 0.50, ("conv_se", "rot3"): 0.48,
        ("lidar_only", "layers1"): 0.05, ("conv_se", "layers1"): 0.20}


def rows(cells: dict, far: dict | None = None, seed: int = 0) -> list[dict]:
    far = far or {"lidar_only": 0.30, "conv_se": 0.36}
    return [{"fusion": f, "corruption": c, "augment": "none", "status": "ok", "seed": seed,
             "mAP": v, "mAP.20m+": far.get(f, 0.1) if c == "none" else 0.1, "mAOE": 0.3,
             "mAVE": 0.4, "num_val_samples": 200} for (f, c), v in cells.items()]


def test_a_world_that_meets_every_target_passes_each_line():
    got = {t.name: t for t in targets(rows(GOOD))}
    assert all(t.passed for t in got.values()), [t.line() for t in got.values() if not t.passed]
    assert abs(got["camera_only / lidar_only (clean mAP)"].value - 0.40) < 1e-9
    assert abs(got["conv_se - lidar_only (clean mAP points)"].value - 6.0) < 1e-9
    assert abs(got["conv_se loss at trans100 (% of clean)"].value - 100 * 0.06 / 0.56) < 1e-9


def test_todays_balance_fails_and_a_missing_cell_is_named():
    cells = dict(GOOD)
    cells[("camera_only", "none")] = 0.08   # 0.16 of the LiDAR
    cells[("conv_se", "none")] = 0.51       # +1 point
    cells[("conv_se", "rot3")] = 0.505      # 1 % lost
    del cells[("conv_se", "layers1")]
    got = {t.name: t.passed for t in targets(rows(cells, {"lidar_only": 0.3, "conv_se": 0.29}))}
    assert got["camera_only / lidar_only (clean mAP)"] is False
    assert got["conv_se - lidar_only (clean mAP points)"] is False
    assert got["conv_se - lidar_only, 20 m and beyond"] is False
    assert got["conv_se loss at rot3 (% of clean)"] is False
    assert got["conv_se keeps at layers1 minus lidar_only's"] is None
    text = summary(rows(cells))
    assert "MISSING" in text and "FAIL" in text and "seed(s) 0, 200 val samples" in text


def test_seeds_are_averaged_and_failed_jobs_ignored():
    two = rows(GOOD, seed=0) + rows({k: v + 0.02 for k, v in GOOD.items()}, seed=1)
    two.append({"fusion": "camera_only", "corruption": "none", "augment": "none",
                "status": "failed", "seed": 2, "mAP": 0.9})
    share = next(t for t in targets(two) if t.name.startswith("camera_only"))
    assert abs(share.value - 0.21 / 0.51) < 1e-9


def test_the_command_writes_world_check_json_from_a_sweep(tmp_path, capsys):
    root = tmp_path / "sweep"
    for num, row in enumerate(rows(GOOD)):
        job = root / f"{num}_corruption={row['corruption']},method={row['fusion']}"
        (job / ".hydra").mkdir(parents=True)
        (job / ".hydra" / "overrides.yaml").write_text(
            f"- method={row['fusion']}\n- corruption={row['corruption']}\n")
        metrics = {"mAP": row["mAP"], "NDS": row["mAP"], "mAOE": 0.3, "mAVE": 0.4,
                   "by_range": {"20m+": {"mAP": row["mAP.20m+"]}}}
        (job / "metrics.json").write_text(json.dumps({
            "status": "ok", "git_commit": "abc123", "config": {}, "metrics": metrics,
            "choices": {"data": "synthetic", "backbone": "small", "fusion": row["fusion"],
                        "corruption": row["corruption"], "augment": "none", "seed": 0}}))
    assert analysis_main(["world-check", str(root)]) == 0
    printed = capsys.readouterr().out
    assert "world check: seed(s) 0" in printed and "FAIL" not in printed
    out = json.loads(Path(root / "world_check.json").read_text())
    assert len(out["targets"]) == len(targets(rows(GOOD))) and all(
        t["passed"] for t in out["targets"])
