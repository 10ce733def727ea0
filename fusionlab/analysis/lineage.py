"""``lineage SWEEP_DIR...``: name, in records written before metrics.json carried ``lineage``, the
weights each job evaluated and the streams they were trained from, read from the model cache
(``ModelCache.lineage``) where that can be shown: the job's checkpoint is still the entry it
evaluated, published before the job finished. Such a record's lineage says ``backfilled``."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from omegaconf import OmegaConf

from ..records import FILENAME, JobRecord, RecordError


def backfill(sweep_dir: Path, models: Path | None = None) -> list[str]:
    """Add ``lineage`` to the finished records under ``sweep_dir`` that lack it; one line per job
    saying what was done. ``models``: the model cache's ``models/`` folder, when it has moved since
    the jobs ran (default: the folder of each record's checkpoint)."""
    from ..train.cache import ModelCache

    said = []
    for path in sorted(Path(sweep_dir).rglob(FILENAME)):
        job = path.parent
        try:
            rec = JobRecord.read(job)
        except RecordError as err:
            said.append(f"{job}: skipped, not a record ({err})")
            continue
        if rec.status != "ok" or rec.lineage is not None or not rec.checkpoint:
            reason = "has its lineage" if rec.lineage is not None else f"status {rec.status}"
            said.append(f"{job}: skipped, {reason}")
            continue
        ckpt = Path(rec.checkpoint)
        if models is not None:
            ckpt = Path(models) / ckpt.parent.name / ckpt.name
        finished = (rec.timing or {}).get("finished_at")
        if not ckpt.is_file():
            said.append(f"{job}: not established, {ckpt} is gone")
            continue
        if not isinstance(finished, (int, float)) or ckpt.stat().st_mtime > finished:
            said.append(f"{job}: not established, {ckpt} was published after the job finished")
            continue
        cfg = OmegaConf.create(rec.config)
        lineage = ModelCache(ckpt.parent.parent).lineage(cfg, str(rec.choices.get("fusion")), ckpt)
        dataclasses.replace(rec, lineage={**lineage, "backfilled": True}).write(job)
        streams = lineage.get("streams")
        said.append(f"{job}: model {lineage['model'][:12]}, streams "
                    + (" ".join(f"{k}={v[:12]}" for k, v in sorted(streams.items())) if streams
                       else "none (from scratch)" if streams == {} else "not established"))
    return said
