"""Saved predictions in, metrics out: re-score a job without its model (another preset, other class
ranges) and the evaluation noise of a cell, a bootstrap over its val samples.

A job's boxes are ``gt.json.gz`` and ``predictions.json.gz`` beside its metrics.json
(``fusionlab.records``). Each job's bootstrap draws are cached in ``bootstrap.json`` beside them, so
a document regenerates in seconds once they are computed. The cache also stands in for the boxes:
committed records keep metrics.json and bootstrap.json (~20 KB) but not the boxes (~15 MB), and
their cells still get an interval, from draws made on the same val samples with the same seed.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..eval.nuscenes import DetectionConfig, evaluate, get_config, weighted_mAP, with_ranges
from ..records import BoxesMismatch, JobRecord, RecordError
from ..train.cache import config_hash
from ..utils import write_json
from .stats import CONFIDENCE, Bootstrap, bootstrap_draws, bootstrap_interval

log = logging.getLogger("fusionlab")

RESAMPLES = 1000
BOOTSTRAP_SEED = 0
CACHE = "bootstrap.json"
CACHE_VERSION = 3
"""Part of a cached draw's key. 3: entries carry what identifies them without the boxes (mAP,
val-sample keys digest, metric digest). 2: weighted_mAP (copies of a drawn sample adjacent);
version 1 re-scored each resample in pick order, which differs only where equal scores mix a
true and a false positive, so its entries are recomputed rather than trusted."""


@dataclass
class SavedJob:
    """One job's saved boxes and the metric config that reproduces its metrics.json."""

    job_dir: Path
    record: JobRecord
    gt: dict
    pred: dict

    @property
    def config(self) -> DetectionConfig:
        return DetectionConfig.from_dict(self.record.predictions["metric"])

    @property
    def mAP_key(self) -> str:
        """The metrics.json key that re-scoring reproduces (``mAP_center`` for KITTI jobs)."""
        return str(self.record.predictions.get("mAP_key", "mAP"))


def load_job(job_dir: str | Path) -> SavedJob:
    """A job's record and saved boxes; ValueError when it saved none."""
    job_dir = Path(job_dir)
    record = JobRecord.read(job_dir)
    missing = record.missing_boxes(job_dir)
    if missing is not None:
        raise ValueError(f"{job_dir}: no saved predictions: {missing} is missing; the job ran before "
                         "jobs saved them, or did not finish")
    return SavedJob(job_dir, record, *record.boxes(job_dir))


def metric_config(job_dir: str | Path, preset: str | None = None,
                  ranges: Sequence[str] = ()) -> DetectionConfig:
    """The job's own metric config, or ``preset``, with the class ranges ``CLASS=METRES`` replaced."""
    base = get_config(preset) if preset else DetectionConfig.from_dict(
        (JobRecord.read(Path(job_dir)).predictions or {}).get("metric") or {"class_range": {}})
    return with_ranges(base, ranges)


def rescore(job_dir: str | Path, preset: str | None = None, ranges: Sequence[str] = ()) -> dict:
    """The metrics of a job's saved boxes (see ``metric_config``); the job's own config reproduces
    its metrics.json."""
    from ..train.evaluation import NuScenesStyleEvaluator

    job = load_job(job_dir)
    config = metric_config(job_dir, preset, ranges)
    return NuScenesStyleEvaluator(config, list(config.classes))(job.gt, job.pred)


def mAP_score(config: DetectionConfig):
    """score(gt, pred) -> mAP (a fraction) by ``config``: what the bootstrap resamples."""
    def score(gt, pred) -> float:
        return float(evaluate(gt, pred, config, truncate=True)["mAP"])
    return score


def mAP_draws(config: DetectionConfig):
    """score(gt, pred, weights) -> mAP (fractions) of every weighting (``stats.WeightedScore``)."""
    def score(gt, pred, weights) -> np.ndarray:
        return weighted_mAP(gt, pred, weights, config, truncate=True)
    return score


def _read_cache(job_dir: Path) -> dict:
    try:
        cache = json.loads((job_dir / CACHE).read_text())
    except (OSError, ValueError):
        return {}
    return cache if isinstance(cache, dict) else {}


class BadDraws(ValueError):
    """A cached entry that cannot be draws of an mAP (not numbers, or outside [0, 1])."""


def draws_problem(entry: dict, resamples: int) -> str | None:
    """Why a cached entry's draws cannot be an mAP's (None when they can): ``resamples`` finite
    fractions in [0, 1], and a sample count and keys digest to pair them by."""
    draws = entry.get("draws")
    if not isinstance(draws, list) or len(draws) != resamples:
        return f"not {resamples} draws"
    for d in draws:
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not 0.0 <= d <= 1.0:
            return f"a draw of {d!r}, not an mAP fraction in [0, 1]"
    samples = entry.get("samples")
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1 \
            or not isinstance(entry.get("keys"), str):
        return "no val-sample count and keys digest"
    return None


def job_draws(job: SavedJob, resamples: int = RESAMPLES, seed: int = BOOTSTRAP_SEED,
              config: DetectionConfig | None = None) -> np.ndarray:
    """The job's mAP (by ``config``, default its own) on each bootstrap draw, from its cache file
    when computed before."""
    config = config or job.config
    keys = sorted(job.gt)
    blob = (job.job_dir / str(job.record.predictions["pred"])).read_bytes()
    pred_sha = hashlib.sha256(blob).hexdigest()
    ident = config_hash({"version": CACHE_VERSION, "resamples": resamples, "seed": seed,
                     "metric": config.to_dict(), "pred": pred_sha, "keys": keys})
    cache = _read_cache(job.job_dir)
    entry = cache.get(ident)
    if isinstance(entry, dict):
        problem = draws_problem(entry, resamples)
        if problem is None:
            return np.asarray(entry["draws"], dtype=np.float64)
        log.warning("%s: a cached entry has %s; computing its draws again", job.job_dir / CACHE, problem)
    draws = bootstrap_draws(job.gt, job.pred, mAP_draws(config), resamples, seed)
    entry = {"draws": [round(float(d), 7) for d in draws], "resamples": resamples, "seed": seed,
             "metric": config_hash(config.to_dict()), "keys": config_hash(keys), "samples": len(keys),
             "mAP": job.record.metrics.get("mAP") if config == job.config else None, "pred": pred_sha}
    try:
        write_json(job.job_dir / CACHE, {**cache, ident: entry})
    except OSError:
        pass  # a read-only sweep: computed again next time
    return np.asarray(entry["draws"], dtype=np.float64)


def cached_draws(job_dir: str | Path, resamples: int = RESAMPLES,
                 seed: int = BOOTSTRAP_SEED) -> dict | None:
    """A job's cached draws by its own metric, found without its boxes: the entry whose
    resamples, seed, metric digest and mAP match the record (None when there is none)."""
    job_dir = Path(job_dir)
    try:
        record = JobRecord.read(job_dir)
    except RecordError:  # an unreadable record has no usable draws
        return None
    metric = (record.predictions or {}).get("metric")
    mAP = (record.metrics or {}).get("mAP")
    if metric is None or mAP is None:
        return None
    pred = ((record.predictions or {}).get("sha256") or {}).get("pred")
    for entry in _read_cache(job_dir).values():
        if (isinstance(entry, dict) and entry.get("resamples") == resamples
                and entry.get("seed") == seed and entry.get("metric") == config_hash(metric)
                and entry.get("mAP") == mAP and (pred is None or entry.get("pred", pred) == pred)):
            problem = draws_problem(entry, resamples)
            if problem is not None:  # without the boxes they cannot be computed again
                raise BadDraws(f"{job_dir / CACHE}: the cached draws of this job have {problem}; "
                               f"delete the file, or restore the job's boxes to compute them again")
            return {**entry, "value": float(mAP)}
    return None


def cell_bootstrap(job_dirs: Sequence[str | Path], resamples: int = RESAMPLES,
                   seed: int = BOOTSTRAP_SEED, confidence: float = CONFIDENCE,
                   config: DetectionConfig | None = None) -> Bootstrap | str:
    """The bootstrap interval of a cell's mean mAP (points) over its jobs (one per seed), the same
    val-sample draws for every job, by the jobs' own metric or ``config``; a string saying why
    when it is unavailable."""
    if not job_dirs:
        return "no finished job"
    jobs: list[SavedJob] = []
    cached: list[dict] = []
    for d in job_dirs:
        try:
            jobs.append(load_job(d))
        except BoxesMismatch as err:  # never the record's draws, cached or not
            return str(err)
        except ValueError:
            try:
                entry = cached_draws(d, resamples, seed) if config is None else None
            except BadDraws as err:
                return str(err)
            if entry is None:
                return "no saved predictions"
            cached.append(entry)
    if config is None and any(j.mAP_key != "mAP" for j in jobs):
        return "KITTI AP is not re-scorable from the saved LiDAR-frame boxes"
    keys = {config_hash(sorted(j.gt)) for j in jobs} | {e["keys"] for e in cached}
    if len(keys) > 1:
        return "its jobs were evaluated on different val samples"
    samples = len(jobs[0].gt) if jobs else int(cached[0]["samples"])
    values = [100.0 * (float(j.record.metrics["mAP"]) if config is None else mAP_score(config)(j.gt, j.pred))
              for j in jobs] + [100.0 * e["value"] for e in cached]
    draws = [100.0 * job_draws(j, resamples, seed, config) for j in jobs] + [
        100.0 * np.asarray(e["draws"], dtype=np.float64) for e in cached]
    return bootstrap_interval(values, draws, samples, confidence)


def grid_noise(rows: Sequence[dict[str, Any]], resamples: int = RESAMPLES,
               seed: int = BOOTSTRAP_SEED) -> dict[tuple[Any, str], Bootstrap | str]:
    """(method, corruption) -> the cell's bootstrap (or why not), from sweep rows (first finished
    job per seed, as the tables count them)."""
    cells: dict[tuple[Any, str], dict[Any, str]] = {}
    for r in rows:
        if r["status"] == "ok":
            cells.setdefault((r["method"], str(r.get("corruption"))), {}).setdefault(
                r.get("seed"), r["job_dir"])
    return {cell: cell_bootstrap(list(seeds.values()), resamples, seed) for cell, seeds in cells.items()}
