"""Content-addressed model cache: one entry per training-relevant config, trained once.

Entries are written into a temporary directory and renamed into place when complete, so a
half-written entry is never used; concurrent jobs that need the same model wait on a file lock.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

from filelock import FileLock

# Bumped whenever code changes what a given config trains into (features, targets, losses,
# augmentation), so cached models from older code retrain instead of being reused.
TRAINING_VERSION = 3
MODEL = "model.ckpt"
BEFORE_FINAL = "before_final.ckpt"
INFO = "train.json"


def config_hash(payload: dict) -> str:
    """A short stable hash of a JSON-able dict."""
    blob = json.dumps(payload, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


class ModelCache:
    """``root/<key>/`` holds model.ckpt, before_final.ckpt (if any) and train.json."""

    def __init__(self, root: str | Path):
        self.root = Path(root)

    def entry(self, key: str) -> Path:
        return self.root / key

    def has(self, key: str) -> bool:
        return (self.entry(key) / MODEL).is_file()

    def get_or_train(self, key: str, train: Callable[[Path], None], scratch: Path | None = None) -> Path:
        """Return the entry for ``key``; if missing, run ``train(tmp_dir)`` under a lock, then publish.

        ``scratch``: set on secondary DDP ranks, which train alongside rank 0 (which holds the lock
        and publishes) into this private directory and use it, publishing nothing.
        """
        self.root.mkdir(parents=True, exist_ok=True)
        if self.has(key):
            return self.entry(key)
        if scratch is not None:
            scratch.mkdir(parents=True, exist_ok=True)
            train(scratch)
            return scratch
        with FileLock(str(self.root / f"{key}.lock")):
            if self.has(key):  # trained by a concurrent job while we waited
                return self.entry(key)
            tmp = Path(tempfile.mkdtemp(prefix=f".{key}.", dir=self.root))
            try:
                train(tmp)
                if not (tmp / MODEL).is_file():
                    raise RuntimeError(f"training for cache entry {key} wrote no {MODEL}")
                final = self.entry(key)
                if final.exists():  # a stale incomplete entry (no model.ckpt): replace it
                    shutil.rmtree(final)
                os.replace(tmp, final)
            finally:
                if tmp.exists():
                    shutil.rmtree(tmp, ignore_errors=True)
        return self.entry(key)
