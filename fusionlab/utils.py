"""Small helpers shared by the entry modules: strict JSON files, the code's git commit, the
process rank before Lightning sets up, the config directory."""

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
