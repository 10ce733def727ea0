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
stays under the budget; 0 turns sharing off (a fresh model per job, nothing kept).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path

import torch

from .cache import file_sum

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


class OutputStore:
    """Stream outputs by (stream, input digest), up to ``max_bytes``; admits only while ``admit``."""

    def __init__(self, max_bytes: int):
        self.max_bytes = int(max_bytes)
        self.entries: dict[tuple, torch.Tensor] = {}
        self.bytes = 0
        self.admit = False
        self.hits = self.misses = 0

    def get(self, key: tuple) -> torch.Tensor | None:
        out = self.entries.get(key)
        if out is None:
            self.misses += 1
            return None
        self.hits += 1
        return out.clone()  # the caller may write into it; the stored copy stays as computed

    def put(self, key: tuple, out) -> None:
        if not (self.admit and isinstance(out, torch.Tensor)) or key in self.entries:
            return
        size = out.numel() * out.element_size()
        if self.bytes + size <= self.max_bytes:
            self.entries[key] = out.detach().clone()
            self.bytes += size


class MemoStream(torch.nn.Module):
    """A detector stream that returns the stored output for bit-identical inputs (in inference
    mode only: validation runs there; outside it, for example the TensorBoard pictures' feature
    maps, the stream always runs)."""

    def __init__(self, stream: torch.nn.Module, tag: str, store: OutputStore):
        super().__init__()
        self.stream, self.tag, self.store = stream, tag, store

    def forward(self, *args):
        if not torch.is_inference_mode_enabled() or not (self.store.admit or self.store.bytes):
            return self.stream(*args)  # nothing to find and nothing to keep: no digest
        key = (self.tag, *_digest(args))
        out = self.store.get(key)
        if out is None:
            out = self.stream(*args)
            self.store.put(key, out)
        return out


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
    def memoized(self, detector, admit: bool, changed: tuple[str, ...] = ()):
        """``detector``'s camera and LiDAR streams answered from the store during the block
        (admitting new outputs when ``admit``); the detector is restored afterwards.

        ``changed``: streams whose inputs the corruption says it changes; they run without a
        digest (a saving only: a stream that is looked up still misses on any changed byte).
        """
        store = self.store
        if store is None or detector is not self.detector:
            yield
            return
        store.admit = bool(admit)
        saved = {n: getattr(detector, n) for n in ("camera", "lidar")
                 if getattr(detector, n, None) is not None and n not in changed}
        try:
            for name, stream in saved.items():
                setattr(detector, name, MemoStream(stream, name, store))
            yield
        finally:
            for name, stream in saved.items():
                setattr(detector, name, stream)
            store.admit = False


SHARED = EvalShare()
"""The one per process: jobs of a sweep run in sequence, so one model is kept at a time."""
