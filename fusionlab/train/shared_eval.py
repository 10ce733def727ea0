"""What the evaluation jobs of one process share: the loaded detector, and its sensor streams'
outputs on inputs seen before.

Hydra's basic launcher runs a sweep's jobs one after another in one process, and the corruption
suite evaluates each model on 40 cells in a row. Loading the model is cheap; the forward pass is
most of a cell's time (docs/guide.md, "Evaluation time per job"), and about half the cells leave one
sensor's input untouched: a LiDAR family leaves the images and calibration as they were, a camera
family the points, and the three clean cells both. So the camera and LiDAR streams' outputs of
the clean inputs are kept, keyed by a digest of the exact input bytes, and returned again for
bit-identical inputs. A changed input (any byte) misses and runs the stream, so results cannot
differ from an unshared evaluation; only the time does.

Memory is bounded by ``sweep.share_eval_mb``: one model at a time (a job for another checkpoint
drops the previous model and its outputs), outputs admitted only by a clean job (identity
corruption, so corrupted inputs never crowd out the reusable ones) and only while the total
stays under the budget; 0 turns sharing off (a fresh model per job, nothing kept, nothing
derived).

Below a stream, a part that reads fewer sensors is kept too (``parts`` of a stream, such as the
camera's image features, which do not read the calibration): under misalignment a fusion model
then runs only the camera's view transform, its fusion step and head per sample.

And a whole cell is derived instead of evaluated when its corruption reaches no sensor the model
reads (lidar_only under a camera or calibration family, camera_only under a LiDAR one, a clean
cell again): the model sees bit-identical inputs, so the clean cell's metrics and saved boxes
are its own. Its record says so (``derived_from``: the source record, relative to its own
directory); the source must be a clean evaluation of the same checkpoint and config at the same
commit (found in this process, or for a commit without local changes in the cache's ``evals/``
index), and the corrupted inputs are checked equal to the clean ones sample by sample (what the
corruption recorded, ``applied``, is the job's own). No valid source: the cell is evaluated.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
from collections import Counter
from collections.abc import Callable, Iterable
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch

from ..corrupt import summarize_applied, validate_corruption
from ..corrupt.family import SENSORS
from ..records import JobRecord, RecordError, file_sha256
from ..utils import json_default, strict_json, write_json
from .cache import config_hash, file_sum

log = logging.getLogger("fusionlab")

MB = 1 << 20


def share_budget(value) -> int:
    """``sweep.share_eval_mb`` in bytes; one line naming the key for anything but an integer >= 0."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f"sweep.share_eval_mb must be an integer >= 0 (MB kept between a sweep's "
                         f"evaluations; 0 = off), got {value!r}")
    return value * MB


def _digest(args) -> tuple:
    """Shapes, dtypes, strides and a SHA-256 of every tensor argument's bytes (SHA-256: about
    twice BLAKE2's speed where the CPU has SHA instructions); other arguments as they are."""
    h = hashlib.sha256()
    meta = []
    for a in args:
        if isinstance(a, torch.Tensor):
            t = a.detach().cpu().contiguous()
            meta.append((tuple(a.shape), str(a.dtype), a.stride(), str(a.device)))
            if t.numel():
                h.update(t.view(torch.uint8).numpy())
        else:
            meta.append(("value", repr(a)))
    return tuple(meta), h.hexdigest()


_WORDS = {2: torch.int16, 4: torch.int32, 8: torch.int64}


class _Sparse:
    """A stored output as its nonzero words and a bitmask of where they lie, for outputs that are
    mostly zeros (ReLU maps, about half zeros): exact, since the words are compared and copied as
    bits (-0.0 and NaN payloads kept), and the memory layout (contiguous or channels-last) is
    rebuilt as it was."""

    def __init__(self, flat: torch.Tensor, mask: torch.Tensor, shape, channels_last: bool):
        self.numel, self.shape, self.channels_last = flat.numel(), tuple(shape), channels_last
        self.dtype = flat.dtype
        self.values = flat.masked_select(mask)
        self.mask = torch.from_numpy(np.packbits(mask.numpy()))
        self.bytes = self.values.numel() * self.values.element_size() + self.mask.numel()

    @classmethod
    def of(cls, out: torch.Tensor) -> _Sparse | None:
        """The sparse form of ``out`` when it saves a fifth or more, else None."""
        if out.device.type != "cpu" or not out.is_floating_point() or out.element_size() not in _WORDS:
            return None
        if out.is_contiguous():
            flat, cl = out.reshape(-1), False
        elif out.dim() == 4 and out.is_contiguous(memory_format=torch.channels_last):
            flat, cl = out.permute(0, 2, 3, 1).reshape(-1), True  # its memory order, no copy
        else:
            return None
        mask = flat.view(_WORDS[out.element_size()]) != 0
        nnz = int(mask.sum())
        if nnz * out.element_size() + flat.numel() / 8 > 0.8 * flat.numel() * out.element_size():
            return None
        return cls(flat, mask, out.shape, cl)

    def tensor(self) -> torch.Tensor:
        mask = torch.from_numpy(np.unpackbits(self.mask.numpy(), count=self.numel).view(bool))
        flat = torch.zeros(self.numel, dtype=self.dtype)
        flat.masked_scatter_(mask, self.values)
        if not self.channels_last:
            return flat.view(self.shape)
        n, c, h, w = self.shape
        return flat.view(n, h, w, c).permute(0, 3, 1, 2)


class OutputStore:
    """Stream outputs by (stream, input digest), up to ``max_bytes``; admits only while ``admit``.
    An output that is mostly zeros is kept as its nonzero words (``_Sparse``), so the budget
    holds about twice the samples of a ReLU map."""

    def __init__(self, max_bytes: int):
        self.max_bytes = int(max_bytes)
        self.entries: dict[tuple, torch.Tensor | _Sparse] = {}
        self.bytes = 0
        self.admit = False
        self.hits = self.misses = 0
        self.hits_by: Counter[str] = Counter()
        """Hits per stream or part (``camera``, ``camera.image_features``, ``lidar``)."""
        self.refused_bytes = 0
        """Outputs offered that did not fit the budget."""

    def get(self, key: tuple) -> torch.Tensor | None:
        out = self.entries.get(key)
        if out is None:
            self.misses += 1
            return None
        self.hits += 1
        self.hits_by[key[0]] += 1
        if isinstance(out, _Sparse):
            return out.tensor()  # a new tensor each time
        return out.clone()  # the caller may write into it; the stored copy stays as computed

    def put(self, key: tuple, out) -> None:
        if not (self.admit and isinstance(out, torch.Tensor)) or key in self.entries:
            return
        out = out.detach()
        sparse = _Sparse.of(out)
        size = sparse.bytes if sparse is not None else out.numel() * out.element_size()
        if self.bytes + size <= self.max_bytes:
            self.entries[key] = sparse if sparse is not None else out.clone()
            self.bytes += size
        else:
            self.refused_bytes += size

    def shortfall_mb(self) -> int:
        """MB more a budget would need to have kept every output offered so far (0: none refused)."""
        return -(-self.refused_bytes // MB)


class MemoStream(torch.nn.Module):
    """A detector stream that returns the stored output for bit-identical inputs (in inference
    mode only: validation runs there; outside it, for example the TensorBoard pictures' feature
    maps, the stream always runs)."""

    def __init__(self, stream: torch.nn.Module, tag: str, store: OutputStore):
        super().__init__()
        self.stream, self.tag, self.store = stream, tag, store

    def forward(self, *args):
        return _memo_call(self.stream, self.tag, self.store, args)


def _memo_call(fn, tag: str, store: OutputStore, args: tuple):
    """``fn(*args)``, or the stored output of a call with bit-identical arguments."""
    if not torch.is_inference_mode_enabled() or not (store.admit or store.bytes):
        return fn(*args)  # nothing to find and nothing to keep: no digest
    key = (tag, *_digest(args))
    out = store.get(key)
    if out is None:
        out = fn(*args)
        store.put(key, out)
    return out


def _memo_part(fn, tag: str, store: OutputStore):
    def part(*args):
        return _memo_call(fn, tag, store, args)
    return part


class EvalShare:
    """The detector of the last evaluated checkpoint and its stream outputs, for the next job."""

    def __init__(self):
        self.key: str | None = None
        self.detector = None
        self.store: OutputStore | None = None

    def clear(self) -> None:
        self.key, self.detector, self.store = None, None, None

    def detector_for(self, ckpt: Path, spec: dict, build: Callable[[], torch.nn.Module],
                     max_bytes: int) -> torch.nn.Module:
        """The detector for checkpoint ``ckpt`` (by path, size and SHA-256) built as ``spec`` says
        (fusion step, backbone, grid, classes): the kept one when both match, else ``build()``."""
        if max_bytes <= 0:
            self.clear()
            return build()
        key = json.dumps({"ckpt": str(Path(ckpt).resolve()), **file_sum(Path(ckpt)), "spec": spec},
                         sort_keys=True, default=str)
        if key != self.key or self.store is None or self.store.max_bytes != max_bytes:
            self.clear()  # the previous model and its outputs go before the next is loaded
            self.detector, self.store, self.key = build(), OutputStore(max_bytes), key
        return self.detector

    @contextmanager
    def memoized(self, detector, admit: bool, changed: Iterable[str] = ()):
        """``detector``'s camera and LiDAR streams, and their ``parts``, answered from the store
        during the block (admitting new outputs when ``admit``); restored afterwards.

        ``changed``: the sensors (``fusionlab.corrupt.family.SENSORS``) whose data the corruption
        changes: a stream or part that reads one of them runs without a digest (a saving only:
        one that is looked up still misses on any changed byte). A stream reads what its
        ``reads`` says (its own name where it says nothing).
        """
        store = self.store
        if store is None or detector is not self.detector:
            yield
            return
        changed = frozenset(changed)
        store.admit = bool(admit)
        saved, parts = {}, []
        for name in ("camera", "lidar"):
            stream = getattr(detector, name, None)
            if stream is None:
                continue
            # (not inside a compiled stream: its graph would break, and recompile every job)
            compiled = getattr(stream, "_compiled_call_impl", None) is not None
            for part, reads in getattr(stream, "parts", {}).items():
                if not reads & changed and not compiled:
                    parts.append((stream, part))
            if not getattr(stream, "reads", frozenset({name})) & changed:
                saved[name] = stream
        try:
            for stream, part in parts:
                tag = f"{type(stream).__name__}.{part}"
                setattr(stream, part, _memo_part(getattr(stream, part), tag, store))
            for name, stream in saved.items():
                setattr(detector, name, MemoStream(stream, name, store))
            yield
        finally:
            for name, stream in saved.items():
                setattr(detector, name, stream)
            for stream, part in parts:
                delattr(stream, part)  # the method again
            store.admit = False


SHARED = EvalShare()
"""The one per process: jobs of a sweep run in sequence, so one model is kept at a time."""


# ---------------------------------------------------------------------------------------------
# cells derived from the clean cell

EVAL_INDEX = "evals"
"""Below the cache root: one file per clean evaluation, naming its record (commits without local
changes only)."""


def reached(corruption) -> frozenset[str]:
    """The sensors whose data ``corruption`` changes, as its parts and families declare
    (``Corruption.touches_*``)."""
    return frozenset(s for s in SENSORS if getattr(corruption, f"touches_{s}"))


def model_reads(fusion) -> frozenset[str]:
    """The sensors a detector with fusion step ``fusion`` (a config node or name) reads: the
    ``reads`` of the streams its step needs (``build_detector`` builds exactly those)."""
    from ..model import CameraStream, LidarStream, step_class

    step = step_class(fusion)
    return (LidarStream.reads if step.needs_lidar else frozenset()) \
        | (CameraStream.reads if step.needs_camera else frozenset())


def _job(config: dict) -> dict:
    """What a cell computes besides its corruption (``sweep.*`` says how a sweep runs)."""
    return {k: v for k, v in (config or {}).items() if k not in ("corruption", "sweep")}


def _plain(config: dict) -> dict:
    return json.loads(json.dumps(strict_json(config), default=json_default))


def clean_key(config: dict, model_sha: str) -> str:
    """The key of a cell's clean evaluation: its config but the corruption, and the weights."""
    return config_hash({"config": _job(_plain(config)), "model": model_sha})


def _committed(commit: str) -> bool:
    return bool(commit) and commit != "unknown" and not commit.endswith("-dirty")


class CleanRecords:
    """Where the clean evaluations lie: this process's, and (for a commit without local changes)
    those of the cache's index."""

    def __init__(self):
        self.local: dict[str, Path] = {}

    def forget(self) -> None:
        self.local.clear()

    def remember(self, record: JobRecord, job_dir: Path, index: Path) -> None:
        """Note ``record`` (written in ``job_dir``) when it is a clean evaluation."""
        if (record.status != "ok" or record.derived_from is not None or not record.lineage
                or not validate_corruption(record.config.get("corruption")).is_identity):
            return
        key = clean_key(record.config, record.lineage["model"])
        self.local[key] = Path(job_dir).resolve()
        if _committed(record.git_commit):
            index.mkdir(parents=True, exist_ok=True)
            write_json(index / f"{key}.json", {"record": str(self.local[key]),
                                               "git_commit": record.git_commit})

    def candidates(self, key: str, index: Path, commit: str) -> list[Path]:
        out = [self.local[key]] if key in self.local else []
        if _committed(commit):
            try:
                entry = Path(json.loads((index / f"{key}.json").read_text())["record"])
                out += [entry] if entry not in out else []
            except (OSError, ValueError, KeyError, TypeError):
                pass
        return out


CLEAN = CleanRecords()


def _source(job_dir: Path, config: dict, model_sha: str, commit: str, n_val: int) -> JobRecord | None:
    """The record in ``job_dir`` when it is a clean evaluation of this cell's model and config at
    this commit, with its saved boxes in place; else None."""
    try:
        rec = JobRecord.read(job_dir)
    except RecordError:
        return None
    saved = rec.predictions or {}
    files = [Path(job_dir) / str(saved.get(k, "")) for k in ("gt", "pred")]
    if not (rec.status == "ok" and rec.derived_from is None and rec.git_commit == commit
            and (rec.lineage or {}).get("model") == model_sha and rec.num_val_samples == n_val
            and _job(rec.config) == _job(_plain(config)) and saved and all(f.is_file() for f in files)
            and sum(f.stat().st_size for f in files) == saved.get("bytes")):
        return None
    sums = saved.get("sha256")
    if isinstance(sums, dict) and any(file_sha256(f) != sums.get(k) for k, f in zip(("gt", "pred"), files)):
        return None
    try:
        if not validate_corruption(rec.config.get("corruption")).is_identity:
            return None
    except ValueError:
        return None
    return rec


def _same(a, b) -> bool:
    return a is b or (np.shape(a) == np.shape(b) and np.array_equal(a, b))


def same_inputs(clean, corrupted, reads: frozenset[str]) -> bool:
    """Whether ``corrupted`` gives a model that reads ``reads`` the inputs and labels of
    ``clean``, byte for byte."""
    parts = [(clean.boxes, corrupted.boxes)]
    if "lidar" in reads:
        if len(clean.sweeps) != len(corrupted.sweeps):
            return False
        parts += list(zip(clean.sweeps, corrupted.sweeps))
    for (a, b) in parts:
        for field in a.__dataclass_fields__:
            if not _same(getattr(a, field), getattr(b, field)):
                return False
    if "camera" in reads and not _same(clean.images, corrupted.images):
        return False
    return "calibration" not in reads or (_same(clean.K, corrupted.K)
                                          and _same(clean.lidar2cam, corrupted.lidar2cam))


def derive(out_dir: Path, config: dict, model_sha: str, commit: str, corruption, reads,
           samples, val_keys: list[str], index: Path):
    """The cell's result from its clean cell's record, when the corruption reaches no sensor the
    model reads and a valid source exists: (metrics, applied, samples, predictions,
    derived_from), with the source's saved boxes copied into ``out_dir``; None otherwise."""
    if reached(corruption) & reads:
        return None
    key = clean_key(config, model_sha)
    source = next(((d, r) for d in CLEAN.candidates(key, index, commit)
                   if (r := _source(d, config, model_sha, commit, len(val_keys))) is not None), None)
    if source is None:
        return None
    job_dir, rec = source
    applied = []
    for k in val_keys:  # what the corruption does, and that the model's inputs stay as they were
        clean = samples.get(k)
        corrupted = corruption(clean)
        if not same_inputs(clean, corrupted, reads):
            log.warning("corruption %s changed sample %s's %s although it declares it reaches only "
                        "%s: evaluating the cell", getattr(corruption, "name", "?"), k,
                        "/".join(sorted(reads)), "/".join(sorted(reached(corruption))) or "nothing")
            return None
        applied.append(corrupted.applied)
    out_dir = Path(out_dir)
    for name in (rec.predictions["gt"], rec.predictions["pred"]):
        shutil.copyfile(Path(job_dir) / name, out_dir / name)
    where = os.path.relpath(Path(job_dir).resolve(), out_dir.resolve())
    derived_from = {"record": where, "corruption": str(rec.config["corruption"].get("name"))}
    log.info("corruption %s reaches no sensor %s reads: derived from %s", corruption.name,
             rec.choices.get("fusion", "?"), where)
    return rec.metrics, summarize_applied(applied), rec.num_val_samples, rec.predictions, derived_from
