"""Fault injection: damaged caches, killed trainings, signals, bad configs, bad inputs.

Nothing lost (a damaged cache entry is rebuilt, an interrupted sweep resumes), nothing silent
(every failure is recorded, named in one line and reflected in the exit code).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from conftest import REPO, run_cli
from filelock import FileLock
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from test_analysis_report import make_job

from fusionlab import experiment
from fusionlab.analysis import sweep
from fusionlab.analysis.cli import main as analysis_main
from fusionlab.cli import CONFIG_DIR
from fusionlab.eval.__main__ import main as eval_main
from fusionlab.records import JobRecord
from fusionlab.train import cache as model_cache

SMOKE = ["experiment=smoke", "fusion=lidar_only"]


def compose_in(out: Path, *overrides: str):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose(config_name="config", overrides=[f"paths.output_dir={out}", *SMOKE, *overrides])


def strict_json(text: str):
    def refuse(name):
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One smoke LiDAR stream trained in-process into a cache of this module's own."""
    out = tmp_path_factory.mktemp("faults")
    rec = experiment.run(compose_in(out), out / "jobs" / "first")
    assert rec["status"] == "ok", rec.get("error")
    (key,) = rec["trained"]
    return out, key, out / "cache" / "models" / key


# ---------------------------------------------------------------------------------------------
# 1. the model cache


@pytest.mark.slow
@pytest.mark.parametrize("damage", ["truncated", "emptied"])
def test_damaged_model_is_moved_aside_and_retrained(trained, damage, caplog):
    out, key, entry = trained
    ckpt = entry / "model.ckpt"
    os.truncate(ckpt, 10000 if damage == "truncated" else 0)
    rec = experiment.run(compose_in(out, "corruption=rot3"), out / "jobs" / damage)
    assert rec["status"] == "ok", rec.get("error")
    assert rec["trained"] == [key]  # rebuilt, under the lock, instead of failing forever
    warning = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert any(str(ckpt) in w and "moved the entry aside" in w for w in warning), warning
    assert len(list(entry.parent.glob(f"{key}.damaged-*"))) >= 1
    again = experiment.run(compose_in(out, "corruption=points50"), out / "jobs" / f"{damage}-again")
    assert again["status"] == "ok" and again["trained"] == []


def test_damage_twice_within_one_second_keeps_both_entries_aside(tmp_path, monkeypatch):
    def train(into: Path) -> None:
        torch.save({"w": torch.zeros(1)}, into / model_cache.MODEL)

    monkeypatch.setattr(model_cache.time, "strftime", lambda fmt, *t: "20260101-000000")  # one second
    cache, key = model_cache.ModelCache(tmp_path), "lidar_only-0000000000000000"
    for _ in range(2):
        entry = cache.get_or_train(key, train)
        os.truncate(entry / model_cache.MODEL, 0)
    cache.get_or_train(key, train)
    assert sorted(p.name for p in tmp_path.glob(f"{key}.damaged-*")) == [
        f"{key}.damaged-20260101-000000", f"{key}.damaged-20260101-000000-1"]
    assert cache.problem(key) is None


@pytest.mark.slow
def test_entry_from_before_checksums_is_checked_by_loading_it(trained):
    out, key, entry = trained
    (entry / "checksums.json").unlink()  # as published by earlier code
    rec = experiment.run(compose_in(out, "corruption=rot1"), out / "jobs" / "legacy")
    assert rec["status"] == "ok" and rec["trained"] == []  # it loads: adopted, not retrained
    assert (entry / "checksums.json").is_file()
    (entry / "checksums.json").unlink()
    os.truncate(entry / "model.ckpt", 10000)
    rec = experiment.run(compose_in(out, "corruption=rot3"), out / "jobs" / "legacy-damaged")
    assert rec["status"] == "ok" and rec["trained"] == [key]


@pytest.mark.slow
def test_leftover_of_a_killed_training_is_removed_unless_its_lock_is_held(trained):
    out, key, entry = trained
    models = entry.parent
    stale = models / f".{key}.k1ll3d_0"
    busy_key = "camera_only-0123456789abcdef"
    busy = models / f".{busy_key}.st1llrun"
    for d in (stale, busy):
        d.mkdir()
        (d / "model.ckpt").write_bytes(b"half a checkpoint")
    with FileLock(str(models / f"{busy_key}.lock")):  # a training of that key is still running
        rec = experiment.run(compose_in(out, "corruption=points90"), out / "jobs" / "leftover")
    assert rec["status"] == "ok" and rec["trained"] == []
    assert not stale.exists() and busy.is_dir()


@pytest.mark.slow
def test_metrics_json_is_strict_json(trained):
    out, _, _ = trained
    doc = strict_json((out / "jobs" / "first" / "metrics.json").read_text())
    assert doc["status"] == "ok" and "per_class" in doc["metrics"]


@pytest.mark.slow
def test_a_real_job_record_reads_back_through_the_schema(trained, tmp_path):
    """What experiment writes is what analysis reads: every schema field is written by a job."""
    out, key, _ = trained
    job = out / "jobs" / "first"
    doc = strict_json((job / "metrics.json").read_text())
    rec = JobRecord.read(job)
    assert rec.to_json() == doc  # nothing written outside the schema
    fields = set(JobRecord.__dataclass_fields__)
    assert set(doc) == fields - {"error", "traceback", "derived_from"}  # failed / derived jobs
    assert rec.trained == [key] and rec.machine["cpu_count"] >= 1 and rec.timing["eval_s"] > 0
    row = sweep.read_job(out / "jobs", job)
    assert row["status"] == "ok" and row["mAP"] == doc["metrics"]["mAP"]
    assert row["applied.points_fraction_kept_mean"] == doc["applied"]["points_fraction_kept_mean"] == 1.0
    assert row["num_val_samples"] == doc["num_val_samples"] and row["_machine"] == doc["machine"]

    failed = experiment.run(compose_in(tmp_path, "seed=abc"), tmp_path / "job")
    assert set(failed) == fields - {"metrics", "applied", "num_val_samples", "checkpoint", "trained", "lineage",
                                    "predictions", "derived_from"}
    assert JobRecord.read(tmp_path / "job").error == failed["error"]


# ---------------------------------------------------------------------------------------------
# 2. signals


def _popen(args: list[str], outputs: Path, **kw) -> subprocess.Popen:
    env = {**os.environ, "FUSIONLAB_OUTPUT": str(outputs), "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-m", "fusionlab", *args], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _wait_for(found, proc: subprocess.Popen, what: str, timeout: float = 120) -> None:
    end = time.monotonic() + timeout
    while not found():
        if proc.poll() is not None:
            raise AssertionError(f"exited ({proc.returncode}) before {what}: {proc.communicate()}")
        if time.monotonic() > end:
            proc.kill()
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


@pytest.mark.slow
def test_sigterm_stops_a_sweep_records_interrupted_and_rerun_resumes(tmp_path):
    sweep = tmp_path / "sweep"
    args = ["-m", *SMOKE, "schedule.lidar_pretrain_epochs=12", "corruption=none,points50",
            f"hydra.sweep.dir={sweep}"]
    proc = _popen(args, tmp_path)

    def training():
        logs = list(sweep.glob("0_*/fusionlab.log"))
        return bool(logs) and "training lidar_only" in logs[0].read_text()

    _wait_for(training, proc, "the training")
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "interrupted by SIGTERM" in err and "Traceback" not in err
    (job,) = sweep.glob("0_*")
    rec = json.loads((job / "metrics.json").read_text())
    assert rec["status"] == "interrupted" and "SIGTERM" in rec["error"]
    assert not list(sweep.glob("1_*"))  # the sweep stopped instead of going on
    models = tmp_path / "cache" / "models"
    published = [p for p in models.iterdir() if p.is_dir() and not p.name.endswith(".resume")]
    assert not published  # nothing half-trained published; its work folder is kept to resume from
    rerun = run_cli(args, tmp_path)
    assert rerun.returncode == 0
    records = [json.loads(p.read_text()) for p in sorted(sweep.glob("*/metrics.json"))]
    assert [r["status"] for r in records] == ["ok", "ok"]
    assert (sweep / "grid.csv").is_file()


def test_sigint_while_building_samples_ends_in_one_line(tmp_path):
    run_dir = tmp_path / "run"
    proc = _popen([*SMOKE, "data.max_samples.train=300", "data.num_workers=2",
                   f"hydra.run.dir={run_dir}"], tmp_path, start_new_session=True)
    data = tmp_path / "cache" / "data"
    _wait_for(lambda: any(data.glob("*/*.npz")), proc, "the first sample")
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl+C in a terminal does: the whole group
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in out + err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "interrupted by SIGINT" in lines[0], err
    assert json.loads((run_dir / "metrics.json").read_text())["status"] == "interrupted"


_KILLED_PARENT = """
import os, signal, sys, threading, time
from pathlib import Path
from fusionlab.data.datamodule import FusionDataModule

class SlowCache:  # a sample that takes minutes: the worker is busy when its parent dies
    def get(self, key):
        Path(sys.argv[1]).write_text(str(os.getpid()))
        time.sleep(300)

def kill_self_once_the_worker_runs():
    while not Path(sys.argv[1]).exists():
        time.sleep(0.05)
    os.kill(os.getpid(), signal.SIGKILL)  # what the OOM killer does

dm = FusionDataModule(SlowCache(), ["a"], ["a"], (8, 8), batch_size=1, num_workers=1)
threading.Thread(target=kill_self_once_the_worker_runs, daemon=True).start()
next(iter(dm.train_dataloader()))
"""


def _alive(pid: int) -> bool:
    """The process exists and is not a zombie (a dead child nobody has reaped yet)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return False
    return fields[0] != "Z"


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl(PR_SET_PDEATHSIG) is Linux's")
def test_dataloader_worker_dies_with_a_killed_training(tmp_path):
    """A SIGKILLed training (the OOM killer) takes its DataLoader workers with it, instead of
    leaving them to finish their batch, or block on a pipe, holding the memory they inherited."""
    pid_file = tmp_path / "worker.pid"
    # no pipes: a surviving worker would hold them open and hang this call instead of failing it
    with open(tmp_path / "stderr.txt", "w") as err:
        proc = subprocess.run([sys.executable, "-c", _KILLED_PARENT, str(pid_file)], cwd=REPO,
                              stdout=subprocess.DEVNULL, stderr=err, timeout=120)
    assert proc.returncode == -signal.SIGKILL, (tmp_path / "stderr.txt").read_text()
    worker = int(pid_file.read_text())
    end = time.monotonic() + 30  # the worker's sample would take 300 s
    while _alive(worker) and time.monotonic() < end:
        time.sleep(0.1)
    alive = _alive(worker)
    if alive:
        os.kill(worker, signal.SIGKILL)
    assert not alive, "the DataLoader worker outlived its killed parent"


# ---------------------------------------------------------------------------------------------
# 3, 4. config errors and exit codes


@pytest.mark.slow
def test_bad_config_job_is_recorded_the_sweep_goes_on_and_exits_nonzero(tmp_path):
    sweep = tmp_path / "sweep"
    args = ["-m", "data=nuscenes,synthetic", *SMOKE, f"hydra.sweep.dir={sweep}"]
    proc = run_cli(args, tmp_path, check=False)
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    assert "1 of 2 jobs" in proc.stderr and "nuscenes" in proc.stderr and "data.root" in proc.stderr
    records = {r["choices"]["data"]: r for r in map(json.loads, map(Path.read_text, sweep.glob("*/metrics.json")))}
    assert records["nuscenes"]["status"] == "failed" and "data.root" in records["nuscenes"]["error"]
    assert records["synthetic"]["status"] == "ok"
    for name in ("grid.csv", "grid.md", "grid.tex", "grid.png"):
        assert (sweep / name).is_file(), name
    allowed = run_cli([*args, "sweep.allow_failures=true"], tmp_path, check=False)
    assert allowed.returncode == 0, allowed.stderr
    assert len(list(sweep.glob("*/metrics.json"))) == 2  # the same job folders, resumed


@pytest.mark.parametrize("override,key", [
    ("seed=abc", "seed"), ("mode=test", "mode"), ("trainer.precision=fp8", "trainer.precision"),
    ("ckpt=/no/such/model.ckpt", "ckpt"), ("trainer.num_threads=0", "trainer.num_threads"),
    ("fail_fast=maybe", "fail_fast"), ("data=nuscenes", "data.root"),
    ("data.val_during_training=0", "data.val_during_training"),
    ("trainer.compile=maybe", "trainer.compile"),
])
def test_config_errors_are_recorded_in_one_line_naming_the_key(tmp_path, override, key):
    rec = experiment.run(compose_in(tmp_path, override), tmp_path / "job")
    assert rec["status"] == "failed" and key in rec["error"] and "\n" not in rec["error"]
    assert not (tmp_path / "cache" / "data").exists()  # refused before any sample was built
    assert json.loads((tmp_path / "job" / "metrics.json").read_text())["status"] == "failed"


def test_report_refuses_a_metric_typo_and_never_shrinks_the_grid(tmp_path, capsys):
    for i, (fusion, corruption) in enumerate([("ours", "none"), ("ours", "rot3"), ("add", "none")]):
        make_job(tmp_path, i, fusion, corruption)
    assert analysis_main(["report", str(tmp_path), "--no-plot", "--quiet"]) == 0
    grid = {p.name: p.read_bytes() for p in tmp_path.glob("grid.*")}
    assert analysis_main(["report", str(tmp_path), "--metrics", "mAPP", "--no-plot"]) == 2
    err = capsys.readouterr().err
    assert "mAPP" in err and "mAP" in err.replace("mAPP", "") and "NDS" in err
    for name in sorted(tmp_path.glob("2_*")):
        (name / "metrics.json").unlink()  # a job lost: fewer finished cells than the grid holds
    assert analysis_main(["report", str(tmp_path), "--no-plot", "--quiet"]) == 2
    assert "3 finished cells" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in tmp_path.glob("grid.*")} == grid
    assert analysis_main(["report", str(tmp_path), "--no-plot", "--quiet", "--force"]) == 0
    assert (tmp_path / "grid.md").read_bytes() != grid["grid.md"]


# ---------------------------------------------------------------------------------------------
# 5, 6. checkpoints


@pytest.mark.slow
@pytest.mark.parametrize("content", ["random", "empty", "truncated", "pickle"])
def test_bad_checkpoint_is_named_in_one_line(trained, tmp_path, content):
    _, _, entry = trained
    bad = tmp_path / "bad.ckpt"
    if content == "random":
        bad.write_bytes(os.urandom(4096))
    elif content == "empty":
        bad.write_bytes(b"")
    elif content == "truncated":
        bad.write_bytes((entry / "model.ckpt").read_bytes()[:10000])
    else:
        import pickle

        bad.write_bytes(pickle.dumps({"state_dict": {}, "x": os.system}))
    rec = experiment.run(compose_in(tmp_path, "mode=eval", f"ckpt={bad}"), tmp_path / "job")
    assert rec["status"] == "failed"
    error = rec["error"]
    assert f"{bad} is not a fusionlab checkpoint" in error and "\n" not in error
    assert "weights_only" not in error


@pytest.mark.slow
def test_eval_mode_reads_the_fusion_step_from_the_checkpoint(trained, tmp_path):
    _, _, entry = trained
    # no fusion= (the default is conv_se): the checkpoint's lidar_only is evaluated
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=[
            f"paths.output_dir={tmp_path}", "experiment=smoke", "mode=eval",
            f"ckpt={entry / 'model.ckpt'}", "corruption=trans100"])
    rec = experiment.run(cfg, tmp_path / "job")
    assert rec["status"] == "ok", rec.get("error")
    assert rec["choices"]["fusion"] == "lidar_only" and rec["trained"] == []
    assert rec["config"]["fusion"]["name"] == "lidar_only"


def test_eval_mode_compares_the_augment_without_its_label(tmp_path, monkeypatch):
    """A checkpoint from before conf/augment held labels still matches ``augment=`` given."""
    cfg = compose_in(tmp_path, "augment=last_epoch_noise", "mode=eval", "ckpt=x")
    node = {k: v for k, v in OmegaConf.to_container(cfg.augment, resolve=True).items() if k != "label"}
    hp = {"training_config": {"augment": node}, "fusion": "lidar_only"}
    monkeypatch.setattr(experiment, "load_checkpoint", lambda path: {"hyper_parameters": hp})
    out = experiment.config_from_checkpoint(cfg, Path("x"), ["augment"])
    assert out.augment.name == "last_epoch_noise"
    hp["training_config"]["augment"] = {**node, "epochs": 2}
    with pytest.raises(ValueError, match="other settings"):
        experiment.config_from_checkpoint(cfg, Path("x"), ["augment"])


# ---------------------------------------------------------------------------------------------
# 7. fusionlab.eval


def test_eval_cli_bad_paths_give_one_line_and_exit_2(tmp_path, capsys):
    good = tmp_path / "boxes.json"
    good.write_text("{}")
    latin = tmp_path / "latin.json"
    latin.write_bytes('{"é": {}}'.encode("latin-1"))
    cases = [(["--gt", str(tmp_path), "--pred", str(good)], "is a folder"),
             (["--gt", str(good), "--pred", str(good), "--out", str(tmp_path / "no" / "m.json")],
              "does not exist"),
             (["--gt", str(latin), "--pred", str(good)], "not UTF-8")]
    for args, words in cases:
        assert eval_main(args) == 2
        out, err = capsys.readouterr()
        assert out == "" and len(err.strip().splitlines()) == 1 and words in err, (args, err)


# ---------------------------------------------------------------------------------------------
# 8, 9. the export round trip, on a quiet console


@pytest.mark.slow
def test_export_round_trip_with_the_printed_command_and_a_quiet_console(tmp_path):
    root = tmp_path / "nus"
    export = run_cli(["format=nuscenes", f"out={root}", "progress=false", "data.max_samples.train=8",
                      "data.max_samples.val=4"], tmp_path / "out", module="fusionlab.export")
    (command,) = [line for line in export.stdout.splitlines() if line.startswith("train on it:")]
    args = command.split("python -m fusionlab ", 1)[1].split()
    assert args == ["data=nuscenes", f"data.root={root.resolve()}"]
    run_dir = tmp_path / "run"
    proc = run_cli([*args, "experiment=smoke", f"hydra.run.dir={run_dir}"], tmp_path / "out")
    rec = json.loads((run_dir / "metrics.json").read_text())
    assert rec["status"] == "ok" and rec["config"]["data"]["version"] == "v1.0-mini"
    assert len(rec["trained"]) == 3  # both streams and the fusion step: Lightning ran three times
    console = proc.stdout + proc.stderr
    assert console.count("GPU available") == 1 and "INFO: " not in console  # each line once
    assert "litlogger" not in console and "weights_only" not in console
    assert "Warning" not in proc.stderr, proc.stderr
