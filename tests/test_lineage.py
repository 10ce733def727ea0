"""Which weights a record evaluated: the model cache names a fusion model's streams from its
train.json or, for entries from before it recorded them, from the stream entries published before
its training began; ``lineage`` backfills older records only where that holds."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from omegaconf import OmegaConf

from fusionlab.analysis.cli import main as analysis_main
from fusionlab.records import JobRecord
from fusionlab.train.cache import INFO, MODEL, ModelCache, _write_sums, model_key


def publish(models: Path, key: str, info: dict, at: float, payload: bytes = b"w") -> Path:
    """A cache entry as training leaves it: model.ckpt and train.json written at ``at``."""
    entry = models / key
    entry.mkdir(parents=True)
    (entry / MODEL).write_bytes(payload + key.encode())
    (entry / INFO).write_text(json.dumps(info))
    for name in (MODEL, INFO):
        os.utime(entry / name, (at, at))
    _write_sums(entry, [MODEL, INFO])
    return entry


def streams_and_model(cfg, models: Path, streams_at: float, model_at: float, train_s: float) -> Path:
    for name in ("lidar_only", "camera_only"):
        publish(models, model_key(cfg, name, {"name": "none"}), {"train_s": 1.0}, streams_at)
    return publish(models, model_key(cfg, "conv_se", cfg.augment),
                   {"train_s": train_s, "payload": {"schedule": {"pretrain": True}}}, model_at)


def test_an_entry_without_recorded_streams_takes_those_published_before_its_training(compose_cfg, tmp_path):
    cfg = compose_cfg("experiment=smoke", "fusion=conv_se")
    models, now = tmp_path / "models", time.time()
    entry = streams_and_model(cfg, models, streams_at=now - 500, model_at=now - 100, train_s=300)
    cache = ModelCache(models)
    streams = cache.streams_of(cfg, entry)
    assert set(streams) == {"lidar_only", "camera_only"} and all(len(s) == 64 for s in streams.values())
    assert cache.lineage(cfg, "conv_se", entry / MODEL)["streams"] == streams
    # a stream published after the model's training began is not the one it loaded
    later = streams_and_model(cfg, tmp_path / "later", streams_at=now - 150, model_at=now - 100, train_s=300)
    assert ModelCache(tmp_path / "later").streams_of(cfg, later) is None


def test_recorded_streams_win_and_scratch_models_have_none(compose_cfg, tmp_path):
    cfg = compose_cfg("experiment=smoke", "fusion=conv_se")
    cache, now = ModelCache(tmp_path), time.time()
    recorded = publish(tmp_path, "a-0000000000000000", {"streams": {"lidar_only": "ab", "camera_only": "cd"},
                                                        "train_s": 1.0}, now)
    scratch = publish(tmp_path, "b-0000000000000000",
                      {"train_s": 1.0, "payload": {"schedule": {"pretrain": False}}}, now)
    assert cache.streams_of(cfg, recorded) == {"lidar_only": "ab", "camera_only": "cd"}
    assert cache.streams_of(cfg, scratch) == {}
    stream = cache.lineage(cfg, "lidar_only", recorded / MODEL)
    assert stream["streams"] == {"lidar_only": stream["model"]}


def test_lineage_backfills_only_records_whose_entry_is_the_one_they_evaluated(compose_cfg, tmp_path, capsys):
    cfg = compose_cfg("experiment=smoke", "fusion=conv_se")
    models, now = tmp_path / "cache" / "models", time.time()
    entry = streams_and_model(cfg, models, streams_at=now - 500, model_at=now - 100, train_s=300)
    sweep = tmp_path / "sweep"
    config = OmegaConf.to_container(cfg, resolve=True)
    for job, finished in (("0_before", now - 200), ("1_after", now)):
        (sweep / job).mkdir(parents=True)
        JobRecord(status="ok", choices={"fusion": "conv_se", "seed": 0}, git_commit="x", config=config,
                  metrics={"mAP": 0.5}, checkpoint=str(entry / MODEL),
                  timing={"finished_at": finished}).write(sweep / job)
    assert analysis_main(["lineage", str(sweep)]) == 0
    out = capsys.readouterr().out
    assert "0_before: not established" in out and "published after the job finished" in out
    assert JobRecord.read(sweep / "0_before").lineage is None
    done = JobRecord.read(sweep / "1_after").lineage
    assert done["backfilled"] is True and set(done["streams"]) == {"lidar_only", "camera_only"}
    assert analysis_main(["lineage", str(sweep)]) == 0  # a second run leaves it as it is
    assert "1_after: skipped, has its lineage" in capsys.readouterr().out
    assert JobRecord.read(sweep / "1_after").lineage == done
