"""Fault injection, continued: every result tied to what produced it.

A cache key that sees the fusion step's class, checkpoints checked against what their entry
published and against the key they record, saved boxes tied to their record by SHA-256, cached
bootstrap draws checked on reading, an interrupted training resumed from its last epoch.
"""

from __future__ import annotations

import errno
import gzip
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from conftest import REPO, run_cli
from hydra import compose, initialize_config_dir

from fusionlab import experiment
from fusionlab.analysis import rescore as rescore_mod
from fusionlab.analysis.cli import main as analysis_main
from fusionlab.cli import CONFIG_DIR
from fusionlab.model.fusion import FusionStep, LidarOnly
from fusionlab.records import BoxesMismatch, JobRecord, RecordNotWritten
from fusionlab.train import cache as model_cache
from fusionlab.train import callbacks as model_callbacks

SMOKE = ["experiment=smoke", "fusion=lidar_only"]
STEPS = sorted(p.stem for p in (Path(CONFIG_DIR) / "fusion").glob("*.yaml"))


class LidarOnlyNegated(LidarOnly):
    """The same layers as lidar_only (none of its own), another forward: other weights to train."""

    def forward(self, cam_bev, lidar_bev):
        return -super().forward(cam_bev, lidar_bev)


def compose_in(out: Path, *overrides: str):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose(config_name="config", overrides=[f"paths.output_dir={out}", *SMOKE, *overrides])


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One smoke LiDAR stream trained in-process into a cache of this module's own, and its job."""
    out = tmp_path_factory.mktemp("faults_results")
    rec = experiment.run(compose_in(out), out / "jobs" / "first")
    assert rec["status"] == "ok", rec.get("error")
    (key,) = rec["trained"]
    return out, key, out / "cache" / "models" / key


@pytest.fixture
def entry_restored(trained):
    """The trained entry's files, put back after a test that damages them."""
    _, _, entry = trained
    saved = {p.name: p.read_bytes() for p in entry.iterdir() if p.is_file()}
    yield
    for p in entry.iterdir():
        if p.is_file() and p.name not in saved:
            p.unlink()
    for name, blob in saved.items():
        (entry / name).write_bytes(blob)


def _copy_job(trained, tmp_path: Path) -> Path:
    out, _, _ = trained
    job = tmp_path / "job"
    shutil.copytree(out / "jobs" / "first", job, ignore=shutil.ignore_patterns("tb", "bootstrap.json"))
    return job


# ---------------------------------------------------------------------------------------------
# the model cache key sees the fusion step's class


@pytest.mark.parametrize("step", STEPS)
def test_the_keys_of_the_fusion_steps_as_their_files_define_them_are_unchanged(compose_cfg, step):
    """The key holds the fusion node only where it differs from conf/fusion/<name>.yaml: every
    model trained before keeps its key (the payload has exactly the fields it had)."""
    cfg = compose_cfg("experiment=smoke", f"fusion={step}")
    for name in {step, "lidar_only", "camera_only"}:
        payload = model_cache.training_payload(cfg, name, cfg.augment)
        assert set(payload) == {"data", "backbone", "fusion", "augment", "schedule", "seed", "precision",
                                "training_version"}
        assert payload["fusion"] == name
    # labels and descriptions are what the reports show: no model of their own
    relabelled = compose_cfg("experiment=smoke", f"fusion={step}", "fusion.label=x", "fusion.order=99")
    assert model_cache.model_key(relabelled, step, cfg.augment) == model_cache.model_key(cfg, step, cfg.augment)


@pytest.mark.slow
def test_another_class_under_a_fusion_steps_name_trains_its_own_model(trained, tmp_path):
    out, key, _ = trained
    target = f"{__name__}.LidarOnlyNegated"
    cfg = compose_in(out, f"fusion._target_={target}")
    other = model_cache.model_key(cfg, "lidar_only", cfg.augment)
    assert other != key and other.startswith("lidar_only-")
    assert model_cache.training_payload(cfg, "lidar_only", cfg.augment)["fusion_node"]["_target_"] == target
    # the built-in name's own class path is the same step as its file's
    same = compose_in(out, "fusion._target_=fusionlab.model.fusion.LidarOnly")
    assert model_cache.model_key(same, "lidar_only", same.augment) == key
    rec = experiment.run(cfg, out / "jobs" / "negated")
    assert rec["status"] == "ok", rec.get("error")
    assert rec["trained"] == [other]  # not the weights of the other forward


# ---------------------------------------------------------------------------------------------
# checkpoints: the file that runs is the one published, and holds the key of its entry


def _replace_weights(ckpt: Path, key: str | None = None) -> None:
    """Another valid fusionlab checkpoint in place of ``ckpt``: one weight changed (and its
    recorded cache key set to ``key``)."""
    state = torch.load(ckpt, map_location="cpu", weights_only=True)
    name = next(k for k, v in state["state_dict"].items() if v.is_floating_point() and v.numel() > 1)
    state["state_dict"][name] = state["state_dict"][name] + 1.0
    if key is not None:
        state["hyper_parameters"]["cache_key"] = key
    torch.save(state, ckpt)


@pytest.mark.slow
def test_eval_of_a_replaced_cache_entry_checkpoint_is_refused(trained, entry_restored, tmp_path):
    _, _, entry = trained
    ckpt = entry / "model.ckpt"
    _replace_weights(ckpt)
    rec = experiment.run(compose_in(tmp_path, "mode=eval", f"ckpt={ckpt}"), tmp_path / "job")
    assert rec["status"] == "failed"
    assert f"ckpt={ckpt} does not match" in rec["error"] and "\n" not in rec["error"]
    assert "checksums.json" in rec["error"]


@pytest.mark.slow
def test_eval_records_the_sha_of_the_file_it_loaded(trained, tmp_path):
    _, _, entry = trained
    copy = tmp_path / "elsewhere" / "model.ckpt"
    copy.parent.mkdir()
    shutil.copy(entry / "model.ckpt", copy)
    _replace_weights(copy)  # outside any cache entry: evaluated, under its own SHA
    rec = experiment.run(compose_in(tmp_path, "mode=eval", f"ckpt={copy}"), tmp_path / "job")
    assert rec["status"] == "ok", rec.get("error")
    assert rec["lineage"]["model"] == model_cache.file_sum(copy)["sha256"]
    assert rec["lineage"]["model"] != model_cache.published_sha(entry)
    intact = experiment.run(compose_in(tmp_path, "mode=eval", f"ckpt={entry / 'model.ckpt'}"),
                            tmp_path / "intact")
    assert intact["status"] == "ok", intact.get("error")
    assert intact["lineage"]["model"] == model_cache.published_sha(entry)


@pytest.mark.slow
def test_an_entry_without_checksums_is_adopted_only_with_its_own_key(trained, tmp_path):
    _, key, entry = trained
    models = tmp_path / "models"
    shutil.copytree(entry, models / key)
    (models / key / "checksums.json").unlink()  # as published by earlier code
    cache = model_cache.ModelCache(models)
    other = "lidar_only-0123456789abcdef"
    _replace_weights(models / key / "model.ckpt", key=other)  # it loads, but is another key's
    problem = cache.problem(key)
    assert problem is not None and f"cache key {other}, not {key}" in problem
    assert not (models / key / "checksums.json").exists()
    _replace_weights(models / key / "model.ckpt", key=key)
    assert cache.problem(key) is None and (models / key / "checksums.json").is_file()


# ---------------------------------------------------------------------------------------------
# saved boxes are the ones their record scored


def _swap_predictions(job: Path) -> None:
    """Other boxes under the record's file name: the first sample's predictions dropped."""
    path = job / "predictions.json.gz"
    boxes = json.loads(gzip.decompress(path.read_bytes()))
    boxes[sorted(boxes)[0]] = {k: [] for k in boxes[sorted(boxes)[0]]}
    path.write_bytes(gzip.compress(json.dumps(boxes).encode()))


@pytest.mark.slow
def test_the_record_holds_the_sha256_of_its_boxes(trained):
    out, _, _ = trained
    job = out / "jobs" / "first"
    sums = JobRecord.read(job).predictions["sha256"]
    assert sums == {"gt": model_cache.file_sum(job / "gt.json.gz")["sha256"],
                    "pred": model_cache.file_sum(job / "predictions.json.gz")["sha256"]}


@pytest.mark.slow
def test_swapped_boxes_are_refused_naming_the_file_and_get_no_bootstrap(trained, tmp_path, capsys):
    job = _copy_job(trained, tmp_path)
    _swap_predictions(job)
    with pytest.raises(BoxesMismatch, match="predictions.json.gz is not the file"):
        rescore_mod.rescore(job)
    reason = rescore_mod.cell_bootstrap([job], resamples=20)
    assert isinstance(reason, str) and "predictions.json.gz" in reason
    assert not (job / "bootstrap.json").exists()  # no draws for boxes that are not the record's
    assert analysis_main(["rescore", str(job), "--bootstrap", "20"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "predictions.json.gz is not the file" in err[0]


@pytest.mark.slow
def test_a_finished_job_whose_boxes_were_swapped_is_evaluated_again(trained, tmp_path):
    out, _, _ = trained
    job = _copy_job(trained, tmp_path)
    _swap_predictions(job)
    rec = experiment.run(compose_in(out), job)  # the same config: skipped today, boxes and all
    assert rec["status"] == "ok"
    assert JobRecord.read(job).boxes_problem(job) is None
    assert rescore_mod.rescore(job)["mAP"] == pytest.approx(rec["metrics"]["mAP"])


@pytest.mark.slow
def test_rescore_without_the_ground_truth_names_it(trained, tmp_path, capsys):
    job = _copy_job(trained, tmp_path)
    (job / "gt.json.gz").unlink()
    assert analysis_main(["rescore", str(job)]) == 2
    err = capsys.readouterr().err
    assert "gt.json.gz is missing" in err and "predictions.json.gz" not in err


@pytest.mark.slow
def test_a_truncated_record_is_named_with_its_file(trained, tmp_path, capsys):
    job = _copy_job(trained, tmp_path)
    text = (job / "metrics.json").read_text()
    (job / "metrics.json").write_text(text[: len(text) // 2])
    assert analysis_main(["rescore", str(job)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(job / "metrics.json") in err[0] and "not valid JSON" in err[0]


# ---------------------------------------------------------------------------------------------
# cached bootstrap draws are checked on reading


@pytest.mark.slow
@pytest.mark.parametrize("bad", ["strings", "impossible"])
def test_bad_cached_draws_are_computed_again_or_named(trained, tmp_path, bad):
    job = _copy_job(trained, tmp_path)
    good = rescore_mod.cell_bootstrap([job], resamples=20)
    assert not isinstance(good, str), good
    cache = json.loads((job / "bootstrap.json").read_text())
    (ident, entry), = cache.items()
    entry["draws"] = ["0.5"] * 20 if bad == "strings" else [5.0] * 20  # 500 %
    (job / "bootstrap.json").write_text(json.dumps(cache))
    again = rescore_mod.cell_bootstrap([job], resamples=20)  # the boxes are there: recomputed
    assert not isinstance(again, str) and again == good
    assert json.loads((job / "bootstrap.json").read_text())[ident]["draws"] == [
        round(float(d), 7) for d in rescore_mod.job_draws(rescore_mod.load_job(job), 20)]
    (job / "bootstrap.json").write_text(json.dumps(cache))
    (job / "predictions.json.gz").unlink()  # a committed record: its draws stand in for the boxes
    reason = rescore_mod.cell_bootstrap([job], resamples=20)
    assert isinstance(reason, str) and str(job / "bootstrap.json") in reason


# ---------------------------------------------------------------------------------------------
# an interrupted training resumes from its last epoch


class _TermAfterFirstEpoch(model_callbacks.KeepLastEpoch):
    """SIGTERM to this process once the first epoch's checkpoint is kept (as ``kill`` would)."""

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        super().on_train_epoch_end(trainer, pl_module)
        if trainer.current_epoch == 0:
            os.kill(os.getpid(), signal.SIGTERM)


def _weights(entry: Path) -> dict:
    return torch.load(entry / "model.ckpt", map_location="cpu", weights_only=True)["state_dict"]


@pytest.mark.slow
def test_an_interrupted_training_resumes_and_equals_an_uninterrupted_one(tmp_path, monkeypatch, caplog):
    caplog.set_level(logging.INFO, logger="fusionlab")
    two = "schedule.lidar_pretrain_epochs=2"
    whole = experiment.run(compose_in(tmp_path / "whole", two), tmp_path / "whole" / "job")
    assert whole["status"] == "ok", whole.get("error")
    (key,) = whole["trained"]
    out = tmp_path / "cut"
    monkeypatch.setattr(experiment, "KeepLastEpoch", _TermAfterFirstEpoch)
    with pytest.raises(experiment.Interrupted):
        experiment.run(compose_in(out, two), out / "job")
    monkeypatch.undo()
    models = out / "cache" / "models"
    work = models / f".{key}.resume"
    assert not (models / key).exists() and (work / "last.ckpt").is_file()  # kept, not published
    assert JobRecord.read(out / "job").status == "interrupted"
    rec = experiment.run(compose_in(out, two), out / "job")
    assert rec["status"] == "ok" and rec["trained"] == [key]
    assert any("resuming the interrupted training after epoch 1 of 2" in r.getMessage() for r in caplog.records)
    assert not work.exists() and not (models / key / "last.ckpt").exists()
    a, b = _weights(tmp_path / "whole" / "cache" / "models" / key), _weights(models / key)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert rec["metrics"]["mAP"] == whole["metrics"]["mAP"]


class _DiskFullAfterFirstEpoch(model_callbacks.KeepLastEpoch):
    """The disk fills up while the second epoch's checkpoint is written."""

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        if trainer.current_epoch == 1:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self.path))
        super().on_train_epoch_end(trainer, pl_module)


@pytest.mark.slow
def test_a_training_stopped_by_a_full_disk_resumes_once_it_is_freed(tmp_path, monkeypatch, caplog):
    caplog.set_level(logging.INFO, logger="fusionlab")
    two = "schedule.lidar_pretrain_epochs=2"
    monkeypatch.setattr(experiment, "KeepLastEpoch", _DiskFullAfterFirstEpoch)
    rec = experiment.run(compose_in(tmp_path, two), tmp_path / "job")
    assert rec["status"] == "failed" and "No space left on device" in rec["error"]
    monkeypatch.undo()
    (work,) = (tmp_path / "cache" / "models").glob(".*.resume")
    assert (work / "last.ckpt").is_file()  # the first epoch, kept
    rec = experiment.run(compose_in(tmp_path, two), tmp_path / "job")
    assert rec["status"] == "ok" and len(rec["trained"]) == 1
    assert any("resuming the interrupted training after epoch 1 of 2" in r.getMessage() for r in caplog.records)


@pytest.mark.slow
def test_a_kept_epoch_of_another_key_is_never_resumed(trained, tmp_path, caplog):
    _, key, entry = trained
    work = tmp_path / "work"
    work.mkdir()
    shutil.copy(entry / "model.ckpt", work / "last.ckpt")  # a training of ``key``, left in another's folder
    (work / ".last.ckpt.123.tmp").write_bytes(b"half")  # written when it was killed
    assert experiment._interrupted_run(work, "lidar_only-0123456789abcdef") is None
    assert not (work / "last.ckpt").exists() and not (work / ".last.ckpt.123.tmp").exists()
    assert any(f"cache key {key}, not lidar_only-0123456789abcdef" in r.getMessage() for r in caplog.records)
    shutil.copy(entry / "model.ckpt", work / "last.ckpt")
    assert experiment._interrupted_run(work, key) is not None
    (work / "last.ckpt").write_bytes(b"truncated")
    assert experiment._interrupted_run(work, key) is None and not (work / "last.ckpt").exists()


# ---------------------------------------------------------------------------------------------
# errors caught before the work, in one line naming the key


class NoChannels(FusionStep):
    """A fusion step whose constructor does not take (cam_channels, lidar_channels)."""

    name = "no_channels"

    def __init__(self):
        super().__init__(1, 1)


@pytest.mark.parametrize("override,words", [
    (f"fusion._target_={__name__}.NoChannels", "fusion._target_"),
    ("~fusion.name", "fusion.name"),
    ("schedule.lr=nan", "schedule.lr"),
    ("schedule.lr=inf", "schedule.lr"),
    ("seed=-1", "seed must be in"),
    (f"seed={2**32}", "seed must be in"),
    ("corruption=rot3 corruption.severity=1", "corruption.severity=1"),
    ("corruption=points50 corruption.severity=2", "corruption.severity=2"),
])
def test_bad_settings_are_refused_before_any_sample_in_one_line(tmp_path, override, words):
    rec = experiment.run(compose_in(tmp_path, *override.split()), tmp_path / "job")
    assert rec["status"] == "failed" and words in rec["error"] and "\n" not in rec["error"], rec.get("error")
    assert not (tmp_path / "cache" / "data").exists()  # refused before any sample was built


def test_a_severity_on_a_ladder_or_the_clean_preset_is_taken(tmp_path):
    for override in ("corruption=fog corruption.severity=1", "corruption=none corruption.severity=3",
                     "corruption=rot3"):
        cfg = compose_in(tmp_path, *override.split())
        experiment.validate_config(cfg)  # no refusal


def test_a_readers_refusal_is_one_line_without_hydras_wrapper(tmp_path):
    rec = experiment.run(compose_in(tmp_path, "data=nuscenes", f"data.root={tmp_path}"), tmp_path / "job")
    assert rec["status"] == "failed" and "\n" not in rec["error"], rec["error"]
    assert "Error in call to target" not in rec["error"] and "full_key" not in rec["error"]
    assert rec["error"].startswith("FileNotFoundError: ") and str(tmp_path) in rec["error"]


# ---------------------------------------------------------------------------------------------
# a full disk


def _full_disk_for(monkeypatch, suffix: str) -> None:
    """Writes of files whose name ends with ``suffix`` fail half-way, as on a full disk."""
    write_text = Path.write_text

    def full(self, data, *args, **kwargs):
        if self.name.endswith(suffix):
            write_text(self, data[: len(data) // 2], *args, **kwargs)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self))
        return write_text(self, data, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", full)


@pytest.mark.slow
def test_a_full_disk_while_the_record_is_written_says_so_and_leaves_no_temporary_file(
        trained, tmp_path, monkeypatch):
    out, _, _ = trained
    _full_disk_for(monkeypatch, ".tmp")
    job = tmp_path / "job"
    with pytest.raises(RecordNotWritten) as err:
        experiment.run(compose_in(out, "corruption=points80"), job)
    message = str(err.value)
    assert f"could not be written to {job / 'metrics.json'}" in message and "\n" not in message
    assert "No space left on device" in message
    assert not list(job.glob(".metrics.json.*")) and not (job / "metrics.json").exists()


_FULL_DISK_CLI = """
import errno, os, pathlib, sys
write_text = pathlib.Path.write_text
def full(self, data, *args, **kwargs):
    if self.name.startswith(".metrics.json."):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self))
    return write_text(self, data, *args, **kwargs)
pathlib.Path.write_text = full
sys.argv = ["fusionlab", *sys.argv[1:]]
from fusionlab.cli import main
main()
"""


@pytest.mark.slow
def test_the_cli_says_in_one_line_that_the_record_could_not_be_written(trained, tmp_path):
    out, _, _ = trained
    run_dir = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-c", _FULL_DISK_CLI, *SMOKE, f"paths.output_dir={out}",
                           "corruption=points90", f"hydra.run.dir={run_dir}"],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("fusionlab: the job record could not be written to ") and str(run_dir) in last


def test_a_full_disk_while_samples_are_written_names_the_folder(tmp_path, monkeypatch, capfd):
    from fusionlab.data import cache as sample_cache

    fdopen = os.fdopen

    def full(fd, mode="r", *args, **kwargs):
        if "w" in mode and "b" in mode:
            os.close(fd)
            return open("/dev/full", mode)
        return fdopen(fd, mode, *args, **kwargs)

    monkeypatch.setattr(sample_cache.os, "fdopen", full)
    rec = experiment.run(compose_in(tmp_path), tmp_path / "job")
    assert rec["status"] == "failed"
    (folder,) = (tmp_path / "cache" / "data").iterdir()
    assert f"sample cache: cannot write a sample to {folder}" in rec["error"] and "\n" not in rec["error"]
    assert not list(folder.glob("*.tmp")) and not list(folder.glob("*.npz"))
    assert "ZipFile" not in capfd.readouterr().err


# ---------------------------------------------------------------------------------------------
# fixed data on disk is read again; a broken table is named


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """Five synthetic samples in the nuScenes and KITTI layouts."""
    from fusionlab.data.synthetic import SyntheticReader
    from fusionlab.export import export_kitti, export_nuscenes
    from fusionlab.utils import split_keys

    synth = SyntheticReader(splits={"train": 3, "val": 2}, num_cameras=6, image_hw=[32, 88],
                            azimuth_res_deg=2.0)
    base = tmp_path_factory.mktemp("exported")
    splits = split_keys(synth, None)
    nus = export_nuscenes(synth, splits, base / "nuscenes", progress=False)
    export_kitti(synth, splits, base / "kitti", progress=False)
    return {"base": base, "splits": splits, "cameras": nus["cameras"]}


def _nus(root: Path, **kw):
    from fusionlab.data.nuscenes import NuScenesReader

    return NuScenesReader(root, version="v1.0-mini", progress=False,
                          classes=["car", "truck", "pedestrian", "bicycle", "traffic_cone", "barrier"], **kw)


def test_a_restored_nuscenes_lidar_file_is_read_again(exported, tmp_path):
    root = Path(shutil.copytree(exported["base"] / "nuscenes", tmp_path / "nus"))
    bad = exported["splits"]["train"][1]
    sd = json.loads((root / "v1.0-mini" / "sample_data.json").read_text())
    rec = next(x for x in sd if x["sample_token"] == bad and x["is_key_frame"] and x["filename"].endswith(".bin"))
    path = root / rec["filename"]
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2 + 7])
    index = tmp_path / "index"
    with pytest.warns(UserWarning, match=f"{len(data) // 2 + 7} bytes"):
        assert bad not in _nus(root, cameras=exported["cameras"], index_dir=index).keys("train")
    damaged = _nus(root, cameras=exported["cameras"], index_dir=index).fingerprint()
    path.write_bytes(data[: len(data) // 2 + 3])  # damaged otherwise: the refusal quotes it as it is now
    with pytest.warns(UserWarning, match=f"{len(data) // 2 + 3} bytes"):
        _nus(root, cameras=exported["cameras"], index_dir=index).keys("train")
    path.write_bytes(data)  # restored: the stored index (same tables) no longer skips it
    restored = _nus(root, cameras=exported["cameras"], index_dir=index)
    assert bad in restored.keys("train") and restored.fingerprint() != damaged
    assert len(list(index.glob("*.npz"))) == 1  # the same index, checked again


def test_a_kitti_label_edited_in_place_is_read_again(exported, tmp_path):
    from fusionlab.data.cache import SampleCache
    from fusionlab.data.kitti import KittiReader

    root = Path(shutil.copytree(exported["base"] / "kitti", tmp_path / "kitti"))
    key = next(k for k in KittiReader(root).keys("train")
               if len(KittiReader(root).load(k).boxes) > 0)
    before = SampleCache(KittiReader(root), tmp_path / "cache").get(key)
    assert len(before.boxes) > 0
    label = root / "training" / "label_2" / f"{key}.txt"
    mtime = (label.parent.stat().st_atime_ns, label.parent.stat().st_mtime_ns)
    label.write_text("")  # fixed in place: no boxes (the folder's mtime does not move)
    os.utime(label.parent, ns=mtime)
    after = SampleCache(KittiReader(root), tmp_path / "cache").get(key)
    assert len(after.boxes) == 0


def test_a_truncated_nuscenes_table_is_named(exported, tmp_path):
    root = Path(shutil.copytree(exported["base"] / "nuscenes", tmp_path / "nus"))
    table = root / "v1.0-mini" / "sample_annotation.json"
    text = table.read_text()
    table.write_text(text[: len(text) // 2])
    with pytest.raises(ValueError, match=r"sample_annotation\.json is not valid JSON"):
        _nus(root, cameras=exported["cameras"]).keys("train")


# ---------------------------------------------------------------------------------------------
# one sweep per sweep root


def test_a_second_sweep_into_a_running_sweeps_folder_is_refused_in_one_line(tmp_path):
    from filelock import FileLock

    sweep = tmp_path / "sweep"
    sweep.mkdir()
    with FileLock(str(sweep / ".sweep.lock")):  # the first sweep, still running
        proc = run_cli(["-m", *SMOKE, "corruption=none,points50", f"hydra.sweep.dir={sweep}"], tmp_path,
                       check=False, timeout=300)
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"another sweep is running in {sweep}" in lines[0], proc.stderr
    assert not (sweep / "multirun.yaml").exists() and not [p for p in sweep.iterdir() if p.is_dir()]


def test_the_sweep_lock_is_held_from_start_to_report(tmp_path):
    from omegaconf import OmegaConf

    from fusionlab.analysis.callback import ReportCallback

    cfg = OmegaConf.create({"hydra": {"sweep": {"dir": str(tmp_path / "sweep")}},
                            "sweep": {"allow_failures": True}})
    first, second = ReportCallback(plot=False), ReportCallback(plot=False)
    first.on_multirun_start(cfg)
    import pickle

    pickle.loads(pickle.dumps(first))  # launchers (joblib, submitit) send it to their workers
    with pytest.raises(SystemExit, match="another sweep is running"):
        second.on_multirun_start(cfg)
    first.on_multirun_end(cfg)  # released, whatever the report made of an empty sweep
    second.on_multirun_start(cfg)
    second.on_multirun_end(cfg)


# ---------------------------------------------------------------------------------------------
# preview and export refuse in one line, as the main command does


@pytest.mark.parametrize("module,args,words", [
    ("fusionlab.preview", ["data=nuscenes"], "data.root is required"),
    ("fusionlab.preview", ["corruption.points.keep=5"], "corruption.points.keep"),
    ("fusionlab.export", ["format=foo", "out=OUT"], "format must be nuscenes or kitti"),
    ("fusionlab.export", ["format=kitti", "data=nuscenes", "data.root=ROOT", "out=OUT"],
     "missing nuScenes version folder"),
])
def test_preview_and_export_refuse_in_one_line(tmp_path, module, args, words):
    args = [a.replace("OUT", str(tmp_path / "out")).replace("ROOT", str(tmp_path)) for a in args]
    proc = run_cli([*args, f"hydra.run.dir={tmp_path / 'run'}"], tmp_path, module=module, check=False,
                   timeout=300)
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{module}: ") and words in lines[0], proc.stderr


# ---------------------------------------------------------------------------------------------
# a read-only or invalid output folder


def _read_only(folder: Path, argv: list[str]):
    """``argv`` with ``folder`` read-only, and how to undo it: as root (which ignores permission
    bits) a read-only bind mount in a private mount namespace of that process alone, else the
    folder's write bits cleared. Skips where neither can be had."""
    if os.geteuid() != 0:
        modes = {p: p.stat().st_mode for p in [folder, *folder.rglob("*")]}
        for p in modes:
            p.chmod(modes[p] & ~0o222)
        return argv, lambda: [p.chmod(m) for p, m in modes.items()]
    if shutil.which("unshare") is None or subprocess.run(["unshare", "-m", "true"], capture_output=True).returncode:
        pytest.skip("no private mount namespace for a read-only folder")
    script = 'mount --bind "$0" "$0" && mount -o remount,bind,ro "$0" "$0" && exec "$@"'
    return ["unshare", "-m", "sh", "-c", script, str(folder), *argv], lambda: None


def _run(argv: list[str], outputs: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "FUSIONLAB_OUTPUT": str(outputs), "OMP_NUM_THREADS": "1"}
    return subprocess.run(argv, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)


def _run_read_only(folder: Path, argv: list[str], outputs: Path) -> subprocess.CompletedProcess:
    """``_run`` with ``folder`` read-only for that command alone."""
    argv, undo = _read_only(folder, argv)
    try:
        return _run(argv, outputs)
    finally:
        undo()


@pytest.mark.slow
def test_a_finished_job_on_a_read_only_disk_is_checked_and_skipped(trained, tmp_path):
    out, _, _ = trained
    run_dir = tmp_path / "run"
    job = [sys.executable, "-m", "fusionlab", *SMOKE, f"paths.output_dir={out}", f"hydra.run.dir={run_dir}"]
    first = _run(job, tmp_path)
    assert first.returncode == 0, first.stderr
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    again = _run_read_only(run_dir, job, tmp_path)
    assert again.returncode == 0, again.stderr
    assert "job already finished" in again.stdout + again.stderr and "Traceback" not in again.stderr
    assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == before
    other = [*job, "corruption=points50"]  # not finished there: refused in one line, before any work
    refused = _run_read_only(run_dir, other, tmp_path)
    assert refused.returncode == 1, refused.stderr
    last = refused.stderr.strip().splitlines()[-1]
    assert "Traceback" not in refused.stderr and "cannot be written" in last and str(run_dir) in last


def test_an_empty_read_only_or_invalid_output_folder_is_one_line(tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    job = [sys.executable, "-m", "fusionlab", *SMOKE]
    proc = _run_read_only(run_dir, [*job, f"hydra.run.dir={run_dir}"], tmp_path)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1 and len(lines) == 1 and "is read-only" in lines[0], proc.stderr
    proc = _run([*job, "hydra.run.dir=/dev/null/run"], tmp_path)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1 and len(lines) == 1, proc.stderr
    assert "cannot create the output folder /dev/null/run" in lines[0]


def test_report_on_a_read_only_sweep_says_it_cannot_write_the_grid(tmp_path):
    from test_analysis_report import make_job

    sweep = tmp_path / "sweep"
    for i, corruption in enumerate(("none", "rot3")):
        make_job(sweep, i, "ours", corruption)
    proc = _run_read_only(sweep, [sys.executable, "-m", "fusionlab.analysis", "report", str(sweep),
                                  "--no-plot", "--quiet"], tmp_path)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert f"cannot write the grid files in {sweep}" in lines[0] and not list(sweep.glob("grid.*"))
