"""``trainer.compile``: where inductor keeps its compiled kernels, and how long compiling took
(a whole training's ``train_s`` includes it; ``train.json`` records it apart as ``compile_s``)."""

from __future__ import annotations

import os
from pathlib import Path

CACHE_ENV = "TORCHINDUCTOR_CACHE_DIR"


RECOMPILE_LIMIT = 64
"""Graphs dynamo keeps per compiled function (torch's default is 8). Every detector of a class
shares them, and one process may need many variants: training and evaluation, fp32 and bf16,
a camera stream trained and frozen; past the limit a function silently runs eager."""


def use_compile_cache(path: str | Path) -> Path:
    """Point inductor's on-disk cache (kernels, FX graphs) at ``path`` before anything compiles,
    so a later run of the same model loads its kernels instead of compiling them again; and
    raise dynamo's recompile limit to ``RECOMPILE_LIMIT``."""
    import torch._dynamo

    path = Path(path).resolve()
    path.mkdir(parents=True, exist_ok=True)
    os.environ[CACHE_ENV] = str(path)
    torch._dynamo.config.recompile_limit = max(torch._dynamo.config.recompile_limit, RECOMPILE_LIMIT)
    return path


def compile_seconds() -> float:
    """Seconds this process has spent compiling so far: dynamo's frames (tracing, inductor's
    forward and, where it is not deferred, backward) plus any deferred backward compilation."""
    from torch._dynamo.utils import compilation_time_metrics

    return float(sum(sum(times) for name, times in compilation_time_metrics.items()
                     if name == "_compile.compile_inner" or "bw_compiler" in name))
