"""One job: find or train the model for this training config, evaluate it under the chosen
corruption, write ``metrics.json``. The only module besides ``cli`` that knows about Hydra configs.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import json
import logging
import math
import os
import pickle
import signal
import threading
import time
import traceback
import warnings
from contextlib import contextmanager
from pathlib import Path

import lightning.pytorch as pl
import torch
from hydra.utils import instantiate
from lightning.pytorch.utilities import rank_zero_only
from omegaconf import DictConfig, OmegaConf, open_dict
from omegaconf.errors import OmegaConfBaseException

from .corrupt import (
    build_augment,
    build_corruption,
    summarize_applied,
    validate_augment,
    validate_corruption,
)
from .data.cache import SampleCache, has_sequences
from .data.realdata import register_resolver
from .errors import missing_keys
from .grid import BEVGrid
from .model import step_class
from .records import JobRecord, RecordError, RecordNotWritten, save_predictions, this_machine
from .train.builders import (
    Context,
    build_datamodule,
    build_module,
    build_trainer,
    fusion_node,
    global_augmentation,
    new_detector,
    show_progress,
)
from .train.cache import (
    BEFORE_FINAL,
    INFO,
    LAST,
    MODEL,
    STREAMS,
    ModelCache,
    checkpoint_key,
    model_epochs,
    model_key,
    published_sha,
    training_payload,
    verify_checkpoint,
)
from .train.callbacks import (
    AugmentationEpoch,
    EpochLog,
    KeepLastEpoch,
    LastEpochNoise,
    SaveBeforeFinalEpoch,
)
from .train.compiling import compile_seconds, use_compile_cache
from .train.module import DetectorModule
from .train.shared_eval import CLEAN as CLEAN_EVALS
from .train.shared_eval import EVAL_INDEX, derive, model_reads, reached, share_budget
from .train.shared_eval import SHARED as SHARED_EVAL
from .utils import (
    CONFIG_DIR,
    git_commit,
    json_default,
    split_keys,
    strict_json,
    write_json,
)

log = logging.getLogger("fusionlab")
register_resolver()  # ${from_export:...} in conf/data

CHOICE_GROUPS = ("data", "backbone", "fusion", "corruption", "augment", "schedule", "trainer")
# Lightning's precision names (lightning.fabric.connector._PRECISION_INPUT_STR)
PRECISIONS = ("64-true", "32-true", "16-true", "bf16-true", "16-mixed", "bf16-mixed", "transformer-engine",
              "transformer-engine-float16", "64", "32", "16", "bf16")
MAX_SEED = 2**32 - 1
# what a checkpoint fixes about the model it holds; mode=eval takes them from the checkpoint
FROM_CHECKPOINT = ("fusion", "backbone", "augment", "seed")


# --------------------------------------------------------------------------------------------
# entry point


class Interrupted(BaseException):
    """SIGTERM or SIGINT ended the job: recorded as ``status: interrupted``, then re-raised.

    A BaseException, like KeyboardInterrupt, so no ``except Exception`` on the way swallows it, and
    not a KeyboardInterrupt, which Lightning turns into ``sys.exit(1)``.
    """

    def __init__(self, signum: int):
        self.signum = int(signum)
        super().__init__(f"interrupted by {signal.Signals(self.signum).name}")

    @property
    def exit_code(self) -> int:
        """What a shell reports for a process killed by the signal: 128 + its number."""
        return 128 + self.signum


@contextmanager
def _interruptible():
    """While a job runs, SIGTERM and SIGINT raise Interrupted (once; later ones are ignored while
    the record is written). Restores the previous handlers afterwards."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired: list[int] = []

    def handler(signum, frame):
        if not fired:
            fired.append(signum)
            raise Interrupted(signum)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def run(cfg: DictConfig, out_dir: str | Path) -> dict:
    """Run one job and write ``out_dir/metrics.json``; returns its content.

    A failure is recorded as ``status: failed`` with the error (the sweep goes on) unless
    ``fail_fast`` is set, in which case it is raised after being recorded. SIGTERM or SIGINT is
    recorded as ``status: interrupted`` and raised as :class:`Interrupted`.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0, started_at = time.perf_counter(), time.time()

    def timing(**seconds) -> dict:
        """Durations plus wall-clock start and end (UNIX times survive a git checkout; mtimes do not)."""
        return {**seconds, "total_s": time.perf_counter() - t0, "started_at": started_at,
                "finished_at": time.time()}

    record = JobRecord(status="running", choices=choices_of(cfg), git_commit=git_commit(),
                       config=_config_record(cfg), machine=this_machine())
    _quiet_lightning()
    with _interruptible():
        try:
            validate_config(cfg)
            if cfg.mode == "eval":
                ckpt = Path(str(cfg.ckpt))
                verify_checkpoint(ckpt)  # a cache entry's file, as published
                cfg = config_from_checkpoint(cfg, ckpt, _explicit_overrides())
                record.choices, record.config = choices_of(cfg), _config_record(cfg)
            previous = _finished(out_dir, record)
            if previous is not None:
                log.info("job already finished in %s: skipping", out_dir)
                return previous.to_json()
            if not os.access(out_dir, os.W_OK):  # before any work, which could not be recorded
                raise ValueError(f"the output folder {out_dir} cannot be written (read-only) and holds "
                                 f"no finished record of this job; choose another output folder")
            _reset_process_state(cfg)
            record = dataclasses.replace(record, machine=this_machine())  # the threads the job runs with
            ctx = make_context(cfg, out_dir)
            if cfg.mode == "train":
                say_plan(ctx, str(cfg.fusion.name), cfg.augment)
                ckpt = obtain_model(ctx, str(cfg.fusion.name), cfg.augment) / MODEL
            t_eval = time.perf_counter()
            lineage = ctx.models.lineage(cfg, str(cfg.fusion.name), ckpt)
            metrics, applied, n_val, saved, derived = evaluate_or_derive(ctx, ckpt, record, lineage)
            record = dataclasses.replace(
                record, status="ok", metrics=metrics, applied=applied, num_val_samples=n_val,
                checkpoint=str(ckpt), trained=ctx.trained, predictions=saved, derived_from=derived,
                lineage=lineage,
                timing=timing(train_s=ctx.train_s, eval_s=time.perf_counter() - t_eval),
            )
        except Interrupted as err:
            record = dataclasses.replace(record, status="interrupted", error=str(err), timing=timing())
            _write_record(record, out_dir)
            log.error("job %s; rerun the same command to resume", err)
            raise
        except Exception as err:  # noqa: BLE001 - recorded, then re-raised or reported as NaN
            record = dataclasses.replace(record, status="failed", error=f"{type(err).__name__}: {err}",
                                         traceback=traceback.format_exc(), timing=timing())
            _write_record(record, out_dir)
            log.error("job failed: %s", record.error)
            if cfg.get("fail_fast", False) is True:
                raise
            return record.to_json()
    _write_record(record, out_dir)
    _remember_clean(cfg, record, out_dir)
    m = record.metrics
    shown = [math.nan if m[k] is None else m[k] for k in ("mAP", "NDS")]  # None: a derived cell's NaN
    log.info("mAP %.4f  NDS %.4f  (%s, corruption=%s)", *shown, record.choices["fusion"],
             record.choices["corruption"])
    return strict_json(record.to_json())  # as written: an evaluated and a derived cell read alike


@rank_zero_only
def _write_record(record: JobRecord, out_dir: Path) -> None:
    """One result file per job, whatever the number of DDP ranks; a record that cannot be written
    says so in one line, with the job's own error when it had one (a full disk fails both)."""
    try:
        record.write(out_dir)
    except RecordNotWritten as err:
        if record.error:
            raise RecordNotWritten(f"{err}; the job had ended with {record.error}") from None
        raise


def objective(record: dict) -> float:
    """What a sweeper optimises: val mAP, NaN for a failed job (and for a NaN mAP read back from
    a record as null)."""
    mAP = record["metrics"]["mAP"] if record.get("status") == "ok" else None  # noqa: N806
    return math.nan if mAP is None else float(mAP)


# --------------------------------------------------------------------------------------------
# configuration


def choices_of(cfg: DictConfig) -> dict:
    out = {g: str(cfg[g].get("name", "?")) for g in CHOICE_GROUPS if g in cfg}
    seed = cfg.get("seed")
    out["seed"] = seed if _is_int(seed) else str(seed)  # a bad seed is recorded, then refused
    return out


def _config_record(cfg: DictConfig) -> dict:
    """The resolved config for the record; unresolved where it cannot be resolved (a missing
    value), so a job refused by validation is still recorded with what it was given."""
    try:
        return OmegaConf.to_container(cfg, resolve=True)
    except OmegaConfBaseException:
        return OmegaConf.to_container(cfg, resolve=False)


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def validate_top_level(cfg: DictConfig) -> None:
    """The job's own keys and the trainer's, before anything is read or built."""
    missing = missing_keys(OmegaConf.to_container(cfg, resolve=False))
    if missing:
        raise ValueError(f"{missing[0]} is required and has no value: add {missing[0]}=... "
                         f"(data={cfg.data.get('name', '?')})")
    if not _is_int(cfg.get("seed")):
        raise ValueError(f"seed must be an integer, got {cfg.get('seed')!r}")
    if not 0 <= cfg.seed <= MAX_SEED:  # numpy's and Lightning's seeding take 32-bit unsigned seeds
        raise ValueError(f"seed must be in [0, {MAX_SEED}], got {cfg.seed}")
    mode = cfg.get("mode")
    if mode not in ("train", "eval"):
        raise ValueError(f"mode must be 'train' or 'eval', got {mode!r}")
    ckpt = cfg.get("ckpt")
    if mode == "eval" and not ckpt:
        raise ValueError("mode=eval needs ckpt=PATH (a model.ckpt written by fusionlab)")
    if mode == "eval" and not Path(str(ckpt)).is_file():
        raise ValueError(f"ckpt={ckpt}: no such file")
    if mode == "train" and ckpt:
        raise ValueError(f"ckpt={ckpt} is only read with mode=eval; add mode=eval to evaluate it")
    for key in ("fail_fast", "sweep.allow_failures"):
        value = OmegaConf.select(cfg, key, default=False)
        if not isinstance(value, bool):
            raise ValueError(f"{key} must be true or false, got {value!r}")
    t = cfg.trainer
    if str(t.precision) not in PRECISIONS:
        raise ValueError(f"trainer.precision must be one of {', '.join(PRECISIONS)}; got {t.precision!r}")
    threads = t.get("num_threads")
    if threads is not None and not (_is_int(threads) and threads >= 1):
        raise ValueError(f"trainer.num_threads must be null or an integer >= 1, got {threads!r}")
    if not isinstance(t.get("compile", False), bool):
        raise ValueError(f"trainer.compile must be true or false, got {t.get('compile')!r}")
    if t.get("compile") and not str(t.get("compile_cache_dir") or "").strip():
        raise ValueError("trainer.compile_cache_dir must name a directory when trainer.compile=true")
    for key in ("log_every_n_steps", "num_nodes"):
        if not (_is_int(t.get(key)) and t.get(key) >= 1):
            raise ValueError(f"trainer.{key} must be an integer >= 1, got {t.get(key)!r}")
    if t.get("progress", "auto") not in ("auto", True, False):
        raise ValueError(f"trainer.progress must be auto, true or false, got {t.get('progress')!r}")
    workers = cfg.data.get("num_workers", 0)
    if not (_is_int(workers) and workers >= 0):
        raise ValueError(f"data.num_workers must be an integer >= 0, got {workers!r}")
    for split, limit in (cfg.data.get("max_samples") or {}).items():
        if limit is not None and not (_is_int(limit) and limit >= 1):
            raise ValueError(f"data.max_samples.{split} must be null or an integer >= 1, got {limit!r}")
    monitor = cfg.data.get("val_during_training")
    if monitor is not None and not (_is_int(monitor) and monitor >= 1):
        raise ValueError(f"data.val_during_training must be null or an integer >= 1, got {monitor!r}")


def validate_config(cfg: DictConfig) -> None:
    """Refuse nonsense before any work, naming the key."""
    validate_top_level(cfg)
    corruption = validate_corruption(cfg.corruption)
    if corruption.needs_previous:
        check_sequences(cfg)
    validate_augment(cfg.augment)
    share_budget(OmegaConf.select(cfg, "sweep.share_eval_mb", default=0))
    check_fusion_step(cfg.fusion)
    check_severity_applies(cfg.corruption, corruption, _explicit_overrides())
    sensor = cfg.data.get("lidar_sensor")
    if sensor and corruption.beams is not None and corruption.sensor != sensor:
        raise ValueError(f"corruption.beams.sensor is {corruption.sensor!r} but data.lidar_sensor is {sensor!r} "
                         f"(data={cfg.data.get('name')}): beam removal would bin another sensor's beams; "
                         f"add corruption.beams.sensor={sensor}")
    s = cfg.schedule
    for key in ("epochs", "lidar_pretrain_epochs", "camera_pretrain_epochs", "batch_size"):
        if int(s[key]) < 1:
            raise ValueError(f"schedule.{key} must be >= 1, got {s[key]}")
    if not math.isfinite(float(s.lr)) or float(s.lr) <= 0:
        raise ValueError(f"schedule.lr must be a positive finite number, got {s.lr}")
    if any(not 0 < float(m) <= 1 for m in s.milestones):
        raise ValueError(f"schedule.milestones are fractions of the epochs in (0, 1], got {list(s.milestones)}")
    global_augmentation(cfg)


def check_fusion_step(node: DictConfig) -> None:
    """A fusion node names its step and a class built as ``cls(cam_channels, lidar_channels)``:
    refused here rather than after both streams have trained."""
    name = node.get("name")
    if not isinstance(name, str) or not name:
        raise ValueError(f"fusion.name is missing (got {name!r}): a fusion YAML names its step, the name its "
                         f"models are cached and reported under (e.g. name: <the file's name>)")
    cls = step_class(node)
    try:
        inspect.signature(cls).bind(1, 1)
    except TypeError:
        raise ValueError(f"fusion._target_={node.get('_target_', cls.__name__)}: a fusion step is built as "
                         f"{cls.__name__}(cam_channels, lidar_channels), but its constructor takes "
                         f"{inspect.signature(cls)}") from None


def check_severity_applies(node: DictConfig, corruption, explicit: list[str]) -> None:
    """A severity picks a step of a family's ladder (``effects``); on a preset without one it would
    be recorded, move the cell to another report column and change nothing, so it is refused. The
    clean preset takes any (a suite's severity axis leaves it clean)."""
    if node.get("effects") or corruption.is_identity:
        return
    name = str(node.get("name", ""))
    path = Path(CONFIG_DIR) / "corruption" / f"{name}.yaml"
    own = OmegaConf.load(path).get("severity") if path.is_file() else None
    given = "corruption.severity" in explicit or (path.is_file() and node.get("severity") != own)
    if given:
        raise ValueError(f"corruption.severity={node.get('severity')}: corruption={name} has no severity "
                         f"ladder (no effects), so a severity would change nothing; drop corruption.severity "
                         f"or choose a family preset (e.g. corruption=spatial_misalignment)")


def check_sequences(cfg: DictConfig) -> None:
    """A corruption that needs the previous keyframe, on a reader without sequences (KITTI), is
    refused before any data is read."""
    from hydra.utils import get_class

    target = str(cfg.data.reader.get("_target_", ""))
    try:
        reader_cls = get_class(target)
    except Exception:  # noqa: BLE001 - an unimportable reader fails later with its own error
        return
    if not has_sequences(reader_cls):
        raise ValueError(f"corruption={cfg.corruption.get('name')} needs the previous keyframe of every "
                         f"sample, but data={cfg.data.get('name')} ({reader_cls.__name__}) has no sequences "
                         f"(no previous_key); choose another corruption or a reader with sequences")


def _explicit_overrides() -> list[str]:
    """The keys given on the command line (and by a sweep) of the running Hydra job; [] outside Hydra."""
    try:
        from hydra.core.hydra_config import HydraConfig

        if not HydraConfig.initialized():
            return []
        task = HydraConfig.get().overrides.task
    except Exception:  # noqa: BLE001 - not under Hydra (tests call run() directly)
        return []
    return [str(o).split("=", 1)[0].lstrip("+~") for o in task]


def training_config(cfg: DictConfig, fusion: str, augment) -> dict:
    """What a checkpoint records about the config that trained it (see FROM_CHECKPOINT)."""
    aug = OmegaConf.to_container(augment, resolve=True) if isinstance(augment, DictConfig) else dict(augment)
    return {"fusion": fusion_node(cfg, fusion), "backbone": OmegaConf.to_container(cfg.backbone, resolve=True),
            "augment": aug, "seed": int(cfg.seed)}


def config_from_checkpoint(cfg: DictConfig, path: Path, explicit: list[str]) -> DictConfig:
    """mode=eval: the job's config with the fusion step, backbone, augment and seed the checkpoint was
    trained with; one given explicitly (``explicit``: override keys) that disagrees is refused.

    Checkpoints from before they recorded their training config give their fusion step only.
    """
    hp = load_checkpoint(path).get("hyper_parameters", {})
    trained = dict(hp.get("training_config") or {})
    trained.setdefault("fusion", fusion_node(cfg, str(hp.get("fusion") or hp["signature"]["fusion"])))
    cfg = copy.deepcopy(cfg)
    for key in FROM_CHECKPOINT:
        if key not in trained:
            continue
        mine = OmegaConf.to_container(cfg[key], resolve=True) if key != "seed" else cfg.seed
        theirs = trained[key]
        if key == "fusion":
            same = mine.get("name") == theirs.get("name")
        elif key == "augment":  # its label is what the reports show, not what trains
            same = _without(mine, "label") == _without(theirs, "label")
        else:
            same = mine == theirs
        given = any(k == key or k.startswith(f"{key}.") or (k == "method" and key in ("fusion", "augment"))
                    for k in explicit)
        if given and not same:
            def name(node):
                return node.get("name", "?") if isinstance(node, dict) else node

            how = " (same name, other settings)" if name(mine) == name(theirs) else ""
            raise ValueError(f"{key}={name(mine)} disagrees with the checkpoint {path}, which holds a model "
                             f"trained with {key}={name(theirs)}{how}; drop {key}= (mode=eval reads it "
                             f"from the checkpoint)")
        with open_dict(cfg):
            cfg[key] = theirs
    return cfg


def _without(node: dict, key: str) -> dict:
    return {k: v for k, v in node.items() if k != key}


def make_reader(cfg: DictConfig):
    """The data reader of ``cfg.data.reader``; its own refusal is raised as it is (one line naming
    what it refused), not inside Hydra's three-line ``Error in call to target`` wrapper."""
    from hydra.errors import InstantiationException

    try:
        return instantiate(cfg.data.reader)
    except InstantiationException as err:
        if isinstance(err.__cause__, Exception):
            raise err.__cause__ from None
        raise


def make_context(cfg: DictConfig, out_dir: Path) -> Context:
    reader = make_reader(cfg)
    keys = split_keys(reader, cfg.data.get("max_samples"))
    for split, k in keys.items():
        if not k:
            raise ValueError(f"data split {split!r} is empty (check data.splits.{split} / data.max_samples.{split})")
    grid = BEVGrid.from_config(cfg.data.bev_range, cfg.data.z_range, cfg.backbone.bev_cell)
    cache_root = Path(str(cfg.paths.cache_dir))
    samples = SampleCache(reader, cache_root / "data")
    needed = keys["val"] if cfg.get("mode") == "eval" else keys["train"] + keys["val"]
    if validate_corruption(cfg.corruption).needs_previous:  # built once, in parallel, with the rest
        needed = needed + [p for k in keys["val"] if (p := reader.previous_key(k)) is not None]
    models = ModelCache(cache_root / "models")
    if rank_zero_only.rank == 0:
        models.clean_leftovers()
    samples.prepare(needed, workers=int(cfg.data.get("num_workers", 0)), progress=show_progress(cfg))
    return Context(cfg=cfg, out_dir=out_dir, reader=reader, samples=samples, grid=grid,
                   classes=list(cfg.data.classes), train_keys=keys["train"], val_keys=keys["val"],
                   models=models)


def _reset_process_state(cfg: DictConfig) -> None:
    """Seeds and threads per job: joblib reuses worker processes between jobs."""
    # the frozen camera stream stays in eval mode on purpose (BN statistics must not move)
    warnings.filterwarnings("ignore", message=r"Found \d+ module\(s\) in eval mode")
    # torch's own deprecation inside Lightning's pytree helper: nothing for the user to do
    warnings.filterwarnings("ignore", message=r".*isinstance\(treespec, LeafSpec\)")
    threads = cfg.trainer.get("num_threads")
    if threads:
        torch.set_num_threads(int(threads))
    if cfg.trainer.get("compile"):
        use_compile_cache(str(cfg.trainer.compile_cache_dir))
    seed_from_config(cfg)


class _LightningNoise(logging.Filter):
    """Drops Lightning's advertisement for its cloud logger and repeats of its hardware lines
    (every model trained and every evaluation builds a Trainer)."""

    def __init__(self):
        super().__init__()
        self.seen: set[str] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        msg = record.getMessage()
        if "litlogger" in msg:
            return False
        if msg.split(":")[0] in ("GPU available", "TPU available", "HPU available"):
            if msg in self.seen:
                return False
            self.seen.add(msg)
        return True


def _quiet_lightning() -> None:
    """Each Lightning line once: its package logger prints with its own handler *and* propagates
    to the root logger that Hydra configured, so drop its handler when the root has one."""
    lightning = logging.getLogger("lightning")
    if logging.getLogger().handlers and lightning.propagate:
        for h in [h for h in lightning.handlers if isinstance(h, logging.StreamHandler)]:
            lightning.removeHandler(h)
    rank_zero = logging.getLogger("lightning.pytorch.utilities.rank_zero")
    if not any(isinstance(f, _LightningNoise) for f in rank_zero.filters):
        rank_zero.addFilter(_LightningNoise())


def seed_from_config(cfg: DictConfig) -> None:
    """Every random draw of a job and of each model it trains starts from ``cfg.seed`` alone, so a
    cached model is the same whichever models the process trained before it."""
    pl.seed_everything(int(cfg.seed), workers=True, verbose=False)


# --------------------------------------------------------------------------------------------
# training


def obtain_model(ctx: Context, fusion: str, augment) -> Path:
    """The cache entry of the model for this training config, training it (once) if missing."""
    key = model_key(ctx.cfg, fusion, augment)
    rank = rank_zero_only.rank  # Lightning's, from the launcher's environment before the Trainer sets it
    scratch = ctx.out_dir / f".rank{rank}" / key if rank else None
    return ctx.models.get_or_train(key, lambda tmp: train_model(ctx, fusion, augment, tmp, key), scratch)


def training_plan(ctx: Context, fusion: str, augment) -> list[tuple[str, int]]:
    """(cache key, epochs it will run) of each model this job trains, in order: none for a model
    the cache holds; a pretrained fusion model's missing streams first; an augmented model that
    resumes its clean model's checkpoint runs its last epoch only."""
    key = model_key(ctx.cfg, fusion, augment)
    if ctx.models.has(key):
        return []
    s = ctx.cfg.schedule
    plan = []
    if fusion not in STREAMS and s.pretrain:
        for name in STREAMS:
            plan += [step for step in training_plan(ctx, name, _no_augment()) if step not in plan]
    epochs = model_epochs(s, fusion)
    noise = build_augment(augment)
    if not noise.is_identity and noise.epochs == 1:
        clean = model_key(ctx.cfg, fusion, _no_augment())
        if (ctx.models.entry(clean) / BEFORE_FINAL).is_file() and ctx.models.has(clean):
            epochs = 1
    return [*plan, (key, epochs)]


def say_plan(ctx: Context, fusion: str, augment) -> None:
    """Say up front what the job will train (the longest part of a first run)."""
    plan = training_plan(ctx, fusion, augment)
    if not plan:
        log.info("the model is cached (%s): no training, evaluation only", model_key(ctx.cfg, fusion, augment))
        return
    log.info("this job trains %d model%s before it evaluates: %s (%d epochs in all)", len(plan),
             "s" if len(plan) > 1 else "", ", ".join(f"{k} for {e} epoch{'s' if e > 1 else ''}" for k, e in plan),
             sum(e for _, e in plan))


def _no_augment() -> dict:
    return {"name": "none"}


def load_checkpoint(path: Path) -> dict:
    """A fusionlab checkpoint, loaded with ``weights_only=True`` (only primitives and tensors).

    Anything else is refused in one line naming the file; the safe loader is never turned off.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        with warnings.catch_warnings():  # torch's notes on the pickle protocol of a refused file
            warnings.simplefilter("ignore")
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise ValueError(f"{path} is not a fusionlab checkpoint: the safe loader (tensors and plain "
                         f"values only) refuses its contents") from None
    except Exception as err:  # noqa: BLE001 - truncated, empty, not a zip: one line naming the file
        raise ValueError(f"{path} is not a fusionlab checkpoint: it cannot be read "
                         f"({type(err).__name__}; truncated, empty or another format)") from None
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt \
            or "signature" not in (ckpt.get("hyper_parameters") or {}):
        raise ValueError(f"{path} is not a fusionlab checkpoint: no state_dict and model signature")
    return ckpt


def _interrupted_run(out: Path, key: str) -> dict | None:
    """The last-epoch checkpoint an interrupted training of ``key`` left in its work folder, when it
    loads and records that very key (else it is removed and the training starts afresh)."""
    last = out / LAST
    for stray in out.glob(f".{LAST}.*.tmp"):  # a checkpoint being written when it was killed
        stray.unlink(missing_ok=True)
    if not last.is_file():
        return None
    try:
        ckpt = load_checkpoint(last)
    except ValueError as err:
        log.warning("model cache: %s; training %s from the start", err, key)
        last.unlink(missing_ok=True)
        return None
    recorded = checkpoint_key(ckpt)
    if recorded != key or not isinstance(ckpt.get("epoch"), int):
        log.warning("model cache: %s holds a training of cache key %s, not %s; training from the start",
                    last, recorded, key)
        last.unlink(missing_ok=True)
        return None
    return ckpt


def detector_state(ckpt: dict) -> dict:
    return {k[len("detector."):]: v for k, v in ckpt["state_dict"].items() if k.startswith("detector.")}


def _module(ctx: Context, detector, fusion: str, epochs: int, key: str, augment) -> DetectorModule:
    """The module with what its checkpoint records: the cache key, the signature, the training config."""
    return build_module(ctx, detector, epochs, {
        "fusion": fusion, "cache_key": key, "signature": detector.signature(), "choices": choices_of(ctx.cfg),
        "training_config": training_config(ctx.cfg, fusion, augment)}, noise=build_augment(augment))


def train_model(ctx: Context, fusion: str, augment, out: Path, key: str, extra_callbacks=()) -> None:
    """Train one model into ``out`` (a temporary cache entry) following docs/recipe.md §3.

    ``extra_callbacks``: Lightning callbacks added to the fit (benchmarks/bench_fit.py times the loop).
    """
    from lightning.pytorch.loggers import TensorBoardLogger

    s = ctx.cfg.schedule
    epochs = model_epochs(s, fusion)
    streams, stream_shas = None, (None if fusion in STREAMS else {})  # {}: trained without streams
    if fusion not in STREAMS and s.pretrain:  # may train them first, nested
        entries = {name: obtain_model(ctx, name, _no_augment()) for name in STREAMS}
        streams = [detector_state(load_checkpoint(entry / MODEL)) for entry in entries.values()]
        stream_shas = {name: published_sha(entry) for name, entry in entries.items()}
    seed_from_config(ctx.cfg)
    detector = new_detector(ctx, fusion)
    loaded = {}
    if streams is not None:
        loaded = detector.load_streams(*streams)
        if s.freeze_camera:
            detector.freeze_camera()
    t0 = time.perf_counter()  # after any nested stream training, which is timed on its own
    resume = None
    callbacks: list = [SaveBeforeFinalEpoch(out / BEFORE_FINAL), *extra_callbacks]
    noise = build_augment(augment)
    augmentation = global_augmentation(ctx.cfg)
    dm = build_datamodule(ctx, train_noise=None if noise.is_identity else noise,
                     augmentation=augmentation if augmentation.enabled else None, training=True)
    if not noise.is_identity:
        clean_key = model_key(ctx.cfg, fusion, _no_augment())
        clean = ctx.models.entry(clean_key) / BEFORE_FINAL
        if noise.epochs == 1 and clean.is_file() and ctx.models.has(clean_key):
            resume = clean  # the authors' procedure: clean model after epoch E-1, train epoch E only
            stream_shas = ctx.models.streams_of(ctx.cfg, clean.parent)  # what the clean model loaded
    start = epochs - 1 if resume else 0  # set on the samples now: a resumed fit iterates before its hooks
    interrupted = _interrupted_run(out, key)
    if interrupted is not None:
        start = int(interrupted["epoch"]) + 1
        if KeepLastEpoch.GENERATOR in interrupted:
            dm.resume_shuffling(interrupted[KeepLastEpoch.GENERATOR])
    callbacks.append(KeepLastEpoch(out / LAST, dm))
    if not show_progress(ctx.cfg):  # no bar: one line per epoch instead of silence
        callbacks.append(EpochLog(key))
    if augmentation.enabled:
        callbacks.append(AugmentationEpoch(dm, start))
    if not noise.is_identity:
        callbacks.append(LastEpochNoise(dm, noise.epochs, start, epochs))
    module = _module(ctx, detector, fusion, epochs, key, augment)
    logger = TensorBoardLogger(save_dir=str(ctx.out_dir / "tb"), name=f"train_{key}", version="",
                               default_hp_metric=False)
    trainer = build_trainer(ctx, epochs, logger, callbacks, validate_each_epoch=True)
    fit_from = out / LAST if interrupted is not None else resume
    log.info("training %s for %d epochs%s", key, epochs,
             f" (resuming the interrupted training after epoch {start} of {epochs})" if interrupted is not None
             else f" (resuming {resume})" if resume else "")
    compiling = compile_seconds()
    trainer.fit(module, datamodule=dm, ckpt_path=str(fit_from) if fit_from else None, weights_only=True)
    compiling = compile_seconds() - compiling
    trainer.save_checkpoint(out / MODEL, weights_only=False)  # a collective (barrier) that writes on rank 0 only
    if not trainer.is_global_zero:  # so this rank keeps its own (identical) weights for evaluation
        torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams)}, out / MODEL)
    seconds = time.perf_counter() - t0
    write_json(out / INFO, {"key": key, "fusion": fusion, "epochs": epochs, "resumed_from": str(resume or ""),
                            "loaded_streams": loaded, "streams": stream_shas, "train_s": seconds, "val_metrics": module.val_metrics,
                            "precision": str(ctx.cfg.trainer.precision), "compile": module.compiled,
                            "compile_s": compiling, "threads": torch.get_num_threads(),
                            "payload": training_payload(ctx.cfg, fusion, augment), "git_commit": git_commit()})
    ctx.trained.append(key)
    ctx.train_s += seconds


# --------------------------------------------------------------------------------------------
# evaluation


def _derives(cfg: DictConfig) -> bool:
    """Whether cells may be derived from their clean cell: with sharing on (``sweep.share_eval_mb``
    > 0) and one process evaluating (every rank must take the same path)."""
    return (share_budget(OmegaConf.select(cfg, "sweep.share_eval_mb", default=0)) > 0
            and str(cfg.trainer.get("devices", 1)) == "1" and int(cfg.trainer.get("num_nodes", 1)) == 1)


def evaluate_or_derive(ctx: Context, ckpt_path: Path, record: JobRecord, lineage: dict):
    """``evaluate``, or the clean cell's result where the corruption reaches no sensor the model
    reads (``train.shared_eval.derive``); returns ``evaluate``'s four and ``derived_from``."""
    cfg = ctx.cfg
    if _derives(cfg):
        corruption = build_corruption(cfg.corruption).with_frames(ctx.samples)
        try:
            derived = derive(ctx.out_dir, record.config, lineage["model"], record.git_commit,
                             corruption, model_reads(fusion_node(cfg, str(cfg.fusion.name))),
                             ctx.samples, ctx.val_keys, Path(str(cfg.paths.cache_dir)) / EVAL_INDEX)
        except OSError as err:  # the source went while it was read: evaluate instead
            log.warning("could not derive the cell from its clean cell (%s): evaluating it", err)
            derived = None
        if derived is not None:
            return derived
    return (*evaluate(ctx, ckpt_path), None)


@rank_zero_only
def _remember_clean(cfg: DictConfig, record: JobRecord, out_dir: Path) -> None:
    """A clean evaluation's record, for the cells that can be derived from it."""
    if _derives(cfg):
        try:
            CLEAN_EVALS.remember(record, out_dir, Path(str(cfg.paths.cache_dir)) / EVAL_INDEX)
        except OSError as err:  # a read-only or full cache: later cells are evaluated, not derived
            log.warning("the clean record could not be noted in the cache's index (%s)", err)


def evaluate(ctx: Context, ckpt_path: Path) -> tuple[dict, dict, int, dict | None]:
    """Evaluate a checkpoint on the val split under ``cfg.corruption``; logs to the job's tb/ and
    saves the val boxes beside metrics.json (the record's ``predictions``; None on other ranks)."""
    from lightning.pytorch.loggers import TensorBoardLogger

    from .train.images import log_eval_images

    ckpt = load_checkpoint(ckpt_path)
    hp = ckpt["hyper_parameters"]
    fusion = str(ctx.cfg.fusion.name)

    def build():
        detector = new_detector(ctx, fusion)
        detector.check_compatible(hp["signature"])
        detector.load_state_dict(detector_state(ckpt))
        return detector

    # a sweep's later cells of this checkpoint reuse the model and its streams' clean outputs, when
    # built and run alike (precision, memory format and threads are in cfg.trainer)
    spec = {k: OmegaConf.to_container(ctx.cfg[k], resolve=True) for k in ("backbone", "trainer")}
    spec.update(fusion=fusion_node(ctx.cfg, fusion), classes=ctx.classes,
                grid=[list(ctx.cfg.data.bev_range), list(ctx.cfg.data.z_range)])
    budget = share_budget(OmegaConf.select(ctx.cfg, "sweep.share_eval_mb", default=0))
    detector = SHARED_EVAL.detector_for(Path(ckpt_path), spec, build, budget)
    corruption = build_corruption(ctx.cfg.corruption).with_frames(ctx.samples)
    dm = build_datamodule(ctx, corruption=corruption)
    module = _module(ctx, detector, fusion, 1, str(hp.get("cache_key", "")), ctx.cfg.augment)
    logger = TensorBoardLogger(save_dir=str(ctx.out_dir), name="tb", version="", default_hp_metric=False)
    trainer = build_trainer(ctx, 1, logger, [], validate_each_epoch=True)
    with SHARED_EVAL.memoized(detector, admit=corruption.is_identity, changed=reached(corruption)):
        trainer.validate(module, datamodule=dm, verbose=False)
    store = SHARED_EVAL.store
    if corruption.is_identity and store is not None and store.shortfall_mb():
        log.info("sweep.share_eval_mb=%d kept the stream outputs of part of the val samples only: about "
                 "%d MB would keep them all for the model's other cells", store.max_bytes // 2**20,
                 (store.bytes + store.refused_bytes) // 2**20 + 1)
    metrics = module.val_metrics
    applied = summarize_applied(module.applied)
    saved = None
    if trainer.is_global_zero:
        gt, pred = module.val_boxes
        ev = module.evaluator
        saved = save_predictions(ctx.out_dir, ev.box_gt(gt), pred, ev.config.to_dict(), ev.box_mAP_key)
        hparams = {**choices_of(ctx.cfg), "corruption": str(ctx.cfg.corruption.name)}
        logger.log_hyperparams(hparams, {"hp/mAP": metrics["mAP"], "hp/NDS": metrics["NDS"]})
        log_eval_images(logger.experiment, module.detector, dm, ctx.grid)
        logger.experiment.flush()
    return metrics, applied, len(ctx.val_keys), saved


# --------------------------------------------------------------------------------------------
# files


def _finished(out_dir: Path, record: JobRecord) -> JobRecord | None:
    """The previous result of this very job (same resolved config), so a rerun sweep skips it."""
    try:
        previous = JobRecord.read(out_dir)
    except RecordError:
        return None

    def job(config) -> dict:  # sweep.* says how the sweep ends, not what the job computes
        return {k: v for k, v in (config or {}).items() if k != "sweep"}

    same = job(previous.config) == job(json.loads(json.dumps(strict_json(record.config), default=json_default)))
    if not (previous.status == "ok" and same):
        return None
    problem = previous.boxes_problem(out_dir)
    if problem is not None:  # its boxes are not the ones it scored: evaluated again
        log.warning("%s; evaluating the job again", problem)
        return None
    return previous
