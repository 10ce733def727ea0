"""The Hydra entry: ``python -m fusionlab [overrides]`` (one job) or ``-m`` (a sweep)."""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig

from .data.realdata import register_resolver
from .records import RecordNotWritten
from .utils import CONFIG_DIR


def register_plain_methods(config_dir: str = CONFIG_DIR) -> None:
    """``method=<step>`` for each conf/fusion step without a conf/method file: that step, no
    augmentation. conf/method then holds only combined rows (``ours_aug``), and a grid still
    sweeps plain steps and combined rows on one axis (``method=conv_se,ours,ours_aug``)."""
    root = Path(config_dir)
    for path in sorted((root / "fusion").glob("*.yaml")):
        if not (root / "method" / path.name).is_file():
            ConfigStore.instance().store(
                group="method", name=path.stem, package="_global_",
                node={"defaults": [{"override /fusion": path.stem}, {"override /augment": "none"}]})


MAX_DIRNAME = 160
"""Characters of a job's override list kept in its sweep folder's name (file names end at 255)."""


def job_dirname(overrides: str) -> str:
    """A sweep job's folder name from its overrides: as Hydra writes them while short, else
    their first ``MAX_DIRNAME`` characters and a hash of the whole list, so that a job with many
    overrides still gets a folder (the full list is in its .hydra/overrides.yaml)."""
    if len(overrides) <= MAX_DIRNAME:
        return overrides
    digest = hashlib.sha256(overrides.encode()).hexdigest()[:12]
    return f"{overrides[:MAX_DIRNAME]}...{digest}"


def register_job_dirname() -> None:
    """Make ``${job_dirname:...}`` (conf/config.yaml's hydra.sweep.subdir) known (idempotent)."""
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("job_dirname"):
        OmegaConf.register_new_resolver("job_dirname", job_dirname)


register_resolver()  # ${from_export:...} in conf/data
register_job_dirname()
register_plain_methods()


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def main(cfg: DictConfig) -> float:
    """Run one job; return val mAP (NaN when the job failed) for sweepers.

    SIGTERM / SIGINT end the process (and so a sweep) with 143 / 130 after the job is recorded
    as interrupted; a failed single job exits 1.
    """
    from hydra.core.hydra_config import HydraConfig

    from . import experiment

    out_dir = HydraConfig.get().runtime.output_dir
    try:
        record = experiment.run(cfg, out_dir)
    except RecordNotWritten as err:  # a full or read-only disk: what ran is lost, said in one line
        raise SystemExit(f"fusionlab: {err}") from None
    except experiment.Interrupted as err:
        print(f"fusionlab: {err}; the job is recorded as interrupted in {out_dir}/metrics.json; "
              f"rerun the same command to resume", file=sys.stderr)
        raise SystemExit(err.exit_code) from None
    if record["status"] != "ok" and not HydraConfig.get().mode.name == "MULTIRUN":
        raise SystemExit(f"fusionlab: job failed: {record.get('error')}")
    return experiment.objective(record)
