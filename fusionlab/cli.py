"""The Hydra entry: ``python -m fusionlab [overrides]`` (one job) or ``-m`` (a sweep)."""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from .data.realdata import register_resolver
from .utils import CONFIG_DIR

register_resolver()  # ${from_export:...} in conf/data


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
    except experiment.Interrupted as err:
        print(f"fusionlab: {err}; the job is recorded as interrupted in {out_dir}/metrics.json; "
              f"rerun the same command to resume", file=sys.stderr)
        raise SystemExit(err.exit_code) from None
    if record["status"] != "ok" and not HydraConfig.get().mode.name == "MULTIRUN":
        raise SystemExit(f"fusionlab: job failed: {record.get('error')}")
    return experiment.objective(record)
