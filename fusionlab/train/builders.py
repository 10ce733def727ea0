"""Builders of what a job trains and evaluates with: the detector, the LightningModule, the
DataModule and the Trainer, each from the job's config and its shared :class:`Context`."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import lightning.pytorch as pl
from omegaconf import DictConfig, OmegaConf

from ..corrupt import Augmentation
from ..data.cache import SampleCache
from ..data.datamodule import FusionDataModule
from ..data.transforms import GlobalAugmentation
from ..grid import BEVGrid
from ..model import build_detector
from ..utils import CONFIG_DIR
from .cache import ModelCache
from .evaluation import make_evaluator
from .module import DetectorModule


@dataclass
class Context:
    """Everything a job builds once from its config and then shares between trainings."""

    cfg: DictConfig
    out_dir: Path
    reader: object
    samples: SampleCache
    grid: BEVGrid
    classes: list[str]
    train_keys: list[str]
    val_keys: list[str]
    models: ModelCache
    trained: list[str] = field(default_factory=list)
    train_s: float = 0.0


def fusion_node(cfg: DictConfig, fusion: str) -> dict:
    """The config node of fusion step ``fusion``: the job's own, else conf/fusion/<name>.yaml."""
    if str(cfg.fusion.get("name")) == fusion:
        return OmegaConf.to_container(cfg.fusion, resolve=True)
    path = Path(CONFIG_DIR) / "fusion" / f"{fusion}.yaml"
    return OmegaConf.to_container(OmegaConf.load(path)) if path.is_file() else {"name": fusion}


def new_detector(ctx: Context, fusion: str):
    """A fresh detector with fusion step ``fusion`` (its config node, so ``_target_`` picks the
    class) on the job's backbone, grid and classes."""
    return build_detector(ctx.cfg.backbone, fusion_node(ctx.cfg, fusion), ctx.grid, ctx.classes)


def build_module(ctx: Context, detector, epochs: int, hparams: dict,
                 noise: Augmentation | None = None) -> DetectorModule:
    """The LightningModule around ``detector`` with the job's schedule; ``hparams`` go into its
    checkpoint (what the model is and the config that trained it). ``noise`` with an ``lr`` sets
    the learning rate of its noisy epochs."""
    s = ctx.cfg.schedule
    final = None if noise is None or noise.is_identity or noise.lr is None else (noise.epochs, noise.lr)
    return DetectorModule(
        detector, ctx.classes, str(ctx.cfg.data.eval), lr=float(s.lr), betas=list(s.betas),
        weight_decay=float(s.weight_decay), epochs=epochs, milestones=list(s.milestones),
        gamma=float(s.gamma), warmup_epochs=float(s.warmup_epochs), warmup_ratio=float(s.warmup_ratio),
        channels_last=bool(ctx.cfg.trainer.get("channels_last", False)),
        compile=bool(ctx.cfg.trainer.get("compile", False)),
        evaluator=make_evaluator(str(ctx.cfg.data.eval), ctx.classes, ctx.reader),
        hparams=hparams, final_lr=final,
    )


def global_augmentation(cfg: DictConfig) -> GlobalAugmentation:
    """The training samples' global BEV transform from ``schedule.global_augmentation``."""
    node = cfg.schedule.get("global_augmentation")
    return GlobalAugmentation.from_config(None if node is None else OmegaConf.to_container(node, resolve=True))


def build_datamodule(ctx: Context, corruption=None, train_noise=None,
                     augmentation: GlobalAugmentation | None = None,
                     training: bool = False) -> FusionDataModule:
    """The job's train/val batches, with an optional val corruption, training noise and augmentation.

    ``training``: the per-epoch validation of a training scores only the first
    ``data.val_during_training`` val samples (monitoring; a job's evaluation scores all of them).
    """
    c = ctx.cfg
    val_keys = ctx.val_keys
    if training and c.data.get("val_during_training") is not None:
        val_keys = val_keys[: int(c.data.val_during_training)]
    return FusionDataModule(ctx.samples, ctx.train_keys, val_keys, c.backbone.image_size,
                            int(c.schedule.batch_size), int(c.data.get("num_workers", 0)), int(c.seed),
                            corruption=corruption, train_noise=train_noise, augmentation=augmentation)


def show_progress(cfg: DictConfig) -> bool:
    """``trainer.progress``; auto: on a terminal, outside CI and outside a sweep."""
    p = cfg.trainer.get("progress", "auto")
    if isinstance(p, bool):
        return p
    return sys.stdout.isatty() and not os.environ.get("CI") and not _in_multirun()


def _in_multirun() -> bool:
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN
    except Exception:  # noqa: BLE001 - not under Hydra (tests call run() directly)
        return False


def build_trainer(ctx: Context, max_epochs: int, logger, callbacks: list, validate_each_epoch: bool):
    """A Trainer from ``cfg.trainer`` and the schedule's clipping; no checkpointing of its own
    (the model cache holds the models)."""
    t = ctx.cfg.trainer
    progress = show_progress(ctx.cfg)
    if progress:
        from lightning.pytorch.callbacks import RichProgressBar

        callbacks = [*callbacks, RichProgressBar()]
    return pl.Trainer(
        accelerator=str(t.accelerator), devices=t.devices, num_nodes=int(t.num_nodes),
        strategy=str(t.strategy), precision=str(t.precision), max_epochs=max_epochs,
        gradient_clip_val=float(ctx.cfg.schedule.grad_clip), gradient_clip_algorithm="norm",
        logger=logger, callbacks=callbacks, enable_checkpointing=False, enable_progress_bar=progress,
        enable_model_summary=False, log_every_n_steps=int(t.log_every_n_steps),
        check_val_every_n_epoch=1 if validate_each_epoch else max_epochs, num_sanity_val_steps=0,
        deterministic=False, benchmark=False,
    )
