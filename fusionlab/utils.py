"""Small helpers shared by the entry modules: strict JSON files, the code's git commit, the config
directory, the max_samples cut, the progress bar."""

from __future__ import annotations

import json
import math
import os
import subprocess
from pathlib import Path

# resolved from this file, not the working directory, so imports and console scripts work too
CONFIG_DIR = str(Path(__file__).resolve().parent.parent / "conf")


def write_json(path: Path, payload: dict) -> None:
    """Atomic write of strict JSON (NaN and infinities as null): temp file + rename, so a reader
    never sees half a file."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(strict_json(payload), indent=2, allow_nan=False, default=json_default))
    os.replace(tmp, path)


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
