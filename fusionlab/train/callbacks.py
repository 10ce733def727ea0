"""Training callbacks: the augmentation epoch, the last-epoch noise switch, the checkpoint kept
before the final epoch and the one kept after every epoch (to resume an interrupted training),
and one progress line per epoch where no progress bar shows."""

from __future__ import annotations

import logging
import math
import os
import time
from pathlib import Path

import lightning.pytorch as pl

log = logging.getLogger("fusionlab")


class AugmentationEpoch(pl.Callback):
    """Tell the training samples which epoch is next, so each epoch draws its own global transforms.

    Set at the end of the previous epoch and at fit start, as ``LastEpochNoise`` does (the first
    iterator exists before ``on_train_epoch_start``); a resumed fit starts at its own epoch.
    """

    def __init__(self, datamodule, start_epoch: int = 0):
        self.datamodule, self.start_epoch = datamodule, int(start_epoch)
        datamodule.set_train_epoch(self.start_epoch)

    def on_fit_start(self, trainer, pl_module) -> None:
        # a resumed fit's epoch counter still reads 0 here: ``start_epoch`` is the resumed one
        self.datamodule.set_train_epoch(max(trainer.current_epoch, self.start_epoch))

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        self.datamodule.set_train_epoch(trainer.current_epoch + 1)


class LastEpochNoise(pl.Callback):
    """Switch misalignment noise on for the training samples of the final ``epochs`` epochs only.

    Lightning creates an epoch's train iterator (and so its worker processes) before
    ``on_train_epoch_start`` for the first epoch of a fit, so the flag is set at the end of the
    previous epoch, and at fit start for a run that starts (or resumes) inside the noisy epochs.
    Validation samples never get it: the flag lives on the training dataset only.
    """

    def __init__(self, datamodule, epochs: int = 1, start_epoch: int = 0, max_epochs: int | None = None):
        self.datamodule, self.epochs, self.start_epoch = datamodule, int(epochs), int(start_epoch)
        if max_epochs is not None:  # a resumed fit makes its first iterator before any hook
            datamodule.set_train_noise(self.start_epoch >= max_epochs - self.epochs)

    def _noisy(self, trainer: pl.Trainer, epoch: int) -> bool:
        return epoch >= trainer.max_epochs - self.epochs

    def on_fit_start(self, trainer, pl_module) -> None:
        # a resumed fit's epoch counter still reads 0 here: ``start_epoch`` is the resumed one
        self.datamodule.set_train_noise(self._noisy(trainer, max(trainer.current_epoch, self.start_epoch)))

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        self.datamodule.set_train_noise(self._noisy(trainer, trainer.current_epoch + 1))

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        pl_module.log("augment/noise_on", float(self.datamodule.train_set.noise_on), on_epoch=True,
                      on_step=False)


class SaveBeforeFinalEpoch(pl.Callback):
    """Keep the checkpoint after epoch E-1 so the augmented variant can train only epoch E from it."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        if trainer.current_epoch + 1 == trainer.max_epochs - 1:
            trainer.save_checkpoint(self.path, weights_only=False)  # resumable: optimizer too


class KeepLastEpoch(pl.Callback):
    """After every epoch, the checkpoint an interrupted training resumes from (optimiser, scheduler,
    loops and the training shuffles' generator), replaced atomically so a kill leaves the previous
    one whole. Added after ``SaveBeforeFinalEpoch``: the epoch is kept only once that file is."""

    GENERATOR = "fusionlab_train_generator"

    def __init__(self, path: Path, datamodule):
        self.path, self.datamodule = Path(path), datamodule

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        self._saving = True
        try:
            trainer.save_checkpoint(tmp, weights_only=False)  # a collective; written on rank 0
        finally:
            self._saving = False
        if trainer.is_global_zero:
            os.replace(tmp, self.path)

    def on_save_checkpoint(self, trainer, pl_module, checkpoint) -> None:
        gen = getattr(self.datamodule, "train_generator", None)
        if getattr(self, "_saving", False) and gen is not None:
            checkpoint[self.GENERATOR] = gen.get_state()


def duration(seconds: float) -> str:
    """``42 s``, ``3 min 05 s``, ``1 h 02 min``."""
    s = int(round(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


class EpochLog(pl.Callback):
    """One log line per training epoch: epoch i/n, the epoch's mean loss, the validation mAP when
    the epoch validated, the time so far and about how much is left. For runs without a progress
    bar (``trainer.progress`` false, output not a terminal, CI, a sweep), which would otherwise
    say nothing between "training ..." and the end of the fit."""

    def __init__(self, name: str):
        self.name = name
        self.t0: float | None = None
        self.first = 0

    def on_train_start(self, trainer, pl_module) -> None:
        self.t0, self.first = time.perf_counter(), trainer.current_epoch

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        if not trainer.is_global_zero:
            return
        elapsed = time.perf_counter() - (self.t0 or time.perf_counter())
        epoch, total = trainer.current_epoch + 1, int(trainer.max_epochs or 0)
        parts = [f"{self.name}: epoch {epoch}/{total}"]
        metrics = trainer.callback_metrics
        loss = metrics.get("loss/total_epoch", metrics.get("loss/total"))
        if loss is not None and math.isfinite(float(loss)):
            parts.append(f"loss {float(loss):.4f}")
        if "val/mAP" in metrics:
            parts.append(f"val mAP {float(metrics['val/mAP']):.4f}")
        parts.append(f"{duration(elapsed)} elapsed")
        done = epoch - self.first
        if 0 < done and epoch < total:
            parts.append(f"about {duration(elapsed / done * (total - epoch))} left")
        log.info("  ".join(parts))
