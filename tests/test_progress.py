"""A long run says up front what it will train, and without a progress bar says one line per
epoch (under a redirect, nohup or CI a 36-epoch stream training otherwise printed nothing)."""

from __future__ import annotations

import logging
from types import SimpleNamespace

from fusionlab import experiment
from fusionlab.train.cache import ModelCache, model_key
from fusionlab.train.callbacks import EpochLog, duration


def test_an_epoch_line_says_which_epoch_its_loss_and_the_time(caplog, monkeypatch):
    clock = iter([100.0, 190.0, 280.0])
    monkeypatch.setattr("fusionlab.train.callbacks.time.perf_counter", lambda: next(clock))
    trainer = SimpleNamespace(current_epoch=0, max_epochs=3, is_global_zero=True,
                              callback_metrics={"loss/total_epoch": 1.25, "val/mAP": 0.125})
    cb = EpochLog("lidar_only-abc")
    cb.on_train_start(trainer, None)
    with caplog.at_level(logging.INFO, logger="fusionlab"):
        cb.on_train_epoch_end(trainer, None)
        trainer.current_epoch, trainer.callback_metrics = 2, {"loss/total": 0.5}
        cb.on_train_epoch_end(trainer, None)
    first, last = [r.getMessage() for r in caplog.records]
    assert first == ("lidar_only-abc: epoch 1/3  loss 1.2500  val mAP 0.1250  1 min 30 s elapsed  "
                     "about 3 min 00 s left")
    assert last == "lidar_only-abc: epoch 3/3  loss 0.5000  3 min 00 s elapsed"
    assert (duration(42.4), duration(3725)) == ("42 s", "1 h 02 min")


def test_the_plan_names_every_model_to_train_with_its_epochs(compose_cfg, tmp_path, caplog):
    cfg = compose_cfg("experiment=smoke", "fusion=conv_se")
    ctx = SimpleNamespace(cfg=cfg, models=ModelCache(tmp_path / "models"))
    keys = {f: model_key(cfg, f, {"name": "none"}) for f in ("lidar_only", "camera_only", "conv_se")}
    s = cfg.schedule
    assert experiment.training_plan(ctx, "conv_se", cfg.augment) == [
        (keys["lidar_only"], s.lidar_pretrain_epochs), (keys["camera_only"], s.camera_pretrain_epochs),
        (keys["conv_se"], s.epochs)]
    with caplog.at_level(logging.INFO, logger="fusionlab"):
        experiment.say_plan(ctx, "conv_se", cfg.augment)
    said = caplog.records[-1].getMessage()
    assert said.startswith("this job trains 3 models before it evaluates: ")
    assert f"{keys['conv_se']} for {s.epochs} epochs" in said
    assert experiment.training_plan(ctx, "lidar_only", cfg.augment) == [(keys["lidar_only"],
                                                                        s.lidar_pretrain_epochs)]
