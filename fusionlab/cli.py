"""The Hydra entry: ``python -m fusionlab [overrides]`` (one job) or ``-m`` (a sweep)."""

from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig

# Resolved from this file, not the working directory, so imports and console scripts work too.
CONFIG_DIR = str(Path(__file__).resolve().parent.parent / "conf")


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def main(cfg: DictConfig) -> float:
    """Run one job; return val mAP (NaN when the job failed) for sweepers."""
    from hydra.core.hydra_config import HydraConfig

    from . import experiment

    record = experiment.run(cfg, HydraConfig.get().runtime.output_dir)
    if record["status"] != "ok" and not HydraConfig.get().mode.name == "MULTIRUN":
        raise SystemExit(f"fusionlab: job failed: {record.get('error')}")
    return experiment.objective(record)
