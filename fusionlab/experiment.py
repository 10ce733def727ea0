"""One job: find or train the model for this training config, evaluate it under the chosen
corruption, write ``metrics.json``. The only module besides ``cli`` that knows about Hydra configs.
"""

from __future__ import annotations

import json
import logging
import math
import os
import subprocess
import sys
import time
import traceback
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import lightning.pytorch as pl
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from .corrupt import (
    build_augment,
    build_corruption,
    summarize_applied,
    validate_augment,
    validate_corruption,
)
from .data.cache import SampleCache
from .data.datamodule import FusionDataModule
from .data.transforms import GlobalAugmentation
from .grid import BEVGrid
from .model import build_detector
from .train.cache import BEFORE_FINAL, INFO, MODEL, TRAINING_VERSION, ModelCache, config_hash
from .train.callbacks import AugmentationEpoch, LastEpochNoise, SaveBeforeFinalEpoch
from .train.evaluation import make_evaluator
from .train.module import DetectorModule

log = logging.getLogger("fusionlab")

STREAMS = ("lidar_only", "camera_only")
NOT_TRAINING_DATA_KEYS = ("num_workers", "progress", "verbose", "index_dir", "lidar_sensor")
CHOICE_GROUPS = ("data", "backbone", "fusion", "corruption", "augment", "schedule", "trainer")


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


# --------------------------------------------------------------------------------------------
# entry point


def run(cfg: DictConfig, out_dir: str | Path) -> dict:
    """Run one job and write ``out_dir/metrics.json``; returns its content.

    A failure is recorded as ``status: failed`` with the error (the sweep goes on) unless
    ``fail_fast`` is set, in which case it is raised after being recorded.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0, started_at = time.perf_counter(), time.time()

    def timing(**seconds) -> dict:
        """Durations plus wall-clock start and end (UNIX times survive a git checkout; mtimes do not)."""
        return {**seconds, "total_s": time.perf_counter() - t0, "started_at": started_at,
                "finished_at": time.time()}

    record = {"status": "running", "choices": choices_of(cfg), "git_commit": git_commit(),
              "config": OmegaConf.to_container(cfg, resolve=True)}
    previous = _finished(out_dir, record)
    if previous is not None:
        log.info("job already finished in %s: skipping", out_dir)
        return previous
    try:
        _reset_process_state(cfg)
        validate_config(cfg)
        ctx = make_context(cfg, out_dir)
        if cfg.mode == "eval":
            if not cfg.ckpt:
                raise ValueError("mode=eval needs ckpt=PATH (a model.ckpt written by fusionlab)")
            ckpt = Path(str(cfg.ckpt))
        elif cfg.mode == "train":
            ckpt = obtain_model(ctx, str(cfg.fusion.name), cfg.augment) / MODEL
        else:
            raise ValueError(f"mode must be 'train' or 'eval', got {cfg.mode!r}")
        t_eval = time.perf_counter()
        metrics, applied, n_val = evaluate(ctx, ckpt)
        record.update(
            status="ok", metrics=metrics, applied=applied, num_val_samples=n_val,
            checkpoint=str(ckpt), trained=ctx.trained,
            timing=timing(train_s=ctx.train_s, eval_s=time.perf_counter() - t_eval),
        )
    except Exception as err:  # noqa: BLE001 - recorded, then re-raised or reported as NaN
        record.update(status="failed", error=f"{type(err).__name__}: {err}",
                      traceback=traceback.format_exc(), timing=timing())
        if not process_rank():
            write_json(out_dir / "metrics.json", record)
        log.error("job failed: %s", record["error"])
        if cfg.get("fail_fast", False):
            raise
        return record
    if not process_rank():  # one result file per job, whatever the number of DDP ranks
        write_json(out_dir / "metrics.json", record)
    m = record["metrics"]
    log.info("mAP %.4f  NDS %.4f  (%s, corruption=%s)", m["mAP"], m["NDS"], record["choices"]["fusion"],
             record["choices"]["corruption"])
    return record


def objective(record: dict) -> float:
    """What a sweeper optimises: val mAP, NaN for a failed job."""
    return float(record["metrics"]["mAP"]) if record.get("status") == "ok" else math.nan


# --------------------------------------------------------------------------------------------
# configuration


def choices_of(cfg: DictConfig) -> dict:
    out = {g: str(cfg[g].get("name", "?")) for g in CHOICE_GROUPS if g in cfg}
    out["seed"] = int(cfg.seed)
    return out


def validate_config(cfg: DictConfig) -> None:
    """Refuse nonsense before any work, naming the key."""
    corruption = validate_corruption(cfg.corruption)
    validate_augment(cfg.augment)
    sensor = cfg.data.get("lidar_sensor")
    if sensor and corruption.beams is not None and corruption.sensor != sensor:
        raise ValueError(f"corruption.beams.sensor is {corruption.sensor!r} but data.lidar_sensor is {sensor!r} "
                         f"(data={cfg.data.get('name')}): beam removal would bin another sensor's beams; "
                         f"add corruption.beams.sensor={sensor}")
    s = cfg.schedule
    for key in ("epochs", "lidar_pretrain_epochs", "camera_pretrain_epochs", "batch_size"):
        if int(s[key]) < 1:
            raise ValueError(f"schedule.{key} must be >= 1, got {s[key]}")
    if float(s.lr) <= 0:
        raise ValueError(f"schedule.lr must be positive, got {s.lr}")
    if any(not 0 < float(m) <= 1 for m in s.milestones):
        raise ValueError(f"schedule.milestones are fractions of the epochs in (0, 1], got {list(s.milestones)}")
    global_augmentation(cfg)


def model_epochs(schedule: DictConfig, fusion: str) -> int:
    """Epochs this model trains: a pretrained stream its own count, anything else ``epochs``."""
    if fusion in STREAMS and schedule.pretrain:
        return int(schedule.lidar_pretrain_epochs if fusion == "lidar_only" else schedule.camera_pretrain_epochs)
    return int(schedule.epochs)


def training_payload(cfg: DictConfig, fusion: str, augment: DictConfig | dict) -> dict:
    """The part of the config that determines a trained model (the cache key's content)."""
    data = OmegaConf.to_container(cfg.data, resolve=True)
    for key in NOT_TRAINING_DATA_KEYS:  # how samples are fetched or shown, not what they are
        data.pop(key, None)
        data.get("reader", {}).pop(key, None)
    data.get("max_samples", {}).pop("val", None)
    aug = build_augment(augment)
    aug = "none" if aug.is_identity else asdict(aug)
    schedule = OmegaConf.to_container(cfg.schedule, resolve=True)
    if fusion in STREAMS and schedule.get("pretrain"):
        # a pretrained stream depends on its own epoch count only, not on the other stream's,
        # the fusion model's or the camera freezing that applies after it
        own = model_epochs(cfg.schedule, fusion)
        for k in ("lidar_pretrain_epochs", "camera_pretrain_epochs", "freeze_camera"):
            schedule.pop(k, None)
        schedule["epochs"] = own
    return {
        "data": data, "backbone": OmegaConf.to_container(cfg.backbone, resolve=True), "fusion": fusion,
        "augment": aug, "schedule": schedule,
        "seed": int(cfg.seed), "precision": str(cfg.trainer.precision),
        "training_version": TRAINING_VERSION,
    }


def make_context(cfg: DictConfig, out_dir: Path) -> Context:
    reader = instantiate(cfg.data.reader)
    keys = {}
    for split in ("train", "val"):
        k = list(reader.keys(split))
        limit = cfg.data.get("max_samples", {}).get(split)
        if limit is not None:
            k = k[: int(limit)]
        if not k:
            raise ValueError(f"data split {split!r} is empty (check data.splits.{split} / data.max_samples.{split})")
        keys[split] = k
    grid = BEVGrid.from_config(cfg.data.bev_range, cfg.data.z_range, cfg.backbone.bev_cell)
    cache_root = Path(str(cfg.paths.cache_dir))
    samples = SampleCache(reader, cache_root / "data")
    needed = keys["val"] if cfg.get("mode") == "eval" else keys["train"] + keys["val"]
    samples.prepare(needed, workers=int(cfg.data.get("num_workers", 0)), progress=_progress(cfg))
    return Context(cfg=cfg, out_dir=out_dir, reader=reader, samples=samples, grid=grid,
                   classes=list(cfg.data.classes), train_keys=keys["train"], val_keys=keys["val"],
                   models=ModelCache(cache_root / "models"))


def _reset_process_state(cfg: DictConfig) -> None:
    """Seeds and threads per job: joblib reuses worker processes between jobs."""
    # the frozen camera stream stays in eval mode on purpose (BN statistics must not move)
    warnings.filterwarnings("ignore", message=r"Found \d+ module\(s\) in eval mode")
    threads = cfg.trainer.get("num_threads")
    if threads:
        torch.set_num_threads(int(threads))
    seed_from_config(cfg)


def seed_from_config(cfg: DictConfig) -> None:
    """Every random draw of a job and of each model it trains starts from ``cfg.seed`` alone, so a
    cached model is the same whichever models the process trained before it."""
    pl.seed_everything(int(cfg.seed), workers=True, verbose=False)


# --------------------------------------------------------------------------------------------
# training


def model_key(ctx: Context, fusion: str, augment) -> str:
    return f"{fusion}-{config_hash(training_payload(ctx.cfg, fusion, augment))}"


def obtain_model(ctx: Context, fusion: str, augment) -> Path:
    """The cache entry of the model for this training config, training it (once) if missing."""
    key = model_key(ctx, fusion, augment)
    scratch = ctx.out_dir / f".rank{process_rank()}" / key if process_rank() else None
    return ctx.models.get_or_train(key, lambda tmp: train_model(ctx, fusion, augment, tmp, key), scratch)


def process_rank() -> int:
    """This process's global rank in a DDP job before Lightning sets up (0 when not distributed).

    Lightning starts ranks > 0 by re-running the same command (LOCAL_RANK set); SLURM starts
    every task itself (SLURM_PROCID); torchrun sets RANK.
    """
    for var in ("RANK", "SLURM_PROCID", "LOCAL_RANK"):
        if os.environ.get(var, "").isdigit() and int(os.environ[var]) > 0:
            if var == "SLURM_PROCID" and int(os.environ.get("SLURM_NTASKS", "1")) <= 1:
                continue
            return int(os.environ[var])
    return 0


def _no_augment() -> dict:
    return {"name": "none"}


def new_detector(ctx: Context, fusion: str):
    return build_detector(ctx.cfg.backbone, fusion, ctx.grid, ctx.classes)


def load_checkpoint(path: Path) -> dict:
    """A fusionlab checkpoint, loaded with ``weights_only=True`` (only primitives and tensors)."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    return torch.load(path, map_location="cpu", weights_only=True)


def detector_state(ckpt: dict) -> dict:
    return {k[len("detector."):]: v for k, v in ckpt["state_dict"].items() if k.startswith("detector.")}


def _module(ctx: Context, detector, fusion: str, epochs: int, key: str) -> DetectorModule:
    s = ctx.cfg.schedule
    return DetectorModule(
        detector, ctx.classes, str(ctx.cfg.data.eval), lr=float(s.lr), betas=list(s.betas),
        weight_decay=float(s.weight_decay), epochs=epochs, milestones=list(s.milestones),
        gamma=float(s.gamma), warmup_epochs=float(s.warmup_epochs), warmup_ratio=float(s.warmup_ratio),
        channels_last=bool(ctx.cfg.trainer.get("channels_last", False)),
        evaluator=make_evaluator(str(ctx.cfg.data.eval), ctx.classes, ctx.reader),
        hparams={"fusion": fusion, "cache_key": key, "signature": detector.signature(),
                 "choices": choices_of(ctx.cfg)},
    )


def global_augmentation(cfg: DictConfig) -> GlobalAugmentation:
    """The training samples' global BEV transform from ``schedule.global_augmentation``."""
    node = cfg.schedule.get("global_augmentation")
    return GlobalAugmentation.from_config(None if node is None else OmegaConf.to_container(node, resolve=True))


def _datamodule(ctx: Context, corruption=None, train_noise=None,
                augmentation: GlobalAugmentation | None = None) -> FusionDataModule:
    c = ctx.cfg
    return FusionDataModule(ctx.samples, ctx.train_keys, ctx.val_keys, c.backbone.image_size,
                            int(c.schedule.batch_size), int(c.data.get("num_workers", 0)), int(c.seed),
                            corruption=corruption, train_noise=train_noise, augmentation=augmentation)


def _progress(cfg: DictConfig) -> bool:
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


def make_trainer(ctx: Context, max_epochs: int, logger, callbacks: list, validate_each_epoch: bool):
    t = ctx.cfg.trainer
    progress = _progress(ctx.cfg)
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


def train_model(ctx: Context, fusion: str, augment, out: Path, key: str) -> None:
    """Train one model into ``out`` (a temporary cache entry) following SPEC 3."""
    from lightning.pytorch.loggers import TensorBoardLogger

    s = ctx.cfg.schedule
    epochs = model_epochs(s, fusion)
    streams = None
    if fusion not in STREAMS and s.pretrain:  # may train them first, nested
        streams = [detector_state(load_checkpoint(obtain_model(ctx, name, _no_augment()) / MODEL))
                   for name in ("lidar_only", "camera_only")]
    seed_from_config(ctx.cfg)
    detector = new_detector(ctx, fusion)
    loaded = {}
    if streams is not None:
        loaded = detector.load_streams(*streams)
        if s.freeze_camera:
            detector.freeze_camera()
    t0 = time.perf_counter()  # after any nested stream training, which is timed on its own
    resume = None
    callbacks: list = [SaveBeforeFinalEpoch(out / BEFORE_FINAL)]
    noise = build_augment(augment)
    augmentation = global_augmentation(ctx.cfg)
    dm = _datamodule(ctx, train_noise=None if noise.is_identity else noise,
                     augmentation=augmentation if augmentation.enabled else None)
    if augmentation.enabled:
        callbacks.append(AugmentationEpoch(dm))
    if not noise.is_identity:
        callbacks.append(LastEpochNoise(dm, noise.epochs))
        clean = ctx.models.entry(model_key(ctx, fusion, _no_augment())) / BEFORE_FINAL
        if noise.epochs == 1 and clean.is_file():
            resume = clean  # the authors' procedure: clean model after epoch E-1, train epoch E only
    module = _module(ctx, detector, fusion, epochs, key)
    logger = TensorBoardLogger(save_dir=str(ctx.out_dir / "tb"), name=f"train_{key}", version="",
                               default_hp_metric=False)
    trainer = make_trainer(ctx, epochs, logger, callbacks, validate_each_epoch=True)
    log.info("training %s for %d epochs%s", key, epochs, f" (resuming {resume})" if resume else "")
    trainer.fit(module, datamodule=dm, ckpt_path=str(resume) if resume else None, weights_only=True)
    trainer.save_checkpoint(out / MODEL)  # a collective (barrier) that writes on rank 0 only
    if not trainer.is_global_zero:  # so this rank keeps its own (identical) weights for evaluation
        torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams)}, out / MODEL)
    seconds = time.perf_counter() - t0
    write_json(out / INFO, {"key": key, "fusion": fusion, "epochs": epochs, "resumed_from": str(resume or ""),
                            "loaded_streams": loaded, "train_s": seconds, "val_metrics": module.val_metrics,
                            "payload": training_payload(ctx.cfg, fusion, augment), "git_commit": git_commit()})
    ctx.trained.append(key)
    ctx.train_s += seconds


# --------------------------------------------------------------------------------------------
# evaluation


def evaluate(ctx: Context, ckpt_path: Path) -> tuple[dict, dict, int]:
    """Evaluate a checkpoint on the val split under ``cfg.corruption``; logs to the job's tb/."""
    from lightning.pytorch.loggers import TensorBoardLogger

    from .train.images import log_eval_images

    ckpt = load_checkpoint(ckpt_path)
    hp = ckpt.get("hyper_parameters", {})
    fusion = str(ctx.cfg.fusion.name)
    detector = new_detector(ctx, fusion)
    if "signature" not in hp:
        raise ValueError(f"{ckpt_path} is not a fusionlab checkpoint (no signature in hyper_parameters)")
    detector.check_compatible(hp["signature"])
    detector.load_state_dict(detector_state(ckpt))
    corruption = build_corruption(ctx.cfg.corruption)
    dm = _datamodule(ctx, corruption=corruption)
    module = _module(ctx, detector, fusion, 1, str(hp.get("cache_key", "")))
    logger = TensorBoardLogger(save_dir=str(ctx.out_dir), name="tb", version="", default_hp_metric=False)
    trainer = make_trainer(ctx, 1, logger, [], validate_each_epoch=True)
    trainer.validate(module, datamodule=dm, verbose=False)
    metrics = module.val_metrics
    applied = summarize_applied(module.applied)
    if trainer.is_global_zero:
        hparams = {**choices_of(ctx.cfg), "corruption": str(ctx.cfg.corruption.name)}
        logger.log_hyperparams(hparams, {"hp/mAP": metrics["mAP"], "hp/NDS": metrics["NDS"]})
        log_eval_images(logger.experiment, module.detector, dm, ctx.grid)
        logger.experiment.flush()
    return metrics, applied, len(ctx.val_keys)


# --------------------------------------------------------------------------------------------
# files


def write_json(path: Path, payload: dict) -> None:
    """Atomic write: temp file + rename, so a reader never sees half a file."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(payload, indent=2, default=_json_default))
    os.replace(tmp, path)


def _json_default(obj):
    if hasattr(obj, "tolist"):
        return obj.tolist()
    return str(obj)


def _finished(out_dir: Path, record: dict) -> dict | None:
    """The previous result of this very job (same resolved config), so a rerun sweep skips it."""
    path = out_dir / "metrics.json"
    if not path.is_file():
        return None
    try:
        previous = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    same = previous.get("config") == json.loads(json.dumps(record["config"], default=_json_default))
    return previous if previous.get("status") == "ok" and same else None


def git_commit() -> str:
    """The code's git commit (with '-dirty' when the tree has changes), or 'unknown'."""
    here = Path(__file__).resolve().parent
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True,
                             timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return sha + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"
