"""The paper's training protocol at smoke size: LR shape, noise only in the last epoch, resuming
the clean model for the augmented variant, the finite-loss guard, corruption isolation."""

from __future__ import annotations

import json
import math
from pathlib import Path

import lightning.pytorch as pl
import pytest
import torch
from conftest import run_cli

from fusionlab import experiment
from fusionlab.corrupt import build_augment
from fusionlab.data.datamodule import FusionDataModule
from fusionlab.train.cache import model_key
from fusionlab.train.callbacks import LastEpochNoise
from fusionlab.train.schedule import lr_factor


class LRRecorder(pl.Callback):
    def __init__(self):
        self.lrs: dict[int, list[float]] = {}

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        lr = trainer.optimizers[0].param_groups[0]["lr"]
        self.lrs.setdefault(trainer.current_epoch, []).append(lr)


def test_lr_factor_paper_shape():
    got = [lr_factor(e * 10, 10, 6, [0.5, 0.8333333333], 0.1, 0, 1e-3) for e in range(6)]
    assert got == pytest.approx([1, 1, 1, 0.1, 0.1, 0.01])
    warm = [lr_factor(s, 10, 6, [0.5, 0.8333333333], 0.1, 5, 1e-3) for s in range(7)]
    assert warm[0] == pytest.approx(1e-3) and warm[5] == 1.0 and all(a < b for a, b in zip(warm[:5], warm[1:6]))


@pytest.mark.slow
def test_lr_per_epoch_follows_schedule(compose_cfg, tmp_path, monkeypatch):
    cfg = compose_cfg("experiment=smoke", "fusion=lidar_only", "schedule.epochs=6", "schedule.pretrain=false",
                      "schedule.warmup_epochs=0", "schedule.batch_size=4")
    ctx = experiment.make_context(cfg, tmp_path)
    rec = LRRecorder()
    monkeypatch.setattr(experiment, "SaveBeforeFinalEpoch", lambda path: rec)
    experiment.train_model(ctx, "lidar_only", cfg.augment, tmp_path, "lr-test")
    per_epoch = [rec.lrs[e] for e in range(6)]
    for epoch, lrs in enumerate(per_epoch):
        expected = 1e-3 * 0.1 ** ((epoch >= 3) + (epoch >= 5))
        assert lrs == pytest.approx([expected] * len(lrs)), (epoch, lrs)


class NoiseProbe(pl.LightningModule):
    """Records, per epoch, whether training and validation samples carried misalignment."""

    def __init__(self):
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(1))
        self.train_seen: dict[int, set[bool]] = {}
        self.val_seen: set[bool] = set()

    def training_step(self, batch, batch_idx):
        flags = {bool(s.applied.get("misalign")) for s in batch.samples}
        self.train_seen.setdefault(self.current_epoch, set()).update(flags)
        return (self.w**2).sum()

    def validation_step(self, batch, batch_idx):
        self.val_seen.update(bool(s.applied.get("misalign")) for s in batch.samples)

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)


def _noise_datamodule(compose_cfg, tmp_path, workers: int) -> FusionDataModule:
    cfg = compose_cfg("experiment=smoke", "augment=last_epoch_noise")
    ctx = experiment.make_context(cfg, tmp_path)
    return FusionDataModule(ctx.samples, ctx.train_keys, ctx.val_keys, cfg.backbone.image_size, 4, workers,
                            0, train_noise=build_augment(cfg.augment))


@pytest.mark.slow
@pytest.mark.parametrize("epochs", [3, 1])
def test_noise_only_in_final_epoch_and_reaches_workers(compose_cfg, tmp_path, epochs):
    dm = _noise_datamodule(compose_cfg, tmp_path, workers=1)
    probe = NoiseProbe()
    trainer = pl.Trainer(max_epochs=epochs, callbacks=[LastEpochNoise(dm, 1)], logger=False,
                         enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                         num_sanity_val_steps=0)
    trainer.fit(probe, datamodule=dm)
    assert probe.train_seen == {e: {e == epochs - 1} for e in range(epochs)}
    assert probe.val_seen == {False}


@pytest.mark.slow
def test_augmented_model_resumes_clean_checkpoint(compose_cfg, tmp_path):
    clean = experiment.run(compose_cfg("experiment=smoke", "fusion=conv_se", "schedule.epochs=3"), tmp_path / "a")
    aug = experiment.run(compose_cfg("experiment=smoke", "fusion=conv_se", "schedule.epochs=3",
                                     "augment=last_epoch_noise"), tmp_path / "b")
    assert clean["status"] == aug["status"] == "ok"
    info = json.loads((Path(aug["checkpoint"]).parent / "train.json").read_text())
    assert info["resumed_from"].endswith("before_final.ckpt")
    assert Path(info["resumed_from"]).parent == Path(clean["checkpoint"]).parent
    assert aug["checkpoint"] != clean["checkpoint"]
    assert aug["lineage"]["streams"] == clean["lineage"]["streams"] == info["streams"]
    assert set(info["streams"]) == {"lidar_only", "camera_only"}


@pytest.mark.slow
def test_record_names_the_threads_the_job_ran_with(compose_cfg, tmp_path):
    """``machine.torch_threads`` is read after the job sets ``trainer.num_threads``, not before."""
    before = torch.get_num_threads()
    want = 1 if before > 1 else 2
    try:
        rec = experiment.run(compose_cfg("experiment=smoke", "fusion=lidar_only", "schedule.pretrain=false",
                                         "schedule.epochs=1", f"trainer.num_threads={want}"), tmp_path)
    finally:
        torch.set_num_threads(before)
    assert rec["status"] == "ok", rec.get("error")
    assert rec["machine"]["torch_threads"] == want


class MisalignSeen(pl.Callback):
    """Per epoch, whether the training batches carried misalignment."""

    def __init__(self):
        self.seen: dict[int, set[bool]] = {}

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        flags = {bool(s.applied.get("misalign")) for s in batch.samples}
        self.seen.setdefault(trainer.current_epoch, set()).update(flags)


@pytest.mark.slow
def test_resumed_noisy_epoch_gets_the_noise(compose_cfg, tmp_path):
    """The augmented model resumes the clean model before its final epoch and trains that epoch
    with the noise, through a DataLoader worker. It used to train it clean: a resumed fit makes
    its first iterator before any hook, and at fit start its epoch counter still read 0."""
    base = ("experiment=smoke", "fusion=lidar_only", "schedule.epochs=3", "schedule.pretrain=false",
            "data.num_workers=1")
    assert experiment.run(compose_cfg(*base), tmp_path / "a")["status"] == "ok"
    cfg = compose_cfg(*base, "augment=last_epoch_noise")
    ctx = experiment.make_context(cfg, tmp_path / "b")
    seen = MisalignSeen()
    experiment.train_model(ctx, "lidar_only", cfg.augment, tmp_path / "b", "noise-test", extra_callbacks=[seen])
    assert json.loads((tmp_path / "b" / "train.json").read_text())["resumed_from"].endswith("before_final.ckpt")
    assert seen.seen == {2: {True}}


@pytest.mark.slow
def test_noisy_epochs_train_at_augment_lr(compose_cfg, tmp_path, monkeypatch):
    """``augment.lr`` replaces the schedule's lr in the noisy epochs only; ``augment.lr: null``
    keeps the model's cache key."""
    cfg = compose_cfg("experiment=smoke", "fusion=lidar_only", "schedule.epochs=4", "schedule.pretrain=false",
                      "schedule.warmup_epochs=0", "augment=last_epoch_noise", "augment.epochs=2", "augment.lr=5e-4")
    ctx = experiment.make_context(cfg, tmp_path)
    rec = LRRecorder()
    monkeypatch.setattr(experiment, "SaveBeforeFinalEpoch", lambda path: rec)
    experiment.train_model(ctx, "lidar_only", cfg.augment, tmp_path, "lr-test")
    for epoch, expected in enumerate([1e-3, 1e-3, 5e-4, 5e-4]):  # the schedule's: 1e-3, 1e-3, 1e-4, 1e-5
        assert rec.lrs[epoch] == pytest.approx([expected] * len(rec.lrs[epoch])), epoch
    keys = {lr: model_key(compose_cfg("augment=last_epoch_noise", f"augment.lr={lr}"), "ours",
                          compose_cfg("augment=last_epoch_noise", f"augment.lr={lr}").augment)
            for lr in ("null", "1e-4")}
    assert keys["null"] == model_key(compose_cfg("augment=last_epoch_noise"), "ours",
                                     compose_cfg("augment=last_epoch_noise").augment) != keys["1e-4"]


@pytest.mark.slow
def test_resumed_noisy_epoch_starts_at_augment_lr(compose_cfg, tmp_path):
    """The augmented variant resumes the clean model's checkpoint before its final epoch, whose
    run had scheduled 1e-5 for the next step; with ``augment.lr`` every step of it takes that."""
    base = ("experiment=smoke", "fusion=lidar_only", "schedule.epochs=3", "schedule.pretrain=false",
            "schedule.warmup_epochs=0")
    assert experiment.run(compose_cfg(*base), tmp_path / "a")["status"] == "ok"
    cfg = compose_cfg(*base, "augment=last_epoch_noise", "augment.lr=2e-4")
    ctx = experiment.make_context(cfg, tmp_path / "b")
    rec = LRRecorder()
    experiment.train_model(ctx, "lidar_only", cfg.augment, tmp_path / "b", "resume-test", extra_callbacks=[rec])
    info = json.loads((tmp_path / "b" / "train.json").read_text())
    assert info["resumed_from"].endswith("before_final.ckpt")
    assert list(rec.lrs) == [2] and rec.lrs[2] == pytest.approx([2e-4] * len(rec.lrs[2]))


@pytest.mark.slow
def test_non_finite_loss_names_step_and_term(compose_cfg, tmp_path, monkeypatch):
    from fusionlab.model.detector import Detector

    real = Detector.forward

    def poisoned(self, batch):
        losses = real(self, batch)
        losses["size"] = losses["size"] * math.nan
        return losses

    monkeypatch.setattr(Detector, "forward", poisoned)
    rec = experiment.run(compose_cfg("experiment=smoke", "fusion=lidar_only", "seed=123"), tmp_path)
    assert rec["status"] == "failed"
    assert "global step 0" in rec["error"] and "'size'" in rec["error"]
    assert json.loads((tmp_path / "metrics.json").read_text())["status"] == "failed"


MISALIGN = ["none", "trans10", "trans100", "rot1", "rot3", "trans10_rot1"]
LIDAR = ["none", "layers16", "layers4", "layers1", "points90", "points80", "points50"]


def _metrics(compose_cfg, tmp_path, fusion, corruption):
    rec = experiment.run(compose_cfg("experiment=smoke", f"fusion={fusion}", f"corruption={corruption}"),
                         tmp_path / f"{fusion}-{corruption}")
    assert rec["status"] == "ok", rec.get("error")
    return rec


@pytest.mark.slow
def test_lidar_only_ignores_misalignment(compose_cfg, tmp_path):
    recs = [_metrics(compose_cfg, tmp_path, "lidar_only", c) for c in MISALIGN]
    assert all(r["metrics"] == recs[0]["metrics"] for r in recs)
    assert recs[2]["applied"]["trans_norm_mean_m"] > 0.3  # the corruption did run


@pytest.mark.slow
def test_camera_only_ignores_lidar_corruption(compose_cfg, tmp_path):
    recs = [_metrics(compose_cfg, tmp_path, "camera_only", c) for c in LIDAR]
    assert all(r["metrics"] == recs[0]["metrics"] for r in recs)
    assert recs[3]["applied"]["num_rings_kept"] == 1 and recs[6]["applied"]["points_fraction_kept_mean"] < 0.6


@pytest.mark.slow
def test_cached_stream_does_not_depend_on_what_trained_before(compose_cfg, tmp_path):
    """camera_only trained alone equals camera_only trained after lidar_only in one process."""
    alone = experiment.run(compose_cfg("experiment=smoke", "fusion=camera_only",
                                       f"paths.cache_dir={tmp_path / 'a'}"), tmp_path / "ra")
    nested = experiment.run(compose_cfg("experiment=smoke", "fusion=conv_se",
                                        f"paths.cache_dir={tmp_path / 'b'}"), tmp_path / "rb")
    assert alone["status"] == nested["status"] == "ok"
    (cam_a,) = (tmp_path / "a" / "models").glob("camera_only-*/model.ckpt")
    (cam_b,) = (tmp_path / "b" / "models").glob("camera_only-*/model.ckpt")
    assert cam_a.parent.name == cam_b.parent.name  # same key
    sa = torch.load(cam_a, weights_only=True)["state_dict"]
    sb = torch.load(cam_b, weights_only=True)["state_dict"]
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k


def test_stream_cache_key_holds_its_own_epochs_only(compose_cfg):
    """Changing one stream's epochs, or the fusion epochs, retrains nothing else."""
    from fusionlab.train.cache import config_hash, training_payload

    def key(fusion, *overrides):
        cfg = compose_cfg("experiment=smoke", *overrides)
        return config_hash(training_payload(cfg, fusion, {"name": "none"}))

    base = {f: key(f) for f in ("lidar_only", "camera_only", "conv_se")}
    cam = {f: key(f, "schedule.camera_pretrain_epochs=3") for f in base}
    assert cam["lidar_only"] == base["lidar_only"]
    assert cam["camera_only"] != base["camera_only"] and cam["conv_se"] != base["conv_se"]
    fus = {f: key(f, "schedule.epochs=5") for f in base}
    assert fus["lidar_only"] == base["lidar_only"] and fus["camera_only"] == base["camera_only"]
    assert fus["conv_se"] != base["conv_se"]
    assert key("lidar_only", "schedule.lr=0.002") != base["lidar_only"]


def test_what_no_model_reads_is_not_in_the_cache_key(compose_cfg):
    """The camera fog's per-pixel depth is data no model reads: asking for it retrains nothing."""
    from fusionlab.train.cache import config_hash, training_payload

    def key(*overrides):
        cfg = compose_cfg("experiment=smoke", *overrides)
        return config_hash(training_payload(cfg, "conv_se", {"name": "none"}))

    assert key("+data.reader.depth=true") == key()
    assert key("data.reader.num_sweeps=2") != key()


CAMERA_RIG = ("data.reader.num_cameras=3", "data.reader.camera_hfov_deg=130.0",
              "data.reader.image_hw=[64,192]", "backbone.image_size=[64,192]",
              "data.reader.image_noise=0.0")


def test_a_camera_rig_keeps_the_lidar_streams_key(compose_cfg):
    """The camera rig changes no LiDAR input: a model without a camera keeps its key under any
    rig (so a rig change reuses the trained LiDAR stream), every model with one does not, and a
    LiDAR setting still changes the LiDAR stream's key."""
    def key(name, *overrides):
        cfg = compose_cfg(*overrides)
        return model_key(cfg, name, cfg.augment)

    assert key("lidar_only", *CAMERA_RIG) == key("lidar_only")
    for name in ("camera_only", "conv_se"):
        assert key(name, *CAMERA_RIG) != key(name)
    assert key("lidar_only", "data.reader.range_noise=0.05") != key("lidar_only")


FIRST_WORLD = (
    "data.bev_range=[-32,-32,32,32]", "data.reader.road_reach=32.0", "data.eval=synthetic",
    "data.splits.train=400", "data.reader.num_cameras=4", "data.reader.camera_hfov_deg=100.0",
    "data.reader.lookalike_parts=0.0", "schedule.lidar_pretrain_epochs=36", "schedule.epochs=6",
    "backbone.camera.depth=[1.0,45.8,1.4]", "backbone.camera.depth_supervision=0",
)
"""The first world's protocol as overrides of the calibrated defaults (docs/world.md)."""


def test_the_default_protocol_keys_the_calibrated_worlds_models(compose_cfg):
    """The default config keys the streams and conv_se as the calibrated world's first records
    were trained, with its values given as overrides before they were the defaults
    (docs/world.md): a default that drifts from them (``48.0`` for ``48`` in a YAML, the default
    camera rig in a LiDAR key) would retrain every model of the study instead of reusing it."""
    def key(name, *overrides):
        cfg = compose_cfg(f"fusion={name}", *overrides)
        return model_key(cfg, name, cfg.augment)

    assert {name: key(name) for name in ("lidar_only", "camera_only", "conv_se")} == {
        "lidar_only": "lidar_only-4edd6e6ae781d770",
        "camera_only": "camera_only-5a92a3a4553b4685",
        "conv_se": "conv_se-03b403dae4fac82f",
    }
    # and the first world's values (docs/world.md) key its models as they were keyed before
    assert {name: key(name, *FIRST_WORLD) for name in ("lidar_only", "camera_only", "conv_se")} == {
        "lidar_only": "lidar_only-09a71f563c127320",
        "camera_only": "camera_only-0c4288b3d967d134",
        "conv_se": "conv_se-0c4b75149a1dc9cb",
    }


@pytest.mark.slow
def test_the_lidar_stream_trains_the_same_weights_under_any_camera_rig(tmp_path):
    """What makes sharing its key sound: smoke-sized, the LiDAR stream trained with another
    camera rig has bit for bit the same weights."""
    weights = []
    for name, rig in (("default", ()), ("rig", CAMERA_RIG)):
        out = tmp_path / name
        run_cli(["experiment=smoke", "fusion=lidar_only", *rig, f"hydra.run.dir={out / 'job'}"], out)
        record = json.loads((out / "job" / "metrics.json").read_text())
        weights.append(torch.load(record["checkpoint"], map_location="cpu", weights_only=False)["state_dict"])
    assert weights[0].keys() == weights[1].keys()
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])


def test_val_split_size_is_not_in_the_cache_key(compose_cfg):
    """The val split trains nothing: its size (or cut) leaves every key as it was at the default,
    so models trained before keep their keys; the train split still counts."""
    from fusionlab.train.cache import model_key

    def key(*overrides):
        cfg = compose_cfg(*overrides, "fusion=conv_se")
        return model_key(cfg, "conv_se", cfg.augment)

    base = key()
    assert key("data.splits.val=400") == key("data.splits.val=37") == base
    assert key("data.max_samples.val=10") == base
    assert key("data.splits.train=300") != base


def test_training_validates_on_the_first_val_samples_only(compose_cfg):
    """data.val_during_training cuts the per-epoch validation of a training (monitoring), not a
    job's evaluation, and stays out of the cache key."""
    from fusionlab.train.builders import Context, build_datamodule
    from fusionlab.train.cache import model_key

    cfg = compose_cfg("experiment=smoke", "data.val_during_training=2")
    ctx = Context(cfg=cfg, out_dir=None, reader=None, samples=None, grid=None, classes=[],
                  train_keys=["t0"], val_keys=["v0", "v1", "v2", "v3"], models=None)
    assert build_datamodule(ctx, training=True).val_set.keys == ["v0", "v1"]
    assert build_datamodule(ctx).val_set.keys == ["v0", "v1", "v2", "v3"]
    base = compose_cfg("experiment=smoke", "data.val_during_training=null")
    assert model_key(cfg, "conv_se", cfg.augment) == model_key(base, "conv_se", base.augment)
