"""The LightningModule: AdamW, warm-up + step-down LR, finite-loss guard, per-epoch val metrics."""

from __future__ import annotations

import math

import lightning.pytorch as pl
import torch

from ..data.batch import Batch
from .evaluation import make_evaluator
from .schedule import lr_factor


def param_groups(model: torch.nn.Module, weight_decay: float) -> list[dict]:
    """Weight decay on weights only: none on norm parameters and biases (all 0-/1-d tensors)."""
    decay, no_decay = [], []
    for p in model.parameters():
        if p.requires_grad:
            (no_decay if p.ndim <= 1 else decay).append(p)
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


class DetectorModule(pl.LightningModule):
    """Trains one ``Detector``; ``hparams`` holds only primitives so checkpoints load weights_only."""

    def __init__(self, detector: torch.nn.Module, classes: list[str], eval_preset: str, *, lr: float,
                 betas, weight_decay: float, epochs: int, milestones, gamma: float, warmup_epochs: float,
                 warmup_ratio: float, hparams: dict | None = None, channels_last: bool = False,
                 compile: bool = False, evaluator=None, final_lr: tuple[int, float] | None = None):
        super().__init__()
        self.detector = detector
        self.classes, self.eval_preset = list(classes), eval_preset
        # gt_of(sample), pred_of(pred), __call__(gt, pred) -> metrics (fusionlab.train.evaluation)
        self.evaluator = evaluator if evaluator is not None else make_evaluator(eval_preset, self.classes)
        self.opt = dict(lr=lr, betas=tuple(betas), weight_decay=weight_decay, epochs=epochs,
                        milestones=list(milestones), gamma=gamma, warmup_epochs=warmup_epochs,
                        warmup_ratio=warmup_ratio, final_lr=final_lr)
        self.channels_last = channels_last
        self.compile_detector = bool(compile)
        self.compiled: list[str] = []
        self.save_hyperparameters(hparams or {}, logger=False)
        self.val_metrics: dict | None = None
        self.val_boxes: tuple[dict, dict] | None = None
        """(gt, pred) per sample key of the last validation, gathered over ranks (saved by a job)."""
        self._gt, self._pred = {}, {}
        self.applied: list[dict] = []

    def setup(self, stage: str) -> None:
        if self.channels_last:
            self.detector.to(memory_format=torch.channels_last)
        if self.compile_detector and not self.compiled:  # trainer.compile (after the layout change)
            self.compiled = self.detector.compile_parts()

    # -- training --------------------------------------------------------------------------
    def on_train_start(self) -> None:
        """Set each group's lr from this module's schedule at the step the fit starts from: a fit
        resumed from a checkpoint would otherwise take its first step at the lr the checkpoint's
        run had scheduled for it (another ``augment.lr``'s, say). A no-op for a fresh fit."""
        sched = self.lr_schedulers()
        for group, base, fn in zip(self.trainer.optimizers[0].param_groups, sched.base_lrs, sched.lr_lambdas):
            group["lr"] = base * fn(sched.last_epoch)

    def training_step(self, batch: Batch, batch_idx: int) -> torch.Tensor:
        losses = self.detector(batch)
        for name, value in losses.items():
            if not torch.isfinite(value).all():
                raise FloatingPointError(
                    f"non-finite loss at global step {self.global_step} (epoch {self.current_epoch}): "
                    f"term {name!r} = {value.detach().cpu().tolist()}"
                )
        self.log_dict({f"loss/{k}": v.detach() for k, v in losses.items()}, batch_size=batch.size,
                      on_step=True, on_epoch=True, prog_bar=False, sync_dist=True)
        self.log("lr", self.trainer.optimizers[0].param_groups[0]["lr"], on_step=True, on_epoch=False,
                 batch_size=batch.size)
        return losses["total"]

    def configure_optimizers(self):
        o = self.opt
        optimizer = torch.optim.AdamW(param_groups(self.detector, o["weight_decay"]), lr=o["lr"],
                                      betas=o["betas"])
        total = max(1, int(self.trainer.estimated_stepping_batches))
        max_epochs = max(1, int(self.trainer.max_epochs or o["epochs"]))
        steps_per_epoch = max(1, math.ceil(total / max_epochs))
        warmup = int(round(o["warmup_epochs"] * steps_per_epoch))
        sched = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: lr_factor(
            step, steps_per_epoch, max_epochs, o["milestones"], o["gamma"], warmup, o["warmup_ratio"],
            None if o["final_lr"] is None else (o["final_lr"][0], o["final_lr"][1] / o["lr"])))
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

    # -- evaluation ------------------------------------------------------------------------
    def on_validation_epoch_start(self) -> None:
        self._gt, self._pred, self.applied = {}, {}, []

    def validation_step(self, batch: Batch, batch_idx: int) -> None:
        for sample, pred in zip(batch.samples, self.detector.predict(batch)):
            self._gt[sample.key] = self.evaluator.gt_of(sample)
            self._pred[sample.key] = self.evaluator.pred_of(pred)
            self.applied.append(sample.applied)

    def on_validation_epoch_end(self) -> None:
        if self.trainer.sanity_checking or not self._gt:
            return
        gt, pred = self._gt, self._pred
        if self.trainer.world_size > 1:  # every rank evaluates the union of all ranks' samples
            gathered: list = [None] * self.trainer.world_size
            torch.distributed.all_gather_object(gathered, (gt, pred))
            gt = {k: v for g, _ in gathered for k, v in g.items()}
            pred = {k: v for _, p in gathered for k, v in p.items()}
        metrics = self.evaluator(gt, pred)
        self.val_metrics, self.val_boxes = metrics, (gt, pred)
        scalars = {f"val/{k}": float(metrics[k]) for k in ("mAP", "NDS", "mATE", "mASE", "mAOE", "mAVE", "mAAE")}
        scalars.update({f"val_AP/{c}": float(v["AP"]) for c, v in metrics["per_class"].items()})
        self.log_dict(scalars, sync_dist=True)  # identical on every rank (gathered above)
