"""Small helpers shared by the entry modules: strict JSON files, the code's git commit, the config
directory, the max_samples cut, the progress bar, worker processes that die with their parent."""

from __future__ import annotations

import ctypes
import ctypes.util
import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

# resolved from this file, not the working directory, so imports and console scripts work too
CONFIG_DIR = str(Path(__file__).resolve().parent.parent / "conf")


def write_json(path: Path, payload: dict) -> None:
    """Atomic write of strict JSON (NaN and infinities as null): temp file + rename, so a reader
    never sees half a file."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps(strict_json(payload), indent=2, allow_nan=False, default=json_default))
        os.replace(tmp, path)
    except BaseException:  # a full disk, say: no half-written temporary file is left behind
        tmp.unlink(missing_ok=True)
        raise


def strict_json(obj):
    """NaN and infinities -> None, through dicts, lists and tuples."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    return obj


def json_default(obj):
    """Arrays and tensors as (strict) lists, anything else as its string."""
    if hasattr(obj, "tolist"):
        return strict_json(obj.tolist())
    return str(obj)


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


def split_keys(reader, max_samples, splits=("train", "val")) -> dict[str, list[str]]:
    """The reader's keys of each split, cut to ``data.max_samples`` (an int, or {split: n | null})."""
    out = {}
    for split in splits:
        keys = list(reader.keys(split))
        limit = max_samples.get(split) if hasattr(max_samples, "get") else max_samples
        if limit is not None:
            keys = keys[: int(limit)]
        out[split] = keys
    return out


class ProgressBar:
    """The project's one progress bar, on rich (silent when disabled)."""

    def __init__(self, total: int, description: str, enabled: bool):
        self.bar = None
        if enabled:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeRemainingColumn,
            )

            self.bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeRemainingColumn(),
                transient=False,
            )
            self.bar.start()
            self.task = self.bar.add_task(description, total=total)

    def advance(self) -> None:
        if self.bar is not None:
            self.bar.advance(self.task)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def track(items, description: str, show: bool = True):
    """``items`` with a :class:`ProgressBar` advancing over them (the items themselves when not shown)."""
    if not show:
        return items
    return _tracked(list(items), description)


def _tracked(items: list, description: str):
    bar = ProgressBar(len(items), description, True)
    try:
        for item in items:
            yield item
            bar.advance()
    finally:
        bar.close()


_PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>


def die_with_parent(parent_pid: int) -> None:
    """Run in a worker process: the kernel kills it (SIGKILL) when its parent dies.

    A DataLoader or sample-building worker whose parent is killed (the OOM killer, ``kill -9``, a
    cluster's time limit) can otherwise outlive it for minutes, blocked on a pipe that its sibling
    workers hold open, and keep gigabytes of memory. Linux only (``prctl``); elsewhere a no-op.
    ``parent_pid`` is the parent's pid as the parent saw it: a parent already gone before this ran
    leaves the worker re-parented, and the worker then kills itself. The kernel ties the signal to
    the *thread* that started the worker, so start workers from one that lives as long as they do
    (the main thread, as the DataLoader and the sample cache do).
    """
    if not sys.platform.startswith("linux"):
        return
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    if libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) != 0:
        return  # not allowed here (a sandbox): the worker simply lives as before
    if os.getppid() != parent_pid:
        os.kill(os.getpid(), signal.SIGKILL)
