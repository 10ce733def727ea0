"""The job record (``metrics.json``): written by ``experiment``, read by ``analysis``.

One schema for both sides, so a field the reports read is one a job writes. The file is strict
JSON (NaN and infinities as ``null``) and written atomically.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .eval.io import load_boxes, save_boxes
from .utils import write_json

STATUSES = ("running", "ok", "failed", "interrupted")
"""``running`` is written first and replaced; a record still saying it was killed."""

TIMING_KEYS = ("train_s", "eval_s", "total_s", "started_at", "finished_at")
"""Seconds, then UNIX times of the job's start and end (they survive a git checkout; mtimes do not)."""

FILENAME = "metrics.json"
PREDICTIONS, GROUND_TRUTH = "predictions.json.gz", "gt.json.gz"
"""Beside metrics.json: the val boxes in ``fusionlab.eval.io``'s format, so a job re-scores without
its model (``python -m fusionlab.eval --gt JOB/gt.json.gz --pred JOB/predictions.json.gz``)."""


class RecordError(ValueError):
    """A metrics.json that is not a job record (unreadable, not an object, a field of the wrong type)."""


class RecordNotWritten(OSError):
    """metrics.json could not be written (a full or read-only disk): said in one line, naming it."""


class BoxesMismatch(RecordError):
    """Saved boxes that are not the ones their record scored (swapped, or rewritten by a later run
    of the job folder that did not finish): never scored or bootstrapped as that record's."""


@dataclass
class JobRecord:
    """What one job leaves behind; optional fields are None until the job gets that far."""

    status: str
    choices: dict
    """Option names of the config groups (data, backbone, fusion, corruption, augment, ...) and the seed."""
    git_commit: str
    config: dict
    """The resolved config: the reports read each group's labels from it."""
    metrics: dict | None = None
    """Evaluator output: mAP, NDS, mTP errors, per_class {cls: {AP, ...}}, errors, by_range
    {band: {min, max, mAP, per_class {cls: AP}, num_gt, num_pred}} (AP per ego-distance band), ..."""
    applied: dict | None = None
    """The corruption actually applied (``corrupt.summarize_applied``)."""
    num_val_samples: int | None = None
    checkpoint: str | None = None
    trained: list | None = None
    """Cache keys of the models this job trained itself."""
    timing: dict | None = None
    """``TIMING_KEYS``."""
    machine: dict | None = None
    """Where the job ran (``this_machine``)."""
    lineage: dict | None = None
    """The weights evaluated (``ModelCache.lineage``): the model's SHA-256 and {stream: SHA-256}
    of the streams it was trained from, so a pairing by seed can check the streams agree."""
    predictions: dict | None = None
    """The saved boxes (``save_predictions``): file names, bytes, their SHA-256 (``sha256``: the boxes
    these metrics are of), the metric config that re-scores them (``metric``) and the metrics key
    that reproduces (``mAP_key``)."""
    derived_from: dict | None = None
    """For a cell whose corruption reaches no sensor its model reads: the clean record whose
    metrics and saved boxes it carries instead of an evaluation (``record``: its directory,
    relative to this one's; ``corruption``: its corruption), see ``train.shared_eval``."""
    error: str | None = None
    traceback: str | None = None

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise RecordError(f"status must be one of {', '.join(STATUSES)}, got {self.status!r}")
        for f in dataclasses.fields(self):
            value, kind = getattr(self, f.name), _KINDS[f.name]
            if value is not None and not (isinstance(value, kind) and not isinstance(value, bool)):
                raise RecordError(f"field {f.name!r} must be {kind.__name__}, got {type(value).__name__}")

    def to_json(self) -> dict:
        """The record as written: fields a job did not reach are left out."""
        return {f.name: v for f in dataclasses.fields(self) if (v := getattr(self, f.name)) is not None}

    def write(self, job_dir: Path) -> Path:
        """Write ``job_dir/metrics.json`` atomically; RecordNotWritten (one line naming it) when the
        disk refuses, leaving no temporary file."""
        path = Path(job_dir) / FILENAME
        try:
            write_json(path, self.to_json())
        except OSError as err:
            raise RecordNotWritten(f"the job record could not be written to {path}: "
                                   f"{err.strerror or err}") from None
        return path

    @classmethod
    def from_json(cls, doc: Any) -> JobRecord:
        """A record from a parsed metrics.json; keys outside the schema are ignored."""
        if not isinstance(doc, dict):
            raise RecordError("top level is not an object")
        names = {f.name for f in dataclasses.fields(cls)}
        missing = [k for k in ("status", "choices", "git_commit", "config") if k not in doc]
        if missing:
            raise RecordError(f"no {', '.join(missing)}")
        return cls(**{k: v for k, v in doc.items() if k in names})

    @classmethod
    def read(cls, job_dir: Path) -> JobRecord:
        """``job_dir/metrics.json``; RecordError says why it is not a record."""
        path = Path(job_dir) / FILENAME
        try:
            doc = json.loads(path.read_text())
        except OSError as exc:
            raise RecordError(f"{path}: cannot be read ({exc.strerror or exc})") from None
        except ValueError as exc:
            raise RecordError(f"{path} is not valid JSON (truncated or damaged: {exc})") from None
        try:
            return cls.from_json(doc)
        except RecordError as exc:
            raise RecordError(f"{path}: {exc}") from None

    def boxes(self, job_dir: Path) -> tuple[dict, dict] | None:
        """The saved (gt, pred) of this job, None when it saved none (records from before);
        BoxesMismatch when a file is not the one this record scored."""
        if self.missing_boxes(job_dir) is not None:
            return None
        problem = self.boxes_problem(job_dir)
        if problem is not None:
            raise BoxesMismatch(problem)
        saved = self.predictions
        return load_boxes(Path(job_dir) / saved["gt"]), load_boxes(Path(job_dir) / saved["pred"])

    def missing_boxes(self, job_dir: Path) -> str | None:
        """Which saved box file is absent (None when both are there): the one to name."""
        saved = self.predictions or {}
        if not saved:
            return f"{PREDICTIONS} (its record lists none)"
        for k in ("gt", "pred"):
            path = Path(job_dir) / str(saved.get(k, ""))
            if not path.is_file():
                return str(path)
        return None

    def boxes_problem(self, job_dir: Path) -> str | None:
        """Why the saved boxes beside this record are not the ones it scored (None when they are,
        or when the record is from before it recorded their SHA-256)."""
        saved = self.predictions or {}
        sums = saved.get("sha256")
        if not isinstance(sums, dict):
            return None
        record = Path(job_dir) / FILENAME
        for k in ("gt", "pred"):
            path = Path(job_dir) / str(saved.get(k, ""))
            if path.is_file() and file_sha256(path) != sums.get(k):
                return (f"{path} is not the file {record} scored (its SHA-256 differs from the one "
                        f"recorded): swapped, or rewritten by a later run that did not finish; rerun the job")
        return None

    def metric_values(self) -> dict[str, Any]:
        """The evaluator's scalar metrics (per_class and other nested results left out)."""
        return {k: v for k, v in (self.metrics or {}).items() if not isinstance(v, (dict, list))}

    def class_ap(self) -> dict[str, Any]:
        """Per-class AP (``per_class.<cls>.AP``)."""
        per_class = (self.metrics or {}).get("per_class") or {}
        return {c: v["AP"] for c, v in per_class.items() if isinstance(v, dict) and "AP" in v}

    def range_ap(self) -> dict[str, Any]:
        """mAP per ego-distance band (``by_range.<band>.mAP``); {} for records written before it."""
        bands = (self.metrics or {}).get("by_range") or {}
        return {b: v.get("mAP") for b, v in bands.items() if isinstance(v, dict)}


_KINDS = {"status": str, "choices": dict, "git_commit": str, "config": dict, "metrics": dict,
          "applied": dict, "num_val_samples": int, "checkpoint": str, "trained": list,
          "timing": dict, "machine": dict, "lineage": dict, "predictions": dict, "derived_from": dict, "error": str,
          "traceback": str}


def save_predictions(job_dir: Path, gt: dict, pred: dict, metric: dict, mAP_key: str = "mAP") -> dict:
    """Write the val boxes beside metrics.json (gzip JSON); returns the record's ``predictions``."""
    job_dir = Path(job_dir)
    save_boxes(job_dir / GROUND_TRUTH, gt)
    save_boxes(job_dir / PREDICTIONS, pred)
    size = sum((job_dir / name).stat().st_size for name in (GROUND_TRUTH, PREDICTIONS))
    sums = {"gt": file_sha256(job_dir / GROUND_TRUTH), "pred": file_sha256(job_dir / PREDICTIONS)}
    return {"gt": GROUND_TRUTH, "pred": PREDICTIONS, "bytes": size, "metric": metric, "mAP_key": mAP_key,
            "sha256": sums}


def file_sha256(path: Path) -> str:
    """SHA-256 of a file, read in chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def this_machine() -> dict[str, Any]:
    """The running process's machine: platform, CPUs, Python, torch, threads and SIMD level."""
    info: dict[str, Any] = {
        "platform": platform.platform(), "cpu": _cpu_model(), "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "(unset)"),
    }
    try:
        import torch

        info["torch"] = torch.__version__
        info["torch_threads"] = torch.get_num_threads()
        # The SIMD level torch dispatches to (AVX2, AVX512): kernels differ by level, so the same
        # seed, threads and precision train a different model on another level.
        info["cpu_capability"] = torch.backends.cpu.get_cpu_capability()
    except ImportError:
        info["torch"] = "not installed"
    return info
